"""Tracking controllers: ASMC (paper eqs. 17-22), plain SMC, computed-torque PD.

All return joint torques (N·m) from the reference (q_r, q̇_r, q̈_r), the measured
state and, for ASMC, the interaction-torque estimate. Gains are per joint (hip, knee).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exoctl.core.gait import JointTrajectory
from exoctl.core.model import LegModel
from exoctl.core.spec import spec
from exoctl.core.vocabulary import Pair

SWITCHING = ("sign", "sat", "tanh")


def switch(kind: str, s: float, phi: float) -> float:
    """sgn(s), or a boundary layer of width φ: sat(s/φ) or tanh(s/φ)."""
    if kind == "sat":
        x = s / phi
        return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
    if kind == "tanh":
        return math.tanh(s / phi)
    return 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)


def layer(phi: float, gain_nm: float, max_gain: float) -> float:
    """The boundary layer actually used: at least φ, and wide enough that the linear
    region's gain (gain/width) stays under max_gain. A sampled loop with a cycle of
    measurement delay goes unstable above ~0.3·M_eff/T (≈ 4 N·m·s/rad for the light
    knee at 1 kHz), and the adaptive k̂ would otherwise take it there."""
    return phi if gain_nm <= phi * max_gain else gain_nm / max_gain


def surfaces(ref: JointTrajectory, q: Pair, dq: Pair, lam: Pair) -> Pair:
    """s2 = ė + Λe per joint (eq. 18), e = q_d − q: the sliding surface both SMCs switch on."""
    return (ref[2] - dq[0]) + lam[0] * (ref[0] - q[0]), (ref[3] - dq[1]) + lam[1] * (ref[1] - q[1])


def _positive_pair(name: str, values: Pair, allow_zero: bool = False) -> None:
    for v in values:
        if not (isinstance(v, (int, float)) and math.isfinite(v) and (v >= 0.0 if allow_zero else v > 0.0)):
            raise ValueError(f"{name} must be finite and {'non-negative' if allow_zero else 'positive'}, got {v!r}")


@dataclass(frozen=True)
class AsmcParams:
    """Surface Λ (1/s), adaptation μ (N·m·s/rad per s), σ-modification σ (1/s),
    initial and maximum gain k̂ (N·m), switching function and boundary width φ (rad/s)."""

    lam: Pair = spec((8.0, 6.0), gt=0.0, lt=1e3)
    mu: Pair = spec((20.0, 20.0), gt=0.0, lt=1e4)
    sigma: Pair = spec((0.05, 0.05), gt=0.0, lt=1e3)
    k0_nm: Pair = spec((0.0, 0.0), lo=0.0, lt=1e3)
    kmax_nm: Pair = spec((50.0, 50.0), gt=0.0, lt=1e3)
    switching: str = spec("sat", choices=SWITCHING)
    phi: Pair = spec((0.4, 0.4), gt=0.0, lt=100.0, doc="boundary layer width, rad/s")
    max_gain: Pair = spec((math.inf, math.inf), gt=0.0, doc="ceiling of k̂/φ, N·m·s/rad (inf: none)")
    deadzone: Pair = spec(
        (0.0, 0.0), lo=0.0, lt=10.0, doc="|s2| below this does not raise k̂, rad/s (0: the paper's law)"
    )

    def __post_init__(self) -> None:
        _positive_pair("asmc lambda", self.lam)
        _positive_pair("asmc mu", self.mu)
        _positive_pair("asmc sigma", self.sigma)
        _positive_pair("asmc k0_nm", self.k0_nm, allow_zero=True)
        _positive_pair("asmc kmax_nm", self.kmax_nm)
        _positive_pair("asmc phi", self.phi)
        for v in self.max_gain:
            if not (v > 0.0):
                raise ValueError(f"asmc max_gain must be positive, got {v!r}")
        if self.switching not in SWITCHING:
            raise ValueError(f"asmc switching must be one of {', '.join(SWITCHING)}, got {self.switching!r}")


class Asmc:
    """τ = τ_eq + K̂·sw(s2) − τ̂_ext with k̂_i' = μ_i|s2_i| − σ_i k̂_i (eqs. 19-22).

    The adaptive law is integrated exactly over the period with |s2| held, and k̂ is
    clamped to [0, kmax]: with sgn(s2) at 1 kHz, k̂ drifts upward without bound. With
    a dead zone δ the law is μ·max(0, |s2| − δ) (a departure from the paper): on a
    real bus |s2| never reaches zero (the 12-bit velocity's 0.024 rad/s steps), and
    that noise alone ratchets k̂ up while the leg stands still.
    """

    def __init__(self, model: LegModel, params: AsmcParams = AsmcParams()) -> None:
        self.model = model
        self.set_params(params)
        self.k_hat_nm = list(params.k0_nm)
        self.s2: Pair = (0.0, 0.0)

    def set_params(self, params: AsmcParams) -> None:
        """New gains from the next period on; k̂ keeps its value (clamped to the new kmax)."""
        self.params = params
        if hasattr(self, "k_hat_nm"):
            self.k_hat_nm = [min(k, params.kmax_nm[j]) for j, k in enumerate(self.k_hat_nm)]

    def reset(self) -> None:
        self.k_hat_nm = list(self.params.k0_nm)

    def torque(
        self,
        ref: JointTrajectory,
        q: Pair,
        dq: Pair,
        tau_ext_hat_nm: Pair,
        dt_s: float,
        adapt: tuple[bool, bool] = (True, True),
        gain_scale: float = 1.0,
    ) -> Pair:
        """adapt[j] False: k̂_j holds (the torque is not acting: no wind-up).
        gain_scale < 1 lowers the ceiling of k̂/φ (a loop running slower than its period)."""
        p = self.params
        eq = self.model.reference_torque(q[0], q[1], dq[0], dq[1], ref[2], ref[3], ref[4], ref[5])
        self.s2 = surfaces(ref, q, dq, p.lam)
        out = [0.0, 0.0]
        for j in (0, 1):
            s = self.s2[j]
            k = self.k_hat_nm[j]
            out[j] = (
                eq[j] + k * switch(p.switching, s, layer(p.phi[j], k, p.max_gain[j] * gain_scale)) - tau_ext_hat_nm[j]
            )
            if adapt[j]:
                decay = math.exp(-p.sigma[j] * dt_s)
                drive = abs(s) - p.deadzone[j]
                k = k * decay + (p.mu[j] * drive / p.sigma[j]) * (1.0 - decay) if drive > 0.0 else k * decay
                self.k_hat_nm[j] = min(max(k, 0.0), p.kmax_nm[j])
        return out[0], out[1]


@dataclass(frozen=True)
class SmcParams:
    """Plain SMC: surface Λ (1/s), fixed gain K (N·m), switching and boundary width φ."""

    lam: Pair = spec((8.0, 6.0), gt=0.0, lt=1e3)
    k_nm: Pair = spec((5.0, 5.0), gt=0.0, lt=1e3)
    switching: str = spec("sat", choices=SWITCHING)
    phi: Pair = spec((0.4, 0.4), gt=0.0, lt=100.0)
    max_gain: Pair = spec((math.inf, math.inf), gt=0.0, doc="ceiling of K/φ, N·m·s/rad (inf: none)")

    def __post_init__(self) -> None:
        _positive_pair("smc lambda", self.lam)
        _positive_pair("smc k_nm", self.k_nm)
        _positive_pair("smc phi", self.phi)
        if self.switching not in SWITCHING:
            raise ValueError(f"smc switching must be one of {', '.join(SWITCHING)}, got {self.switching!r}")


class Smc:
    """τ = τ_eq + K·sw(s2): fixed gain, no observer compensation (the paper's baseline)."""

    def __init__(self, model: LegModel, params: SmcParams = SmcParams()) -> None:
        self.model = model
        self.params = params
        self.s2: Pair = (0.0, 0.0)

    def torque(
        self,
        ref: JointTrajectory,
        q: Pair,
        dq: Pair,
        tau_ext_hat_nm: Pair,
        dt_s: float,
        adapt: tuple[bool, bool] = (True, True),
        gain_scale: float = 1.0,
    ) -> Pair:
        p = self.params
        eq = self.model.reference_torque(q[0], q[1], dq[0], dq[1], ref[2], ref[3], ref[4], ref[5])
        self.s2 = surfaces(ref, q, dq, p.lam)
        out = [
            eq[j] + p.k_nm[j] * switch(p.switching, self.s2[j], layer(p.phi[j], p.k_nm[j], p.max_gain[j] * gain_scale))
            for j in (0, 1)
        ]
        return out[0], out[1]


class ComputedTorquePd:
    """τ = M(q)(q̈_d + Kv·ė + Kp·e) + C(q, q̇)q̇ + G(q): tracks without any estimate,
    so that observers can be compared on the same data."""

    def __init__(self, model: LegModel, kp: float = 400.0, kv: float = 40.0) -> None:
        self.model = model
        self.kp = kp
        self.kv = kv

    def torque(self, ref: JointTrajectory, q: Pair, dq: Pair, tau_ext_hat_nm: Pair, dt_s: float) -> Pair:
        m11, m12, m22, n1, n2, g1, g2 = self.model.terms(q[0], q[1], dq[0], dq[1])
        a1 = ref[4] + self.kv * (ref[2] - dq[0]) + self.kp * (ref[0] - q[0])
        a2 = ref[5] + self.kv * (ref[3] - dq[1]) + self.kp * (ref[1] - q[1])
        return m11 * a1 + m12 * a2 + n1 + g1, m12 * a1 + m22 * a2 + n2 + g2


CONTROLLER_KINDS = ("asmc", "smc", "pd")


def make_controller(
    kind: str, model: LegModel, asmc: AsmcParams, smc: SmcParams, pd_gains: tuple[float, float] = (100.0, 20.0)
) -> Asmc | Smc | ComputedTorquePd:
    """The controller a config or a scenario names by its kind (pd: the offline baseline)."""
    if kind == "asmc":
        return Asmc(model, asmc)
    if kind == "smc":
        return Smc(model, smc)
    if kind == "pd":
        return ComputedTorquePd(model, *pd_gains)
    raise ValueError(f"unknown controller {kind!r} (known: {', '.join(CONTROLLER_KINDS)})")
