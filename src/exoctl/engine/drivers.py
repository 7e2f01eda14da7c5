"""What is known of one leg's drivers, kept in one place: motor mode, limp, position jumps,
temperature, the firmware's ranges.

MIT mode has no mode bit: a driver that answers is alive; one silent beyond the feedback
timeout, reporting an error, or whose position jumped may have restarted, and is taken as
out of motor mode until a reset enters it again; one that reports no torque while commanded
some is limp. Each cycle the core gives the watch what its reading says of the drivers and
reads back verdicts, as it reads the mode machine's; the watch does no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from exoctl.config.settings import ExoConfig
from exoctl.core.modes import Decision, Verdict
from exoctl.core.vocabulary import JOINTS, Pair
from exoctl.engine.safety import LimpDetector, ThermalGuard, VelocityRangeCheck
from exoctl.wire.motors import JointFeedback, Measurement
from exoctl.wire.protocol import AK80_9, DriverError

BUS_OFF = (
    "bus-off: the bus's CAN controller went off the bus (a loose connector, a missing terminator, "
    "another bit rate): torque off"
)


class DriverWatch:
    """One leg's two drivers as their replies show them."""

    def __init__(self, cfg: ExoConfig, joint_names: Sequence[str], motor_ids: Sequence[int]) -> None:
        self.names = tuple(joint_names)
        self.motor_ids = tuple(motor_ids)
        s = cfg.safety
        self.feedback_timeout_ms = s.feedback_timeout_ms
        self.error_faults = s.driver_error_faults
        self.limp = LimpDetector(s.limp_min_command_nm, s.limp_max_ratio, s.limp_cycles, self.names)
        self.velocity_range = VelocityRangeCheck(self.names, self.motor_ids)
        lims = [cfg.motor_limits.get(j) or AK80_9 for j in JOINTS]
        self.thermal = ThermalGuard(
            self.names,
            self.motor_ids,
            [m.temperature_warn_c for m in lims],
            [m.temperature_derate_c for m in lims],
            [m.temperature_stop_c for m in lims],
        )
        self.motor_mode = [False, False]
        self.why = ["no handshake yet", "no handshake yet"]  # why a driver is taken as out of motor mode
        self.out_of_motor_mode: str | None = self._out_text()  # the first such driver, in words (None: both in)
        self.enter_sent_ns: int | None = None  # the enter-motor-mode frames of a reset, when sent
        self._prev_pos: list[tuple[int, float, float] | None] = [None, None]  # (sampled_ns, q, q̇)

    # -- motor mode ---------------------------------------------------------------------------
    def handshake_done(self) -> None:
        """Every driver answered the enter-motor-mode frames of the start-up handshake."""
        self.motor_mode = [True, True]
        self.why = ["", ""]
        self.out_of_motor_mode = None

    def entered(self, now_ns: int) -> None:
        """A reset's enter-motor-mode frames go out this cycle."""
        self.enter_sent_ns = now_ns

    @property
    def motors_entered(self) -> bool:
        return self.enter_sent_ns is not None and self.motor_mode[0] and self.motor_mode[1]

    def track(self, fb: Sequence[JointFeedback], silence_ms: Sequence[float], d: Decision) -> Verdict | None:
        """Each driver's motor mode from its latest reply; a position jump's verdict."""
        timeout = self.feedback_timeout_ms
        jump: Verdict | None = None
        for j, f in enumerate(fb):
            prev = self._prev_pos[j]
            if f.fresh:
                self._prev_pos[j] = (f.sampled_ns, f.position_rad, f.velocity_radps)
            if self.motor_mode[j]:
                why = None
                if silence_ms[j] > timeout:
                    why = f"silent {silence_ms[j]:.0f} ms (it may have restarted)"
                elif f.error:
                    why = f"reports {DriverError.describe(f.error)} (code {f.error})"
                elif f.fresh and prev is not None:
                    dt_s = max(1e-4, (f.sampled_ns - prev[0]) * 1e-9)
                    allowed = (max(abs(f.velocity_radps), abs(prev[2])) + 2.0) * dt_s + 0.02
                    step = abs(f.position_rad - prev[1])
                    if step > allowed:
                        why = f"position jumped {step:.3f} rad in {dt_s * 1e3:.1f} ms (a restarted driver?)"
                        jump = Verdict(f"feedback jump: {self.names[j]} motor {self.motor_ids[j]} {why}", "feedback")
                if why:
                    self.mark_out(j, why, d)
            elif (
                self.enter_sent_ns is not None
                and f.fresh
                and f.received_ns > self.enter_sent_ns
                and not f.error
                and silence_ms[j] <= timeout
            ):
                self.motor_mode[j] = True
                self.why[j] = ""
                self.out_of_motor_mode = self._out_text()
                d.changed = True
        return jump

    def mark_out(self, j: int, why: str, d: Decision) -> None:
        if not self.motor_mode[j]:
            return
        self.motor_mode[j] = False
        self.why[j] = why
        self.out_of_motor_mode = self._out_text()
        self.enter_sent_ns = None
        d.events.append(
            (
                "warning",
                f"{self.names[j]} motor {self.motor_ids[j]} {why}: taken as out of motor mode until `exoctl reset`",
            )
        )
        d.changed = True

    def _out_text(self) -> str | None:
        for j in (0, 1):
            if not self.motor_mode[j]:
                return f"{self.names[j]} motor {self.motor_ids[j]} is not in motor mode: run exoctl reset"
        return None

    def reset_blocker(self, fb: Sequence[JointFeedback], silence_ms: Sequence[float], bus_off: bool) -> str | None:
        """Why a reset cannot enter motor mode now (a driver silent or in error, the bus off)."""
        if bus_off:
            return "the bus's CAN controller is off the bus (bus-off): restart it (ip link set ... up restart-ms 100)"
        for j, f in enumerate(fb):
            if silence_ms[j] > self.feedback_timeout_ms or not f.replies:
                age = (
                    "never answered" if math.isinf(silence_ms[j]) or not f.replies else f"silent {silence_ms[j]:.0f} ms"
                )
                return f"{self.names[j]} motor {self.motor_ids[j]} {age}"
            if f.error and self.error_faults:
                what = f"reports {DriverError.describe(f.error)} (code {f.error})"
                return f"{self.names[j]} motor {self.motor_ids[j]} {what}"
        return None

    # -- temperature --------------------------------------------------------------------------
    def temperatures(self, fb: Sequence[JointFeedback], d: Decision) -> None:
        """Each motor's temperature against its bands (an event once per band risen)."""
        g = self.thermal
        for j in (0, 1):
            t = fb[j].temperature_c
            if t is not None and fb[j].fresh and t != g.temperature_c[j]:
                band = g.band[j]
                event = g.observe(j, t)
                if event is not None:
                    d.events.append(event)
                d.changed = d.changed or g.band[j] != band

    def derated_nm(self, torque_max_nm: Pair, hold_nm: Pair) -> Pair | None:
        """The torque limits the temperatures leave (None: no motor derated)."""
        g = self.thermal
        if not g.derating:
            return None
        return g.limit_nm(0, torque_max_nm[0], hold_nm[0]), g.limit_nm(1, torque_max_nm[1], hold_nm[1])

    # -- while torque is on ---------------------------------------------------------------------
    def judge(
        self,
        fb: Sequence[JointFeedback],
        measurements: Sequence[Measurement],
        ages_ms: Sequence[float],
        stale_ms: float,
        sent: tuple[Pair, Pair],
        d: Decision,
    ) -> Verdict | None:
        """The firmware's ranges (the first seconds of a walk) and limp drivers, this cycle.
        sent: (two cycles ago, last cycle) as the drivers decode them."""
        verdict = None
        vr = self.velocity_range
        if not (vr.checked[0] and vr.checked[1]):
            for m in measurements:
                t_s = m.sampled_ns * 1e-9
                verdict = verdict or vr.observe(0, t_s, m.q_rad[0], m.dq_radps[0])
                verdict = verdict or vr.observe(1, t_s, m.q_rad[1], m.dq_radps[1])
        before, last = sent
        for j, f in enumerate(fb):
            # one reply since the last cycle, in time: a backlog's replies report old torques
            if f.fresh and f.arrivals == 1 and ages_ms[j] < stale_ms:
                self.limp.update(j, before[j], last[j], f.torque_nm)
                limp = self.limp.verdict(j, self.motor_ids[j], last[j], f.torque_nm)
                if limp is not None:
                    verdict = verdict or limp
                    self.mark_out(j, "applied no torque when commanded (limp)", d)
        return verdict

    def torque_off(self) -> None:
        """No torque this cycle: the limp count and the range check's intervals restart."""
        self.limp.clear()
        self.velocity_range.clear()

    def state(self, j: int) -> dict[str, Any]:
        return {
            "id": self.motor_ids[j],
            "motor_mode": self.motor_mode[j],
            "why": self.why[j],
            "thermal": self.thermal.band[j].name.lower(),
        }
