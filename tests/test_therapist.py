"""The therapist's record end to end: exo-motorsim, exoctld and `exoctl` as separate processes,
sessions started with a patient through Zenoh, indexed by the daemon, listed and drawn by the CLI.

The sessions walk the normal gait at 3 km/h (a stride of 1.59 s; the paper's is 28.9 s), so that
a session of 5 s holds two whole strides. Not a bus test: the host's udp_multicast bus only.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import stat
import subprocess
import sys
import threading
import time

import pytest
from conftest import CONFIG, ROOT, exe
from support.rig import TEST_BLENDS, TEST_STOP, wait_mode
from support.schemas import check_record

from exoctl.config.settings import load_config
from exoctl.core.normative import stride_time_s
from exoctl.record.mcaplog import is_complete, read_messages

pytestmark = pytest.mark.slow
WALKING_KMH = 3.0
STRIDE_S = stride_time_s(WALKING_KMH, 1.75)  # the sessions' gait, at the shipped body height
FAST_GAIT = f'[gait]\nkind = "normal"\nspeed_kmh = {WALKING_KMH}\n'
WALK_S = 5.0


def offline(*args: str) -> subprocess.CompletedProcess:
    """exoctl's commands that need no daemon (they read the index)."""
    return subprocess.run([exe("exoctl"), "--config", str(CONFIG), *args], capture_output=True, text=True, timeout=60)


def index_rows(rig) -> list[dict]:
    path = rig.tmp / "logs" / "sessions.sqlite"
    if not path.exists():
        return []
    db = sqlite3.connect(path)
    try:
        return [json.loads(r[0]) for r in db.execute("SELECT summary FROM sessions ORDER BY started_ns")]
    except sqlite3.OperationalError:
        return []
    finally:
        db.close()


def wait_rows(rig, n: int, timeout_s: float = 30.0) -> list[dict]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rows = index_rows(rig)
        if len(rows) >= n:
            return rows
        time.sleep(0.2)
    raise AssertionError(f"{len(index_rows(rig))} sessions indexed within {timeout_s} s, expected {n}")


@pytest.mark.parametrize("bus", ["udp"], indirect=True)
def test_two_sessions_of_one_patient_are_two_rows_a_trend_and_live_strides(rig, tmp_path) -> None:
    fast = rig.overlay("fast-gait.toml", FAST_GAIT)
    # a patient who pulls towards a gait of their own (spring): released between the sessions, the
    # leg follows them within its range (eq. 33's pure torque pushed it past the knee's limit: CI)
    rig.start_motorsim("patient.scenario=spring", 'patient.options={"start_s": 0.0}')
    d = rig.start_daemon(overlays=(fast,))
    strides: list[bytes] = []
    lock = threading.Lock()
    with rig.client() as c:
        wait_mode(c, "idle")

        def on_stride(_k: str, payload: bytes) -> None:
            with lock:
                strides.append(payload)

        sub = c.subscribe("exo/leg1/strides", on_stride, from_daemon=True)  # only the daemon's own
        # hostile patient fields are refused by the daemon itself, one line, and nothing moves
        for bad in ("Anna Smith", "anna", 7, "P" * 5000, {"id": "P001"}, "P001\u202e"):
            r = c.command("start", {"patient": bad, "by": "test"})
            assert r is not None and r["ok"] is False and "patient" in r["error"], (bad, r)
            assert "\n" not in r["error"] and len(r["error"]) < 200
        assert c.status()["mode"] == "idle" and c.bad_samples == 0
        for k in range(2):
            r = rig.cli("start", "--patient", "P001")
            assert r.returncode == 0, r.stderr
            st = wait_mode(c, "active")
            time.sleep(WALK_S / 2)
            st = c.status()
            assert st["session"]["patient"] == "P001" and st["session"]["walking"]  # the console's numbers
            time.sleep(WALK_S / 2)
            r = rig.cli("stop", "--release")  # the therapist's release (its damping: tests/test_cycle.py)
            assert r.returncode == 0 and "releasing once standing" in r.stdout, (r.stdout, r.stderr)
            wait_mode(c, "idle", 30.0)
            rows = wait_rows(rig, k + 1)
        sub.undeclare()
        assert c.bad_samples == 0
    rows = wait_rows(rig, 2)
    assert [r["patient"] for r in rows] == ["P001", "P001"]
    for r in rows:
        assert r["steps"] >= 2 and r["cadence_per_min"] == pytest.approx(60.0 / STRIDE_S, rel=0.05)
        assert len(r["rom_rad"]) == 2 and all(x > 0.1 for x in r["rom_rad"])
        # the spring patient's work over a walk is where its own gait happens to lie against the
        # robot's (0.37 J to over 0.5 J seen); with nobody pushing it is 0.00-0.01 J
        assert len(r["participation_j"]) == 2 and max(abs(w) for w in r["participation_j"]) > 0.1
        assert r["operator"].startswith("[local]") and not r["recovered"]
        assert WALK_S - 1.0 < r["walk_time_s"] < WALK_S + 4.0
    with lock:
        live = [json.loads(p) for p in strides]
    assert len(live) == sum(r["steps"] for r in rows)  # each stride published as it ended
    assert {s["session"] for s in live} == {r["id"] for r in rows}
    assert live[0]["work_j"] == pytest.approx(rows[0]["strides"][0]["work_j"])
    # the CLI over the same index; its files the owner's alone
    index = rig.tmp / "logs" / "sessions.sqlite"
    assert stat.S_IMODE(index.stat().st_mode) == 0o600
    r = offline("sessions", "--patient", "P001", "--json", "--index", str(index))
    assert r.returncode == 0 and len(json.loads(r.stdout)) == 2, r.stderr
    r = offline("progress", "--patient", "P001", "--out", str(tmp_path / "trend"), "--index", str(index))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "trend" / "trend-participation.png").stat().st_size > 5000
    # each session's page, drawn by the daemon's child process
    page = rig.tmp / "logs" / "sessions" / rows[0]["id"] / "summary.html"
    deadline = time.monotonic() + 60
    while not page.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert "P001" in page.read_text()
    assert d.stop() == 0
    # the record holds both sessions (begin and end) and their strides
    assert is_complete(rig.mcap)
    events = [(m["event"], m["id"]) for _, _, m in read_messages(rig.mcap, {"/exo/session"})]
    assert events == [(e, r["id"]) for r in rows for e in ("begin", "end")]
    assert len(list(read_messages(rig.mcap, {"/exo/stride"}))) == len(live)
    counts = check_record(rig.mcap)  # every message valid against its channel's schema, as Foxglove loads it
    assert counts["/exo/session"] == 4 and counts["/exo/stride"] == len(live)


