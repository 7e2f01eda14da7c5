"""`exoctl demo`: exo-motorsim and exoctld as real processes on the default bus, a
gait session with a patient-torque scenario, a clean stop of both, and a report
scoring the daemon's record against the emulator's ground truth.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from exoctl.app.rig import Child, Rig, host_pauses_ms, is_shared_host, realtime_kernel, rig_configs, with_files
from exoctl.config.legs import Leg
from exoctl.config.settings import ExoConfig
from exoctl.record.score import joined_truth, load_truth
from exoctl.wire.protocol import AK80_9

Say = Callable[[str], None]


def reference_run(cfg: ExoConfig, scenario: str, duration_s: float, seed: int) -> dict[str, Any]:
    """The offline simulator on the demo's scenario, bus effects included (a cycle of
    reply delay, MIT quantisation), started as the daemon starts: from rest, blended;
    each leg's run (its model, gait phase and patient), the per-joint figures leg after leg."""
    runs = [_reference_leg(cfg.leg_config(leg), scenario, duration_s, seed) for leg in cfg.robot_legs()]
    return {
        "tracking_rmse_rad": [x for r in runs for x in r[0]],
        "estimation_rmse_nm": [x for r in runs for x in r[1]],
        "model": "offline simulator, 0.2 ms bus latency, MIT quantisation, blended start",
    }


def _reference_leg(cfg: ExoConfig, scenario: str, duration_s: float, seed: int) -> tuple[list[float], list[float]]:
    from exoctl.core.patient import make_patient
    from exoctl.sim.offline import WIRE_S, SimSettings, simulate

    lim = cfg.motor_limits.get("hip", AK80_9)
    lag = cfg.gait.phase_offset
    settings = SimSettings.from_config(
        cfg, at_loop_rate=True, duration_s=duration_s, seed=seed, bus_delay_s=WIRE_S, quantize=lim, phase_offset=lag
    )
    from exoctl.core.model import LegModel

    plant = LegModel(settings.plant_link or settings.link)
    patient = make_patient(scenario, seed, {"lag": lag} if lag and scenario == "paper-eq33" else None, plant)
    rec = simulate(settings, patient, cfg.controller.kind, (cfg.observer.kind,), True, start_pose=(0.0, 0.0))
    err = rec.q_r - rec.q
    est = rec.tau_ext_nm - rec.estimates_nm[cfg.observer.kind]
    return (
        [float(np.sqrt(np.mean(err[:, j] ** 2))) for j in (0, 1)],
        [float(np.sqrt(np.mean(est[:, j] ** 2))) for j in (0, 1)],
    )


def steady_mask(
    t_s: np.ndarray,
    lateness_us: np.ndarray,
    settle_s: float = 0.3,
    gap_s: float | None = None,
    stale: np.ndarray | None = None,
) -> np.ndarray:
    """Cycles not within settle_s after a pause of this host: the loop's (a late wake
    or a gap longer than gap_s, default 3 ms or 2.5 periods) or the drivers' (feedback
    stale for gap_s or longer). One stale cycle is a reply that missed its cycle by a
    little, which the loop rides on the last one; it is no pause, and on a busy host
    there are dozens a walk."""
    disturbed = np.zeros(len(t_s), dtype=bool)
    if len(t_s) == 0:
        return ~disturbed
    period_s = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1e-3
    if gap_s is None:
        gap_s = max(0.003, 2.5 * period_s)
    gaps = np.diff(np.r_[t_s[0], t_s]) > gap_s
    events = gaps | (lateness_us > gap_s * 1e6)
    if stale is not None and stale.any():
        edges = np.diff(np.r_[0, stale.astype(np.int8), 0])
        run_starts, run_ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        long_runs = (run_ends - run_starts) * period_s >= gap_s
        events[run_starts[long_runs]] = True
    for i in np.flatnonzero(events):
        end = np.searchsorted(t_s, t_s[i] + settle_s)
        disturbed[i:end] = True
    return ~disturbed


