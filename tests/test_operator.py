"""The operator's interfaces end to end: exo-motorsim, exoctld and the `exoctl` CLI as
separate processes, Zenoh on loopback, the record on disk.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
from conftest import exe
from support.procs import Proc
from support.rig import wait_mode as wait_client_mode

from exoctl.config.settings import load_config
from exoctl.record.mcaplog import is_complete, read_messages
from exoctl.record.score import load_session
from exoctl.remote.zenoh_link import free_loopback_port
from exoctl.wire.protocol import lsb

T_LSB = lsb(-18.0, 18.0, 12)
pytestmark = pytest.mark.slow


def wait_mode(rig, mode: str, timeout_s: float = 20.0) -> dict:
    with rig.client() as c:
        return wait_client_mode(c, mode, timeout_s)


class TelemetryTap:
    """Every exo/<robot>/telemetry sample this test's own Zenoh peer receives once its
    subscription stands: those of its first second are left out, since the routes of a
    peer that has just joined are still settling (a first sample, then six cycles lost
    before the stream held, was seen once in CI; a stream's start is no drop in it)."""

    SETTLE_S = 1.0

    def __init__(self, rig) -> None:
        self.client = rig.client()
        self.samples: list[tuple[float, bytes]] = []
        self._lock = threading.Lock()
        self._sub = self.client.subscribe("exo/leg1/telemetry", self._on)

    def _on(self, _key: str, payload: bytes) -> None:
        with self._lock:
            self.samples.append((time.monotonic(), payload))

    def close(self) -> list[dict]:
        time.sleep(0.3)
        self._sub.undeclare()
        self.client.close()
        if not self.samples:
            return []
        since = self.samples[0][0] + self.SETTLE_S
        return [json.loads(p) for t, p in self.samples if t >= since]


def gait_speed(t_s: np.ndarray, q_d: np.ndarray) -> float:
    """The cadence factor of a window of q_d: the speed and phase at which eq. 31
    (amplitude 1) fits it best (its period, ~29 s, is longer than any window). A grid of
    speeds 0.7-2.0 and phases 0-80 s, then its eight best cells refined (within 0.002 on
    synthetic windows; the whole fine grid took 7× as long)."""
    from exoctl.core.gait import PAPER_HIP, PAPER_KNEE

    pick = np.linspace(0, len(t_s) - 1, 80).astype(int)
    t, q = t_s[pick] - t_s[0], q_d[pick]

    def model(series, phase):
        out = np.full(phase.shape, series.a0)
        for w, a, b in series.terms:
            out += a * np.cos(w * phase) + b * np.sin(w * phase)
        return out

    def misfit(speeds, phases):  # [speed, phase] → the squared error over the window
        phase = phases[None, :, None] + speeds[:, None, None] * t[None, None, :]
        return ((model(PAPER_HIP, phase) - q[:, 0]) ** 2 + (model(PAPER_KNEE, phase) - q[:, 1]) ** 2).sum(axis=2)

    speeds, phases = np.linspace(0.7, 2.0, 53), np.linspace(0.0, 80.0, 321)
    coarse = misfit(speeds, phases)
    best = (np.inf, 0.0)
    for cell in np.argsort(coarse, axis=None)[:8]:  # the minimum lies near one of the best cells
        i, k = np.unravel_index(cell, coarse.shape)
        ds, dp = speeds[1] - speeds[0], phases[1] - phases[0]
        sv, pv = speeds[i], phases[k]
        for _ in range(3):
            s_grid, p_grid = np.linspace(sv - ds, sv + ds, 21), np.linspace(pv - dp, pv + dp, 21)
            err = misfit(s_grid, p_grid)
            a, b = np.unravel_index(np.argmin(err), err.shape)
            sv, pv, ds, dp = s_grid[a], p_grid[b], ds / 10.0, dp / 10.0
        if err.min() < best[0]:
            best = (float(err.min()), float(sv))
    return best[1]


def test_live_set_changes_the_walk_without_a_jump(rig, tmp_path) -> None:
    rig.require_steady_loop()
    # A constant patient torque once walking: the admittance offset is −τ/K_d, so a
    # new K_d shows up in q_r − q_d; a new cadence shows up in q̇_d.
    sim = rig.start_motorsim(
        "patient.scenario=step", "truth.zenoh=true", 'patient.options={"torque_nm": [2.0, 1.0], "start_s": 4.0}'
    )
    d = rig.start_daemon("--autostart")
    tap = TelemetryTap(rig)
    wait_mode(rig, "active")
    time.sleep(7.5)  # the start blend (3 s), steady walking, the patient pushing from 4 s
    # the daemon's own config, as its operator has it: it names the folder of the daemon's key
    recorder = Proc(rig.cli_args("record", "--out", str(tmp_path / "rec.mcap"), "--duration", "4"), rig.bus.child_env())
    rig.procs.append(recorder)  # stopped by the rig, also when the test fails
    time.sleep(1.5)
    r = rig.cli("set", "admittance.kd=50,50", "gait.speed=1.2")
    assert r.returncode == 0, r.stderr
    assert "admittance.kd = [50.0, 50.0]" in r.stdout and "gait.speed = 1.2" in r.stdout
    g = rig.cli("get", "admittance.kd", "--json")
    assert g.returncode == 0 and json.loads(g.stdout) == {"admittance.kd": [50.0, 50.0]}
    mon = rig.cli("monitor", "--duration", "1.5", "--json")
    assert mon.returncode == 0, mon.stderr
    frames = [json.loads(line) for line in mon.stdout.splitlines()]
    assert len(frames) >= 5 and frames[-1]["telemetry"]["mode"] == "active" and frames[-1]["truth"] is not None
    time.sleep(7.0)  # the speed quintic (2 s) and the admittance settle
    assert recorder.wait_exit(30) == 0, recorder.stderr
    rec_out = "\n".join(recorder.out_lines)
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0, d.stderr
    sim.stop()
    tel = tap.close()

    # the stream has every cycle at the configured rate (decimation 1 by default; on a
    # single-CPU host the rig decimates): sequence numbers step by the decimation
    cfg = load_config(rig.config_paths())
    dec = cfg.telemetry.decimation
    rate_hz = 1e6 / cfg.loop.period_us / dec
    seq = np.array([m["seq"] for m in tel])
    assert len(seq) > 15.0 * rate_hz and np.all(np.diff(seq) == dec), np.flatnonzero(np.diff(seq) != dec)[:5]

    events = [(log_ns, m["message"]) for _, log_ns, m in read_messages(rig.mcap, {"/exo/events"})]
    t_set = next(ns for ns, msg in events if "parameters set by" in msg and "admittance.kd" in msg)
    stamp = np.array([m["stamp_ns"] for m in tel])
    q_d = np.array([m["q_d_rad"] for m in tel])
    q_r = np.array([m["q_r_rad"] for m in tel])
    tau_hat = np.array([m["tau_ext_hat_nm"] for m in tel])
    walking = np.array([m["mode"] == "active" for m in tel])
    s = (stamp - t_set) / 1e9
    before = walking & (s > -4.0) & (s < 0.0)
    after = walking & (s > 3.5) & (s < 6.5)
    assert before.sum() > 3.0 * rate_hz and after.sum() > 2.5 * rate_hz
    # admittance: the offset follows −τ̂/K_d with the new K_d (hip: 2 N·m → 0.02 then 0.04 rad)
    offset_before = np.mean(q_r[before] - q_d[before], axis=0)
    offset_after = np.mean(q_r[after] - q_d[after], axis=0)
    for j in (0, 1):
        assert abs(offset_before[j]) == pytest.approx(abs(np.mean(tau_hat[before, j])) / 100.0, rel=0.3)
        assert abs(offset_after[j]) == pytest.approx(abs(np.mean(tau_hat[after, j])) / 50.0, rel=0.3)
    assert abs(offset_after[0]) / abs(offset_before[0]) == pytest.approx(2.0, rel=0.3)
    # cadence: the gait's period shrinks by the speed factor
    t_tel = np.array([m["t_ctrl_s"] for m in tel])  # the gait's clock (it waits out stale feedback)
    long_before = walking & (s > -5.0) & (s < 0.0)
    long_after = walking & (s > 2.5) & (s < 7.5)
    assert gait_speed(t_tel[long_before], q_d[long_before]) == pytest.approx(1.0, abs=0.03)
    assert gait_speed(t_tel[long_after], q_d[long_after]) == pytest.approx(1.2, abs=0.03)
    # no jump: around the change q_r moves per cycle no more than it does while walking
    near = walking & (np.abs(s) < 0.5)
    step_near = np.abs(np.diff(q_r[near], axis=0)).max(axis=0)
    step_walk = np.abs(np.diff(q_r[before], axis=0)).max(axis=0)
    assert np.all(step_near <= 1.5 * step_walk + 1e-4), (step_near, step_walk)

    # the clean stop left a complete MCAP that the mcap library reads with its summary
    from mcap.reader import make_reader

    with open(rig.mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    topics = {c.topic: c for c in summary.channels.values()}
    assert {"/exo/cycle", "/exo/joint_states", "/exo/events", "/exo/params"} <= set(topics)
    assert summary.schemas[topics["/exo/joint_states"].schema_id].name == "foxglove.JointStates"
    assert summary.schemas[topics["/exo/events"].schema_id].name == "foxglove.Log"
    n_cycles = summary.statistics.channel_message_counts[topics["/exo/cycle"].id]
    assert n_cycles == sum(1 for _ in read_messages(rig.mcap, {"/exo/cycle"})) > len(tel) - 10
    changes = [m for _, _, m in read_messages(rig.mcap, {"/exo/params"})]
    assert changes and "exoctl" in changes[0]["by"] and changes[0]["changed"]["admittance.kd"] == [50.0, 50.0]

    # `exoctl record` took the Zenoh keys into an MCAP that `exoctl report` reads
    assert "recorded" in rec_out
    rep = subprocess.run(
        [exe("exoctl"), "report", str(tmp_path / "rec.mcap"), "--out", str(tmp_path / "rep"), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert rep.returncode == 0, rep.stderr
    m = json.loads(rep.stdout)
    assert m["cycles"] > 3.0 * rate_hz and m["sequence_gaps"] == 0 and m["estimation_rmse_nm"] is not None


BAD_SETS = [
    # (CLI words, what the refusal names)
    (["admittance.kd=nan,100"], "finite"),
    (["admittance.bd=inf,20"], "finite"),
    (["admittance.kd=-5,100"], "admittance.kd"),
    (["admittance.md=0,0.5"], "admittance.md"),
    (["gait.speed=5"], "gait.speed"),
    (["gait.speed=fast"], "gait.speed"),
    (["admittance.kd=80"], "[hip, knee]"),
    (["admittance.kd=80,80,80"], "[hip, knee]"),
    (["foo.bar=1"], "unknown parameter"),
    (["mode=sprint"], "mode"),
    (["safety.torque_max_nm=30,30"], "config file's limit"),
    (["admittance.kd=80,80", "gait.speed=9"], "gait.speed"),  # all or nothing
]
BAD_RAW = [
    (b'{"set": {"admittance.kd": [80, ', "malformed JSON"),
    (b'{"set": {"admittance.kd": [NaN, 80]}}', "finite"),
    (b'{"set": {"admittance.kd": [1e400, 80]}}', "finite"),
    (b'["admittance.kd", 80]', "expected"),
    (json.dumps({"set": {"admittance.kd": [80, 80]}, "by": "x" * 9000}).encode(), "refused"),
    (b'{"set": {"gait.amplitude": true}}', "gait.amplitude"),
]


def test_bad_inputs_are_refused_with_a_reason_and_change_nothing(rig) -> None:
    rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon("--autostart")
    wait_mode(rig, "active")
    with rig.client() as c:
        before = c.params()["params"]
    # One CPU (vcan-vm): a CLI's start takes 2.65 s of CPU there (measured, idle), of the ~10 %
    # a walking rig leaves; one timed out at 30 s. There a non-finite value, a range refusal and the
    # all-or-nothing set; every one on this host's bus (the bus plays no part in a refusal).
    cases = [BAD_SETS[0], BAD_SETS[4], BAD_SETS[-1]] if rig.single_cpu else BAD_SETS
    for words, reason in cases:
        r = rig.cli("set", *words)
        assert r.returncode in (1, 2), (words, r.returncode, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and reason in lines[0], (words, r.stderr)
    with rig.client() as c:
        for payload, reason in BAD_RAW:
            reply = c.set_raw(payload)
            assert reply is not None and reply["ok"] is False and reason in reply["error"], (payload[:60], reply)
        after = c.params()["params"]
    assert after == before
    assert d.p.poll() is None  # still walking
    events = [m["message"] for _, _, m in read_messages(rig.mcap, {"/exo/events"})] if rig.mcap.exists() else []
    assert not any("parameters set" in e for e in events)


def test_status_without_a_daemon_says_so_and_exits_3(tmp_path) -> None:
    t0 = time.monotonic()
    r = subprocess.run(
        [exe("exoctl"), "status", "--connect", f"tcp/127.0.0.1:{free_loopback_port()}", "--timeout", "1"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    took = time.monotonic() - t0
    assert r.returncode == 3
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no daemon" in lines[0], r.stderr
    assert took < 1.0 + 6.0  # the timeout plus the interpreter's start on a busy host


def test_report_recovers_a_sigkilled_daemons_record(rig, tmp_path) -> None:
    rig.start_motorsim("patient.scenario=paper-eq33")
    d = rig.start_daemon("--autostart")
    wait_mode(rig, "active")
    time.sleep(5.0)
    period_s = load_config(rig.config_paths()).loop.period_us * 1e-6
    # What the interface had yet to record (ring and writer's queue) is lost with it in a kill
    # of the whole service: a recovery is judged on a live one (CI: one 3.6 s behind on a host
    # computing at half speed lost 3.6 s). Its status is up to 1/status_hz old.
    with rig.client() as c:
        deadline = time.monotonic() + rig.patience_s(20.0)  # vcan-vm: 8.9 s behind after 20 s
        while True:
            st = c.status()
            tel = st["telemetry"]
            behind_s = (tel["behind_rows"] + tel["mcap"]["queued"] / 2) * period_s
            if behind_s < 0.3 or time.monotonic() > deadline:
                break
            time.sleep(0.1)
    assert behind_s < 0.3, f"the interface stayed {behind_s:.1f} s behind the loop"
    interface_pid = st["interface"]["pid"]
    t_kill = time.time_ns()
    # the whole service, as systemd's SIGKILL does: left alone, the interface closed the record
    # (on one CPU once before the test's copy of it, which was then complete)
    os.kill(interface_pid, signal.SIGKILL)
    d.kill()
    # report and comparison read the same bytes
    killed = tmp_path / "killed.mcap"
    shutil.copyfile(rig.mcap, killed)
    assert not is_complete(killed)
    r = subprocess.run(
        [exe("exoctl"), "report", str(killed), "--truth", str(rig.truth), "--out", str(tmp_path / "rep"), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    session = load_session([killed])
    lost_s = (t_kill - session.stamp_ns[-1]) / 1e9
    assert lost_s <= 1.2 + behind_s + 0.25, (lost_s, behind_s)  # flush_s 0.5, the chunk being written, the lag
    # every recovered row is counted, and they span the walk: on a host that made the loop skip
    # deadlines (counted, not lost) there are fewer rows than 5 s of periods (CI: 3 664)
    assert m["cycles"] == len(session.t_s) and session.t_s[-1] - session.t_s[0] > 0.8 * 5.0
    assert len(session.t_s) > 0.5 * 5.0 / period_s
    assert (tmp_path / "rep" / "metrics.json").exists() and max(m["estimation_rmse_nm"]) < 1.0
