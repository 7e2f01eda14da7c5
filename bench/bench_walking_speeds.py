#!/usr/bin/env python3
"""Walking as patients walk, over the bus: the adult leg (Winter's link set on AK10-9 / AK80-9
drivers, config/adult-leg.toml) walking the normal gait at each speed, exo-motorsim and exoctld
as real processes (`exoctl demo`), against the offline simulator of the same session.

    python bench/bench_walking_speeds.py [--speeds 1,2,3] [--duration 20] [--scenario paper-eq33]

Per speed: tracking RMSE per joint and its ratio to the offline simulator's, the estimate's
RMSE, strides and their cadence, overruns, the walking cycles whose torque demand the limit
clamped, faults. Writes bench/results/walking_speeds.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write  # noqa: E402

from exoctl.app.rig import program  # noqa: E402


def one(speed_kmh: float, duration_s: float, scenario: str, out: Path) -> dict:
    cmd = [
        program("exoctl"),
        "--config",
        str(ROOT / "config" / "adult-leg.toml"),
        "demo",
        "--motorsim-config",
        str(ROOT / "config" / "motorsim-adult-leg.toml"),
        "--speed",
        str(speed_kmh),
        "--duration",
        str(duration_s),
        "--scenario",
        scenario,
        "--out",
        str(out),
        "--json",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 240, cwd=ROOT)
    if r.returncode != 0:
        return {"speed_kmh": speed_kmh, "error": r.stderr.strip().splitlines()[-1:]}
    m = json.loads(r.stdout[r.stdout.index("{") :])
    offline = m["offline_reference"]["tracking_rmse_rad"]
    return {
        "speed_kmh": speed_kmh,
        "tracking_rmse_rad": m["tracking_rmse_rad"],
        "offline_tracking_rmse_rad": offline,
        "tracking_ratio_to_offline": [a / b for a, b in zip(m["tracking_rmse_rad"], offline)],
        "estimation_rmse_nm": m["estimation_rmse_nm"],
        "offline_estimation_rmse_nm": m["offline_reference"]["estimation_rmse_nm"],
        "steps": m["steps"],
        "cadence_per_min": m["cadence_per_min"],
        "rom_deg": [r * 57.29578 for r in m["rom_rad"]],
        "overruns": m["overruns"],
        "cycles": m["cycles"],
        "torque_saturated_cycles": m.get("torque_saturated_cycles"),
        "faults": m["faults"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="1,2,3", help="km/h, comma-separated")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--scenario", default="paper-eq33")
    args = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for v in (float(x) for x in args.speeds.split(",")):
            run = one(v, args.duration, args.scenario, Path(tmp) / f"v{v:g}")
            runs.append(run)
            print(json.dumps(run), flush=True)
    path = write("walking_speeds", {"duration_s": args.duration, "scenario": args.scenario, "runs": runs})
    print(path)
    return 0 if all("error" not in r and not r["faults"] for r in runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
