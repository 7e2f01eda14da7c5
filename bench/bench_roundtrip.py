#!/usr/bin/env python3
"""Command → reply round trip through exo-motorsim, against python-can's bare echo.

    python bench/bench_roundtrip.py [--frames 3000] [--interface udp_multicast|socketcan]

Both peers are separate processes on the same bus, measured in the same run; the
ratio emulator / bare echo is what the emulator itself costs.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from common import summary, write  # noqa: E402

from exoctl.wire.bus import BusSettings, open_bus, socketcan_present  # noqa: E402
from exoctl.wire.protocol import AK80_9, ENTER_MOTOR_MODE, encode_torque  # noqa: E402


def round_trips(link, frames: int, motor_id: int, data_fn) -> list[float]:
    out = []
    for i in range(frames):
        t0 = time.perf_counter()
        link.send(motor_id, data_fn(i))
        while True:
            msg = link.recv(0.5)
            if msg is None:
                break
            if msg.arbitration_id == 0:
                out.append((time.perf_counter() - t0) * 1e6)
                break
        time.sleep(0.0005)
    return out


def wait_ready(proc: subprocess.Popen, needle: str, stream) -> None:
    deadline = time.monotonic() + 20
    for line in stream:
        if needle in line:
            return
        if time.monotonic() > deadline:
            break
    raise RuntimeError(f"{proc.args[0]} did not get ready")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument(
        "--interface",
        choices=("udp_multicast", "socketcan"),
        default="socketcan" if socketcan_present("vcan0") else "udp_multicast",
    )
    args = ap.parse_args()
    if args.interface == "udp_multicast":
        port = random.randint(40000, 60000)
        settings = BusSettings("udp_multicast", "239.74.163.2", {"port": port, "hop_limit": 0, "fd": False})
        env = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CONFIG": json.dumps({"port": port})}
    else:
        settings = BusSettings("socketcan", "vcan0", {"fd": False})
        env = {**os.environ, "CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "vcan0"}
    link = open_bus(settings, "bench")
    results = {}
    try:
        echo = subprocess.Popen(
            [
                sys.executable,
                str(HERE / "echo_peer.py"),
                settings.interface,
                settings.channel,
                json.dumps(settings.kwargs),
            ],
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        wait_ready(echo, "ready", echo.stdout)
        round_trips(link, 100, 5, lambda i: bytes(8))  # warm-up
        results["bare_echo"] = summary(round_trips(link, args.frames, 5, lambda i: bytes(8)))
        echo.terminate()
        echo.wait(10)

        sim = subprocess.Popen(
            [
                str(Path(sys.executable).parent / "exo-motorsim"),
                "--config",
                str(ROOT / "config" / "motorsim.toml"),
                "--set",
                "patient.scenario=none",
            ],
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=ROOT,
        )
        wait_ready(sim, "ready on", sim.stderr)
        round_trips(link, 20, 1, lambda i: ENTER_MOTOR_MODE)
        frames = [encode_torque(0.1 * (i % 10), AK80_9) for i in range(10)]
        round_trips(link, 100, 1, lambda i: frames[i % 10])
        results["motorsim"] = summary(round_trips(link, args.frames, 1, lambda i: frames[i % 10]))
        sim.terminate()
        sim.wait(10)
    finally:
        link.close()
    ratio = results["motorsim"]["p50"] / results["bare_echo"]["p50"]
    print(f"round trip on {settings.describe()}, {args.frames} frames each")
    print(f"{'peer':<12}{'p50 µs':>10}{'p99 µs':>10}{'max µs':>10}")
    for name, r in results.items():
        print(f"{name:<12}{r['p50']:>10.1f}{r['p99']:>10.1f}{r['max']:>10.1f}")
    print(f"emulator / bare echo (p50): {ratio:.2f}")
    path = write(
        f"roundtrip-{settings.interface}",
        {"bus": settings.describe(), "frames": args.frames, "results_us": results, "ratio_p50": ratio},
    )
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
