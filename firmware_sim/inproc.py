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
import heapq
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from exoctl.config.files import shipped_dir
from exoctl.config.settings import ExoConfig
from exoctl.core.modes import Request
from exoctl.engine.cycle import ControlCore, Output, run_cycle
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
        self.inbox: collections.deque[tuple[int, can.Message]] = collections.deque()
        self.sent = self.received = self.echoes_dropped = self.undecodable = self.send_errors = 0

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
        if self.inbox and self.inbox[0][0] <= self.bus.clock.ns:
            self.received += 1
            return self.inbox.popleft()[1]
        return None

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
        self.to_drivers: list[tuple[int, int, can.Message]] = []  # heap of (delivery ns, seq, frame)
        self._seq = 0

    def post(self, sender: _End, msg: can.Message) -> None:
        at = self.clock.ns + self.latency_ns
        if sender is self.host:
            self._seq += 1
            heapq.heappush(self.to_drivers, (at, self._seq, msg))
        else:
            if self.reply_delay is not None:
                at += int(self.reply_delay() * 1e9)
                msg.timestamp = at * 1e-9
                if self.host.inbox and at < self.host.inbox[-1][0]:
                    at = self.host.inbox[-1][0]  # one socket: replies keep their order
            self.host.inbox.append((at, msg))


@dataclass
class Trace:
    """What the cycles did, as arrays (joint arrays (N, 2))."""

    rows: dict[str, list[Any]] = field(default_factory=lambda: collections.defaultdict(list))

    def add(self, t_s: float, out: Output, truth_tau: tuple[float, float], plant_x: Sequence[float]) -> None:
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
        r["events"].extend(out.decision.events)
        r["answers"].extend(out.decision.answers)

    def array(self, key: str) -> np.ndarray:
        return np.asarray(self.rows[key])

    @property
    def events(self) -> list[tuple[str, str]]:
        return list(self.rows["events"])

    @property
    def answers(self) -> list[tuple[int, dict[str, Any]]]:
        return list(self.rows["answers"])


class InProcessRig:
    """The loop's cycle against the emulated drivers and leg, in one process."""

    def __init__(
        self,
        cfg: ExoConfig,
        sim_sets: Iterable[str] = (),
        latency_s: float = 2e-4,
        sim_config: Sequence[Path] | None = None,
    ) -> None:
        self.cfg = cfg
        self.period_s = cfg.loop.period_us * 1e-6
        self.clock = VirtualClock()
        self.bus = InProcessBus(self.clock, latency_s)
        self.sim_cfg: MotorsimConfig = load_motorsim_config(
            [str(p) for p in (sim_config or [shipped_dir() / "motorsim.toml"])], list(sim_sets)
        )
        self.emulator = Emulator(self.sim_cfg, self.bus.drivers)  # type: ignore[arg-type]
        self.motors = MotorClient(
            self.bus.host,  # type: ignore[arg-type]  # the in-process bus end: CanLink's methods, no socket
            cfg.motors,
            cfg.motor_limits,
            clock_ns=self.clock.now_ns,
            arrival_ns=lambda msg, now: int(round(msg.timestamp * 1e9)),
        )
        self.core = ControlCore(cfg, self.period_s)
        self.trace = Trace()
        self.k = 0
        self.t0_ns = 0

    # -- time --------------------------------------------------------------------------------
    def advance(self, t_ns: int) -> None:
        """The drivers and the leg up to t_ns: frames delivered at their arrival times."""
        emu = self.emulator
        q = self.bus.to_drivers
        while q and q[0][0] <= t_ns:
            at, _, msg = heapq.heappop(q)
            self.clock.ns = at
            emu.advance(at * 1e-9)
            emu.handle(msg, emu.plant.t_s)
            emu.send_due(at * 1e-9)
        self.clock.ns = t_ns
        emu.advance(t_ns * 1e-9)
        emu.send_due(t_ns * 1e-9)

    def handshake(self) -> None:
        """Enter motor mode on both drivers, as exoctld's start-up does."""
        self.motors.enter_motor_mode()
        self.advance(self.clock.ns + 3 * self.bus.latency_ns + 1000)
        self.motors.drain()
        if not all(ch.feedback.replies for ch in self.motors.ordered):
            raise AssertionError("the emulated drivers did not answer the handshake")
        self.core.handshake_done()
        self.motors.clear_fresh()
        self.motors.send_commands((0.0, 0.0), (0.0, 0.0))
        self.advance(self.clock.ns + 3 * self.bus.latency_ns)
        self.t0_ns = self.clock.ns + int(self.period_s * 1e9)

    def cycle(self, requests: Iterable[Request] = (), late_s: float = 0.0) -> Output:
        """The next cycle (deadline t0 + k·T), woken late_s after its deadline."""
        t_s = self.k * self.period_s
        wake = self.t0_ns + self.k * int(self.period_s * 1e9) + int(late_s * 1e9)
        self.advance(wake)
        out = run_cycle(self.core, self.motors, t_s, wake, requests)
        plant = self.emulator.plant
        self.trace.add(t_s, out, plant.tau_ext_nm, plant.x)
        self.k += 1
        if late_s > self.period_s:  # deadlines missed meanwhile are skipped, as the real loop does
            self.k += int(late_s / self.period_s)
        return out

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
            if out.decision.finished or (until is not None and until(out)):
                break
        return self.trace
