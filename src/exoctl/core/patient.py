"""The patient's torque on the leg, τ_ext(t, q, q̇) in N·m (hip, knee).

Scenarios act on the plant only (the offline simulator's or the motor emulator's);
the controller never sees them. Each is a callable `torque(t_s, q, dq) -> (hip, knee)`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from exoctl.core.gait import GaitGenerator
from exoctl.core.model import LegModel
from exoctl.core.vocabulary import Pair


class PatientTorque(Protocol):
    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair: ...


def no_torque(t_s: float, q: Pair, dq: Pair) -> Pair:
    return 0.0, 0.0


class PaperEq32:
    """Eq. 32 on the hip: 3cos(2t) + 0.8·Z·[U > 0.9], Z ~ N(0,1), U ~ U(0,1).

    The noise is drawn once per `sample_s` (1 ms) and held. Samples come in blocks
    seeded by (seed, block), so any instant is reproducible in any order.
    """

    BLOCK = 4096

    def __init__(self, seed: int = 0, sample_s: float = 1e-3, joint: int = 0, end_s: float = math.inf) -> None:
        self.seed = seed
        self.sample_s = sample_s
        self.joint = joint
        self.end_s = end_s
        self._blocks: dict[int, np.ndarray] = {}

    def noise(self, index: int) -> float:
        block, offset = divmod(index, self.BLOCK)
        values = self._blocks.get(block)
        if values is None:
            rng = np.random.default_rng([self.seed, block])
            z = rng.standard_normal(self.BLOCK)
            u = rng.uniform(0.0, 1.0, self.BLOCK)
            values = np.where(u > 0.9, 0.8 * z, 0.0)
            if len(self._blocks) > 64:
                self._blocks.clear()
            self._blocks[block] = values
        return float(values[offset])

    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair:
        if t_s >= self.end_s:
            return 0.0, 0.0
        index = int(math.floor(t_s / self.sample_s + 1e-9))
        value = 3.0 * math.cos(2.0 * t_s) + (self.noise(index) if index >= 0 else 0.0)
        return (value, 0.0) if self.joint == 0 else (0.0, value)


@dataclass(frozen=True)
class PaperEq33:
    """Eq. 33 from `start_s` (until `end_s`): f1 = 3cos t + 2sin 2t + sin t, f2 = 3cos t + sin 2t + 2sin t;
    `lag` (in its 2π s cycles) delays it for the other leg (0.5: half a cycle apart)."""

    start_s: float = 5.0
    end_s: float = math.inf
    lag: float = 0.0

    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair:
        if t_s < self.start_s or t_s >= self.end_s:
            return 0.0, 0.0
        t = t_s - 2.0 * math.pi * self.lag
        c = 3.0 * math.cos(t)
        s1 = math.sin(t)
        s2 = math.sin(2.0 * t)
        return c + 2.0 * s2 + s1, c + s2 + 2.0 * s1


@dataclass(frozen=True)
class Step:
    """A constant torque from `start_s` on (and off again at `end_s`, if given)."""

    torque_nm: Pair = (2.0, 1.0)
    start_s: float = 5.0
    end_s: float = math.inf

    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair:
        if self.start_s <= t_s < self.end_s:
            return self.torque_nm
        return 0.0, 0.0


class Spring:
    """The patient pulls toward a gait of their own: τ = K(q_p − q) − B q̇ (capped).

    The patient's gait is the paper's, at their own cadence and range of motion.
    """

    def __init__(
        self,
        stiffness_nm_per_rad: Pair = (20.0, 15.0),
        damping_nms_per_rad: Pair = (0.5, 0.3),
        speed: float = 1.2,
        amplitude: float = 0.8,
        start_s: float = 5.0,
        max_torque_nm: float = 10.0,
    ) -> None:
        self.k = stiffness_nm_per_rad
        self.b = damping_nms_per_rad
        self.start_s = start_s
        self.max_torque_nm = max_torque_nm
        self.gait = GaitGenerator(speed=speed, amplitude=amplitude)
        self.gait.walk_now(0.0)

    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair:
        if t_s < self.start_s:
            return 0.0, 0.0
        ref = self.gait.evaluate(t_s)
        lim = self.max_torque_nm
        out = []
        for j in (0, 1):
            tau = self.k[j] * (ref[j] - q[j]) - self.b[j] * dq[j]
            out.append(min(max(tau, -lim), lim))
        return out[0], out[1]


@dataclass(frozen=True)
class Resist:
    """The patient holds back: a viscous brake on each joint, τ = −B q̇, from `start_s` (its work
    on the leg is −B q̇² ≤ 0: the participation a resisting patient must show)."""

    damping_nms_per_rad: Pair = (2.0, 1.0)
    start_s: float = 5.0

    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair:
        if t_s < self.start_s:
            return 0.0, 0.0
        return -self.damping_nms_per_rad[0] * dq[0], -self.damping_nms_per_rad[1] * dq[1]


class Active:
    """A recovering patient who supplies a fraction α of the torque their leg's own motion takes:
    α·(M(q)·q̈ + C(q, q̇)·q̇ + G(q)), the leg's dynamics (the plant's model) along the motion as it
    happens (q̈ from the previous call's q̇), through muscle activation (first order,
    `activation_s`: Zajac 1989 puts it at 10-50 ms). From `start_s`; α rises by `alpha_per_min`
    up to `alpha_max`. Without the activation's lag the patient would cancel the leg's inertia
    at once, a plant (1 − α) as heavy as the controller's model: the knee loop, tuned to the
    model, rang into its velocity limit at α = 0.5 (in-process, the light leg)."""

    def __init__(
        self,
        leg: LegModel,
        alpha: float = 0.3,
        alpha_per_min: float = 0.0,
        alpha_max: float = 0.8,
        start_s: float = 5.0,
        activation_s: float = 0.04,
    ) -> None:
        if not (math.isfinite(activation_s) and activation_s > 0.0):
            raise ValueError(f"active patient: activation_s must be finite and positive, got {activation_s!r}")
        for name, value in (("alpha", alpha), ("alpha_max", alpha_max)):
            if not (math.isfinite(value) and 0.0 <= value < 1.0):
                raise ValueError(f"active patient: {name} must lie in [0, 1), got {value!r}")
        if not (math.isfinite(alpha_per_min) and math.isfinite(start_s)):
            raise ValueError("active patient: alpha_per_min and start_s must be finite")
        self.leg = leg
        self.alpha = alpha
        self.alpha_per_min = alpha_per_min
        self.alpha_max = alpha_max
        self.start_s = start_s
        self.activation_s = activation_s
        self._last: tuple[float, float, float] | None = None  # (t, q̇1, q̇2) of the previous call
        self._tau = (0.0, 0.0)  # the muscles' torque now (it lags what the motion asks)

    def alpha_at(self, t_s: float) -> float:
        """The fraction the patient supplies at session time t_s."""
        grown = self.alpha + self.alpha_per_min * max(0.0, t_s - self.start_s) / 60.0
        return min(max(grown, 0.0), self.alpha_max)

    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair:
        last, self._last = self._last, (t_s, dq[0], dq[1])
        if t_s < self.start_s or last is None or not (0.0 < t_s - last[0] <= 0.005):
            return self._tau  # no acceleration known (the first call, or across a pause of the host)
        dt = t_s - last[0]
        a1, a2 = (dq[0] - last[1]) / dt, (dq[1] - last[2]) / dt
        need = self.leg.reference_torque(q[0], q[1], dq[0], dq[1], dq[0], dq[1], a1, a2)
        k, f = self.alpha_at(t_s), min(1.0, dt / self.activation_s)
        self._tau = (self._tau[0] + f * (k * need[0] - self._tau[0]), self._tau[1] + f * (k * need[1] - self._tau[1]))
        return self._tau


@dataclass(frozen=True)
class Resisting:
    """A spastic knee: it pulls back toward `rest_rad` (stiffness) and brakes its motion, the
    more steeply beyond `catch_radps` (the velocity-dependent catch of spasticity); the hip is
    free. From `start_s`. Its work on the leg is negative whenever the knee moves away from rest."""

    stiffness_nm_per_rad: float = 6.0
    rest_rad: float = 0.0
    damping_nms_per_rad: float = 0.5
    catch_radps: float = 1.0
    catch_nms_per_rad: float = 3.0
    start_s: float = 5.0

    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair:
        if t_s < self.start_s:
            return 0.0, 0.0
        v = dq[1]
        catch = self.catch_nms_per_rad * max(abs(v) - self.catch_radps, 0.0) * (1.0 if v > 0 else -1.0)
        return 0.0, -self.stiffness_nm_per_rad * (q[1] - self.rest_rad) - self.damping_nms_per_rad * v - catch


class Tabulated:
    """Torque from a table (time s, hip N·m, knee N·m), linearly interpolated, held at the ends."""

    def __init__(self, t_s: Sequence[float], hip_nm: Sequence[float], knee_nm: Sequence[float]) -> None:
        self.t = np.asarray(t_s, dtype=float)
        if self.t.ndim != 1 or self.t.size < 2 or np.any(np.diff(self.t) <= 0) or not np.all(np.isfinite(self.t)):
            raise ValueError("torque table needs at least two strictly increasing, finite times")
        self.hip = np.asarray(hip_nm, dtype=float)
        self.knee = np.asarray(knee_nm, dtype=float)
        if not (np.all(np.isfinite(self.hip)) and np.all(np.isfinite(self.knee))):
            raise ValueError("torque table holds a non-finite torque")

    def __call__(self, t_s: float, q: Pair, dq: Pair) -> Pair:
        return float(np.interp(t_s, self.t, self.hip)), float(np.interp(t_s, self.t, self.knee))


def load_csv(path: str) -> Tabulated:
    """A `time_s,hip_nm,knee_nm` CSV (a header line is allowed) as a patient."""
    rows: list[tuple[float, float, float]] = []
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            cells = [c.strip() for c in line.split(",")]
            try:
                values = tuple(float(c) for c in cells)
            except ValueError:
                if not rows and lineno == 1:
                    continue  # header
                raise ValueError(f"{path}:{lineno}: expected three numbers 'time_s,hip_nm,knee_nm'") from None
            if len(values) != 3:
                raise ValueError(f"{path}:{lineno}: expected three numbers 'time_s,hip_nm,knee_nm'")
            rows.append(values)
    if len(rows) < 2:
        raise ValueError(f"{path}: needs at least two rows")
    t, hip, knee = zip(*rows)
    return Tabulated(t, hip, knee)


SCENARIOS = (
    "none",
    "passive",
    "active",
    "resisting",
    "paper-eq32",
    "paper-eq33",
    "step",
    "spring",
    "resist",
    "csv:PATH",
)


def make_patient(name: str, seed: int = 0, options: dict | None = None, leg: LegModel | None = None) -> PatientTorque:
    """A scenario by name (see SCENARIOS); `options` are the scenario's own keywords; `leg`:
    the plant's model (an active patient supplies a part of its dynamics)."""
    opts = dict(options or {})
    if name in ("none", "passive"):  # passive: the patient supplies nothing, the exoskeleton all
        return no_torque
    if name == "active":
        if leg is None:
            raise ValueError("the active patient needs the leg's model")
        return Active(leg, **opts)
    if name == "resisting":
        return Resisting(**opts)
    if name == "paper-eq32":
        return PaperEq32(seed=seed, **opts)
    if name == "paper-eq33":
        return PaperEq33(**opts)
    if name == "step":
        for key in ("torque_nm",):
            if key in opts:
                opts[key] = tuple(opts[key])
        return Step(**opts)
    if name == "spring":
        for key in ("stiffness_nm_per_rad", "damping_nms_per_rad"):
            if key in opts:
                opts[key] = tuple(opts[key])
        return Spring(**opts)
    if name == "resist":
        if "damping_nms_per_rad" in opts:
            opts["damping_nms_per_rad"] = tuple(opts["damping_nms_per_rad"])
        return Resist(**opts)
    if name.startswith("csv:"):
        return load_csv(name[4:])
    raise ValueError(f"unknown patient scenario {name!r} (one of: {', '.join(SCENARIOS)})")


PatientFactory = Callable[[], PatientTorque]
