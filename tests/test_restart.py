"""Drivers that restart, with the real processes: the daemon never walks on a limp
motor, no gain winds up while no torque acts, and a reset brings the drivers back."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
from support.canclient import CanClient
from support.rig import wait_mode

from exoctl.record.score import load_session
from exoctl.wire.protocol import AK80_9, ENTER_MOTOR_MODE, TorqueEncoder

pytestmark = pytest.mark.slow


@pytest.mark.bus_layer
def test_the_emulator_restarted_while_walking_faults_then_reset_and_start_walk_again(rig) -> None:
    rig.require_steady_loop()
    sim = rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon("--autostart")
    with rig.client() as c:
        wait_mode(c, "active")
        time.sleep(3.0)
        sim.kill()
        st = wait_mode(c, "fault", 10)
        assert "feedback timeout" in st["fault"]["cause"]
        rig.start_motorsim("patient.scenario=none")  # back in its power-on state: not in motor mode
        time.sleep(1.0)
        r = c.command("start")
        assert not r["ok"] and "reset first" in r["error"]
        r = c.command("reset", {"by": "test"})
        assert r["ok"] and r["mode"] == "idle" and r.get("note") == "motor mode entered", r
        st = c.status()
        assert all(m["motor_mode"] for m in st["motors"].values()), st["motors"]
        assert c.command("start")["ok"]
        wait_mode(c, "active")
        t_walk = time.time_ns()
        time.sleep(6.0)
        assert c.status()["fault"] is None
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    s = load_session([rig.mcap])
    w = s.walking & (s.stamp_ns > t_walk + int(4e9))  # past the blend of the new start
    err = s.q_r[w] - s.q[w]
    assert w.sum() > 1000 and np.sqrt(np.mean(err**2, axis=0)).max() < 0.006  # the usual tracking
    mode = np.array(s.mode)
    second = np.flatnonzero((mode[1:] == "active") & (mode[:-1] == "idle"))[-1] + 1
    assert s.k_hat[second].max() <= 1e-3  # the new start began from k-hat_0, nothing wound up before


def test_a_start_is_refused_while_a_driver_is_out_of_motor_mode_and_it_gets_no_torque(rig) -> None:
    sim = rig.start_motorsim("patient.scenario=none", "faults.signal_restart_gap_ms=400.0")
    timeout = rig.overlay("timeout.toml", "[safety]\nfeedback_timeout_ms = 100.0\n")
    d = rig.start_daemon(overlays=(timeout,))
    frames: list = []
    stop = threading.Event()
    stopped_at = [0.0]  # time.time() of the stop: frames received later are not this window's

    def halt() -> None:
        stopped_at[0] = time.time()
        stop.set()

    def listen() -> None:
        client = CanClient(rig.bus)
        try:
            while True:
                msg = client.link.recv(0.05)
                # up to the stop, what the socket still holds too: a listener starved of CPU
                # (vcan-vm's one CPU) reads late, and the bus is never quiet
                if stop.is_set() and (msg is None or msg.timestamp > stopped_at[0]):
                    break
                if msg is not None and msg.arbitration_id == 2:
                    frames.append(bytes(msg.data))
        finally:
            client.close()

    with rig.client() as c:
        wait_mode(c, "idle")
        sim.signal(signal.SIGRTMIN)  # the knee's driver reboots: silent 400 ms, then its power-on state
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            st = c.status()
            if st["motors"]["knee"]["motor_mode"] is False:
                break
            time.sleep(0.1)
        assert st["motors"]["knee"]["motor_mode"] is False and st["mode"] == "idle", st["motors"]
        listener = threading.Thread(target=listen, daemon=True)
        listener.start()
        try:
            time.sleep(0.5)
            r = c.command("start")
            time.sleep(0.5)
        finally:  # the listener ends (its socket closed) also when the test fails here
            halt()
            listener.join(30)
        # (a host pause over the 100 ms timeout may take the hip out too: it is named first then)
        assert not r["ok"] and r["error"].endswith("is not in motor mode: run exoctl reset"), r
        assert r["error"].startswith(("knee motor 2", "hip motor 1")), r
        zero = TorqueEncoder(AK80_9).zero
        assert len(frames) > 0.3 * rig.cycle_hz and all(
            f == zero for f in frames
        )  # no torque, no damping: only zero frames
        frames.clear()
        stop.clear()
        listener = threading.Thread(target=listen, daemon=True)
        listener.start()
        try:
            deadline = time.monotonic() + 5.0
            while not frames and time.monotonic() < deadline:  # listening (its socket open) before the reset
                time.sleep(0.01)
            r = c.command("reset", {"by": "test"})
            # until the enter frame is seen: a listener starved of CPU reads the bus late (in CI it
            # had not reached it 0.3 s after the reply, its later frames left unread in the socket)
            deadline = time.monotonic() + 10.0
            while ENTER_MOTOR_MODE not in frames and time.monotonic() < deadline:
                time.sleep(0.02)
        finally:
            halt()
            listener.join(30)
        assert r["ok"] and ENTER_MOTOR_MODE in frames, r
        assert c.command("start")["ok"]
        wait_mode(c, "active")
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
