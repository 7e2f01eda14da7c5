"""Helpers for the benchmarks: medians, percentiles, JSON output."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"


def summary(values_us: Sequence[float]) -> dict[str, float]:
    """p50 / p99 / max (and mean) of a sample."""
    v = sorted(values_us)
    if not v:
        return {"n": 0}

    def pct(p: float) -> float:
        return v[min(len(v) - 1, int(round(p / 100 * (len(v) - 1))))]

    return {"n": len(v), "p50": pct(50), "p90": pct(90), "p99": pct(99), "max": v[-1], "mean": statistics.fmean(v)}


def write(name: str, data: dict[str, Any]) -> Path:
    """Write bench/results/NAME.json with the machine's description."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    data = {
        "benchmark": name,
        "when": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
        **data,
    }
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path
