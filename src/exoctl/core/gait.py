"""Desired gait q_d(t) with live cadence / range-of-motion scaling and smooth starts and
stops: the paper's (eq. 31), or a healthy adult's at a walking speed (core/normative.py).

Every trajectory evaluates to a `JointTrajectory`: (q1, q2, q̇1, q̇2, q̈1, q̈2) in rad,
rad/s, rad/s². Speed and amplitude follow quintic set-points, starts and stops are
minimum-jerk blends between trajectories, so q_d and q̇_d stay continuous whatever
the operator does and whenever.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from exoctl.core.normative import HIP_MEAN_DEG, KNEE_MEAN_DEG, STRIDE_S, excursion_factor, stride_time_s
from exoctl.core.smooth import SmoothSetpoint, min_jerk

JointTrajectory = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class FourierSeries:
    """q(φ) = a0 + Σ a_k cos(w_k φ) + b_k sin(w_k φ) for one joint; an amplitude scales it
    about `pivot` (its mean a0 unless given)."""

    a0: float
    terms: tuple[tuple[float, float, float], ...]  # (w_k rad/s, a_k rad, b_k rad)
    pivot: float | None = None
    center: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        w1 = self.terms[0][0] if self.terms else 0.0
        harmonic = bool(self.terms) and all(
            abs(w - (k + 1) * w1) <= 1e-9 * (k + 1) * abs(w1) for k, (w, _, _) in enumerate(self.terms)
        )
        object.__setattr__(self, "_base_radps", w1 if harmonic else None)
        # what an amplitude scales the joint's motion about (an attribute: the cycle reads it each period)
        object.__setattr__(self, "center", self.a0 if self.pivot is None else self.pivot)

    @property
    def cycle_s(self) -> float:
        """The period of its fundamental, in seconds of gait at speed 1."""
        return 2.0 * math.pi / self.terms[0][0] if self.terms else math.inf

    def evaluate(self, phase_s: float) -> tuple[float, float, float]:
        """(q, dq/dφ, d²q/dφ²) at phase φ (seconds of gait at speed 1)."""
        q = self.a0
        dq = 0.0
        ddq = 0.0
        base = self._base_radps  # type: ignore[attr-defined]
        if base is not None:
            # w_k = k·w_1 (eq. 31 is): angle-addition recurrences, one sin/cos in all.
            c1 = math.cos(base * phase_s)
            s1 = math.sin(base * phase_s)
            c, s = c1, s1
            for w, a, b in self.terms:
                q += a * c + b * s
                dq += w * (b * c - a * s)
                ddq -= w * w * (a * c + b * s)
                c, s = c * c1 - s * s1, s * c1 + c * s1
            return q, dq, ddq
        for w, a, b in self.terms:
            c = math.cos(w * phase_s)
            s = math.sin(w * phase_s)
            q += a * c + b * s
            dq += w * (b * c - a * s)
            ddq -= w * w * (a * c + b * s)
        return q, dq, ddq

    @classmethod
    def fit(
        cls, samples_rad: tuple[float, ...], cycle_s: float, harmonics: int, pivot: float | None = None
    ) -> FourierSeries:
        """The least-squares series of `harmonics` harmonics through samples equally spaced over
        one cycle from phase 0 (for equally spaced samples: the truncated DFT)."""
        n = len(samples_rad)
        if n < 2 * harmonics + 1 or not (math.isfinite(cycle_s) and cycle_s > 0.0):
            raise ValueError(f"a fit of {harmonics} harmonics needs {2 * harmonics + 1} samples and a positive cycle")
        w1 = 2.0 * math.pi / cycle_s
        terms = []
        for k in range(1, harmonics + 1):
            a = 2.0 / n * sum(x * math.cos(2.0 * math.pi * k * i / n) for i, x in enumerate(samples_rad))
            b = 2.0 / n * sum(x * math.sin(2.0 * math.pi * k * i / n) for i, x in enumerate(samples_rad))
            terms.append((k * w1, a, b))
        return cls(sum(samples_rad) / n, tuple(terms), pivot)


# Eq. 31 exactly as printed (the hip's 0.4348 and 0.6522 terms share coefficients in
# the paper; kept, since that is the published gait).
PAPER_HIP = FourierSeries(
    0.08335,
    (
        (0.2174, 0.002038, -0.008812),
        (0.4348, 0.04158, 0.004634),
        (0.6522, 0.04158, 0.004634),
        (0.8696, -0.1409, 0.1545),
        (1.087, 0.04073, 0.04348),
    ),
)
PAPER_KNEE = FourierSeries(
    0.4202,
    (
        (0.3142, 0.02816, -0.0415),
        (0.6284, 0.0939, -0.09252),
        (0.9426, -0.2007, 0.3199),
        (1.2568, -0.08075, 0.09316),
        (1.571, -0.03518, 0.2463),
    ),
)


# A healthy adult's hip and knee over one stride from heel strike (Winter 1991, natural cadence:
# core/normative.py), six harmonics (within 0.32° of the hip's table, 0.87° of the knee's); phase
# in seconds of the source's own stride, so a cadence factor 1 is its 1.14 s. The hip's excursion
# scales about its mean, the knee's about its full extension (a slower stride flexes the knee
# less; it still straightens at heel strike).
NORMAL_HARMONICS = 6
NORMAL_HIP = FourierSeries.fit(tuple(math.radians(x) for x in HIP_MEAN_DEG), STRIDE_S, NORMAL_HARMONICS)
NORMAL_KNEE = FourierSeries.fit(
    tuple(math.radians(x) for x in KNEE_MEAN_DEG), STRIDE_S, NORMAL_HARMONICS, pivot=math.radians(min(KNEE_MEAN_DEG))
)
GAIT_KINDS = ("paper", "normal")


class Trajectory(Protocol):
    def evaluate(self, t_s: float) -> JointTrajectory: ...


class Hold:
    """A fixed pose at rest."""

    def __init__(self, q1_rad: float, q2_rad: float) -> None:
        self.pose = (q1_rad, q2_rad, 0.0, 0.0, 0.0, 0.0)

    def evaluate(self, t_s: float) -> JointTrajectory:
        return self.pose


class GaitPattern:
    """Eq. 31 on a phase φ with φ' = speed(t), scaled about its mean by amplitude(t)."""

    def __init__(
        self,
        hip: FourierSeries,
        knee: FourierSeries,
        speed: float,
        amplitude: float,
        transition_s: float,
        t_s: float = 0.0,
        phase_offset_s: float = 0.0,
    ) -> None:
        """phase_offset_s: this leg's gait runs this far behind phase 0 (seconds of gait at speed 1)."""
        self.hip = hip
        self.knee = knee
        self.phase_offset_s = phase_offset_s
        self.speed = SmoothSetpoint(speed, transition_s, t_s)
        self.amplitude = SmoothSetpoint(amplitude, transition_s, t_s)
        self._phase_origin = self.speed.integral(t_s)
        self.last_phase_s = -phase_offset_s  # the phase of the latest evaluate()

    def restart(self, t_s: float) -> None:
        """Phase 0 at t_s (a new walk starts from the gait's beginning)."""
        self._phase_origin = self.speed.integral(t_s)

    def phase_s(self, t_s: float) -> float:
        return self.speed.integral(t_s) - self._phase_origin - self.phase_offset_s

    def evaluate(self, t_s: float) -> JointTrajectory:
        self.last_phase_s = phase = self.phase_s(t_s)
        if t_s >= self.speed.settled_from_s and t_s >= self.amplitude.settled_from_s:
            # No transition under way (the usual case): constant speed and amplitude.
            sp = self.speed.target
            am = self.amplitude.target
            hip, knee = self.hip, self.knee
            f1, df1, ddf1 = hip.evaluate(phase)
            f2, df2, ddf2 = knee.evaluate(phase)
            k1 = am * sp
            k2 = k1 * sp
            return (
                hip.center + am * (f1 - hip.center),
                knee.center + am * (f2 - knee.center),
                k1 * df1,
                k1 * df2,
                k2 * ddf1,
                k2 * ddf2,
            )
        sp, dsp, _ = self.speed.at(t_s)
        am, dam, ddam = self.amplitude.at(t_s)
        out = []
        for series in (self.hip, self.knee):
            f, df, ddf = series.evaluate(phase)
            dev = f - series.center
            q = series.center + am * dev
            dq = dam * dev + am * df * sp
            ddq = ddam * dev + 2.0 * dam * df * sp + am * (ddf * sp * sp + df * dsp)
            out.append((q, dq, ddq))
        (q1, dq1, ddq1), (q2, dq2, ddq2) = out
        return q1, q2, dq1, dq2, ddq1, ddq2


