"""The fixed-rate scheduler: absolute deadlines, sleep then spin, timing statistics.

Deadlines are t0 + k·period (no drift). The loop sleeps until `spin_us` before the
deadline, then spins on the clock, so the wake-up lands within a few µs of the
deadline on an idle machine. When a cycle overruns, the missed deadlines are skipped
(counted), never made up in a burst. It never spins longer than `spin_us`, so under
SCHED_FIFO it cannot starve the machine.

Counters and histograms live in buffers the caller may share (exoctld puts them in
the shared memory its interface process reads): an update is a few stores, and
percentiles are computed by whoever reads them, never by the loop.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import time
from array import array
from collections.abc import Callable
from typing import Any

import numpy as np

log = logging.getLogger("exoctl.runtime.loop")
HIST_BUCKETS = 20_001  # 1 µs buckets up to 20 ms, then one overflow bucket


class Histogram:
    """Counts per µs up to the last bucket (overflow); n, total and peak beside them.

    `add` is a few stores (cheap at 1 kHz); `summary` reads the counts through numpy
    without copying, so another process can take it while the loop runs.
    """

    __slots__ = ("counts", "meta", "max_us")

    def __init__(self, counts: Any = None, meta: Any = None, buckets: int = HIST_BUCKETS) -> None:
        # int64 counts and float64 [n, total, peak], in shared memory or not
        self.counts: Any = counts if counts is not None else memoryview(array("q", bytes(8 * buckets)))
        self.meta: Any = meta if meta is not None else memoryview(array("d", [0.0, 0.0, 0.0]))
        self.max_us = len(self.counts) - 1

    def add(self, value_us: float) -> None:
        i = int(value_us)
        if i < 0:
            i = 0
        elif i > self.max_us:
            i = self.max_us
        self.counts[i] += 1
        meta = self.meta
        meta[0] += 1.0
        meta[1] += value_us
        if value_us > meta[2]:
            meta[2] = value_us

    @property
    def n(self) -> int:
        return int(self.meta[0])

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
        n, total, peak = self.meta[0], self.meta[1], self.meta[2]
        return {"p50": p50, "p99": p99, "p999": p999, "max": peak, "mean": total / n if n else 0.0, "n": int(n)}


class Counters:
    """Named int64 counters over a buffer (`c.cycles += 1`)."""

    def __init__(self, names: tuple[str, ...], buf: Any = None) -> None:
        object.__setattr__(self, "_names", names)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})
        object.__setattr__(self, "_buf", buf if buf is not None else memoryview(array("q", bytes(8 * len(names)))))

    def slot(self, name: str) -> tuple[Any, int]:
        """(buffer, index) of one counter, for hot paths: buf[i] += 1."""
        return self._buf, self._index[name]

    _buf: Any
    _index: dict[str, int]
    _names: tuple[str, ...]

    def __getattr__(self, name: str) -> int:
        try:
            return int(self._buf[self._index[name]])
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name: str, value: int) -> None:
        self._buf[self._index[name]] = value

    def as_dict(self) -> dict[str, int]:
        return {n: self._buf[i] for i, n in enumerate(self._names)}


LOOP_COUNTERS = ("cycles", "overruns", "skipped", "late_starts", "consecutive_overruns")


def set_affinity(cpus: tuple[int, ...]) -> str | None:
    """Pin the calling thread (threads it starts later inherit it); a warning if refused."""
    try:
        os.sched_setaffinity(0, set(cpus))
    except (OSError, ValueError) as exc:
        return f"CPU affinity {list(cpus)} refused ({exc}); running on any CPU"
    return None


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE); a warning if refused."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    mcl_current, mcl_future = 1, 2
    if libc.mlockall(mcl_current | mcl_future) != 0:
        return f"mlockall refused ({os.strerror(ctypes.get_errno())}); memory may be paged out"
    return None


def set_fifo(priority: int, reset_on_fork: bool = True) -> str | None:
    """SCHED_FIFO for the calling thread (and the threads it starts later, unless
    reset_on_fork: then its children, threads and processes alike, schedule normally)."""
    try:
        flags = getattr(os, "SCHED_RESET_ON_FORK", 0) if reset_on_fork else 0
        os.sched_setscheduler(0, os.SCHED_FIFO | flags, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"SCHED_FIFO priority {priority} refused ({exc}); normal scheduling"
    return None


def apply_realtime(
    sched_fifo: bool, priority: int, cpu_affinity: tuple[int, ...], lock_memory_: bool
) -> tuple[dict[str, object], list[str]]:
    """The loop's real-time setup: SCHED_FIFO (reset on fork: its interface process
    schedules normally), CPU affinity and mlockall where configured. Returns what runs,
    and one warning per refusal (the loop goes on without it)."""
    warnings: list[str] = []
    policy: dict[str, object] = {
        "policy": "SCHED_OTHER",
        "priority": 0,
        "mlockall": False,
        "cpu_affinity": sorted(os.sched_getaffinity(0)),
    }
    if cpu_affinity:
        w = set_affinity(cpu_affinity)
        if w:
            warnings.append(w)
        policy["cpu_affinity"] = sorted(os.sched_getaffinity(0))
    if lock_memory_:
        w = lock_memory()
        if w:
            warnings.append(w)
        else:
            policy["mlockall"] = True
    if sched_fifo:
        w = set_fifo(priority)
        if w:
            warnings.append(w)
        else:
            policy["policy"], policy["priority"] = "SCHED_FIFO", priority
    return policy, warnings


class FixedRateLoop:
    """Calls `cycle(k, t_s)` at t0 + k·period until it returns False."""

    def __init__(
        self,
        period_us: int,
        spin_us: int,
        clock: Callable[[], int] = time.monotonic_ns,
        stats: Counters | None = None,
        lateness: Histogram | None = None,
        work: Histogram | None = None,
    ) -> None:
        self.period_ns = period_us * 1000
        self.spin_ns = spin_us * 1000
        self.clock = clock
        self.stats = stats if stats is not None else Counters(LOOP_COUNTERS)
        self.lateness_us = lateness if lateness is not None else Histogram()
        self.work_us = work if work is not None else Histogram()
        self.t0_ns = 0
        self.last_lateness_us = 0.0
        self.last_work_us = 0.0
        self.woke_ns = 0  # when the cycle under way began (for the cycle's own phase timing)

    def wait_until(self, deadline_ns: int, idle: Callable[[float], None] | None = None) -> int:
        """Sleep (or run idle(timeout_s), which may return early) until spin_us before
        the deadline, then spin to it."""
        clock = self.clock
        now = clock()
        spin = self.spin_ns
        if idle is None:
            if deadline_ns - now > spin:
                time.sleep((deadline_ns - now - spin) * 1e-9)
        else:
            while deadline_ns - now > spin:
                idle((deadline_ns - now - spin) * 1e-9)
                now = clock()
        now = clock()
        while now < deadline_ns:
            now = clock()
        return now

    def run(
        self, cycle: Callable[[int, float], bool], t0_ns: int | None = None, idle: Callable[[float], None] | None = None
    ) -> None:
        """idle(timeout_s): what to do while waiting for the next deadline (exoctld takes
        the drivers' replies as they arrive, so that a cycle starts with them read)."""
        period = self.period_ns
        self.t0_ns = t0 = self.clock() + period if t0_ns is None else t0_ns
        k = 0
        c, i_cycles = self.stats.slot("cycles")
        i_overruns = self.stats.slot("overruns")[1]
        i_skipped = self.stats.slot("skipped")[1]
        i_late = self.stats.slot("late_starts")[1]
        i_consecutive = self.stats.slot("consecutive_overruns")[1]
        late_ns = period // 10
        consecutive = 0
        lateness_add, work_add, clock = self.lateness_us.add, self.work_us.add, self.clock
        while True:
            deadline = t0 + k * period
            woke = self.wait_until(deadline, idle)
            self.woke_ns = woke
            lateness = woke - deadline
            self.last_lateness_us = lateness / 1000.0
            lateness_add(self.last_lateness_us)
            if lateness > late_ns:
                c[i_late] += 1
            go_on = cycle(k, (deadline - t0) * 1e-9)
            done = clock()
            self.last_work_us = (done - woke) / 1000.0
            work_add(self.last_work_us)
            c[i_cycles] += 1
            if not go_on:
                return
            k += 1
            next_deadline = t0 + k * period
            if done > next_deadline:
                c[i_overruns] += 1
                consecutive += 1
                missed = (done - next_deadline) // period
                if missed:
                    c[i_skipped] += missed
                    k += missed
            else:
                consecutive = 0
            c[i_consecutive] = consecutive

    def summary(self) -> dict[str, object]:
        return {
            **{k: v for k, v in self.stats.as_dict().items() if k != "consecutive_overruns"},
            "period_us": self.period_ns / 1000,
            "lateness_us": self.lateness_us.summary(),
            "work_us": self.work_us.summary(),
        }
