"""The daemon's modes and the rules between them, as data: a pure state machine.

The machine owns the fault latch, the stop sequence and the rules for requests. It
sees facts (the loop time, the cycle's safety verdict, whether the stop blend has
reached standing, the torque estimate, the drivers' readiness) and says what to do:
which torque to send (the controller's, scaled; the drivers' damping; none), what
the pipeline must do (start, stop, hold), the events, the answers to requests, and
when the daemon may exit. It does no I/O and reads no clock.

A stop: blend to standing (`stopping`), then hold the standing pose while the
patient still pushes (`holding`: the controller keeps compensating the estimated
torque), release once the estimate has stayed below a threshold for a while (or
when the operator says so, or a shutdown's bound is reached): the torque ramps down
into the drivers' damping, and the mode is `idle`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any

from exoctl.core.vocabulary import Pair


class Mode(str, Enum):
    IDLE = "idle"
    PASSIVE = "passive"
    ACTIVE = "active"
    STOPPING = "stopping"
    HOLDING = "holding"
    FAULT = "fault"
    ESTOP = "estop"

    @property
    def code(self) -> int:
        return MODE_CODES[self]


MODES: tuple[Mode, ...] = tuple(Mode)
MODE_CODES = {m: i for i, m in enumerate(MODES)}
WALK_MODES = (Mode.ACTIVE, Mode.PASSIVE)  # what a start may ask for
WALK_MODE_NAMES = tuple(m.value for m in WALK_MODES)  # the same, as config files and requests spell them
TORQUE_MODES = frozenset({Mode.PASSIVE, Mode.ACTIVE, Mode.STOPPING, Mode.HOLDING})  # the controller drives
LATCHED = frozenset({Mode.FAULT, Mode.ESTOP})  # until an operator reset


class Drive(str, Enum):
    """What the drivers are told: the controller's torque, their own damping, nothing."""

    CONTROL = "control"
    DAMP = "damping"
    ZERO = "zero"


class Action(str, Enum):
    START = "start"  # payload: the walk mode
    STOP_GAIT = "stop_gait"  # blend the gait to standing
    HOLD = "hold"  # no session: the reference sits on the measured pose
    RESET_OBSERVER = "reset_observer"
    ENTER_MOTOR_MODE = "enter_motor_mode"


@dataclass(frozen=True)
class Verdict:
    """Why a cycle must fault: one line, and a kind (position, velocity, torque,
    tracking, feedback, driver, limp, loop, estop, ...)."""

    cause: str
    kind: str


class RequestKind(StrEnum):
    """What an operator (or a signal) may ask of the loop."""

    START = "start"
    STOP = "stop"
    ESTOP = "estop"
    RESET = "reset"
    SET = "set"
    SHUTDOWN = "shutdown"


class StopPhase(StrEnum):
    """The phases of a stop: blend to standing, hold while the patient pushes, release into damping."""

    BLEND = "blend"
    HOLD = "hold"
    RELEASE = "release"


@dataclass(frozen=True)
class Request:
    """Something an operator (or a signal) asks of the loop; `id` matches the answer."""

    kind: RequestKind
    payload: Any = None
    by: str = "local"
    id: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", RequestKind(self.kind))  # a kind the loop does not know fails here


@dataclass(frozen=True)
class StopRules:
    """The stop sequence's numbers (config [stop], [gait] and [safety])."""

    blend_bound_s: float = 5.0  # the blend to standing takes at most this
    release_below_nm: Pair = (1.0, 1.0)  # |τ̂| under this per joint ...
    release_after_s: float = 0.5  # ... this long: the patient relaxed, release
    hold_max_s: float = math.inf  # an operator's stop holds at most this (inf: until told)
    shutdown_hold_s: float = 5.0  # a shutdown (SIGTERM, --duration) holds at most this
    ramp_down_s: float = 0.05  # the release: torque down into damping over this
    idle_drive: Drive = Drive.DAMP
    fault_drive: Drive = Drive.DAMP
    estop_drive: Drive = Drive.DAMP


