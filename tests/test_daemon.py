"""exoctld hardware-in-the-loop: the real daemon and the real emulator on the real bus.

These machines pause whole processes for up to ~100 ms (a shared, virtualised host),
so the rigs run with config/shared-host*.toml unless a test is about the defaults;
tracking is compared away from those pauses (demo.steady_mask) with the offline
simulator run on the same scenario over the same bus model.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, ROOT, exe
from support.canclient import CanClient
from support.rig import wait_mode

from exoctl.app.demo import reference_run, steady_mask
from exoctl.config.settings import load_config
from exoctl.record.mcaplog import is_complete, read_messages
from exoctl.record.score import load_session, load_truth, score
from exoctl.wire.protocol import ENTER_MOTOR_MODE, lsb

T_LSB = lsb(-18.0, 18.0, 12)
pytestmark = pytest.mark.slow


_REFERENCES: dict[int, dict] = {}


@pytest.fixture
def reference(rig):
    """The offline simulator on the rigs' scenario (paper-eq33 from 5 s), 12 s, at the
    rig's control rate and over the same bus model."""
    cfg = load_config(rig.config_paths())
    key = cfg.loop.period_us
    if key not in _REFERENCES:
        _REFERENCES[key] = reference_run(cfg, "paper-eq33", 12.0, 0)
    return _REFERENCES[key]


@pytest.mark.bus_layer
def test_walks_estimates_and_stops_safely(rig, reference) -> None:
    rig.require_steady_loop()
    # the patient stops pushing before the session ends (see demo.py: a pure torque
    # source would fling the released light leg)
    sim = rig.start_motorsim("patient.scenario=paper-eq33", 'patient.options={"end_s": 11.0}')
    d = rig.start_daemon("--autostart", "--duration", "12", watchdog_usec=400_000)
    assert d.wait_exit(40) == 0, d.stderr
    assert rig.notify.count("STOPPING=1") == 1
    assert rig.notify.count("WATCHDOG=1") >= 20  # every 0.2 s from the loop
    assert sim.stop() == 0
    stats = json.loads(rig.stats.read_text())
    assert not stats["drivers"]["hip"]["enabled"] and not stats["drivers"]["knee"]["enabled"]  # exit motor mode
    assert is_complete(rig.mcap)
    session = load_session([rig.mcap])
    # over the bus both ways: two frames a walking cycle, each answered
    walking = int(session.walking.sum())
    assert stats["counts"]["replies_sent"] >= 2 * walking * 0.9, (stats["counts"], walking)
    assert stats["counts"]["frames"] >= stats["counts"]["replies_sent"]
    s = score(session, load_truth(rig.truth))
    events = [m["message"] for _, _, m in read_messages(rig.mcap, {"/exo/events"})]
    assert not any("→ fault" in e for e in events), events
    period_s = load_config(rig.config_paths()).loop.period_us * 1e-6
    assert s["walking_cycles"] > 0.8 * 12.0 / period_s, (s, events)  # 12 s of walking at the loop rate
    steady = steady_mask(session.t_s, session.lateness_us, settle_s=0.5, stale=session.stale) & session.walking
    assert steady.sum() > 500
    err = session.q_r - session.q
    rms_steady = np.sqrt(np.mean(err[steady] ** 2, axis=0))
    for j in (0, 1):
        assert rms_steady[j] <= 2.0 * reference["tracking_rmse_rad"][j], (rms_steady, reference)
        assert s["tracking_max_rad"][j] < 0.35  # never near the tracking limit
        assert s["estimation_rmse_nm"][j] < 0.4, s  # the patient's 3-6 N·m, seen through the motors
        # the patient's work from the estimate, against the emulator's truth (issue 24's participation)
        est, true = s["participation_j"][j], s["participation_truth_j"][j]
        assert abs(est - true) <= max(0.2 * abs(true), 0.05), (s["participation_j"], s["participation_truth_j"])
    # The last commands were zero torque, then exit motor mode: the leg hangs free.
    truth = load_truth(rig.truth)
    after = truth.stamp_ns > session.stamp_ns[-1] + int(5e6)
    assert after.sum() > 10 and np.abs(truth.tau_motor[after]).max() <= T_LSB


