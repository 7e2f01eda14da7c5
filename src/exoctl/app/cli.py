"""`exoctl`: the operator's command line.

Exit codes: 0 done; 1 refused or failed (the reason on one line); 2 bad usage or bad
input; 3 the daemon cannot be reached.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from exoctl import __version__
from exoctl.config.files import parse_assignments
from exoctl.config.settings import ExoConfig, default_config_path, load_config
from exoctl.core.errors import EXIT_OK, EXIT_USAGE, ExoError
from exoctl.core.gait import GAIT_KINDS
from exoctl.core.normative import WALKING_SPEED_KMH
from exoctl.core.spec import ConfigError
from exoctl.record.outputs import SHARED, write_file


def _load(args: argparse.Namespace) -> ExoConfig:
    paths = [Path(p) for p in args.config] if args.config else [default_config_path()]
    try:
        return load_config(paths)
    except ConfigError as exc:
        raise ExoError(str(exc), EXIT_USAGE) from None


# -- sim ----------------------------------------------------------------------------------
def cmd_sim(args: argparse.Namespace) -> int:
    from exoctl.app.plots import estimate_figures, observer_figures, tracking_figures
    from exoctl.app.progress import ProgressLine
    from exoctl.app.tables import table1, tracking_table
    from exoctl.sim.offline import SimSettings, paper_tracking_legs, run_scenario

    cfg = _load(args)
    model_cfg = cfg.model
    if args.params:
        if args.params not in model_cfg.sets:
            raise ExoError(
                f"--params: no parameter set {args.params!r} (have: {', '.join(sorted(model_cfg.sets))})", EXIT_USAGE
            )
        model_cfg = replace(model_cfg, params=args.params)
    given = {"duration_s": args.duration, "control_dt_s": args.control_dt, "seed": args.seed}
    try:
        settings = SimSettings.from_config(
            cfg, link=model_cfg.link, **{k: v for k, v in given.items() if v is not None}
        )
    except ValueError as exc:
        raise ExoError(str(exc), EXIT_USAGE) from None
    legs = _sim_legs(cfg, settings, args) if args.legs == 2 else None
    bar = ProgressLine(f"{args.scenario} ({model_cfg.params}{', two legs' if legs else ''})")
    try:
        if legs:
            metrics, per_leg = paper_tracking_legs(legs, progress=bar, jobs=args.jobs)
            records = per_leg[legs[0][0]]  # the figures: the first leg's
        else:
            metrics, records = run_scenario(args.scenario, settings, progress=bar, jobs=args.jobs)
    except FloatingPointError as exc:
        bar.done()
        raise ExoError(str(exc)) from None
    bar.done()
    metrics["params_set"] = model_cfg.params
    legs_tag = "-legs2" if legs else ""
    out = Path(args.out) if args.out else Path("out") / f"sim-{args.scenario}-{model_cfg.params}{legs_tag}"
    figures: list[Path] = []
    if not args.no_figures:
        if args.scenario == "paper-observer":
            rec = records["observer"]
            figures += observer_figures(rec.t_s, rec.tau_ext_nm, rec.estimates_nm, out)
        else:
            rec = records["asmc"]
            figures += estimate_figures(rec.t_s, rec.tau_ext_nm, rec.estimates_nm["sheso"], out)
            figures += tracking_figures(
                {name: {"t_s": r.t_s, "q_d": r.q_d, "q_r": r.q_r, "q": r.q} for name, r in records.items()}, out
            )
    out.mkdir(parents=True, exist_ok=True)
    metrics["figures"] = [p.name for p in figures]
    write_file(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(table1(metrics) if args.scenario == "paper-observer" else tracking_table(metrics))
        print(
            f"\n{settings.duration_s:g} s simulated in {metrics['wall_s']:.2f} s of wall time; "
            f"metrics and {len(figures)} figures in {out}/"
        )
    return EXIT_OK


def _sim_legs(cfg: ExoConfig, settings: Any, args: argparse.Namespace) -> list[tuple[str, Any]]:
    """Two legs for `exoctl sim --legs 2`: the config's, or left and right half a cycle apart."""
    if args.scenario != "paper-tracking":
        raise ExoError("--legs 2: the paper-tracking scenario only (the observer's runs are one leg's)", EXIT_USAGE)
    robot = cfg.robot_legs()
    if len(robot) == 2:
        legs = [(leg.name, leg.phase_offset, args.params or leg.params) for leg in robot]
    else:
        legs = [("left", 0.0, args.params or cfg.model.params), ("right", 0.5, args.params or cfg.model.params)]
    return [(name, replace(settings, link=cfg.model.sets[params], phase_offset=off)) for name, off, params in legs]


