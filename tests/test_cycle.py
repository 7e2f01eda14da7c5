"""The daemon's cycle in-process: the real ControlCore and MotorClient against the
emulator's real drivers, plant and patient (firmware_sim/inproc.py), on a virtual
clock. Every fault, stop and restart sequence, deterministic, a few seconds each,
and on any host (one CPU included)."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest
from conftest import CONFIG

from exoctl.config.settings import load_config
from exoctl.core.modes import Request
from exoctl.engine.cycle import Reading
from exoctl.wire.protocol import AK80_9, TorqueEncoder, lsb
from firmware_sim.inproc import InProcessRig

T_LSB = lsb(-18.0, 18.0, 12)
VMAX = np.array([4.0, 6.0])  # the shipped velocity limits (hip, knee)


def rig_for(tmp_path, *sim_sets: str, overlay: str = "") -> InProcessRig:
    paths = [CONFIG]
    if overlay:
        extra = tmp_path / "overlay.toml"
        extra.write_text(overlay)
        paths.append(extra)
    rig = InProcessRig(load_config(paths), list(sim_sets))
    rig.handshake()
    return rig


def start(t: float = 0.0, mode: str | None = None) -> dict[float, list[Request]]:
    return {t: [Request("start", mode, "test", 1)]}


def modes(rig: InProcessRig) -> np.ndarray:
    return np.array(rig.trace.rows["mode"])


def faults(rig: InProcessRig) -> list[str]:
    return [e for _, e in rig.trace.events if "→ fault" in e or "→ estop" in e]


# -- late cycles -------------------------------------------------------------------------------------
def jittery(seed: int):
    rng = random.Random(seed)
    return lambda k, t: rng.uniform(2e-3, 5e-3) if rng.random() < 0.3 else 0.0


@pytest.mark.slow
def test_late_cycles_do_not_become_a_velocity_fault(tmp_path) -> None:
    """30 % of the cycles woken 2-5 ms late (a busy host without real-time scheduling):
    the observer integrates over the replies' real arrival times, the feedback gain's
    ceiling follows the measured interval, and the walk goes on."""
    rig = rig_for(tmp_path, "patient.scenario=paper-eq33")
    rig.run(12.0, start(), lateness=jittery(1))
    assert faults(rig) == []
    w = modes(rig) == "active"
    assert w.sum() > 3000
    assert (np.abs(rig.trace.array("plant_dq")).max(axis=0) < 0.4 * VMAX).all()
    err = rig.trace.array("q_r")[w] - rig.trace.array("q")[w]
    # softer (the gain ceiling falls to ~T/5 ms) but far from the 0.2 rad tracking limit
    assert (np.sqrt(np.mean(err**2, axis=0)) < 0.1).all() and (np.abs(err).max(axis=0) < 0.2).all()
    assert rig.core.gain_scale < 1.0 or min(rig.core._interval_peak_s, 1.0) > rig.period_s


@pytest.mark.slow
def test_without_the_gain_schedule_the_same_jitter_faults(tmp_path) -> None:
    """The remedy above is what holds it: with the ceiling fixed for the nominal period
    the same late cycles drive the light knee unstable."""
    rig = rig_for(tmp_path, "patient.scenario=paper-eq33")
    rig.core._gain_scale = lambda now_ns, age_s: 1.0  # type: ignore[method-assign]
    rig.run(12.0, start(), lateness=jittery(1))
    assert any("velocity limit" in f for f in faults(rig)), faults(rig)


@pytest.mark.slow
def test_a_pause_longer_than_the_drivers_watchdog_is_no_fault_and_no_spike(tmp_path) -> None:
    """The loop not scheduled for 30 ms every 0.5 s: the drivers' 25 ms watchdog cuts the
    torque meanwhile; the leg sags and is caught, under half its velocity limit."""
    rig = rig_for(tmp_path, "patient.scenario=paper-eq33")
    rig.run(8.0, start(), lateness=lambda k, t: 30e-3 if k % 500 == 250 else 0.0)
    assert faults(rig) == []
    assert (np.abs(rig.trace.array("plant_dq")).max(axis=0) < 0.7 * VMAX).all()


# -- replies that come back later than a period ----------------------------------------------------
def racing_replies(tmp_path, seed: int) -> InProcessRig:
    """Frames arrive 1 ms after their cycle (the daemon's work before it sends, a busy
    host), replies 0.6-1.2 ms later still: each cycle gets none, one or two (as on the
    shared host, where both motors' replies were in time in only 44-80 % of the cycles
    of six walks)."""
    rig = InProcessRig(load_config([CONFIG]), ["patient.scenario=none"], latency_s=1e-3)
    rig.handshake()
    rng = random.Random(seed)
    rig.bus.reply_delay = lambda: rng.uniform(0.6e-3, 1.2e-3)
    return rig


@pytest.mark.slow
def test_replies_later_than_a_period_are_each_matched_to_their_frame_and_integrated(tmp_path) -> None:
    rig = racing_replies(tmp_path, 2)
    counts: list[int] = []
    take = rig.motors.take_measurements

    def counted():
        m = take()
        counts.append(len(m))
        return m

    rig.motors.take_measurements = counted  # type: ignore[method-assign]
    rig.run(6.0, start())
    per_cycle = np.bincount(counts, minlength=3)
    assert per_cycle[0] > 1000 and per_cycle[2] > 1000  # the race: cycles with none, and with two
    assert faults(rig) == []
    # as calm as with replies inside the period (0.24 / 0.67 rad/s: the gait's own peak)
    assert (np.abs(rig.trace.array("plant_dq")).max(axis=0) < [0.3, 0.75]).all()
    est = rig.trace.array("tau_hat")[modes(rig) == "active"][500:]
    assert (np.sqrt(np.mean(est**2, axis=0)) < 0.15).all()  # no patient: the estimate stays near 0


@pytest.mark.slow
def test_with_only_the_latest_reply_per_cycle_the_same_race_faults(tmp_path) -> None:
    """What the test above holds against: the observer told one reply per cycle (the
    latest, over the whole interval, with its torque) reads the mis-timed motion as a
    push, and the light knee goes unstable (measured: 3 of 4 seeds fault)."""
    rig = racing_replies(tmp_path, 2)
    take = rig.motors.take_measurements
    rig.motors.take_measurements = lambda: take()[-1:]  # type: ignore[method-assign]
    rig.run(6.0, start())
    assert any("velocity limit: knee" in f for f in faults(rig)), faults(rig)


def test_a_reply_is_matched_to_the_oldest_unanswered_frame_and_lost_frames_are_dropped() -> None:
    from exoctl.wire.motors import MAX_REPLY_LATENCY_NS, MotorChannel

    ch = MotorChannel(load_config([CONFIG]).motors[0], AK80_9)
    ms = 1_000_000
    ch.sends.extend([(1, 0), (2, 1 * ms)])
    assert ch.answered(1 * ms + 300_000) == (1, 0)  # after frame 2 left, it still answers frame 1
    assert ch.answered(1 * ms + 400_000) == (2, 1 * ms)
    assert ch.answered(1 * ms + 500_000) == (-1, 1 * ms + 500_000)  # no frame left to answer
    ch.sends.extend([(3, 2 * ms), (4, 3 * ms), (5, 9 * ms)])
    # frames 3 and 4 unanswered for over MAX_REPLY_LATENCY_NS: lost, the reply answers 5
    assert ch.answered(9 * ms + MAX_REPLY_LATENCY_NS // 2) == (5, 9 * ms)
    assert not ch.sends


def test_measurements_pair_the_motors_replies_by_round() -> None:
    from exoctl.wire.motors import MotorClient, Sample

    class NoBus:
        def fileno(self) -> int:
            raise OSError

    cfg = load_config([CONFIG])
    mc = MotorClient(NoBus(), cfg.motors, cfg.motor_limits)  # type: ignore[arg-type]
    hip, knee = mc.ordered
    for seq in (1, 2, 3, 4):
        hip.samples.append(Sample(seq, seq * 1000, 0.1 * seq, 0.0, 1.0))
    for seq in (1, 3):  # the knee's reply to round 2 was lost; to round 4 still on its way
        knee.samples.append(Sample(seq, seq * 1000 + 80, -0.1 * seq, 0.0, 2.0))
    got = mc.take_measurements()
    assert [(m.seq, m.sampled_ns) for m in got] == [(1, 1000), (3, 3000)]
    assert got[1].q_rad == (pytest.approx(0.3), pytest.approx(-0.3)) and got[1].torque_nm == (1.0, 2.0)
    assert [s.seq for s in hip.samples] == [4] and not knee.samples  # round 4 waits for the knee
    knee.samples.append(Sample(4, 4080, -0.4, 0.0, 2.0))
    assert [m.seq for m in mc.take_measurements()] == [4]


# -- stops (issue 13) --------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_stop_while_the_patient_pushes_holds_standing_without_a_fault(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=paper-eq33", 'patient.options={"start_s": 1.0}')
    rig.run(14.0, {**start(), 6.0: [Request("stop", None, "test", 2)]})
    m = modes(rig)
    assert faults(rig) == [] and "holding" in m and m[-1] == "holding"
    hold = m == "holding"
    est = rig.trace.array("tau_hat")[hold]
    truth = rig.trace.array("truth_tau")[hold]
    assert np.abs(truth).max() > 2.0  # eq. 33 is pushing all along
    valid = rig.trace.array("valid")[hold]
    assert valid.mean() > 0.95 and np.sqrt(np.mean((est[valid] - truth[valid]) ** 2)) < 0.5
    q = rig.trace.array("q")[hold]
    assert np.abs(q).max() < 0.1  # standing (stand_rad = 0, 0), reshaped a little by the admittance
    assert "holding until the patient's torque" in rig.core.machine.note


@pytest.mark.slow
def test_the_push_ends_then_it_releases_within_the_configured_time(tmp_path) -> None:
    rig = rig_for(
        tmp_path, "patient.scenario=step", 'patient.options={"torque_nm": [2.0, 2.5], "start_s": 1.0, "end_s": 9.0}'
    )
    rig.run(12.0, {**start(), 4.0: [Request("stop", None, "test", 2)]})
    m = modes(rig)
    t = rig.trace.array("t_s")
    assert faults(rig) == []
    held = t[m == "holding"]
    assert held.min() < 8.0 and m[-1] == "idle"  # held while pushed; released after
    t_release = t[np.flatnonzero((m[:-1] == "holding") & (m[1:] == "idle"))[0] + 1]
    c = rig.cfg
    # the push ends at 9 s (session time, ~loop time here): the estimate falls, stays under
    # the threshold for release_after_s, then the ramp
    assert 9.0 < t_release < 9.0 + 0.3 + c.stop.release_after_s + c.safety.ramp_down_s + 0.1, t_release
    idle = m == "idle"
    kd = rig.trace.array("kd_sent")[idle]
    assert (kd == np.array(c.safety.damping_nms_per_rad)).all()  # released into damping
    assert np.abs(rig.trace.array("tau_sent")[idle]).max() <= T_LSB


@pytest.mark.slow
def test_stop_release_damps_a_leg_the_patient_still_pushes(tmp_path) -> None:
    """`exoctl stop --release` with eq. 33 pushing: into the drivers' damping, the leg
    moves under the patient's torque but stays under its velocity limit; no fault."""
    rig = rig_for(tmp_path, "patient.scenario=paper-eq33", 'patient.options={"start_s": 1.0}')
    rig.run(16.0, {**start(), 5.0: [Request("stop", {"release": True}, "therapist", 2)]})
    m = modes(rig)
    assert faults(rig) == [] and m[-1] == "idle"
    after = m == "idle"
    after[: np.flatnonzero(m == "stopping")[0]] = False
    dq = rig.trace.array("plant_dq")[after]
    assert len(dq) > 5000 and np.abs(dq).max() > 0.05  # it does move (damped, not held)
    assert (np.abs(dq).max(axis=0) < 0.6 * VMAX).all(), np.abs(dq).max(axis=0)
    assert not rig.trace.array("valid")[after].any()  # torque off: no estimate