@pytest.mark.bus_layer
def test_a_short_walk_goes_over_the_bus_both_ways_and_ends_out_of_motor_mode(rig) -> None:
    """What a walk needs of the bus, on any host (vcan-vm's one CPU too, where the test above
    is skipped): the drivers enter motor mode over it, every walking cycle's frames reach them
    and their replies come back, and the session ends with both out of motor mode. Neither
    timing nor tracking is judged here (one CPU may fault the walk on a pause: the host-local
    bus's tests judge those). Where the loop is steady, the test above asserts the same of its walk."""
    if not rig.single_cpu:
        pytest.skip("a steady loop here: test_walks_estimates_and_stops_safely judges this walk's bus and more")
    sim = rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon("--autostart", "--duration", "4")
    assert d.wait_exit(rig.patience_s(40)) == 0, d.stderr
    assert sim.stop() == 0
    stats = json.loads(rig.stats.read_text())
    assert not stats["drivers"]["hip"]["enabled"] and not stats["drivers"]["knee"]["enabled"]
    session = load_session([rig.mcap])
    walking = int(session.walking.sum())
    assert walking >= 100, (walking, sorted(set(session.mode)))
    # two frames a cycle, each answered: at least the walking cycles' worth came back
    assert stats["counts"]["replies_sent"] >= 2 * walking * 0.9, (stats["counts"], walking)
    assert stats["counts"]["frames"] >= stats["counts"]["replies_sent"]
    fresh = ~session.stale[session.walking] if session.stale is not None else np.ones(walking, bool)
    assert fresh.mean() > 0.5, fresh.mean()  # the cycles read replies of their own


def test_sigterm_while_walking_is_a_safe_stop(rig) -> None:
    sim = rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon("--autostart")
    time.sleep(3.0)
    t_term = time.monotonic()
    d.signal(signal.SIGTERM)
    assert d.wait_exit(20) == 0, d.stderr
    took = time.monotonic() - t_term
    assert took < 3.0 + 2.0 + 3.0  # stop blend (3 s) + ramp + release, on a busy host
    assert sim.stop() == 0
    assert is_complete(rig.mcap)
    session = load_session([rig.mcap])
    assert "stopping" in session.mode
    assert np.abs(session.tau_sent[-1]).max() <= T_LSB  # ramped to zero before release
    ramp = np.abs(session.tau_sent[-40:]).max(axis=1)
    assert ramp[0] >= ramp[-1]
    stats = json.loads(rig.stats.read_text())
    assert not stats["drivers"]["hip"]["enabled"]


def first_fault(mcap) -> tuple[int, str]:
    for _, log_ns, m in read_messages(mcap, {"/exo/events"}):
        if "→ fault" in m["message"]:
            return log_ns, m["message"]
    raise AssertionError("no fault event")


def assert_no_torque_after(mcap, t_ns: int) -> None:
    after = [m for _, log_ns, m in read_messages(mcap, {"/exo/cycle"}) if log_ns > t_ns]
    assert after, "no cycles after the fault"
    assert max(abs(v) for m in after for v in m["tau_sent_nm"]) <= T_LSB


