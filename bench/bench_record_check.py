#!/usr/bin/env python3
"""The tests' record checker (tests/support/schemas.check_record): seconds to check a record,
jsonschema asked once per shape of message against once per message.

    python bench/bench_record_check.py [--seconds 17] [--repeats 3]

The record is written as exoctld writes one (McapLogger, the record's own channels): a cycle
row and a joint-states sample a cycle at 1 kHz, the mode changing as a walk's does. Medians
over repeats (the machines are shared).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT / "tests"))
from common import write  # noqa: E402
from support.rows import T0_NS, made_row  # noqa: E402
from support.schemas import check_record  # noqa: E402

from exoctl.record.mcaplog import McapLogger  # noqa: E402
from exoctl.record.records import row_layout  # noqa: E402
from exoctl.runtime.interface import channels  # noqa: E402


def make_record(folder: Path, cycles: int) -> Path:
    lay = row_layout(("hip", "knee"))
    path = folder / "rec.mcap"
    rec = McapLogger(str(folder), "rec", channels(lay), path=str(path))
    for k in range(cycles):
        mode = "idle" if k < 1000 else ("active" if k < cycles - 3000 else "holding")
        row = made_row(lay, k, mode, lambda k, i: 0.001 * k + 0.1 * i)
        stamp_ns = T0_NS + k * 1_000_000
        rec.log("/exo/cycle", lay.cycle_json(row), stamp_ns)
        rec.log("/exo/joint_states", lay.joint_states_json(row), stamp_ns)
    rec.close()
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=17.0, help="the record's length at 1 kHz")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = make_record(Path(tmp), int(args.seconds * 1000))
        times: dict[str, list[float]] = {"per_shape": [], "per_message": []}
        for _ in range(args.repeats):
            for name, per_shape in (("per_shape", True), ("per_message", False)):
                t = time.perf_counter()
                counts = check_record(path, per_shape=per_shape)
                times[name].append(time.perf_counter() - t)
    result = {
        "messages": sum(counts.values()),
        "record_s": args.seconds,
        "per_shape_s": statistics.median(times["per_shape"]),
        "per_message_s": statistics.median(times["per_message"]),
    }
    result["ratio"] = result["per_message_s"] / result["per_shape_s"]
    for k, v in result.items():
        print(f"{k}: {v:.2f}" if isinstance(v, float) else f"{k}: {v}")
    write("record_check", result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
