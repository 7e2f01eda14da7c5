#!/usr/bin/env python3
"""What the console costs: the loop's timing with and without it, and its own CPU.

    python bench/bench_console.py [--seconds 20]

One session (exo-motorsim + exoctld walking the eq. 33 patient at 1 kHz, telemetry every
cycle). First half: a loopback telemetry subscriber only (for the loop's timing).
Second half: `exoctl console` attached too, with one page open (a WebSocket client
reading every push, as a browser would). The console process's CPU time (user + system,
from /proc) over the half, its pushes per second, and the loop's work / lateness
p50 / p99 and overruns per half. Prints a table and writes bench/results/console.json.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_remote import Feed, bench_env, half_run, loop_figures, print_loop  # noqa: E402
from bench_stress import CFG, Session, exe  # noqa: E402
from common import write  # noqa: E402

from exoctl.app.rig import host_pauses_ms, is_shared_host  # noqa: E402
from exoctl.remote.zenoh_link import Client  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime + stime


def read_page(url: str, seconds: float, out: dict) -> None:
    """One open page: a WebSocket client that reads every message for `seconds` (from the
    console's own origin, with its launch token, as its page does)."""
    import aiohttp

    origin, token = url.split("/?token=")
    socket_url = f"{origin.replace('http', 'ws')}/ws?token={token}"

    async def go() -> None:
        n = points = 0
        async with aiohttp.ClientSession() as s, s.ws_connect(socket_url, headers={"Origin": origin}) as ws:
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                try:
                    msg = await ws.receive(timeout=1.0)
                except TimeoutError:
                    continue
                if msg.type == aiohttp.WSMsgType.TEXT:
                    m = json.loads(msg.data)
                    n += 1
                    points += len(m.get("points", []))
        out.update(messages=n, points=points)

    asyncio.run(go())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    half = args.seconds / 2
    env = bench_env()
    tmp = Path(tempfile.mkdtemp(prefix="exoctl-bench-console-"))
    s = Session(tmp, "console", env, shared=is_shared_host(host_pauses_ms(1.0)))
    console = None
    try:
        s.start(args.seconds + 30)
        s.wait_walking()
        with Client("leg1", [s.endpoint], 3.0) as local:
            tcp = Feed(local)
            time.sleep(1.0)
            (alone,), st0, st1 = half_run(local, [tcp], half)
            console = subprocess.Popen(
                [exe("exoctl"), "--config", str(CFG / "exo.toml"), "console", "--connect", s.endpoint, "--port", "0"],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
                env=s.env,
            )
            url = re.search(r"http://127\.0\.0\.1:\d+/\?token=[\w-]+", console.stdout.readline()).group(0)
            page: dict = {}
            reader = threading.Thread(target=read_page, args=(url, half + 1.0, page))
            reader.start()
            time.sleep(1.0)
            tcp.take()
            st2 = local.status()
            c0 = cpu_s(console.pid)
            time.sleep(half)
            c1 = cpu_s(console.pid)
            st3 = local.status()
            beside = tcp.take()
            reader.join()
            tcp.sub.undeclare()
        stats = s.finish(60)
    finally:
        if console is not None and console.poll() is None:
            console.terminate()
            console.wait(10)
        s.stop_all()
    out = {
        "seconds_per_half": half,
        "loop_without_console": loop_figures(alone, st0, st1),
        "loop_with_console": loop_figures(beside, st2, st3),
        "console_cpu_fraction": round((c1 - c0) / half, 4),
        "page": {
            "messages_per_s": round(page.get("messages", 0) / (half + 1.0), 1),
            "points_per_s": round(page.get("points", 0) / (half + 1.0), 1),
        },
        "faults": stats.get("fault_events"),
    }
    print_loop(out, ("loop_without_console", "loop_with_console"))
    print(
        f"console: {out['console_cpu_fraction'] * 100:.1f} % of one CPU with 1 kHz telemetry in; page "
        f"{out['page']['messages_per_s']} pushes/s, {out['page']['points_per_s']} points/s; "
        f"faults: {out['faults'] or 'none'}"
    )
    print(f"wrote {write('console', out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