def run_demo(
    cfg_paths: list[str],
    cfg: ExoConfig,
    out: Path,
    duration_s: float,
    scenario: str,
    shared_host: bool | None,
    say: Say,
    seed: int = 0,
    sim_sets: tuple[str, ...] = (),
    daemon_overlays: tuple[str, ...] = (),
    patient: str | None = None,
    sim_overlays: tuple[str, ...] = (),
) -> dict[str, Any]:
    """One session of the real processes (the emulator with `sim_overlays` then `sim_sets` on
    top, the daemon with `daemon_overlays`), then its report in `out`."""
    root = Path(cfg.path).resolve().parent
    out = out.resolve()  # the processes run from the project's folder, not the caller's
    _fresh_outputs(out)
    worst, shared_host = _check_host(shared_host, say)
    sim_cfgs, daemon_cfgs, placed_sets = rig_configs(root, cfg_paths, shared_host, out, daemon_overlays)
    sim_cfgs += list(sim_overlays)
    legs = cfg.robot_legs()
    sims = [
        _motorsim_command(
            [*sim_cfgs, *_leg_overlay(out, leg, scenario)],
            (*placed_sets, *sim_sets),
            out,
            scenario,
            seed,
            leg.name,
        )
        for leg in legs
    ]
    daemon_args = _daemon_command(daemon_cfgs, out, duration_s)
    if patient is not None:  # the session indexed where `exoctl sessions`, run from here, looks
        daemon_args += ["--patient", patient, "--log-dir", str(Path(cfg.telemetry.log_dir).resolve())]
    budget_s = duration_s + cfg.gait.stop_s + cfg.stop.shutdown_hold_s + 30.0
    daemon_rc, sim_rcs = _session(sims, daemon_args, out, root.parent, duration_s, budget_s, say)
    say(f"exoctld exited {daemon_rc}, exo-motorsim exited {', '.join(str(rc) for rc in sim_rcs)}")
    if daemon_rc != 0:
        raise RuntimeError(f"exoctld exited {daemon_rc}: " + (out / "exoctld.log").read_text().strip()[-2000:])
    extra = {
        "host_pause_ms": worst,
        "shared_host": shared_host,
        "daemon_config": daemon_cfgs,
        "motorsim_config": sim_cfgs,
    }
    return report(out, cfg, scenario, duration_s, seed, say, extra=extra)