@dataclass
class Facts:
    """What the machine needs to know of one cycle."""

    t_s: float
    verdict: Verdict | None = None  # the first safety problem of this cycle
    stop_settled: bool = False  # the stop blend has reached standing
    estimate_nm: Pair = (0.0, 0.0)
    estimate_valid: bool = False
    walk_mode: Mode = Mode.ACTIVE  # what a start without a mode walks in
    out_of_motor_mode: str | None = None  # why the drivers cannot walk now (refuses a start)
    start_blocker: str | None = None  # why the leg cannot start from where it is
    reset_blocker: str | None = None  # why a reset cannot succeed now (a motor still silent)
    motors_entered: bool = False  # every motor answered since the last ENTER_MOTOR_MODE


@dataclass
class Decision:
    """What to do this cycle (the machine's output)."""

    mode: Mode = Mode.IDLE
    drive: Drive = Drive.DAMP
    scale: float = 1.0  # of the controller's torque (the release ramp)
    releasing: bool = False  # in the release ramp (damping fades in)
    actions: list[tuple[Action, Any]] = field(default_factory=list)
    events: list[tuple[str, str]] = field(default_factory=list)  # (level, message)
    answers: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    finished: bool = False
    changed: bool = False  # mode, fault or note changed: republish the state


@dataclass
class _Stop:
    """A stop under way: its phase (blend, hold, release), its deadlines, and what it ends in."""

    then: str  # "idle" | "exit"
    phase: StopPhase
    t0_s: float  # start of the phase
    blend_deadline_s: float
    release_when_standing: bool = False
    calm_since_s: float | None = None
    bounded: str = ""  # why the hold has the shutdown bound ("" : the operator's, hold_max_s)
    hold_until_s: float = math.inf
    valid_at_s: float = -math.inf  # the last cycle whose estimate was valid
    why: str = ""


@dataclass
class _PendingReset:
    """A reset waiting for the drivers to answer the enter-motor-mode frame."""

    request: Request
    deadline_s: float


