"""`exoctl`: the operator's command line.

Exit codes: 0 done; 1 refused or failed (the reason on one line); 2 bad usage or bad
input; 3 the daemon cannot be reached.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Sequence

from . import __version__
from .config import ExoConfig, default_config_path, load_config
from .schema import ConfigError

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3


class CliError(Exception):
    def __init__(self, message: str, code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.code = code


def _load(args: argparse.Namespace) -> ExoConfig:
    paths = [Path(p) for p in args.config] if args.config else [default_config_path()]
    try:
        return load_config(paths)
    except ConfigError as exc:
        raise CliError(str(exc), EXIT_USAGE) from None


# -- sim ----------------------------------------------------------------------------------
def cmd_sim(args: argparse.Namespace) -> int:
    from .plots import estimate_figures, observer_figures, tracking_figures
    from .progress import ProgressLine
    from .sim import SimSettings, run_scenario
    from .tables import table1, tracking_table

    cfg = _load(args)
    model_cfg = cfg.model
    if args.params:
        if args.params not in model_cfg.sets:
            raise CliError(f"--params: no parameter set {args.params!r} (have: {', '.join(sorted(model_cfg.sets))})",
                           EXIT_USAGE)
        model_cfg = replace(model_cfg, params=args.params)
    sim = cfg.sim
    try:
        settings = SimSettings(
            link=model_cfg.link,
            duration_s=args.duration if args.duration is not None else sim.duration_s,
            control_dt_s=args.control_dt if args.control_dt is not None else sim.control_dt_s,
            plant_dt_s=min(sim.plant_dt_s, args.control_dt) if args.control_dt is not None else sim.plant_dt_s,
            seed=args.seed if args.seed is not None else sim.seed,
            sheso=cfg.sheso, eso=cfg.eso, admittance=cfg.admittance, asmc=cfg.asmc, smc=cfg.smc,
            pd_kp=sim.pd_kp, pd_kv=sim.pd_kv)
    except ValueError as exc:
        raise CliError(str(exc), EXIT_USAGE) from None
    bar = ProgressLine(f"{args.scenario} ({model_cfg.params})")
    try:
        metrics, records = run_scenario(args.scenario, settings, progress=bar, jobs=args.jobs)
    except FloatingPointError as exc:
        bar.done()
        raise CliError(str(exc)) from None
    bar.done()
    metrics["params_set"] = model_cfg.params
    out = Path(args.out) if args.out else Path("out") / f"sim-{args.scenario}-{model_cfg.params}"
    figures: list[Path] = []
    if not args.no_figures:
        if args.scenario == "paper-observer":
            rec = records["observer"]
            figures += observer_figures(rec.t_s, rec.tau_ext_nm, rec.estimates_nm, out)
        else:
            rec = records["asmc"]
            figures += estimate_figures(rec.t_s, rec.tau_ext_nm, rec.estimates_nm["sheso"], out)
            figures += tracking_figures({name: {"t_s": r.t_s, "q_d": r.q_d, "q_r": r.q_r, "q": r.q}
                                         for name, r in records.items()}, out)
    out.mkdir(parents=True, exist_ok=True)
    metrics["figures"] = [p.name for p in figures]
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(table1(metrics) if args.scenario == "paper-observer" else tracking_table(metrics))
        print(f"\n{settings.duration_s:g} s simulated in {metrics['wall_s']:.2f} s of wall time; "
              f"metrics and {len(figures)} figures in {out}/")
    return EXIT_OK


# -- operator commands (Zenoh) --------------------------------------------------------------
def _client(args: argparse.Namespace):
    from .operator import connect
    from .zenoh_link import listen_endpoints

    cfg = _load(args)
    robot = args.robot or cfg.robot.name
    endpoints = [args.connect] if args.connect else listen_endpoints(cfg.resolve(cfg.telemetry.zenoh_config))
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise CliError("--timeout must be a positive number of seconds", EXIT_USAGE)
    return connect(robot, endpoints, args.timeout)


def cmd_operator(args: argparse.Namespace) -> int:
    from . import operator as op

    if args.command == "report":
        try:
            return op.report(Path(args.file), Path(args.truth) if args.truth else None,
                             Path(args.out) if args.out else Path(args.file).with_suffix("").parent /
                             (Path(args.file).stem + "-report"), args.json)
        except op.OperatorError as exc:
            raise CliError(str(exc), exc.code) from None
    client = _client(args)
    try:
        if args.command == "status":
            return op.status(client, args.json)
        if args.command == "get":
            return op.get(client, args.key, args.json)
        if args.command == "set":
            return op.set_params(client, args.assignments, args.json)
        if args.command in ("start", "stop", "estop", "reset"):
            return op.command(client, args.command, args.json, getattr(args, "mode", None))
        if args.command == "monitor":
            return op.monitor(client, args.duration, args.rate, args.json)
        if args.command == "record":
            return op.record(client, Path(args.out), args.keys or f"exo/{client.robot}/**", args.duration, args.json)
    except op.OperatorError as exc:
        raise CliError(str(exc), exc.code) from None
    finally:
        client.close()
    raise CliError(f"unknown command {args.command}", EXIT_USAGE)


# -- demo ---------------------------------------------------------------------------------
def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import format_report, run_demo

    cfg = _load(args)
    paths = [str(p) for p in (args.config or [default_config_path()])]
    if not (math.isfinite(args.duration) and args.duration >= 8.0):
        raise CliError("--duration must be at least 8 s (3 s blend in, 3 s blend out)", EXIT_USAGE)
    out = Path(args.out)
    shared = True if args.shared_host else (False if args.no_shared_host else None)

    def say(msg: str) -> None:
        print(f"demo: {msg}", file=sys.stderr, flush=True)

    try:
        metrics = run_demo(paths, cfg, out, args.duration, args.scenario, shared, say, seed=args.seed)
    except RuntimeError as exc:
        raise CliError(str(exc).splitlines()[0] if str(exc) else "demo failed") from None
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(format_report(metrics))
        print(f"\nmetrics.json, figures, logs and MCAP files in {out}/")
    return EXIT_OK


# -- dbc ----------------------------------------------------------------------------------
def cmd_dbc(args: argparse.Namespace) -> int:
    from .dbc import generate_dbc

    cfg = _load(args)
    text = generate_dbc(cfg.motors, cfg.motor_limits)
    if args.out:
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return EXIT_OK


# -- parser -------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="exoctl", description="Operate and simulate the exoctl exoskeleton.")
    parser.add_argument("--version", action="version", version=f"exoctl {__version__}")
    parser.add_argument("--config", action="append",
                        help="config file (default: $EXOCTL_CONFIG or config/exo.toml); repeat to layer overrides")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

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
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("demo", help="run exo-motorsim + exoctld on the default bus for a session, then report")
    p.add_argument("--duration", type=float, default=20.0, help="session seconds (default 20)")
    p.add_argument("--scenario", default="paper-eq33", help="patient torque: paper-eq33 (default), paper-eq32, "
                                                            "step, spring, none, csv:PATH")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--json", action="store_true", help="print metrics.json")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--shared-host", action="store_true", help="use config/shared-host*.toml (busy, virtual host)")
    g.add_argument("--no-shared-host", action="store_true", help="never use them (real-time host)")
    p.set_defaults(func=cmd_demo)

    def common(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("--robot", help="robot name (default: [robot] name of the config)")
        p.add_argument("--connect", help="Zenoh endpoint of the daemon (default: its config's, tcp/127.0.0.1:7447)")
        p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the daemon (default 2)")
        p.add_argument("--json", action="store_true", help="machine-readable output")
        p.set_defaults(func=cmd_operator)
        return p

    common(sub.add_parser("status", help="the daemon's mode, faults, loop timing, motors, parameters"))
    p = common(sub.add_parser("get", help="live parameters (all, or one KEY)"))
    p.add_argument("key", nargs="?")
    p = common(sub.add_parser("set", help="set live parameters: KEY=VALUE ... (lists as admittance.kd=80,80)"))
    p.add_argument("assignments", nargs="+", metavar="KEY=VALUE")
    p = common(sub.add_parser("start", help="start walking (blends from the current pose)"))
    p.add_argument("--mode", choices=("active", "passive"), help="walk mode (default: the mode parameter)")
    common(sub.add_parser("stop", help="stop walking (blends to standing, then torque off)"))
    common(sub.add_parser("estop", help="emergency stop: torque off at once, latched"))
    common(sub.add_parser("reset", help="clear a fault or e-stop (back to idle)"))
    p = common(sub.add_parser("monitor", help="live view: joints, torques, estimate vs truth, loop timing"))
    p.add_argument("--duration", type=float, help="leave after this many seconds")
    p.add_argument("--rate", type=float, default=10.0, help="refreshes per second (default 10)")
    p = common(sub.add_parser("record", help="record exo/** from Zenoh into an MCAP file"))
    p.add_argument("--out", required=True, help="MCAP file to write")
    p.add_argument("--keys", help="Zenoh key expression (default exo/<robot>/**)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: Ctrl-C)")
    p = sub.add_parser("report", help="figures and metrics.json of a session MCAP (also a truncated one)")
    p.add_argument("file", help="exoctld's MCAP, or one from exoctl record")
    p.add_argument("--truth", help="exo-motorsim's --truth MCAP (default: the file's own sim/truth channel)")
    p.add_argument("--out", help="output folder (default FILE-report/ beside the file)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_operator)

    p = sub.add_parser("dbc", help="write the DBC description of the configured motors' frames")
    p.add_argument("--out", help="file to write (default: standard output)")
    p.set_defaults(func=cmd_dbc)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except CliError as exc:
        print(f"exoctl: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        print("exoctl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