def _fresh_outputs(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for old in (
        "exoctld.mcap",
        *(f.name for f in out.glob("exoctld-r*.mcap")),
        *(f.name for f in out.glob("truth*.mcap")),
    ):
        (out / old).unlink(missing_ok=True)


def _tag(leg_name: str) -> str:
    """A leg's suffix in the demo's file names: '' for a one-leg robot, '-left' ..."""
    return f"-{leg_name}" if leg_name else ""


def _leg_overlay(out: Path, leg: Leg, scenario: str) -> list[str]:
    """The emulator's overlay for one leg of a robot with several: its bus and drivers as the
    daemon's config has them, its patient's lag (one per leg: eq. 33 half a cycle apart)."""
    if not leg.name:
        return []
    b = leg.bus
    lines = [
        f"# written by exoctl demo: the {leg.name} leg's emulator, as the daemon's config has it",
        "[bus]",
        f'interface = "{b.interface}"',
        f'channel = "{b.channel}"',
        f'udp_group = "{b.udp_group}"',
        f"udp_port = {b.udp_port}",
    ]
    for m in leg.motors:
        lines += [
            "[[motors]]",
            f'joint = "{m.joint}"',
            f"id = {m.id}",
            f'model = "{m.model}"',
            f"direction = {m.direction}",
            f"zero_offset_rad = {m.zero_offset_rad!r}",
        ]
    if scenario == "paper-eq33" and leg.phase_offset:
        lines += ["[patient.options]", f"lag = {leg.phase_offset!r}"]
    path = out / f"motorsim{_tag(leg.name)}.toml"
    path.write_text("\n".join(lines) + "\n")
    return [str(path)]


def _check_host(shared_host: bool | None, say: Say) -> tuple[float, bool]:
    """(the longest scheduling pause in 1 s, ms; whether to use the shared-host overlays)."""
    worst = host_pauses_ms(1.0)
    if shared_host is None:
        shared_host = is_shared_host(worst)
    say(
        f"host check: {'a' if realtime_kernel() else 'no'} real-time kernel, "
        f"longest scheduling pause in 1 s: {worst:.1f} ms"
        + (" → using config/shared-host*.toml (no real-time guarantees here)" if shared_host else "")
    )
    return worst, shared_host


def _motorsim_command(
    sim_cfgs: list[str], sim_sets: tuple[str, ...], out: Path, scenario: str, seed: int, leg_name: str = ""
) -> list[str]:
    """One emulator's command line (one per leg). The patient pushes to the end: the stop
    holds the leg standing while the estimate says so, for at most [stop] shutdown_hold_s,
    then releases it."""
    tag = _tag(leg_name)
    zenoh_truth = "false" if leg_name else "true"  # one robot's truth key: one emulator's
    sets = [f"patient.scenario={scenario}", f"patient.seed={seed}", f"truth.zenoh={zenoh_truth}", *sim_sets]
    return [
        *with_files("--config", sim_cfgs),
        *with_files("--set", sets),
        *("--truth", str(out / f"truth{tag}.mcap"), "--stats", str(out / f"motorsim{tag}-stats.json")),
    ]


def _daemon_command(daemon_cfgs: list[str], out: Path, duration_s: float) -> list[str]:
    return [
        *with_files("--config", daemon_cfgs),
        *("--autostart", "--duration", f"{duration_s:g}", "--mcap", str(out / "exoctld.mcap")),
    ]


def _session(
    sims: list[list[str]],
    daemon_args: list[str],
    out: Path,
    cwd: Path,
    duration_s: float,
    budget_s: float,
    say: Say,
) -> tuple[int | None, list[int | None]]:
    """Run the emulators (one per leg), then the daemon until it ends its session (SIGTERM
    after budget_s); all stopped safely whatever happens. Their exit codes."""
    logs = [out / ("motorsim.log" if len(sims) == 1 else f"motorsim-{k}.log") for k in range(len(sims))]
    daemon: Child | None = None
    with Rig(dict(os.environ, PYTHONUNBUFFERED="1"), cwd) as rig:
        for args, log_path in zip(sims, logs):
            say("starting exo-motorsim: " + " ".join(args))
            try:
                rig.start_emulator(args, log_path)
            except AssertionError as exc:
                raise RuntimeError(str(exc).replace("\n", " ")[-2000:]) from None
        say("starting exoctld: " + " ".join(daemon_args))
        t0 = time.monotonic()
        daemon = rig.start_daemon(daemon_args, out / "exoctld.log")
        while daemon.returncode is None:
            if time.monotonic() - t0 > budget_s:
                daemon.stop()
                break
            if sys.stderr.isatty():
                sys.stderr.write(f"\r  session {time.monotonic() - t0:5.1f} s / {duration_s:g} s")
                sys.stderr.flush()
            time.sleep(0.2)
        if sys.stderr.isatty():
            sys.stderr.write("\n")
    return daemon.p.returncode, [e.p.returncode for e in rig.emulators]


def _final_status(path: Path) -> dict[str, Any] | None:
    from exoctl.core.feeds import topic
    from exoctl.record.mcaplog import read_messages

    last = None
    for _, _, msg in read_messages(path, {topic("status")}):
        last = msg
    return last


def report(
    out: Path,
    cfg: ExoConfig,
    scenario: str,
    duration_s: float,
    seed: int,
    say: Say,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The session report (app.report) of a finished demo in `out`, with the offline
    reference run and the tracking away from host pauses."""
    from exoctl.app.report import session_report

    legs = cfg.robot_legs()
    truth = joined_truth([load_truth(out / f"truth{_tag(leg.name)}.mcap") for leg in legs])
    from exoctl.record.mcaplog import record_files

    records = record_files(out / "exoctld.mcap")
    status = _final_status(records[-1]) or {}
    loop = status.get("loop", {})
    ref = reference_run(cfg, scenario, duration_s, seed)
    session, metrics = session_report(
        records,
        truth,
        out,
        period_us=cfg.loop.period_us,
        extra={
            "scenario": scenario,
            "gait": gait_words(cfg),
            "duration_s": duration_s,
            "period_us": float(cfg.loop.period_us),
            "overruns": int(loop.get("overruns", 0)),
            "skipped_cycles": int(loop.get("skipped", 0)),
            "faults": [{"t_s": f["t_s"], "cause": f["cause"]} for f in status.get("faults", [])],
            "offline_reference": ref,
            **(extra or {}),
        },
    )
    walk = session.walking
    steady = steady_mask(session.t_s, session.lateness_us, stale=session.stale) & walk
    err = session.q_r - session.q
    joints = range(len(session.joints))
    metrics["tracking_rmse_steady_rad"] = [
        float(np.sqrt(np.mean(err[steady, j] ** 2))) if steady.any() else None for j in joints
    ]
    metrics["steady_fraction"] = float(steady.sum() / max(1, walk.sum()))
    r = ref["tracking_rmse_rad"]
    rmse_all, rmse_steady = metrics["tracking_rmse_rad"], metrics["tracking_rmse_steady_rad"]
    metrics["tracking_ratio_to_offline"] = [rmse_all[j] / r[j] if r[j] and rmse_all[j] else None for j in joints]
    metrics["tracking_steady_ratio_to_offline"] = [
        rmse_steady[j] / r[j] if r[j] and rmse_steady[j] else None for j in joints
    ]
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def gait_words(cfg: ExoConfig) -> str:
    """The walk as the report names it: "the normal gait at 2 km/h", "the paper gait at speed 1"."""
    g = cfg.gait
    return f"the normal gait at {g.speed_kmh:g} km/h" if g.kind == "normal" else f"the paper gait at speed {g.speed:g}"


def format_report(m: dict[str, Any]) -> str:
    def pair(v: list[float | None], fmt: str = ".4f") -> str:
        return " / ".join("—" if x is None else format(x, fmt) for x in v)

    names = " / ".join(m.get("joints") or ["hip", "knee"])
    lines = [
        f"Demo: {m.get('gait', 'the paper gait')}, patient {m['scenario']}, {m['duration_s']:g} s, "
        f"{m['cycles']} cycles at {1e6 / m['period_us']:.0f} Hz",
        f"  tracking RMSE q_r − q ({names}): {pair(m['tracking_rmse_rad'])} rad "
        f"(offline, same scenario over CAN: {pair(m['offline_reference']['tracking_rmse_rad'])})",
        f"    away from host pauses ({m['steady_fraction'] * 100:.0f} % of cycles): "
        f"{pair(m['tracking_rmse_steady_rad'])} rad",
        f"  torque estimate RMSE vs ground truth: {pair(m['estimation_rmse_nm'] or [None, None])} N·m",
        f"  the patient's work ∫τ̂·q̇ dt: {pair(m.get('participation_j') or [None, None], '+.2f')} J "
        f"(true: {pair(m.get('participation_truth_j') or [None, None], '+.2f')} J)",
        f"  steps (gait cycles): {m.get('steps', 0)}; cadence "
        f"{'—' if m.get('cadence_per_min') is None else format(m['cadence_per_min'], '.2f')} /min; range of motion "
        f"{pair([None if r is None else r * 57.29578 for r in m.get('rom_rad') or [None, None]], '.1f')}°",
        f"  loop: lateness p50 {m['lateness_us']['p50']:.0f} / p99 {m['lateness_us']['p99']:.0f} / max "
        f"{m['lateness_us']['max']:.0f} µs; work p50 {m['work_us']['p50']:.0f} / p99 {m['work_us']['p99']:.0f} µs; "
        f"overruns {m['overruns']}",
        "  torque at its limit: "
        + ("—" if m.get("torque_saturated_cycles") is None else " / ".join(map(str, m["torque_saturated_cycles"])))
        + " walking cycles",
        "  faults: "
        + ("none" if not m["faults"] else "; ".join(f"{f['t_s']:.2f} s {f['cause']}" for f in m["faults"])),
    ]
    return "\n".join(lines)