@pytest.mark.parametrize("how", ["killed", "silenced"])
def test_lost_motors_fault_within_the_feedback_timeout(rig, how) -> None:
    # 100 ms: above this host's usual pauses; the single-CPU guest pauses for longer
    timeout_ms = 300.0 if rig.single_cpu else 100.0
    timeout = rig.overlay("timeout.toml", f"[safety]\nfeedback_timeout_ms = {timeout_ms}\n")
    sim = rig.start_motorsim("patient.scenario=none", "faults.signal_silence_s=3.0")
    d = rig.start_daemon("--autostart", overlays=(timeout,))
    time.sleep(2.0)
    t_lost = time.time_ns()
    if how == "killed":
        sim.kill()
    else:
        sim.signal(signal.SIGUSR1)
    # The motors fell silent between these two reads: on one CPU (vcan-vm) this process, not
    # real-time, waited 318 ms between them once (CI: a fault at 622 ms "after" t_lost, the
    # daemon's own measure 304 ms).
    t_sent = time.time_ns()
    time.sleep(1.0)
    d.signal(signal.SIGTERM)
    assert d.wait_exit(20) == 0
    t_fault, message = first_fault(rig.mcap)
    assert "feedback timeout" in message
    # the drivers' last replies, as the record has them: on one CPU the starved emulator may
    # have fallen silent before this process killed it (CI: a fault 251 ms after the kill)
    rows = [(log_ns, m) for _, log_ns, m in read_messages(rig.mcap, {"/exo/cycle"}) if log_ns < t_fault]
    log_ns, last = rows[-1]
    t_replied = log_ns - int(max(last["feedback_age_ms"]) * 1e6)
    longest_ms, shortest_ms = (t_fault - min(t_lost, t_replied)) / 1e6, (t_fault - t_sent) / 1e6
    # timeout + 2 cycles, plus what a busy host may add (its pauses reach ~100 ms)
    assert timeout_ms - 5.0 <= longest_ms and shortest_ms <= timeout_ms + 2.0 + 120.0, (longest_ms, shortest_ms)
    assert_no_torque_after(rig.mcap, t_fault)


def test_daemon_killed_lets_the_drivers_watchdog_zero_the_torque(rig) -> None:
    # the real 25 ms watchdog, nothing held through the host's gaps (the rest of the
    # shared-host emulator stays: it skips its own pauses)
    sim = rig.start_motorsim("patient.scenario=none", "driver.timeout_ms=25.0", "driver.hold_through_host_gaps_ms=0.0")
    d = rig.start_daemon("--autostart")
    # in the start blend, lifting the leg: torque on, and soon, before one of this
    # host's pauses of the daemon beyond 25 ms has had much chance to trip the watchdog
    time.sleep(1.5)
    t_kill = time.time_ns()
    d.kill()
    t_killed = time.time_ns()  # the kill landed in between (this process may wait there on one CPU)
    time.sleep(0.5)
    assert sim.stop() == 0
    truth = load_truth(rig.truth)
    before = truth.stamp_ns < t_kill
    assert np.abs(truth.tau_motor[before][-100:]).max() > 0.05  # it was holding the leg up
    late = truth.stamp_ns > t_killed + int(35e6)  # 25 ms watchdog + the frame in flight + a step
    assert late.sum() >= 10 and np.abs(truth.tau_motor[late]).max() <= T_LSB


def test_a_limit_breach_faults_with_its_cause(rig) -> None:
    limit = rig.overlay("limit.toml", "[safety]\nposition_max_rad = [0.9, 0.35]\n")
    rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon("--autostart", overlays=(limit,))
    deadline = time.monotonic() + 20
    with rig.client() as c:
        while time.monotonic() < deadline:
            st = c.status()
            if st and st["mode"] == "fault":
                break
            time.sleep(0.2)
        assert st["fault"]["kind"] == "position" and "knee" in st["fault"]["cause"], st["fault"]
        r = c.command("start")
        assert not r["ok"] and "reset first" in r["error"]  # latched
    d.signal(signal.SIGTERM)
    assert d.wait_exit(20) == 0
    t_fault, message = first_fault(rig.mcap)
    assert "position limit: knee" in message
    assert_no_torque_after(rig.mcap, t_fault)


