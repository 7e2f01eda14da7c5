"""Whether this host gives a loop what a hardware-in-the-loop test needs to judge the code."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

# When a host is too starved for a hardware-in-the-loop test to judge the code (docs/testing.md,
# "The host check", says what these were measured against):
OVERLOAD_OVERRUN_FRACTION = 0.01  # the daemon overran more than this of its cycles
OVERLOAD_WORK_OF_PERIOD = 0.75  # ...or its median work took more than this of the period
OVERLOAD_PROBE_LATE = 0.02  # a bare sleeper at the loop's rate woke over half a period late this often
SLOW_HOST_WORK_OF_PERIOD = 0.45  # a host at about half speed (the rig then does not fit) ...
COMPUTE_PROBE_MS = 12.0  # ... confirmed by a fixed pure-Python workload (best of 5, a good spell)
SLOW_HOST_PROBE_RATIO = 1.5  # taking this many times COMPUTE_PROBE_MS, so a slow cycle of ours still fails


def compute_probe_ms() -> float:
    """The best of five timings of a fixed pure-Python workload, in ms."""
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        x = 0
        for i in range(100_000):
            x += i * i % 7
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


# The hypervisor's steal time, as a share of all CPUs' time over the test: 0 % on healthy
# runs here; 14-25 % in three runs of a bad spell here, whose loops overran 11-21 % of their
# cycles (a SCHED_FIFO process stolen from mid-cycle).
OVERLOAD_STEAL = 0.05


def cpu_times() -> tuple[int, int]:
    """(all CPUs' time, the part the hypervisor took: steal), in clock ticks since boot."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return sum(fields[:8]), fields[7] if len(fields) > 7 else 0


_PROBE = """
import os, sys, time
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
except OSError:
    pass
period = int(sys.argv[2]) * 1000
t0 = time.monotonic_ns()
lates = []
for k in range(1, int(sys.argv[1]) + 1):
    deadline = t0 + k * period
    time.sleep(max(0, deadline - time.monotonic_ns()) * 1e-9)
    lates.append(time.monotonic_ns() - deadline)
print(sum(late > period // 2 for late in lates) / len(lates), max(lates) / 1e6)
"""


def probe_host(period_us: int = 1000, seconds: float = 3.0) -> tuple[float, float]:
    """(fraction of a bare SCHED_FIFO sleeper's wake-ups, one per period, later than half a
    period; its worst lateness in ms)."""
    wakes = str(int(seconds * 1e6 / period_us))
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, wakes, str(period_us)], capture_output=True, text=True, timeout=30 + seconds
    )
    late, worst = out.stdout.split()
    return float(late), float(worst)


def loop_figures(stderr: str) -> tuple[int, int, float] | None:
    """(cycles, overruns, work p50 in µs) from exoctld's last loop line, if it printed one."""
    found = re.findall(r"loop: (\d+) cycles, (\d+) overruns.*?work p50 (\d+)", stderr)
    if not found:
        return None
    cycles, overruns, work = found[-1]
    return int(cycles), int(overruns), float(work)