def cmd_config_check(args: argparse.Namespace) -> int:
    """The config as the daemon would load it (exit 2, one line, if it would refuse it), and each bus's load."""
    from exoctl.config.legs import bus_loads, bus_name
    from exoctl.wire.budget import MAX_LOAD
    from exoctl.wire.selection import BusError, resolve_buses

    args.config = (args.config or []) + (args.check_config or [])
    cfg = _load(args)
    legs = cfg.robot_legs()
    print(f"{' + '.join(cfg.paths)}: ok")
    hz = 1e6 / cfg.loop.period_us
    named = f"{len(legs)} legs ({', '.join(leg.name for leg in legs)})" if len(legs) > 1 else "one leg"
    print(f"robot {cfg.robot.name}: {named}, joints {', '.join(cfg.joint_names)}; loop {hz:g} Hz")
    loads = {load.bus: load for load in bus_loads(legs, cfg.loop.period_us)}
    for leg in legs:
        name = bus_name(leg.bus)
        load = loads.pop(name, None)
        if load is not None:
            print(f"  {load.describe()}")
        elif not any(bus_name(other.bus) == name for other in legs[: legs.index(leg)]):
            print(f"  bus {name}: {leg.bus.interface}, no bit rate (host-local): not budgeted")
    print(f"  (each motor: a command and a reply per cycle, ~2 × 130 bits; limit {100 * MAX_LOAD:.0f} % of a bus)")
    from exoctl.engine.preflight import describe, leg_demands, torque_refusal

    margin = cfg.safety.torque_margin
    print(f"torque budget for {describe(cfg.gait)} (inverse dynamics of the model along it, margin {margin:.0%}):")
    for (own, demands), leg in zip(leg_demands(cfg), legs):
        for j, d in enumerate(demands):
            who = f"{leg.name} {d.joint}" if leg.name else d.joint
            limit = own.safety.torque_max_nm[j]
            print(f"  {who}: needs {d.needed_nm(margin):.1f} N·m of {limit:g} (the {own.model.params} leg)")
    from exoctl.sim.stability import CHECK_S, loop_checks, rate_refusal

    for check in loop_checks(cfg):
        who = f"{check.leg} leg" if check.leg else "the leg"
        margins = ", ".join(
            f"{joint} |q̇| {v:.0%} and |q_r − q| {e:.0%} of its limits"
            for joint, v, e in zip(("hip", "knee"), check.velocity_of_limit, check.tracking_of_limit)
        )
        print(
            f"loop at {check.rate_hz:g} Hz, {who} walked offline as the bus runs it ({CHECK_S:g} s, the reply a cycle "
            f"old, the MIT codec): {'holds' if check.fault is None else check.fault}; {margins}"
        )
    refusal = torque_refusal(cfg) or rate_refusal(cfg)
    if refusal:
        raise ExoError(refusal, EXIT_USAGE)
    try:
        opened = resolve_buses([leg.bus for leg in legs])
    except BusError as exc:
        raise ExoError(str(exc), EXIT_USAGE) from None
    for leg, bus in zip(legs, opened):
        print(f"  {leg.name or 'the leg'}: opens {bus.describe()} ({bus.reason})")
    return EXIT_OK


# -- operator commands (Zenoh) --------------------------------------------------------------
def _client(args: argparse.Namespace):
    from exoctl.app.operator import connect
    from exoctl.remote.zenoh_link import listen_endpoints

    cfg = _load(args)
    robot = args.robot or cfg.robot.name
    endpoints = [args.connect] if args.connect else listen_endpoints(cfg.resolve(cfg.telemetry.zenoh_config))
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise ExoError("--timeout must be a positive number of seconds", EXIT_USAGE)
    if any(e.startswith("tls/") for e in endpoints) and not args.cert:
        raise ExoError("a tls/ endpoint needs --cert DIR/NAME (a certificate from exoctl certs issue)", EXIT_USAGE)
    return connect(
        robot,
        endpoints,
        args.timeout,
        Path(args.cert) if args.cert else None,
        cfg.resolve(cfg.interface.identity_dir),
        cfg.interface.daemon_user,
    )


def cmd_operator(args: argparse.Namespace) -> int:
    from exoctl.app import operator as op

    if args.command == "report":
        return op.report(
            Path(args.file),
            [Path(t) for t in args.truth or []],
            Path(args.out) if args.out else Path(args.file).with_suffix("").parent / (Path(args.file).stem + "-report"),
            args.json,
        )
    client = _client(args)
    try:
        if args.command == "status":
            return op.status(client, args.json)
        if args.command == "get":
            return op.get(client, args.key, args.json)
        if args.command == "set":
            return op.set_params(client, args.assignments, args.json)
        if args.command in ("start", "stop", "estop", "reset"):
            checked_patient(getattr(args, "patient", None))
            return op.command(
                client,
                args.command,
                args.json,
                getattr(args, "mode", None),
                release=getattr(args, "release", False),
                patient=getattr(args, "patient", None),
            )
        if args.command == "monitor":
            return op.monitor(client, args.duration, args.rate, args.json)
        if args.command == "fleet":
            return op.fleet(client, args.json)
        if args.command == "record" and not args.out.endswith(".mcap"):  # a folder: one file per robot and session
            from exoctl.app.clinic_record import record_clinic
            from exoctl.core.feeds import ROOT

            t = _load(args).telemetry
            keys = args.keys or f"{ROOT}/**"
            return record_clinic(client, Path(args.out), keys, args.duration, args.json, (t.rotate_mib, t.rotate_s))
        if args.command == "record":
            return op.record(
                client, Path(args.out), [args.keys] if args.keys else client.feeds(), args.duration, args.json
            )
    finally:
        client.close()
    raise ExoError(f"unknown command {args.command}", EXIT_USAGE)


