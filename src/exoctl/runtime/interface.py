"""exoctld's interface process: everything the loop must not wait for.

Started by the loop process (`python -m exoctl.runtime.interface --fd N ...`) on the shared
memory of ipc.py, it:
  - reads the cycle rows and turns them into exoctl.Cycle JSON for Zenoh (decimated)
    and the MCAP record (every cycle): rowpump.py;
  - logs the loop's events (stderr, MCAP, Zenoh) and keeps its state;
  - serves the Zenoh queryables: status (from a snapshot rebuilt a few times a second
    and on every change, never per query), params (get; set: checked here, one at a
    time, and applied by the loop all or nothing: setter.py), commands; each client is
    bounded (queries per second, then a "busy" answer), and so is what waits for the
    loop (gate.py);
  - on SIGHUP (or the loop's "reload"), reads the config files and hands the loop the
    new live parameters.
It ends when the loop says so (its MCAP then complete), or when the loop process is
gone (it finishes the record first). It ignores SIGINT and SIGTERM: the loop decides
when the session ends.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

from exoctl import __version__
from exoctl.config.params import LiveParams
from exoctl.config.settings import ExoConfig, load_config
from exoctl.core.errors import EXIT_USAGE, ExoError
from exoctl.core.feeds import FEEDS, topic
from exoctl.core.spec import ConfigError
from exoctl.core.untrusted import patient_arg
from exoctl.record.mcaplog import ChannelSpec, McapLogger
from exoctl.record.records import (
    PHASES,
    RowLayout,
    foxglove_time,
    log_record,
    row_layout,
)
from exoctl.record.schemas import schema_named
from exoctl.record.strict_json import dumps
from exoctl.record.urdf import TF_HZ, frame_transforms, legs_of, urdf
from exoctl.remote.identity import DaemonKey, IdentityError, writable_dir
from exoctl.runtime.gate import Pending, RequestGate
from exoctl.runtime.ipc import Answer, Bye, Event, H, Hello, Region, Reload, State, unpack
from exoctl.runtime.loop import Counters, Histogram
from exoctl.runtime.rowpump import RowPump
from exoctl.runtime.sessions import SessionKeeper
from exoctl.runtime.setter import ParamSetter
from exoctl.runtime.shared import COUNTERS, HISTOGRAMS, loop_summary

if TYPE_CHECKING:
    from exoctl.runtime.ros2_front import Ros2Front

log = logging.getLogger("exoctld")
# The pump's sleep when the rings are empty: rows wait in shared memory, so it only delays answers.
POLL_S = 0.005


def channels(layout: RowLayout, legs: tuple[str, ...] = ()) -> dict[str, ChannelSpec]:
    """The record's channels: every feed with a topic (core/feeds.py); the cycle's and the
    status's schemas are the robot's (its joints, legs)."""
    return {
        f.topic: ChannelSpec(f.topic, f.schema, schema_named(f.schema, layout, legs))
        for f in FEEDS
        if f.topic is not None and f.publisher == "exoctld"
    }


def robot_legs_named(cfg: ExoConfig) -> tuple[str, ...]:
    """The legs' names of a robot with more than one ((): a one-leg robot)."""
    legs = cfg.robot_legs()
    return tuple(leg.name for leg in legs) if len(legs) > 1 else ()


class CommandChannelError(ExoError):
    """The interface could not open its Zenoh session (the daemon's command channel)."""


