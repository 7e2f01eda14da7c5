"""What the patient did: the stride meter (core/strides.py) on known gaits and known patients."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exoctl.core.gait import PAPER_HIP, GaitGenerator
from exoctl.core.model import EXO_PARAMS
from exoctl.core.patient import PaperEq33, Resist, no_torque
from exoctl.core.strides import STANCE_FRACTION, SessionMeter
from exoctl.sim.offline import SimRecord, SimSettings, simulate

CYCLE_S = PAPER_HIP.cycle_s  # 28.9 s: a gait cycle of the paper's gait at speed 1
DT = 0.01


def feed(meter: SessionMeter, t_s, cycles, q=None, tau=None, dq=None, valid=True, driving=True) -> list:
    """Rows of a one- or two-leg robot with the same signals on every joint."""
    n = len(meter.joints)
    out = []
    for i, t in enumerate(t_s):
        c = cycles[i]
        cs = c if isinstance(c, tuple) else (c,) * n
        qi = (q[i] if q is not None else 0.0,) * n
        di = (dq[i] if dq is not None else 0.0,) * n
        ti = (tau[i] if tau is not None else 0.0,) * n
        d = driving[i] if isinstance(driving, (list, np.ndarray)) else driving
        out += meter.add(t, d, valid, cs, qi, qi, qi, di, ti)
    return out


def test_the_stride_count_is_exact_over_n_cycles_and_a_part() -> None:
    """4.6 cycles of the gait: 4 strides, each exactly one cycle long; the 0.6 under way is not one."""
    m = SessionMeter(("hip", "knee"), DT)
    t = np.arange(0.0, 4.6 * CYCLE_S, DT)
    done = feed(m, t, t / CYCLE_S)
    assert len(done) == 4 == m.totals()["steps"]
    assert [s.index for s in done] == [1, 2, 3, 4]
    for s in done:
        assert s.duration_s == pytest.approx(CYCLE_S, abs=DT)
    assert m.totals()["cadence_per_min"] == pytest.approx(60.0 / CYCLE_S, rel=1e-3)
    assert m.walk_time_s == pytest.approx(t[-1], abs=DT)


def test_a_leg_half_a_cycle_behind_counts_from_its_first_whole_cycle() -> None:
    """Two legs, the right 0.5 cycles behind (it starts at phase -0.5): in 3.2 cycles the left
    completes 3 strides, the right 2 (its first half cycle was not a whole stride)."""
    m = SessionMeter(("left_hip", "left_knee", "right_hip", "right_knee"), DT)
    t = np.arange(0.0, 3.2 * CYCLE_S, DT)
    c = t / CYCLE_S
    done = feed(m, t, [(x, x, x - 0.5, x - 0.5) for x in c])
    assert [s.leg for s in done].count("left") == 3
    assert [s.leg for s in done].count("right") == 2
    assert m.totals()["steps"] == 5
    assert m.totals()["cadence_per_min"] == pytest.approx(2 * 60.0 / CYCLE_S, rel=1e-3)  # both legs' steps


def test_a_pause_is_not_a_stride_and_a_stop_drops_the_stride_under_way() -> None:
    m = SessionMeter(("hip", "knee"), DT)
    t = np.arange(0.0, 2.5 * CYCLE_S, DT)
    c = t / CYCLE_S
    c = np.where((t > 10.0) & (t < 12.0), 10.0 / CYCLE_S, np.where(t >= 12.0, c - 2.0 / CYCLE_S, c))  # 2 s stale
    c = np.where(t > 2.2 * CYCLE_S, math.nan, c)  # stopped at 2.2 cycles of clock time
    done = feed(m, t, list(c))
    assert len(done) == 2  # [0, 1) and [1, 2); the stop came 0.13 cycles into the third
    assert done[0].duration_s == pytest.approx(CYCLE_S + 2.0, abs=DT)  # the pause is in its clock time


def test_the_session_ends_when_the_controller_no_longer_drives() -> None:
    m = SessionMeter(("hip", "knee"), DT)
    t = np.arange(0.0, 20.0, DT)
    c = [x / CYCLE_S if x < 10.0 else math.nan for x in t]
    driving = [x < 15.0 for x in t]  # stop blend and hold until 15 s, then idle
    tau = [1.0] * len(t)
    dq = [0.5] * len(t)
    feed(m, t, c, tau=tau, dq=dq, driving=driving)
    assert m.ended and m.end_t_s == pytest.approx(15.0, abs=DT)
    assert m.walk_time_s == pytest.approx(10.0, abs=2 * DT)  # time on the gait
    # the patient's work counts while the controller drives (the stop's blend and hold too)
    assert m.work_j[0] == pytest.approx(1.0 * 0.5 * 15.0, rel=1e-3)


def test_work_stance_swing_and_range_of_one_stride_are_what_the_rows_say() -> None:
    """τ̂ = 2 N·m in stance and 1 in swing, q̇ = 0.3 rad/s, q a sine of 0.4 rad amplitude: the
    stride's work is ∫ τ q̇ dt and its means and range are the rows'."""
    m = SessionMeter(("hip", "knee"), DT)
    t = np.arange(0.0, 1.01 * CYCLE_S, DT)
    c = t / CYCLE_S
    frac = c % 1.0
    tau = np.where(frac < STANCE_FRACTION, 2.0, 1.0)
    dq = np.full_like(t, 0.3)
    q = 0.4 * np.sin(2 * np.pi * c)
    (s,) = feed(m, t, list(c), q=list(q), tau=list(tau), dq=list(dq))
    expected = 0.3 * (2.0 * STANCE_FRACTION + 1.0 * (1 - STANCE_FRACTION)) * CYCLE_S
    assert s.work_j[0] == pytest.approx(expected, rel=2e-3)
    assert s.mean_abs_tau_stance_nm[0] == pytest.approx(2.0)
    assert s.mean_abs_tau_swing_nm[0] == pytest.approx(1.0)
    assert s.rom_rad[0] == pytest.approx(0.8, abs=1e-3)


def test_an_invalid_estimate_is_not_participation() -> None:
    m = SessionMeter(("hip", "knee"), DT)
    t = np.arange(0.0, 1.2 * CYCLE_S, DT)
    (s,) = feed(m, t, list(t / CYCLE_S), tau=[5.0] * len(t), dq=[1.0] * len(t), valid=False)
    assert s.work_j == [0.0, 0.0] and m.work_j == [0.0, 0.0]
    assert s.mean_abs_tau_stance_nm == [None, None] and s.valid_fraction == 0.0


# -- against a known patient: the offline closed loop (SHESO → admittance → ASMC) -----------------------
def run_meter(rec: SimRecord) -> SessionMeter:
    """The meter over an offline run, the SHESO estimate against the patient's true torque."""
    m = SessionMeter(("hip", "knee"), 1e-3, truth=True)
    est = rec.estimates_nm["sheso"]
    valid_from_s = 0.5  # the observer's own settling (the daemon's estimate_valid waits likewise)
    for i in range(len(rec.t_s)):
        c = float(rec.gait_cycles[i])
        m.add(
            float(rec.t_s[i]),
            True,
            rec.t_s[i] >= valid_from_s,
            (c, c),
            tuple(rec.q[i]),
            tuple(rec.q_d[i]),
            tuple(rec.q_r[i]),
            tuple(rec.dq[i]),
            tuple(est[i]),
            tuple(rec.tau_ext_nm[i]),
            tuple(rec.dq[i]),
        )
    return m


