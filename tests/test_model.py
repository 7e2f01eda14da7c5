"""The leg model: energy conservation, skew symmetry, M > 0, gravity from the potential."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from exoctl.core.model import EXO_PARAMS, WINTER_PARAMS, LegModel, LinkParams

SETS = {"exo": EXO_PARAMS, "winter": WINTER_PARAMS}


def rest_energy(model: LegModel) -> float:
    return model.energy_j(0.0, 0.0, 0.0, 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("h_s", [5e-4, 1e-4])
def test_passive_leg_conserves_energy(name: str, h_s: float) -> None:
    model = LegModel(SETS[name])
    x = (0.9, 0.7, 1.5, -2.0)  # a large swing, both links moving
    e0 = model.energy_j(*x)
    scale = e0 - rest_energy(model)  # energy above hanging rest
    drift = 0.0
    for _ in range(int(round(10.0 / h_s))):
        x = model.rk4_step(*x, 0.0, 0.0, h_s)
        drift = max(drift, abs(model.energy_j(*x) - e0))
    assert drift / scale < 1e-6, f"relative energy drift {drift / scale:.2e}"


def paper_coriolis_times_qdot(model: LegModel, q2: float, dq1: float, dq2: float) -> tuple[float, float]:
    """Eq. 30's C·q̇ as printed (C11 = −2h q̇2, C12 = −h q̇2, C21 = h q̇1)."""
    h = model.params.m2_kg * model.params.l1_m * model.params.d2_m * math.sin(q2)
    return -2 * h * dq2 * dq1 - h * dq2 * dq2, h * dq1 * dq1


@pytest.mark.slow
def test_paper_coriolis_makes_the_passive_leg_gain_energy() -> None:
    """Why we depart from eq. 30's C: with it, a frictionless leg gains energy."""
    model = LegModel(EXO_PARAMS)

    def accel_paper(q1, q2, dq1, dq2):
        m11, m12, m22 = model.mass_matrix(q2)
        n1, n2 = paper_coriolis_times_qdot(model, q2, dq1, dq2)
        g1, g2 = model.gravity(q1, q2)
        r1, r2 = -n1 - g1, -n2 - g2
        det = m11 * m22 - m12 * m12
        return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    x = np.array([0.9, 0.7, 1.5, -2.0])
    e0 = model.energy_j(*x)
    h = 1e-4
    for _ in range(20000):  # 2 s of RK4 on the paper's dynamics

        def f(s):
            a = accel_paper(*s)
            return np.array([s[2], s[3], a[0], a[1]])

        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    gain = (model.energy_j(*x) - e0) / (e0 - rest_energy(model))
    assert abs(gain) > 1e-3, "the paper's C should not conserve energy"


@pytest.mark.parametrize("name", SETS)
def test_mdot_minus_2c_is_skew_symmetric(name: str) -> None:
    model = LegModel(SETS[name])
    rng = random.Random(1)
    for _ in range(200):
        q2 = rng.uniform(-math.pi, math.pi)
        dq1, dq2 = rng.uniform(-5, 5), rng.uniform(-5, 5)
        d11, d12, d22 = model.mass_matrix_dot(q2, dq2)
        c11, c12, c21, c22 = model.coriolis_matrix(q2, dq1, dq2)
        n = np.array([[d11 - 2 * c11, d12 - 2 * c12], [d12 - 2 * c21, d22 - 2 * c22]])
        assert np.max(np.abs(n + n.T)) < 1e-12


@pytest.mark.parametrize("name", SETS)
def test_mass_matrix_is_symmetric_positive_definite(name: str) -> None:
    model = LegModel(SETS[name])
    p = model.params
    for q2 in np.linspace(-math.pi, math.pi, 721):
        m11, m12, m22 = model.mass_matrix(float(q2))
        paper_m21 = -p.m2_kg * p.d2_m * (p.l1_m * math.cos(q2) + p.d2_m)  # eq. 30's M21
        assert m12 == pytest.approx(paper_m21, abs=1e-12)
        eig = np.linalg.eigvalsh(np.array([[m11, m12], [m12, m22]]))
        assert eig.min() > 1e-4


@pytest.mark.parametrize("name", SETS)
def test_gravity_is_the_gradient_of_the_hanging_potential(name: str) -> None:
    model = LegModel(SETS[name])

    def potential(q1: float, q2: float) -> float:
        return model.energy_j(q1, q2, 0.0, 0.0)

    eps = 1e-6
    for q1, q2 in [(0.3, 0.2), (-0.4, 1.1), (1.2, -0.5), (0.0, 0.0)]:
        g1, g2 = model.gravity(q1, q2)
        assert g1 == pytest.approx((potential(q1 + eps, q2) - potential(q1 - eps, q2)) / (2 * eps), abs=1e-6)
        assert g2 == pytest.approx((potential(q1, q2 + eps) - potential(q1, q2 - eps)) / (2 * eps), abs=1e-6)


def test_hanging_leg_is_at_rest_and_a_raised_thigh_falls_back() -> None:
    model = LegModel(EXO_PARAMS)
    assert model.accel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == (0.0, 0.0)
    a1, _ = model.accel(0.4, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert a1 < -1.0  # swings back toward the vertical
    # Holding torque equals gravity: thigh raised 0.4 rad, shank vertical below the knee
    g1, g2 = model.gravity(0.4, 0.4)
    assert g2 == pytest.approx(0.0, abs=1e-12)
    assert g1 == pytest.approx((2.0 * 0.18565 + 1.5 * 0.42875) * 9.81 * math.sin(0.4), rel=1e-12)


def test_forward_dynamics_inverts_inverse_dynamics() -> None:
    model = LegModel(WINTER_PARAMS)
    rng = random.Random(7)
    for _ in range(100):
        q1, q2, dq1, dq2 = (rng.uniform(-1, 1) for _ in range(4))
        a1, a2 = rng.uniform(-10, 10), rng.uniform(-10, 10)
        t1, t2 = model.reference_torque(q1, q2, dq1, dq2, dq1, dq2, a1, a2)
        b1, b2 = model.accel(q1, q2, dq1, dq2, t1, t2)
        assert (b1, b2) == pytest.approx((a1, a2), abs=1e-9)


def test_link_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match="m1_kg"):
        LinkParams(-1.0, 1.5, 0.4, 0.2, 0.2)
    with pytest.raises(ValueError, match="d2_m"):
        LinkParams(1.0, 1.5, 0.4, 0.2, float("nan"))
