"""The torque a gait asks of each joint: the leg model's inverse dynamics along the desired
trajectory (M(q)·q̈ + C(q, q̇)·q̇ + G(q), and the configured friction), before the first step.

The patient's own torque and the controller's corrections come on top; the budget keeps a
margin for them (a fraction of the peak) and compares with what each motor may give.
"""

from __future__ import annotations

from dataclasses import dataclass

from exoctl.core.friction import Friction
from exoctl.core.gait import GaitGenerator
from exoctl.core.model import LegModel
from exoctl.core.vocabulary import JOINTS

SAMPLES = 3000  # over the span: ≥ 36 a period of the fastest harmonic (the normal knee's 6th at 4 km/h)
PAPER_SPAN_S = 60.0  # eq. 31's hip and knee cycles (28.9 s and 20 s) do not share a period: two hip cycles


@dataclass(frozen=True)
class JointDemand:
    """One joint's peak torque along the gait and where in it."""

    joint: str
    peak_nm: float
    at_s: float  # seconds into the gait (from its phase 0)

    def needed_nm(self, margin: float) -> float:
        return self.peak_nm * (1.0 + margin)


def gait_demand(model: LegModel, gait: GaitGenerator, friction: Friction | None = None) -> tuple[JointDemand, ...]:
    """Each joint's largest |τ| along one stride of the normal gait (two hip cycles of eq. 31),
    walked from its phase 0 at its configured speed and amplitude. `gait` is walked here."""
    gait.walk_now(0.0)
    span_s = PAPER_SPAN_S if gait.kind == "paper" else gait.pattern.hip.cycle_s
    span_s /= gait.pattern.speed.target
    peaks = [0.0, 0.0]
    at = [0.0, 0.0]
    for k in range(SAMPLES):
        t = k * span_s / SAMPLES
        q1, q2, v1, v2, a1, a2 = gait.evaluate(t)
        tau = model.reference_torque(q1, q2, v1, v2, v1, v2, a1, a2)
        if friction is not None and friction.active:
            f = friction.torque((v1, v2))
            tau = (tau[0] + f[0], tau[1] + f[1])
        for j in (0, 1):
            if abs(tau[j]) > peaks[j]:
                peaks[j], at[j] = abs(tau[j]), t
    return tuple(JointDemand(JOINTS[j], peaks[j], at[j]) for j in (0, 1))
