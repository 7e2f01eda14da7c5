"""Smooth scalar transitions: minimum-jerk blends and a quintic set-point follower."""

from __future__ import annotations


def min_jerk(u: float) -> tuple[float, float, float]:
    """s(u) = 10u³ − 15u⁴ + 6u⁵ on [0, 1] with ds/du and d²s/du² (clamped outside)."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u2 = u * u
    return (
        u2 * u * (10.0 - 15.0 * u + 6.0 * u2),
        30.0 * u2 * (1.0 - 2.0 * u + u2),
        60.0 * u * (1.0 - 3.0 * u + 2.0 * u2),
    )


class SmoothSetpoint:
    """A value that moves to each new target along a quintic over `duration_s`.

    The quintic starts from the current value, rate and acceleration and ends at the
    target at rest, so a new target mid-transition leaves value, rate and
    acceleration continuous. `integral(t)` is exact (the gait phase integrates speed).
    """

    __slots__ = ("duration_s", "_t0", "_coef", "_base_integral", "_target", "settled_from_s", "_settled_integral")

    def __init__(self, value: float, duration_s: float, t_s: float = 0.0) -> None:
        if not duration_s > 0.0:
            raise ValueError("transition duration must be positive")
        self.duration_s = duration_s
        self._t0 = t_s
        self._coef = (value, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._base_integral = 0.0
        self._target = value
        self.settled_from_s = t_s
        self._settled_integral = 0.0

    @property
    def target(self) -> float:
        return self._target

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(value, rate /s, acceleration /s²) at time t_s."""
        tau = t_s - self._t0
        if tau >= self.duration_s:
            return self._target, 0.0, 0.0
        if tau < 0.0:
            tau = 0.0
        c0, c1, c2, c3, c4, c5 = self._coef
        value = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        rate = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        accel = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
        return value, rate, accel

    def _segment_integral(self, tau: float) -> float:
        d = self.duration_s
        if tau > d:
            return self._segment_integral(d) + (tau - d) * self._target
        c0, c1, c2, c3, c4, c5 = self._coef
        return tau * (c0 + tau * (c1 / 2 + tau * (c2 / 3 + tau * (c3 / 4 + tau * (c4 / 5 + tau * c5 / 6)))))

    def integral(self, t_s: float) -> float:
        """∫ value dt from the construction time to t_s."""
        if t_s >= self.settled_from_s:
            return self._settled_integral + (t_s - self.settled_from_s) * self._target
        return self._base_integral + self._segment_integral(max(0.0, t_s - self._t0))

    def set_target(self, target: float, t_s: float) -> None:
        """Start a transition to `target` at time t_s (t_s must not go back in time)."""
        x0, v0, a0 = self.at(t_s)
        self._base_integral = self.integral(t_s)
        d = self.duration_s
        h = target - x0
        # Quintic with x(0)=x0, x'(0)=v0, x''(0)=a0, x(d)=target, x'(d)=x''(d)=0.
        c3 = (20.0 * h - (12.0 * v0 + 3.0 * a0 * d) * d) / (2.0 * d**3)
        c4 = (-30.0 * h + (16.0 * v0 + 3.0 * a0 * d) * d) / (2.0 * d**4)
        c5 = (12.0 * h - (6.0 * v0 + a0 * d) * d) / (2.0 * d**5)
        self._t0 = t_s
        self._coef = (x0, v0, 0.5 * a0, c3, c4, c5)
        self._target = target
        self.settled_from_s = t_s + d
        self._settled_integral = self._base_integral + self._segment_integral(d)
