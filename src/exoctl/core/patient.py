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


SCENARIOS = ("none", "paper-eq32", "paper-eq33", "step", "spring", "resist", "csv:PATH")


def make_patient(name: str, seed: int = 0, options: dict | None = None) -> PatientTorque:
    """A scenario by name (see SCENARIOS); `options` are the scenario's own keywords."""
    opts = dict(options or {})
    if name == "none":
        return no_torque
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
