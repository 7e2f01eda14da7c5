"""The robot's legs in one cycle: the paper's method per leg (each leg's core on its own
one-leg config), coordinated so that a patient never walks on one leg.

- Every request goes to every leg, in the same cycle, or to none: a start that one leg
  would refuse (out of motor mode, outside its limits, moving) is refused for all.
- A fault or an e-stop on one leg is one on every leg (the next cycle's fault action);
  legs found out of step (one walking, one not) fault too.
- A stop's hold lasts while any leg's patient pushes: each leg's machine is told the
  largest estimate of every leg.
- One answer per request, once every leg has answered (ok when all are).
A one-leg robot is one core, updated and written as before there were legs.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from exoctl.config.params import LiveParams
from exoctl.config.settings import ExoConfig
from exoctl.core.modes import LATCHED, TORQUE_MODES, Mode, Request, RequestKind, Verdict
from exoctl.engine.cycle import ControlCore, MotorPort, Output, Reading, read_from, write_to

# Legs see each other's estimates a cycle late, so a stop's release may end a cycle apart;
# one walking and another not for longer than this is a fault.
OUT_OF_STEP_CYCLES = 5
EVENT_ONCE_CYCLES = 100  # the same event from two legs this close together is said once


@dataclass
class RobotDecision:
    """What the robot's cycle tells the loop: events, answers, and whether the state changed."""

    events: list[tuple[str, str]] = field(default_factory=list)
    answers: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    changed: bool = False
    finished: bool = False
    params_changed: bool = False


