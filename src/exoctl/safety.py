"""The safety supervisor: limits, feedback freshness, driver errors → a latched fault.

It looks at each cycle's measurement and command and says whether to fault and why;
it also saturates the torque command. It never clears a fault by itself: the latch
is the daemon's, cleared only by an operator reset.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .config import JOINTS, SafetyConfig
from .protocol import DriverError

Pair = tuple[float, float]


@dataclass(frozen=True)
class Verdict:
    cause: str  # one line, e.g. "position limit: knee 1.52 rad > 1.50 rad"
    kind: str   # position | velocity | torque | tracking | feedback | driver | loop | estop


class SafetySupervisor:
    """Checks one cycle at a time; `saturate` clamps the torque command."""

    # Demanding more than the torque limit this long means control is lost → fault.
    SATURATION_FAULT_S = 0.2

    def __init__(self, cfg: SafetyConfig, period_s: float) -> None:
        self.cfg = cfg
        self.period_s = period_s
        self._saturated_s = [0.0, 0.0]
        self.saturated_cycles = 0

    def set_config(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg

    def check_feedback(self, silence_ms: list[float], errors: list[int]) -> Verdict | None:
        """silence_ms: how long each motor has left our commands unanswered."""
        for j, name in enumerate(JOINTS):
            if silence_ms[j] > self.cfg.feedback_timeout_ms:
                age = "never answered" if math.isinf(silence_ms[j]) else f"silent {silence_ms[j]:.1f} ms"
                return Verdict(f"feedback timeout: {name} motor {age} (limit {self.cfg.feedback_timeout_ms:g} ms)",
                               "feedback")
        if self.cfg.driver_error_faults:
            for j, name in enumerate(JOINTS):
                if errors[j]:
                    return Verdict(f"driver error: {name} motor reports {DriverError.describe(errors[j])} "
                                   f"(code {errors[j]})", "driver")
        return None

    def check_state(self, q: Pair, dq: Pair) -> Verdict | None:
        c = self.cfg
        for j, name in enumerate(JOINTS):
            if not (math.isfinite(q[j]) and math.isfinite(dq[j])):
                return Verdict(f"non-finite feedback on {name}", "feedback")
            if q[j] < c.position_min_rad[j]:
                return Verdict(f"position limit: {name} {q[j]:.3f} rad < {c.position_min_rad[j]:.3f} rad", "position")
            if q[j] > c.position_max_rad[j]:
                return Verdict(f"position limit: {name} {q[j]:.3f} rad > {c.position_max_rad[j]:.3f} rad", "position")
            if abs(dq[j]) > c.velocity_max_radps[j]:
                return Verdict(f"velocity limit: {name} |{dq[j]:.2f}| rad/s > {c.velocity_max_radps[j]:.2f} rad/s",
                               "velocity")
        return None

    def check_tracking(self, q_r: Pair, q: Pair) -> Verdict | None:
        for j, name in enumerate(JOINTS):
            err = q_r[j] - q[j]
            if abs(err) > self.cfg.tracking_error_max_rad[j]:
                return Verdict(f"tracking error: {name} |q_r − q| = {abs(err):.3f} rad > "
                               f"{self.cfg.tracking_error_max_rad[j]:.3f} rad", "tracking")
        return None

    def saturate(self, tau: Pair) -> tuple[Pair, Verdict | None]:
        """Clamp to ±torque_max; a demand held beyond it for 0.2 s is a fault."""
        out = []
        verdict = None
        for j, name in enumerate(JOINTS):
            lim = self.cfg.torque_max_nm[j]
            t = tau[j]
            if not math.isfinite(t):
                return (0.0, 0.0), Verdict(f"non-finite torque command on {name}", "torque")
            if t > lim or t < -lim:
                self.saturated_cycles += 1
                self._saturated_s[j] += self.period_s
                if self._saturated_s[j] >= self.SATURATION_FAULT_S and verdict is None:
                    verdict = Verdict(f"torque limit: {name} demanded {t:.2f} N·m beyond ±{lim:.2f} N·m for "
                                      f"{self._saturated_s[j]:.2f} s", "torque")
                t = lim if t > 0 else -lim
            else:
                self._saturated_s[j] = 0.0
            out.append(t)
        return (out[0], out[1]), verdict

    def reset(self) -> None:
        self._saturated_s = [0.0, 0.0]