def test_a_host_given_the_wrong_firmware_table_faults_naming_it_before_the_first_stride(rig) -> None:
    """The drivers encode velocity over ±25.64 rad/s (another firmware's table), the host decodes
    over ±50: within the first seconds of the walk, a fault naming the motor and the ratio (about
    1.95), no torque after; a stride of the paper's gait is 29 s."""
    table = rig.tmp / "motor_models_other_firmware.toml"
    shipped = (ROOT / "config" / "motor_models.toml").read_text()
    other = "v_min_radps = -25.64\nv_max_radps = 25.64"  # the first model's: the AK80-9
    table.write_text(shipped.replace("v_min_radps = -50.0\nv_max_radps = 50.0", other, 1))
    assert table.read_text() != shipped
    rig.start_motorsim("patient.scenario=none", f"motor_models={table}")
    d = rig.start_daemon("--autostart")
    with rig.client() as c:
        st = wait_mode(c, "fault", 30.0)
        assert st["fault"]["kind"] == "firmware" and "velocity range:" in st["fault"]["cause"], st["fault"]
    d.signal(signal.SIGTERM)
    assert d.wait_exit(20) == 0
    t_fault, message = first_fault(rig.mcap)
    ratio = float(message.split(" reports ")[1].split("×")[0])
    assert ratio == pytest.approx(50.0 / 25.64, rel=0.1), message
    session = load_session([rig.mcap])
    walked_s = (t_fault - session.stamp_ns[np.flatnonzero(session.walking)[0]]) * 1e-9
    assert walked_s < 10.0, walked_s
    assert_no_torque_after(rig.mcap, t_fault)


def test_a_motor_heating_through_its_bands_ends_the_walk_with_a_safe_stop_not_a_fault(rig) -> None:
    """The emulated drivers heat with their torque (ambient 56 °C, a 5 s time constant): a
    motor passes its warning (60 °C) and derating (70 °C) bands and at its limit (80 °C) the
    daemon stops the walk itself, by the hold and the release; the events name the motor and
    its temperature at each band, the status its band; no fault, the drivers end idle."""
    heat = ("driver.ambient_c=56", "driver.thermal_time_constant_s=5", "driver.thermal_c_per_nm2=8")
    rig.start_motorsim("patient.scenario=none", *heat)
    d = rig.start_daemon("--autostart")
    with rig.client() as c:
        st = wait_mode(c, "stopping", 60.0)
        bands = {j: m["thermal"] for j, m in st["motors"].items()}
        assert "hot" in bands.values() or "derating" in bands.values(), bands
        wait_mode(c, "idle", 30.0)
    d.signal(signal.SIGTERM)
    assert d.wait_exit(20) == 0, d.stderr
    events = [m["message"] for _, _, m in read_messages(rig.mcap, {"/exo/events"})]
    assert not any("→ fault" in e for e in events), [e for e in events if "fault" in e]
    stop = next(e for e in events if "stop requested by exoctld (" in e)
    motor = stop.split("exoctld (")[1].split(" at ")[0]  # e.g. "hip motor 1"
    said = [e for e in events if e.startswith(f"temperature: {motor} at ")]
    degrees = [int(e.split(" at ")[1].split(" °C")[0]) for e in said]
    assert len(degrees) == 3 and 60 <= degrees[0] < 70 <= degrees[1] < 80 <= degrees[2] <= 82, said
    assert "torque derated" in said[1] and "stopping safely" in said[2], said
    assert any("holding → idle" in e for e in events), events


def listen_frames(bus, until: threading.Event, seconds: float = 60.0) -> list:
    """Every frame on the bus until `until` is set (or seconds pass)."""
    client = CanClient(bus)
    frames = []
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline and not until.is_set():
            msg = client.link.recv(0.05)
            if msg is not None:
                frames.append(msg)
    finally:
        client.close()
    return frames


def run_daemon_listening(rig, overlays: list) -> tuple[subprocess.CompletedProcess, list]:
    """exoctld --autostart with these config files, and every frame on the bus until it exits."""
    frames: list = []
    done = threading.Event()
    listener = threading.Thread(target=lambda: frames.extend(listen_frames(rig.bus, done)))
    listener.start()
    time.sleep(0.3)
    cmd = (
        [exe("exoctld"), "--config", str(CONFIG)] + sum((["--config", str(o)] for o in overlays), []) + ["--autostart"]
    )
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=rig.bus.child_env())
    finally:
        time.sleep(0.2)  # frames still in flight
        done.set()
        listener.join()
    return r, frames


