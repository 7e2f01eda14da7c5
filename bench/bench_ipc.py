#!/usr/bin/env python3
"""The loop's channel: encode and decode µs per message, the project's format against pickle.

    python bench/bench_ipc.py [--repeats 7] [--n 5000]

pickle is what the channel used before (refused on Python 3.11.2 for Enum members); it is
timed in the same run as the reference. Medians over repeats (the machines are shared).
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write  # noqa: E402

from exoctl.config.params import LiveParams  # noqa: E402
from exoctl.config.settings import ExoConfig  # noqa: E402
from exoctl.core.modes import Mode, Request, RequestKind  # noqa: E402
from exoctl.runtime.ipc import Answer, Event, State, pack, unpack  # noqa: E402


def per_message_us(fn: Any, arg: Any, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn(arg)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--n", type=int, default=5000)
    args = ap.parse_args()
    params = LiveParams.from_config(ExoConfig())
    messages = {
        "request_estop": Request(RequestKind.ESTOP, None, "[local] root@vm (exoctl)", 17),
        "request_set": Request(RequestKind.SET, params, "[local] root@vm (exoctl)", 18),
        "event": Event(time.time_ns(), "warning", "mode active → estop: e-stop by [local] root@vm (exoctl)"),
        "answer": Answer(17, {"ok": True, "mode": Mode.ESTOP, "faults": []}),
        "state": State({"mode": Mode.ACTIVE, "stop_phase": None, "faults": [], "walking": True}, params),
    }
    codecs = {"exoctl": (pack, unpack), "pickle": (lambda m: pickle.dumps(m, 5), pickle.loads)}
    results: dict[str, Any] = {}
    for name, msg in messages.items():
        row: dict[str, Any] = {}
        for codec, (enc, dec) in codecs.items():
            data = enc(msg)
            assert dec(data) == msg
            row[codec] = {
                "bytes": len(data),
                "encode_us": statistics.median(per_message_us(enc, msg, args.n) for _ in range(args.repeats)),
                "decode_us": statistics.median(per_message_us(dec, data, args.n) for _ in range(args.repeats)),
            }
        row["encode_ratio"] = row["exoctl"]["encode_us"] / row["pickle"]["encode_us"]
        row["decode_ratio"] = row["exoctl"]["decode_us"] / row["pickle"]["decode_us"]
        results[name] = row
        e, p = row["exoctl"], row["pickle"]
        print(
            f"{name:14s} exoctl {e['encode_us']:6.2f} / {e['decode_us']:6.2f} µs ({e['bytes']} B)   "
            f"pickle {p['encode_us']:6.2f} / {p['decode_us']:6.2f} µs ({p['bytes']} B)"
        )
    print(write("bench_ipc", {"repeats": args.repeats, "n": args.n, "messages": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
