#!/usr/bin/env python3
"""A clinic's fleet through one Zenoh router: how many robots at 1 kHz does it carry?

    python bench/bench_fleet.py [--robots 1,2,4,8] [--seconds 10] [--rate-hz 1000]

For each N: a Zenoh router (eclipse-zenoh's own, mode "router", its own process so its
CPU is measured), N simulated robots (a process each, a Zenoh client of the router
publishing real exoctl.Cycle payloads on exo/robotK/telemetry at --rate-hz; no loops, no
buses) and one subscriber on exo/*/telemetry through the router. In the same run, one
robot publishing straight to the subscriber (a peer link, no router) gives the direct
latency. Per N: the delivered rate per robot, the samples lost (gaps in each robot's
seq), the latency publisher → subscriber (the wall clock in the payload; one host, one
clock) p50 / p99 against the direct link's, the router's CPU and the publishers'. Prints
a table and writes bench/results/fleet.json. Loopback only, multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import zenoh  # noqa: E402
from common import summary, write  # noqa: E402

from exoctl.record.records import ONE_LEG  # noqa: E402
from exoctl.remote.zenoh_link import free_loopback_port  # noqa: E402


def config(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


def cpu_s(pid: int) -> float:
    """user + system CPU seconds of a process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# -- the processes ----------------------------------------------------------------------------------
def serve_router(port: int) -> None:
    session = zenoh.open(config("router", [f"tcp/127.0.0.1:{port}"], []))
    print("ready", flush=True)
    sys.stdin.read()  # until the benchmark closes our stdin
    session.close()


def publish(robot: str, connect: str, mode: str, rate_hz: float, seconds: float) -> None:
    """A robot's telemetry: a real cycle row, its seq and wall clock fresh each sample."""
    session = zenoh.open(config(mode, [] if mode == "client" else ["tcp/127.0.0.1:0"], [connect]))
    pub = session.declare_publisher(
        f"exo/{robot}/telemetry",
        encoding=zenoh.Encoding.APPLICATION_JSON,
        congestion_control=zenoh.CongestionControl.DROP,
    )
    lay = ONE_LEG
    v = list(lay.struct.unpack(bytes(lay.size)))
    seq_i, stamp_i, q_i = lay.index["seq"], lay.index["stamp_ns"], lay.index["q_rad"]
    v[q_i], v[q_i + 1] = 0.31, 0.52
    print("ready", flush=True)
    sys.stdin.readline()  # go
    period_ns = int(1e9 / rate_hz)
    t0 = time.monotonic_ns()
    n = int(seconds * rate_hz)
    for k in range(n):
        wake = t0 + k * period_ns
        left = wake - time.monotonic_ns()
        if left > 0:  # a sleep, never a spin: N publishers share the host with the router
            time.sleep(left / 1e9)
        v[seq_i], v[stamp_i] = k, time.time_ns()
        pub.put(lay.cycle_json(tuple(v)))
    time.sleep(0.5)
    session.close()


def spawn(*args: str) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, __file__, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    line = p.stdout.readline()
    if "ready" not in line:
        raise RuntimeError(f"{args[0]} did not start: {line!r}")
    return p


