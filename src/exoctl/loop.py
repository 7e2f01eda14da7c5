"""The fixed-rate scheduler: absolute deadlines, sleep then spin, timing statistics.

Deadlines are t0 + k·period (no drift). The loop sleeps until `spin_us` before the
deadline, then spins on the clock, so the wake-up lands within a few µs of the
deadline on an idle machine. When a cycle overruns, the missed deadlines are skipped
(counted), never made up in a burst. It never spins longer than `spin_us`, so under
SCHED_FIFO it cannot starve the machine.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import time
from array import array
from dataclasses import dataclass
from typing import Callable

import numpy as np

log = logging.getLogger("exoctl.loop")


class Histogram:
    """Counts per µs up to `max_us` (then one overflow bucket); percentiles from counts.

    `add` is one array store (cheap at 1 kHz); `summary` reads the counts through
    numpy without copying, so another thread can take it while the loop runs.
    """

    __slots__ = ("counts", "max_us", "n", "total", "peak")

    def __init__(self, max_us: int = 50_000) -> None:
        self.counts = array("q", bytes(8 * (max_us + 1)))
        self.max_us = max_us
        self.n = 0
        self.total = 0.0
        self.peak = 0.0

    def add(self, value_us: float) -> None:
        i = int(value_us)
        if i < 0:
            i = 0
        elif i > self.max_us:
            i = self.max_us
        self.counts[i] += 1
        self.n += 1
        self.total += value_us
        if value_us > self.peak:
            self.peak = value_us

    def percentiles(self, ps: tuple[float, ...]) -> list[float]:
        counts = np.frombuffer(self.counts, dtype=np.int64)
        cum = np.cumsum(counts)
        n = int(cum[-1])
        if n == 0:
            return [0.0 for _ in ps]
        return [float(np.searchsorted(cum, p / 100.0 * (n - 1), side="right")) for p in ps]

    def percentile(self, p: float) -> float:
        return self.percentiles((p,))[0]

    def summary(self) -> dict[str, float]:
        p50, p99, p999 = self.percentiles((50.0, 99.0, 99.9))
        return {"p50": p50, "p99": p99, "p999": p999, "max": self.peak,
                "mean": self.total / self.n if self.n else 0.0, "n": self.n}


@dataclass
class LoopStats:
    cycles: int = 0
    overruns: int = 0         # cycles whose work went past the next deadline
    skipped: int = 0          # deadlines missed entirely
    late_starts: int = 0      # woke more than 10 % of a period late
    consecutive_overruns: int = 0

    def as_dict(self) -> dict[str, int]:
        return {"cycles": self.cycles, "overruns": self.overruns, "skipped": self.skipped,
                "late_starts": self.late_starts}


def apply_realtime(sched_fifo: bool, priority: int, cpu_affinity: tuple[int, ...], lock_memory: bool) -> list[str]:
    """Ask for SCHED_FIFO, CPU affinity and mlockall where configured.

    Returns one warning per request the system refused (the loop goes on without it).
    """
    warnings = []
    if cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cpu_affinity))
        except (OSError, ValueError) as exc:
            warnings.append(f"CPU affinity {list(cpu_affinity)} refused ({exc}); running on any CPU")
    if lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        mcl_current, mcl_future = 1, 2
        if libc.mlockall(mcl_current | mcl_future) != 0:
            err = ctypes.get_errno()
            warnings.append(f"mlockall refused ({os.strerror(err)}); memory may be paged out")
    if sched_fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            warnings.append(f"SCHED_FIFO priority {priority} refused ({exc}); normal scheduling")
    return warnings


class FixedRateLoop:
    """Calls `cycle(k, t_s)` at t0 + k·period until it returns False."""

    def __init__(self, period_us: int, spin_us: int, clock: Callable[[], int] = time.monotonic_ns) -> None:
        self.period_ns = period_us * 1000
        self.spin_ns = spin_us * 1000
        self.clock = clock
        self.stats = LoopStats()
        self.lateness_us = Histogram()
        self.work_us = Histogram()
        self.t0_ns = 0
        self.last_lateness_us = 0.0
        self.last_work_us = 0.0

    def wait_until(self, deadline_ns: int) -> int:
        clock = self.clock
        now = clock()
        remaining = deadline_ns - now
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) * 1e-9)
        now = clock()
        while now < deadline_ns:
            now = clock()
        return now

    def run(self, cycle: Callable[[int, float], bool], t0_ns: int | None = None) -> None:
        period = self.period_ns
        self.t0_ns = t0 = self.clock() + period if t0_ns is None else t0_ns
        k = 0
        stats = self.stats
        late_ns = period // 10
        while True:
            deadline = t0 + k * period
            woke = self.wait_until(deadline)
            lateness = woke - deadline
            self.last_lateness_us = lateness / 1000.0
            self.lateness_us.add(self.last_lateness_us)
            if lateness > late_ns:
                stats.late_starts += 1
            go_on = cycle(k, (deadline - t0) * 1e-9)
            done = self.clock()
            work = done - woke
            self.last_work_us = work / 1000.0
            self.work_us.add(self.last_work_us)
            stats.cycles += 1
            if not go_on:
                return
            k += 1
            next_deadline = t0 + k * period
            if done > next_deadline:
                stats.overruns += 1
                stats.consecutive_overruns += 1
                missed = (done - next_deadline) // period
                if missed:
                    stats.skipped += missed
                    k += missed
            else:
                stats.consecutive_overruns = 0

    def summary(self) -> dict[str, object]:
        return {**self.stats.as_dict(), "period_us": self.period_ns / 1000, "lateness_us": self.lateness_us.summary(),
                "work_us": self.work_us.summary()}
