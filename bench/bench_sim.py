#!/usr/bin/env python3
"""Offline simulator speed: simulated seconds per wall second, per scenario.

    python bench/bench_sim.py [--repeats 5]

Median over repeats (the machines are shared and noisy). paper-tracking is two
independent 20 s runs (ASMC, SMC): measured with one process and with two.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write  # noqa: E402

from exoctl.core.model import EXO_PARAMS  # noqa: E402
from exoctl.sim.offline import SimSettings, paper_observer, paper_tracking  # noqa: E402


def measure(fn, repeats: int) -> dict[str, float]:
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return {"wall_s_median": statistics.median(walls), "wall_s_min": min(walls), "wall_s_max": max(walls)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    s = SimSettings(EXO_PARAMS)
    results = {}
    cases = {
        "paper-observer": (lambda: paper_observer(s), 20.0),
        "paper-tracking (2 processes)": (lambda: paper_tracking(s, jobs=2), 40.0),
        "paper-tracking (1 process)": (lambda: paper_tracking(s, jobs=1), 40.0),
    }
    print(f"{'scenario':<30}{'median wall s':>15}{'sim s / wall s':>16}   (20 s scenario, {args.repeats} repeats)")
    for name, (fn, simulated_s) in cases.items():
        r = measure(fn, args.repeats)
        r["simulated_s"] = simulated_s
        r["sim_s_per_wall_s"] = simulated_s / r["wall_s_median"]
        results[name] = r
        print(f"{name:<30}{r['wall_s_median']:>15.3f}{r['sim_s_per_wall_s']:>16.1f}")
    path = write(
        "sim",
        {
            "plant_dt_s": s.plant_dt_s,
            "control_dt_s": s.control_dt_s,
            "results": results,
            "target": "paper-tracking (20 s) under 1 s of wall time",
        },
    )
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
