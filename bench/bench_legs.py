#!/usr/bin/env python3
"""The cycle's cost with one leg and with two, in one process on the virtual clock
(firmware_sim/inproc.py): the daemon's own read → update → write → record, without the
bus's system calls or the host's scheduling. Runs alternate (one leg, two legs, ...) so
that the host's drift falls on both; medians per run, then the median of the runs.

    python bench/bench_legs.py [--seconds 6] [--runs 5]

The real processes' figure (the daemon's work p50 with its buses) is bench_stress.py's
'legs' run; this one says where the time goes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import summary, write  # noqa: E402

from exoctl.config.files import shipped_dir  # noqa: E402
from exoctl.config.settings import load_config  # noqa: E402
from exoctl.core.modes import Request  # noqa: E402
from exoctl.record.records import row_layout  # noqa: E402
from exoctl.runtime.ipc import Region  # noqa: E402
from exoctl.runtime.loop import Counters, FixedRateLoop, Histogram  # noqa: E402
from exoctl.runtime.recorder import CycleRecorder  # noqa: E402
from exoctl.runtime.shared import COUNTERS, HISTOGRAMS, shared_layout  # noqa: E402
from firmware_sim.inproc import InProcessRig  # noqa: E402


def one_run(config: str, seconds: float) -> dict[str, float]:
    """Walk `seconds` and time each cycle's update (robot), write (frames) and record (row)."""
    cfg = load_config(shipped_dir() / config)
    rig = InProcessRig(cfg, ["patient.scenario=paper-eq33"])
    rig.handshake()
    region = Region.create(shared_layout(cfg))
    counters = Counters(COUNTERS, region.counters())
    hists = [Histogram(*region.histogram_buffers(i)) for i in range(len(HISTOGRAMS))]
    loop = FixedRateLoop(cfg.loop.period_us, 0, stats=counters, lateness=hists[0], work=hists[1])
    ports = [leg.motors for leg in rig.legs]
    rows = region.rows()
    recorder = CycleRecorder(rows, rig.robot, ports, loop, counters, hists[2:])
    update_us, write_us, record_us = [], [], []
    period_ns = int(rig.period_s * 1e9)
    clock = time.perf_counter_ns
    n = int(seconds / rig.period_s)
    for k in range(n):
        t_s = k * rig.period_s
        wake = rig.t0_ns + k * period_ns
        rig.advance(wake)
        reqs = [Request("start", None, "bench", 1)] if k == 0 else []
        a = clock()
        for port in ports:
            port.drain()
        outs = rig.robot.update(rig.robot.read(ports, t_s, wake, reqs))
        b = clock()
        rig.robot.write(ports, outs)
        c = clock()
        recorder.record(t_s, outs, 0, fill_histograms=False)
        d = clock()
        rows.read(64)  # the interface's side: the ring never fills
        if k > n // 4:  # after the start's blend in
            update_us.append((b - a) / 1e3)
            write_us.append((c - b) / 1e3)
            record_us.append((d - c) / 1e3)
    assert {o.mode.value for o in outs} == {"active"}, "the walk did not go on"
    total = [u + w + r for u, w, r in zip(update_us, write_us, record_us)]
    return {
        "update_us": summary(update_us)["p50"],
        "write_us": summary(write_us)["p50"],
        "record_us": summary(record_us)["p50"],
        "cycle_us": summary(total)["p50"],
        "joints": len(row_layout(cfg.joint_names).joints),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="walk per run (default 6)")
    ap.add_argument("--runs", type=int, default=5, help="runs of each (default 5)")
    args = ap.parse_args()
    runs: dict[str, list[dict[str, float]]] = {"one_leg": [], "bilateral": []}
    for i in range(args.runs):
        for name, config in (("one_leg", "exo.toml"), ("bilateral", "bilateral.toml")):
            runs[name].append(one_run(config, args.seconds))
            r = runs[name][-1]
            print(
                f"run {i + 1} {name:9}: update {r['update_us']:6.1f}  write {r['write_us']:5.1f}  "
                f"record {r['record_us']:5.1f}  cycle {r['cycle_us']:6.1f} µs (p50)",
                flush=True,
            )
    med: dict[str, Any] = {
        name: {k: statistics.median(r[k] for r in rs) for k in ("update_us", "write_us", "record_us", "cycle_us")}
        for name, rs in runs.items()
    }
    ratio = {k: med["bilateral"][k] / med["one_leg"][k] for k in med["one_leg"]}
    print(
        "median of runs (µs): "
        + "; ".join(f"{name} " + ", ".join(f"{k[:-3]} {v:.1f}" for k, v in m.items()) for name, m in med.items())
    )
    print("bilateral / one leg: " + ", ".join(f"{k[:-3]} {v:.2f}×" for k, v in ratio.items()))
    path = write("legs", {"seconds": args.seconds, "runs": runs, "median": med, "ratio": ratio})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
