"""A joint friction model: viscous plus Coulomb (tanh-smoothed), per joint.

Used as a remedy (friction feed-forward): the controller adds it, and the observer is
told the motors' torque minus it, so that τ̂ holds the patient's torque, not the
joints' friction. The numbers must be identified on the exoskeleton (docs/study.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exoctl.core.spec import spec
from exoctl.core.vocabulary import Pair


@dataclass(frozen=True)
class Friction:
    viscous_nms_per_rad: Pair = spec((0.0, 0.0), lo=0.0, hi=20.0, doc="viscous friction per joint")
    coulomb_nm: Pair = spec((0.0, 0.0), lo=0.0, hi=20.0, doc="Coulomb friction per joint")
    smooth_radps: float = spec(0.05, gt=0.0, hi=5.0, doc="tanh width of the Coulomb term")

    @property
    def active(self) -> bool:
        return any(self.viscous_nms_per_rad) or any(self.coulomb_nm)

    def torque(self, dq: tuple[float, float]) -> tuple[float, float]:
        """The friction torque the motors must add to move at dq (opposes the friction), N·m."""
        b, c, w = self.viscous_nms_per_rad, self.coulomb_nm, self.smooth_radps
        return (b[0] * dq[0] + c[0] * math.tanh(dq[0] / w), b[1] * dq[1] + c[1] * math.tanh(dq[1] / w))

    def fed_forward(self, tau_nm: Pair, dq: Pair) -> Pair:
        """A command with the friction at dq added (what the motors must give on top)."""
        f = self.torque(dq)
        return (tau_nm[0] + f[0], tau_nm[1] + f[1])

    def taken_out(self, tau_nm: Pair, dq: Pair) -> Pair:
        """The motors' torque minus the friction at dq: what the observer is told acted, so
        that τ̂ holds the patient's torque and not the joints' friction."""
        f = self.torque(dq)
        return (tau_nm[0] - f[0], tau_nm[1] - f[1])
