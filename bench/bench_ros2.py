#!/usr/bin/env python3
"""The loop with the daemon on a ROS 2 graph ([ros2] enabled) against without it: `exoctl
demo` sessions alternating off / on, and while on, a subscriber here to every topic of the
node (as a ROS 2 graph would ask for them), so the interface serialises and sends each.

    python bench/bench_ros2.py [--pairs 3] [--duration 20]

Per session: the loop's lateness p50 / p99, work p50 / p99, overruns, tracking RMSE, and
while on, the ROS 2 samples received here per topic. Writes bench/results/ros2.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write  # noqa: E402

from exoctl.app.rig import program  # noqa: E402

DOMAIN = 0
OVERLAY = f"[ros2]\nenabled = true\ndomain_id = {DOMAIN}\n"


def session(on: bool, duration_s: float, folder: Path) -> dict:
    cmd = [program("exoctl"), "demo", "--gait", "normal", "--speed", "2", "--duration", str(duration_s)]
    cmd += ["--out", str(folder), "--json"]
    received: Counter[str] = Counter()
    peer = None
    if on:
        overlay = folder.parent / f"{folder.name}-ros2.toml"
        overlay.write_text(OVERLAY)
        cmd += ["--config", str(overlay)]
        from exoctl.remote.zenoh_link import make_config, open_session

        peer = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=["tcp/127.0.0.1:7447"]))
        lock = threading.Lock()

        def count(sample) -> None:
            with lock:
                received[str(sample.key_expr).split("/")[-3]] += 1

        sub = peer.declare_subscriber(f"{DOMAIN}/**", count)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 240, cwd=ROOT)
    finally:
        if peer is not None:
            sub.undeclare()
            peer.close()
    if r.returncode != 0:
        return {"ros2": on, "error": r.stderr.strip().splitlines()[-1:]}
    m = json.loads(r.stdout[r.stdout.index("{") :])
    return {
        "ros2": on,
        "lateness_us": {k: m["lateness_us"][k] for k in ("p50", "p99", "max")},
        "work_us": {k: m["work_us"][k] for k in ("p50", "p99", "max")},
        "overruns": m["overruns"],
        "cycles": m["cycles"],
        "tracking_rmse_rad": m["tracking_rmse_rad"],
        "faults": m["faults"],
        "ros2_samples_received": dict(received),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.pairs):
            for on in (False, True):
                run = session(on, args.duration, Path(tmp) / f"{'on' if on else 'off'}{k}")
                runs.append(run)
                print(json.dumps(run), flush=True)

    def median(on: bool, what: str, p: str) -> float | None:
        values = [r[what][p] for r in runs if r["ros2"] == on and "error" not in r]
        return statistics.median(values) if values else None

    medians = {
        ("on" if on else "off"): {
            f"{what}_{p}": median(on, what, p) for what in ("lateness_us", "work_us") for p in ("p50", "p99")
        }
        for on in (False, True)
    }
    print(json.dumps(medians))
    path = write("ros2", {"duration_s": args.duration, "pairs": args.pairs, "runs": runs, "medians": medians})
    print(path)
    return 0 if all("error" not in r and not r["faults"] for r in runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