@pytest.fixture(scope="module")
def runs() -> dict[str, SessionMeter]:
    """Three offline walks of a whole gait cycle (seconds: the tests on them are slow)."""
    settings = SimSettings(EXO_PARAMS, duration_s=31.0)  # one whole gait cycle and a little
    patients = {"none": no_torque, "eq33": PaperEq33(start_s=5.0), "resist": Resist(start_s=5.0)}
    return {k: run_meter(simulate(settings, p, "asmc", ("sheso",), True)) for k, p in patients.items()}


@pytest.mark.slow
def test_no_patient_takes_no_part(runs) -> None:
    m = runs["none"]
    assert m.totals()["steps"] == 1
    for w in m.work_j:
        assert abs(w) < 0.05, m.work_j


@pytest.mark.slow
def test_the_eq33_patients_participation_is_the_truths_within_20_percent(runs) -> None:
    m = runs["eq33"]
    (s,) = m.strides
    for est, true in ((m.work_j, m.work_truth_j), (s.work_j, s.work_truth_j)):
        for j in (0, 1):
            assert abs(est[j] - true[j]) <= max(0.2 * abs(true[j]), 0.05), (est, true)
    assert max(abs(w) for w in m.work_truth_j) > 1.0  # a patient who does take part


@pytest.mark.slow
def test_a_resisting_patient_shows_negative_participation(runs) -> None:
    m = runs["resist"]
    for j in (0, 1):
        assert m.work_truth_j[j] < -0.5
        assert m.work_j[j] < 0.0
        assert abs(m.work_j[j] - m.work_truth_j[j]) <= 0.2 * abs(m.work_truth_j[j]), (m.work_j, m.work_truth_j)


def test_the_gait_generator_reports_its_cycles() -> None:
    g = GaitGenerator(speed=2.0, phase_offset=0.5)
    assert math.isnan(g.cycles())
    g.start(0.0, (0.0, 0.0))
    g.evaluate(0.0)
    assert g.cycles() == pytest.approx(-0.5)
    g.evaluate(CYCLE_S)  # speed 2: two cycles in CYCLE_S
    assert g.cycles() == pytest.approx(1.5, abs=1e-6)
    g.stop(CYCLE_S)
    assert math.isnan(g.cycles())


def test_a_leg_held_after_a_fault_begins_no_session() -> None:
    """After a fault the gait may keep its phase while the controller drives nothing: no
    session begins there (measured in CI: one a cycle, each its own page, until memory ran out)."""
    m = SessionMeter(("hip", "knee"), DT)
    t = np.arange(0.0, 3.0, DT)
    feed(m, t, list(t / CYCLE_S), driving=False)
    assert not m.started and m.rows == 0
