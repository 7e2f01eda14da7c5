"""Admittance (eq. 16): steady state, exact discretisation, continuity under changes."""

from __future__ import annotations

import numpy as np
import pytest

from exoctl.core.admittance import Admittance, AdmittanceParams, zoh_discretise


def settle(adm: Admittance, tau, seconds: float):
    desired = (0.1, 0.4, 0.0, 0.0, 0.0, 0.0)
    out = None
    for _ in range(int(round(seconds / adm.dt_s))):
        out = adm.step(desired, tau)
    return out


@pytest.mark.parametrize("kd", [(100.0, 100.0), (40.0, 250.0)])
def test_constant_torque_settles_to_minus_tau_over_kd(kd) -> None:
    adm = Admittance(AdmittanceParams(kd=kd), 1e-3)
    tau = (3.0, -2.0)
    q_r = settle(adm, tau, 20.0)  # slowest pole: −2.1 rad/s for K_d = 40
    for j in (0, 1):
        assert adm.ef[j] == pytest.approx(-tau[j] / kd[j], rel=1e-9)
        assert q_r[j] == pytest.approx((0.1, 0.4)[j] + tau[j] / kd[j], rel=1e-9)  # q_r = q_d − e_f
        assert abs(adm.def_[j]) < 1e-9


@pytest.mark.parametrize(
    "md, bd, kd, dt",
    [
        (0.5, 20.0, 100.0, 1e-3),  # the shipped default: overdamped
        (2.0, 1.0, 500.0, 5e-3),  # underdamped, at the one-CPU rig's 200 Hz
        (0.5, 2 * (0.5 * 100.0) ** 0.5, 100.0, 1e-3),  # critically damped
        (10.0, 50.0, 5e3, 1e-2),  # a norm over 0.25: the series is scaled and squared
    ],
)
def test_zoh_discretisation_matches_fine_integration(md, bd, kd, dt) -> None:
    tau = 2.5
    f11, f12, f21, f22, g1, g2 = zoh_discretise(md, bd, kd, dt)
    x = np.array([0.01, -0.2])
    # RK4 at dt/1000 as reference
    y = x.copy()
    h = dt / 1000
    f = lambda v: np.array([v[1], (-tau - bd * v[1] - kd * v[0]) / md])
    for _ in range(1000):
        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    exact = np.array([f11 * x[0] + f12 * x[1] + g1 * tau, f21 * x[0] + f22 * x[1] + g2 * tau])
    assert exact == pytest.approx(y, abs=1e-12)


def test_stiff_parameters_stay_stable() -> None:
    # M_d tiny: a pole at −B/M = −20000 rad/s; explicit RK4 at 1 ms would blow up.
    adm = Admittance(AdmittanceParams(md=(1e-3, 1e-3), bd=(20.0, 20.0), kd=(100.0, 100.0)), 1e-3)
    settle(adm, (1.0, 1.0), 5.0)  # the slow pole is −K/B = −5 rad/s
    assert adm.ef == pytest.approx([-0.01, -0.01], rel=1e-9)


def test_parameter_change_keeps_the_reference_continuous() -> None:
    adm = Admittance(AdmittanceParams(), 1e-3)
    desired = (0.1, 0.4, 0.05, -0.02, 0.0, 0.0)
    for _ in range(300):
        last = adm.step(desired, (4.0, 2.0))
    adm.set_params(AdmittanceParams(md=(0.2, 0.2), bd=(5.0, 5.0), kd=(20.0, 300.0)))
    nxt = adm.step(desired, (4.0, 2.0))
    # one period later q_r moved by about q̇_r·dt, not by a jump
    for j in (0, 1):
        assert abs(nxt[j] - last[j]) < 2e-3 * 1e-3 * 1e3
        assert abs(nxt[j + 2] - last[j + 2]) < 0.1


def test_zero_torque_relaxes_the_correction_to_zero() -> None:
    adm = Admittance(AdmittanceParams(), 1e-3)
    settle(adm, (5.0, 5.0), 2.0)
    assert abs(adm.ef[0]) > 0.04
    settle(adm, (0.0, 0.0), 3.0)
    assert max(abs(v) for v in adm.ef) < 1e-6


@pytest.mark.parametrize(
    "bad", [dict(kd=(0.0, 1.0)), dict(md=(-1.0, 1.0)), dict(bd=(float("nan"), 1.0)), dict(kd=(float("inf"), 1.0))]
)
def test_non_positive_or_non_finite_parameters_are_refused(bad) -> None:
    with pytest.raises(ValueError):
        AdmittanceParams(**bad)
