"""Ending a session safely, with the real processes: a stop holds while the patient
pushes, releases into the drivers' damping when it is safe or when told, and never
ends in a fault; a fault is a damped fall with its estimate marked invalid."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from support.rig import wait_mode

from exoctl.config.settings import load_config
from exoctl.core.modes import ModeMachine
from exoctl.record.mcaplog import read_messages
from exoctl.record.score import load_session, load_truth

pytestmark = pytest.mark.slow
VMAX = np.array([4.0, 6.0])


def events(rig) -> list[str]:
    return [m["message"] for _, _, m in read_messages(rig.mcap, {"/exo/events"})]


def truth_between(rig, t0_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """The leg's true q, q̇ from t0_ns until the daemon's last cycle (after it, the
    drivers are out of motor mode and the leg is free)."""
    # the emulator stopped first: its truth file is complete then (at vcan-vm's 50 Hz one chunk
    # held the 4 s after a fault, unflushed: no samples at all)
    for proc in rig.procs:
        if Path(proc.args[0]).name == "exo-motorsim":
            proc.stop()
    truth = load_truth(rig.truth)
    t1_ns = load_session([rig.mcap]).stamp_ns[-1]
    inside = (truth.stamp_ns > t0_ns) & (truth.stamp_ns < t1_ns)
    return truth.q[inside], truth.dq[inside]


def test_a_stop_while_the_patient_pushes_holds_standing_then_releases_within_the_configured_time(rig) -> None:
    """One walk: a stop while the patient pushes holds standing without a fault, the status
    saying what it waits for; the push ends, and it releases into the drivers' damping once the
    estimate has stayed calm for release_after_s. (The hold under eq. 33, and `stop --release`
    damping a leg the patient still pushes: tests/test_cycle.py, the same emulator in-process.)"""
    rig.require_steady_loop()  # holding against a push is control quality: the host's bus
    rig.start_motorsim(
        "patient.scenario=step", 'patient.options={"torque_nm": [2.0, 2.5], "start_s": 1.0, "end_s": 9.0}'
    )
    d = rig.start_daemon("--autostart")
    with rig.client() as c:
        wait_mode(c, "active")
        time.sleep(2.0)
        assert c.command("stop", {"by": "test"})["ok"]
        wait_mode(c, "holding", 15)
        time.sleep(2.0)
        st = c.status()
        assert st["mode"] == "holding" and st["fault"] is None, st.get("fault")
        assert st["note"].startswith("holding: patient torque") and "N·m" in st["note"], st["note"]
        pushed = float(st["note"].split("torque ")[1].split(" ")[0])
        assert pushed > 1.0  # what it waits for, in the operator's words
        st = wait_mode(c, "idle", 30)
        assert st["fault"] is None
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    assert not any("→ fault" in e for e in events(rig))
    session = load_session([rig.mcap])
    mode = np.array(session.mode)
    hold = mode == "holding"
    assert hold.sum() > 3.0 * rig.cycle_hz and np.abs(session.q[hold]).max() < 0.12  # standing, reshaped a little
    truth = load_truth(rig.truth)
    t_end_ns = truth.stamp_ns[np.flatnonzero(np.abs(truth.tau_ext).max(axis=1) > 0.1)[-1]]  # the push ended
    i_idle = np.flatnonzero((mode[:-1] == "holding") & (mode[1:] == "idle"))[0] + 1
    took = (session.stamp_ns[i_idle] - t_end_ns) / 1e9
    c = load_config(rig.config_paths())
    thr = np.asarray(c.stop.release_below_nm)
    after = np.flatnonzero(session.stamp_ns > t_end_ns)
    after = after[after < i_idle]
    tau, valid, t_s = np.abs(session.tau_hat[after]), np.asarray(session.valid)[after], session.t_s[after]
    # the estimate falls under the threshold (SHESO, after a step: under 1 s)
    below = np.flatnonzero(valid & (tau < thr).all(axis=1))
    assert len(below) and t_s[below[0]] - t_s[0] < 1.0, took
    # then the calm must last release_after_s, restarted where the estimate went invalid longer
    # than the mode's INVALID_RESETS_S (late replies: 54-274 such cycles in that second, here)
    calm_since, valid_at = None, t_s[0]
    for k in range(len(after)):
        if valid[k]:
            valid_at = t_s[k]
            calm_since = None if (tau[k] >= thr).any() else (t_s[k] if calm_since is None else calm_since)
        elif t_s[k] - valid_at > ModeMachine.INVALID_RESETS_S:
            calm_since = None
    assert calm_since is not None, took
    released_after = session.t_s[i_idle] - calm_since
    expected = c.stop.release_after_s + c.safety.ramp_down_s
    assert expected - 0.01 < released_after < expected + 0.1, (released_after, took)
    assert any("the patient relaxed" in e for e in events(rig))
    # released into the drivers' damping
    kd = np.array([m["kd_sent_nms"] for _, _, m in read_messages(rig.mcap, {"/exo/cycle"})])
    assert (kd[i_idle:] == c.safety.damping_nms_per_rad).all()


def test_sigterm_with_a_patient_who_never_relaxes_exits_0_within_its_bound(rig) -> None:
    rig.require_steady_loop()  # holding against a push is control quality: the host's bus
    rig.start_motorsim("patient.scenario=step", 'patient.options={"torque_nm": [2.0, 2.5], "start_s": 1.0}')
    d = rig.start_daemon("--autostart")
    with rig.client() as c:
        wait_mode(c, "active")
    time.sleep(2.0)
    t_term = time.monotonic()
    d.signal(signal.SIGTERM)
    assert d.wait_exit(40) == 0, d.stderr
    took = time.monotonic() - t_term
    c = load_config(rig.config_paths())
    bound = c.gait.stop_s + c.stop.shutdown_hold_s + c.safety.ramp_down_s
    assert bound - 0.5 < took < bound + 4.0, took  # the blend, the bounded hold, the release, the exit
    ev = events(rig)
    assert any("shutdown: held" in e and "still pushing" in e for e in ev) and not any("→ fault" in e for e in ev)
    stats = json.loads(rig.stats.read_text()) if rig.stats.exists() else None
    assert stats is None or not stats["drivers"]["knee"]["enabled"]


def test_a_fault_is_a_damped_fall_with_the_estimate_invalid_from_its_first_cycle(rig) -> None:
    limit = rig.overlay("limit.toml", "[safety]\nposition_max_rad = [0.9, 0.5]\n")
    rig.start_motorsim("patient.scenario=paper-eq33", 'patient.options={"start_s": 1.0}')
    d = rig.start_daemon("--autostart", overlays=(limit,))
    with rig.client() as c:
        st = wait_mode(c, "fault", 30)
        assert "position limit: knee" in st["fault"]["cause"]
        time.sleep(3.0)
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    rows = [m for _, _, m in read_messages(rig.mcap, {"/exo/cycle"})]
    mode = np.array([r["mode"] for r in rows])
    valid = np.array([r["estimate_valid"] for r in rows])
    first = int(np.flatnonzero(mode == "fault")[0])
    assert valid[:first].any() and not valid[first:].any()
    kd = np.array([r["kd_sent_nms"] for r in rows])[first:]
    assert (kd == load_config(rig.config_paths()).safety.damping_nms_per_rad).all()
    t_fault = rows[first]["stamp_ns"]
    q, dq = truth_between(rig, t_fault)
    assert (np.abs(dq).max(axis=0) < VMAX).all(), np.abs(dq).max(axis=0)  # damped: under the limits
    assert np.abs(q).max() < 2.1  # the end stops at most, never the encoder's ±12.5 rad