# -- sessions, progress ---------------------------------------------------------------------
def checked_patient(value: str | None) -> str | None:
    """A --patient as given, or a one-line usage error (nothing done)."""
    from exoctl.core.untrusted import patient_id

    return None if value is None else patient_id(value)


def cmd_sessions(args: argparse.Namespace) -> int:
    from exoctl.app import clinic

    for given in (args.patient, getattr(args, "export", None)):
        checked_patient(given)
    index = Path(args.index) if args.index else clinic.default_index(_load(args))
    if args.command == "progress":
        return clinic.progress(index, args.patient, Path(args.out), args.json)
    if args.export:
        return clinic.export(index, args.export, Path(args.out) if args.out else None)
    if args.out:
        raise ExoError("--out goes with --export ID", EXIT_USAGE)
    return clinic.sessions(index, args.patient, args.json)


# -- demo ---------------------------------------------------------------------------------
def cmd_demo(args: argparse.Namespace) -> int:
    from exoctl.app.demo import format_report, run_demo

    if args.legs == 2 and not args.config:
        args.config = [str(Path(default_config_path()).parent / "bilateral.toml")]
    cfg = _load(args)
    if args.legs == 2 and len(cfg.robot_legs()) != 2:
        raise ExoError(f"--legs 2: {' + '.join(cfg.paths)} has {len(cfg.robot_legs())} leg(s)", EXIT_USAGE)
    paths = [str(p) for p in (args.config or [default_config_path()])]
    checked_patient(args.patient)
    if args.duration is None:  # with a patient, long enough for a whole gait cycle (28.9 s at speed 1)
        args.duration = 20.0 if args.patient is None else 40.0
    if not (math.isfinite(args.duration) and args.duration >= 8.0):
        raise ExoError("--duration must be at least 8 s (3 s blend in, 3 s blend out)", EXIT_USAGE)
    out = Path(args.out)
    shared = True if args.shared_host else (False if args.no_shared_host else None)
    overlays = tuple(str(Path(o).resolve()) for o in args.daemon_overlays)
    sim_overlays = tuple(str(Path(o).resolve()) for o in args.motorsim_configs)
    for o in sim_overlays:
        if not Path(o).is_file():
            raise ExoError(f"--motorsim-config: no file {o}", EXIT_USAGE)
    try:
        kind = args.gait or (load_config([*paths, *overlays]).gait.kind if overlays else cfg.gait.kind)
    except ConfigError as exc:
        raise ExoError(str(exc), EXIT_USAGE) from None
    if args.speed is not None and kind != "normal":
        raise ExoError("--speed is the normal gait's walking speed (km/h): give it with --gait normal", EXIT_USAGE)
    lo, hi = WALKING_SPEED_KMH
    if args.speed is not None and not (math.isfinite(args.speed) and lo <= args.speed <= hi):
        raise ExoError(f"--speed: a walking speed of {lo:g}-{hi:g} km/h, got {args.speed!r}", EXIT_USAGE)
    if args.gait is not None or args.speed is not None:  # the daemon's own [gait], on top: what the session walks
        out.mkdir(parents=True, exist_ok=True)
        gait = out / "gait.toml"
        speed = "" if args.speed is None else f"speed_kmh = {args.speed!r}\n"
        write_file(gait, f'# written by exoctl demo --gait / --speed\n[gait]\nkind = "{kind}"\n{speed}')
        overlays = (*overlays, str(gait.resolve()))
    try:
        parse_assignments(args.motorsim_set)  # its keys the emulator itself checks, before the daemon starts
        if overlays:
            cfg = load_config([*paths, *overlays])  # what the daemon runs with, and the report's reference
    except ConfigError as exc:
        raise ExoError(str(exc), EXIT_USAGE) from None

    def say(msg: str) -> None:
        print(f"demo: {msg}", file=sys.stderr, flush=True)

    try:
        metrics = run_demo(
            paths,
            cfg,
            out,
            args.duration,
            args.scenario,
            shared,
            say,
            seed=args.seed,
            sim_sets=tuple(args.motorsim_set),
            daemon_overlays=overlays,
            patient=args.patient,
            sim_overlays=sim_overlays,
        )
    except RuntimeError as exc:
        raise ExoError(str(exc).splitlines()[0] if str(exc) else "demo failed") from None
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(format_report(metrics))
        print(f"\nmetrics.json, figures, logs and MCAP files in {out}/")
    return EXIT_OK


