"""exo-motorsim as a real process on the real bus, held to the MIT-mode protocol."""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest
from support.canclient import CanClient as Client
from support.procs import start_motorsim

from exoctl.core.model import EXO_PARAMS, LegModel
from exoctl.record.mcaplog import is_complete, read_messages
from exoctl.wire.protocol import AK80_9, ENTER_MOTOR_MODE, ZERO_POSITION, encode_torque, lsb

T_LSB = lsb(-18.0, 18.0, 12)


@pytest.fixture
def client(bus):
    c = Client(bus)
    yield c
    c.close()


@pytest.mark.bus_layer
def test_handshake_and_one_reply_per_frame(bus, procs, client, tmp_path) -> None:
    stats = tmp_path / "stats.json"
    procs.append(start_motorsim(bus, "plant.q0_rad=[0.3,0.2]", stats=stats))
    # Before motor mode a torque command is answered but applies nothing.
    r = None
    for _ in range(50):
        r = client.torque(1, 10.0, 0.1)
        if r:
            break
    assert r is not None and r.motor_id == 1
    r = client.torque(1, 10.0)
    assert abs(r.torque_nm) <= T_LSB
    assert r.temperature_c == 30 and r.error == 0
    for mid in (1, 2):
        assert client.enter(mid).motor_id == mid
    # Exactly one reply per frame, special frames too.
    sent = 0
    got = 0
    for i in range(100):
        for mid in (1, 2):
            client.send(mid, encode_torque(0.0, AK80_9) if i % 10 else ENTER_MOTOR_MODE)
            sent += 1
        got += sum(1 for _ in client.replies(0.05)) if i % 20 == 19 else 0
    time.sleep(0.2)
    got += sum(1 for _ in client.replies(0.3))
    assert procs[0].stop() == 0
    counts = json.loads(stats.read_text())
    assert got == sent == counts["drivers"]["hip"]["replies"] + counts["drivers"]["knee"]["replies"] - 4


def test_released_leg_falls_as_the_model_says(bus, procs, client) -> None:
    q0 = (0.5, 0.3)
    procs.append(
        start_motorsim(
            bus,
            f"plant.q0_rad=[{q0[0]},{q0[1]}]",
            "patient.scenario=none",
            "plant.support_until_motor_mode=true",
            # the hold is this test client's 2 ms commands: a pause of the client on a busy
            # host (CI: the knee sank 0.047 rad) must not trip the 25 ms watchdog mid-hold
            "driver.timeout_ms=250",
        )
    )
    model = LegModel(EXO_PARAMS)
    g1, g2 = model.gravity(*q0)
    for mid in (1, 2):
        client.enter(mid)
    # Holding torque = G(q0): the raised leg stays (up to the torque LSB).
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        r1 = client.torque(1, g1)
        r2 = client.torque(2, g2)
        time.sleep(0.002)
    assert r1.position_rad == pytest.approx(q0[0], abs=0.02)
    assert r2.position_rad == pytest.approx(q0[1], abs=0.02)
    # Released: gravity swings the thigh back toward the vertical, as the model predicts.
    a1, a2 = model.accel(q0[0], q0[1], 0.0, 0.0, 0.0, 0.0)
    t0 = time.monotonic()
    samples = []
    while time.monotonic() - t0 < 0.12:
        r = client.torque(1, 0.0)
        client.torque(2, 0.0)
        samples.append((time.monotonic() - t0, r.position_rad))
    t, p = samples[-1]
    assert p < q0[0] - 0.02  # it fell
    predicted = q0[0] + 0.5 * a1 * t * t  # early on the motion is ~ ½·q̈·t²
    assert p == pytest.approx(predicted, abs=0.35 * abs(predicted - q0[0]) + 0.01)


