"""`exoctld`: the fixed-rate control daemon.

    exoctld --config config/exo.toml [--autostart] [--duration S] [--log-dir DIR] [--mcap FILE]

Foreground process, systemd Type=notify: READY=1 once every motor answered, WATCHDOG=1
from the loop (while it is healthy), STATUS= lines, STOPPING=1. SIGTERM / SIGINT: a
safe stop (blend to standing if walking, ramp the torque to zero, zero-torque frame,
exit motor mode, close the MCAP, exit 0). SIGHUP: reload the live parameters.

Exit codes: 0 clean stop; 1 runtime failure (no motors, bus lost); 2 bad config or bus.
"""
from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from . import __version__
from .bus import BusError, open_bus, resolve
from .config import ExoConfig, default_config_path, load_config
from .loop import FixedRateLoop, apply_realtime
from .mcaplog import McapLogger
from .motors import HandshakeError, MotorClient
from .params import LiveParams, ParamError, apply_changes
from .pipeline import ControlPipeline
from .records import MODE_CODE
from .safety import SafetySupervisor, Verdict
from .schema import ConfigError, to_table
from .sdnotify import Notifier, watchdog_interval_s
from .telemetry import CHANNELS, Publisher, Telemetry

log = logging.getLogger("exoctld")
COMMANDS = ("start", "stop", "estop", "reset")


@dataclass
class Request:
    """Something to do between cycles; `done` is set once `result` holds the answer."""

    kind: str                      # start | stop | estop | reset | set | reload | shutdown
    payload: Any = None
    by: str = "local"
    result: dict[str, Any] = field(default_factory=dict)
    done: threading.Event = field(default_factory=threading.Event)
    on_done: Callable[[dict[str, Any]], None] | None = None  # called on the loop's thread: must not block

    def answer(self, ok: bool, **info: Any) -> None:
        self.result = {"ok": ok, **info}
        self.done.set()
        if self.on_done is not None:
            self.on_done(self.result)


