#!/usr/bin/env python3
"""What it costs to vouch for a publication: a sealed status against a tagged cycle.

    python bench/bench_identity.py [--repeats 7] [--n 2000]

Status and events are sealed (Ed25519 over sequence, stamp, key and payload) and verified by
each client; telemetry carries only its source tag (zid, seq) and each client takes it once.
These figures are why the 1 kHz feed is tagged, not signed. Medians over repeats.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write  # noqa: E402

from exoctl.remote.identity import DaemonKey, TrustedKey  # noqa: E402
from exoctl.remote.provenance import Provenance, source_tag  # noqa: E402


def per_call_us(fn: Callable[[int], Any], n: int) -> float:
    t0 = time.perf_counter()
    for i in range(n):
        fn(i)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--n", type=int, default=2000)
    args = ap.parse_args()
    payload = os.urandom(600)  # about a status's size
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "id"
        daemon = DaemonKey()
        daemon.publish(folder, "leg1")
        trusted = TrustedKey(folder, "leg1")
        key = "exo/leg1/status"
        sealed = [daemon.seal(key, payload) for _ in range(args.n * args.repeats)]
        assert trusted.verify_published(sealed[0], key, payload)
        cursor = iter(sealed[1:])

        def verify(_: int) -> None:
            assert trusted.verify_published(next(cursor), key, payload)

        zid = os.urandom(16)
        provenance = Provenance()
        provenance.source = zid
        seq = iter(range(10**9))

        def tag_and_take(_: int) -> None:
            assert provenance.take("exo/leg1/telemetry", source_tag(zid, next(seq)))

        results = {
            "seal_us": statistics.median(
                per_call_us(lambda _: daemon.seal(key, payload), args.n) for _ in range(args.repeats)
            ),
            "verify_us": statistics.median(per_call_us(verify, args.n) for _ in range(args.repeats - 1)),
            "tag_and_take_us": statistics.median(per_call_us(tag_and_take, args.n) for _ in range(args.repeats)),
        }
    for name, value in results.items():
        print(f"{name:16s} {value:8.2f} µs")
    print(write("bench_identity", {"repeats": args.repeats, "n": args.n, **results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