# -- dbc ----------------------------------------------------------------------------------
def _ids(text: str) -> list[int]:
    """1-32 or 1,2,5: CAN ids (1..127)."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            ids += list(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise ExoError(f"--ids: expected ids like 1-32 or 1,2,5, got {text!r}", EXIT_USAGE) from None
    if not ids:
        raise ExoError(f"--ids: expected ids like 1-32 or 1,2,5 (a range from low to high), got {text!r}", EXIT_USAGE)
    if not all(1 <= i <= 127 for i in ids):
        raise ExoError(f"--ids: CAN ids are 1..127, got {text!r}", EXIT_USAGE)
    return ids


def cmd_motors(args: argparse.Namespace) -> int:
    from exoctl.app import motors

    if args.what == "scan":
        ids = _ids(args.ids)
        return motors.scan(_load(args), ids, args.json)
    return motors.zero(_load(args), args.joint, args.json)


def cmd_calibrate_torque(args: argparse.Namespace) -> int:
    from exoctl.app.calibrate import calibrate_torque

    return calibrate_torque(_load(args), [Path(r) for r in args.record], Path(args.out), args.json)


def cmd_dbc(args: argparse.Namespace) -> int:
    from exoctl.wire.dbc import generate_dbc

    cfg = _load(args)
    legs = {leg.name: leg for leg in cfg.robot_legs()}
    if len(legs) > 1 or args.leg:
        if args.leg not in legs:
            have = ", ".join(n for n in legs if n) or "none: a one-leg robot"
            raise ExoError(f"--leg: a DBC describes one bus; name the leg whose bus (legs: {have})", EXIT_USAGE)
        cfg = cfg.leg_config(legs[args.leg])
    text = generate_dbc(cfg.motors, cfg.motor_limits)
    if args.out:
        write_file(args.out, text, SHARED)
    else:
        sys.stdout.write(text)
    return EXIT_OK


# -- config -------------------------------------------------------------------------------
def cmd_config_init(args: argparse.Namespace) -> int:
    from exoctl.config.files import init_dir

    written = init_dir(Path(args.dir), force=args.force)
    print(f"wrote {len(written)} files into {args.dir}/: " + ", ".join(p.name for p in written))
    print(
        f"edit them, then: exoctld --config {Path(args.dir) / 'exo.toml'}; "
        f"exo-motorsim --config {Path(args.dir) / 'motorsim.toml'}"
    )
    return EXIT_OK


# -- study --------------------------------------------------------------------------------
def cmd_study(args: argparse.Namespace) -> int:
    import time

    from exoctl.app import study as report
    from exoctl.app.progress import ProgressLine
    from exoctl.sim.offline import SimSettings
    from exoctl.sim.study import AXES, run_study

    cfg = _load(args)
    axes = [a.strip() for a in args.axes.split(",")] if args.axes else list(AXES)
    unknown = [a for a in axes if a not in AXES]
    if unknown:
        raise ExoError(f"--axes: unknown axis {unknown[0]!r} (known: {', '.join(AXES)})", EXIT_USAGE)
    base = SimSettings.from_config(cfg, duration_s=args.duration or cfg.sim.duration_s)
    out = Path(args.out)
    bar = ProgressLine(f"study: {', '.join(axes)}")
    t0 = time.monotonic()
    points = run_study(base, axes, jobs=args.jobs, remedies=not args.no_remedies, progress=bar)
    bar.done()
    wall = time.monotonic() - t0
    extra: dict = {"axes": axes, "duration_s": base.duration_s, "wall_s": wall, "model": cfg.model.params}
    if args.hil:
        paths = [str(p) for p in (args.config or [default_config_path()])]
        extra["hil"] = report.run_hil(paths, cfg, out, 20.0, print)
    path = report.write(points, out, extra)
    figs = [] if args.no_figures else report.figures(points, out)
    print(report.table(points))
    for h in extra.get("hil", []):
        m, off = h["metrics"] or {}, h["offline"]
        fmt = lambda v: " / ".join("—" if x is None else f"{x:.4f}" for x in (v or [None, None]))  # noqa: E731
        print(
            f"HIL {h['axis']:18s} {h['value']:7g}: tracking {fmt(m.get('tracking_rmse_rad'))} rad "
            f"(offline {fmt(off['tracking_rmse_rad'])}); τ̂ RMSE {fmt(m.get('estimation_rmse_nm'))} N·m "
            f"(offline {fmt(off['estimation_rmse_nm'])}); faults: {'; '.join(h['faults']) or 'none'}"
        )
    print(f"\n{len(points)} records in {wall:.0f} s: {path}" + (f", {len(figs)} figures in {out}/" if figs else ""))
    return EXIT_OK


# -- console ------------------------------------------------------------------------------
def cmd_console(args: argparse.Namespace) -> int:
    from exoctl.app.console import serve

    if not 0 <= args.port <= 65535:
        raise ExoError("--port must be 0..65535", EXIT_USAGE)
    client = _client(args)
    try:
        return serve(client, args.host, args.port)
    finally:
        client.close()


def cmd_foxglove(args: argparse.Namespace) -> int:
    from exoctl.app.foxglove_bridge import serve

    if args.write_layout:
        from exoctl.app.foxglove_layout import layout_json

        text = json.dumps(json.loads(layout_json(_load(args).joint_names)), indent=2, ensure_ascii=False) + "\n"
        write_file(args.write_layout, text, SHARED)
        print(f"wrote {args.write_layout}: in Foxglove, Layouts → Import from file")
        return EXIT_OK
    client = _client(args)
    try:
        return serve(client, args.host, args.port, args.rate, args.duration)
    finally:
        client.close()


# -- export -------------------------------------------------------------------------------
def cmd_export(args: argparse.Namespace) -> int:
    from exoctl.app.export import export_rosbag2

    export_rosbag2(Path(args.record), Path(args.rosbag2))
    return EXIT_OK


# -- urdf ---------------------------------------------------------------------------------
def cmd_urdf(args: argparse.Namespace) -> int:
    from exoctl.record.urdf import legs_of, urdf

    cfg = _load(args)
    if args.render:
        if not args.record:
            raise ExoError(
                "--render needs --record FILE.mcap (the session whose joint angles pose the leg)", EXIT_USAGE
            )
        return _render_poses(cfg, legs_of(cfg), Path(args.record), Path(args.render))
    text = urdf(cfg)
    if args.out:
        write_file(args.out, text, SHARED)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return EXIT_OK


def _render_poses(cfg: Any, legs: list[Any], record: Path, out: Path) -> int:
    """Eight poses evenly over the record's walk, drawn from the URDF's chain."""
    from exoctl.app.plots import leg_poses_figure
    from exoctl.core.feeds import topic
    from exoctl.record.mcaplog import read_messages

    try:
        rows = [
            (m["t_s"], m["q_rad"])
            for _, _, m in read_messages(record, {topic("telemetry")})
            if m.get("mode") == "active"
        ]
    except (OSError, ValueError) as exc:
        raise ExoError(f"{record}: {exc}", EXIT_USAGE) from None
    if len(rows) < 10 or len(rows[0][1]) != 2 * len(legs):
        raise ExoError(f"{record}: no walk of this robot's {2 * len(legs)} joints in it", EXIT_USAGE)
    t0, t1 = rows[0][0], rows[-1][0]
    stride_s = t1 - t0  # the gait is slow (a cycle of the paper's eq. 31 is ~29 s): the whole walk
    poses, it = [], iter(rows)
    for t in (t0 + stride_s * i / 7 for i in range(8)):
        for t_s, q in it:
            if t_s >= t:
                poses.append(q)
                break
    leg_poses_figure(legs, poses, out, f"{cfg.robot.name}: 8 poses over {stride_s:.1f} s of {record.name}")
    print(f"wrote {out}")
    return EXIT_OK


# -- certs --------------------------------------------------------------------------------
def cmd_certs(args: argparse.Namespace) -> int:
    from exoctl.remote import certs

    folder = Path(args.dir)
    if args.certs_command == "init":
        written = certs.init(folder, robot=args.robot, hosts=tuple(args.host or ()), days=args.days)
        what = "CA and robot certificate" if args.robot else "the clinic's CA"
        print(f"{what} in {folder}/: " + ", ".join(p.name for p in written))
        if args.robot:
            print(
                f"next: exoctl certs issue {folder} NAME --role viewer|operator; "
                f'[remote] enabled = true, certs_dir = "{folder}" in the daemon\'s config'
            )
        else:
            print(
                f"next: exoctl certs issue {folder} router --role router --host HOST; "
                f"exoctl certs issue {folder} ROBOT --role robot; a person: --role operator --robots ROBOT,..."
            )
    elif args.certs_command == "issue":
        robots = tuple(r for r in (args.robots or "").split(",") if r)
        written = certs.issue(
            folder,
            args.name,
            args.role,
            days=args.days,
            robots=robots,
            elsewhere=args.elsewhere or "",
            hosts=tuple(args.host or ()),
        )
        print(
            f"{args.name} ({args.role}): "
            + ", ".join(str(p) for p in written)
            + f"; hand over these two and {folder / 'ca.pem'} (never ca.key); the daemon knows it after a restart"
        )
    elif args.certs_command == "revoke":
        certs.revoke(folder, args.name)
        print(f"{args.name}: out of {folder / 'roles.toml'}; restart exoctld to shut them out")
    else:
        clients = certs.read_roles(folder)
        for c in clients:
            where = (
                f" on {','.join(c.robots)}" + (f", {c.elsewhere} elsewhere" if c.elsewhere else "") if c.robots else ""
            )
            print(f"{c.name:20s} {c.role:9s} until {c.not_after}  serial {c.serial}{where}")
        if not clients:
            print(f"no clients in {folder / 'roles.toml'}")
    return EXIT_OK


# -- parser -------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """exoctl's commands: offline (sim, demo, study, report), operator (a daemon's), admin."""
    parser = argparse.ArgumentParser(prog="exoctl", description="Operate and simulate the exoctl exoskeleton.")
    parser.add_argument("--version", action="version", version=f"exoctl {__version__}")
    parser.add_argument(
        "--config",
        action="append",
        help="config file (default: $EXOCTL_CONFIG, ./config/exo.toml or the shipped one); repeat to layer overrides",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _offline_commands(sub)
    _operator_commands(sub)
    _fleet_commands(sub)
    _admin_commands(sub)
    return parser


def _operator_options(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """What every command that talks to a daemon takes."""
    p.add_argument("--robot", help="robot name (default: [robot] name of the config)")
    p.add_argument("--connect", help="Zenoh endpoint of the daemon (default: its config's, tcp/127.0.0.1:7447)")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the daemon (default 2)")
    p.add_argument(
        "--cert",
        metavar="DIR/NAME",
        help="remote operation over mTLS: NAME.pem / NAME.key from `exoctl certs issue`, "
        "DIR/ca.pem beside them; --connect tls/HOST:PORT",
    )
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_operator)
    return p


def _offline_commands(sub: Any) -> None:
    """sim, demo, study, report: no daemon needed (the demo starts its own)."""
    p = sub.add_parser("sim", help="offline simulation of the paper's scenarios (Table 1, Figs. 3-9)")
    p.add_argument("--scenario", required=True, choices=("paper-observer", "paper-tracking"))
    p.add_argument("--duration", type=float, help="simulated seconds (default 20)")
    p.add_argument("--seed", type=int, help="seed of eq. 32's noise (default 0)")
    p.add_argument("--params", help="link-parameter set: exo (default) or winter")
    p.add_argument("--control-dt", type=float, help="control period in s (default 0.001)")
    p.add_argument("--out", help="output folder (default out/sim-SCENARIO-PARAMS)")
    p.add_argument("--json", action="store_true", help="print metrics.json instead of the table")
    p.add_argument("--jobs", type=int, default=None, help="processes for independent runs (default: up to 2)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--legs",
        type=int,
        choices=(1, 2),
        default=1,
        help="2: the tracking experiment on both legs (the config's, or left and right half a cycle apart)",
    )
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("demo", help="run exo-motorsim + exoctld on the default bus for a session, then report")
    p.add_argument("--duration", type=float, help="session seconds (default 20; 40 with --patient)")
    p.add_argument(
        "--scenario",
        default="paper-eq33",
        help="patient torque: paper-eq33 (default), paper-eq32, passive, active, resisting, step, spring, none, "
        "csv:PATH",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument(
        "--legs", type=int, choices=(1, 2), default=1, help="2: both legs (config/bilateral.toml unless --config)"
    )
    p.add_argument(
        "--gait",
        choices=GAIT_KINDS,
        help="paper: eq. 31; normal: a healthy adult's stride at --speed (default: the config's [gait] kind)",
    )
    p.add_argument("--speed", type=float, metavar="KMH", help="the normal gait's walking speed, km/h (0.5-4)")
    p.add_argument(
        "--motorsim-config",
        dest="motorsim_configs",
        action="append",
        default=[],
        metavar="FILE",
        help="to the emulator, on top of its shipped config (repeatable): e.g. config/motorsim-adult-leg.toml",
    )
    p.add_argument("--json", action="store_true", help="print metrics.json")
    p.add_argument(
        "--patient",
        help="a pseudonymous patient ID: the session goes into ./LOG_DIR/sessions.sqlite (default 40 s: a stride)",
    )
    p.add_argument(
        "--motorsim-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="to the emulator, on top of its config (repeatable): e.g. driver.report_factor=0.6",
    )
    p.add_argument(
        "--config",
        dest="daemon_overlays",
        action="append",
        default=[],
        metavar="FILE",
        help="a config file on top of the daemon's (repeatable)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--shared-host", action="store_true", help="use config/shared-host*.toml (busy, virtual host)")
    g.add_argument("--no-shared-host", action="store_true", help="never use them (real-time host)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("study", help="robustness sweeps: model mismatch, friction, latency, quantisation, rate")
    p.add_argument(
        "--axes",
        help="comma-separated: mass, mass_thigh, mass_shank, com, friction_viscous, "
        "friction_coulomb, latency_ms, quantisation, rate_hz (default: all)",
    )
    p.add_argument("--jobs", type=int, help="processes (default: the CPUs)")
    p.add_argument("--out", default="out/study", help="output folder (default out/study)")
    p.add_argument("--duration", type=float, help="simulated seconds per run (default the config's, 20)")
    p.add_argument("--no-remedies", action="store_true", help="skip the remedies' records")
    p.add_argument(
        "--hil", action="store_true", help="also a few points through exo-motorsim + exoctld (20 s each, ~4 min)"
    )
    p.add_argument("--no-figures", action="store_true")
    p.set_defaults(func=cmd_study)
    p = sub.add_parser("sessions", help="the session index: every session's summary (steps, cadence, ROM, work)")
    p.add_argument("--patient", help="one patient's sessions")
    p.add_argument("--export", metavar="ID", help="write patient ID's sessions as CSV (--out or stdout)")
    p.add_argument("--out", help="with --export: the CSV file")
    _index_options(p)
    p = sub.add_parser("progress", help="a patient's trend across sessions: PNG figures and progress.html")
    p.add_argument("--patient", required=True)
    p.add_argument("--out", required=True, help="folder for progress.html and its figures")
    _index_options(p)
    p = sub.add_parser("export", help="a session's record for other tools: a rosbag2 for ROS 2 (docs/ros2.md)")
    p.add_argument("record", help="exoctld's MCAP (the first file of a session; its continuations follow)")
    p.add_argument("--rosbag2", required=True, metavar="DIR", help="the rosbag2 folder to write (a new one)")
    p.set_defaults(func=cmd_export)
    p = sub.add_parser("report", help="figures and metrics.json of a session MCAP (also a truncated one)")
    p.add_argument("file", help="exoctld's MCAP, or one from exoctl record")
    p.add_argument(
        "--truth",
        action="append",
        help="exo-motorsim's --truth MCAP (default: the file's own sim/truth channel); "
        "a robot of several legs: one per leg, in the legs' order",
    )
    p.add_argument("--out", help="output folder (default FILE-report/ beside the file)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_operator)


def _index_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--index", help="the session index (default: the config's log_dir/sessions.sqlite)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sessions)


def _operator_commands(sub: Any) -> None:
    """status, get, set, start, stop, estop, reset, monitor, record, console: a running daemon's."""
    _operator_options(sub.add_parser("status", help="the daemon's mode, faults, loop timing, motors, parameters"))
    p = _operator_options(sub.add_parser("get", help="live parameters (all, or one KEY)"))
    p.add_argument("key", nargs="?")
    p = _operator_options(
        sub.add_parser("set", help="set live parameters: KEY=VALUE ... (lists as admittance.kd=80,80)")
    )
    p.add_argument("assignments", nargs="+", metavar="KEY=VALUE")
    p = _operator_options(sub.add_parser("start", help="start walking (blends from the current pose)"))
    p.add_argument("--mode", choices=("active", "passive"), help="walk mode (default: the mode parameter)")
    p.add_argument("--patient", help="the patient's pseudonymous ID (P001): into the session's record")
    p = _operator_options(
        sub.add_parser(
            "stop", help="stop walking: blend to standing, hold while the patient pushes, then release into damping"
        )
    )
    p.add_argument(
        "--release",
        action="store_true",
        help="release now (or once standing) even if the patient still pushes: the drivers' damping takes the leg",
    )
    _operator_options(sub.add_parser("estop", help="emergency stop: torque off at once, latched"))
    _operator_options(sub.add_parser("reset", help="clear a fault or e-stop (back to idle)"))
    p = _operator_options(sub.add_parser("monitor", help="live view: joints, torques, estimate vs truth, loop timing"))
    p.add_argument("--duration", type=float, help="leave after this many seconds")
    p.add_argument("--rate", type=float, default=10.0, help="refreshes per second (default 10)")
    p = _operator_options(sub.add_parser("record", help="record exo/** from Zenoh into an MCAP file"))
    p.add_argument(
        "--out", required=True, help="MCAP file to write; a folder (no .mcap): one file per robot and session"
    )
    p.add_argument("--keys", help="Zenoh key expression (default exo/<robot>/**)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: Ctrl-C)")
    p = _operator_options(
        sub.add_parser("console", help="the therapist's screen: the session live in a browser, with controls")
    )
    p.add_argument("--port", type=int, default=8080, help="HTTP port on 127.0.0.1 (default 8080; 0: any free one)")
    p.add_argument("--host", default="127.0.0.1", help="loopback only (127.0.0.1, localhost, ::1)")
    p.set_defaults(func=cmd_console)
    p = _operator_options(
        sub.add_parser("foxglove", help="the session live in Foxglove: a read-only Foxglove WebSocket server")
    )
    p.add_argument("--port", type=int, default=8765, help="WebSocket port on 127.0.0.1 (default 8765; 0: any free one)")
    p.add_argument("--host", default="127.0.0.1", help="loopback only (127.0.0.1, localhost, ::1)")
    p.add_argument("--rate", type=float, default=50.0, help="cycles shown per second (default 50)")
    p.add_argument("--duration", type=float, help="leave after this many seconds (default: Ctrl-C)")
    p.add_argument("--write-layout", metavar="FILE", help="write the robot's Foxglove layout to FILE and exit")
    p.set_defaults(func=cmd_foxglove)


