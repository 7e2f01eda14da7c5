"""Interaction-torque observers: SHESO (paper eq. 5) and the linear ESO baseline.

Both estimate x = (q, q̇, τ_ext) from the measured joint state and the torque the
motors applied, using the leg model's M, C·, G at the measured state.

Discretisation: each `update` integrates the continuous observer with classical RK4
over one control period. The applied torque is held (it was, by the drivers); the
measurement is interpolated linearly between the period's two samples, so the model
terms at RK4's stages are those of the leg where it was then (holding the newest
sample instead leaves an O(dt) bias of ~1e-3 N·m in the estimate). SHESO has a
lightly damped mode at 100–270 rad/s: forward Euler at 1 ms is unstable for the
light (`exo`) leg, RK4's stability interval (|λh| < 2.78) covers it at 1 kHz and well
beyond.

SHESO's sliding variable s1 = ė1 + γe1 is implicit, since ė1 itself contains
α1ω·tanh(s1): per joint we solve s + α1ω·tanh(s) = e2 + γe1 exactly by Newton (the
left side is strictly increasing and concave for s > 0, so Newton from b/(1 + a)
converges monotonically). A backward difference of e1 instead falls into a period-2
oscillation and diverges.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from exoctl.core.model import LegModel
from exoctl.core.spec import spec
from exoctl.core.vocabulary import Pair

State6 = tuple[float, float, float, float, float, float]  # x̂1 (2), x̂2 (2), x̂3 (2)
Deriv = Callable[[float, float, float, float, float, float], State6]


def _solve(a: float, b: float) -> tuple[float, float]:
    """(s, tanh s) with s + a·tanh(s) = b, a ≥ 0; Newton from b/(1 + a)."""
    s = b / (1.0 + a)
    th = math.tanh(s)
    r = s + a * th - b
    tol = 4e-16 * (abs(b) + 1e-300)
    for _ in range(100):
        if -tol <= r <= tol:
            break
        step = r / (1.0 + a * (1.0 - th * th))
        s -= step
        th = math.tanh(s)
        r = s + a * th - b
        if step == 0.0:
            break
    return s, th


def solve_sliding_variable(a: float, b: float) -> float:
    """The s with s + a·tanh(s) = b (a ≥ 0), to machine precision."""
    return _solve(a, b)[0]


def sliding_tanh(a: float, b: float) -> float:
    """tanh(s) for that s."""
    return _solve(a, b)[1]


@dataclass(frozen=True)
class ShesoGains:
    """Eq. 5 gains per joint (hip, knee): γ (1/s), α1..α3 (-), ω (rad/s)."""

    gamma: Pair = spec((1.0, 1.0), gt=0.0, lt=1e4)
    alpha1: Pair = spec((3.0, 3.0), gt=0.0, lt=1e4)
    alpha2: Pair = spec((5.0, 5.0), gt=0.0, lt=1e4)
    alpha3: Pair = spec((14.0, 10.0), gt=0.0, lt=1e4)
    omega_radps: Pair = spec((15.0, 13.0), gt=0.0, lt=1e3)

    def __post_init__(self) -> None:
        for name in ("gamma", "alpha1", "alpha2", "alpha3", "omega_radps"):
            for v in getattr(self, name):
                if not (math.isfinite(v) and v > 0.0):
                    raise ValueError(f"SHESO {name} must be finite and positive, got {v!r}")


@dataclass(frozen=True)
class EsoGains:
    """Linear ESO bandwidth per joint (rad/s): gains 3ω, 3ω², and M·ω³ on the torque state."""

    omega_radps: Pair = spec((15.0, 13.0), gt=0.0, lt=1e3)

    def __post_init__(self) -> None:
        for v in self.omega_radps:
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ESO omega must be finite and positive, got {v!r}")


def rk4_6(start: Deriv, mid: Deriv, end: Deriv, x: State6, h: float) -> State6:
    """One RK4 step of a 6-state system whose inputs differ at the start, middle and
    end of the step (unrolled: this runs at every control period)."""
    x0, x1, x2, x3, x4, x5 = x
    hh = 0.5 * h
    a0, a1, a2, a3, a4, a5 = start(x0, x1, x2, x3, x4, x5)
    b0, b1, b2, b3, b4, b5 = mid(x0 + hh * a0, x1 + hh * a1, x2 + hh * a2, x3 + hh * a3, x4 + hh * a4, x5 + hh * a5)
    c0, c1, c2, c3, c4, c5 = mid(x0 + hh * b0, x1 + hh * b1, x2 + hh * b2, x3 + hh * b3, x4 + hh * b4, x5 + hh * b5)
    d0, d1, d2, d3, d4, d5 = end(x0 + h * c0, x1 + h * c1, x2 + h * c2, x3 + h * c3, x4 + h * c4, x5 + h * c5)
    w = h / 6.0
    return (
        x0 + w * (a0 + 2.0 * (b0 + c0) + d0),
        x1 + w * (a1 + 2.0 * (b1 + c1) + d1),
        x2 + w * (a2 + 2.0 * (b2 + c2) + d2),
        x3 + w * (a3 + 2.0 * (b3 + c3) + d3),
        x4 + w * (a4 + 2.0 * (b4 + c4) + d4),
        x5 + w * (a5 + 2.0 * (b5 + c5) + d5),
    )


Terms = tuple[float, ...]  # model terms at one measurement, see LegModel.observer_terms


class _Observer:
    """Shared state handling: x̂, the previous measurement's model terms, the update."""

    def __init__(self, model: LegModel) -> None:
        self.model = model
        self.x: State6 = (0.0,) * 6
        self._prev: Terms | None = None

    def reset(self, q: Pair, dq: Pair, tau_ext_nm: Pair = (0.0, 0.0)) -> None:
        """Start from the measured state with the given torque estimate (default 0)."""
        self.x = (q[0], q[1], dq[0], dq[1], tau_ext_nm[0], tau_ext_nm[1])
        self._prev = self.model.observer_terms(q[0], q[1], dq[0], dq[1])

    @property
    def tau_ext_nm(self) -> Pair:
        return self.x[4], self.x[5]

    def reseat(self, q: Pair, dq: Pair) -> None:
        """Put x̂1, x̂2 on the measurement and keep the torque estimate: after a gap in
        the measurements (a loop that was not scheduled), integrating across it with
        one held torque would read the gap's unmodelled torque as a patient's impulse."""
        self.x = (q[0], q[1], dq[0], dq[1], self.x[4], self.x[5])
        self._prev = self.model.observer_terms(q[0], q[1], dq[0], dq[1])

    def _deriv(self, terms: Terms, tau: Pair) -> Deriv:
        raise NotImplementedError

    def update(self, q: Pair, dq: Pair, tau_applied_nm: Pair, dt_s: float, max_step_s: float | None = None) -> Pair:
        """Advance dt_s to the measurement (q, q̇) with the torque applied over it.

        Model terms enter RK4 at the measured states of the interval's start and end and
        at their mean for the middle stages (the measurement's first-order hold). An
        interval longer than max_step_s (the loop missed cycles) is cut into steps, the
        measurement interpolated between its two ends.
        """
        terms = self.model.observer_terms
        now = terms(q[0], q[1], dq[0], dq[1])
        prev = self._prev or now
        n = 1 if max_step_s is None or dt_s <= max_step_s * 1.5 else min(200, math.ceil(dt_s / max_step_s - 1e-9))
        h = dt_s / n
        start = prev
        x = self.x
        for i in range(1, n + 1):
            if n == 1:
                end = now
            elif i == n:
                end = now
            else:
                f = i / n
                end = terms(*(prev[j] + f * (now[j] - prev[j]) for j in range(4)))
            mid = terms(
                0.5 * (start[0] + end[0]),
                0.5 * (start[1] + end[1]),
                0.5 * (start[2] + end[2]),
                0.5 * (start[3] + end[3]),
            )
            x = rk4_6(
                self._deriv(start, tau_applied_nm),
                self._deriv(mid, tau_applied_nm),
                self._deriv(end, tau_applied_nm),
                x,
                h,
            )
            start = end
        self.x = x
        self._prev = now
        return self.x[4], self.x[5]


