"""exo-motorsim in-process, on a virtual clock: for tests and benchmarks of the cycle.

The daemon's real `MotorClient` and `ControlCore` on one side, the emulator's real
drivers, plant and patient on the other, and between them a bus that delivers each
frame a fixed latency after it was sent. Nothing runs in real time: the loop's
cycles happen at the virtual instants the caller chooses (on time, late, or not at
all through a pause of the host), so a sequence of faults or late cycles replays
the same every time, in milliseconds per simulated second.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from exoctl.config.files import shipped_dir
from exoctl.config.settings import ExoConfig
from exoctl.core.modes import Request
from exoctl.engine.cycle import Output
from exoctl.engine.robot import Robot, RobotDecision
from exoctl.sim.wire_delay import DelayLine
from exoctl.wire.bus_errors import ControllerState
from exoctl.wire.motors import MotorClient

from .config import MotorsimConfig, load_motorsim_config
from .main import Emulator


class VirtualClock:
    """The in-process rig's time: advanced by the rig, read by every part of it."""

    def __init__(self) -> None:
        self.ns = 0

    def now_ns(self) -> int:
        return self.ns


class _End:
    """One end of the in-process bus, with the CanLink methods MotorClient and the
    emulator use."""

    def __init__(self, bus: InProcessBus, name: str) -> None:
        self.bus = bus
        self.name = name
        self.inbox: DelayLine[can.Message] = DelayLine()
        self.sent = self.received = self.echoes_dropped = self.undecodable = self.send_errors = 0
        self.controller = ControllerState()  # a test may take it off the bus (no error frames in-process)

    def send(self, arbitration_id: int, data: bytes) -> bool:
        self.sent += 1
        self.bus.post(
            self,
            can.Message(
                arbitration_id=arbitration_id,
                data=data,
                is_extended_id=False,
                timestamp=(self.bus.clock.ns + self.bus.latency_ns) * 1e-9,
            ),
        )
        return True

    def recv(self, timeout_s: float | None = 0.0) -> can.Message | None:
        msg = self.inbox.take(self.bus.clock.ns)
        if msg is not None:
            self.received += 1
        return msg

    def describe(self) -> str:
        return f"in-process bus ({self.bus.latency_ns / 1e3:.0f} µs latency)"

    def stats(self) -> dict[str, int]:
        return {"sent": self.sent, "received": self.received}

    def close(self) -> None:
        pass


class InProcessBus:
    """The daemon's MotorClient and the emulated drivers in one process, with latency, on the virtual clock."""

    def __init__(self, clock: VirtualClock, latency_s: float) -> None:
        self.clock = clock
        self.latency_ns = int(latency_s * 1e9)
        self.reply_delay: Callable[[], float] | None = None  # extra latency of each reply (s): a host that pauses
        self.host = _End(self, "host")
        self.drivers = _End(self, "drivers")
        self.to_drivers: DelayLine[can.Message] = DelayLine()

    def post(self, sender: _End, msg: can.Message) -> None:
        at = self.clock.ns + self.latency_ns
        if sender is self.host:
            self.to_drivers.send(msg, at)
        else:
            if self.reply_delay is not None:
                at += int(self.reply_delay() * 1e9)
                msg.timestamp = at * 1e-9
            self.host.inbox.send(msg, at)  # one socket: replies keep their order


@dataclass
class Trace:
    """What the cycles did, as arrays (joint arrays (N, 2))."""

    rows: dict[str, list[Any]] = field(default_factory=lambda: collections.defaultdict(list))

    def add(
        self,
        t_s: float,
        out: Output,
        truth_tau: tuple[float, float],
        plant_x: Sequence[float],
        decision: Any = None,
    ) -> None:
        """decision: where the cycle's events and answers are (the robot's; default the leg's own)."""
        r = self.rows
        res = out.result
        assert res is not None
        r["t_s"].append(t_s)
        r["mode"].append(out.mode.value)
        r["q"].append(out.q)
        r["dq"].append(out.dq)
        r["q_r"].append(res.q_r[:2])
        r["q_d"].append(res.q_d[:2])
        r["tau_sent"].append(out.tau_nm)
        r["kd_sent"].append(out.kd_nms)
        r["tau_hat"].append(res.tau_ext_nm)
        r["k_hat"].append(res.k_hat_nm)
        r["valid"].append(out.estimate_valid)
        r["stale"].append(out.stale)
        r["truth_tau"].append(truth_tau)
        r["plant_q"].append(tuple(plant_x[:2]))
        r["plant_dq"].append(tuple(plant_x[2:4]))
        d = decision if decision is not None else out.decision
        r["events"].extend(d.events)
        r["answers"].extend(d.answers)

    def array(self, key: str) -> np.ndarray:
        return np.asarray(self.rows[key])

    @property
    def events(self) -> list[tuple[str, str]]:
        return list(self.rows["events"])

    @property
    def answers(self) -> list[tuple[int, dict[str, Any]]]:
        return list(self.rows["answers"])


_NO_DECISION = RobotDecision()  # the other legs' traces: the robot's events and answers are the first's


