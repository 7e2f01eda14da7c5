"""One control cycle, as data in and data out: read → update → write → record.

`ControlCore` is the cycle without I/O: it takes the drivers' latest replies and the
requests of the cycle, and says what to send and what to record. It holds the
pipeline (gait, observer, admittance, controller), the safety checks, the watch of
its drivers (engine/drivers.py: motor mode, limp, jumps, temperature, the firmware's
ranges) and the mode machine, and reads the verdicts of both. The daemon's
loop process and the in-process tests (firmware_sim/inproc.py: the emulator on a
virtual clock) run it through the same `read_from` / `update` / `write_to`, by way of
engine/robot.py (one core per leg).

A driver that drops out of motor mode while nothing is commanded cannot be told from
one that did not (MIT mode has no mode bit).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from exoctl.config.params import LiveParams
from exoctl.config.settings import ExoConfig
from exoctl.core.control import Asmc
from exoctl.core.modes import (
    TORQUE_MODES,
    WALK_MODES,
    Action,
    Decision,
    Drive,
    Facts,
    Mode,
    ModeMachine,
    Request,
    RequestKind,
    StopRules,
    Verdict,
)
from exoctl.core.vocabulary import JOINTS, Pair
from exoctl.engine.drivers import BUS_OFF, DriverWatch
from exoctl.engine.pipeline import StepResult, make_pipeline
from exoctl.engine.safety import SafetySupervisor
from exoctl.wire.motors import JointFeedback, Measurement

IN_MOTOR_MODE, OUT_OF_MOTOR_MODE = 1, 0
STALE_PERIODS = 2.5  # a reply older than this (and none this cycle): stale
MAX_CATCH_UP = 3  # periods the control time may advance in one cycle
ENCODER_MARGIN_RAD = 0.05
GAIN_DECAY = 0.99  # per cycle: the interval's peak hold decays back to the period in ~0.1 s at 1 kHz


class MotorPort(Protocol):
    """The drivers as the cycle sees them (motors.MotorClient on a bus, or a simulation)."""

    @property
    def ordered(self) -> Sequence[Any]: ...  # per joint: .feedback (JointFeedback), .cfg (MotorConfig), .limits

    def drain(self) -> int: ...
    def take_measurements(self) -> list[Measurement]: ...

    seq: int  # the rounds of frames sent so far

    def feedback_age_ms(self, now_ns: int) -> list[float]: ...
    def silence_ms(self, now_ns: int) -> list[float]: ...

    @property
    def bus_off(self) -> bool: ...
    def clear_fresh(self) -> None: ...
    def send_commands(self, tau_nm: Pair, kd_nms: Pair, live: tuple[bool, bool]) -> Pair: ...
    def enter_motor_mode(self) -> None: ...


def stop_rules(cfg: ExoConfig) -> StopRules:
    s, st = cfg.safety, cfg.stop
    drive = {"damping": Drive.DAMP, "zero": Drive.ZERO}
    return StopRules(
        blend_bound_s=cfg.gait.stop_s + 2.0,
        release_below_nm=st.release_below_nm,
        release_after_s=st.release_after_s,
        hold_max_s=st.hold_max_s or math.inf,
        shutdown_hold_s=st.shutdown_hold_s,
        ramp_down_s=s.ramp_down_s,
        idle_drive=drive[s.idle_action],
        fault_drive=drive[s.fault_action],
        estop_drive=drive[s.estop_action],
    )


@dataclass(slots=True)
class Reading:
    """One cycle's input: the clock, what the port has read of the drivers (their latest
    replies, their silence and ages, every round both answered since the last cycle,
    oldest first) and the requests of the cycle."""

    t_s: float
    now_ns: int
    feedback: Sequence[JointFeedback]
    silence_ms: Sequence[float]
    ages_ms: Sequence[float]
    measurements: Sequence[Measurement] = ()
    requests: Sequence[Request] = ()
    overrun_streak: int = 0
    bus_off: bool = False  # the bus's controller is off the bus (its error frame said so)


@dataclass
class Output:
    """What a cycle sends and what it records (one instance, refilled every cycle)."""

    enter: bool = False  # send enter-motor-mode frames instead of commands
    tau_nm: Pair = (0.0, 0.0)  # t_ff per joint
    kd_nms: Pair = (0.0, 0.0)  # the drivers' damping per joint
    live: tuple[bool, bool] = (True, True)  # False: a zero frame to this joint's driver (out of motor mode)
    mode: Mode = Mode.IDLE
    result: StepResult | None = None
    q: Pair = (0.0, 0.0)
    dq: Pair = (0.0, 0.0)
    acted_nm: Pair = (0.0, 0.0)
    ages_ms: Pair = (0.0, 0.0)
    silence_ms: Pair = (0.0, 0.0)
    stale: bool = False
    t_ctrl_s: float = 0.0
    estimate_valid: bool = False
    acting: tuple[bool, bool] = (False, False)
    motor_mode: tuple[int, int] = (IN_MOTOR_MODE, IN_MOTOR_MODE)
    decision: Decision = field(default_factory=Decision)
    params_changed: bool = False
    models_ns: int = 0
    safety_ns: int = 0


class _Cycle:
    """What one cycle's phases hand each other (one instance, reused: no allocation per cycle)."""

    __slots__ = (
        "r",
        "t_s",
        "now_ns",
        "q",
        "dq",
        "reported",
        "measured",
        "stale",
        "stale_ms",
        "t_ctrl",
        "gain_scale",
        "torque_on",
        "acting",
        "valid",
        "acted",
    )

    def __init__(self, stale_ms: float) -> None:
        self.r = Reading(0.0, 0, (), (), ())  # the cycle's own, from its first _read on
        self.t_s = self.t_ctrl = self.gain_scale = 0.0
        self.now_ns = 0
        self.q = self.dq = self.reported = self.acted = (0.0, 0.0)
        self.measured = self.stale = self.torque_on = self.valid = False
        self.acting = (False, False)
        self.stale_ms = stale_ms