@pytest.mark.parametrize("bus", ["udp"], indirect=True)
def test_a_killed_daemons_session_is_indexed_when_its_record_is_recovered(rig) -> None:
    rig.start_motorsim("patient.scenario=paper-eq33")
    d = rig.start_daemon()
    with rig.client() as c:
        wait_mode(c, "idle")
        assert rig.cli("start", "--patient", "P007").returncode == 0
        wait_mode(c, "active")
        time.sleep(5.0)
        interface_pid = c.status()["interface"]["pid"]
    os.kill(interface_pid, signal.SIGKILL)  # the whole service, as systemd's SIGKILL does
    d.kill()
    assert not is_complete(rig.mcap) and index_rows(rig) == []
    second = rig.start_daemon("--mcap", str(rig.tmp / "exoctld-2.mcap"), notify=False)
    (row,) = wait_rows(rig, 1, 60.0)
    assert row["patient"] == "P007" and row["recovered"] is True and row["record"] == str(rig.mcap)
    assert 3.0 < row["walk_time_s"] < 7.0
    assert row["operator"].startswith("[local]")
    assert second.stop() == 0
    assert len(index_rows(rig)) == 1  # the next start does not index it again


@pytest.mark.parametrize("bus", ["udp"], indirect=True)
def test_a_demo_with_a_patient_is_indexed_where_exoctl_sessions_looks(bus, tmp_path) -> None:
    """The README's main job (tools/dev.py demo: 2 km/h) with a patient, from the clinician's
    folder: its steps at the cadence Grieve & Gear's law gives that speed, the index under ./logs
    (where `exoctl sessions` looks), the demo's metrics with the patient's numbers. (Two sessions
    of one patient as two rows and a trend: the test above, on the same index code.)"""
    sys.path.insert(0, str(ROOT / "tools"))
    import dev  # the README's main job's options

    sys.path.pop(0)
    duration_s = 8.0
    short = tmp_path / "short.toml"  # the rig's blends and shutdown hold: what is judged here is the walk
    short.write_text(TEST_BLENDS + TEST_STOP)
    r = subprocess.run(
        [exe("exoctl"), "demo", *dev.demo_args(["--patient", "P001", "--duration", f"{duration_s:g}"])]
        + ["--config", str(short), "--out", "out/demo1"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads((tmp_path / "out/demo1/metrics.json").read_text())
    stride_s = stride_time_s(2.0, load_config([CONFIG]).gait.body_height_m)  # 2.01 s: 3-4 strides in 8 s
    assert m["steps"] >= int(duration_s / stride_s) - 1, (m["steps"], stride_s)  # the last may be cut
    assert m["cadence_per_min"] == pytest.approx(60.0 / stride_s, rel=0.02), (m["cadence_per_min"], stride_s)
    assert f"steps (gait cycles): {m['steps']}" in r.stdout and not m["faults"]
    assert len(m["participation_j"]) == 2 and len(m["participation_truth_j"]) == 2
    assert (tmp_path / "out/demo1/summary.html").exists()
    r = subprocess.run(
        [exe("exoctl"), "sessions", "--patient", "P001", "--json"], capture_output=True, text=True, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert len(rows) == 1 and rows[0]["patient"] == "P001" and 6.0 < rows[0]["walk_time_s"] < 9.0
    r = subprocess.run(
        [exe("exoctl"), "progress", "--patient", "P001", "--out", "trend"], capture_output=True, text=True, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "trend" / "trend-walk_time.png").stat().st_size > 5000