def test_shared_host_hold_keeps_the_leg_still_through_a_gap_of_the_host(bus, procs, client, tmp_path) -> None:
    """With driver.hold_through_host_gaps_ms (shared hosts only), the leg waits out a
    pause of the daemon: released, it falls for the hold's 5 ms, not for the 150 ms gap."""
    stats = tmp_path / "stats.json"
    q0 = 0.5
    procs.append(
        start_motorsim(
            bus,
            f"plant.q0_rad=[{q0},0.3]",
            "patient.scenario=none",
            "plant.support_until_motor_mode=true",
            "driver.hold_through_host_gaps_ms=5.0",
            "driver.timeout_ms=250.0",
            stats=stats,
        )
    )
    client.enter(1)
    client.enter(2)
    client.torque(1, 0.0)
    client.torque(2, 0.0)
    time.sleep(0.15)  # the host sends nothing: as if the daemon were paused
    after = client.torque(1, 0.0)
    client.torque(2, 0.0)
    a1 = LegModel(EXO_PARAMS).accel(q0, 0.3, 0.0, 0.0, 0.0, 0.0)[0]
    fall = q0 - after.position_rad
    assert fall < abs(0.5 * a1 * 0.03**2), fall  # well under 30 ms of free fall (150 ms: ~10× more)
    assert procs[0].stop() == 0
    counts = json.loads(stats.read_text())["counts"]
    assert counts["host_gaps_held"] >= 1 and counts["host_gap_s_held"] > 0.1


def test_released_leg_settles_at_the_friction_rest(bus, procs, client) -> None:
    procs.append(
        start_motorsim(
            bus,
            "plant.q0_rad=[0.6,0.4]",
            "patient.scenario=none",
            "plant.support_until_motor_mode=true",
            "plant.viscous_nms_per_rad=[0.3,0.1]",
            "plant.coulomb_nm=[0.6,0.3]",
            "plant.stiction_nm=[0.8,0.4]",
        )
    )
    for mid in (1, 2):
        client.enter(mid)
    last = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 4.0:
        r1 = client.torque(1, 0.0)
        r2 = client.torque(2, 0.0)
        last.append((r1.position_rad, r2.position_rad, r1.velocity_radps, r2.velocity_radps))
        time.sleep(0.005)
    tail = np.array(last[-60:])  # the last ~0.3 s
    assert np.ptp(tail[:, 0]) < 2e-3 and np.ptp(tail[:, 1]) < 2e-3  # at rest
    q = tail[-1, :2]
    assert abs(q[0]) < 0.6  # it did swing down
    # the rest is one friction allows: gravity there within the breakaway torques
    g1, g2 = LegModel(EXO_PARAMS).gravity(*q)
    assert abs(g1) <= 0.8 + 0.05 and abs(g2) <= 0.4 + 0.05
    assert np.abs(tail[:, 2:]).max() <= lsb(-50, 50, 12)  # velocity reads zero (within its 12-bit LSB)


def test_watchdog_zeroes_torque_within_timeout_and_one_frame(bus, procs, client) -> None:
    procs.append(start_motorsim(bus, "patient.scenario=none"))
    client.enter(1)
    for _ in range(50):
        time.sleep(0.002)
        t_last = time.monotonic()  # the last command leaves now
        r = client.torque(1, 3.0)
    assert r.torque_nm == pytest.approx(3.0, abs=T_LSB)
    pings = []  # (sent, answered: s after the last command, torque in the reply)
    while time.monotonic() - t_last < 0.08:
        sent = time.monotonic() - t_last
        client.send(1, ENTER_MOTOR_MODE)  # a ping: no command
        for t_rx, r in client.replies(0.05):
            if r.motor_id == 1:
                pings.append((sent, t_rx - t_last, r.torque_nm))
                break
        time.sleep(0.001)
    first_zero = next(i for i, (_, _, tau) in enumerate(pings) if abs(tau) <= T_LSB)
    # still on until the timeout: a ping answered before 25 ms was handled before it ...
    early = [tau for _, t_rx, tau in pings if t_rx < 0.024]
    # (two at least: a loaded host's round trip of 6-7 ms leaves room for two or three)
    assert len(early) >= 2 and all(abs(tau - 3.0) <= T_LSB for tau in early), [
        (round(a * 1e3, 2), round(b * 1e3, 2), round(c, 2)) for a, b, c in pings
    ]
    assert all(abs(tau - 3.0) <= T_LSB for _, _, tau in pings[:first_zero])
    # ... and off within the timeout plus a frame (send times: the latency only delays replies)
    assert pings[first_zero][0] <= 0.025 + 0.015, pings[first_zero]
    assert all(abs(tau) <= T_LSB for _, _, tau in pings[first_zero:])
    r = client.torque(1, 2.0)  # the next command applies torque again
    r = client.torque(1, 2.0)
    assert r.torque_nm == pytest.approx(2.0, abs=T_LSB)