class Interface:
    """exoctld's interface process: cycle rows to Zenoh and MCAP, events, status, requests to the loop."""

    def __init__(self, args: argparse.Namespace, cfg: ExoConfig, region: Region) -> None:
        self.args = args
        self.cfg = cfg
        self.region = region
        self.header = region.header
        self.counters = Counters(COUNTERS, region.counters())
        self.hist = {name: Histogram(*region.histogram_buffers(i)) for i, name in enumerate(HISTOGRAMS)}
        self.rows = region.rows()
        self.out = region.out_ring()
        self.inbox = region.in_ring()
        self.generation = args.generation
        self.hello: dict[str, Any] = {}
        self.state: dict[str, Any] = {}
        self.params: LiveParams = LiveParams.from_config(cfg, mode=cfg.gait.start_mode)
        self.gate = RequestGate(cfg.interface, self.inbox, self.generation)
        self._status_json = b"{}"
        self._status_dirty = True
        self._next_status = 0.0
        self._stop = False
        self._bye: tuple[dict[str, Any], dict[str, Any]] | None = None
        self.layout = row_layout(cfg.joint_names)
        self.urdf = urdf(cfg)
        self.robot_description_json = dumps({"data": self.urdf})  # std_msgs/String, as Foxglove takes it
        self._legs = legs_of(cfg)
        self.key = DaemonKey()
        self.mcap: McapLogger | None = None
        self.zenoh = None
        self._closing = ExitStack()  # the Zenoh session and the record, closed by finish()
        if not args.no_zenoh:  # before the record: a daemon without its command channel does not start
            from exoctl.runtime.zenoh_front import DaemonZenoh

            self.key.publish(writable_dir(cfg.resolve(cfg.interface.identity_dir)), cfg.robot.name)
            self._closing.callback(self.key.withdraw)  # gone with us: a client then says "no daemon"
            try:
                self.zenoh = DaemonZenoh(self, cfg)
            except Exception as exc:
                raise CommandChannelError(f"zenoh: {exc}") from None
            self._closing.callback(self.zenoh.close)
        self.ros2: Ros2Front | None = None
        if self.zenoh is not None and cfg.ros2.enabled:
            from exoctl.runtime.ros2_front import Ros2Front  # rosbags' types: loaded only for a node

            self.ros2 = Ros2Front(self.zenoh.session, cfg, cfg.joint_names, self.layout.index, self._legs, self.urdf)
            self._closing.callback(self.ros2.close)  # its tokens gone before the session closes
            log.info("ros2: node %s%s in domain %d", cfg.ros2.namespace or "/", cfg.ros2.node_name, cfg.ros2.domain_id)
        if not args.no_mcap:
            self.mcap = self._closing.enter_context(self._open_mcap())
        phase_hists = [self.hist[f"{p}_us"] for p in PHASES]
        legs = self._legs
        folder = Path(args.log_dir or cfg.telemetry.log_dir)
        self.sessions = SessionKeeper(
            self.layout,
            cfg.robot.name,
            cfg.loop.period_us * 1e-6,
            folder if cfg.telemetry.sessions and not args.no_mcap else None,
            self.mcap,
            self.zenoh.publish if self.zenoh is not None else None,
            lambda: self.params.as_dict(),
            str(cfg.path),
            patient=args.patient,
        )
        self._closing.callback(self.sessions.close)  # before the record closes: its end goes in
        # a fresh start only: a restarted interface's predecessor wrote the session still under way
        if self.mcap is not None and self.mcap.path is not None and self.generation == 1:
            self.sessions.recover(self.mcap.path.parent, self.mcap.path)
        self.pump = RowPump(
            cfg.telemetry,
            self.rows,
            self.header,
            self.counters,
            phase_hists,
            self.mcap,
            self.zenoh,
            self.layout,
            transforms=lambda q, stamp: frame_transforms(legs, q, stamp),
            tf_every=max(1, round(1e6 / (cfg.loop.period_us * TF_HZ))),
            on_row=self._on_row if self.ros2 is not None else self.sessions.add_row,
        )
        self.setter = ParamSetter(cfg, self)

    def _on_row(self, v: tuple[Any, ...]) -> None:
        self.sessions.add_row(v)
        assert self.ros2 is not None
        self.ros2.on_row(v)

    def _open_mcap(self) -> McapLogger:
        t = self.cfg.telemetry
        path = self.args.mcap
        if path and self.generation > 1:  # a restarted interface never overwrites its predecessor's record
            p = Path(path)
            path = str(p.with_name(f"{p.stem}-r{self.generation - 1}{p.suffix}"))
        mcap = McapLogger(
            self.args.log_dir or t.log_dir,
            f"exoctld-{self.cfg.robot.name}",
            channels(self.layout, robot_legs_named(self.cfg)),
            latched={topic("robot_description"): self.robot_description_json},
            attachments={"robot.urdf": ("application/xml", self.urdf.encode())},
            chunk_kib=t.chunk_kib,
            flush_s=t.flush_s,
            rotate_mib=t.rotate_mib,
            rotate_s=t.rotate_s,
            queue_len=t.queue_len,
            path=path,
            metadata={
                "robot": self.cfg.robot.name,
                "config": self.cfg.path,
                "version": __version__,
                "period_us": str(self.cfg.loop.period_us),
                "interface_generation": str(self.generation),
            },
        )
        log.info("recording to %s", mcap.path)
        return mcap

    # -- the pump (main thread) ----------------------------------------------------------------
    def run(self) -> int:
        parent = self.args.parent
        next_parent_check = 0.0
        while not self._stop:
            answers: list[tuple[Pending, dict[str, Any]]] = []
            busy = self.pump.pump(512) + self._pump_messages(256, answers)
            now = time.monotonic()
            if answers:  # the status a client asks for next already shows what it did
                self._publish_status(now)
                for pending, body in answers:
                    pending.on_answer(body)
            self.header[H["interface_heartbeat_ns"]] = time.monotonic_ns()
            if self._bye is not None:
                break
            if now >= next_parent_check:
                next_parent_check = now + 0.2
                if os.getppid() != parent:
                    self.event("error", "the loop process is gone: closing the record")
                    break
            self.gate.expire(now)
            if self._status_dirty or now >= self._next_status:
                self.sessions.tick()
                self._publish_status(now)
            if not busy:
                time.sleep(POLL_S)
        self.finish()
        return 0

    def _pump_messages(self, n: int, answers: list[tuple[Pending, dict[str, Any]]] | None = None) -> int:
        done = 0
        for _ in range(n):
            data = self.out.get()
            if data is None:
                break
            done += 1
            try:
                msg = unpack(data)
            except Exception as exc:
                log.error("dropped a malformed message from the loop: %s", exc)
                continue
            if isinstance(msg, Event):
                self.event(msg.level, msg.message, msg.stamp_ns)
            elif isinstance(msg, Answer):
                p = self.gate.take(msg.request_id)
                if p is not None:
                    if answers is None:
                        p.on_answer(msg.body)
                    else:
                        answers.append((p, msg.body))
            elif isinstance(msg, State):
                self.state = msg.state
                if msg.params is not None:
                    self.params = msg.params
                self._status_dirty = True
            elif isinstance(msg, Hello):
                self.hello = msg.info
                self._status_dirty = True
            elif isinstance(msg, Reload):
                self.reload(msg.by)
            elif isinstance(msg, Bye):
                self._bye = (msg.summary, msg.state)
                self.state = msg.state
            else:
                log.error("dropped a message of unknown type from the loop: %s", type(msg).__name__)
        return done

    def finish(self) -> None:
        """What the loop wrote is all recorded; the record gets its summary."""
        quiet = 0
        while quiet < 50:  # the last rows (a weakly ordered CPU may show them a moment later)
            if self.pump.pump(100_000):
                quiet = 0
                continue
            if self.rows.backlog <= 0:
                break
            writing = self.mcap is not None and self.mcap.room <= 2 and self.mcap.error is None
            quiet += not writing  # a writer still busy with the last rows is not quiet
            time.sleep(0.002)
        self.pump.hand_over(time.monotonic(), force=True)
        self._pump_messages(100_000)
        self._publish_status(time.monotonic(), final=True)
        self.gate.fail_all("exoctld is shutting down")
        self._closing.close()

    # -- events and status -----------------------------------------------------------------------
    def event(self, level: str, message: str, stamp_ns: int | None = None) -> None:
        stamp = stamp_ns or time.time_ns()
        getattr(log, level if level != "fatal" else "critical")("%s", message)
        payload = dumps(log_record(stamp, level, message))
        if self.mcap is not None:
            self.mcap.log(topic("events"), payload, stamp)
        if self.zenoh is not None:
            self.zenoh.publish("events", payload)

    def _publish_status(self, now: float, final: bool = False) -> None:
        self._status_dirty = False
        self._next_status = now + 1.0 / self.cfg.telemetry.status_hz
        st = self.status(final)
        payload = dumps(st)
        self._status_json = payload
        if self.mcap is not None:
            self.mcap.log(topic("status"), payload, st["stamp_ns"])
        if self.zenoh is not None:
            self.zenoh.publish("status", payload)
        if self.ros2 is not None:
            self.ros2.on_status(st, now)

    @property
    def status_json(self) -> bytes:
        return self._status_json

    def loop_summary(self) -> dict[str, Any]:
        return loop_summary(self.counters, self.hist, self.cfg.loop.period_us, self.rows.dropped, self.out.dropped)

    def status(self, final: bool = False) -> dict[str, Any]:
        st = self.state
        row = self.pump.latest_dict or {}
        motors: dict[str, Any] = {}
        n = len(self.layout.joints)

        def at(key: str, j: int, missing: Any = None) -> Any:
            values = row.get(key) or [missing] * n
            return values[j] if j < len(values) else missing

        for j, (joint, m) in enumerate(self.hello.get("motors", {}).items()):
            drv = st.get("drivers", {}).get(joint, {})
            motors[joint] = {
                "id": m["id"],
                "model": m["model"],
                "position_rad": at("q_rad", j),
                "velocity_radps": at("dq_radps", j),
                "torque_nm": at("tau_acted_nm", j),
                "temperature_c": at("temperature_c", j),
                "error": at("driver_error", j, 0),
                "feedback_age_ms": at("feedback_age_ms", j),
                "motor_mode": drv.get("motor_mode"),
                "out_of_motor_mode": drv.get("why") or None,
                "thermal": drv.get("thermal"),
            }
        note = st.get("note", "")
        if st.get("stop_phase") == "hold":
            seen, est = self.pump.last_estimate
            note = (
                f"holding: patient torque {max(abs(x) for x in est):.1f} N·m"
                if time.monotonic() - seen < 0.5
                else "holding: waiting for a valid torque estimate"
            )
        c = self.counters.as_dict()
        z = self.zenoh
        stamp_ns = time.time_ns()
        return {
            "v": 2,
            "stamp_ns": stamp_ns,
            "stamp": foxglove_time(stamp_ns),
            "robot": self.cfg.robot.name,
            "source": z.source_hex if z is not None else None,  # whose telemetry is ours (provenance.py)
            "source_seq": self.pump.published_seq,  # its cycles up to here are out: one at or below is a replay
            "joints": list(self.layout.joints),
            "legs": st.get("legs"),
            "mode": st.get("mode", "idle"),
            "walking": st.get("walking", False),
            "stop_phase": st.get("stop_phase"),
            "note": note,
            "t_s": row.get("t_s", 0.0),
            "fault": st.get("fault"),
            "faults": st.get("faults", []),
            "loop": self.loop_summary(),
            "realtime": self.hello.get("realtime", {}),
            "motors": motors,
            "params": st.get("params", self.params.as_dict()),
            "bus": self.hello.get("bus", ""),
            "bus_stats": {k[4:]: c[k] for k in c if k.startswith("bus_")},
            "telemetry": {
                "published": c["iface_published"],
                "publish_errors": c["iface_publish_errors"],
                "dropped": self.rows.dropped + (self.mcap.dropped if self.mcap else 0),
                "mcap": self.mcap.stats() if self.mcap else None,
                "queries": z.queries if z else 0,
                "busy": z.busy if z else 0,
                "behind_rows": self.rows.backlog,  # cycles the interface has yet to record
                "shed": c["iface_shed"],  # recorded but not published: too late to be live
            },
            "interface": {"pid": os.getpid(), "generation": self.generation, "restarts": c["interface_restarts"]},
            "uptime_s": (time.time_ns() - self.hello.get("started_ns", time.time_ns())) * 1e-9,
            "final": final,
            "session": self.sessions.status(),
        }

    # -- requests ------------------------------------------------------------------------------------
    def admit(self, client: str) -> bool:
        return self.gate.admit(client)

    def forward(self, kind: str, payload: Any, by: str, on_answer: Callable[[dict[str, Any]], None]) -> str | None:
        return self.gate.forward(kind, payload, by, on_answer)

    def on_started(self, answer: dict[str, Any], patient: str | None, who: str) -> None:
        self.sessions.on_started(answer, patient, who)

    def submit_set(self, changes: Any, by: str, reply: Callable[[dict[str, Any]], None]) -> str | None:
        return self.setter.submit(changes, by, reply)

    def reload(self, by: str) -> None:
        self.setter.reload(by)

    def record_params(self, record: dict[str, Any]) -> None:
        """An applied set: into the record and onto the events feed."""
        payload = dumps(record)
        if self.mcap is not None:
            self.mcap.log(topic("params_changed"), payload, record["stamp_ns"])
        if self.zenoh is not None:
            self.zenoh.publish("params_changed", payload)

    def reload_roles(self) -> None:
        if self.zenoh is not None and (self.cfg.remote.enabled or self.cfg.fleet.router):
            self.event(*self.zenoh.reload_roles())


