"""The loop is isolated from what runs beside it: the real daemon, emulator and clients.

These assert behaviour (no fault, every query answered, the interface restarted, the
walk stopped safely without one), not timing: bench/bench_stress.py measures that.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from exoctl.config.settings import load_config
from exoctl.record.mcaplog import read_messages
from exoctl.record.score import load_session

pytestmark = pytest.mark.slow


def wait_for(pred, timeout_s: float, what: str, step_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = pred()
        if last:
            return last
        time.sleep(step_s)
    raise AssertionError(f"{what} not within {timeout_s} s (last: {last})")


def walking(rig, *sim_sets: str, overlays=(), args=("--autostart",)):
    rig.start_motorsim("patient.scenario=paper-eq33", *sim_sets)
    d = rig.start_daemon(*args, overlays=overlays)
    c = rig.client()
    try:
        wait_for(lambda: (c.status() or {}).get("mode") == "active", 20, "walking")
    except AssertionError as e:
        raise AssertionError(f"{e}; exoctld said: {d.stderr[-1500:]}") from None
    return d, c


def events(rig) -> list[str]:
    msgs = []
    for path in sorted(rig.mcap.parent.glob(rig.mcap.stem + "*.mcap")):
        msgs += [m["message"] for _, _, m in read_messages(path, {"/exo/events"})]
    return msgs


def test_a_killed_interface_is_restarted_while_the_walk_goes_on_then_a_query_flood_is_bounded(rig) -> None:
    """One walk, two things beside it: the interface killed (a new one, the walk going on
    without a torque step), then a flood of queries (answered, bounded per client, no change)."""
    rig.require_steady_loop()
    # a bound this flood exceeds on any host (CI's slowed one managed 166 queries/s from
    # 8 threads, this one 40, under the default 200/s: never "busy")
    bound = rig.overlay("bound.toml", "[interface]\nclient_rate_hz = 20.0\nclient_burst = 20\n")
    d, c = walking(rig, overlays=(bound,))
    c.close()
    time.sleep(2.0)  # before the patient pushes (eq. 33 from 5 s): a torque step would stand out
    with rig.client() as k:  # the kill's polls from a client of their own (the bound is per client)
        first = k.status()["interface"]
        t_kill = time.time_ns()
        os.kill(first["pid"], signal.SIGKILL)
        back = wait_for(
            lambda: (k.status() or {}).get("interface", {}).get("pid") not in (None, first["pid"]) and k.status(),
            20,
            "a new interface process",
        )
    assert back["interface"]["generation"] == first["generation"] + 1 and back["mode"] == "active"
    assert back["loop"]["interface_restarts"] == 1

    c = rig.client()
    before = c.params()["params"]
    counts = {"ok": 0, "refused": 0, "busy": 0, "none": 0, "accepted_bad": 0}
    lock = threading.Lock()
    end = time.monotonic() + 4.0

    def flood(i: int) -> None:
        n = 0
        while time.monotonic() < end:
            n += 1
            if n % 3 == 0:
                r = c.set({"admittance.kd": [100.0, -5.0]}, f"flood-{i}")
                kind = (
                    None if r is None else ("busy" if r.get("busy") else ("accepted_bad" if r.get("ok") else "refused"))
                )
            else:
                r = c.status() if n % 3 == 1 else c.params()
                kind = None if r is None else ("busy" if r.get("busy") else "ok")
            with lock:
                counts[kind or "none"] += 1

    threads = [threading.Thread(target=flood, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    time.sleep(1.0)  # this client's own bound refills
    st = c.status()
    assert counts["none"] == 0 and counts["accepted_bad"] == 0, counts
    assert counts["busy"] > 0 and counts["ok"] > 0 and counts["refused"] > 0, counts  # bounded, still serving
    assert c.params()["params"] == before
    assert st["mode"] == "active" and st["fault"] is None, (st["mode"], st["fault"])
    # another client is not held up by this one's bound
    with rig.client() as other:
        assert other.status()["mode"] == "active"
    c.close()
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    restarted = rig.mcap.with_name(f"{rig.mcap.stem}-r1.mcap")
    assert restarted.exists()
    ev = events(rig)
    assert any("exited (code -9)" in e for e in ev) and not any("→ fault" in e for e in ev), ev
    s = load_session([rig.mcap, restarted])
    order = np.argsort(s.seq)
    tau, stamp, seq = s.tau_sent[order], s.stamp_ns[order], s.seq[order]
    ok = np.diff(seq) == 1
    step = np.abs(np.diff(tau, axis=0)).max(axis=1)[ok]
    near = np.abs(stamp[1:][ok] - t_kill) < 1e9
    assert near.sum() > 100 and step[near].max() < 3 * np.percentile(step[~near], 99) + 0.05  # no torque step
    assert seq[-1] - seq[0] + 1 - len(np.unique(seq)) < 1000  # at most the killed one's unflushed chunk lost


def test_a_stuck_interface_is_killed_and_replaced(rig) -> None:
    # an outage (its silence, the replacement's start) ends the walk after max_outage_s: on one
    # CPU a replacement's start alone may take that, and this test is of the replacement
    stuck = rig.overlay("stuck.toml", "[interface]\nstuck_after_s = 1.5\nmax_outage_s = 120.0\n")
    d, c = walking(rig, overlays=(stuck,))
    before = c.status()
    pid = before["interface"]["pid"]
    os.kill(pid, signal.SIGSTOP)
    try:
        replaced = lambda: (c.status() or {}).get("interface", {}).get("pid") not in (None, pid)  # noqa: E731
        wait_for(replaced, rig.patience_s(20), "a replacement")
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
    st = c.status()
    # the loop walked on through it: no fault of its own meanwhile (on one CPU a host's pause
    # may have faulted the walk before the test stopped the interface: vcan-vm, a 504 ms
    # silence of the emulator 9 s into the walk; that fault is then the one still latched)
    assert st["mode"] == before["mode"] and st["fault"] == before["fault"], (before["fault"], st["fault"], st["loop"])
    assert before["mode"] == "active" or (rig.single_cpu and before["fault"]["kind"] == "feedback"), before["fault"]
    c.close()
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    assert any("silent after" in e and "killed, restarting" in e for e in events(rig))


PAUSE_S = 2.0  # under stuck_after_s (3 s) with room for its first beat after it (a slowed host: 0.7 s)


def test_an_interface_paused_for_seconds_records_every_cycle_and_publishes_only_live_ones(rig) -> None:
    d, c = walking(rig)
    pid = c.status()["interface"]["pid"]
    seqs: list[int] = []
    sub = c.subscribe("exo/leg1/telemetry", lambda k, p: seqs.append(json.loads(p)["seq"]))
    time.sleep(1.0)
    telemetry = load_config(rig.config_paths()).telemetry
    live_s, per_s = telemetry.live_within_ms * 1e-3, rig.cycle_hz / telemetry.decimation  # published a second
    shed_before = c.status()["telemetry"]["shed"]  # a start-up spell may have shed some already
    paused_ns = time.time_ns()
    os.kill(pid, signal.SIGSTOP)  # a starved interface, in the extreme: the loop walks on meanwhile
    time.sleep(PAUSE_S)
    os.kill(pid, signal.SIGCONT)
    resumed_ns = time.time_ns()

    last_before = seqs[-1]

    def after_pause():  # a live sample again, and a status made after the pause (the cached one comes first)
        if not seqs or seqs[-1] < last_before + PAUSE_S * rig.cycle_hz:
            return None
        s = c.status()
        return s if s and s["stamp_ns"] > resumed_ns + 1_000_000_000 else None

    # It need not have caught up (on a host slowed to half speed it may not, for minutes):
    # what was stale is shed, and the record is whole once the daemon has waited for it.
    st = wait_for(after_pause, 30, "live telemetry and a status after the pause")
    sub.undeclare()
    c.close()
    d.signal(signal.SIGTERM)
    assert d.wait_exit(120) == 0  # it waits for the interface to finish the record
    assert st["interface"]["pid"] == pid and st["mode"] == "active", (st["interface"], st["fault"])
    shed = st["telemetry"]["shed"] - shed_before
    # what came in during the pause, less the last live_within_ms (1 s) of it, was too old to publish
    # (at most every cycle from the pause to that status)
    since_pause_s = (st["stamp_ns"] - paused_ns) * 1e-9
    assert 0.6 * (PAUSE_S - live_s) * per_s < shed < since_pause_s * per_s, st["telemetry"]
    jumps = np.diff(np.asarray(seqs))
    assert jumps.min() >= 1 and jumps.max() > 0.6 * (PAUSE_S - live_s) * rig.cycle_hz, (jumps.max(), shed)  # one gap
    rows = [m["seq"] for _, _, m in read_messages(rig.mcap, {"/exo/cycle"})]
    assert rows[0] == 0 and np.all(np.diff(rows) == 1), np.flatnonzero(np.diff(rows) != 1)[:5]  # every cycle recorded
    stats = json.loads(rig.daemon_stats.read_text())
    assert len(rows) == stats["cycles"] and stats["rows_dropped"] == 0, (len(rows), stats["cycles"])


def test_without_an_interface_for_too_long_the_loop_stops_the_walk_safely(rig) -> None:
    never = rig.overlay("outage.toml", "[interface]\nrestart_after_s = 60.0\nmax_outage_s = 1.5\n")
    d, c = walking(rig, overlays=(never,))
    pid = c.status()["interface"]["pid"]
    c.close()
    t_kill = time.time_ns()
    os.kill(pid, signal.SIGKILL)
    # the outage bound, the blend, the bounded hold, a margin (the loop says what it did at its end:
    # no interface hears it before)
    cfg = load_config(rig.config_paths())
    time.sleep(1.5 + cfg.gait.stop_s + cfg.stop.shutdown_hold_s + 3.0)
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    err = d.stderr
    assert "stop requested by exoctld (no interface for" in err, err[-2000:]
    assert "→ fault" not in err
    # no operator can release it: the hold ends by its shutdown bound, or earlier where the
    # patient relaxed (the eq33 push rises and falls: once in 7 runs this session), then the damping
    said = err[err.find("stop requested by exoctld") :]
    ended = "no interface: held" in said or "releasing: the patient relaxed" in said
    assert "mode stopping → holding" in said and ended and "mode holding → idle" in said, said
    stats = json.loads(rig.daemon_stats.read_text())
    assert stats["interface_restarts"] == 0 and not stats["faults"]
    del t_kill


def test_monitor_record_and_a_subscriber_at_once_see_every_cycle(rig, tmp_path) -> None:
    rig.require_steady_loop()
    d, c = walking(rig)
    rec = tmp_path / "recorded.mcap"
    mon = subprocess.Popen(
        rig.cli_args("monitor", "--duration", "6", "--rate", "20"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=rig.bus.child_env(),
        text=True,
    )
    recp = subprocess.Popen(
        rig.cli_args("record", "--out", str(rec), "--duration", "6"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=rig.bus.child_env(),
        text=True,
    )
    rig.extra_procs += [mon, recp]
    seqs: list[int] = []
    sub = c.subscribe("exo/leg1/telemetry", lambda k, p: seqs.append(json.loads(p)["seq"]))
    time.sleep(6.0)
    sub.undeclare()
    assert mon.wait(20) == 0 and recp.wait(20) == 0, (mon.stderr.read(), recp.stderr.read())
    st = c.status()
    c.close()
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    a = np.asarray(seqs)
    assert len(a) > 4000 and np.all(np.diff(a) == 1), (np.flatnonzero(np.diff(a) != 1)[:5], len(a), st["telemetry"])
    assert st["mode"] == "active" and st["fault"] is None, (st["mode"], st["fault"], st.get("loop"))
    recorded = [m for _, _, m in read_messages(rec, {"exo/leg1/telemetry"})]
    assert len(recorded) > 4000


def test_beside_two_cpu_hogs_the_walk_goes_on_and_the_policy_is_reported(rig) -> None:
    rig.require_steady_loop()
    d, c = walking(rig)
    hogs = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(2)]
    rig.extra_procs += hogs
    try:
        time.sleep(6.0)
        st = c.status()
    finally:
        for h in hogs:
            h.kill()
    assert st["mode"] == "active" and st["fault"] is None, (st["mode"], st["fault"])
    rt = st["realtime"]
    assert rt["policy"] in ("SCHED_FIFO", "SCHED_OTHER") and "mlockall" in rt
    iface = st["interface"]["pid"]  # the interface process, ahead of the hogs for its CPU
    assert os.getpriority(os.PRIO_PROCESS, iface) == load_config(rig.config_paths()).interface.nice == -10
    if rt["policy"] == "SCHED_OTHER":  # refused here: said once, in the events
        assert any("SCHED_FIFO" in e and "refused" in e for e in events(rig))
    c.close()
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    stats = json.loads(rig.daemon_stats.read_text())
    assert stats["realtime"]["policy"] == rt["policy"] and stats["cycles"] > 5000


def test_a_paused_emulator_does_not_replay_the_blind_commands_into_a_kick(rig) -> None:
    """The emulator SIGSTOPped for 150 ms, three times, while the daemon walks on: the frames
    sent meanwhile (the daemon had no replies, its command held) are not replayed as motion;
    the leg stays well under its velocity limit and nothing faults."""
    rig.require_steady_loop()
    d, c = walking(rig)
    sim = rig.procs[0]
    time.sleep(2.0)
    for _ in range(3):
        os.kill(sim.p.pid, signal.SIGSTOP)
        try:
            time.sleep(0.15)
        finally:  # never leave it stopped: the rig's cleanup could not end it gently
            os.kill(sim.p.pid, signal.SIGCONT)
        time.sleep(1.5)
    st = c.status()
    c.close()
    d.signal(signal.SIGTERM)
    assert d.wait_exit(30) == 0
    assert st["mode"] == "active" and st["fault"] is None, (st["mode"], st["fault"])
    sim.stop()
    counts = json.loads(rig.stats.read_text())["counts"]
    assert counts["pauses_frozen_with_frames"] >= 3, counts
    assert counts["backlog_frames_frozen"] > 0, counts  # the frames it read late after each, frozen too
    session = load_session([rig.mcap])
    walk = np.array([m == "active" for m in session.mode])
    assert (np.abs(session.dq[walk]).max(axis=0) < 0.5 * np.array([4.0, 6.0])).all(), np.abs(session.dq).max(axis=0)