@pytest.mark.bus_layer
def test_bad_frames_are_ignored_and_counted(bus, procs, client, tmp_path) -> None:
    import can

    stats = tmp_path / "stats.json"
    procs.append(start_motorsim(bus, stats=stats))
    client.enter(1)
    raw = client.link.bus
    frames = [
        can.Message(arbitration_id=9, data=bytes(8), is_extended_id=False),  # unknown id
        can.Message(arbitration_id=1, data=b"\x01\x02\x03", is_extended_id=False),  # wrong DLC
        can.Message(arbitration_id=2, data=bytes(2), is_extended_id=False),
        can.Message(arbitration_id=1, data=bytes(8), is_extended_id=True),  # extended id
        can.Message(arbitration_id=0x7F, data=b"", is_extended_id=False),
    ]
    for _ in range(3):
        for f in frames:
            if client.link._tagged:
                f.channel = client.link.tag
            raw.send(f)
    time.sleep(0.1)
    assert not list(client.replies(0.1))  # none of them answered
    assert client.torque(1, 1.0) is not None  # and it still works
    assert procs[0].stop() == 0
    c = json.loads(stats.read_text())["counts"]
    assert c["ignored_unknown_id"] == 6 and c["ignored_bad_dlc"] == 6 and c["ignored_other"] == 3


@pytest.mark.bus_layer
def test_zero_position_frame_sets_the_present_position_to_zero(bus, procs, client) -> None:
    procs.append(
        start_motorsim(
            bus,
            "plant.q0_rad=[0.4,0.0]",
            "plant.support_until_motor_mode=true",
            "plant.viscous_nms_per_rad=[5.0,5.0]",
            "plant.stiction_nm=[5.0,5.0]",
            "plant.coulomb_nm=[5.0,5.0]",
        )
    )
    r = client.enter(1)
    assert r.position_rad == pytest.approx(0.4, abs=1e-3)
    client.exchange(1, ZERO_POSITION)
    r = client.torque(1, 0.0)
    assert r.position_rad == pytest.approx(0.0, abs=2 * lsb(-12.5, 12.5, 16))


def test_drop_fraction(bus, procs, client) -> None:
    procs.append(start_motorsim(bus, "faults.drop_fraction=0.5"))
    answered = sum(1 for _ in range(60) if client.exchange(1, ENTER_MOTOR_MODE, 0.05) is not None)
    assert answered > 0
    n = 200
    got = sum(1 for _ in range(n) if client.torque(1, 0.0, 0.015) is not None)
    assert 0.35 * n < got < 0.65 * n


def test_delayed_replies(bus, procs, client) -> None:
    procs.append(start_motorsim(bus, "faults.delay_ms=30"))
    client.enter(1)
    delays = []
    for _ in range(10):
        t0 = time.monotonic()
        client.send(1, encode_torque(0.0, AK80_9))
        for t, _reply in client.replies(0.3):
            delays.append(t - t0)
            break
    assert len(delays) == 10
    assert min(delays) >= 0.029 and np.median(delays) < 0.045