class Sheso(_Observer):
    """Sliding-mode hyperbolic ESO (eq. 5); x̂3 is the interaction torque estimate (N·m)."""

    def __init__(self, model: LegModel, gains: ShesoGains = ShesoGains()) -> None:
        super().__init__(model)
        self.set_gains(gains)

    def set_gains(self, gains: ShesoGains) -> None:
        self.gains = gains
        w1, w2 = gains.omega_radps
        self._a1 = (gains.alpha1[0] * w1, gains.alpha1[1] * w2)
        self._a2 = (gains.alpha2[0] * w1**2, gains.alpha2[1] * w2**2)
        self._a3 = (gains.alpha3[0] * w1**3, gains.alpha3[1] * w2**3)

    def _deriv(self, terms: Terms, tau: Pair) -> Deriv:
        q1, q2, w1, w2, i11, i12, i22, c11, c12, c21, g1, g2, _, _, _ = terms
        f1 = tau[0] - g1
        f2 = tau[1] - g2
        (a1h, a1k), (a2h, a2k), (a3h, a3k) = self._a1, self._a2, self._a3
        gh, gk = self.gains.gamma
        d1h = 1.0 / (1.0 + a1h)
        d1k = 1.0 / (1.0 + a1k)
        tanh = math.tanh
        solve = _solve

        def deriv(x1a: float, x1b: float, x2a: float, x2b: float, x3a: float, x3b: float) -> State6:
            # _solve inlined for its usual exit (start + one Newton step is exact to
            # rounding for |s1| < 0.01); the full solver only when the residual says so.
            b = (w1 - x2a) + gh * (q1 - x1a)
            s = b * d1h
            th1 = tanh(s)
            s -= (s + a1h * th1 - b) / (1.0 + a1h * (1.0 - th1 * th1))
            th1 = tanh(s)
            r = s + a1h * th1 - b
            if r * r > 1e-26 * b * b:
                th1 = solve(a1h, b)[1]
            b = (w2 - x2b) + gk * (q2 - x1b)
            s = b * d1k
            th2 = tanh(s)
            s -= (s + a1k * th2 - b) / (1.0 + a1k * (1.0 - th2 * th2))
            th2 = tanh(s)
            r = s + a1k * th2 - b
            if r * r > 1e-26 * b * b:
                th2 = solve(a1k, b)[1]
            r1 = f1 + x3a - c11 * x2a - c12 * x2b
            r2 = f2 + x3b - c21 * x2a
            return (
                x2a + a1h * th1,
                x2b + a1k * th2,
                i11 * r1 + i12 * r2 + a2h * th1,
                i12 * r1 + i22 * r2 + a2k * th2,
                a3h * th1,
                a3k * th2,
            )

        return deriv


