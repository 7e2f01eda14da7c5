#!/usr/bin/env python3
"""exoctld's loop under load: does anything outside the cycle make it late?

    python bench/bench_stress.py [--seconds 60] [--runs quiet,2khz,hogs,flood,subscribers,kill,shipped]
                                 [--demos 5]

Each run starts exo-motorsim and exoctld (real processes, the host's bus: vcan0 or a
host-local udp_multicast bus of its own), walks the gait with the paper's eq. 33
patient, and reads the daemon's --stats and MCAP record:
  quiet        1 kHz, telemetry (Zenoh, every cycle) + MCAP on
  2khz         the same at 2 kHz
  hogs         1 kHz beside two CPU hogs (`yes`, stopped by the benchmark)
  flood        8 client threads querying status / params and sending refused sets as
               fast as they go for 10 s; every answer is classified (ok, refused, busy)
  subscribers  `exoctl monitor`, `exoctl record` and a 1 kHz telemetry subscriber at once
  foxglove     15 s alone, then 15 s with `exoctl foxglove` and a Foxglove protocol client
               subscribed to every channel: the loop's overruns and late starts in each half
  kill         the interface process SIGKILLed while walking; the torque around it, and
               how long until the status answers again
  shipped      the daemon's shipped config without its shared-host overlay (feedback
               timeout lifted to 1 s so that the run goes on; the emulator keeps its own, as
               far as software on a paused host can behave like hardware): how often a
               driver stayed silent for over the shipped 10 ms, and the loop's own pauses
  relax        the shared-host overlays with one relaxation at a time back to its
               shipped value (half --seconds each): which of them this host still needs
  stops        --stop-runs sessions of `exoctld --duration 6` against the default
               emulator (eq. 33 pushing to the end): each must exit 0 without a fault
  legs         `exoctl demo` with one leg, then `exoctl demo --legs 2` (two buses, an emulator
               per leg), --seconds each, alternating --legs-runs times: the cycle's work and
               phases per run, and the two-leg cycle's work p50 over the one-leg cycle's
  --demos N    `exoctl demo` N times, then N times beside one CPU hog
Prints a table and writes bench/results/stress.json. Timings are medians / percentiles
of one run each; these hosts are shared and noisy.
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
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
import numpy as np  # noqa: E402
from common import write  # noqa: E402

from exoctl.app.demo import steady_mask  # noqa: E402
from exoctl.app.rig import Child, Rig, host_pauses_ms, is_shared_host, program, rig_configs, with_files  # noqa: E402
from exoctl.remote.zenoh_link import Client, free_loopback_port, write_loopback_config  # noqa: E402

CFG = ROOT / "config"
exe = program


class Session:
    """exo-motorsim + exoctld for one run (own bus port, own Zenoh port, own files), on the rig."""

    def __init__(
        self,
        tmp: Path,
        name: str,
        env: dict[str, str],
        shared: bool,
        overlay: str = "",
        sim_sets: tuple[str, ...] = (),
        shared_sim: bool | None = None,
    ) -> None:
        self.dir = tmp / name
        self.dir.mkdir(parents=True, exist_ok=True)
        env = dict(env)
        if env.get("CAN_INTERFACE") == "udp_multicast":
            env["CAN_CONFIG"] = json.dumps({"port": 40000 + (os.getpid() + hash(name)) % 20000})
        self.zport = free_loopback_port()
        zenoh = write_loopback_config(self.dir / "zenoh.json5", self.zport)
        ov = self.dir / "bench.toml"
        ov.write_text(f'[telemetry]\nzenoh_config = "{zenoh}"\nlog_dir = "{self.dir}"\n{overlay}')
        self.mcap = self.dir / "exoctld.mcap"
        self.stats = self.dir / "stats.json"
        self.sim_stats = self.dir / "motorsim-stats.json"
        self.sim_cfgs, self.daemon_cfgs, placed_sets = rig_configs(
            CFG, [CFG / "exo.toml"], shared, self.dir, [ov], shared_host_sim=shared_sim
        )
        self.sim_sets = ("patient.scenario=paper-eq33", *placed_sets, *sim_sets)
        self.rig = Rig(env)
        self.sim: Child | None = None
        self.daemon: Child | None = None

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zport}"

    def start(self, duration_s: float) -> None:
        self.sim = self.rig.start_emulator(
            [
                *with_files("--config", self.sim_cfgs),
                *with_files("--set", self.sim_sets),
                "--stats",
                str(self.sim_stats),
            ],
            self.dir / "motorsim.log",
        )
        dargs = [*with_files("--config", self.daemon_cfgs), "--autostart", "--duration", f"{duration_s:g}"]
        dargs += ["--mcap", str(self.mcap), "--stats", str(self.stats)]
        self.daemon = self.rig.start_daemon(dargs, self.dir / "exoctld.log")

    def wait_walking(self, timeout_s: float = 30.0) -> None:
        with Client("leg1", [self.endpoint], 2.0) as c:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                st = c.status()
                if st and st.get("mode") == "active":
                    return
                time.sleep(0.1)
        raise RuntimeError("the daemon never walked: " + (self.dir / "exoctld.log").read_text()[-800:])

    def finish(self, timeout_s: float) -> dict[str, Any]:
        assert self.daemon is not None and self.sim is not None
        try:
            rc = self.daemon.wait_exit(timeout_s)
        except subprocess.TimeoutExpired:
            rc = self.daemon.stop(30)
        finally:
            self.rig.close()
        log = (self.dir / "exoctld.log").read_text()
        stats = json.loads(self.stats.read_text()) if self.stats.exists() else {}
        stats["exit_code"] = rc
        stats["fault_events"] = [line.split("→ fault: ", 1)[1] for line in log.splitlines() if "→ fault: " in line]
        stats["motorsim"] = json.loads(self.sim_stats.read_text()) if self.sim_stats.exists() else {}
        return stats

    def stop_all(self) -> None:
        for child in (self.daemon, self.sim):
            if child is not None:
                child.kill()


def tracking(mcap: Path) -> dict[str, Any]:
    """Tracking RMSE away from host pauses over the walking cycles, and the record's gaps."""
    from exoctl.record.score import load_session

    s = load_session(sorted(mcap.parent.glob(mcap.stem + "*.mcap")))
    steady = steady_mask(s.t_s, s.lateness_us, settle_s=0.3, stale=s.stale) & s.walking
    err = s.q_r - s.q
    return {
        "tracking_rmse_rad": [float(np.sqrt(np.mean(err[steady, j] ** 2))) for j in (0, 1)],
        "steady_cycles": int(steady.sum()),
        "recorded_cycles": int(len(s.seq)),
        "record_gaps": int(np.sum(np.diff(s.seq) != 1)),
    }