def test_silence_window_and_error_code_from_config(bus, procs, client) -> None:
    procs.append(start_motorsim(bus, "faults.silent=[[0.5,1.0]]", 'faults.errors=[{"motor":2,"code":2,"at_s":0.3}]'))
    client.enter(1)
    client.enter(2)
    t0 = time.monotonic()
    log = []
    while time.monotonic() - t0 < 1.4:
        r1 = client.torque(1, 1.0, 0.02)
        r2 = client.torque(2, 1.0, 0.02)
        log.append((time.monotonic() - t0, r1, r2))
    silent = [r1 for t, r1, _ in log if 0.6 < t < 0.9]
    assert silent and all(r is None for r in silent)
    assert any(r1 is not None for t, r1, _ in log if t < 0.45) and any(r1 is not None for t, r1, _ in log if t > 1.1)
    late = [r2 for t, _, r2 in log if t > 1.1 and r2 is not None]
    assert late and all(r.error == 2 and abs(r.torque_nm) <= T_LSB for r in late)  # error: no torque
    early = [r2 for t, _, r2 in log if t < 0.25 and r2 is not None]
    assert early and early[-1].error == 0


def test_signals_silence_and_toggle_errors(bus, procs, client) -> None:
    procs.append(start_motorsim(bus, "faults.signal_silence_s=0.3"))
    client.enter(1)
    procs[0].signal(signal.SIGUSR1)
    time.sleep(0.05)
    assert client.exchange(1, ENTER_MOTOR_MODE, 0.05) is None
    time.sleep(0.35)
    assert client.enter(1, tries=5) is not None
    procs[0].signal(signal.SIGUSR2)
    time.sleep(0.05)
    assert client.torque(1, 0.0).error == 2
    procs[0].signal(signal.SIGUSR2)
    time.sleep(0.05)
    assert client.torque(1, 0.0).error == 0


def test_fault_die(bus, procs, client) -> None:
    procs.append(start_motorsim(bus, "faults.die_at_s=0.3"))
    client.enter(1)
    procs[0].p.wait(5)
    assert procs[0].p.returncode == 3
    assert client.exchange(1, ENTER_MOTOR_MODE, 0.1) is None


def test_sigterm_is_a_clean_stop_with_a_complete_truth_file(bus, procs, client, tmp_path) -> None:
    truth = tmp_path / "truth.mcap"
    procs.append(start_motorsim(bus, "patient.scenario=paper-eq33", truth=truth))
    client.enter(1)
    client.enter(2)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.6:
        client.torque(1, 0.0, 0.02)
        client.torque(2, 0.0, 0.02)
    assert procs[0].stop() == 0
    assert is_complete(truth)
    msgs = [m for _, _, m in read_messages(truth)]
    assert len(msgs) > 400  # 1 kHz from motor-mode entry
    ts = np.array([m["t_s"] for m in msgs])
    assert np.all(np.diff(ts) > 0) and np.median(np.diff(ts)) == pytest.approx(1e-3, rel=0.05)
    # eq. 33 acts from 5 s of session time: nothing yet
    assert all(m["tau_ext_nm"] == [0.0, 0.0] for m in msgs)


def test_bad_config_is_a_one_line_error(bus, tmp_path) -> None:
    import subprocess

    from conftest import exe

    bad = tmp_path / "motorsim.toml"
    bad.write_text("[plant]\nplant_dt_s = 0.01\n")
    r = subprocess.run(
        [exe("exo-motorsim"), "--config", str(bad)], capture_output=True, text=True, timeout=30, env=bus.child_env()
    )
    assert r.returncode == 2
    assert "plant.plant_dt_s: must be <= 0.001" in r.stderr and len(r.stderr.strip().splitlines()) == 1


# -- as real drivers are reported to behave (config/motorsim-real-drivers.toml) ----------------------
def a_driver(**cfg: float) -> object:
    from exoctl.wire.protocol import MotorConfig
    from firmware_sim.config import DriverConfig
    from firmware_sim.driver import EmulatedDriver

    return EmulatedDriver(MotorConfig("hip", 1), AK80_9, DriverConfig(**cfg))


