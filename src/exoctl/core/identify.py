"""Identifying the leg's masses from static holds: the standard remedy for a patient
whose leg the model does not know.

At rest the motors hold exactly the gravity torque: G1 = g1·sin q1 + g2·sin(q1 − q2),
G2 = −g2·sin(q1 − q2), linear in g1 = (m1·d1 + m2·l1)·g and g2 = m2·d2·g. A few held
poses give both by least squares; with the lengths taken as known, they give m1, m2.
(Friction does not bias a hold at rest; a centre of mass off the model's moves g1 and g2
exactly as the masses would, so gravity is right even then; the inertia is not.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from exoctl.core.model import LinkParams

#: poses (hip, knee) in rad that excite both terms and stay inside the shipped limits
POSES: tuple[tuple[float, float], ...] = ((0.3, 0.0), (0.6, 0.2), (-0.3, 0.0), (0.5, 1.0), (0.0, 0.8), (0.8, 0.4))


def regressor(q1: float, q2: float) -> np.ndarray:
    s12 = math.sin(q1 - q2)
    return np.array([[math.sin(q1), s12], [0.0, -s12]])


def fit_gravity(poses: Sequence[tuple[float, float]], torques: Sequence[tuple[float, float]]) -> tuple[float, float]:
    """(g1, g2) in N·m from held poses and the torques that held them."""
    a = np.vstack([regressor(*q) for q in poses])
    b = np.concatenate([np.asarray(t, dtype=float) for t in torques])
    theta, *_ = np.linalg.lstsq(a, b, rcond=None)
    return float(theta[0]), float(theta[1])


def identified_link(model: LinkParams, g1_nm: float, g2_nm: float) -> LinkParams:
    """The model's lengths with the masses that explain the measured gravity."""
    g = model.g_mps2
    m2 = g2_nm / (model.d2_m * g)
    m1 = (g1_nm / g - m2 * model.l1_m) / model.d1_m
    if not (m1 > 0 and m2 > 0):
        raise ValueError(
            f"identified masses are not positive (m1 {m1:.3f}, m2 {m2:.3f} kg): poses too few or too close"
        )
    return replace(model, m1_kg=m1, m2_kg=m2, source=f"identified from static holds ({model.source})")
