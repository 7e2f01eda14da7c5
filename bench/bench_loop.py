#!/usr/bin/env python3
"""exoctld's loop timing against exo-motorsim, beside a bare loop measured in the same run.

    python bench/bench_loop.py [--seconds 60] [--rates 1000,2000] [--shared-host | --no-shared-host]

Runs, one after another, each for --seconds of loop time:
  - a bare loop per rate: the daemon's own scheduler (FixedRateLoop, same spin) in its
    own process, doing nothing: the floor this host allows;
  - the daemon walking the gait (paper-eq33 patient) at each rate, telemetry (Zenoh
    every cycle + MCAP) on;
  - the daemon at 1 kHz with telemetry and MCAP off: the difference in p99 work time
    is what the outside interfaces cost the loop.
Prints the figures and writes bench/results/loop.json.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from common import write  # noqa: E402

from exoctl.app.rig import host_pauses_ms, is_shared_host  # noqa: E402
from exoctl.remote.zenoh_link import free_loopback_port, write_loopback_config  # noqa: E402

BIN = Path(sys.executable).parent
BARE = """
import json, sys
from exoctl.runtime.loop import FixedRateLoop
period_us, spin_us, n = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
loop = FixedRateLoop(period_us, spin_us)
loop.run(lambda k, t: k + 1 < n)
print(json.dumps(loop.summary()))
"""


def _exe(name: str) -> str:
    path = BIN / name
    return str(path) if path.exists() else name


def bare_loop(period_us: int, spin_us: int, seconds: float) -> dict:
    n = int(seconds * 1e6 / period_us)
    out = subprocess.run(
        [sys.executable, "-c", BARE, str(period_us), str(spin_us), str(n)], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def daemon_run(tmp: Path, period_us: int, seconds: float, telemetry: bool, shared_host: bool, env: dict) -> dict:
    """One session: exo-motorsim + exoctld --duration; the daemon's --stats JSON."""
    tag = f"{1e6 / period_us:.0f}hz-{'on' if telemetry else 'off'}"
    zenoh = write_loopback_config(tmp / f"zenoh-{tag}.json5", free_loopback_port())
    overlay = tmp / f"bench-{tag}.toml"
    overlay.write_text(
        f'[loop]\nperiod_us = {period_us}\n[telemetry]\nzenoh_config = "{zenoh}"\nlog_dir = "{tmp / "logs"}"\n'
    )
    cfg = ROOT / "config"
    sim_args = [_exe("exo-motorsim"), "--config", str(cfg / "motorsim.toml")]
    daemon_args = [_exe("exoctld"), "--config", str(cfg / "exo.toml")]
    if shared_host:
        sim_args += ["--config", str(cfg / "shared-host-motorsim.toml")]
        daemon_args += ["--config", str(cfg / "shared-host.toml")]
    sim_args += [
        "--set",
        "patient.scenario=paper-eq33",
        "--set",
        f'patient.options={{"end_s": {max(1.0, seconds - 1.0)}}}',
    ]
    stats = tmp / f"stats-{tag}.json"
    daemon_args += ["--config", str(overlay), "--autostart", "--duration", f"{seconds:g}", "--stats", str(stats)]
    daemon_args += ["--mcap", str(tmp / f"{tag}.mcap")] if telemetry else ["--no-zenoh", "--no-mcap"]
    sim = subprocess.Popen(sim_args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for line in sim.stderr:
            if "ready on" in line:
                break
        else:
            raise RuntimeError(f"exo-motorsim exited {sim.wait()}")
        # Keep reading its stderr so the pipe never fills.
        threading.Thread(target=lambda: sim.stderr.read(), daemon=True).start()
        r = subprocess.run(daemon_args, env=env, capture_output=True, text=True, timeout=seconds + 60)
        if r.returncode != 0:
            raise RuntimeError(f"exoctld exited {r.returncode}: {r.stderr.strip()[-800:]}")
    finally:
        sim.send_signal(signal.SIGTERM)
        try:
            sim.wait(15)
        except subprocess.TimeoutExpired:
            sim.kill()
    out = json.loads(stats.read_text())
    out["faults"] = [line.split("→ fault: ", 1)[1] for line in r.stderr.splitlines() if "→ fault: " in line]
    return out


def brief(s: dict) -> dict:
    keep = ("p50", "p99", "p999", "max", "mean")
    return {k: round(float(s[k]), 1) for k in keep if k in s}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="loop time per run (default 60)")
    ap.add_argument("--rates", default="1000,2000", help="loop rates in Hz (default 1000,2000)")
    ap.add_argument("--spin-us", type=int, default=None, help="spin before each deadline (default: the config's)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--shared-host", action="store_true", help="use config/shared-host*.toml")
    g.add_argument("--no-shared-host", action="store_true", help="never use them")
    args = ap.parse_args()
    rates = [int(r) for r in args.rates.split(",")]
    worst = host_pauses_ms(1.0)
    shared = args.shared_host or (not args.no_shared_host and is_shared_host(worst))
    from exoctl.config.settings import load_config

    cfg = load_config([ROOT / "config" / "exo.toml"] + ([ROOT / "config" / "shared-host.toml"] if shared else []))
    spin_us = args.spin_us if args.spin_us is not None else cfg.loop.spin_us
    print(
        f"host check: longest pause in 1 s {worst:.1f} ms; shared-host overlays {'on' if shared else 'off'}; "
        f"{args.seconds:g} s per run",
        flush=True,
    )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if "CAN_INTERFACE" not in env and not Path("/sys/class/net/vcan0").exists():
        # no SocketCAN here: a host-local udp_multicast bus of this run's own
        env["CAN_INTERFACE"] = "udp_multicast"
        env["CAN_CONFIG"] = json.dumps({"port": 40000 + os.getpid() % 20000})
    results: dict = {
        "seconds": args.seconds,
        "shared_host": shared,
        "host_pause_ms": worst,
        "spin_us": spin_us,
        "bus": env.get("CAN_INTERFACE", "config default"),
        "bare": {},
        "daemon": {},
    }
    rows = []
    with tempfile.TemporaryDirectory(prefix="exoctl-bench-") as tmpdir:
        tmp = Path(tmpdir)
        plan = [(r, True) for r in rates] + [(1000, False)]
        for rate in rates:
            period = round(1e6 / rate)
            print(f"bare loop {rate} Hz ...", flush=True)
            b = bare_loop(period, spin_us, args.seconds)
            results["bare"][f"{rate}"] = b
            rows.append((f"bare loop {rate} Hz", b))
        for rate, tel in plan:
            period = round(1e6 / rate)
            name = f"{rate}hz_{'telemetry_on' if tel else 'telemetry_off'}"
            print(f"exoctld {rate} Hz, telemetry {'on' if tel else 'off'} ...", flush=True)
            t0 = time.monotonic()
            d = daemon_run(tmp, period, args.seconds, tel, shared, env)
            d["wall_s"] = time.monotonic() - t0
            results["daemon"][name] = d
            rows.append((f"exoctld {rate} Hz, telemetry {'on' if tel else 'off'}", d))
    print(
        f"\n{'run':34s} {'cycles':>7s} {'overruns':>8s} {'skipped':>7s}   "
        "lateness p50/p99/max µs    work p50/p99/max µs"
    )
    for name, s in rows:
        lat, work = s["lateness_us"], s["work_us"]
        print(
            f"{name:34s} {s['cycles']:7d} {s['overruns']:8d} {s['skipped']:7d}   "
            f"{lat['p50']:6.0f} {lat['p99']:7.0f} {lat['max']:8.0f}    "
            f"{work['p50']:6.0f} {work['p99']:6.0f} {work['max']:7.0f}"
        )
        if s.get("faults"):
            print(f"{'':34s} faults: {'; '.join(s['faults'])}")
    on, off = results["daemon"].get("1000hz_telemetry_on"), results["daemon"].get("1000hz_telemetry_off")
    if on and off:
        diff = on["work_us"]["p99"] - off["work_us"]["p99"]
        results["telemetry_cost_p99_work_us"] = diff
        results["telemetry_cost_p50_work_us"] = on["work_us"]["p50"] - off["work_us"]["p50"]
        print(
            f"\ntelemetry + MCAP at 1 kHz: p99 work {on['work_us']['p99']:.0f} µs on vs {off['work_us']['p99']:.0f} µs "
            f"off: {diff:+.0f} µs (p50 {results['telemetry_cost_p50_work_us']:+.0f} µs)"
        )
    for rate in rates:
        d, b = results["daemon"].get(f"{rate}hz_telemetry_on"), results["bare"].get(f"{rate}")
        if d and b:
            print(
                f"{rate} Hz: daemon lateness p99 {d['lateness_us']['p99']:.0f} µs vs bare loop "
                f"{b['lateness_us']['p99']:.0f} µs (the floor)"
            )
    path = write("loop", results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