def brief(st: dict[str, Any]) -> dict[str, Any]:
    keep = (
        "cycles",
        "overruns",
        "skipped",
        "late_starts",
        "stale_cycles",
        "rows_dropped",
        "messages_dropped",
        "interface_restarts",
        "exit_code",
        "fault_events",
        "realtime",
    )
    out = {k: st.get(k) for k in keep}
    out["overrun_fraction"] = st["overruns"] / max(1, st["cycles"]) if "overruns" in st else None
    for k in ("lateness_us", "work_us"):
        if k in st:
            out[k] = {p: round(float(st[k][p]), 1) for p in ("p50", "p99", "p999", "max")}
    if "phase_us" in st:
        out["phase_us"] = {k: {"p50": v["p50"], "p99": v["p99"]} for k, v in st["phase_us"].items()}
    return out


# -- the runs -------------------------------------------------------------------------------------
def run_walk(
    tmp: Path,
    name: str,
    env: dict,
    shared: bool,
    seconds: float,
    overlay: str = "",
    during=None,
    sim_sets: tuple[str, ...] = (),
    shared_sim: bool | None = None,
) -> dict[str, Any]:
    s = Session(tmp, name, env, shared, overlay, sim_sets, shared_sim)
    extra: dict[str, Any] = {}
    try:
        s.start(seconds)
        if during is not None:
            s.wait_walking()
            extra = during(s) or {}
        st = s.finish(seconds + 60)
    finally:
        s.stop_all()
    out = brief(st)
    out.update(extra)
    try:
        out.update(tracking(s.mcap))
    except (ValueError, OSError) as exc:
        out["tracking_error"] = str(exc)
    out["motorsim"] = {
        k: st["motorsim"].get("counts", {}).get(k)
        for k in ("max_loop_gap_ms", "loop_gaps_over_5ms", "host_gaps_held", "pauses_skipped")
    }
    return out