class ModeMachine:
    """The mode and its fault latch: requests, verdicts and stops in, the mode and the command's kind out (pure)."""

    RESET_WINDOW_S = 0.25  # the drivers answer the enter-motor-mode frame within this
    INVALID_RESETS_S = 0.05  # no valid estimate this long while holding: the calm so far no longer counts

    def __init__(self, rules: StopRules = StopRules()) -> None:
        self.rules = rules
        self.mode = Mode.IDLE
        self.fault: Verdict | None = None
        self.faults: list[dict[str, Any]] = []
        self.exiting = False
        self.note = ""
        self._stop: _Stop | None = None
        self._reset: _PendingReset | None = None
        self._dec = Decision()

    # -- the cycle -------------------------------------------------------------------------------
    def begin(self) -> Decision:
        """This cycle's decision, emptied (requests, then update, fill it; it is the same
        object every cycle: read it before the next begin)."""
        d = self._dec
        d.mode = self.mode
        d.drive, d.scale, d.releasing = Drive.DAMP, 1.0, False
        d.actions.clear()
        d.events.clear()
        d.answers.clear()
        d.finished = d.changed = False
        return d

    @property
    def reset_pending(self) -> bool:
        return self._reset is not None

    def handle(self, req: Request, facts: Facts) -> None:
        """Apply one request; its answer (or a later one, for a reset) goes in the decision."""
        kind = req.kind
        if kind == "start":
            return self._start(req, facts)
        if kind == "stop":
            return self._stop_request(req, facts)
        if kind == "estop":
            self._latch(Verdict(f"e-stop by {req.by}", "estop"), Mode.ESTOP, facts.t_s)
            return self._answer(req, True)
        if kind == "reset":
            return self._reset_request(req, facts)
        if kind == "shutdown":
            self._shutdown(req, facts)
            return self._answer(req, True)
        self._answer(req, False, error=f"unknown request {kind!r}")

    def update(self, facts: Facts) -> Decision:
        """After the cycle's models ran: latch a fault, advance the stop, decide the drive."""
        d = self._dec
        t = facts.t_s
        if facts.verdict is not None and self.mode not in LATCHED:
            self._latch(facts.verdict, Mode.FAULT, t)
        if self._reset is not None:
            self._advance_reset(facts)
        if self._stop is not None:
            self._advance_stop(facts)
        if self.exiting and (self.mode in LATCHED or self.mode == Mode.IDLE):
            d.finished = True
        d.mode = self.mode
        d.drive, d.scale, d.releasing = self._drive(t)
        if d.finished and d.drive == Drive.CONTROL:  # the release ended the session: its last command too
            d.drive, d.scale, d.releasing = self.rules.idle_drive, 0.0, False
        note = self._note(facts)
        if note != self.note:
            self.note = note
            d.changed = True
        return d

    @property
    def stop_phase(self) -> StopPhase | None:
        return self._stop.phase if self._stop is not None else None

    def set_walk_mode(self, mode: Mode, why: str) -> None:
        """The `mode` parameter changed: a walk under way switches with it."""
        if self.mode in WALK_MODES and mode != self.mode:
            self._set(mode, why)

    # -- requests --------------------------------------------------------------------------------
    def _start(self, req: Request, facts: Facts) -> None:
        if self.exiting:
            return self._answer(req, False, error="shutting down")
        if self.mode in LATCHED:
            cause = f" ({self.fault.cause})" if self.fault else ""
            return self._answer(req, False, error=f"in {self.mode.value}{cause}: reset first")
        if self.mode != Mode.IDLE:
            return self._answer(req, False, error=f"already {self.mode.value}")
        if self._reset is not None:
            return self._answer(req, False, error="a reset is under way")
        if facts.out_of_motor_mode:
            return self._answer(req, False, error=facts.out_of_motor_mode)
        if facts.start_blocker:
            return self._answer(req, False, error=f"cannot start: {facts.start_blocker}")
        walk = Mode(req.payload) if req.payload else facts.walk_mode
        if walk not in WALK_MODES:
            return self._answer(req, False, error=f"walk mode must be active or passive, got {walk.value!r}")
        self._dec.actions.append((Action.START, walk))
        self._set(walk, f"start requested by {req.by}")
        self._answer(req, True)

    def _stop_request(self, req: Request, facts: Facts) -> None:
        opts = req.payload if isinstance(req.payload, dict) else {}
        release = bool(opts.get("release"))
        t = facts.t_s
        if self.mode in WALK_MODES:
            self._begin_stop(t, "idle", f"stop requested by {req.by}", release)
            if opts.get("bounded") and self._stop is not None:  # nobody may be there to release it
                self._stop.bounded = str(opts["bounded"])
            return self._answer(req, True, note="releasing once standing" if release else None)
        if self.mode in (Mode.STOPPING, Mode.HOLDING) and self._stop is not None:
            if not release:
                return self._answer(req, True, note="already stopping")
            if self._stop.phase == StopPhase.BLEND:
                self._stop.release_when_standing = True
                return self._answer(req, True, note="releasing once standing")
            if self._stop.phase == StopPhase.HOLD:
                self._begin_release(t, f"released by {req.by}")
            return self._answer(req, True, note="releasing")
        self._answer(req, True, note="not walking")

    def _reset_request(self, req: Request, facts: Facts) -> None:
        if self._reset is not None:
            return self._answer(req, False, error="a reset is under way")
        if self.mode in TORQUE_MODES:
            return self._answer(req, True, note="nothing to reset")
        if self.mode not in LATCHED and not facts.out_of_motor_mode:
            return self._answer(req, True, note="nothing to reset")
        if facts.reset_blocker:
            return self._answer(req, False, error=f"cannot reset: {facts.reset_blocker}")
        self._dec.actions.append((Action.ENTER_MOTOR_MODE, None))
        self._reset = _PendingReset(req, facts.t_s + self.RESET_WINDOW_S)

    def _shutdown(self, req: Request, facts: Facts) -> None:
        if self.exiting:
            return
        self.exiting = True
        t = facts.t_s
        if self.mode in WALK_MODES:
            self._begin_stop(t, "exit", f"shutdown ({req.by})", False)
        elif self._stop is not None:
            s = self._stop
            s.then, s.bounded = "exit", "shutdown"
            if s.phase == StopPhase.HOLD:
                s.hold_until_s = min(s.hold_until_s, t + self.rules.shutdown_hold_s)
            self._dec.events.append(("info", f"shutdown ({req.by}): the stop under way ends the session"))
        self._dec.changed = True

    # -- the stop sequence -----------------------------------------------------------------------
    def _begin_stop(self, t: float, then: str, why: str, release: bool) -> None:
        self._stop = _Stop(
            then=then,
            phase=StopPhase.BLEND,
            t0_s=t,
            blend_deadline_s=t + self.rules.blend_bound_s,
            release_when_standing=release,
            bounded="shutdown" if then == "exit" else "",
        )
        self._dec.actions.append((Action.STOP_GAIT, None))
        self._set(Mode.STOPPING, why)

    def _begin_release(self, t: float, why: str) -> None:
        s = self._stop
        assert s is not None
        s.phase = StopPhase.RELEASE
        s.t0_s = t
        s.why = why
        self._dec.events.append(("info", f"releasing: {why}"))
        self._dec.changed = True

    def _advance_stop(self, facts: Facts) -> None:
        s = self._stop
        assert s is not None
        t = facts.t_s
        r = self.rules
        if s.phase == StopPhase.BLEND and (facts.stop_settled or t >= s.blend_deadline_s):
            s.hold_until_s = t + (r.shutdown_hold_s if s.bounded else r.hold_max_s)  # the bound runs from standing
            if s.release_when_standing:
                self._set(Mode.HOLDING, "standing")
                self._begin_release(t, "release asked")
                return
            s.phase, s.t0_s = StopPhase.HOLD, t
            self._set(
                Mode.HOLDING,
                f"standing; holding until the patient's torque stays below "
                f"{max(r.release_below_nm):g} N·m for {r.release_after_s:g} s",
            )
            return
        if s.phase == StopPhase.HOLD:
            est = facts.estimate_nm
            if facts.estimate_valid:
                s.valid_at_s = t
                if abs(est[0]) >= r.release_below_nm[0] or abs(est[1]) >= r.release_below_nm[1]:
                    s.calm_since_s = None
                elif s.calm_since_s is None:
                    s.calm_since_s = t
            elif t - s.valid_at_s > self.INVALID_RESETS_S:  # a cycle's late reply pauses it; longer restarts it
                s.calm_since_s = None
            if s.calm_since_s is not None and t - s.calm_since_s >= r.release_after_s:
                self._begin_release(
                    t, f"the patient relaxed (|τ̂| < {max(r.release_below_nm):g} N·m for {r.release_after_s:g} s)"
                )
            elif t >= s.hold_until_s:
                held = t - s.t0_s
                why = f"{s.bounded}: held {held:.3g} s" if s.bounded else f"held for {held:.3g} s (stop.hold_max_s)"
                pushing = abs(est[0]) >= r.release_below_nm[0] or abs(est[1]) >= r.release_below_nm[1]
                # a calm estimate that kept going invalid (late replies) is not a push: say which
                state = (
                    f"the patient still pushing ({est[0]:+.1f} / {est[1]:+.1f} N·m)"
                    if pushing
                    else f"the estimate never valid and calm for {r.release_after_s:g} s at a stretch "
                    f"(last {est[0]:+.1f} / {est[1]:+.1f} N·m)"
                )
                self._begin_release(t, f"{why}, {state}; releasing into damping")
            return
        if s.phase == StopPhase.RELEASE and t - s.t0_s >= r.ramp_down_s:
            self._stop = None
            if s.then == "exit":
                self._dec.finished = True
                self._dec.events.append(("info", f"released ({s.why}); exiting"))
            else:
                self._dec.actions.append((Action.HOLD, None))
                self._set(Mode.IDLE, f"stopped: released into {self.rules.idle_drive.value} ({s.why})")

    def _drive(self, t: float) -> tuple[Drive, float, bool]:
        r = self.rules
        if self.mode == Mode.FAULT:
            return r.fault_drive, 0.0, False
        if self.mode == Mode.ESTOP:
            return r.estop_drive, 0.0, False
        if self.mode == Mode.IDLE:
            return r.idle_drive, 0.0, False
        s = self._stop
        if s is not None and s.phase == StopPhase.RELEASE:
            ramp = r.ramp_down_s
            scale = max(0.0, 1.0 - (t - s.t0_s) / ramp) if ramp > 0.0 else 0.0
            return Drive.CONTROL, scale, True
        return Drive.CONTROL, 1.0, False

    # -- faults and resets -----------------------------------------------------------------------
    def _latch(self, verdict: Verdict, mode: Mode, t: float) -> None:
        if self.mode == mode and mode == Mode.ESTOP:
            return  # already e-stopped: the first cause stays
        self.fault = verdict
        self.faults.append({"t_s": round(t, 6), "cause": verdict.cause, "kind": verdict.kind})
        del self.faults[:-20]
        self._stop = None
        if self._reset is not None:
            self._answer(self._reset.request, False, error=f"cannot reset: {verdict.cause}")
            self._reset = None
        self._dec.actions.append((Action.HOLD, None))
        self._set(mode, verdict.cause)

    def _advance_reset(self, facts: Facts) -> None:
        p = self._reset
        assert p is not None
        if facts.motors_entered and not facts.reset_blocker:
            self._reset = None
            if self.mode in LATCHED:
                self.fault = None
                self._dec.actions.append((Action.RESET_OBSERVER, None))
                self._dec.actions.append((Action.HOLD, None))
                self._set(Mode.IDLE, f"reset by {p.request.by}")
                return self._answer(p.request, True, note="motor mode entered")
            self._dec.events.append(("info", f"motor mode entered again (reset by {p.request.by})"))
            self._dec.changed = True
            return self._answer(p.request, True, note="motor mode entered")
        if facts.t_s >= p.deadline_s:
            self._reset = None
            why = facts.reset_blocker or facts.out_of_motor_mode or "a motor did not answer the enter-motor-mode frame"
            self._answer(p.request, False, error=f"cannot reset: {why}")

    # -- helpers ---------------------------------------------------------------------------------
    def _set(self, mode: Mode, why: str) -> None:
        if mode == self.mode:
            return
        level = "warning" if mode in LATCHED else "info"
        self._dec.events.append((level, f"mode {self.mode.value} → {mode.value}: {why}"))
        self.mode = mode
        self._dec.mode = mode
        self._dec.changed = True

    def _answer(self, req: Request, ok: bool, **info: Any) -> None:
        body: dict[str, Any] = {"ok": ok, "mode": self.mode.value}
        body.update({k: v for k, v in info.items() if v is not None})
        self._dec.answers.append((req.id, body))

    def _note(self, facts: Facts) -> str:
        """Why the machine is where it is, in words (static: the status adds live numbers)."""
        s = self._stop
        if self.mode in LATCHED and self.fault is not None:
            return f"{self.mode.value}: {self.fault.cause}"
        if s is not None and s.phase == StopPhase.HOLD:
            r = self.rules
            return (
                f"holding until the patient's torque stays below {max(r.release_below_nm):g} N·m "
                f"for {r.release_after_s:g} s"
            )
        if s is not None and s.phase == StopPhase.RELEASE:
            return f"releasing: {s.why}"
        if self.mode == Mode.IDLE and facts.out_of_motor_mode:
            return f"out of motor mode: {facts.out_of_motor_mode}"
        return ""