class RigLeg:
    """One leg on its own in-process bus: the emulated drivers and leg, the daemon's client."""

    def __init__(self, clock: VirtualClock, cfg: ExoConfig, sim_cfg: MotorsimConfig, latency_s: float) -> None:
        """cfg: the leg's one-leg config (ExoConfig.leg_config)."""
        self.clock = clock
        self.bus = InProcessBus(clock, latency_s)
        self.sim_cfg = sim_cfg
        self.emulator = Emulator(sim_cfg, self.bus.drivers)  # type: ignore[arg-type]
        self.motors = MotorClient(
            self.bus.host,  # type: ignore[arg-type]  # the in-process bus end: CanLink's methods, no socket
            cfg.motors,
            cfg.motor_limits,
            clock_ns=clock.now_ns,
            arrival_ns=lambda msg, now: int(round(msg.timestamp * 1e9)),
            torque_scale=cfg.torque_scale(),
        )
        self.trace = Trace()

    def advance(self, t_ns: int) -> None:
        """The drivers and the leg up to t_ns: frames delivered at their arrival times."""
        emu = self.emulator
        for at_f, msg in self.bus.to_drivers.arrived(t_ns):
            at = int(at_f)
            self.clock.ns = at
            emu.advance(at * 1e-9)
            emu.handle(msg, emu.plant.t_s)
            emu.send_due(at * 1e-9)
        self.clock.ns = t_ns
        emu.advance(t_ns * 1e-9)
        emu.send_due(t_ns * 1e-9)


class InProcessRig:
    """The loop's cycle against the emulated drivers and leg (one per leg of cfg), in one process."""

    def __init__(
        self,
        cfg: ExoConfig,
        sim_sets: Iterable[str] = (),
        latency_s: float = 2e-4,
        sim_config: Sequence[Path] | None = None,
        leg_sim_sets: dict[str, list[str]] | None = None,
    ) -> None:
        """leg_sim_sets: more emulator settings for a leg by name (e.g. its patient's lag)."""
        self.cfg = cfg
        self.period_s = cfg.loop.period_us * 1e-6
        self.clock = VirtualClock()
        self.robot = Robot(cfg, self.period_s)
        files = [str(p) for p in (sim_config or [shipped_dir() / "motorsim.toml"])]
        self.legs = [
            RigLeg(
                self.clock,
                core.cfg,
                load_motorsim_config(files, [*sim_sets, *(leg_sim_sets or {}).get(leg.name, [])]),
                latency_s,
            )
            for leg, core in zip(self.robot.legs, self.robot.cores)
        ]
        first = self.legs[0]  # a one-leg rig's parts, by the names its tests use
        self.bus, self.emulator, self.motors, self.sim_cfg = first.bus, first.emulator, first.motors, first.sim_cfg
        self.core = self.robot.cores[0]
        self.trace = first.trace
        self.k = 0
        self.t0_ns = 0

    # -- time --------------------------------------------------------------------------------
    def advance(self, t_ns: int) -> None:
        """Every leg's drivers and leg up to t_ns."""
        for leg in self.legs:
            leg.advance(t_ns)

    def handshake(self) -> None:
        """Enter motor mode on every driver, as exoctld's start-up does."""
        latency = self.legs[0].bus.latency_ns
        for leg in self.legs:
            leg.motors.enter_motor_mode()
        self.advance(self.clock.ns + 3 * latency + 1000)
        for leg in self.legs:
            leg.motors.drain()
            if not all(ch.feedback.replies for ch in leg.motors.ordered):
                raise AssertionError("the emulated drivers did not answer the handshake")
        self.robot.handshake_done()
        for leg in self.legs:
            leg.motors.clear_fresh()
            leg.motors.send_commands((0.0, 0.0), (0.0, 0.0))
        self.advance(self.clock.ns + 3 * latency)
        self.t0_ns = self.clock.ns + int(self.period_s * 1e9)

    def cycle(self, requests: Iterable[Request] = (), late_s: float = 0.0) -> Output:
        """The next cycle (deadline t0 + k·T), woken late_s after its deadline; the first leg's output."""
        return self.cycle_legs(requests, late_s)[0]

    def cycle_legs(self, requests: Iterable[Request] = (), late_s: float = 0.0) -> list[Output]:
        """The next cycle, every leg's output."""
        t_s = self.k * self.period_s
        wake = self.t0_ns + self.k * int(self.period_s * 1e9) + int(late_s * 1e9)
        self.advance(wake)
        ports = [leg.motors for leg in self.legs]
        for port in ports:
            port.drain()
        outs = self.robot.update(self.robot.read(ports, t_s, wake, requests))
        self.robot.write(ports, outs)
        d = self.robot.decision
        for k, (leg, out) in enumerate(zip(self.legs, outs)):
            plant = leg.emulator.plant
            leg.trace.add(t_s, out, plant.tau_ext_nm, plant.x, d if k == 0 else _NO_DECISION)
        self.k += 1
        if late_s > self.period_s:  # deadlines missed meanwhile are skipped, as the real loop does
            self.k += int(late_s / self.period_s)
        return outs

    def run(
        self,
        seconds: float,
        requests: dict[float, list[Request]] | None = None,
        lateness: Callable[[int, float], float] | None = None,
        until: Callable[[Output], bool] | None = None,
    ) -> Trace:
        """Cycles for `seconds` of loop time; requests[t] go to the first cycle at or
        after t; lateness(k, t_s) gives each cycle's late wake-up (s)."""
        pending = sorted((requests or {}).items())
        end_k = self.k + int(round(seconds / self.period_s))
        while self.k < end_k:
            t_s = self.k * self.period_s
            reqs: list[Request] = []
            while pending and pending[0][0] <= t_s + 1e-12:
                reqs.extend(pending.pop(0)[1])
            out = self.cycle(reqs, lateness(self.k, t_s) if lateness else 0.0)
            if self.robot.decision.finished or (until is not None and until(out)):
                break
        return self.trace