def hogs(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(n)]


def during_hogs(seconds: float):
    def go(s: Session) -> dict[str, Any]:
        procs = hogs(2)
        try:
            assert s.daemon is not None
            s.daemon.wait_exit(seconds + 60)
        finally:
            for p in procs:
                p.kill()
                p.wait()
        return {"hogs": 2}

    return go


def during_flood(flood_s: float = 10.0, threads: int = 8):
    def go(s: Session) -> dict[str, Any]:
        with Client("leg1", [s.endpoint], 2.0) as c:
            before = c.params()["params"]
            stats: dict[str, Any] = {
                "ok": 0,
                "refused": 0,
                "busy": 0,
                "no_answer": 0,
                "bad_set_accepted": 0,
                "latency_ms": [],
            }
            lock = threading.Lock()
            end = time.monotonic() + flood_s

            def worker(i: int) -> None:
                n = 0
                while time.monotonic() < end:
                    kind = n % 3
                    n += 1
                    t0 = time.monotonic()
                    if kind == 0:
                        r = c.status()
                        verdict = "ok" if r and r.get("mode") else ("busy" if r and r.get("busy") else None)
                    elif kind == 1:
                        r = c.params()
                        verdict = "ok" if r and r.get("ok") else ("busy" if r and r.get("busy") else None)
                    else:
                        r = c.set({"admittance.kd": [100.0, -5.0]}, f"flood-{i}")
                        if r and r.get("busy"):
                            verdict = "busy"
                        elif r and r.get("ok"):
                            verdict = "bad_set_accepted"
                        elif r:
                            verdict = "refused"
                        else:
                            verdict = None
                    dt = (time.monotonic() - t0) * 1e3
                    with lock:
                        stats[verdict or "no_answer"] += 1
                        stats["latency_ms"].append(dt)

            ts = [threading.Thread(target=worker, args=(i,)) for i in range(threads)]
            for t in ts:
                t.start()
            for t in ts:
                t.join()
            time.sleep(1.0)  # this client's own bound refills
            after = c.params()["params"]
        lat = sorted(stats.pop("latency_ms"))
        stats["queries"] = len(lat)
        stats["queries_per_s"] = len(lat) / flood_s
        stats["latency_ms"] = {"p50": lat[len(lat) // 2], "p99": lat[int(len(lat) * 0.99)], "max": lat[-1]}
        stats["params_unchanged"] = before == after
        return {"flood": stats}

    return go


def during_subscribers(sub_s: float = 30.0):
    def go(s: Session) -> dict[str, Any]:
        rec = s.dir / "recorded.mcap"
        env = dict(s.env)
        cli = [exe("exoctl"), "--config", str(CFG / "exo.toml")]
        mon = subprocess.Popen(
            [*cli, "monitor", "--connect", s.endpoint, "--duration", f"{sub_s:g}", "--rate", "20"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        recp = subprocess.Popen(
            [*cli, "record", "--connect", s.endpoint, "--out", str(rec), "--duration", f"{sub_s:g}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        seqs: list[int] = []
        with Client("leg1", [s.endpoint], 2.0) as c:
            sub = c.subscribe("exo/leg1/telemetry", lambda k, p: seqs.append(json.loads(p)["seq"]))
            time.sleep(sub_s)
            sub.undeclare()
        for p in (mon, recp):
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
        a = np.asarray(seqs)
        return {
            "subscriber": {
                "samples": int(len(a)),
                "rate_hz": len(a) / sub_s,
                "gaps": int(np.sum(np.diff(a) != 1)) if len(a) > 1 else None,
                "record_rc": recp.returncode,
                "monitor_rc": mon.returncode,
            }
        }

    return go


def during_foxglove(half_s: float = 15.0, rate_hz: float = 50.0):
    """half_s walking alone, then half_s with `exoctl foxglove` and a Foxglove protocol client
    subscribed to every channel: the loop's overruns and late starts in each half."""

    def counts(c: Client) -> tuple[int, int, int]:
        loop = c.status()["loop"]
        return loop["cycles"], loop["overruns"], loop["late_starts"]

    def go(s: Session) -> dict[str, Any]:
        from websockets.sync.client import connect

        with Client("leg1", [s.endpoint], 2.0) as c:
            a = counts(c)
            time.sleep(half_s)
            b = counts(c)
            bridge = subprocess.Popen(
                [exe("exoctl"), "--config", str(CFG / "exo.toml"), "foxglove", "--connect", s.endpoint]
                + ["--port", "0", "--rate", f"{rate_hz:g}", "--duration", f"{half_s + 30:g}"],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                env=dict(s.env),
            )
            try:
                assert bridge.stdout is not None
                url = next(line for line in bridge.stdout if "ws://" in line).split("ws://", 1)[1].split()[0]
                got = 0
                with connect(f"ws://{url}", subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
                    channels: list[dict[str, Any]] = []
                    t_end = time.monotonic() + 2.0
                    while time.monotonic() < t_end:
                        try:
                            m = ws.recv(timeout=0.2)
                        except TimeoutError:
                            continue
                        if isinstance(m, str) and json.loads(m).get("op") == "advertise":
                            channels += json.loads(m)["channels"]
                    subs = [{"id": i + 1, "channelId": ch["id"]} for i, ch in enumerate(channels)]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    c0 = counts(c)
                    t_end = time.monotonic() + half_s
                    while time.monotonic() < t_end:
                        try:
                            m = ws.recv(timeout=0.2)
                        except TimeoutError:
                            continue
                        got += isinstance(m, bytes)
                    d = counts(c)
            finally:
                bridge.terminate()
                bridge.wait(30)

        def half(x: tuple[int, int, int], y: tuple[int, int, int]) -> dict[str, int]:
            return {"cycles": y[0] - x[0], "overruns": y[1] - x[1], "late_starts": y[2] - x[2]}

        out = {"without": half(a, b), "with": half(c0, d), "messages": got, "messages_per_s": got / half_s}
        print(
            f"  foxglove: overruns {out['without']['overruns']} without, {out['with']['overruns']} with "
            f"({got / half_s:.0f} messages/s to the client)",
            flush=True,
        )
        return {"foxglove": out}

    return go


def during_kill(at_s: float = 5.0):
    def go(s: Session) -> dict[str, Any]:
        time.sleep(at_s)
        with Client("leg1", [s.endpoint], 2.0) as c:
            st = c.status()
            pid = st["interface"]["pid"]
            os.kill(pid, signal.SIGKILL)
            t_kill = time.monotonic()
            t_kill_ns = time.time_ns()
            back = None
            while time.monotonic() - t_kill < 30:
                r = c.status()
                if r and r.get("interface", {}).get("pid") not in (None, pid):
                    back = time.monotonic() - t_kill
                    break
                time.sleep(0.1)
        return {"kill": {"status_back_after_s": back, "t_kill_ns": t_kill_ns}}

    return go


def torque_step(mcap: Path, t_ns: int) -> dict[str, Any]:
    """The largest cycle-to-cycle torque change within 0.5 s of t_ns, and the usual one."""
    from exoctl.record.score import load_session

    s = load_session(sorted(mcap.parent.glob(mcap.stem + "*.mcap")))
    order = np.argsort(s.seq)
    tau, stamp, seq = s.tau_sent[order], s.stamp_ns[order], s.seq[order]
    consecutive = np.diff(seq) == 1
    step = np.abs(np.diff(tau, axis=0)).max(axis=1)[consecutive]
    near = np.abs(stamp[1:][consecutive] - t_ns) < 5e8
    return {
        "max_step_near_kill_nm": float(step[near].max()) if near.any() else None,
        "p99_step_elsewhere_nm": float(np.percentile(step[~near], 99)),
        "cycles_missing_from_record": int(seq[-1] - seq[0] + 1 - len(np.unique(seq))),
    }


def silences(mcap: Path, limit_ms: float = 10.0) -> dict[str, Any]:
    """How often a driver left a command unanswered for over limit_ms (the shipped
    feedback timeout would have faulted), and the loop's own late starts."""
    from exoctl.record.mcaplog import read_messages

    sil, late, walking = [], [], 0
    for path in sorted(mcap.parent.glob(mcap.stem + "*.mcap")):
        for _, _, m in read_messages(path, {"/exo/cycle"}):
            sil.append(max(m["silence_ms"]))
            late.append(m["timing"]["lateness_us"])
            walking += m["mode"] in ("active", "passive", "stopping", "holding")
    a, b = np.asarray(sil), np.asarray(late)
    over = a > limit_ms
    episodes = int(np.sum(over[1:] & ~over[:-1]) + (over[0] if len(over) else 0))
    return {
        "cycles": int(len(a)),
        "timeout_trips": episodes,
        "trips_per_minute": episodes / max(1e-9, len(a) / 60000),
        "max_silence_ms": float(a.max()) if len(a) else None,
        "loop_late_over_10ms": int(np.sum(b > 1e4)),
        "max_lateness_ms": float(b.max() / 1e3) if len(b) else None,
    }


# Each relaxation of config/shared-host*.toml, reverted alone to its shipped value.
RELAXATIONS = {
    "feedback_timeout_ms=10": ("[safety]\nfeedback_timeout_ms = 10.0\n", ()),
    "tracking_error_max_rad=0.2": ("[safety]\ntracking_error_max_rad = [0.2, 0.2]\n", ()),
    "spin_us=150": ("[loop]\nspin_us = 150\n", ()),
    "driver.timeout_ms=25": ("", ("driver.timeout_ms=25.0", "driver.hold_through_host_gaps_ms=0.0")),
    "driver.skip_own_pauses_ms=0": ("", ("driver.skip_own_pauses_ms=0.0",)),
    "driver.drop_late_replies_ms=0": ("", ("driver.drop_late_replies_ms=0.0",)),
    "driver.hold_through_host_gaps_ms=0": ("", ("driver.hold_through_host_gaps_ms=0.0",)),
}


def run_relaxations(tmp: Path, env: dict, seconds: float) -> dict[str, Any]:
    out = {}
    for name, (overlay, sets) in RELAXATIONS.items():
        r = run_walk(tmp, "relax-" + name.split("=")[0].replace(".", "-"), env, True, seconds, overlay, sim_sets=sets)
        out[name] = {
            "faults": r["fault_events"],
            "overruns": r["overruns"],
            "cycles": r["cycles"],
            "tracking_rmse_rad": r.get("tracking_rmse_rad"),
        }
        print(f"  {name}: faults {r['fault_events'] or 'none'}", flush=True)
    return out


def run_stops(tmp: Path, env: dict, shared: bool, n: int) -> dict[str, Any]:
    """n sessions of `exoctld --autostart --duration 6` against the default emulator (its
    paper-eq33 patient pushes from 5 s to the end): how each one ended."""
    outcomes = []
    for i in range(n):
        s = Session(tmp, f"stop-{i}", env, shared)
        try:
            s.start(6.0)
            st = s.finish(60.0)
        finally:
            s.stop_all()
        log = (s.dir / "exoctld.log").read_text()
        outcomes.append(
            {
                "exit_code": st["exit_code"],
                "faults": st["fault_events"],
                "held_to_bound": "shutdown: held" in log,
                "relaxed": "the patient relaxed" in log,
            }
        )
        print(f"  {i + 1}/{n}: exit {st['exit_code']}, faults {st['fault_events'] or 'none'}", flush=True)
    return {
        "runs": n,
        "clean": sum(1 for o in outcomes if o["exit_code"] == 0 and not o["faults"]),
        "held_to_bound": sum(o["held_to_bound"] for o in outcomes),
        "outcomes": outcomes,
    }


def run_demos(n: int, hog: bool, tmp: Path) -> list[dict[str, Any]]:
    out = []
    for i in range(n):
        procs = hogs(1) if hog else []
        try:
            r = subprocess.run(
                [exe("exoctl"), "demo", "--out", str(tmp / f"demo-{'hog' if hog else 'quiet'}-{i}"), "--json"],
                capture_output=True,
                text=True,
                timeout=300,
                cwd=ROOT,
            )
        finally:
            for p in procs:
                p.kill()
                p.wait()
        entry: dict[str, Any] = {"rc": r.returncode}
        if r.returncode == 0:
            m = json.loads(r.stdout)
            entry.update(
                faults=m["faults"],
                overruns=m["overruns"],
                cycles=m["cycles"],
                tracking_rmse_rad=m["tracking_rmse_rad"],
                work_us=m["work_us"],
            )
        else:
            entry["error"] = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "?"
        out.append(entry)
        print(
            f"  demo {i + 1}/{n}{' beside a hog' if hog else ''}: rc {entry['rc']}, faults {entry.get('faults')}",
            flush=True,
        )
    return out


PHASE_NAMES = ("receive", "decode", "models", "safety", "encode", "send", "handoff")


def demo_phases(folder: Path) -> dict[str, float]:
    """Median work and phases (µs) over a demo record's walking cycles."""
    from exoctl.record.mcaplog import read_messages

    rows = [
        m["timing"]
        for _, _, m in read_messages(folder / "exoctld.mcap", {"/exo/cycle"})
        if m["mode"] in ("active", "passive")
    ]
    out = {"work": float(np.median([t["work_us"] for t in rows]))}
    out.update({p: float(np.median([t["phase_us"][p] for t in rows])) for p in PHASE_NAMES})
    return out


def run_legs(tmp: Path, seconds: float, runs: int, hog: bool = False) -> dict[str, Any]:
    """One leg, then two, --seconds each, alternating: the cycle's median work and phases."""
    got: dict[str, list[dict[str, Any]]] = {"one_leg": [], "bilateral": []}
    for i in range(runs):
        for name, extra in (("one_leg", []), ("bilateral", ["--legs", "2"])):
            folder = tmp / f"legs-{name}-{i}"
            procs = hogs(1) if hog else []
            try:
                r = subprocess.run(
                    [exe("exoctl"), "demo", "--duration", f"{seconds:g}", "--out", str(folder), "--json", *extra],
                    capture_output=True,
                    text=True,
                    timeout=seconds + 240,
                    cwd=ROOT,
                )
            finally:
                for p in procs:
                    p.kill()
                    p.wait()
            if r.returncode != 0:
                got[name].append({"rc": r.returncode, "error": (r.stderr.strip().splitlines() or ["?"])[-1]})
                print(f"  {name} {i + 1}/{runs}: exit {r.returncode}: {got[name][-1]['error']}", flush=True)
                continue
            m = json.loads(r.stdout)
            entry = {
                "rc": 0,
                "faults": m["faults"],
                "overruns": m["overruns"],
                "cycles": m["cycles"],
                "joints": m.get("joints"),
                "tracking_rmse_rad": m["tracking_rmse_rad"],
                "offline_tracking_rmse_rad": m["offline_reference"]["tracking_rmse_rad"],
                "estimation_rmse_nm": m["estimation_rmse_nm"],
                "phases_p50_us": demo_phases(folder),
            }
            got[name].append(entry)
            ph = entry["phases_p50_us"]
            print(
                f"  {name} {i + 1}/{runs}: overruns {m['overruns']} of {m['cycles']}, faults {len(m['faults'])}; "
                + ", ".join(f"{k} {v:.0f}" for k, v in ph.items())
                + " µs (p50)",
                flush=True,
            )
    ok = {k: [e for e in v if e["rc"] == 0] for k, v in got.items()}
    med = {
        k: {p: float(np.median([e["phases_p50_us"][p] for e in v])) for p in ("work", *PHASE_NAMES)}
        for k, v in ok.items()
        if v
    }
    out: dict[str, Any] = {"runs": got, "median": med}
    if len(med) == 2:
        out["work_ratio"] = med["bilateral"]["work"] / med["one_leg"]["work"]
        print(f"  two legs / one leg, work p50: {out['work_ratio']:.2f}x", flush=True)
    return out


TWO_KHZ = '[loop]\nperiod_us = 500\nspin_us = 50\n[bus]\ninterface = "udp_multicast"\nbitrate = 0\n'


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="walk per long run (default 60)")
    ap.add_argument("--runs", default="quiet,2khz,hogs,flood,subscribers,kill,shipped,relax,stops")
    ap.add_argument("--demos", type=int, default=0, help="exoctl demo runs, quiet and beside a hog (default 0)")
    ap.add_argument("--stop-runs", type=int, default=20, help="sessions of the 'stops' run (default 20)")
    ap.add_argument("--legs-runs", type=int, default=3, help="alternating pairs of the 'legs' run (default 3)")
    args = ap.parse_args()
    runs = [r for r in args.runs.split(",") if r]
    worst = host_pauses_ms(1.0)
    shared = is_shared_host(worst)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if "CAN_INTERFACE" not in env and not Path("/sys/class/net/vcan0").exists():
        env["CAN_INTERFACE"] = "udp_multicast"
    print(
        f"host: longest pause in 1 s {worst:.1f} ms; shared-host overlays {'on' if shared else 'off'} "
        f"(except the 'shipped' run); bus {env.get('CAN_INTERFACE', 'config default')}; {os.cpu_count()} CPUs",
        flush=True,
    )
    results: dict[str, Any] = {
        "seconds": args.seconds,
        "shared_host": shared,
        "host_pause_ms": worst,
        "bus": env.get("CAN_INTERFACE", "config default"),
        "runs": {},
    }
    T = args.seconds
    local_env = dict(env, CAN_INTERFACE=env.get("CAN_INTERFACE", "udp_multicast"))  # both processes on one bus
    with tempfile.TemporaryDirectory(prefix="exoctl-stress-") as d:
        tmp = Path(d)
        plan = {
            "quiet": lambda: run_walk(tmp, "quiet", env, shared, T),
            # two motors at 2 kHz need 104 % of a 1 Mbit/s CAN bus: a host-local bus only (no bit rate)
            "2khz": lambda: run_walk(tmp, "2khz", local_env, shared, T, TWO_KHZ),
            "hogs": lambda: run_walk(tmp, "hogs", env, shared, T, during=during_hogs(T)),
            "flood": lambda: run_walk(tmp, "flood", env, shared, 20.0, during=during_flood()),
            "subscribers": lambda: run_walk(tmp, "subscribers", env, shared, 40.0, during=during_subscribers()),
            "foxglove": lambda: run_walk(tmp, "foxglove", env, shared, 45.0, during=during_foxglove()),
            "kill": lambda: run_walk(tmp, "kill", env, shared, 20.0, during=during_kill()),
            "shipped": lambda: run_walk(
                tmp, "shipped", env, False, T, "[safety]\nfeedback_timeout_ms = 1000.0\n", shared_sim=shared
            ),
            "relax": lambda: {"relaxations": run_relaxations(tmp, env, T / 2)},
            "stops": lambda: {"stops": run_stops(tmp, env, shared, args.stop_runs)},
            "legs": lambda: run_legs(tmp, T, args.legs_runs),
            "legs-hog": lambda: run_legs(tmp, T, 1, hog=True),
        }
        for name in runs:
            print(f"{name} ...", flush=True)
            t0 = time.monotonic()
            r = plan[name]()
            r["wall_s"] = round(time.monotonic() - t0, 1)
            if name in ("relax", "stops", "legs", "legs-hog"):
                results["runs"][name] = r
                continue
            if name == "kill" and r.get("kill", {}).get("t_kill_ns"):
                r["kill"].update(torque_step(tmp / "kill" / "exoctld.mcap", r["kill"]["t_kill_ns"]))
            if name == "shipped":
                r["silences"] = silences(tmp / "shipped" / "exoctld.mcap")
            results["runs"][name] = r
            w = r.get("work_us", {})
            print(
                f"  cycles {r['cycles']}, overruns {r['overruns']} ({100 * (r['overrun_fraction'] or 0):.3f} %), "
                f"work p50/p99 {w.get('p50')}/{w.get('p99')} µs, faults {r['fault_events'] or 'none'}, "
                f"tracking {[round(x, 4) for x in r.get('tracking_rmse_rad', [])]}",
                flush=True,
            )
            for k in ("flood", "subscriber", "kill", "silences"):
                if k in r:
                    print(f"  {k}: {json.dumps(r[k])}", flush=True)
        if args.demos:
            results["demos"] = {"quiet": run_demos(args.demos, False, tmp), "hog": run_demos(args.demos, True, tmp)}
    q, h = results["runs"].get("quiet"), results["runs"].get("hogs")
    # no ratio against a quiet figure of 0 (seen on a host overrunning 40 % of its cycles)
    if q and h and q.get("tracking_rmse_rad") and h.get("tracking_rmse_rad") and all(q["tracking_rmse_rad"]):
        results["hogs_tracking_ratio"] = [h["tracking_rmse_rad"][j] / q["tracking_rmse_rad"][j] for j in (0, 1)]
        print(f"tracking beside two hogs / quiet: {[round(x, 2) for x in results['hogs_tracking_ratio']]}")
    path = write("stress", results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
