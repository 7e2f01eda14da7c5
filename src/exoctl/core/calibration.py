"""The drivers' torque scale, fitted against the leg's own dynamics.

A CubeMars driver's reply reports a torque that is not the shaft's: a constant factor off
(TMotorCANControl applies 0.59; opensourceleg traces it to the delta windings, √3) and an
offset. With nobody touching the leg, what the motors apply is the model's inverse
dynamics along the measured motion, M(q)·q̈ + C(q, q̇)·q̇ + G(q) (+ the configured friction);
slow motion makes that mostly gravity. Per joint, the least-squares line
`reported = factor · model + offset` over the cycles of a walk with the leg free is the
calibration, with its 95 % confidence and how well the line explains the reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exoctl.core.friction import Friction
from exoctl.core.model import LegModel

ACCEL_WINDOW_S = 0.05  # q̈ as the slope of q̇ across ±this: quantised velocity made smooth enough
MIN_SPAN_NM = 1.0  # the model torque must vary this much (5th to 95th percentile) to fit a factor
MIN_R2 = 0.97  # a line explaining less of the reports is not a calibration (a hand, a patient, a wrong model)
MAX_FACTOR_CI = 0.02  # the factor's 95 % half-width, relative: wider is too uncertain to use
Z95 = 1.96


@dataclass(frozen=True)
class TorqueFit:
    """One joint's fit: reported = report_factor · applied + report_offset_nm."""

    joint: str
    report_factor: float
    report_offset_nm: float
    factor_ci: float  # 95 % half-width of report_factor
    offset_ci_nm: float
    residual_nm: float  # RMS of the reports about the line
    r2: float
    samples: int
    span_nm: float  # the model torque's 5th-95th percentile range

    def problem(self) -> str | None:
        """Why this fit must not be used, in one line (None: it may)."""
        if self.samples < 100:
            return f"{self.joint}: {self.samples} usable cycles (need 100): walk the leg longer"
        if self.span_nm < MIN_SPAN_NM:
            return (
                f"{self.joint}: the leg's torque varied only {self.span_nm:.2f} N·m (need {MIN_SPAN_NM:g}): "
                "a wider, slower sweep"
            )
        if self.r2 < MIN_R2:
            return (
                f"{self.joint}: the reported torque does not follow the leg's dynamics (R² {self.r2:.3f}, need "
                f"{MIN_R2:g}): a patient or a hand on the leg, friction the config does not have, or another link set"
            )
        if self.factor_ci > MAX_FACTOR_CI * abs(self.report_factor):
            return (
                f"{self.joint}: the factor is uncertain (±{self.factor_ci:.3f} on {self.report_factor:.3f}): "
                "a longer or wider sweep"
            )
        if self.report_factor <= 0.0:
            return f"{self.joint}: the reported torque opposes the leg's ({self.report_factor:.3f}): check direction"
        return None


def acceleration(t_s: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """q̈ (N, 2) as the slope of q̇ over ±ACCEL_WINDOW_S around each cycle (ends: one-sided)."""
    n = len(t_s)
    lo = np.searchsorted(t_s, t_s - ACCEL_WINDOW_S)
    hi = np.minimum(np.searchsorted(t_s, t_s + ACCEL_WINDOW_S, side="right") - 1, n - 1)
    dt = t_s[hi] - t_s[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (dq[hi] - dq[lo]) / dt[:, None]
    out[dt <= 0.0] = 0.0
    return out


def applied_torque(model: LegModel, friction: Friction, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """What the motors applied (N, 2) to move the free leg so: inverse dynamics plus friction."""
    out = np.empty_like(q)
    for k in range(len(q)):
        q1, q2 = q[k]
        d1, d2 = dq[k]
        t1, t2 = model.reference_torque(q1, q2, d1, d2, d1, d2, ddq[k, 0], ddq[k, 1])
        f1, f2 = friction.torque((d1, d2))
        out[k] = (t1 + f1, t2 + f2)
    return out


def fit_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """y = a·x + b by least squares: (a, b, a's 95 % half-width, b's, RMS residual, R²)."""
    n = len(x)
    a_mat = np.column_stack([x, np.ones(n)])
    (a, b), *_ = np.linalg.lstsq(a_mat, y, rcond=None)
    resid = y - (a * x + b)
    dof = max(n - 2, 1)
    s2 = float(resid @ resid) / dof
    cov = s2 * np.linalg.inv(a_mat.T @ a_mat)
    total = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - float(resid @ resid) / total if total > 0.0 else 0.0
    return float(a), float(b), Z95 * math.sqrt(cov[0, 0]), Z95 * math.sqrt(cov[1, 1]), math.sqrt(s2), r2


def fit_torque(
    joints: tuple[str, str],
    model: LegModel,
    friction: Friction,
    t_s: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    reported_nm: np.ndarray,
    use: np.ndarray,
) -> list[TorqueFit]:
    """Each joint's fit over the cycles `use` selects (the leg under torque, fresh, acting)."""
    ddq = acceleration(t_s, dq)
    applied = applied_torque(model, friction, q[use], dq[use], ddq[use])
    out = []
    for j, name in enumerate(joints):
        x, y = applied[:, j], reported_nm[use, j]
        if len(x) < 3:
            out.append(TorqueFit(name, 1.0, 0.0, math.inf, math.inf, math.inf, 0.0, len(x), 0.0))
            continue
        a, b, a_ci, b_ci, rms, r2 = fit_line(x, y)
        span = float(np.percentile(x, 95) - np.percentile(x, 5))
        out.append(TorqueFit(name, a, b, a_ci, b_ci, rms, r2, len(x), span))
    return out