# -- one N ------------------------------------------------------------------------------------------------
def run(n_robots: int, seconds: float, rate_hz: float) -> dict[str, Any]:
    router_port, direct_port = free_loopback_port(), free_loopback_port()
    router = spawn("--serve-router", str(router_port))
    children = [router]
    try:
        # the subscriber: a client of the router, and a peer the direct robot connects to
        sub_session = zenoh.open(config("peer", [f"tcp/127.0.0.1:{direct_port}"], [f"tcp/127.0.0.1:{router_port}"]))
        got: dict[str, list[tuple[int, int, int]]] = {}  # robot -> (seq, sent ns, received ns)

        def on_sample(s: Any) -> None:
            now = time.time_ns()
            robot = str(s.key_expr).split("/")[1]
            payload = s.payload.to_bytes()
            # seq and stamp_ns sit early in the payload: read them without a full parse
            i = payload.index(b'"seq":') + 6
            seq = int(payload[i : payload.index(b",", i)])
            j = payload.index(b'"stamp_ns":') + 11
            stamp = int(payload[j : payload.index(b",", j)])
            got.setdefault(robot, []).append((seq, stamp, now))

        sub = sub_session.declare_subscriber("exo/*/telemetry", on_sample)
        robots = []
        for k in range(n_robots):  # each into children as it starts: a failed start leaves none behind
            robots.append(
                spawn("--publish", f"robot{k}", f"tcp/127.0.0.1:{router_port}", "client", str(rate_hz), str(seconds))
            )
            children.append(robots[-1])
        direct = spawn("--publish", "direct", f"tcp/127.0.0.1:{direct_port}", "peer", str(rate_hz), str(seconds))
        children.append(direct)
        time.sleep(1.5)  # routes and subscriptions settle
        router_cpu0 = cpu_s(router.pid)
        t0 = time.monotonic()
        for p in [*robots, direct]:
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        pubs_cpu = 0.0
        for p in robots:  # each publisher's CPU from its exit (its /proc entry goes with it)
            _, status, usage = os.wait4(p.pid, 0)
            p.returncode = os.waitstatus_to_exitcode(status)
            pubs_cpu += usage.ru_utime + usage.ru_stime
        direct.wait(seconds + 60)
        wall_s = time.monotonic() - t0
        router_cpu = cpu_s(router.pid) - router_cpu0
        time.sleep(0.5)
        sub.undeclare()
        sub_session.close()
        assert router.stdin is not None
        router.stdin.close()
        router.wait(30)
    finally:  # a failure half-way leaves no router or publisher behind
        for p in children:
            if p.poll() is None:
                p.kill()
                p.wait(10)
    sent = int(seconds * rate_hz)
    per_robot = []
    routed_lat: list[float] = []
    for k in range(n_robots):
        rows = got.get(f"robot{k}", [])
        seqs = sorted({r[0] for r in rows})
        per_robot.append({"received": len(rows), "lost": sent - len(seqs), "rate_hz": len(rows) / seconds})
        routed_lat += [(r[2] - r[1]) / 1e3 for r in rows]
    d_rows = got.get("direct", [])
    direct_lat = [(r[2] - r[1]) / 1e3 for r in d_rows]
    routed, straight = summary(routed_lat), summary(direct_lat)
    return {
        "robots": n_robots,
        "sent_per_robot": sent,
        "lost_total": sum(r["lost"] for r in per_robot),
        "min_rate_hz": min(r["rate_hz"] for r in per_robot),
        "per_robot": per_robot,
        "latency_routed_us": routed,
        "latency_direct_us": straight,
        "direct_lost": sent - len({r[0] for r in d_rows}),
        "latency_ratio_p50": routed["p50"] / straight["p50"] if straight.get("p50") else None,
        "latency_ratio_p99": routed["p99"] / straight["p99"] if straight.get("p99") else None,
        "router_cpu_fraction": router_cpu / wall_s,
        "publisher_cpu_fraction_each": pubs_cpu / wall_s / n_robots,
        "wall_s": wall_s,
    }


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--serve-router":
        serve_router(int(sys.argv[2]))
        return 0
    if len(sys.argv) > 1 and sys.argv[1] == "--publish":
        _, _, robot, connect, mode, rate, seconds = sys.argv
        publish(robot, connect, mode, float(rate), float(seconds))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="1,2,4,8", help="fleet sizes to run (default 1,2,4,8)")
    ap.add_argument("--seconds", type=float, default=10.0, help="publishing time per size (default 10)")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="each robot's telemetry rate (default 1000)")
    args = ap.parse_args()
    results = []
    for n in (int(x) for x in args.robots.split(",") if x):
        r = run(n, args.seconds, args.rate_hz)
        results.append(r)
        print(
            f"N={n:2d}: min rate {r['min_rate_hz']:7.1f} Hz, lost {r['lost_total']:6d} of {n * r['sent_per_robot']}; "
            f"latency p50/p99 routed {r['latency_routed_us']['p50']:7.0f}/{r['latency_routed_us']['p99']:7.0f} µs, "
            f"direct {r['latency_direct_us']['p50']:6.0f}/{r['latency_direct_us']['p99']:6.0f} µs "
            f"(×{r['latency_ratio_p50']:.2f} / ×{r['latency_ratio_p99']:.2f}); "
            f"router CPU {100 * r['router_cpu_fraction']:.0f} %, "
            f"a publisher {100 * r['publisher_cpu_fraction_each']:.0f} %",
            flush=True,
        )
    carried = [r["robots"] for r in results if r["lost_total"] == 0 and r["min_rate_hz"] >= 0.99 * args.rate_hz]
    print(f"largest fleet carried at full rate with no loss: {max(carried) if carried else 0} robot(s)")
    path = write("fleet", {"seconds": args.seconds, "rate_hz": args.rate_hz, "runs": results,
                           "largest_without_loss": max(carried) if carried else 0})  # fmt: skip
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
