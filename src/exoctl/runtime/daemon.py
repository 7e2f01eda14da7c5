"""`exoctld`: the fixed-rate control daemon. This process is the loop; its outside
interface runs beside it, in a process of its own.

    exoctld --config config/exo.toml [--autostart] [--duration S] [--log-dir DIR] [--mcap FILE]

This process has one thread: it owns the CAN bus and runs, every period, read →
update (pipeline, safety, mode machine) → write → record. It never waits on a lock,
the disk, the network or another thread: what it records goes into shared memory
(ipc.py), which the interface process (interface.py: Zenoh, status, parameter
checks, MCAP) reads; requests come back the same way. The loop restarts a dead or
stuck interface and walks on meanwhile; after [interface] max_outage_s without one,
it stops the walk safely (the operator has lost the controls and the record).

systemd Type=notify: READY=1 once every motor answered, WATCHDOG=1 from the loop
(while it is healthy), STATUS= lines, STOPPING=1. SIGTERM / SIGINT: a safe stop
(blend to standing if walking, hold while the patient pushes, up to
[stop] shutdown_hold_s, release into damping, exit motor mode, close the record,
exit 0). SIGHUP: reload the live parameters (the interface reads the files).

Exit codes: 0 clean stop; 1 runtime failure (no motors, bus lost); 2 bad config or bus.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no BLAS thread pool beside the loop

import argparse  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import select  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from contextlib import ExitStack  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any

from exoctl import __version__  # noqa: E402
from exoctl.config.legs import bus_name  # noqa: E402
from exoctl.config.settings import ExoConfig, default_config_path, load_config  # noqa: E402
from exoctl.core.errors import EXIT_USAGE, ExoError
from exoctl.core.modes import Request, RequestKind  # noqa: E402
from exoctl.core.spec import ConfigError  # noqa: E402
from exoctl.core.untrusted import patient_arg  # noqa: E402
from exoctl.engine.preflight import torque_refusal  # noqa: E402
from exoctl.engine.robot import Robot  # noqa: E402
from exoctl.record.records import PHASES  # noqa: E402
from exoctl.runtime.ipc import Answer, Bye, H, Hello, Message, Region, Reload, State, unpack  # noqa: E402
from exoctl.runtime.loop import Counters, FixedRateLoop, Histogram, apply_realtime  # noqa: E402
from exoctl.runtime.recorder import CycleRecorder  # noqa: E402
from exoctl.runtime.sdnotify import Notifier, watchdog_interval_s  # noqa: E402
from exoctl.runtime.shared import COUNTERS, HISTOGRAMS, loop_summary, shared_layout  # noqa: E402
from exoctl.runtime.supervisor import InterfaceSupervisor  # noqa: E402
from exoctl.wire import link_state  # noqa: E402
from exoctl.wire.bus import BusError, CanLink, open_bus  # noqa: E402
from exoctl.wire.motors import HandshakeError, MotorClient  # noqa: E402
from exoctl.wire.selection import resolve_buses  # noqa: E402
from exoctl.wire.shared_bus import SharedBus  # noqa: E402

log = logging.getLogger("exoctld")
# The rate the suite walks every leg at; a slower one is walked offline at start as the bus runs it
# (sim/stability.py: 0.2-0.5 s at 250-500 Hz; at 1 kHz it would add ~0.6 s to every start).
TESTED_PERIOD_US = 1000

REQUESTS_PER_CYCLE = 4
HOUSEKEEPING_S = 0.1


class LoopProcess:
    """exoctld's main process: the fixed-rate loop and its bus, the interface beside it, start and end."""

    def __init__(self, cfg: ExoConfig, args: argparse.Namespace) -> None:
        self.cfg = cfg
        self.args = args
        self.period_s = cfg.loop.period_us * 1e-6
        self.robot = Robot(cfg, self.period_s)
        self.notifier = Notifier()
        self.watchdog_s = watchdog_interval_s()
        # set by open_bus(), before any cycle; empty until then (the shutdown paths check)
        self.links: list[CanLink] = []  # one per bus
        self.ports: list[MotorClient] = []  # one per leg, in the robot's leg order
        self._fds: list[int] = []
        self.recorder: CycleRecorder = None  # type: ignore[assignment]
        self.exit_code = 0
        self.region: Region = None  # type: ignore[assignment]
        self.interface: InterfaceSupervisor = None  # type: ignore[assignment]
        self.iface_wanted = cfg.telemetry.zenoh or cfg.telemetry.mcap
        self.realtime: dict[str, Any] = {}
        self.shutdown_by: str | None = None
        self.reload_pending = False
        self._shutdown_sent = False
        self._next_housekeeping = 0.0
        self._next_watchdog = 0.0
        self._next_status = 0.0
        self._handoff_ns = 0
        self._pending: list[Request] = []
        self._t_wall0 = time.monotonic()

    # -- life cycle -------------------------------------------------------------------------
    def open_bus(self, ends: ExitStack) -> None:
        """Every bus (closed with `ends`), a client per leg, the handshake on each; raises
        BusError / HandshakeError / OSError."""
        legs = self.robot.legs
        settings = resolve_buses([leg.bus for leg in legs])
        on_bus: dict[str, list[int]] = {}  # bus -> its legs
        for k, leg in enumerate(legs):
            on_bus.setdefault(bus_name(leg.bus), []).append(k)
        ports: dict[int, MotorClient] = {}
        for ks in on_bus.values():
            s = settings[ks[0]]
            log.info("exoctld %s: bus %s (%s)", __version__, s.describe(), s.reason)
            if s.interface == "socketcan":
                link_state.check_link(s.channel, legs[ks[0]].bus.bitrate)
            else:  # a host-local bus: no controller, no bit rate, no bus-off
                log.info("%s: a host-local bus, no link state to check", s.interface)
            link = ends.enter_context(open_bus(s, tag="exoctld"))
            self.links.append(link)
            views: list[Any] = (
                [link] if len(ks) == 1 else SharedBus(link, [[m.id for m in legs[k].motors] for k in ks]).views
            )
            for k, view in zip(ks, views):
                leg_cfg = self.robot.cores[k].cfg
                ports[k] = MotorClient(view, leg_cfg.motors, leg_cfg.motor_limits, torque_scale=leg_cfg.torque_scale())
        self.ports = [ports[k] for k in range(len(legs))]
        self._fds = sorted({port.fd for port in self.ports if port.fd is not None})  # the idle wait's sockets
        self.notifier.notify(f"STATUS=handshake with {self.describe_motors()}")
        for port in self.ports:
            port.handshake(self.cfg.safety.start_timeout_s)
        self.robot.handshake_done()
        log.info("motors answered: %s", self.describe_motors())
        self.recorder = CycleRecorder(self.rows, self.robot, self.ports, self.loop, self.counters, self._phase_hists)

    def describe_motors(self) -> str:
        if len(self.ports) == 1:
            return self.ports[0].describe()
        return "; ".join(f"{leg.name}: {port.describe()}" for leg, port in zip(self.robot.legs, self.ports))

    def describe_buses(self) -> str:
        return ", ".join(link.describe() for link in self.links)

    def share(self, ends: ExitStack) -> None:
        """The shared memory (closed with `ends`), its counters, histograms and rings."""
        self.region = r = ends.enter_context(Region.create(shared_layout(self.cfg)))
        r.header[H["loop_pid"]] = os.getpid()
        self.counters = Counters(COUNTERS, r.counters())
        hists = [Histogram(*r.histogram_buffers(i)) for i in range(len(HISTOGRAMS))]
        self.hist = dict(zip(HISTOGRAMS, hists))
        self._phase_hists = [self.hist[f"{p}_us"] for p in PHASES]
        self.rows = r.rows()
        self.out = r.out_ring()
        self.inbox = r.in_ring()
        self.loop = FixedRateLoop(
            self.cfg.loop.period_us,
            self.cfg.loop.spin_us,
            stats=self.counters,
            lateness=self.hist["lateness_us"],
            work=self.hist["work_us"],
        )
        self.interface = InterfaceSupervisor(
            self.cfg, self.args, r, self.out, self.rows, self.counters, self.notifier, self._greeting
        )

    def hello(self) -> dict[str, Any]:
        assert self.ports and self.links
        started_ns = time.time_ns() - int((time.monotonic() - self._t_wall0) * 1e9)
        return hello_of(self.cfg, self.robot, self.ports, self.describe_buses(), self.realtime, started_ns)

    def _greeting(self) -> list[Message]:
        """What a new interface is told first: who we are, and the state now."""
        return [Hello(self.hello()), State(self.robot.state(), self.robot.params)]

    def run(self) -> int:
        """configure → activate → run → deactivate → clean up (ros2_control's names); what
        was opened (the shared memory, the interface, the bus) is closed on every way out."""
        with ExitStack() as ends:
            warnings = self._configure(ends)
            ends.callback(self._end_interface)  # the record closed, whatever ends the session
            if self.iface_wanted:
                # Up before any motor is in motor mode: its start (imports, Zenoh, the record)
                # takes seconds on a small or loaded computer, and once the loop runs it gets
                # only what the loop leaves of the CPU.
                self.interface.spawn()
                self.interface.wait_up(lambda: self.shutdown_by is not None)
                if self.interface.refused_to_start:  # its one line is on stderr already
                    log.error("the interface process could not open the command channel: not starting")
                    self.notifier.notify("STATUS=no command channel")
                    return EXIT_USAGE
            if self.shutdown_by:
                return 0
            code = self._activate(warnings, ends)
            if code is not None:
                return code
            self.loop.run(self._cycle, idle=self._idle)
            self._cleanup(self._deactivate())
        return self.exit_code

    def _configure(self, ends: ExitStack) -> list[str]:
        """The shared memory, the interface's supervisor, real-time scheduling (its warnings)."""
        self.share(ends)
        self.realtime, warnings = apply_realtime(
            self.cfg.loop.sched_fifo, self.cfg.loop.priority, self.cfg.loop.cpu_affinity, self.cfg.loop.mlockall
        )
        for w in warnings:
            log.warning("%s", w)
        rt = self.realtime
        log.info(
            "loop: %s priority %s, mlockall %s, CPUs %s",
            rt["policy"],
            rt["priority"],
            rt["mlockall"],
            rt["cpu_affinity"],
        )
        return warnings

    def _activate(self, warnings: list[str], ends: ExitStack) -> int | None:
        """The bus and the motors' handshake, the interface told, fresh feedback, READY=1; an
        exit code if the motors cannot be had."""
        try:
            self.open_bus(ends)
        except HandshakeError as exc:
            log.error("%s", exc)
            self.notifier.notify(f"STATUS=no motors: {exc}")
            self._event("error", f"no motors: {exc}")
            return 1
        self.interface.greet_on_spawn = True  # a restarted interface is greeted at once from now on
        if self.interface.proc is not None:
            self.interface.greet()
        for w in warnings:
            self._event("warning", w)
        self._event(
            "info",
            f"exoctld {__version__} up: {self.describe_motors()} on {self.describe_buses()}; "
            f"loop {self.realtime['policy']}",
        )
        gc.collect()
        gc.freeze()  # what setup made is never scanned again by the collector
        # Fresh feedback for the first cycle (setup took a while): zero torque, replies.
        for port in self.ports:
            port.clear_fresh()
            port.send_commands((0.0, 0.0), (0.0, 0.0))
        for port in self.ports:
            port.wait_replies(self.cfg.safety.feedback_timeout_ms * 1e-3)
            port.forget_unanswered()
        self.notifier.notify("READY=1", f"STATUS=idle, {self.describe_motors()}")
        self._pending = [Request(RequestKind.START, by="--autostart")] if self.args.autostart else []
        return None

    # -- the cycle ----------------------------------------------------------------------------
    def _cycle(self, k: int, t_s: float) -> bool:
        now = time.monotonic_ns()
        requests = self._requests(t_s)
        robot, ports = self.robot, self.ports
        self._drain(ports)  # read every bus, update every leg, write every bus
        readings = robot.read(ports, t_s, now, requests, self.counters.consecutive_overruns)
        outs = robot.update(readings)
        robot.write(ports, outs)
        t0 = time.perf_counter_ns()
        self.recorder.record(t_s, outs, self._handoff_ns, fill_histograms=self.interface.proc is None)
        d = robot.decision
        for link in self.links:  # what a controller's error frames said (bus-off, restarted), once each
            said = link.controller_events
            while said:
                self._event(*said.popleft())
        for level, message in d.events:
            self._event(level, message)
        if d.changed or d.params_changed:  # before the answers: a client that asks next sees it
            self._send(State(robot.state(), robot.params if d.params_changed else None))
        for rid, body in d.answers:
            if rid:
                self._send(Answer(rid, body))
            elif not body["ok"]:  # nobody waits for this answer (--autostart, a signal): say it
                self._event("warning", f"request refused: {body.get('error')}")
        self._handoff_ns = time.perf_counter_ns() - t0
        self._housekeeping(t_s, now)
        return not d.finished

    def _drain(self, ports: list[MotorClient]) -> None:
        """Every bus's waiting replies. A bus per leg: one select for all of them (a poll per
        bus is a system call each, and the idle wait has usually taken every reply already)."""
        if len(ports) == 1 or len(self._fds) != len(ports):  # one bus, or legs sharing one
            for port in ports:
                port.drain()
            return
        t0 = time.perf_counter_ns()
        ready = select.select(self._fds, (), (), 0.0)[0]
        spent = time.perf_counter_ns() - t0
        for port in ports:
            if port.fd in ready:
                port.drain()
            else:
                port.recv_ns = port.decode_ns = 0
        ports[0].recv_ns += spent  # the receive phase counts the select

    def _idle(self, timeout_s: float) -> None:
        """Between cycles: wait for the buses' frames and take them."""
        ports = self.ports
        if len(ports) == 1:
            ports[0].wait_and_take(timeout_s)
            return
        if not self._fds:
            time.sleep(timeout_s)
            return
        ready, _, _ = select.select(self._fds, (), (), timeout_s)
        if not ready:
            return
        shared = len(self._fds) != len(ports)  # legs sharing one bus: each takes its own frames
        for port in ports:
            if shared or port.fd in ready:  # a poll of a quiet bus is a system call for nothing
                port.take_waiting()

    def _requests(self, t_s: float) -> list[Request]:
        reqs, self._pending = self._pending, []
        inbox = self.inbox
        for _ in range(REQUESTS_PER_CYCLE):
            data = inbox.get()
            if data is None:
                break
            try:
                req = unpack(data)
            except Exception as exc:  # a bad message must not take the loop down
                self._event("error", f"dropped a malformed request: {exc}")
                continue
            if isinstance(req, Request):
                reqs.append(req)
                self.counters.requests += 1
        if self.shutdown_by is not None and not self._shutdown_sent:
            self._shutdown_sent = True
            self.notifier.notify("STOPPING=1", f"STATUS=stopping ({self.shutdown_by})")
            reqs.append(Request(RequestKind.SHUTDOWN, by=self.shutdown_by))
        elif self.args.duration is not None and t_s >= self.args.duration and not self._shutdown_sent:
            self._shutdown_sent = True
            self.notifier.notify("STOPPING=1", f"STATUS=stopping (--duration {self.args.duration:g} s)")
            reqs.append(Request(RequestKind.SHUTDOWN, by=f"--duration {self.args.duration:g} s reached"))
        return reqs

    def _housekeeping(self, t_s: float, now_ns: int) -> None:
        r = self.region
        assert r is not None
        r.header[H["loop_heartbeat_ns"]] = now_ns
        if self.watchdog_s is not None and t_s >= self._next_watchdog:
            if self.counters.consecutive_overruns < self.cfg.loop.max_consecutive_overruns:
                self.notifier.notify("WATCHDOG=1")
            self._next_watchdog = t_s + self.watchdog_s
        if self.reload_pending:
            self.reload_pending = False
            if not self._send(Reload("SIGHUP")):
                self._event("warning", "reload (SIGHUP) needs the interface process, which is not running")
        if t_s < self._next_housekeeping:
            return
        self._next_housekeeping = t_s + HOUSEKEEPING_S
        c = self.counters
        c.stale_cycles = self.robot.stale_cycles
        links = self.links
        c.bus_sent, c.bus_received = sum(x.sent for x in links), sum(x.received for x in links)
        c.bus_echoes_dropped = sum(x.echoes_dropped for x in links)
        c.bus_undecodable, c.bus_send_errors = sum(x.undecodable for x in links), sum(x.send_errors for x in links)
        c.replies = sum(port.counts["replies"] for port in self.ports)
        if self.iface_wanted:
            stop = self.interface.supervise(time.monotonic(), self.robot.machine.mode, self._shutdown_sent)
            if stop is not None:
                self._pending.append(stop)
        if t_s >= self._next_status and self.notifier.enabled:
            self._next_status = t_s + 1.0
            m = self.robot.machine
            fault = f" ({m.fault.cause})" if m.fault else ""
            self.notifier.notify(f"STATUS={m.mode.value}{fault}; cycles {c.cycles}, overruns {c.overruns}")

    def _send(self, msg: Message) -> bool:
        return self.interface is not None and self.interface.send(msg)

    def _event(self, level: str, message: str) -> None:
        if self.interface is not None:
            self.interface.event(level, message)
        else:  # before the shared memory exists
            getattr(log, level if level != "fatal" else "critical")("%s", message)

    def _end_interface(self, summary: dict[str, Any] | None = None) -> None:
        """Tell the interface the session ended (it closes the record) and wait for it."""
        if self.interface is not None:
            self.interface.end(lambda: Bye(summary if summary is not None else self.summary(), self.robot.state()))

    # -- shutdown ------------------------------------------------------------------------------
    def _deactivate(self) -> dict[str, Any]:
        """The motors out of motor mode (a zero-torque frame first), the record closed; the summary."""
        for port in self.ports:
            port.leave_motor_mode()
        summary = self.summary()
        self._event("info", f"stopped after {summary['cycles']} cycles; overruns {summary['overruns']}")
        self._end_interface(summary)
        return summary

    def _cleanup(self, summary: dict[str, Any]) -> None:
        """The statistics written and said (the bus and the shared memory close after)."""
        lat, work = summary["lateness_us"], summary["work_us"]
        if self.args.stats:
            Path(self.args.stats).write_text(json.dumps(summary, indent=2) + "\n")
        log.info(
            "loop: %d cycles, %d overruns, %d skipped; lateness p50 %.0f / p99 %.0f / max %.0f µs; "
            "work p50 %.0f / p99 %.0f / max %.0f µs (%s)",
            summary["cycles"],
            summary["overruns"],
            summary["skipped"],
            lat["p50"],
            lat["p99"],
            lat["max"],
            work["p50"],
            work["p99"],
            work["max"],
            self.realtime.get("policy"),
        )
        self.notifier.close()

    def summary(self) -> dict[str, Any]:
        self.counters.stale_cycles = self.robot.stale_cycles  # (housekeeping's copy may be a second old)
        c = self.counters.as_dict()
        out = loop_summary(self.counters, self.hist, self.cfg.loop.period_us, self.rows.dropped, self.out.dropped)
        out.update(
            {
                "exit_code": self.exit_code,
                "realtime": self.realtime,
                "faults": list(self.robot.machine.faults),
                "interface": {k[6:]: v for k, v in c.items() if k.startswith("iface_")},
            }
        )
        return out