def test_ready_comes_with_the_interface_up_before_any_motor_enters_motor_mode(rig) -> None:
    """Its start (imports, Zenoh, the record) takes seconds on a loaded computer, and a
    loop at SCHED_FIFO leaves it little: so it starts first, and READY=1 means operable."""
    sim = rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon()
    with rig.client() as c:
        st = c.query(c.k["status"], timeout_s=5.0)  # one query, not a retry loop
        assert st is not None and st.get("mode") == "idle", st
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    assert sim.stop() == 0
    statuses = [t for _, t, _ in read_messages(rig.mcap, {"/exo/status"})]
    truth = load_truth(rig.truth)
    motor_mode_ns = truth.stamp_ns[0] - int(truth.t_s[0] * 1e9)  # the session's t = 0: motor mode entered
    assert statuses and statuses[0] < motor_mode_ns, (statuses[:1], motor_mode_ns)


def test_bad_config_exits_2_naming_the_key_and_sends_nothing(rig) -> None:
    bad = rig.overlay("bad.toml", "[admittance]\nkd = [100.0, -5.0]\n")
    r, frames = run_daemon_listening(rig, [bad])
    assert r.returncode == 2
    assert "admittance.kd[1]: must be > 0" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert frames == []


@pytest.mark.bus_layer
def test_no_motors_exits_1_naming_bus_and_ids_without_torque(rig) -> None:
    short = rig.overlay("short.toml", "[safety]\nstart_timeout_s = 1.0\n")
    r, frames = run_daemon_listening(rig, [rig.daemon_overlay, short])
    assert r.returncode == 1
    assert "no reply from hip (id 1), knee (id 2)" in r.stderr and rig.bus.settings().channel in r.stderr
    assert frames and all(bytes(f.data) == ENTER_MOTOR_MODE for f in frames)  # asked, never commanded
    if rig.bus.kind == "socketcan":  # the kernel's own reply read: a virtual interface, up
        assert "vcan0: a vcan interface: no bit rate nor controller state to check" in r.stderr, r.stderr


