"""Admittance model (paper eq. 16): M_d ë_f + B_d ė_f + K_d e_f = −τ_ext, e_f = q_d − q_r.

Per joint, discretised exactly (zero-order hold on the torque estimate): the 2×2
transition is the matrix exponential of the continuous model over one period, so
any positive M_d, B_d, K_d is stable at any period (RK4 at 1 ms is not for a small
M_d). Parameter changes keep the state (e_f, ė_f), so q_r and q̇_r never jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exoctl.core.gait import JointTrajectory
from exoctl.core.spec import spec
from exoctl.core.vocabulary import Pair


@dataclass(frozen=True)
class AdmittanceParams:
    """Diagonal M_d (kg·m²), B_d (N·m·s/rad), K_d (N·m/rad) per joint (hip, knee)."""

    md: Pair = spec((0.5, 0.5), gt=0.0, lt=1e3, doc="virtual inertia, kg·m²")
    bd: Pair = spec((20.0, 20.0), gt=0.0, lt=1e4, doc="virtual damping, N·m·s/rad")
    kd: Pair = spec((100.0, 100.0), gt=0.0, lt=1e5, doc="virtual stiffness, N·m/rad")

    def __post_init__(self) -> None:
        for name in ("md", "bd", "kd"):
            for v in getattr(self, name):
                if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                    raise ValueError(f"admittance {name} must be finite and positive, got {v!r}")


def zoh_discretise(md: float, bd: float, kd: float, dt_s: float) -> tuple[float, ...]:
    """(φ11, φ12, φ21, φ22, γ1, γ2): x⁺ = Φx + Γu for x = (e_f, ė_f), u = τ (held).

    exp([[A, b], [0, 0]]·dt) = [[Φ, Γ], [0, 1]], by scaling and squaring with a Taylor series,
    unrolled for this block form (plain Python: the CLI's config needs no numpy, and a live
    parameter change pays a few µs, not a numpy call per element)."""
    a11, a12, a21, a22 = 0.0, dt_s, -kd / md * dt_s, -bd / md * dt_s
    b1, b2 = 0.0, -dt_s / md
    norm = max(abs(a11) + abs(a12) + abs(b1), abs(a21) + abs(a22) + abs(b2))
    squarings = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    scale = 2.0**squarings
    a11, a12, a21, a22, b1, b2 = (x / scale for x in (a11, a12, a21, a22, b1, b2))
    # term_k = [[Q, h], [0, 0]] = aug^k / k!; the sum starts at the identity
    q11, q12, q21, q22, h1, h2 = a11, a12, a21, a22, b1, b2
    p11, p12, p21, p22, g1, g2 = 1.0 + q11, q12, q21, 1.0 + q22, h1, h2
    for k in range(2, 20):
        q11, q12, q21, q22, h1, h2 = (
            (q11 * a11 + q12 * a21) / k,
            (q11 * a12 + q12 * a22) / k,
            (q21 * a11 + q22 * a21) / k,
            (q21 * a12 + q22 * a22) / k,
            (q11 * b1 + q12 * b2) / k,
            (q21 * b1 + q22 * b2) / k,
        )
        p11, p12, p21, p22, g1, g2 = p11 + q11, p12 + q12, p21 + q21, p22 + q22, g1 + h1, g2 + h2
    for _ in range(squarings):  # [[P, g], [0, 1]]² = [[P², P g + g], [0, 1]]
        p11, p12, p21, p22, g1, g2 = (
            p11 * p11 + p12 * p21,
            p11 * p12 + p12 * p22,
            p21 * p11 + p22 * p21,
            p21 * p12 + p22 * p22,
            p11 * g1 + p12 * g2 + g1,
            p21 * g1 + p22 * g2 + g2,
        )
    return (p11, p12, p21, p22, g1, g2)


class Admittance:
    """Reshapes q_d into q_r from the torque estimate, one period at a time."""

    def __init__(self, params: AdmittanceParams, dt_s: float) -> None:
        self.dt_s = dt_s
        self.ef = [0.0, 0.0]
        self.def_ = [0.0, 0.0]
        self.set_params(params)

    def set_params(self, params: AdmittanceParams) -> None:
        self.params = params
        self._disc = [zoh_discretise(params.md[j], params.bd[j], params.kd[j], self.dt_s) for j in (0, 1)]

    def reset(self) -> None:
        self.ef = [0.0, 0.0]
        self.def_ = [0.0, 0.0]

    def advance(self, tau_ext_nm: Pair, frozen: tuple[bool, bool] = (False, False)) -> None:
        """One period of the model without an output (catching up missed cycles)."""
        for j in (0, 1):
            if frozen[j]:
                continue
            f11, f12, f21, f22, g1, g2 = self._disc[j]
            ef, def_ = self.ef[j], self.def_[j]
            self.ef[j] = f11 * ef + f12 * def_ + g1 * tau_ext_nm[j]
            self.def_[j] = f21 * ef + f22 * def_ + g2 * tau_ext_nm[j]

    def step(
        self, desired: JointTrajectory, tau_ext_nm: Pair, frozen: tuple[bool, bool] = (False, False)
    ) -> JointTrajectory:
        """q_r, q̇_r, q̈_r now (from the state and τ now), then advance one period.

        Pass τ = (0, 0) for passive tracking: e_f then relaxes to zero along the
        model's own dynamics, so switching admittance off never jumps q_r. A frozen
        joint keeps its state (e_f held, ė_f and ë_f taken as zero in the output):
        while the torque is not acting on it, the model must not integrate.
        """
        p = self.params
        out = list(desired)
        for j in (0, 1):
            ef = self.ef[j]
            if frozen[j]:
                out[j] = desired[j] - ef
                continue
            def_ = self.def_[j]
            tau = tau_ext_nm[j]
            ddef = (-tau - p.bd[j] * def_ - p.kd[j] * ef) / p.md[j]
            out[j] = desired[j] - ef
            out[j + 2] = desired[j + 2] - def_
            out[j + 4] = desired[j + 4] - ddef
            f11, f12, f21, f22, g1, g2 = self._disc[j]
            self.ef[j] = f11 * ef + f12 * def_ + g1 * tau
            self.def_[j] = f21 * ef + f22 * def_ + g2 * tau
        return out[0], out[1], out[2], out[3], out[4], out[5]
