"""What exoctld's loop process and its interface process share: the names of the
counters and histograms in their shared memory, and its layout."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from exoctl.config.settings import ExoConfig
from exoctl.record.records import PHASES, row_layout
from exoctl.runtime.ipc import Layout
from exoctl.runtime.loop import HIST_BUCKETS, LOOP_COUNTERS, Counters, Histogram

# The loop's counters, then the interface's own (each side writes only its own).
COUNTERS = LOOP_COUNTERS + (
    "stale_cycles",
    "requests",
    "bus_sent",
    "bus_received",
    "bus_echoes_dropped",
    "bus_undecodable",
    "bus_send_errors",
    "replies",
    "interface_restarts",
    "iface_rows",
    "iface_published",
    "iface_publish_errors",
    "iface_mcap_written",
    "iface_mcap_dropped",
    "iface_queries",
    "iface_busy",
    "iface_refused",
    "iface_shed",
)
HISTOGRAMS = ("lateness_us", "work_us") + tuple(f"{p}_us" for p in PHASES)


def shared_layout(cfg: ExoConfig) -> Layout:
    return Layout(
        counters_n=len(COUNTERS),
        hist_n=len(HISTOGRAMS),
        hist_buckets=HIST_BUCKETS,
        row_bytes=row_layout(cfg.joint_names).size,
        row_slots=cfg.telemetry.ring_rows,
        out_bytes=1 << 20,
        in_bytes=1 << 18,
    )


def loop_summary(
    counters: Counters, hist: Mapping[str, Histogram], period_us: float, rows_dropped: int, messages_dropped: int
) -> dict[str, Any]:
    """The loop's timing and losses as both processes report them (status "loop", the
    final summary): read from the shared counters and histograms, so they agree."""
    c = counters.as_dict()
    return {
        "cycles": c["cycles"],
        "overruns": c["overruns"],
        "skipped": c["skipped"],
        "late_starts": c["late_starts"],
        "period_us": float(period_us),
        "lateness_us": hist["lateness_us"].summary(),
        "work_us": hist["work_us"].summary(),
        "phase_us": {p: hist[f"{p}_us"].summary() for p in PHASES},
        "stale_cycles": c["stale_cycles"],
        "rows_dropped": rows_dropped,
        "messages_dropped": messages_dropped,
        "interface_restarts": c["interface_restarts"],
    }
