"""The gait: eq. 31 at golden instants, smooth scaling, smooth starts and stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exoctl.core.gait import PAPER_HIP, PAPER_KNEE, GaitGenerator
from exoctl.core.smooth import SmoothSetpoint


def eq31(t: float) -> tuple[float, float]:
    """Eq. 31 transcribed literally from the paper (an independent implementation)."""
    c, s = math.cos, math.sin
    hip = (
        0.08335
        + 0.002038 * c(0.2174 * t)
        - 0.008812 * s(0.2174 * t)
        + 0.04158 * c(0.4348 * t)
        + 0.004634 * s(0.4348 * t)
        + 0.04158 * c(0.6522 * t)
        + 0.004634 * s(0.6522 * t)
        - 0.1409 * c(0.8696 * t)
        + 0.1545 * s(0.8696 * t)
        + 0.04073 * c(1.087 * t)
        + 0.04348 * s(1.087 * t)
    )
    knee = (
        0.4202
        + 0.02816 * c(0.3142 * t)
        - 0.0415 * s(0.3142 * t)
        + 0.0939 * c(0.6284 * t)
        - 0.09252 * s(0.6284 * t)
        - 0.2007 * c(0.9426 * t)
        + 0.3199 * s(0.9426 * t)
        - 0.08075 * c(1.2568 * t)
        + 0.09316 * s(1.2568 * t)
        - 0.03518 * c(1.571 * t)
        + 0.2463 * s(1.571 * t)
    )
    return hip, knee


@pytest.mark.parametrize("t", [0.0, 0.5, 1.7, 5.0, 12.3, 19.99, 57.1, 600.0])
def test_gait_matches_eq31_at_golden_instants(t: float) -> None:
    gait = GaitGenerator()
    gait.walk_now(0.0)
    q1, q2, *_ = gait.evaluate(t)
    hip, knee = eq31(t)
    assert q1 == pytest.approx(hip, abs=1e-12)
    assert q2 == pytest.approx(knee, abs=1e-12)


def test_eq31_value_at_zero() -> None:
    # The constant plus all cosine coefficients.
    assert eq31(0.0)[0] == pytest.approx(0.08335 + 0.002038 + 0.04158 * 2 - 0.1409 + 0.04073)
    assert PAPER_HIP.evaluate(0.0)[0] == pytest.approx(0.068378, abs=1e-12)
    assert PAPER_KNEE.evaluate(0.0)[0] == pytest.approx(0.22563, abs=1e-12)


def numeric_derivatives(gait: GaitGenerator, t: float, h: float = 1e-5):
    a, b, c = gait.evaluate(t - h), gait.evaluate(t), gait.evaluate(t + h)
    vel = [(c[j] - a[j]) / (2 * h) for j in (0, 1)]
    acc = [(c[j + 2] - a[j + 2]) / (2 * h) for j in (0, 1)]
    return b, vel, acc


@pytest.mark.parametrize("t", [0.3, 4.2, 9.9, 15.5])
def test_analytic_derivatives_match_finite_differences(t: float) -> None:
    gait = GaitGenerator()
    gait.walk_now(0.0)
    # Changes are made "now" (time runs forward), so only those before t apply.
    if t > 3.0:
        gait.set_speed(3.0, 1.4)  # mid-transition at 4.2 (transition 2 s)
    if t > 3.5:
        gait.set_amplitude(3.5, 0.7)
    b, vel, acc = numeric_derivatives(gait, t)
    assert b[2:4] == pytest.approx(vel, abs=1e-7)
    assert b[4:6] == pytest.approx(acc, abs=1e-5)


def jump(gait: GaitGenerator, t: float, eps: float = 1e-9) -> np.ndarray:
    return np.abs(np.array(gait.evaluate(t + eps)) - np.array(gait.evaluate(t - eps)))


def test_speed_and_amplitude_changes_keep_q_and_qdot_continuous() -> None:
    gait = GaitGenerator(transition_s=2.0)
    gait.walk_now(0.0)
    changes = [(2.0, "speed", 1.6), (3.1, "amplitude", 0.5), (3.6, "speed", 0.6), (8.0, "amplitude", 1.3)]
    for t, what, value in changes:
        before = gait.evaluate(t)
        (gait.set_speed if what == "speed" else gait.set_amplitude)(t, value)
        after = gait.evaluate(t)
        assert np.max(np.abs(np.array(after[:4]) - np.array(before[:4]))) < 1e-12, (t, what)
    # No jumps anywhere over the run (at 1 ms, |Δq| bounded by q̇·dt and |Δq̇| by q̈·dt).
    ts = np.arange(0.0, 14.0, 1e-3)
    traj = np.array([gait.evaluate(float(t)) for t in ts])
    dq = np.abs(np.diff(traj[:, 0:2], axis=0))
    ddq = np.abs(np.diff(traj[:, 2:4], axis=0))
    assert dq.max() < 3.0 * 1e-3  # |q̇| < 3 rad/s
    assert ddq.max() < 10.0 * 1e-3  # |q̈| < 10 rad/s²


def test_speed_change_changes_cadence() -> None:
    gait = GaitGenerator(transition_s=1.0)
    gait.walk_now(0.0)
    gait.set_speed(1.0, 2.0)
    assert gait.pattern.phase_s(10.0) - gait.pattern.phase_s(5.0) == pytest.approx(10.0, rel=1e-12)
    gait.set_amplitude(10.0, 0.0)
    q1, q2, dq1, dq2, *_ = gait.evaluate(12.0)
    assert (q1, q2) == pytest.approx((PAPER_HIP.a0, PAPER_KNEE.a0), abs=1e-12)  # ROM 0: the mean pose
    assert (dq1, dq2) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_setpoint_quintic_reaches_target_and_integrates_exactly() -> None:
    sp = SmoothSetpoint(1.0, 2.0)
    sp.set_target(3.0, 1.0)
    assert sp.at(3.0) == (3.0, 0.0, 0.0)
    ts = np.linspace(0.0, 5.0, 200001)
    values = np.array([sp.at(float(t))[0] for t in ts])
    trapezoid = float(np.sum((values[1:] + values[:-1]) / 2) * (ts[1] - ts[0]))
    assert sp.integral(5.0) == pytest.approx(trapezoid, abs=1e-8)
    # A new target mid-transition: value, rate and acceleration continue.
    before = sp.at(1.7)
    sp.set_target(-1.0, 1.7)
    assert sp.at(1.7) == pytest.approx(before, abs=1e-12)


def test_start_blends_from_the_pose_and_stop_ends_standing() -> None:
    gait = GaitGenerator(start_s=3.0, stop_s=2.0, stand_rad=(0.0, 0.0))
    pose = (0.2, 0.6)
    gait.hold(pose)
    assert gait.evaluate(0.5) == (0.2, 0.6, 0.0, 0.0, 0.0, 0.0)
    gait.start(1.0, pose)
    q = gait.evaluate(1.0)
    assert q[:4] == pytest.approx((0.2, 0.6, 0.0, 0.0), abs=1e-12)
    assert gait.walking
    # After the blend the reference is the gait from its phase 0.
    q = gait.evaluate(4.5)
    hip, knee = eq31(3.5)
    assert q[:2] == pytest.approx((hip, knee), abs=1e-12)
    before = gait.evaluate(9.0)
    gait.stop(9.0)
    assert gait.evaluate(9.0)[:4] == pytest.approx(before[:4], abs=1e-12)
    assert not gait.walking
    assert gait.evaluate(11.0) == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert gait.settled(11.0)
    ts = np.arange(0.0, 12.0, 1e-3)
    traj = np.array([gait.evaluate(float(t)) for t in ts])
    assert np.abs(np.diff(traj[:, 0:2], axis=0)).max() < 2e-3
    assert np.abs(np.diff(traj[:, 2:4], axis=0)).max() < 1e-2


def test_stop_during_start_is_smooth() -> None:
    gait = GaitGenerator(start_s=3.0, stop_s=3.0)
    gait.start(0.0, (0.3, 0.9))
    before = gait.evaluate(1.2)
    gait.stop(1.2)
    assert gait.evaluate(1.2)[:4] == pytest.approx(before[:4], abs=1e-12)
    ts = np.arange(0.0, 5.0, 1e-3)
    traj = np.array([gait.evaluate(float(t)) for t in ts])
    assert np.abs(np.diff(traj[:, 2:4], axis=0)).max() < 1e-2
    assert traj[-1][:4] == pytest.approx((0.0, 0.0, 0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_speed_is_refused(bad: float) -> None:
    gait = GaitGenerator()
    with pytest.raises(ValueError, match="speed"):
        gait.set_speed(0.0, bad)