class Eso(_Observer):
    """The paper's "traditional ESO" baseline, position-only innovation.

    The torque state is driven by M·ω³·e1 (torque units): without M, x̂3 enters the
    velocity dynamics through M⁻¹ and the continuous-time ESO is unstable for these legs.
    """

    def __init__(self, model: LegModel, gains: EsoGains = EsoGains()) -> None:
        super().__init__(model)
        self.gains = gains

    def _deriv(self, terms: Terms, tau: Pair) -> Deriv:
        q1, q2, _, _, i11, i12, i22, c11, c12, c21, g1, g2, m11, m12, m22 = terms
        f1 = tau[0] - g1
        f2 = tau[1] - g2
        wh, wk = self.gains.omega_radps
        l1h, l1k = 3.0 * wh, 3.0 * wk
        l2h, l2k = 3.0 * wh * wh, 3.0 * wk * wk
        l3h, l3k = wh**3, wk**3

        def deriv(x1a: float, x1b: float, x2a: float, x2b: float, x3a: float, x3b: float) -> State6:
            e1 = q1 - x1a
            e2 = q2 - x1b
            r1 = f1 + x3a - c11 * x2a - c12 * x2b
            r2 = f2 + x3b - c21 * x2a
            z1 = l3h * e1
            z2 = l3k * e2
            return (
                x2a + l1h * e1,
                x2b + l1k * e2,
                i11 * r1 + i12 * r2 + l2h * e1,
                i12 * r1 + i22 * r2 + l2k * e2,
                m11 * z1 + m12 * z2,
                m12 * z1 + m22 * z2,
            )

        return deriv


OBSERVER_KINDS = ("sheso", "eso")


def make_observer(kind: str, model: LegModel, sheso: ShesoGains, eso: EsoGains) -> Sheso | Eso:
    """The observer a config or a scenario names by its kind."""
    if kind == "sheso":
        return Sheso(model, sheso)
    if kind == "eso":
        return Eso(model, eso)
    raise ValueError(f"unknown observer {kind!r} (known: {', '.join(OBSERVER_KINDS)})")