class Daemon:
    MAX_CATCH_UP = 3  # periods the control time may advance in one cycle
    STALE_PERIODS = 2.5  # a reply older than this (and none this cycle): stale

    def __init__(self, cfg: ExoConfig, autostart: bool = False, duration_s: float | None = None,
                 log_dir: str | None = None, mcap_path: str | None = None,
                 publisher_factory: Callable[["Daemon"], Publisher | None] | None = None,
                 stats_path: str | None = None) -> None:
        self.cfg = cfg
        self.stats_path = stats_path
        self.autostart = autostart
        self.duration_s = duration_s
        self.period_s = cfg.loop.period_us * 1e-6
        self.log_dir = log_dir or cfg.telemetry.log_dir
        self.mcap_path = mcap_path
        self.publisher_factory = publisher_factory
        self.requests: queue.SimpleQueue[Request] = queue.SimpleQueue()
        self.pipeline = ControlPipeline(cfg, self.period_s)
        self.safety = SafetySupervisor(cfg.safety, self.period_s)
        self.params = LiveParams.from_config(cfg, mode=cfg.gait.start_mode)
        self.pipeline.set_walk_mode(self.params.mode)
        self.mode = "idle"
        self.fault: Verdict | None = None
        self.faults: list[dict[str, Any]] = []
        self.loop = FixedRateLoop(cfg.loop.period_us, cfg.loop.spin_us)
        self.notifier = Notifier()
        self.watchdog_s = watchdog_interval_s()
        # (two cycles ago, last cycle): what was sent, as the drivers decode it
        self._sent_history: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
        self.shutdown_requested = False
        self._stop_phase: str | None = None  # None | "blend" | "ramp"
        self._ramp_t0 = 0.0
        self._ramp_then: str = "idle"  # idle | exit
        self._stop_deadline = math.inf
        self._next_watchdog = 0.0
        self._next_status = 0.0
        self._t_s = 0.0
        self._t_ctrl = 0.0
        self._t_loop_prev: float | None = None
        self._last_result = None
        self.stale_cycles = 0
        self._t_wall0 = time.monotonic()
        self.telemetry: Telemetry | None = None
        self.motors: MotorClient | None = None
        self.link = None
        self.exit_code = 0
        self._q = (0.0, 0.0)
        self._dq = (0.0, 0.0)
        self._last_status: dict[str, Any] = {}
        self.status_listeners: list[Callable[[dict[str, Any]], None]] = []
        self.closers: list[Callable[[], None]] = []  # closed after the telemetry

    # -- life cycle -------------------------------------------------------------------------
    def setup(self) -> None:
        """Bus, handshake, telemetry; raises BusError / HandshakeError / OSError."""
        settings = resolve(self.cfg.bus)
        log.info("exoctld %s: bus %s (%s)", __version__, settings.describe(), settings.reason)
        self.link = open_bus(settings, tag="exoctld")
        self.motors = MotorClient(self.link, self.cfg.motors, self.cfg.motor_limits)
        self.notifier.notify(f"STATUS=handshake with {self.motors.describe()}")
        self.motors.handshake(self.cfg.safety.start_timeout_s)
        log.info("motors answered: %s", self.motors.describe())
        mcap = None
        t = self.cfg.telemetry
        if t.mcap:
            mcap = McapLogger(self.log_dir, f"exoctld-{self.cfg.robot.name}", CHANNELS, chunk_kib=t.chunk_kib,
                              flush_s=t.flush_s, rotate_mib=t.rotate_mib, rotate_s=t.rotate_s,
                              queue_len=t.queue_len, path=self.mcap_path,
                              metadata={"robot": self.cfg.robot.name, "config": self.cfg.path,
                                        "version": __version__, "period_us": str(self.cfg.loop.period_us),
                                        "bus": settings.describe()})
            log.info("recording to %s", mcap.path)
        try:
            publisher = self.publisher_factory(self) if self.publisher_factory else None
        except Exception as exc:  # no Zenoh: the loop still runs and records
            log.error("zenoh: %s; going on without it (MCAP only)", exc)
            publisher = None
        self.telemetry = Telemetry(mcap, publisher, t.decimation, t.queue_len)
        self.event("info", f"exoctld {__version__} up: {self.motors.describe()} on {settings.describe()}")
        for w in apply_realtime(self.cfg.loop.sched_fifo, self.cfg.loop.priority, self.cfg.loop.cpu_affinity,
                                self.cfg.loop.mlockall):
            log.warning("%s", w)
            self.event("warning", w)

    def run(self) -> int:
        try:
            self.setup()
        except HandshakeError as exc:
            log.error("%s", exc)
            self.notifier.notify(f"STATUS=no motors: {exc}")
            self._close_bus()
            return 1
        gc.collect()
        gc.freeze()  # what setup made is never scanned again by the collector
        # Fresh feedback for the first cycle (setup took a while): zero torque, replies.
        self.motors.clear_fresh()
        self.motors.send_torques((0.0, 0.0))
        self.motors.wait_replies(self.cfg.safety.feedback_timeout_ms * 1e-3)
        self.notifier.notify("READY=1", f"STATUS=idle, {self.motors.describe()}")
        if self.autostart:
            self.requests.put(Request("start", by="--autostart"))
        self.loop.run(self._cycle)
        self._shutdown()
        return self.exit_code

    def _shutdown(self) -> None:
        self.notifier.notify("STOPPING=1", "STATUS=stopping: releasing the motors")
        if self.motors is not None:
            self.motors.release()
        summary = self.loop.summary()
        self.event("info", f"stopped after {summary['cycles']} cycles; overruns {summary['overruns']}")
        if self.telemetry is not None:
            self.telemetry.status(self.status())  # the final word, for reports
            self.telemetry.close()
        for close in self.closers:
            try:
                close()
            except Exception as exc:
                log.warning("closing: %s", exc)
        self._close_bus()
        lat, work = summary["lateness_us"], summary["work_us"]
        if self.stats_path:
            stats = {**summary, "stale_cycles": self.stale_cycles, "exit_code": self.exit_code,
                     "telemetry": self.telemetry.stats() if self.telemetry else None}
            Path(self.stats_path).write_text(json.dumps(stats, indent=2) + "\n")
        log.info("loop: %d cycles, %d overruns, %d skipped; lateness p50 %.0f / p99 %.0f / max %.0f µs; "
                 "work p50 %.0f / p99 %.0f / max %.0f µs", summary["cycles"], summary["overruns"],
                 summary["skipped"], lat["p50"], lat["p99"], lat["max"], work["p50"], work["p99"], work["max"])
        self.notifier.close()

    def _close_bus(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None

    # -- events and requests --------------------------------------------------------------------
    def event(self, level: str, message: str) -> None:
        getattr(log, level if level != "fatal" else "critical")("%s", message)
        if self.telemetry is not None:
            self.telemetry.event(level, message)

    def submit(self, req: Request) -> Request:
        self.requests.put(req)
        return req

    def _set_mode(self, mode: str, why: str) -> None:
        if mode != self.mode:
            self.event("warning" if mode in ("fault", "estop") else "info",
                       f"mode {self.mode} → {mode}: {why}")
            self.mode = mode

    def _enter_fault(self, verdict: Verdict, kind: str = "fault") -> None:
        self.fault = verdict
        self.faults.append({"t_s": round(self._t_s, 6), "cause": verdict.cause, "kind": verdict.kind})
        self.pipeline.hold(self._q)
        # torque is off now; a shutdown under way only has its ramp left to finish
        self._stop_phase = "ramp" if self._ramp_then == "exit" else None
        self._ramp_t0 = self._t_s
        self._set_mode(kind, verdict.cause)
        self.notifier.notify(f"STATUS={kind}: {verdict.cause}")

    def _handle(self, req: Request, t_s: float) -> None:
        k = req.kind
        if k == "start":
            if self.mode in ("fault", "estop"):
                return req.answer(False, error=f"in {self.mode} ({self.fault.cause if self.fault else ''}): reset first")
            if self.mode != "idle":
                return req.answer(False, error=f"already {self.mode}")
            mode = req.payload or self.params.mode
            self.pipeline.start(t_s, self._q, mode)
            self._set_mode(mode, f"start requested by {req.by}")
            return req.answer(True, mode=self.mode)
        if k == "stop":
            if self.mode in ("passive", "active"):
                self._begin_stop(t_s, then="idle")
                self._set_mode("stopping", f"stop requested by {req.by}")
            return req.answer(True, mode=self.mode)
        if k == "estop":
            self._enter_fault(Verdict(f"e-stop by {req.by}", "estop"), kind="estop")
            return req.answer(True, mode=self.mode)
        if k == "reset":
            if self.mode not in ("fault", "estop"):
                return req.answer(True, mode=self.mode, note="nothing to reset")
            now = time.monotonic_ns()
            still = self.safety.check_feedback(self.motors.silence_ms(now), self._errors()) if self.motors else None
            if still is not None:
                return req.answer(False, error=f"cannot reset: {still.cause}")
            self.safety.reset()
            self.pipeline.hold(self._q)
            self.pipeline.reset_observer()
            self.fault = None
            self._set_mode("idle", f"reset by {req.by}")
            return req.answer(True, mode=self.mode)
        if k == "set":
            try:
                new = apply_changes(self.params, req.payload, self.cfg.safety)
            except ParamError as exc:
                return req.answer(False, error=str(exc))
            changed = self._apply_params(new, t_s)
            self.event("info", f"parameters set by {req.by}: {changed}")
            if self.telemetry is not None:
                self.telemetry.params({"v": 1, "stamp_ns": time.time_ns(), "by": req.by, "changed": changed,
                                       "params": self.params.as_dict()})
            return req.answer(True, params=self.params.as_dict(), changed=changed)
        if k == "reload":
            return self._reload(req, t_s)
        if k == "shutdown":
            self.shutdown_requested = True
            return req.answer(True)
        req.answer(False, error=f"unknown request {k!r}")

    def _apply_params(self, new: LiveParams, t_s: float) -> dict[str, Any]:
        """Switch to `new` through the smooth paths (quintic gait changes, state kept)."""
        old = self.params
        changed = {k: v for k, v in new.as_dict().items() if old.get(k) != v}
        p = self.pipeline
        if new.admittance != old.admittance:
            p.admittance.set_params(new.admittance)
        if new.asmc != old.asmc and hasattr(p.controller, "k_hat_nm"):
            p.controller.set_params(new.asmc)
        if new.gait.speed != old.gait.speed:
            p.gait.set_speed(t_s, new.gait.speed)
        if new.gait.amplitude != old.gait.amplitude:
            p.gait.set_amplitude(t_s, new.gait.amplitude)
        if new.safety != old.safety:
            self.safety.set_config(new.safety)
        if new.mode != old.mode:
            p.set_walk_mode(new.mode)
            if self.mode in ("passive", "active"):
                self._set_mode(new.mode, "mode parameter changed")
        self.params = new
        return changed

    def _reload(self, req: Request, t_s: float) -> None:
        try:
            fresh = load_config(list(self.cfg.paths) or self.cfg.path)
        except ConfigError as exc:
            self.event("error", f"reload refused, parameters unchanged: {exc}")
            return req.answer(False, error=str(exc))
        needs_restart = [name for name in ("bus", "motors", "loop", "model", "observer", "controller", "robot",
                                           "motor_limits", "sheso", "eso", "smc", "telemetry")
                         if getattr(fresh, name) != getattr(self.cfg, name)]
        if needs_restart:
            self.event("warning", f"reload: {', '.join(needs_restart)} changed; those need a restart")
        live = LiveParams.from_config(fresh, mode=self.params.mode)
        self.cfg = replace(self.cfg, admittance=fresh.admittance, asmc=fresh.asmc, gait=fresh.gait,
                           safety=fresh.safety)
        changed = self._apply_params(live, t_s)
        self.event("info", f"parameters reloaded from {self.cfg.path} (SIGHUP): {changed or 'no change'}")
        if self.telemetry is not None:
            self.telemetry.params({"v": 1, "stamp_ns": time.time_ns(), "by": req.by, "changed": changed,
                                   "params": self.params.as_dict()})
        req.answer(True, changed=changed, restart_needed=needs_restart)

    def _begin_stop(self, t_s: float, then: str) -> None:
        """Blend to standing if walking (bounded), then ramp the torque to zero.

        t_s is control time (the blend's); the bound and the ramp run on loop time,
        which never stops (control time does, on stale feedback)."""
        self._ramp_then = then
        now = self._t_s
        if self.pipeline.walking and self.mode in ("passive", "active", "stopping"):
            self.pipeline.stop(t_s)
            self._stop_phase = "blend"
            self._stop_deadline = now + self.cfg.gait.stop_s + 2.0
        else:
            self._stop_phase = "ramp"
            self._ramp_t0 = now

    def _errors(self) -> list[int]:
        return [ch.feedback.error for ch in self.motors.ordered] if self.motors else [0, 0]

    # -- the cycle ----------------------------------------------------------------------------------
    def _cycle(self, k: int, t_loop_s: float) -> bool:
        motors = self.motors
        motors.drain()
        now_ns = time.monotonic_ns()
        ages = motors.feedback_age_ms(now_ns)
        fb = [ch.feedback for ch in motors.ordered]
        # Stale feedback (no reply for a few cycles: lost frames, a busy host): the
        # models wait and the drivers keep the last command, until replies come back
        # or the feedback timeout faults.
        stale = any(not f.fresh and age > self.STALE_PERIODS * self.period_s * 1e3 for f, age in zip(fb, ages))
        # Control time: advances with the cycles run (at most MAX_CATCH_UP periods at a
        # time, not at all on stale feedback), so that after a pause the gait goes on
        # from where it was instead of jumping ahead of the leg.
        if self._t_loop_prev is None or stale:
            t_s = self._t_ctrl
        else:
            t_s = self._t_ctrl + min(t_loop_s - self._t_loop_prev, self.MAX_CATCH_UP * self.period_s)
        self._t_ctrl = t_s
        self._t_loop_prev = t_loop_s
        self._t_s = t_loop_s
        # A reply missing this cycle (a dropped or late frame): the controller uses the
        # last one as it is, and the observer skips the cycle. (Extrapolating it by its
        # velocity fed the observer position jumps that rang its 250 rad/s mode.)
        q = (fb[0].position_rad, fb[1].position_rad)
        dq = (fb[0].velocity_radps, fb[1].velocity_radps)
        measured = fb[0].fresh and fb[1].fresh
        motors.clear_fresh()
        self._q, self._dq = q, dq

        for _ in range(8):
            try:
                req = self.requests.get_nowait()
            except queue.Empty:
                break
            try:
                self._handle(req, t_s)
            except Exception as exc:  # a bad request must not take the loop down
                log.exception("request %s failed", req.kind)
                req.answer(False, error=f"{type(exc).__name__}: {exc}")

        if self.shutdown_requested and self._ramp_then != "exit":
            self._begin_stop(t_s, then="exit")
            if self.mode in ("passive", "active"):
                self._set_mode("stopping", "shutdown (SIGTERM)")
        if self.duration_s is not None and t_loop_s >= self.duration_s and self._ramp_then != "exit":
            self._begin_stop(t_s, then="exit")
            if self.mode in ("passive", "active"):
                self._set_mode("stopping", f"--duration {self.duration_s:g} s reached")

        mode = self.mode
        verdict = None
        if mode not in ("fault", "estop"):
            verdict = (self.safety.check_feedback(motors.silence_ms(now_ns), [f.error for f in fb])
                       or self.safety.check_state(q, dq))
            if self.loop.stats.consecutive_overruns >= self.cfg.loop.max_consecutive_overruns:
                verdict = verdict or Verdict(f"loop overrun: {self.loop.stats.consecutive_overruns} cycles in a row",
                                             "loop")
        if self.cfg.observer.torque_source == "reported":
            acted = (fb[0].torque_nm, fb[1].torque_nm)
        else:
            acted = self._sent_history[0]
        if stale:
            self.pipeline.coast()
            res = self._last_result or self.pipeline.step(t_s, q, dq, acted, measured)
            self.stale_cycles += 1
        else:
            res = self.pipeline.step(t_s, q, dq, acted, measured)
            self._last_result = res
            if verdict is None and mode in ("passive", "active", "stopping") and self.pipeline.walking:
                verdict = self.safety.check_tracking((res.q_r[0], res.q_r[1]), q)
        tau, sat = self.safety.saturate(res.tau_nm)
        if mode not in ("fault", "estop"):
            verdict = verdict or sat
        if verdict is not None:
            self._enter_fault(verdict)
            mode = self.mode

        finished = False
        if self._stop_phase == "blend" and mode not in ("fault", "estop"):
            if self.pipeline.stop_settled(t_s) or t_loop_s >= self._stop_deadline:
                self._stop_phase = "ramp"
                self._ramp_t0 = t_loop_s
        scale = 1.0
        if self._stop_phase == "ramp":
            ramp = self.cfg.safety.ramp_down_s
            scale = max(0.0, 1.0 - (t_loop_s - self._ramp_t0) / ramp) if ramp > 0 else 0.0
            if scale == 0.0:
                self._stop_phase = None
                if self._ramp_then == "exit":
                    finished = True
                elif mode == "stopping":
                    self.pipeline.hold(q)
                    self._set_mode("idle", "stopped: standing, torque off")
                    mode = self.mode

        damping = None
        if mode in ("fault", "estop"):
            tau = (0.0, 0.0)
            if self.cfg.safety.fault_action == "damping":
                damping = self.cfg.safety.damping_nms_per_rad
        elif mode == "idle" or not self.pipeline.walking:
            tau = (0.0, 0.0)
        else:
            tau = (tau[0] * scale, tau[1] * scale)
        sent = motors.send_torques(tau, damping)
        self._sent_history = (self._sent_history[1], sent)

        tel = self.telemetry
        if tel is not None:
            qd, qr = res.q_d, res.q_r
            tel.cycle((self.loop.stats.cycles, t_loop_s, time.time_ns(), MODE_CODE[mode], qd[0], qd[1], qd[2], qd[3], qr[0], qr[1], qr[2], qr[3],
                       q[0], q[1], dq[0], dq[1], res.tau_nm[0], res.tau_nm[1], sent[0], sent[1],
                       res.tau_ext_nm[0], res.tau_ext_nm[1], res.k_hat_nm[0], res.k_hat_nm[1], res.s2[0], res.s2[1],
                       ages[0], ages[1], self.loop.last_lateness_us, self.loop.last_work_us,
                       acted[0], acted[1], stale, t_s))
        self._housekeeping(t_loop_s)
        return not finished

    def _housekeeping(self, t_s: float) -> None:
        if self.watchdog_s is not None and t_s >= self._next_watchdog:
            if self.loop.stats.consecutive_overruns < self.cfg.loop.max_consecutive_overruns:
                self.notifier.notify("WATCHDOG=1")
            self._next_watchdog = t_s + self.watchdog_s
        if t_s >= self._next_status:
            self._next_status = t_s + 1.0 / self.cfg.telemetry.status_hz
            if self.telemetry is not None:
                self.telemetry.status(self._status_for_listeners)  # built off the loop's thread
            if self.notifier.enabled:
                fault = f" ({self.fault.cause})" if self.fault else ""
                self.notifier.notify(f"STATUS={self.mode}{fault}; cycles {self.loop.stats.cycles}, "
                                     f"overruns {self.loop.stats.overruns}")

    def _status_for_listeners(self) -> dict[str, Any]:
        status = self.status()
        self._last_status = status
        for listener in self.status_listeners:
            listener(status)
        return status

    def status(self) -> dict[str, Any]:
        motors = {}
        if self.motors is not None:
            now = time.monotonic_ns()
            ages = self.motors.feedback_age_ms(now)
            for ch, age in zip(self.motors.ordered, ages):
                fb = ch.feedback
                motors[ch.cfg.joint] = {"id": ch.cfg.id, "model": ch.cfg.model, "position_rad": fb.position_rad,
                                        "velocity_radps": fb.velocity_radps, "torque_nm": fb.torque_nm,
                                        "temperature_c": fb.temperature_c, "error": fb.error,
                                        "feedback_age_ms": age if math.isfinite(age) else None,
                                        "replies": fb.replies}
        return {"v": 1, "stamp_ns": time.time_ns(), "robot": self.cfg.robot.name, "mode": self.mode,
                "walking": self.pipeline.walking, "t_s": self._t_s,
                "fault": {"cause": self.fault.cause, "kind": self.fault.kind} if self.fault else None,
                "faults": self.faults[-20:], "loop": self.loop.summary(), "motors": motors,
                "params": self.params.as_dict(), "bus": self.link.describe() if self.link else "",
                "bus_stats": self.link.stats() if self.link else {},
                "telemetry": self.telemetry.stats() if self.telemetry else None,
                "uptime_s": time.monotonic() - self._t_wall0}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="exoctld", description="exoctl control daemon (1 kHz, CAN, SHESO + ASMC).")
    ap.add_argument("--config", action="append",
                    help="config file (default: $EXOCTL_CONFIG or config/exo.toml); repeat to layer "
                         "overrides on top (e.g. --config config/exo.toml --config config/site.toml)")
    ap.add_argument("--autostart", action="store_true", help="start walking once the motors answer")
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
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="exoctld: %(levelname)s %(message)s", stream=sys.stderr)
    paths = [Path(p) for p in args.config] if args.config else [default_config_path()]
    try:
        cfg = load_config(paths)
    except ConfigError as exc:
        print(f"exoctld: {exc}", file=sys.stderr)
        return 2
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print("exoctld: --duration must be a positive number of seconds", file=sys.stderr)
        return 2
    if args.no_mcap:
        cfg = replace(cfg, telemetry=replace(cfg.telemetry, mcap=False))
    # A background thread holding the GIL must not delay the loop's wake-up by the
    # default 5 ms switch interval.
    sys.setswitchinterval(2e-4)
    gc.set_threshold(50_000, 50, 100)  # rare collections: the loop allocates no cycles
    factory = None
    if cfg.telemetry.zenoh and not args.no_zenoh:
        from .zenoh_link import daemon_publisher_factory

        factory = daemon_publisher_factory
    daemon = Daemon(cfg, autostart=args.autostart, duration_s=args.duration, log_dir=args.log_dir,
                    mcap_path=args.mcap, publisher_factory=factory, stats_path=args.stats)

    def on_term(signum: int, frame: Any) -> None:
        daemon.requests.put(Request("shutdown", by=signal.Signals(signum).name))

    def on_hup(signum: int, frame: Any) -> None:
        daemon.requests.put(Request("reload", by="SIGHUP"))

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