class Blend:
    """Minimum-jerk blend from one trajectory into another over [t0, t0 + T]."""

    def __init__(self, source: Trajectory, target: Trajectory, t0_s: float, duration_s: float) -> None:
        self.source = source
        self.target = target
        self.t0_s = t0_s
        self.duration_s = duration_s

    def done(self, t_s: float) -> bool:
        return t_s >= self.t0_s + self.duration_s

    def evaluate(self, t_s: float) -> JointTrajectory:
        s, ds, dds = min_jerk((t_s - self.t0_s) / self.duration_s)
        ds /= self.duration_s
        dds /= self.duration_s**2
        a = self.source.evaluate(t_s)
        b = self.target.evaluate(t_s)
        out = [0.0] * 6
        for j in (0, 1):
            dq0 = b[j] - a[j]
            dv = b[j + 2] - a[j + 2]
            out[j] = a[j] + s * dq0
            out[j + 2] = a[j + 2] + s * dv + ds * dq0
            out[j + 4] = a[j + 4] + s * (b[j + 4] - a[j + 4]) + 2.0 * ds * dv + dds * dq0
        return out[0], out[1], out[2], out[3], out[4], out[5]


class GaitGenerator:
    """The desired trajectory the controller follows: hold, start, walk, stop.

    Starts blend from a given pose (the leg's measured pose) into the gait from its
    phase 0; stops blend from wherever the reference is into the standing pose.
    """

    def __init__(
        self,
        speed: float = 1.0,
        amplitude: float = 1.0,
        transition_s: float = 2.0,
        start_s: float = 3.0,
        stop_s: float = 3.0,
        stand_rad: tuple[float, float] = (0.0, 0.0),
        phase_offset: float = 0.0,
        kind: str = "paper",
        speed_kmh: float = 2.0,
        body_height_m: float = 1.75,
    ) -> None:
        """kind "paper": eq. 31 at cadence factor `speed` (its hip and knee series have different
        fundamentals, 0.2174 and 0.3142 rad/s, no common stride: a cycle here is the hip's, 28.9 s
        at speed 1). kind "normal": a healthy adult's stride (core/normative.py) at `speed_kmh` for
        `body_height_m`, cadence and excursion by the published relations; `speed` is not used.
        amplitude scales the excursion about each joint's pivot (its mean; the normal knee's full
        extension). phase_offset: in gait cycles, this leg behind the other (0.5: half a cycle)."""
        for name, value in (
            ("speed", speed),
            ("amplitude", amplitude),
            ("transition_s", transition_s),
            ("start_s", start_s),
            ("stop_s", stop_s),
            ("speed_kmh", speed_kmh),
            ("body_height_m", body_height_m),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"gait {name} must be finite and positive, got {value!r}")
        if not (math.isfinite(phase_offset) and 0.0 <= phase_offset < 1.0):
            raise ValueError(f"gait phase_offset must be in [0, 1) cycles, got {phase_offset!r}")
        if kind not in GAIT_KINDS:
            raise ValueError(f"gait kind must be one of {', '.join(GAIT_KINDS)}, got {kind!r}")
        self.kind = kind
        self.body_height_m = body_height_m
        self.speed_kmh = speed_kmh
        self.amplitude = amplitude
        hip, knee = (NORMAL_HIP, NORMAL_KNEE) if kind == "normal" else (PAPER_HIP, PAPER_KNEE)
        cadence, excursion = self._shape(speed, amplitude)
        self.pattern = GaitPattern(
            hip, knee, cadence, excursion, transition_s, phase_offset_s=phase_offset * hip.cycle_s
        )
        self.start_s = start_s
        self.stop_s = stop_s
        self.stand_rad = stand_rad
        self._current: Trajectory = Hold(*stand_rad)
        self._walking = False

    def _shape(self, speed: float, amplitude: float) -> tuple[float, float]:
        """(the pattern's cadence factor, its excursion factor) for this gait."""
        if self.kind == "normal":
            cadence = STRIDE_S / stride_time_s(self.speed_kmh, self.body_height_m)
            return cadence, amplitude * excursion_factor(self.speed_kmh, self.body_height_m)
        return speed, amplitude

    @property
    def walking(self) -> bool:
        """True from a start until a stop is requested."""
        return self._walking

    def settled(self, t_s: float) -> bool:
        """True when holding a pose with no blend under way."""
        self._collapse(t_s)
        return isinstance(self._current, Hold)

    def cycles(self) -> float:
        """Gait cycles walked since the start, at the latest evaluate() (0.0 at the start,
        2.25: a quarter into the third; this leg's offset below 0), NaN unless walking: the
        stride counter's clock (strides.py)."""
        if not self._walking:
            return math.nan
        return self.pattern.last_phase_s / self.pattern.hip.cycle_s

    def walk_now(self, t_s: float) -> None:
        """Be on the gait at t_s with no blend (the paper's simulations start so)."""
        self.pattern.restart(t_s)
        self._current = self.pattern
        self._walking = True

    def start(self, t_s: float, pose_rad: tuple[float, float]) -> None:
        """Blend from `pose_rad` (at rest) into the gait's phase 0 (this leg's offset) over start_s."""
        self.pattern.restart(t_s)
        self._current = Blend(Hold(*pose_rad), self.pattern, t_s, self.start_s)
        self._walking = True

    def stop(self, t_s: float) -> None:
        """Blend from the current reference to the standing pose over stop_s."""
        self._collapse(t_s)
        self._current = Blend(self._current, Hold(*self.stand_rad), t_s, self.stop_s)
        self._walking = False

    def hold(self, pose_rad: tuple[float, float]) -> None:
        """Hold `pose_rad` at once (idle / after a fault: no motion requested)."""
        self._current = Hold(*pose_rad)
        self._walking = False

    def set_speed(self, t_s: float, speed: float) -> None:
        """The paper gait's cadence factor (the normal gait's follows its walking speed)."""
        if not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"gait speed must be finite and positive, got {speed!r}")
        if self.kind != "paper":
            raise ValueError("gait speed is the paper gait's cadence factor: set the walking speed (km/h)")
        self.pattern.speed.set_target(speed, t_s)

    def set_walking_speed(self, t_s: float, speed_kmh: float) -> None:
        """The normal gait's walking speed: cadence and excursion follow it over transition_s,
        the phase continuous (it integrates the cadence)."""
        if not (math.isfinite(speed_kmh) and speed_kmh > 0.0):
            raise ValueError(f"gait speed_kmh must be finite and positive, got {speed_kmh!r}")
        if self.kind != "normal":
            raise ValueError("gait speed_kmh is the normal gait's walking speed: set the cadence factor")
        self.speed_kmh = speed_kmh
        cadence, excursion = self._shape(1.0, self.amplitude)
        self.pattern.speed.set_target(cadence, t_s)
        self.pattern.amplitude.set_target(excursion, t_s)

    def set_amplitude(self, t_s: float, amplitude: float) -> None:
        if not (math.isfinite(amplitude) and amplitude >= 0.0):
            raise ValueError(f"gait amplitude must be finite and non-negative, got {amplitude!r}")
        self.amplitude = amplitude
        self.pattern.amplitude.set_target(self._shape(1.0, amplitude)[1], t_s)

    def _collapse(self, t_s: float) -> None:
        cur = self._current
        while isinstance(cur, Blend) and cur.done(t_s):
            cur = cur.target
        self._current = cur

    def evaluate(self, t_s: float) -> JointTrajectory:
        self._collapse(t_s)
        return self._current.evaluate(t_s)