class Robot:
    """Every leg's ControlCore, and the rules that keep the legs together."""

    def __init__(self, cfg: ExoConfig, period_s: float, clock_ns: Any = time.perf_counter_ns) -> None:
        self.cfg = cfg
        self.legs = cfg.robot_legs()
        self.cores = [ControlCore(cfg.leg_config(leg), period_s, clock_ns, joint_names=leg.joints) for leg in self.legs]
        self.joint_names = cfg.joint_names
        self._waiting: dict[int, list[dict[str, Any] | None]] = {}
        self._out_of_step = 0  # cycles in a row
        self._said: dict[tuple[str, str], int] = {}  # event -> the cycle it was last said
        self._ended = [False] * len(self.cores)  # each leg's session over (they may end a cycle apart)
        self._cycles = 0
        self._own: list[Request] = []  # the robot's own requests (a leg's temperature stop), for the next cycle
        self.decision = RobotDecision()

    @property
    def machine(self) -> Any:
        """The mode machine the robot's mode is read from: a latched leg's, else the first's."""
        for core in self.cores:
            if core.machine.mode in LATCHED:
                return core.machine
        return self.cores[0].machine

    @property
    def params(self) -> LiveParams:
        return self.cores[0].params

    @property
    def stale_cycles(self) -> int:
        return sum(core.stale_cycles for core in self.cores)

    def handshake_done(self) -> None:
        for core in self.cores:
            core.handshake_done()

    # -- the cycle -------------------------------------------------------------------------------
    def read(
        self,
        ports: Sequence[MotorPort],
        t_s: float,
        now_ns: int,
        requests: Iterable[Request],
        overrun_streak: int = 0,
    ) -> list[Reading]:
        """Each leg's reading of what its port took off its bus (drained already), with the
        cycle's requests shared out: a start some leg would refuse is refused for all, a set
        as each leg takes it. The robot's decision of this cycle begins here."""
        d = self.decision = RobotDecision()
        reqs = list(requests)
        if self._own:  # a leg's own stop is every leg's
            reqs += self._own
            self._own = []
        if len(self.cores) == 1:
            return [read_from(ports[0], t_s, now_ns, reqs, overrun_streak)]
        reqs = self._admit(reqs, ports, d)
        return [
            read_from(port, t_s, now_ns, [self._for_leg(k, r) for r in reqs], overrun_streak)
            for k, port in enumerate(ports)
        ]

    def update(self, readings: Sequence[Reading]) -> list[Output]:
        """Each leg's update on its reading; the estimates and the faults shared after."""
        outs = [core.update(r) for core, r in zip(self.cores, readings)]
        for core in self.cores:
            if core.own_request is not None:
                if not self._own:
                    self._own.append(core.own_request)
                core.own_request = None
        self._gather(outs, self.decision)
        if len(self.cores) > 1:
            self._couple(outs)
        return outs

    def write(self, ports: Sequence[MotorPort], outs: Sequence[Output]) -> None:
        for core, port, out in zip(self.cores, ports, outs):
            write_to(core, port, out)

    def _admit(self, reqs: list[Request], ports: Sequence[MotorPort], d: RobotDecision) -> list[Request]:
        """A start some leg would refuse is refused here, for every leg; the rest wait for
        every leg's answer."""
        admitted = []
        for req in reqs:
            if req.kind == RequestKind.START and self.cores[0].machine.mode == Mode.IDLE:
                why = self._start_blocker(ports)
                if why is not None:
                    body = {"ok": False, "mode": self.cores[0].machine.mode.value, "error": why}
                    d.answers.append((req.id, body))
                    continue
            if req.id:
                self._waiting[req.id] = [None] * len(self.cores)
            admitted.append(req)
        return admitted

    def _start_blocker(self, ports: Sequence[MotorPort]) -> str | None:
        for leg, core, port in zip(self.legs, self.cores, ports):
            fb = [ch.feedback for ch in port.ordered]
            why = core.start_blocker(fb)
            if why is not None:
                return f"{leg.name} leg: {why}"
        return None

    def _for_leg(self, k: int, req: Request) -> Request:
        """The request as leg k takes it: a parameter set keeps the leg's gait phase and its own
        position limits, and a set that tightens the robot's limits tightens the leg's to at
        most that (before, the leg's own limits replaced the set's: a tightened range was
        answered ok and not applied to a leg with limits of its own)."""
        if req.kind != RequestKind.SET or not isinstance(req.payload, LiveParams):
            return req
        own, configured = self.cores[k].cfg, self.cfg.legs[k]  # more than one leg: [[legs]] names each
        p: LiveParams = req.payload
        robot = self.cfg.safety  # the robot's configured range, which a set may only tighten
        safety = p.safety
        if configured.position_min_rad is not None:
            lo = tuple(
                max(mine, asked) if asked > configured_lo else mine
                for mine, asked, configured_lo in zip(
                    own.safety.position_min_rad, p.safety.position_min_rad, robot.position_min_rad
                )
            )
            safety = replace(safety, position_min_rad=(lo[0], lo[1]))
        if configured.position_max_rad is not None:
            hi = tuple(
                min(mine, asked) if asked < configured_hi else mine
                for mine, asked, configured_hi in zip(
                    own.safety.position_max_rad, p.safety.position_max_rad, robot.position_max_rad
                )
            )
            safety = replace(safety, position_max_rad=(hi[0], hi[1]))
        gait = replace(p.gait, phase_offset=own.gait.phase_offset)
        return replace(req, payload=replace(p, safety=safety, gait=gait))

    def _gather(self, outs: list[Output], d: RobotDecision) -> None:
        """Every leg's events (each once), answers (one per request), state changes."""
        self._cycles = now = self._cycles + 1
        said = self._said
        for k, out in enumerate(outs):
            dec = out.decision
            for ev in dec.events:
                if now - said.get(ev, -EVENT_ONCE_CYCLES) >= EVENT_ONCE_CYCLES or len(outs) == 1:
                    d.events.append(ev)
                if len(outs) > 1:
                    said[ev] = now
            for rid, body in dec.answers:
                slots = self._waiting.get(rid) if rid else None
                if slots is None:
                    if k == 0 or not body.get("ok", True):  # nobody waits: said once
                        d.answers.append((rid, body))
                    continue
                slots[k] = body
            d.changed = d.changed or dec.changed
            d.params_changed = d.params_changed or out.params_changed
        if len(said) > 256:
            self._said = {ev: c for ev, c in said.items() if now - c < EVENT_ONCE_CYCLES}
        for rid, slots in list(self._waiting.items()):
            if all(s is not None for s in slots):
                del self._waiting[rid]
                d.answers.append((rid, self._combine(slots)))  # type: ignore[arg-type]
        for k, out in enumerate(outs):
            self._ended[k] = self._ended[k] or out.decision.finished
        d.finished = all(self._ended)

    def _combine(self, bodies: list[dict[str, Any]]) -> dict[str, Any]:
        for leg, body in zip(self.legs, bodies):
            if not body.get("ok"):
                error = body.get("error", "refused")
                return {**body, "error": f"{leg.name} leg: {error}" if leg.name else error}
        return bodies[0]

    def _couple(self, outs: list[Output]) -> None:
        """One leg's fault for every leg (next cycle); each leg's hold told the others' estimates."""
        modes = [out.mode for out in outs]
        torque_on = [m in TORQUE_MODES for m in modes]
        self._out_of_step = self._out_of_step + 1 if any(torque_on) and not all(torque_on) else 0
        cause: str | None = None
        for k, m in enumerate(modes):
            if m in LATCHED:
                f = self.cores[k].machine.fault
                cause = f"{self.legs[k].name} leg: {f.cause if f else m.value}"
                break
        else:
            if self._out_of_step > OUT_OF_STEP_CYCLES:
                cause = "legs out of step: " + ", ".join(f"{leg.name} {m.value}" for leg, m in zip(self.legs, modes))
        # every leg's |τ̂| once; each leg is told the largest of the others' (a cycle late)
        seen = []
        for o in outs:
            e = o.result.tau_ext_nm if o.result is not None else (0.0, 0.0)
            seen.append((abs(e[0]), abs(e[1]), o.estimate_valid))
        for k, core in enumerate(self.cores):
            if cause is not None and modes[k] not in LATCHED:
                core.coupled = Verdict(cause, "coupled")
            hip = knee = 0.0
            valid = True
            for j, (h, kn, v) in enumerate(seen):
                if j != k:
                    hip = h if h > hip else hip
                    knee = kn if kn > knee else knee
                    valid = valid and v
            core.partner_estimate = ((hip, knee), valid)

    # -- what the status shows ---------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The robot's slow-changing state: the worst leg's mode and fault, every leg's drivers."""
        states = [core.state() for core in self.cores]
        if len(states) == 1:
            return states[0]
        m = self.machine
        lead = states[self.cores.index(next(c for c in self.cores if c.machine is m))]
        out = dict(lead)
        out["drivers"] = {name: drv for st in states for name, drv in st["drivers"].items()}
        out["faults"] = [f for st in states for f in st["faults"]]
        out["walking"] = any(st["walking"] for st in states)
        out["legs"] = {
            leg.name: {"mode": st["mode"], "stop_phase": st["stop_phase"]} for leg, st in zip(self.legs, states)
        }
        return out
