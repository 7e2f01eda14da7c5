#!/usr/bin/env python3
"""Telemetry over mutual TLS against plain TCP, and the loop with a remote subscriber.

    python bench/bench_remote.py [--seconds 20]

One session (exo-motorsim + exoctld with [remote] on, walking the eq. 33 patient at
1 kHz, telemetry every cycle). First half: a loopback TCP subscriber only (the loop's
timing without a remote client). Second half: the same TCP subscriber and a viewer's
TLS subscriber at once. For each subscriber: samples per second and sequence gaps; for
the loop: work and lateness p50 / p99 (from the cycles the TCP subscriber received)
and overruns per half. Prints a table and writes bench/results/remote.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import numpy as np  # noqa: E402
from bench_stress import Session  # noqa: E402
from common import write  # noqa: E402

from exoctl.app.rig import host_pauses_ms, is_shared_host  # noqa: E402
from exoctl.remote import certs  # noqa: E402
from exoctl.remote.zenoh_link import Client, free_loopback_port  # noqa: E402


class Feed:
    """A telemetry subscriber keeping (seq, work_us, lateness_us) of every sample."""

    def __init__(self, client: Client) -> None:
        self.rows: list[tuple[int, float, float]] = []
        self.sub = client.subscribe(client.k["telemetry"], self._on)

    def _on(self, key: str, payload: bytes) -> None:
        m = json.loads(payload)
        self.rows.append((m["seq"], m["timing"]["work_us"], m["timing"]["lateness_us"]))

    def take(self) -> np.ndarray:
        out, self.rows = self.rows, []
        return np.asarray(out, dtype=float).reshape(-1, 3)


def bench_env() -> dict[str, str]:
    """The environment of the benchmark's processes: the host's bus (vcan0, else udp_multicast)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if "CAN_INTERFACE" not in env and not Path("/sys/class/net/vcan0").exists():
        env["CAN_INTERFACE"] = "udp_multicast"
    return env


def half_run(local: Client, feeds: list[Feed], seconds: float) -> tuple[list[np.ndarray], dict, dict]:
    """The feeds' rows over `seconds` (what came before dropped), and the status at both ends."""
    for f in feeds:
        f.take()
    before = local.status()
    time.sleep(seconds)
    after = local.status()
    return [f.take() for f in feeds], before, after


def print_loop(out: dict[str, Any], keys: tuple[str, ...]) -> None:
    print(f"\n{'loop':22s} {'work p50/p99 µs':>16s} {'late p50/p99 µs':>16s} {'overruns':>9s}")
    for k in keys:
        v = out[k]
        print(
            f"{k:22s} {v['work_us']['p50']:7.0f} / {v['work_us']['p99']:<6.0f} "
            f"{v['lateness_us']['p50']:7.0f} / {v['lateness_us']['p99']:<6.0f} {v['overruns']:6d} of {v['cycles']}"
        )


def feed_figures(rows: np.ndarray, seconds: float) -> dict[str, Any]:
    seq = rows[:, 0]
    return {
        "samples": int(len(seq)),
        "rate_hz": round(len(seq) / seconds, 1),
        "gaps": int(np.sum(np.diff(seq) != 1)) if len(seq) > 1 else None,
    }


def loop_figures(rows: np.ndarray, before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    def pct(col: int) -> dict[str, float]:
        return {
            "p50": round(float(np.percentile(rows[:, col], 50)), 1),
            "p99": round(float(np.percentile(rows[:, col], 99)), 1),
        }

    cycles = after["loop"]["cycles"] - before["loop"]["cycles"]
    overruns = after["loop"]["overruns"] - before["loop"]["overruns"]
    return {
        "work_us": pct(1),
        "lateness_us": pct(2),
        "cycles": cycles,
        "overruns": overruns,
        "overrun_fraction": overruns / max(1, cycles),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="walking seconds measured (two halves)")
    args = ap.parse_args()
    half = args.seconds / 2
    tmp = Path(tempfile.mkdtemp(prefix="exoctl-bench-remote-"))
    d = tmp / "certs"
    certs.init(d, robot="leg1")
    certs.issue(d, "tablet", "viewer")
    port = free_loopback_port()
    overlay = f'[remote]\nenabled = true\nlisten = ["tls/127.0.0.1:{port}"]\ncerts_dir = "{d}"\n'
    s = Session(tmp, "remote", bench_env(), shared=is_shared_host(host_pauses_ms(1.0)), overlay=overlay)
    try:
        s.start(args.seconds + 30)
        s.wait_walking()
        with Client("leg1", [s.endpoint], 3.0) as local:
            tcp = Feed(local)
            time.sleep(1.0)
            (alone,), st0, st1 = half_run(local, [tcp], half)
            with Client("leg1", [f"tls/127.0.0.1:{port}"], 3.0, cert=d / "tablet") as remote:
                tls = Feed(remote)
                time.sleep(1.0)
                (with_tls, beside), st2, st3 = half_run(local, [tls, tcp], half)
                tls.sub.undeclare()
            tcp.sub.undeclare()
        stats = s.finish(60)
    finally:
        s.stop_all()
    out = {
        "seconds_per_half": half,
        "tcp_alone": feed_figures(alone, half),
        "tcp_beside_tls": feed_figures(beside, half),
        "tls": feed_figures(with_tls, half),
        "loop_without_remote": loop_figures(alone, st0, st1),
        "loop_with_remote": loop_figures(beside, st2, st3),
        "faults": stats.get("fault_events"),
        "exit_code": stats.get("exit_code"),
    }
    out["tls_to_tcp_rate"] = round(out["tls"]["rate_hz"] / max(1e-9, out["tcp_beside_tls"]["rate_hz"]), 3)
    print(f"{'subscriber':22s} {'rate Hz':>8s} {'gaps':>5s}")
    for k in ("tcp_alone", "tcp_beside_tls", "tls"):
        print(f"{k:22s} {out[k]['rate_hz']:8.1f} {out[k]['gaps']!s:>5s}")
    print_loop(out, ("loop_without_remote", "loop_with_remote"))
    print(f"faults: {out['faults'] or 'none'}; TLS / TCP rate {out['tls_to_tcp_rate']}")
    print(f"wrote {write('remote', out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