def _fleet_commands(sub: Any) -> None:
    """router, fleet: a clinic's robots at one Zenoh router."""
    p = sub.add_parser("router", help="the clinic's Zenoh router: mTLS only, the clinic's ACL ([docs/fleet.md])")
    p.add_argument("--listen", action="append", required=True, metavar="tls/HOST:PORT")
    p.add_argument(
        "--certs", required=True, metavar="DIR", help="the clinic's certs: ca.pem, router.pem/.key, roles.toml"
    )
    p.add_argument("--zenohd", action="store_true", help="run the Rust zenohd on the same config instead")
    p.set_defaults(func=cmd_router)
    _operator_options(sub.add_parser("fleet", help="every robot the clinic's router knows: mode, fault, walked, °C"))


def cmd_router(args: argparse.Namespace) -> int:
    from exoctl.app.router import serve

    return serve(Path(args.certs), list(args.listen), zenohd=args.zenohd)


def _admin_commands(sub: Any) -> None:
    """dbc, certs, config: files for the lab."""
    p = sub.add_parser("urdf", help="the robot's URDF from its link parameters (Foxglove's 3D panel, ROS tools)")
    p.add_argument("--out", help="file to write (default: standard output)")
    p.add_argument("--render", metavar="PNG", help="draw the leg posed from --record's walk instead")
    p.add_argument("--record", metavar="MCAP", help="a session record (exoctld's MCAP) for --render")
    p.set_defaults(func=cmd_urdf)
    p = sub.add_parser("motors", help="bring-up: which drivers answer, and setting a joint's zero (exoctld stopped)")
    msub = p.add_subparsers(dest="what", required=True)
    q = msub.add_parser("scan", help="ask every id on each bus (exit-motor-mode frame): who answers, and what")
    q.add_argument("--ids", default="1-32", help="the ids to ask, e.g. 1-32 or 1,2,5 (the config's always)")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_motors)
    q = msub.add_parser("zero", help="the joint's motor's zero at its present pose (held still), confirmed by a reply")
    q.add_argument("--joint", required=True, help="hip, knee (two legs: left_hip, ...)")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_motors)
    p = sub.add_parser("calibrate", help="the drivers' torque scale from a walk with the leg free (docs/hardware.md)")
    csub = p.add_subparsers(dest="what", required=True)
    q = csub.add_parser("torque", help="fit each joint's reported torque against the leg's model; write an overlay")
    q.add_argument("record", nargs="+", help="exoctld's MCAP of a walk with the leg in the air, nobody on it")
    q.add_argument("--out", required=True, help="the config overlay to write ([calibration.torque.<joint>])")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_calibrate_torque)
    p = sub.add_parser("dbc", help="write the DBC description of the configured motors' frames")
    p.add_argument("--out", help="file to write (default: standard output)")
    p.add_argument("--leg", help="on a robot of several legs: the leg whose bus")
    p.set_defaults(func=cmd_dbc)

    p = sub.add_parser("certs", help="certificates for remote operation (mTLS): CA, robot, clients and roles")
    csub = p.add_subparsers(dest="certs_command", required=True, metavar="ACTION")
    q = csub.add_parser("init", help="a new CA and the robot's certificate in DIR")
    q.add_argument("dir", metavar="DIR")
    q.add_argument("--robot", help="also the robot NAME's certificate (remote operation straight to it); alone: a CA")
    q.add_argument("--host", action="append", help="a name or address clients reach the robot by (repeat)")
    q.add_argument("--days", type=int, default=3650)
    q.set_defaults(func=cmd_certs)
    q = csub.add_parser("issue", help="a client certificate and key for NAME, with its role")
    q.add_argument("dir", metavar="DIR")
    q.add_argument("name", metavar="NAME")
    q.add_argument("--role", required=True, choices=("viewer", "operator", "robot", "router"))
    q.add_argument("--robots", metavar="A,B", help="a person's role holds on these robots only")
    q.add_argument("--elsewhere", choices=("viewer",), help="with --robots: viewer on every other robot")
    q.add_argument("--host", action="append", help="--role router: a name or address it is reached by (repeat)")
    q.add_argument("--days", type=int, default=365)
    q.set_defaults(func=cmd_certs)
    q = csub.add_parser("revoke", help="revoke NAME's certificate by serial (refused from the daemon's next SIGHUP)")
    q.add_argument("dir", metavar="DIR")
    q.add_argument("name", metavar="NAME")
    q.set_defaults(func=cmd_certs)
    q = csub.add_parser("list", help="the clients and their roles")
    q.add_argument("dir", metavar="DIR")
    q.set_defaults(func=cmd_certs)

    p = sub.add_parser("config", help="the shipped config files")
    csub = p.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    q = csub.add_parser("init", help="copy the shipped config files into DIR for editing")
    q.add_argument("dir", metavar="DIR")
    q.add_argument("--force", action="store_true", help="overwrite files already there")
    q.set_defaults(func=cmd_config_init)
    q = csub.add_parser("check", help="validate a config as exoctld would, and print each bus's load")
    q.add_argument(
        "--config", dest="check_config", action="append", metavar="FILE", help="config file; repeat to layer"
    )
    q.set_defaults(func=cmd_config_check)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ExoError as exc:
        print(f"exoctl: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        print("exoctl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
