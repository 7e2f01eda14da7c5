"""Whether the loop holds at its configured rate: an offline walk of each leg's model, gait, gains
and rate as the bus runs it — each cycle reads the reply to the previous cycle's command (0.2 ms
of wire each way), through the drivers' MIT codec — with no patient, long enough for an
oscillation to grow into a safety limit.

Why: the study's rate axis once modelled neither, and predicted the light leg stable at 250 Hz;
over the bus its knee ran into the velocity limit about 6 s into every walk. Offline with the
cycle-old reply and the codec it does too (5.3 s): the measurement a period old is what the
slower rate cannot carry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exoctl.config.settings import ExoConfig
from exoctl.core.patient import no_torque
from exoctl.sim.offline import WIRE_S, SimSettings, simulate
from exoctl.sim.study import would_fault
from exoctl.wire.protocol import AK80_9

CHECK_S = 8.0  # the start's blend and five seconds on the gait: the 250 Hz knee faulted at 5.3 s


@dataclass(frozen=True)
class LoopCheck:
    """One leg's offline walk at the loop's rate: the first limit it broke, and its margins."""

    leg: str
    params: str  # the leg's link set
    rate_hz: float
    fault: str | None
    velocity_of_limit: tuple[float, ...]  # peak |q̇| / velocity_max_radps, per joint
    tracking_of_limit: tuple[float, ...]  # peak |q_r − q| / tracking_error_max_rad, per joint


def loop_checks(cfg: ExoConfig) -> list[LoopCheck]:
    out = []
    for leg in cfg.robot_legs():
        own = cfg.leg_config(leg)
        s = SimSettings.from_config(
            own, at_loop_rate=True, duration_s=CHECK_S, bus_delay_s=WIRE_S, quantize=own.motor_limits.get("hip", AK80_9)
        )
        try:
            rec = simulate(s, no_torque, own.controller.kind, (own.observer.kind,), True, start_pose=own.gait.stand_rad)
        except FloatingPointError:
            out.append(LoopCheck(leg.name, own.model.params, 1.0 / s.control_dt_s, "diverged", (), ()))
            continue
        lim = own.safety
        out.append(
            LoopCheck(
                leg.name,
                own.model.params,
                1.0 / s.control_dt_s,
                would_fault(rec, lim),
                tuple(float(v) for v in np.abs(rec.dq).max(axis=0) / np.array(lim.velocity_max_radps)),
                tuple(float(v) for v in np.abs(rec.q_r - rec.q).max(axis=0) / np.array(lim.tracking_error_max_rad)),
            )
        )
    return out


def rate_refusal(cfg: ExoConfig) -> str | None:
    """None when every leg holds; else one line naming the rate, the leg and the limit it hit."""
    for check in loop_checks(cfg):
        if check.fault is not None:
            leg = f"the {check.leg} leg" if check.leg else "the leg"
            return (
                f"loop rate: {check.rate_hz:g} Hz does not hold {leg} ({check.params}) with these gains: walked "
                f"offline as the bus runs it (the reply a cycle old, the MIT codec), it hit a safety limit "
                f"({check.fault}); raise the rate ([loop] period_us) or lower the gains"
            )
    return None
