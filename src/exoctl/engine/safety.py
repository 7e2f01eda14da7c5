"""The safety supervisor: limits, feedback freshness, driver errors, limp motors, temperature.

It looks at each cycle's measurement and command and says whether to fault and why;
it also saturates the torque command. It never clears a fault by itself: the latch
is the mode machine's, cleared only by an operator reset.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum

from exoctl.config.settings import SafetyConfig
from exoctl.core.modes import Verdict
from exoctl.core.vocabulary import JOINTS, Pair
from exoctl.wire.protocol import DriverError


class SafetySupervisor:
    """Checks one cycle at a time; `saturate` clamps the torque command."""

    # Demanding more than the torque limit this long means control is lost → fault.
    SATURATION_FAULT_S = 0.2

    def __init__(self, cfg: SafetyConfig, period_s: float, joint_names: Sequence[str] = JOINTS) -> None:
        self.names = tuple(joint_names)  # in its messages: hip, knee or left_hip, left_knee
        self.set_config(cfg)
        self.period_s = period_s
        self._saturated_s = [0.0, 0.0]
        self.saturated = [False, False]  # this cycle's command was clamped, per joint

    def set_config(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg
        self._fast = (
            cfg.feedback_timeout_ms,
            cfg.driver_error_faults,
            cfg.position_min_rad,
            cfg.position_max_rad,
            cfg.velocity_max_radps,
        )

    def check(self, q: Pair, dq: Pair, silence_ms: Sequence[float], errors: Sequence[int]) -> Verdict | None:
        """check_feedback, then check_state, as one pass that builds nothing when all is
        well (the usual cycle); NaN fails every comparison, so it takes the slow path."""
        timeout, errors_fault, lo, hi, vmax = self._fast
        if (
            silence_ms[0] <= timeout
            and silence_ms[1] <= timeout
            and not (errors_fault and (errors[0] or errors[1]))
            and lo[0] <= q[0] <= hi[0]
            and lo[1] <= q[1] <= hi[1]
            and -vmax[0] <= dq[0] <= vmax[0]
            and -vmax[1] <= dq[1] <= vmax[1]
        ):
            return None
        return self.check_feedback(silence_ms, errors) or self.check_state(q, dq)

    def check_feedback(self, silence_ms: Sequence[float], errors: Sequence[int]) -> Verdict | None:
        """silence_ms: how long each motor has left our commands unanswered."""
        for j, name in enumerate(self.names):
            if silence_ms[j] > self.cfg.feedback_timeout_ms:
                age = "never answered" if math.isinf(silence_ms[j]) else f"silent {silence_ms[j]:.1f} ms"
                return Verdict(
                    f"feedback timeout: {name} motor {age} (limit {self.cfg.feedback_timeout_ms:g} ms)", "feedback"
                )
        if self.cfg.driver_error_faults:
            for j, name in enumerate(self.names):
                if errors[j]:
                    return Verdict(
                        f"driver error: {name} motor reports {DriverError.describe(errors[j])} (code {errors[j]})",
                        "driver",
                    )
        return None

    def check_state(self, q: Pair, dq: Pair) -> Verdict | None:
        c = self.cfg
        for j, name in enumerate(self.names):
            if not (math.isfinite(q[j]) and math.isfinite(dq[j])):
                return Verdict(f"non-finite feedback on {name}", "feedback")
            if q[j] < c.position_min_rad[j]:
                return Verdict(f"position limit: {name} {q[j]:.3f} rad < {c.position_min_rad[j]:.3f} rad", "position")
            if q[j] > c.position_max_rad[j]:
                return Verdict(f"position limit: {name} {q[j]:.3f} rad > {c.position_max_rad[j]:.3f} rad", "position")
            if abs(dq[j]) > c.velocity_max_radps[j]:
                return Verdict(
                    f"velocity limit: {name} |{dq[j]:.2f}| rad/s > {c.velocity_max_radps[j]:.2f} rad/s", "velocity"
                )
        return None

    def check_tracking(self, q_r: Pair, q: Pair) -> Verdict | None:
        for j, name in enumerate(self.names):
            err = q_r[j] - q[j]
            if abs(err) > self.cfg.tracking_error_max_rad[j]:
                return Verdict(
                    f"tracking error: {name} |q_r − q| = {abs(err):.3f} rad > "
                    f"{self.cfg.tracking_error_max_rad[j]:.3f} rad",
                    "tracking",
                )
        return None

    def start_blocker(self, q: Pair, dq: Pair) -> str | None:
        """Why a walk cannot start from this state (the pose outside the limits, moving)."""
        c = self.cfg
        for j, name in enumerate(self.names):
            if not c.position_min_rad[j] <= q[j] <= c.position_max_rad[j]:
                return (
                    f"{name} at {q[j]:.3f} rad, outside [{c.position_min_rad[j]:.2f}, {c.position_max_rad[j]:.2f}] rad"
                )
            if abs(dq[j]) > 0.5 * c.velocity_max_radps[j]:
                return f"{name} moving at {dq[j]:+.2f} rad/s"
        return None

    def saturate(self, tau: Pair, derated_nm: Pair | None = None) -> tuple[Pair, Verdict | None]:
        """Clamp to ±torque_max (or the lower limit a motor's temperature leaves, `derated_nm`);
        a demand held beyond torque_max for 0.2 s is a fault (beyond a derated limit it is
        what derating means: clamped, no fault)."""
        out = []
        verdict = None
        self.saturated = [False, False]
        for j, name in enumerate(self.names):
            lim = self.cfg.torque_max_nm[j]
            clamp = lim if derated_nm is None else min(lim, derated_nm[j])
            t = tau[j]
            if not math.isfinite(t):
                return (0.0, 0.0), Verdict(f"non-finite torque command on {name}", "torque")
            if t > lim or t < -lim:
                self._saturated_s[j] += self.period_s
                if self._saturated_s[j] >= self.SATURATION_FAULT_S and verdict is None:
                    verdict = Verdict(
                        f"torque limit: {name} demanded {t:.2f} N·m beyond ±{lim:.2f} N·m for "
                        f"{self._saturated_s[j]:.2f} s",
                        "torque",
                    )
            else:
                self._saturated_s[j] = 0.0
            if t > clamp or t < -clamp:
                t = clamp if t > 0 else -clamp
                self.saturated[j] = True
            out.append(t)
        return (out[0], out[1]), verdict

    def reset(self) -> None:
        self._saturated_s = [0.0, 0.0]
        self.saturated = [False, False]


class LimpDetector:
    """A motor that reports no torque while commanded some: out of motor mode (a
    restarted driver), or not applying what it is told.

    The reply is packed before the driver acts on the frame it answers, so a reply
    reports the command of two cycles before: both of the last two commands must be
    over the threshold for a cycle to count. `cycles` in a row → a verdict.
    """

    def __init__(
        self, min_command_nm: float, max_ratio: float, cycles: int, joint_names: Sequence[str] = JOINTS
    ) -> None:
        self.names = tuple(joint_names)
        self.min_command_nm = min_command_nm
        self.max_ratio = max_ratio
        self.cycles = cycles
        self.count = [0, 0]

    def update(self, j: int, sent_before_nm: float, sent_last_nm: float, reported_nm: float) -> bool:
        """One fresh reply of joint j; True while it looks limp (counting)."""
        cmd = min(abs(sent_before_nm), abs(sent_last_nm))
        if cmd >= self.min_command_nm and abs(reported_nm) <= self.max_ratio * cmd:
            self.count[j] += 1
            return True
        self.count[j] = 0
        return False

    def verdict(self, j: int, motor_id: int, sent_nm: float, reported_nm: float) -> Verdict | None:
        if self.count[j] < self.cycles:
            return None
        return Verdict(
            f"limp motor: {self.names[j]} motor {motor_id} applies no torque (commanded {sent_nm:+.2f} N·m, "
            f"reported {reported_nm:+.2f} N·m for {self.count[j]} cycles): not in motor mode?",
            "limp",
        )

    def clear(self) -> None:
        self.count = [0, 0]


class VelocityRangeCheck:
    """Whether the drivers decode with the host's value ranges: the velocity a reply reports
    against the rate of the positions the replies report, per joint, while the leg moves.

    Ranges change with the firmware (an AK80-9's velocity range is ±22.5, ±25.64 or ±50 rad/s
    in different sources): a host with the wrong table decodes every velocity scaled by the
    ratio of the two ranges and sees nothing wrong. Over intervals of BASE_S (the position's
    rate from its two ends, the reported velocity averaged over it), once a joint has moved
    faster than MIN_RATE_RADPS in MIN_INTERVALS of them, the least-squares ratio of reported to
    position rate is its verdict: within TOLERANCE of 1, the joint is checked (for good);
    beyond it, a fault naming the ratio. Until then a joint is undecided (a leg held still).
    An interval with a gap between replies (a paused host or driver: the leg's time and the
    clock's part there) is dropped.
    """

    BASE_S = 0.1  # position noise over it: 1 LSB (0.4 mrad) / 0.1 s = 4 mrad/s
    MIN_RATE_RADPS = 0.1
    MIN_INTERVALS = 20
    TOLERANCE = 0.3  # a wrong table is off by 1.95 (±50 against ±25.64) or more
    MAX_GAP_S = 0.01  # replies further apart (a pause of the host or the drivers): the interval is dropped

    def __init__(self, joint_names: Sequence[str] = JOINTS, motor_ids: Sequence[int] = (1, 2)) -> None:
        self.names = tuple(joint_names)
        self.motor_ids = tuple(motor_ids)
        self.checked = [False, False]
        self.clear()

    def clear(self) -> None:
        """Intervals restart (a stop, a fault): what was judged stays judged."""
        self._anchor: list[tuple[float, float] | None] = [None, None]
        self._last_t = [0.0, 0.0]
        self._integral = [0.0, 0.0]  # ∫ reported velocity dt since the anchor
        self._sxy = [0.0, 0.0]
        self._sxx = [0.0, 0.0]
        self._n = [0, 0]

    def observe(self, j: int, t_s: float, q_rad: float, dq_radps: float) -> Verdict | None:
        """One reply of joint j (its sample time, position, velocity); a verdict once judged wrong."""
        if self.checked[j] or not (math.isfinite(q_rad) and math.isfinite(dq_radps)):
            return None
        anchor = self._anchor[j]
        if anchor is None or not 0.0 < t_s - self._last_t[j] <= self.MAX_GAP_S:
            self._anchor[j], self._last_t[j], self._integral[j] = (t_s, q_rad), t_s, 0.0
            return None
        self._integral[j] += dq_radps * (t_s - self._last_t[j])
        self._last_t[j] = t_s
        t0, q0 = anchor
        span = t_s - t0
        if span < self.BASE_S:
            return None
        rate = (q_rad - q0) / span
        reported = self._integral[j] / span
        self._anchor[j], self._integral[j] = (t_s, q_rad), 0.0
        if abs(rate) < self.MIN_RATE_RADPS:
            return None
        self._sxy[j] += reported * rate
        self._sxx[j] += rate * rate
        self._n[j] += 1
        if self._n[j] < self.MIN_INTERVALS:
            return None
        ratio = self._sxy[j] / self._sxx[j]
        if abs(ratio - 1.0) <= self.TOLERANCE:
            self.checked[j] = True
            return None
        return Verdict(
            f"velocity range: {self.names[j]} motor {self.motor_ids[j]} reports {ratio:.2f}× the rate of its "
            "own positions: the host decodes with another range than its firmware's (config/motor_models.toml)",
            "firmware",
        )


class ThermalBand(IntEnum):
    """Where a motor's temperature is among its model's bands (MotorLimits.temperature_*)."""

    OK = 0
    WARM = 1  # above temperature_warn_c: said once
    DERATING = 2  # above temperature_derate_c: the torque limit falls towards the hold torque
    HOT = 3  # at temperature_stop_c: the walk stops safely (hold → release), never a fault


class ThermalGuard:
    """Each motor's temperature against its bands, and the torque limit it leaves.

    In the derating band the limit falls linearly from safety.torque_max_nm (at
    temperature_derate_c) to safety.temperature_hold_nm (at temperature_stop_c): enough to
    blend to standing and hold, so the stop that follows needs nothing the motor cannot give.
    A band is left only HYSTERESIS_C below its edge, and each band is said once until the motor
    is back below its warning (a temperature that swings with the stride says nothing twice)."""

    HYSTERESIS_C = 2.0

    def __init__(
        self,
        joint_names: Sequence[str],
        motor_ids: Sequence[int],
        warn_c: Sequence[float],
        derate_c: Sequence[float],
        stop_c: Sequence[float],
    ) -> None:
        self.names = tuple(joint_names)
        self.motor_ids = tuple(motor_ids)
        self.warn_c, self.derate_c, self.stop_c = tuple(warn_c), tuple(derate_c), tuple(stop_c)
        self.temperature_c: list[int | None] = [None, None]
        self.band = [ThermalBand.OK, ThermalBand.OK]
        self._said = [ThermalBand.OK, ThermalBand.OK]  # the highest band said, until the motor is OK again
        self.derating = False  # any joint in its derating band or hotter

    def observe(self, j: int, temperature_c: int) -> tuple[str, str] | None:
        """A new reading of joint j (°C, the firmware's offset taken off); the event if its band rose."""
        self.temperature_c[j] = temperature_c
        edges = (self.warn_c[j], self.derate_c[j], self.stop_c[j])
        band = self.band[j]
        new = ThermalBand.OK
        for b, edge in enumerate(edges, 1):
            if temperature_c >= edge or (band >= b and temperature_c > edge - self.HYSTERESIS_C):
                new = ThermalBand(b)
        self.band[j] = new
        self.derating = self.band[0] >= ThermalBand.DERATING or self.band[1] >= ThermalBand.DERATING
        if new == ThermalBand.OK:
            self._said[j] = new
        if new <= band or new <= self._said[j]:
            return None
        self._said[j] = new
        what = f"{self.names[j]} motor {self.motor_ids[j]} at {temperature_c} °C"
        if new == ThermalBand.WARM:
            return ("warning", f"temperature: {what} (warning above {self.warn_c[j]:g} °C)")
        if new == ThermalBand.DERATING:
            return (
                "warning",
                f"temperature: {what}: torque derated above {self.derate_c[j]:g} °C, "
                f"a safe stop at {self.stop_c[j]:g} °C",
            )
        return ("error", f"temperature: {what} reached its limit {self.stop_c[j]:g} °C: stopping safely")

    def limit_nm(self, j: int, torque_max_nm: float, hold_nm: float) -> float:
        """The torque limit joint j's temperature leaves."""
        t = self.temperature_c[j]
        if t is None or self.band[j] < ThermalBand.DERATING:
            return torque_max_nm
        span = self.stop_c[j] - self.derate_c[j]
        frac = min(max((t - self.derate_c[j]) / span, 0.0), 1.0)
        hold = min(hold_nm, torque_max_nm)
        return torque_max_nm - (torque_max_nm - hold) * frac

    def hot(self) -> str | None:
        """Why a walk must stop now (a motor at its limit), or None."""
        for j in (0, 1):
            if self.band[j] == ThermalBand.HOT:
                return f"{self.names[j]} motor {self.motor_ids[j]} at {self.temperature_c[j]} °C"
        return None

    def start_blocker(self) -> str | None:
        """A walk starts only with every motor below its derating band."""
        for j in (0, 1):
            if self.band[j] >= ThermalBand.DERATING:
                return (
                    f"{self.names[j]} motor {self.motor_ids[j]} at {self.temperature_c[j]} °C: "
                    f"let it cool below {self.derate_c[j] - self.HYSTERESIS_C:g} °C"
                )
        return None