class ControlCore:
    """One cycle of the daemon, free of I/O: feedback in; pipeline, safety, modes; commands and the row out."""

    def __init__(
        self,
        cfg: ExoConfig,
        period_s: float,
        clock_ns: Any = time.perf_counter_ns,
        joint_names: Sequence[str] = JOINTS,
    ) -> None:
        """cfg: a one-leg config (a leg's view of a robot's, ExoConfig.leg_config); joint_names:
        its joints in messages and the status (hip, knee or left_hip, left_knee)."""
        self.cfg = cfg
        self.names = tuple(joint_names)
        self.period_s = period_s
        self.clock_ns = clock_ns
        self.pipeline = make_pipeline(cfg, period_s)
        self.safety = SafetySupervisor(cfg.safety, period_s, self.names)
        self.params = LiveParams.from_config(cfg, mode=cfg.gait.start_mode)
        self.pipeline.set_walk_mode(self.params.mode)
        self.machine = ModeMachine(stop_rules(cfg))
        self.motor_ids = tuple(cfg.motor(j).id for j in JOINTS)
        self.drivers = DriverWatch(cfg, self.names, self.motor_ids)
        self.own_request: Request | None = None  # the core's own stop (a motor at its temperature limit)
        self._thermal_stop_asked = False
        self.stale_cycles = 0
        self.out = Output()
        self._sent = ((0.0, 0.0), (0.0, 0.0))  # (two cycles ago, last cycle) as the drivers decode them
        self._sent_by_round: dict[int, Pair] = {}  # the same by round of frames (torque_source "sent")
        self._t_ctrl = 0.0
        self._t_loop_prev: float | None = None
        self._last_result: StepResult | None = None
        self._last_tau: Pair = (0.0, 0.0)
        self._last_kd: Pair = (0.0, 0.0)
        self._torque_on_since_s: float | None = None
        self._facts = Facts(t_s=0.0)
        self._saturated_prev = (False, False)
        self._walk_mode = Mode(self.params.mode)
        self._prev_wake_ns: int | None = None
        self._interval_peak_s = period_s
        self.gain_scale = 1.0
        self._c = _Cycle(STALE_PERIODS * period_s * 1e3)
        # Set by the robot (engine/robot.py) when there are other legs: a fault of theirs
        # taken as this leg's, and their estimate (|τ̂| per joint, valid) for a stop's hold.
        self.coupled: Verdict | None = None
        self.partner_estimate: tuple[Pair, bool] | None = None

    @property
    def sent_nm(self) -> tuple[float, float]:
        """The torque of the last cycle's frames, as the drivers decode them (N·m)."""
        return self._sent[1]

    def start_blocker(self, fb: Sequence[JointFeedback]) -> str | None:
        """What of this leg alone would refuse a start from idle now (the robot asks every leg first)."""
        if self.drivers.out_of_motor_mode:
            return self.drivers.out_of_motor_mode
        blocker = self._start_blocker(
            (fb[0].position_rad, fb[1].position_rad), (fb[0].velocity_radps, fb[1].velocity_radps)
        )
        return f"cannot start: {blocker}" if blocker else None

    def _start_blocker(self, q: Pair, dq: Pair) -> str | None:
        """The pose, the motion and the motors' temperatures a walk may start from."""
        return self.safety.start_blocker(q, dq) or self.drivers.thermal.start_blocker()

    # -- start-up ----------------------------------------------------------------------------
    def handshake_done(self) -> None:
        """Every driver answered the enter-motor-mode frames of the start-up handshake."""
        self.drivers.handshake_done()

    # -- the cycle -----------------------------------------------------------------------------
    def update(self, r: Reading) -> Output:
        """One cycle on its reading: read → requests → limits → estimate validity → models →
        safety → mode → command; what to send and what to record."""
        t_begin = self.clock_ns()
        c = self._read(r)
        d = self.machine.begin()
        jump = self.drivers.track(r.feedback, r.silence_ms, d)
        self._requests(c, d)
        self._temperatures(c, d)
        verdict = self._limits(c, jump, d)
        self._validity(c)
        t_b = self.clock_ns()
        res = self._models(c)
        t_c = self.clock_ns()
        tau, verdict = self._safety_on(c, res, verdict)
        self._mode(c, res, verdict, d)
        self._command(c, tau, d)
        out = self._row(c, res, d)
        out.models_ns = t_c - t_b
        out.safety_ns = self.clock_ns() - t_begin - out.models_ns  # checks, drivers' states, modes
        return out

    # -- the cycle's phases, in their order ------------------------------------------------------
    def _read(self, r: Reading) -> _Cycle:
        """The measured state, whether it is stale, and the control time it is for."""
        c = self._c
        c.r = r
        t_s, now_ns, ages_ms = r.t_s, r.now_ns, r.ages_ms
        f0, f1 = r.feedback[0], r.feedback[1]
        c.t_s, c.now_ns = t_s, now_ns
        c.q = (f0.position_rad, f1.position_rad)
        c.dq = (f0.velocity_radps, f1.velocity_radps)
        c.reported = (f0.torque_nm, f1.torque_nm)
        c.measured = bool(r.measurements)
        stale_ms = c.stale_ms
        c.stale = (not f0.fresh and ages_ms[0] > stale_ms) or (not f1.fresh and ages_ms[1] > stale_ms)
        # Control time advances with the cycles run (at most MAX_CATCH_UP periods at once,
        # not at all on stale feedback): after a pause the gait goes on from where it was.
        if self._t_loop_prev is None or c.stale:
            t_ctrl = self._t_ctrl
        else:
            t_ctrl = self._t_ctrl + min(t_s - self._t_loop_prev, MAX_CATCH_UP * self.period_s)
        self._t_ctrl = c.t_ctrl = t_ctrl
        self._t_loop_prev = t_s
        c.gain_scale = self._gain_scale(now_ns, max(ages_ms[0], ages_ms[1]) * 1e-3)
        return c

    def _requests(self, c: _Cycle, d: Decision) -> None:
        """Parameter sets applied; starts, stops, resets and e-stops to the mode machine."""
        m, facts = self.machine, self._facts
        r = c.r
        requests = r.requests
        facts.t_s = c.t_s
        facts.verdict = None
        facts.out_of_motor_mode = self.drivers.out_of_motor_mode
        if requests or m.reset_pending:  # what only a start or a reset needs
            facts.walk_mode = self._walk_mode
            facts.reset_blocker = self.drivers.reset_blocker(r.feedback, r.silence_ms, r.bus_off)
            facts.motors_entered = self.drivers.motors_entered
        self.out.params_changed = False
        for req in requests:
            if req.kind == "set":
                self._apply_set(req, c.t_ctrl, d)
                continue
            if req.kind == "start":
                facts.start_blocker = self._start_blocker(c.q, c.dq)
            m.handle(req, facts)
        self.out.enter = self._act(d.actions, c.t_ctrl, c.q, c.now_ns)
        c.torque_on = torque_on = m.mode in TORQUE_MODES
        if torque_on and self._torque_on_since_s is None:
            self._torque_on_since_s = c.t_s
        elif not torque_on:
            self._torque_on_since_s = None

    def _temperatures(self, c: _Cycle, d: Decision) -> None:
        """Each motor's temperature against its bands (said once per band); at its limit, while
        walking, the core asks its own stop: the stop's hold and release, never a fault."""
        self.drivers.temperatures(c.r.feedback, d)
        if not c.torque_on:
            self._thermal_stop_asked = False
        elif self.drivers.thermal.derating and not self._thermal_stop_asked and self.machine.mode in WALK_MODES:
            hot = self.drivers.thermal.hot()
            if hot is not None:
                self._thermal_stop_asked = True
                self.own_request = Request(RequestKind.STOP, {"bounded": "overheating"}, f"exoctld ({hot})")

    def _limits(self, c: _Cycle, jump: Verdict | None, d: Decision) -> Verdict | None:
        """While torque is on: position, velocity, silence, driver errors, the bus, overruns, and
        the drivers' watch (the firmware's ranges, limp drivers)."""
        coupled, self.coupled = self.coupled, None
        if not c.torque_on:
            self.drivers.torque_off()
            return None
        r = c.r
        f0, f1 = r.feedback[0], r.feedback[1]
        ages_ms, overrun_streak = r.ages_ms, r.overrun_streak
        verdict = coupled or jump
        if r.bus_off:  # before the silence it causes: the cause by its name, a cycle after its error frame
            verdict = verdict or Verdict(BUS_OFF, "bus")
        verdict = verdict or self.safety.check(c.q, c.dq, r.silence_ms, [f0.error, f1.error])
        if overrun_streak >= self.cfg.loop.max_consecutive_overruns:
            verdict = verdict or Verdict(f"loop overrun: {overrun_streak} cycles in a row", "loop")
        watched = self.drivers.judge(r.feedback, r.measurements, ages_ms, c.stale_ms, self._sent, d)
        return verdict or watched

    def _validity(self, c: _Cycle) -> None:
        """Which joints' torque acts as commanded, and whether the estimate may reshape the gait."""
        cfg = self.cfg
        r = c.r
        fb, ms = r.feedback, r.measurements
        torque_on = c.torque_on
        releasing_prev = self.machine.stop_phase == "release"
        limp_count = self.drivers.limp.count  # under suspicion (a reply that skipped the check keeps it)
        c.acting = acting = (
            torque_on and fb[0].fresh and not limp_count[0] and not self._saturated_prev[0] and not releasing_prev,
            torque_on and fb[1].fresh and not limp_count[1] and not self._saturated_prev[1] and not releasing_prev,
        )
        c.valid = bool(
            torque_on
            and c.measured
            and not c.stale
            and not releasing_prev
            and acting[0]
            and acting[1]
            and self._torque_on_since_s is not None
            and c.t_s - self._torque_on_since_s >= cfg.observer.settle_s
            and ms[-1].sampled_ns * 1e-9 - self.pipeline.observer_since_s >= cfg.observer.settle_s
            and self._within_encoder(c.q)
        )

    def _models(self, c: _Cycle) -> StepResult:
        """The pipeline's step on what was measured (it waits on stale feedback)."""
        ms = c.r.measurements
        if self.cfg.observer.torque_source == "reported":
            seen = [(m.sampled_ns * 1e-9, m.q_rad, m.dq_radps, m.torque_nm) for m in ms]
        else:  # the torque sent in the round before: it acted until this round's frames arrived
            by_round = self._sent_by_round
            fallback = self._sent[0]
            seen = [(m.sampled_ns * 1e-9, m.q_rad, m.dq_radps, by_round.get(m.seq - 1, fallback)) for m in ms]
        c.acted = seen[-1][3] if seen else c.reported
        p = self.pipeline
        if c.stale:
            p.coast()
            res = self._last_result or p.step(c.t_ctrl, c.q, c.dq, seen)
            self.stale_cycles += 1
            return res
        res = p.step(c.t_ctrl, c.q, c.dq, seen, use_estimate=c.valid, acting=c.acting, gain_scale=c.gain_scale)
        self._last_result = res
        return res

    def _safety_on(self, c: _Cycle, res: StepResult, verdict: Verdict | None) -> tuple[Pair, Verdict | None]:
        """The tracking check and the torque limits on what the controller asks."""
        if not c.torque_on:
            self._saturated_prev = (False, False)
            return (0.0, 0.0), verdict
        if verdict is None and self.pipeline.walking and not c.stale:
            verdict = self.safety.check_tracking((res.q_r[0], res.q_r[1]), c.q)
        s = self.safety.cfg
        tau, sat = self.safety.saturate(res.tau_nm, self.drivers.derated_nm(s.torque_max_nm, s.temperature_hold_nm))
        self._saturated_prev = (self.safety.saturated[0], self.safety.saturated[1])
        return tau, verdict or sat

    def _mode(self, c: _Cycle, res: StepResult, verdict: Verdict | None, d: Decision) -> None:
        """The mode machine's turn, with this cycle's facts; its actions done."""
        facts = self._facts
        facts.verdict = verdict
        facts.stop_settled = self.pipeline.stop_settled(c.t_ctrl)
        facts.estimate_nm = res.tau_ext_nm
        facts.estimate_valid = c.valid
        partner = self.partner_estimate
        if partner is not None:  # a stop holds every leg while any leg's patient pushes
            (hip, knee), valid = partner
            est = res.tau_ext_nm
            facts.estimate_nm = (max(abs(est[0]), hip), max(abs(est[1]), knee))
            facts.estimate_valid = c.valid and valid
        self.machine.update(facts)
        self.out.enter = self._act(d.actions, c.t_ctrl, c.q, c.now_ns) or self.out.enter

    def _command(self, c: _Cycle, tau: Pair, d: Decision) -> None:
        """What to send: the controller's torque (scaled in a release), damping, or nothing."""
        kd_cfg = self.cfg.safety.damping_nms_per_rad
        if d.drive == Drive.CONTROL:
            if c.stale and self._last_tau is not None and not d.releasing:
                send_tau, send_kd = self._last_tau, self._last_kd  # the drivers keep the last command
            else:
                s = d.scale
                send_tau = (tau[0] * s, tau[1] * s)
                damp = (1.0 - s) if (d.releasing and self.machine.rules.idle_drive == Drive.DAMP) else 0.0
                send_kd = (kd_cfg[0] * damp, kd_cfg[1] * damp)
        elif d.drive == Drive.DAMP:
            send_tau, send_kd = (0.0, 0.0), kd_cfg
        else:
            send_tau, send_kd = (0.0, 0.0), (0.0, 0.0)
        self._last_tau, self._last_kd = send_tau, send_kd
        self.out.tau_nm = send_tau
        self.out.kd_nms = send_kd

    def _row(self, c: _Cycle, res: StepResult, d: Decision) -> Output:
        """The cycle's output: the command above, and what the row records of it."""
        out, m = self.out, self.machine
        ages_ms, silence_ms = c.r.ages_ms, c.r.silence_ms
        motor_mode = self.drivers.motor_mode
        out.live = (motor_mode[0], motor_mode[1])
        out.mode = m.mode
        out.result = res
        out.q, out.dq = c.q, c.dq
        out.acted_nm = c.acted
        out.ages_ms = (ages_ms[0], ages_ms[1])
        out.silence_ms = (silence_ms[0], silence_ms[1])
        out.stale = c.stale
        out.t_ctrl_s = c.t_ctrl
        out.estimate_valid = c.valid and m.mode in TORQUE_MODES
        out.acting = c.acting
        out.motor_mode = (
            IN_MOTOR_MODE if motor_mode[0] else OUT_OF_MOTOR_MODE,
            IN_MOTOR_MODE if motor_mode[1] else OUT_OF_MOTOR_MODE,
        )
        out.decision = d
        return out

    def _gain_scale(self, now_ns: int, feedback_age_s: float) -> float:
        """T / (the longest recent delay): the ceiling of the controller's feedback gain
        was set for one period of delay; a loop woken late, or replies that came late,
        give the loop a longer one for a while (a peak hold that decays back in ~0.1 s)."""
        prev = self._prev_wake_ns
        self._prev_wake_ns = now_ns
        period = self.period_s
        if prev is None:
            return 1.0
        dt = max((now_ns - prev) * 1e-9, feedback_age_s)
        peak = self._interval_peak_s * GAIN_DECAY + period * (1.0 - GAIN_DECAY)
        self._interval_peak_s = peak = dt if dt > peak else peak
        self.gain_scale = scale = period / peak if peak > period else 1.0
        return scale

    def after_send(self, sent_nm: Pair, seq: int) -> None:
        """What the drivers will decode of the torque sent this cycle (seq: its round)."""
        self._sent = (self._sent[1], sent_nm)
        if self.cfg.observer.torque_source == "sent":  # only that source reads it back by round
            by_round = self._sent_by_round
            by_round[seq] = sent_nm
            by_round.pop(seq - 32, None)

    # -- requests and actions ------------------------------------------------------------------
    def _apply_set(self, req: Request, t_ctrl: float, d: Decision) -> None:
        new = req.payload
        if not isinstance(new, LiveParams):
            d.answers.append((req.id, {"ok": False, "error": "a set carries validated parameters"}))
            return
        changed = self._apply_params(new, t_ctrl)
        self.out.params_changed = True
        d.events.append(("info", f"parameters set by {req.by}: {changed or 'no change'}"))
        d.answers.append(
            (req.id, {"ok": True, "mode": self.machine.mode.value, "params": new.as_dict(), "changed": changed})
        )
        d.changed = True

    def _apply_params(self, new: LiveParams, t_s: float) -> dict[str, Any]:
        """Switch to `new` through the smooth paths (quintic gait changes, states kept)."""
        old = self.params
        changed = {k: v for k, v in new.as_dict().items() if old.get(k) != v}
        p = self.pipeline
        if new.admittance != old.admittance:
            p.admittance.set_params(new.admittance)
        if new.asmc != old.asmc and isinstance(p.controller, Asmc):
            p.controller.set_params(new.asmc)
        # each kind of gait moves by its own speed; the other's (a reload's file may change it) does not act
        if new.gait.speed != old.gait.speed and p.gait.kind == "paper":
            p.gait.set_speed(t_s, new.gait.speed)
        if new.gait.speed_kmh != old.gait.speed_kmh and p.gait.kind == "normal":
            p.gait.set_walking_speed(t_s, new.gait.speed_kmh)
        if new.gait.amplitude != old.gait.amplitude:
            p.gait.set_amplitude(t_s, new.gait.amplitude)
        if new.safety != old.safety:
            self.safety.set_config(new.safety)
        if new.mode != old.mode:
            p.set_walk_mode(new.mode)
            self._walk_mode = Mode(new.mode)
            self.machine.set_walk_mode(self._walk_mode, "mode parameter changed")
        self.params = new
        return changed

    def _act(self, actions: list[tuple[Action, Any]], t_ctrl: float, q: Pair, now_ns: int) -> bool:
        """Carry out the machine's actions on the pipeline; True if motor mode is to be entered."""
        enter = False
        p = self.pipeline
        for action, arg in actions:
            if action == Action.START:
                p.start(t_ctrl, q, arg.value)
                self.drivers.limp.clear()
            elif action == Action.STOP_GAIT:
                p.stop(t_ctrl)
            elif action == Action.HOLD:
                p.hold(q)
            elif action == Action.RESET_OBSERVER:
                p.reset_observer()
            elif action == Action.ENTER_MOTOR_MODE:
                enter = True
                self.drivers.entered(now_ns)
        actions.clear()
        return enter

    def _within_encoder(self, q: Pair) -> bool:
        for j in (0, 1):
            lim = self.cfg.motor_limits.get(JOINTS[j])
            if lim is None:
                continue
            if not (lim.p_min_rad + ENCODER_MARGIN_RAD < q[j] < lim.p_max_rad - ENCODER_MARGIN_RAD):
                return False
        return True

    # -- what the status shows -----------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The slow-changing part of the status (sent to the interface when it changes)."""
        m = self.machine
        return {
            "mode": m.mode.value,
            "walking": self.pipeline.walking,
            "stop_phase": m.stop_phase,
            "fault": {"cause": m.fault.cause, "kind": m.fault.kind} if m.fault else None,
            "faults": list(m.faults),
            "note": m.note,
            "exiting": m.exiting,
            "drivers": {self.names[j]: self.drivers.state(j) for j in (0, 1)},
            "params": self.params.as_dict(),
        }


def read_from(
    port: MotorPort, t_s: float, now_ns: int, requests: Sequence[Request] = (), overrun_streak: int = 0
) -> Reading:
    """The cycle's reading of what the port has taken off its bus (drained already): the
    replies' state, silence and ages, the rounds measured since the last cycle. The
    feedback is the port's own (not copied): write_to marks it spent once the cycle used it."""
    return Reading(
        t_s,
        now_ns,
        [ch.feedback for ch in port.ordered],
        port.silence_ms(now_ns),
        port.feedback_age_ms(now_ns),
        port.take_measurements(),
        requests,
        overrun_streak,
        port.bus_off,
    )


def write_to(core: ControlCore, port: MotorPort, out: Output) -> None:
    """The cycle's frames to the port's drivers, and what they will decode of them to the
    core; the replies this cycle read are spent (none is fresh for the next)."""
    port.clear_fresh()
    if out.enter:
        port.enter_motor_mode()
        core.after_send((0.0, 0.0), port.seq)
    else:
        core.after_send(port.send_commands(out.tau_nm, out.kd_nms, out.live), port.seq)