@pytest.mark.bus_layer
@pytest.mark.socketcan
@pytest.mark.parametrize("bus", ["socketcan"], indirect=True)  # udp_multicast has no link state to read
def test_a_socketcan_interface_that_is_down_is_refused_naming_the_command_that_brings_it_up(rig) -> None:
    """The kernel's reply for a downed vcan1 (vcan-vm's): exit 2, one line; vcan1 brought up
    again after, whatever happens."""
    if not Path("/sys/class/net/vcan1").exists() or os.geteuid() != 0:
        pytest.skip("needs vcan1 and root to take it down (vcan-vm has both)")
    overlay = rig.overlay("vcan1.toml", '[bus]\ninterface = "socketcan"\nchannel = "vcan1"\n')
    env = {k: v for k, v in rig.bus.child_env().items() if k not in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG")}
    subprocess.run(["ip", "link", "set", "vcan1", "down"], check=True)
    try:
        r = subprocess.run(
            [exe("exoctld"), "--config", str(CONFIG), "--config", str(rig.daemon_overlay), "--config", str(overlay)],
            capture_output=True,
            text=True,
            timeout=rig.patience_s(60),
            env=env,
        )
    finally:
        subprocess.run(["ip", "link", "set", "vcan1", "up"], check=True)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "exoctld: vcan1 is down: ip link set vcan1 up", r.stderr


@pytest.mark.bus_layer
@pytest.mark.socketcan
@pytest.mark.parametrize("bus", ["socketcan"], indirect=True)  # udp_multicast has no controller, no error frames
def test_bus_off_while_walking_is_a_named_fault_and_after_the_restart_reset_and_start_walk(rig) -> None:
    """The emulator puts the kernel's error frames on vcan0 (bus-off, then restarted 0.3 s
    later, SIGRTMIN+1) while the leg walks: a fault named bus-off (kind "bus"), the events name
    vcan0, no torque after; once restarted, reset and start walk again. No timing judged."""
    sim = rig.start_motorsim("patient.scenario=none", "faults.signal_bus_off_ms=300")
    d = rig.start_daemon("--autostart")
    with rig.client() as c:
        wait_mode(c, "active", rig.patience_s(30.0))
        sim.signal(signal.SIGRTMIN + 1)
        st = wait_mode(c, "fault", rig.patience_s(10.0))
        assert st["fault"]["kind"] == "bus" and st["fault"]["cause"].startswith("bus-off"), st["fault"]
        time.sleep(1.0)  # the restart's error frame, 0.3 s after
        deadline = time.monotonic() + rig.patience_s(20.0)
        while (r := c.command("reset")) is None or not r.get("ok"):  # until the drivers answer again
            assert time.monotonic() < deadline, r
            time.sleep(0.5)
        wait_mode(c, "idle", rig.patience_s(10.0))
        assert (c.command("start") or {}).get("ok"), "start refused after the bus came back"
        wait_mode(c, "active", rig.patience_s(10.0))
    d.signal(signal.SIGTERM)
    assert d.wait_exit(rig.patience_s(30)) == 0, d.stderr
    events = [m["message"] for _, _, m in read_messages(rig.mcap, {"/exo/events"})]
    assert any(e.startswith("vcan0: bus-off") for e in events), events
    assert any(e.startswith("vcan0: restarted") for e in events), events
    t_fault, message = first_fault(rig.mcap)
    assert "→ fault: bus-off" in message, message
    session = load_session([rig.mcap])
    faulted = np.flatnonzero(np.array(session.mode) == "fault")
    assert np.abs(session.tau_sent[faulted]).max() <= T_LSB


def test_sighup_reloads_the_live_parameters(rig) -> None:
    live = rig.overlay("live.toml", "[gait]\nspeed = 1.0\n")
    rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon(overlays=(live,))
    live.write_text("[gait]\nspeed = 1.5\n[admittance]\nkd = [80.0, 90.0]\n")
    d.signal(signal.SIGHUP)
    with rig.client() as c:
        deadline = time.monotonic() + rig.patience_s(10)
        while time.monotonic() < deadline:
            p = c.params()["params"]
            if p["gait.speed"] == 1.5:
                break
            time.sleep(0.2)
        assert p["gait.speed"] == 1.5 and p["admittance.kd"] == [80.0, 90.0]
    # a broken file on reload is refused and changes nothing
    live.write_text("[gait]\nspeed = 9.0\n")
    d.signal(signal.SIGHUP)
    time.sleep(1.0)
    with rig.client() as c:
        assert c.params("gait.speed")["params"]["gait.speed"] == 1.5
    d.signal(signal.SIGTERM)
    assert d.wait_exit(rig.patience_s(20)) == 0
    events = [m["message"] for _, _, m in read_messages(rig.mcap, {"/exo/events"})]
    assert any("reloaded" in e for e in events) and any("reload refused" in e and "gait.speed" in e for e in events)


def test_systemd_unit_verifies(tmp_path) -> None:
    import shutil

    if shutil.which("systemd-analyze") is None:
        pytest.skip("no systemd-analyze on this machine")
    unit = (ROOT / "config" / "exoctld.service").read_text()
    assert "Type=notify" in unit and "WatchdogSec=" in unit and "Restart=on-failure" in unit
    assert "LimitRTPRIO=" in unit
    local = tmp_path / "exoctld.service"
    local.write_text(unit.replace("/opt/exoctl/.venv/bin/exoctld", exe("exoctld")))
    r = subprocess.run(["systemd-analyze", "verify", str(local)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