def hello_of(
    cfg: ExoConfig, robot: Robot, ports: Sequence[Any], bus: str, realtime: dict[str, Any], started_ns: int
) -> dict[str, Any]:
    """What the loop tells a new interface first: who it is and what it drives."""
    return {
        "version": __version__,
        "robot": cfg.robot.name,
        "pid": os.getpid(),
        "bus": bus,
        "period_us": cfg.loop.period_us,
        "realtime": realtime,
        "joints": list(robot.joint_names),
        "legs": [leg.name for leg in robot.legs if leg.name],
        "motors": {
            name: {"id": ch.cfg.id, "model": ch.cfg.model}
            for leg, port in zip(robot.legs, ports)
            for name, ch in zip(leg.joints, port.ordered)
        },
        "config": list(cfg.paths),
        "started_ns": started_ns,
    }


def check_ways_in(cfg: ExoConfig) -> None:
    """What the interface process will open, checked where a bad config can still stop the start."""
    from exoctl.remote.access import daemon_settings
    from exoctl.remote.identity import writable_dir
    from exoctl.remote.zenoh_link import plain_links_off_loopback

    zfile = cfg.resolve(cfg.telemetry.zenoh_config)
    off = plain_links_off_loopback(zfile)
    if off and not cfg.remote.allow_plain_off_loopback:
        raise ConfigError(
            f"telemetry.zenoh_config: {zfile} has plain endpoints beyond loopback ({', '.join(off)}): anyone "
            "there could drive the robot; use [remote] (mTLS) or set remote.allow_plain_off_loopback"
        )
    if cfg.remote.enabled:
        daemon_settings(cfg)
    folder = writable_dir(cfg.resolve(cfg.interface.identity_dir))
    log.info("the daemon's key for its clients: %s/%s.pub", folder, cfg.robot.name)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="exoctld", description="exoctl control daemon (1 kHz, CAN, SHESO + ASMC).")
    ap.add_argument(
        "--config",
        action="append",
        help="config file (default: $EXOCTL_CONFIG or config/exo.toml); repeat to layer "
        "overrides on top (e.g. --config config/exo.toml --config config/site.toml)",
    )
    ap.add_argument("--autostart", action="store_true", help="start walking once the motors answer")
    ap.add_argument("--patient", type=patient_arg, help="with --autostart: the walk's patient (pseudonymous ID)")
    ap.add_argument("--duration", type=float, help="stop safely after this many seconds of loop time")
    ap.add_argument("--log-dir", help="MCAP folder (default: [telemetry] log_dir)")
    ap.add_argument("--mcap", help="record to exactly this MCAP file")
    ap.add_argument("--no-zenoh", action="store_true", help="no Zenoh session (MCAP only)")
    ap.add_argument("--no-mcap", action="store_true", help="no MCAP record")
    ap.add_argument("--stats", help="write the loop's final timing statistics to this JSON file")
    ap.add_argument("-v", "--verbose", action="store_true")
    ap.add_argument("--version", action="version", version=f"exoctld {__version__}")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="exoctld: %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    os.umask(0o077)  # what it writes (records, logs) is the patient's: owner only
    paths = [Path(p) for p in args.config] if args.config else [default_config_path()]
    try:
        cfg = load_config(paths)
    except ConfigError as exc:
        print(f"exoctld: {exc}", file=sys.stderr)
        return 2
    refusal = torque_refusal(cfg)  # before any motor moves: a gait its motors cannot carry
    if refusal is None and cfg.loop.period_us > TESTED_PERIOD_US:
        from exoctl.sim.stability import rate_refusal  # a rate slower than the tested 1 kHz: walk it offline first

        refusal = rate_refusal(cfg)
    if refusal:
        print(f"exoctld: {refusal}", file=sys.stderr)
        return 2
    if cfg.telemetry.zenoh and not args.no_zenoh:
        try:
            check_ways_in(cfg)  # the certificates, the endpoints, the key's folder: before any motor moves
        except ExoError as exc:
            print(f"exoctld: {exc}", file=sys.stderr)
            return 2
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print("exoctld: --duration must be a positive number of seconds", file=sys.stderr)
        return 2
    tel = cfg.telemetry
    cfg = replace(
        cfg, telemetry=replace(tel, mcap=tel.mcap and not args.no_mcap, zenoh=tel.zenoh and not args.no_zenoh)
    )
    gc.set_threshold(50_000, 50, 100)  # rare collections: the loop allocates no cycles
    daemon = LoopProcess(cfg, args)

    def on_term(signum: int, frame: Any) -> None:
        daemon.shutdown_by = daemon.shutdown_by or signal.Signals(signum).name

    def on_hup(signum: int, frame: Any) -> None:
        daemon.reload_pending = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    signal.signal(signal.SIGHUP, on_hup)
    try:
        return daemon.run()
    except BusError as exc:
        print(f"exoctld: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"exoctld: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