@pytest.mark.slow
def test_a_fault_is_a_damped_fall_and_the_estimate_is_invalid_from_its_first_cycle(tmp_path) -> None:
    rig = rig_for(
        tmp_path,
        "patient.scenario=paper-eq33",
        'patient.options={"start_s": 1.0}',
        overlay="[safety]\nposition_max_rad = [0.9, 0.5]\n",
    )
    rig.run(10.0, start())
    m = modes(rig)
    f = faults(rig)
    assert f and "position limit: knee" in f[0]
    first = int(np.flatnonzero(m == "fault")[0])
    valid = rig.trace.array("valid")
    assert valid[first - 50 : first].any() and not valid[first:].any()
    kd = rig.trace.array("kd_sent")[first:]
    assert (kd == np.array(rig.cfg.safety.damping_nms_per_rad)).all()
    assert np.abs(rig.trace.array("tau_sent")[first:]).max() <= T_LSB
    dq = rig.trace.array("plant_dq")[first:]
    assert (np.abs(dq).max(axis=0) < 0.6 * VMAX).all(), np.abs(dq).max(axis=0)  # pushed, damped
    q = rig.trace.array("plant_q")[first:]
    assert np.abs(q).max() < 2.1  # the end stops, never the encoder's ±12.5 rad


@pytest.mark.slow
def test_shutdown_with_a_patient_who_never_relaxes_ends_within_its_bound(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=step", 'patient.options={"torque_nm": [2.0, 2.5], "start_s": 1.0}')
    rig.run(20.0, {**start(), 4.0: [Request("shutdown", None, "SIGTERM", 2)]})
    t = rig.trace.array("t_s")
    last = rig.trace.rows
    assert faults(rig) == []
    c = rig.cfg
    bound = 4.0 + c.gait.stop_s + c.stop.shutdown_hold_s + c.safety.ramp_down_s
    assert t[-1] == pytest.approx(bound, abs=0.2), t[-1]
    assert any("still pushing" in e for _, e in rig.trace.events)
    assert np.abs(last["tau_sent"][-1]).max() <= T_LSB and max(last["kd_sent"][-1]) > 0  # damping last


@pytest.mark.slow
def test_estop_sends_no_torque_from_its_first_cycle_and_latches(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=none")
    rig.run(6.0, {**start(), 4.0: [Request("estop", None, "therapist", 2)], 5.0: [Request("start", None, "x", 3)]})
    m = modes(rig)
    first = int(np.flatnonzero(m == "estop")[0])
    tau = rig.trace.array("tau_sent")
    assert np.abs(tau[first - 20 : first]).max() > 0.05 and np.abs(tau[first:]).max() <= T_LSB
    assert (rig.trace.array("kd_sent")[first:] == np.array(rig.cfg.safety.damping_nms_per_rad)).all()
    answers = dict(rig.trace.answers)
    assert answers[2]["ok"] and not answers[3]["ok"] and "reset first" in answers[3]["error"]


# -- drivers that restart (issue 14) -----------------------------------------------------------------
@pytest.mark.slow
def test_a_driver_dropping_out_of_motor_mode_while_walking_faults_within_20_cycles(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=paper-eq33", 'faults.restarts=[{"motor": 2, "at_s": 6.0, "gap_ms": 0.0}]')
    rig.run(8.0, start())
    f = faults(rig)
    assert f and "limp motor: knee motor 2" in f[0], f
    t = rig.trace.array("t_s")
    m = modes(rig)
    first = int(np.flatnonzero(m == "fault")[0])
    t_drop = 6.0 + rig.emulator.session_t0_s - rig.t0_ns * 1e-9 + rig.period_s  # loop time of the restart
    drop = int(np.searchsorted(t, t_drop))
    assert 0 < first - drop <= 20, first - drop
    k_hat = rig.trace.array("k_hat")[:, 1]
    assert abs(k_hat[first] - k_hat[drop]) < 0.01  # no wind-up while the torque did not act
    assert not rig.core.drivers.motor_mode[1] and rig.core.drivers.motor_mode[0]
    # active or passive with a motor that applies no torque: under 20 ms
    assert (first - drop) * rig.period_s <= 0.020


@pytest.mark.slow
def test_after_a_restart_reset_enters_motor_mode_again_and_a_start_walks(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=none", 'faults.restarts=[{"motor": 2, "at_s": 5.0, "gap_ms": 80.0}]')
    rig.run(9.0, {**start(), 7.0: [Request("reset", None, "test", 2)], 8.0: [Request("start", None, "test", 3)]})
    f = faults(rig)
    assert f and "feedback timeout: knee" in f[0]
    answers = dict(rig.trace.answers)
    assert answers[2]["ok"] and answers[2]["note"] == "motor mode entered", answers
    assert answers[3]["ok"] and modes(rig)[-1] == "active"
    rig.run(6.0)
    m = modes(rig)
    walk = np.flatnonzero(m == "active")
    walk = walk[walk > np.flatnonzero(m == "idle")[-1]]
    err = rig.trace.array("q_r")[walk] - rig.trace.array("q")[walk]
    assert np.sqrt(np.mean(err**2, axis=0)).max() < 0.005  # the usual tracking
    assert rig.emulator.drivers[2].enabled


@pytest.mark.slow
def test_a_start_is_refused_while_a_driver_is_out_of_motor_mode_and_it_gets_no_torque(tmp_path) -> None:
    """A driver restarts while the daemon is idle: taken as out of motor mode, sent only
    all-zero frames, a start refused with the fix named; `reset` enters motor mode."""
    rig = rig_for(tmp_path, "patient.scenario=none", 'faults.restarts=[{"motor": 2, "at_s": 0.5, "gap_ms": 50.0}]')
    sent: list[tuple[int, bytes]] = []
    send = rig.bus.host.send

    def spy(arbitration_id: int, data: bytes) -> bool:
        sent.append((arbitration_id, bytes(data)))
        return send(arbitration_id, data)

    rig.bus.host.send = spy  # type: ignore[method-assign]
    rig.run(2.0, {1.5: [Request("start", None, "test", 1)]})
    answers = dict(rig.trace.answers)
    assert answers[1] == {"ok": False, "mode": "idle", "error": "knee motor 2 is not in motor mode: run exoctl reset"}
    assert faults(rig) == []  # idle: nothing was driven, nothing to latch
    zero = TorqueEncoder(AK80_9).zero
    to_knee = [d for i, d in sent if i == 2]
    since = to_knee[-1000:]
    assert since and all(d == zero for d in since)  # no torque, no damping to a driver we do not know
    status = rig.core.state()
    assert status["drivers"]["knee"]["motor_mode"] is False and "silent" in status["drivers"]["knee"]["why"]
    sent.clear()
    rig.run(
        2.0,
        {
            rig.k * rig.period_s: [Request("reset", None, "test", 2)],
            rig.k * rig.period_s + 1.0: [Request("start", None, "test", 3)],
        },
    )
    answers = dict(rig.trace.answers)
    assert answers[2]["ok"] and answers[3]["ok"]
    assert any(d == bytes([0xFF] * 7 + [0xFC]) for i, d in sent if i == 2)
    assert rig.emulator.drivers[2].enabled


@pytest.mark.slow
def test_overruns_in_a_row_fault_the_walk(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=none")
    rig.run(3.0, start())
    out = rig.core.update(
        Reading(
            rig.k * rig.period_s,
            rig.clock.ns,
            [c.feedback for c in rig.motors.ordered],
            [0.0, 0.0],
            [0.5, 0.5],
            overrun_streak=rig.cfg.loop.max_consecutive_overruns,
        )
    )
    assert out.mode.value == "fault" and "loop overrun" in rig.core.machine.fault.cause


@pytest.mark.slow
def test_dropped_replies_make_the_models_wait_not_fault(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=paper-eq33", "faults.drop_fraction=0.1")
    rig.run(10.0, start())
    assert faults(rig) == []
    w = modes(rig) == "active"
    err = rig.trace.array("q_r")[w] - rig.trace.array("q")[w]
    assert np.sqrt(np.mean(err**2, axis=0)).max() < 0.006
    assert rig.emulator.faults.counts["replies_dropped"] > 1000


@pytest.mark.slow
def test_a_live_parameter_set_applies_between_cycles_without_a_jump(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=step", 'patient.options={"torque_nm": [0.0, 2.0], "start_s": 1.0}')
    rig.run(6.0, start())
    new = rig.core.params
    from exoctl.config.params import apply_changes

    changed = apply_changes(new, {"admittance.kd": [100.0, 50.0], "gait.speed": 1.2}, rig.cfg.safety)
    n0 = len(rig.trace.rows["q_r"])
    rig.run(6.0, {rig.k * rig.period_s: [Request("set", changed, "test", 9)]})
    answers = dict(rig.trace.answers)
    assert answers[9]["ok"] and answers[9]["changed"] == {"admittance.kd": [100.0, 50.0], "gait.speed": 1.2}
    q_r = rig.trace.array("q_r")[n0 - 5 :]
    assert np.abs(np.diff(q_r, axis=0)).max() < 0.002  # no jump in the reference
    assert json.dumps(rig.core.state()["params"])  # serialisable for the status


# -- the firmware's value ranges (issue 31) ------------------------------------------------------------
def wrong_table(tmp_path) -> str:
    """The AK80-9 as firmware with a ±25.64 rad/s velocity range has it (the host's is ±50)."""
    path = tmp_path / "motor_models_v1.toml"
    path.write_text(
        '["AK80-9"]\np_min_rad = -12.5\np_max_rad = 12.5\nv_min_radps = -25.64\nv_max_radps = 25.64\n'
        "t_min_nm = -18.0\nt_max_nm = 18.0\nkp_min = 0.0\nkp_max = 500.0\nkd_min = 0.0\nkd_max = 5.0\n"
        'source = "test: a firmware with another velocity range"\n'
    )
    return str(path)


@pytest.mark.slow
def test_a_host_with_the_wrong_firmware_table_faults_naming_it_in_the_first_seconds_of_a_walk(tmp_path) -> None:
    rig = rig_for(tmp_path, "patient.scenario=none", f"motor_models={wrong_table(tmp_path)}")
    rig.run(8.0, start())
    f = faults(rig)
    assert f and "velocity range: knee motor 2 reports 1.9" in f[0] and "config/motor_models.toml" in f[0], f
    t = rig.trace.array("t_s")
    first = int(np.flatnonzero(modes(rig) == "fault")[0])
    assert t[first] < 6.0  # the start blend and a few seconds of walking: long before a stride (29 s)
    assert np.abs(rig.trace.array("tau_sent")[first:]).max() <= T_LSB


def test_the_velocity_check_passes_a_true_table_flags_a_wrong_one_and_waits_while_still() -> None:
    from exoctl.engine.safety import VelocityRangeCheck

    t = np.arange(0.0, 6.0, 0.001)
    q = 0.5 * np.sin(0.8 * t)
    dq = 0.4 * np.cos(0.8 * t)  # the true derivative
    lsb_q, lsb_v = lsb(-12.5, 12.5, 16), lsb(-50.0, 50.0, 12)
    qq, vq = np.floor(q / lsb_q) * lsb_q, np.floor(dq / lsb_v) * lsb_v  # as quantised as a reply
    for scale, wrong in ((1.0, False), (1.95, True), (0.51, True)):
        check = VelocityRangeCheck(("hip", "knee"), (1, 2))
        said = [v for k in range(len(t)) if (v := check.observe(1, t[k], qq[k], scale * vq[k])) is not None]
        assert bool(said) == wrong and check.checked[1] == (not wrong), (scale, said[:1])
        if wrong:  # the ratio it names, within the replies' quantisation (a floor: up to 1 LSB low)
            ratio = float(said[0].cause.split(" reports ")[1].split("×")[0])
            assert ratio == pytest.approx(scale, rel=0.06) and said[0].kind == "firmware", said[0]
    still = VelocityRangeCheck()
    assert all(still.observe(0, k * 0.001, 0.2, 0.0) is None for k in range(10_000)) and not still.checked[0]


def test_the_velocity_check_drops_an_interval_with_a_pause_in_it() -> None:
    """A host that pauses 50 ms every 60 ms: the clock runs on while the leg (the emulator
    frozen too) does not, so an interval over a pause shows half the reported velocity. None is
    taken: the joint stays undecided, never falsely judged."""
    from exoctl.engine.safety import VelocityRangeCheck

    check = VelocityRangeCheck()
    t_s, q, said = 0.0, 0.0, []
    for k in range(30_000):
        t_s += 0.001 + (0.05 if k % 60 == 30 else 0.0)
        q += 1.0 * 0.001  # the leg moves only while the host runs
        said.append(check.observe(1, t_s, q, 1.0))
    assert not any(said) and not check.checked[1]


# -- temperature (issue 31) ---------------------------------------------------------------------------
HEATING = ("patient.scenario=none", "driver.ambient_c=56", "driver.thermal_time_constant_s=5")


def test_the_thermal_guard_says_each_band_once_derates_linearly_and_blocks_a_hot_start() -> None:
    from exoctl.engine.safety import ThermalBand, ThermalGuard

    g = ThermalGuard(("hip", "knee"), (1, 2), (60.0, 60.0), (70.0, 70.0), (80.0, 80.0))
    said = [g.observe(0, t) for t in (55, 60, 59, 60, 59, 61, 70, 69, 68, 70, 75)]
    levels = [e[0] if e else None for e in said]
    assert levels == [None, "warning", None, None, None, None, "warning", None, None, None, None], said
    assert "hip motor 1 at 60 °C" in said[1][1] and "hip motor 1 at 70 °C" in said[6][1]  # type: ignore[index]
    assert g.band[0] == ThermalBand.DERATING and g.derating and g.hot() is None
    assert g.limit_nm(0, 15.0, 6.0) == pytest.approx(15.0 - 9.0 * 0.5)  # 75 °C: half way to the hold torque
    assert g.limit_nm(1, 15.0, 6.0) == 15.0  # the knee never said a temperature
    assert g.start_blocker() == "hip motor 1 at 75 °C: let it cool below 68 °C"
    stop = g.observe(0, 80)
    assert stop == ("error", "temperature: hip motor 1 at 80 °C reached its limit 80 °C: stopping safely")
    assert g.limit_nm(0, 15.0, 6.0) == 6.0 and g.limit_nm(0, 4.0, 6.0) == 4.0  # never above the set limit
    assert g.hot() == "hip motor 1 at 80 °C"
    assert g.observe(0, 79) is None and g.band[0] == ThermalBand.HOT  # within the hysteresis
    for t in (77, 66, 57):
        g.observe(0, t)
    assert g.band[0] == ThermalBand.OK and g.start_blocker() is None and not g.derating
    assert g.observe(0, 60) is not None  # OK again: a new rise is said again


@pytest.mark.slow
def test_a_motor_heating_through_its_bands_is_derated_then_stopped_safely_never_faulted(tmp_path) -> None:
    """The emulated drivers heat with their torque (ambient 56 °C, 5 s time constant): the hip
    passes its warning (60 °C) and derating (70 °C) bands, its torque clamped to the falling
    limit and no torque fault for it, and at 80 °C the walk stops by the hold → release path;
    a start is refused until it cools. Before: nothing until the driver's own cut-out."""
    rig = rig_for(
        tmp_path, *HEATING, "driver.thermal_c_per_nm2=4", overlay="[safety]\ntemperature_hold_nm = [4.0, 3.0]\n"
    )
    g = rig.core.drivers.thermal
    clamped = over = 0
    rig.cycle([Request("start", None, "test", 1)])
    for _ in range(60_000):
        out = rig.cycle()
        if out.mode.value == "idle":
            break
        assert out.result is not None
        if g.derating and out.mode.value in ("active", "stopping"):
            limit = g.limit_nm(0, 15.0, 4.0)
            over += abs(out.tau_nm[0]) > limit + 1e-9
            clamped += abs(out.result.tau_nm[0]) > limit
    events = [e for _, e in rig.trace.events]
    assert out.mode.value == "idle" and faults(rig) == [], faults(rig)
    assert over == 0 and clamped > 50, (over, clamped)  # the derated limit held, and it was needed
    temps = [e for e in events if e.startswith("temperature: hip motor 1 at ")]
    assert [int(e.split(" at ")[1].split(" °C")[0]) for e in temps] == [60, 70, 80], temps
    assert any("stop requested by exoctld (hip motor 1 at 80 °C)" in e for e in events), events
    assert any("holding → idle" in e for e in events), events
    rig.cycle([Request("start", None, "test", 2)])
    refused = [body for rid, body in rig.trace.answers if rid == 2]
    assert refused and not refused[0]["ok"] and "hip motor 1 at " in refused[0]["error"], refused
    assert "let it cool below 68 °C" in refused[0]["error"], refused


def test_the_temperature_byte_is_read_with_its_firmwares_offset(tmp_path) -> None:
    """Drivers that send T + 40: a host whose table says so reads 30 °C and walks; one whose
    table does not reads 70 °C and refuses the start, naming the motor and what it read."""
    shipped = (CONFIG.parent / "motor_models.toml").read_text()
    table = tmp_path / "motor_models_plus_40.toml"
    first = 'source = "CubeMars AK80-9'
    table.write_text(shipped.replace(first, f"temperature_offset_c = 40\n{first}", 1))
    assert table.read_text() != shipped
    for offset_known, read_c in ((True, 30), (False, 70)):
        overlay = f'motor_models = "{table}"\n' if offset_known else ""
        rig = rig_for(tmp_path, "patient.scenario=none", "driver.temperature_offset_c=40", overlay=overlay)
        rig.run(0.05)
        assert rig.core.drivers.thermal.temperature_c == [read_c, read_c]
        rig.run(0.05, start())
        answer = next(body for rid, body in rig.trace.answers if rid == 1)
        if offset_known:
            assert answer["ok"], answer
        else:
            assert not answer["ok"] and "hip motor 1 at 70 °C: let it cool below 68 °C" in answer["error"], answer


# -- the bus's controller (issue 31) -------------------------------------------------------------------
@pytest.mark.slow
def test_bus_off_faults_by_name_the_next_cycle_refuses_a_reset_until_back_then_walks(tmp_path) -> None:
    """The bus's controller reports bus-off while walking: a fault named bus-off (kind "bus") the
    next cycle, no torque after; a reset is refused naming it until the controller is back; then
    reset and start walk again."""
    rig = rig_for(tmp_path, "patient.scenario=none")
    rig.run(2.0, start())
    assert modes(rig)[-1] == "active"
    rig.motors.link.controller.bus_off = True  # type: ignore[attr-defined]  # its error frame said bus-off
    at = len(modes(rig))
    rig.run(0.5)
    m = modes(rig)
    assert m[at] == "fault" and m[at - 1] == "active", m[at - 2 : at + 2]
    assert faults(rig)[0].startswith("mode active → fault: bus-off: the bus's CAN controller"), faults(rig)
    assert np.abs(rig.trace.array("tau_sent")[at:]).max() <= T_LSB
    rig.run(0.1, {rig.k * rig.period_s: [Request("reset", None, "test", 7)]})
    refused = next(body for rid, body in rig.trace.answers if rid == 7)
    assert not refused["ok"] and "bus-off" in refused["error"], refused
    rig.motors.link.controller.bus_off = False  # type: ignore[attr-defined]  # restarted
    t = rig.k * rig.period_s
    rig.run(4.0, {t: [Request("reset", None, "test", 8)], t + 0.5: [Request("start", None, "test", 9)]})
    answers = dict(rig.trace.answers)
    assert answers[8]["ok"] and answers[9]["ok"], (answers.get(8), answers.get(9))
    assert modes(rig)[-1] == "active"