def keep_off_loop_cpus(share: bool = False) -> None:
    """Normal scheduling (SCHED_RESET_ON_FORK gave it already), on every CPU but the
    ones the loop was pinned to (this process inherited that pinning), if any remain;
    with `share`, on every CPU."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        every = set(range(os.cpu_count() or 1))
        loop_cpus = os.sched_getaffinity(0)
        others = every - loop_cpus if loop_cpus != every and not share else every
        os.sched_setaffinity(0, others or every)
    except (OSError, AttributeError):
        pass


def take_precedence(nice: int) -> None:
    """This process's nice value (the CFS weight of nice -10 is ~9x that of nice 0): measured
    on a loaded host, the interface shared its CPU with the emulator and the clients, and
    status and sets went unanswered for seconds."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        log.warning("interface: nice %d refused (%s): it shares the CPU equally with ordinary programs", nice, exc)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="exoctld-interface", description="exoctld's interface process (started by exoctld)"
    )
    ap.add_argument("--fd", type=int, required=True, help="the loop's shared memory")
    ap.add_argument("--parent", type=int, required=True, help="the loop process's pid")
    ap.add_argument("--generation", type=int, default=1)
    ap.add_argument("--config", action="append", required=True)
    ap.add_argument("--mcap")
    ap.add_argument("--log-dir")
    ap.add_argument("--no-mcap", action="store_true")
    ap.add_argument("--patient", type=patient_arg, help="the autostarted walk's patient (pseudonymous ID)")
    ap.add_argument("--no-zenoh", action="store_true")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="exoctld: %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the loop process decides when the session ends
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    keep_off_loop_cpus()
    try:
        cfg = load_config([Path(p) for p in args.config])
        region = Region.attach(args.fd)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"exoctld-interface: {exc}", file=sys.stderr)
        return 2
    if cfg.interface.share_loop_cpu:
        keep_off_loop_cpus(share=True)
    take_precedence(cfg.interface.nice)
    region.header[H["interface_pid"]] = os.getpid()
    os.umask(0o077)  # the record is the patient's: owner only, whatever the caller's umask
    try:
        iface = Interface(args, cfg, region)
    except (CommandChannelError, IdentityError) as exc:
        print(f"exoctld-interface: {exc}", file=sys.stderr)
        return EXIT_USAGE  # the loop process does not start without its command channel
    signal.signal(signal.SIGHUP, lambda *_: iface.reload("SIGHUP"))
    return iface.run()


if __name__ == "__main__":
    sys.exit(main())
