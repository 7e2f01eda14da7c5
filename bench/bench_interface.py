#!/usr/bin/env python3
"""The interface process's cost per cycle row: what it takes to record (MCAP) what the loop wrote.

    python bench/bench_interface.py [--rows 40000] [--repeats 5]

Fills the shared ring (the real Region the loop writes) with realistic rows, then times the
real Interface pumping them into its MCAP record (Zenoh off), writer thread included (CPU time
of the whole process). Prints CPU µs per row (median of the repeats) and writes
bench/results/interface.json. Where the interface shares a slow CPU with the loop (a small
computer, vcan-vm), this is the figure that says whether it keeps up: at 1 kHz it must stay
well under 1 000 µs per row.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from common import write  # noqa: E402

from exoctl.config.settings import load_config  # noqa: E402
from exoctl.record.records import ONE_LEG  # noqa: E402
from exoctl.runtime.interface import Interface  # noqa: E402
from exoctl.runtime.ipc import Region  # noqa: E402
from exoctl.runtime.shared import shared_layout  # noqa: E402


def sample_row(seq: int, stamp_ns: int) -> tuple:
    """A walking cycle's row: plausible numbers in every field (encoding cost depends on them)."""
    values: list = []
    for f in ONE_LEG.fields:
        if f.name == "seq":
            values.append(seq)
        elif f.name == "gait_cycles":  # walking: the gait's phase, one cycle in 28.9 s at 1 kHz
            values += [seq * 1e-3 / 28.9] * f.count
        elif f.name == "stamp_ns":
            values.append(stamp_ns)
        elif f.code in "?B":
            values += [1] * f.count
        elif f.code in "hiIqQ":
            values += [seq % 7] * f.count
        else:
            values += [0.1234567 * (1 + (seq + i) % 13) for i in range(f.count)]
    return tuple(values)


def run_once(n_rows: int, tmp: Path, sessions: bool = True) -> dict:
    """sessions: the session meter reads every row (as it does in exoctld); False: not at all."""
    cfg = load_config(ROOT / "config" / "exo.toml")
    region = Region.create(shared_layout(cfg))
    try:
        args = SimpleNamespace(
            generation=1,
            no_mcap=False,
            no_zenoh=True,
            mcap=str(tmp / "bench.mcap"),
            log_dir=str(tmp),
            parent=0,
            patient=None,
        )
        iface = Interface(args, cfg, region)
        if not sessions:
            iface.pump.on_row = None
        ring = region.rows()
        raw = [ONE_LEG.struct.pack(*sample_row(k, time.time_ns())) for k in range(n_rows)]
        cpu0, wall0 = time.process_time(), time.perf_counter()
        written = 0
        while written < n_rows:
            chunk = min(4096, n_rows - written)
            for k in range(chunk):
                off = ring.reserve()
                assert off >= 0, "ring full"
                region.buf[off : off + ONE_LEG.struct.size] = raw[written + k]
                ring.commit(off)
            while ring.backlog > 0:
                if not iface.pump.pump(512):
                    time.sleep(0.0005)  # the writer's queue is full: it drains
            written += chunk
        mcap = iface.mcap
        assert mcap is not None
        while mcap.queued:
            time.sleep(0.001)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        mcap.close()
        iface.sessions.close()
        if iface.zenoh is not None:
            iface.zenoh.close()
        return {"cpu_us_per_row": cpu / n_rows * 1e6, "wall_us_per_row": wall / n_rows * 1e6, "messages": mcap.written}
    finally:
        region.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=40_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--sessions", action="store_true", help="also without the session meter, alternating (its cost per row)"
    )
    a = ap.parse_args()
    runs, bare = [], []
    for _ in range(a.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(run_once(a.rows, Path(tmp)))
        if a.sessions:
            with tempfile.TemporaryDirectory() as tmp:
                bare.append(run_once(a.rows, Path(tmp), sessions=False))
    cpu = statistics.median(r["cpu_us_per_row"] for r in runs)
    wall = statistics.median(r["wall_us_per_row"] for r in runs)
    print(f"interface: {cpu:.1f} µs CPU per row (median of {a.repeats} × {a.rows} rows), {wall:.1f} µs wall")
    out = {"rows": a.rows, "runs": runs, "cpu_us_per_row_median": cpu, "wall_us_per_row_median": wall}
    if bare:
        cpu_bare = statistics.median(r["cpu_us_per_row"] for r in bare)
        print(f"  without the session meter: {cpu_bare:.1f} µs CPU per row; the meter: {cpu - cpu_bare:+.1f} µs")
        out |= {"without_sessions": bare, "cpu_us_per_row_median_without_sessions": cpu_bare}
    path = write("interface", out)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
