"""Admittance model (paper eq. 16): M_d ë_f + B_d ė_f + K_d e_f = −τ_ext, e_f = q_d − q_r.

Per joint, discretised exactly (zero-order hold on the torque estimate): the 2×2
transition is the matrix exponential of the continuous model over one period, so
any positive M_d, B_d, K_d is stable at any period (RK4 at 1 ms is not for a small
M_d). Parameter changes keep the state (e_f, ė_f), so q_r and q̇_r never jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (small matrices)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1)))
    squarings = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    scaled = a / (2.0**squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 20):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def zoh_discretise(md: float, bd: float, kd: float, dt_s: float) -> tuple[float, ...]:
    """(φ11, φ12, φ21, φ22, γ1, γ2): x⁺ = Φx + Γu for x = (e_f, ė_f), u = τ (held)."""
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0] = -kd / md
    aug[1, 1] = -bd / md
    aug[1, 2] = -1.0 / md
    e = _expm(aug * dt_s)
    return (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]), float(e[0, 2]), float(e[1, 2]))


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
