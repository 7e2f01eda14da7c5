"""The loop's watch over its interface process: a stuck one is killed, a starved one is left
to run, and an outage of either ends the walk after max_outage_s (real child processes)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import CONFIG

from exoctl.config.settings import load_config
from exoctl.core.modes import Mode, RequestKind
from exoctl.runtime.ipc import H, unpack
from exoctl.runtime.loop import Counters
from exoctl.runtime.sdnotify import Notifier
from exoctl.runtime.supervisor import PROBE_S, InterfaceSupervisor, main_thread

STUCK_AFTER_S = 0.4
MAX_OUTAGE_S = 2.5
SPIN = "while True: pass"

pytestmark = pytest.mark.skipif(main_thread(os.getpid()) is None, reason="no /proc/PID/task/PID/stat here")


class Ring:
    """What the supervisor says to its interface (the shared ring's put)."""

    def __init__(self) -> None:
        self.messages: list[Any] = []

    def put(self, data: bytes) -> bool:
        self.messages.append(unpack(data))
        return True


class Header(dict):
    def __missing__(self, key: int) -> int:
        return 0


def watcher(tmp_path: Path, child: subprocess.Popen) -> tuple[InterfaceSupervisor, Ring, Header]:
    overlay = tmp_path / "watch.toml"
    overlay.write_text(f"[interface]\nstuck_after_s = {STUCK_AFTER_S}\nmax_outage_s = {MAX_OUTAGE_S}\n")
    region, ring = type("Region", (), {"header": Header()})(), Ring()
    sup = InterfaceSupervisor(
        load_config([CONFIG, overlay]),
        None,
        region,
        ring,
        None,
        Counters(("interface_restarts",)),  # type: ignore[arg-type]
        Notifier(""),
        lambda: [],
    )
    sup.proc = child
    region.header[H["interface_heartbeat_ns"]] = time.monotonic_ns()  # it beat once, then fell silent
    return sup, ring, region.header


def watch(sup: InterfaceSupervisor, seconds: float, until: Any = lambda: False) -> list[Any]:
    """supervise() as the loop's housekeeping calls it (every 0.1 s) while walking, for
    `seconds` or until `until()`; the stops it asked."""
    stops, end = [], time.monotonic() + seconds
    while time.monotonic() < end and not until():
        stop = sup.supervise(time.monotonic(), Mode.ACTIVE, False)
        if stop is not None:
            stops.append((time.monotonic(), stop))
        time.sleep(0.1)
    return stops


def said(ring: Ring) -> list[str]:
    return [m.message for m in ring.messages if hasattr(m, "message")]


@pytest.mark.parametrize("how", ["stopped", "blocked", "spinning"])
def test_a_silent_interface_that_is_not_waiting_for_a_cpu_is_killed_as_stuck(tmp_path: Path, how: str) -> None:
    code = SPIN if how == "spinning" else "import time; time.sleep(60)"  # flat out, or waiting on nothing
    child = subprocess.Popen([sys.executable, "-c", code])
    try:
        time.sleep(0.3)
        if how == "stopped":
            child.send_signal(signal.SIGSTOP)
        sup, ring, _ = watcher(tmp_path, child)
        t0 = time.monotonic()
        watch(sup, STUCK_AFTER_S + PROBE_S + 1.0, until=lambda: sup.proc is None)  # then: its restart
        assert child.wait(5) == -signal.SIGKILL, said(ring)
        killed = [m for m in said(ring) if "killed, restarting" in m]
        assert len(killed) == 1, said(ring)  # killed once, not once per watch until it is reaped
        assert "silent after" in killed[0] and time.monotonic() - t0 < STUCK_AFTER_S + PROBE_S + 1.5
    finally:
        child.kill()
        child.wait()


@pytest.mark.slow  # seconds: beyond the fast tier
def test_a_starved_interface_is_left_to_run_and_the_outage_stops_the_walk(tmp_path: Path) -> None:
    cpu = min(os.sched_getaffinity(0))
    # the "interface" spins at nice 19 beside two spinners at nice 0, all on one CPU: it gets
    # ~1.5 % of that CPU, and waits for it the rest of the time (starved, not stuck)
    hogs = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(2)]
    child = subprocess.Popen([sys.executable, "-c", f"import os\nos.nice(19)\n{SPIN}"])
    try:
        for p in (*hogs, child):
            os.sched_setaffinity(p.pid, {cpu})
        time.sleep(0.5)
        sup, ring, header = watcher(tmp_path, child)
        t0 = time.monotonic()
        stops = watch(sup, MAX_OUTAGE_S + 1.0)
        assert child.poll() is None, said(ring)  # never killed
        starved = [m for m in said(ring) if "starved, not stuck" in m]
        assert len(starved) == 1 and not any("killed, restarting" in m for m in said(ring)), said(ring)
        # no interface for MAX_OUTAGE_S of a walk: one stop of the loop's own, bounded
        assert len(stops) == 1, stops
        t_stop, stop = stops[0]
        assert stop.kind is RequestKind.STOP and stop.payload == {"bounded": "no interface"}
        assert MAX_OUTAGE_S - 0.3 <= t_stop - t0 <= MAX_OUTAGE_S + 0.5, t_stop - t0
        # it beats again: the outage is over, and a later one is counted afresh
        header[H["interface_heartbeat_ns"]] = time.monotonic_ns()
        assert sup.supervise(time.monotonic(), Mode.ACTIVE, False) is None
        assert not watch(sup, 1.0)
    finally:
        for p in (*hogs, child):
            p.kill()
            p.wait()