def test_a_driver_reports_its_factor_of_the_torque_it_applies_and_its_temperature_offset() -> None:
    from exoctl.wire.protocol import decode_reply

    d = a_driver(report_factor=0.6, report_offset_nm=0.2, temperature_offset_c=40)
    d.handle(ENTER_MOTOR_MODE, 0.0, 0.0, 0.0)
    d.handle(encode_torque(5.0, AK80_9), 0.001, 0.0, 0.0)
    assert d.joint_torque_nm(0.0, 0.0) == pytest.approx(5.0, abs=T_LSB)  # what acts on the leg
    r = decode_reply(d.handle(encode_torque(5.0, AK80_9), 0.002, 0.0, 0.0), AK80_9)
    assert r.torque_nm == pytest.approx(0.6 * 5.0 + 0.2, abs=2 * T_LSB)  # what it says
    assert r.temperature_c == 30 + 40
    exact = a_driver()
    exact.handle(ENTER_MOTOR_MODE, 0.0, 0.0, 0.0)
    exact.handle(encode_torque(5.0, AK80_9), 0.001, 0.0, 0.0)
    r = decode_reply(exact.handle(encode_torque(5.0, AK80_9), 0.002, 0.0, 0.0), AK80_9)
    assert r.torque_nm == pytest.approx(5.0, abs=2 * T_LSB) and r.temperature_c == 30  # the shipped default


def test_a_set_zero_silences_the_driver_for_its_time_then_it_answers_from_the_new_zero() -> None:
    from exoctl.wire.protocol import decode_reply

    d = a_driver(zero_silence_s=1.0)
    assert decode_reply(d.handle(ENTER_MOTOR_MODE, 0.0, 0.4, 0.0), AK80_9).position_rad == pytest.approx(0.4, abs=1e-3)
    assert d.handle(ZERO_POSITION, 1.0, 0.4, 0.0) is None  # not even the zero frame is answered
    assert d.handle(encode_torque(0.0, AK80_9), 1.5, 0.4, 0.0) is None
    assert d.handle(encode_torque(0.0, AK80_9), 1.999, 0.4, 0.0) is None
    r = decode_reply(d.handle(encode_torque(0.0, AK80_9), 2.001, 0.4, 0.0), AK80_9)
    assert r.position_rad == pytest.approx(0.0, abs=2 * lsb(-12.5, 12.5, 16))
    assert d.counters["unanswered_zeroing"] == 3


def test_the_real_drivers_profile_names_its_sources_and_loads_on_the_default() -> None:
    from conftest import ROOT

    from firmware_sim.config import load_motorsim_config

    text = (ROOT / "config" / "motorsim-real-drivers.toml").read_text()
    assert "TMotorCANControl" in text and "opensourceleg" in text and "DFKI" in text
    cfg = load_motorsim_config(
        [str(ROOT / "config" / "motorsim.toml"), str(ROOT / "config" / "motorsim-real-drivers.toml")]
    )
    assert (cfg.driver.report_factor, cfg.driver.zero_silence_s) == (0.6, 1.0)
    exact = load_motorsim_config(str(ROOT / "config" / "motorsim.toml")).driver
    assert (exact.report_factor, exact.report_offset_nm, exact.temperature_offset_c, exact.zero_silence_s) == (
        1.0,
        0.0,
        0,
        0.0,
    )


@pytest.mark.bus_layer
def test_the_emulator_process_goes_silent_for_a_zero_then_answers_from_the_new_zero(bus, procs, client) -> None:
    # a leg its friction holds still through the silence (its gravity torque under the stiction)
    held_still = ("plant.viscous_nms_per_rad=[5.0,5.0]", "plant.stiction_nm=[5.0,5.0]", "plant.coulomb_nm=[5.0,5.0]")
    # 2 s, not the real 1 s: a slow host (vcan-vm) still asks twice within it
    procs.append(start_motorsim(bus, "driver.zero_silence_s=2.0", "plant.q0_rad=[0.1,0.0]", *held_still))
    assert client.enter(1).position_rad == pytest.approx(0.1, abs=1e-3)
    t_zero = time.monotonic()
    assert client.exchange(1, ZERO_POSITION, 0.3) is None
    assert client.torque(1, 0.0, 0.3) is None  # still zeroing
    r = None
    while r is None and time.monotonic() - t_zero < 5.0:
        r = client.torque(1, 0.0, 0.1)
    assert r is not None and time.monotonic() - t_zero > 1.9  # silent its 2 s
    assert r.position_rad == pytest.approx(0.0, abs=2 * lsb(-12.5, 12.5, 16))  # the new zero
