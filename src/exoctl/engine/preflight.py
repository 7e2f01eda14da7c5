"""Before the first step: whether each leg's motors can carry the gait its config asks for
(core/torque_budget.py along the configured gait, kind and speed), as exoctld, `exoctl config
check` and a live set of a faster walk see it: one line naming the joint and both torques."""

from __future__ import annotations

from dataclasses import replace

from exoctl.config.settings import ExoConfig, GaitConfig
from exoctl.core.torque_budget import JointDemand, gait_demand


def leg_demands(cfg: ExoConfig, gait: GaitConfig | None = None) -> list[tuple[ExoConfig, tuple[JointDemand, ...]]]:
    """(the leg's own config, each joint's demand) for every leg of cfg, along `gait` (default:
    the config's; each leg keeps its own phase)."""
    out = []
    for leg in cfg.robot_legs():
        own = cfg.leg_config(leg)
        g = own.gait if gait is None else replace(gait, phase_offset=own.gait.phase_offset)
        out.append((own, gait_demand(own.model.leg(), g.generator(), own.friction)))
    return out


def describe(gait: GaitConfig) -> str:
    if gait.kind == "normal":
        return f"the normal gait at {gait.speed_kmh:g} km/h for {gait.body_height_m:g} m"
    return f"the paper gait at speed {gait.speed:g}"


def torque_refusal(cfg: ExoConfig, gait: GaitConfig | None = None) -> str | None:
    """None when every motor carries the gait with its margin; else one line: the first joint
    that cannot, the torque it needs and the torque it may give (safety.torque_max_nm)."""
    g = cfg.gait if gait is None else gait
    margin = cfg.safety.torque_margin
    for (own, demands), leg in zip(leg_demands(cfg, gait), cfg.robot_legs()):
        for j, d in enumerate(demands):
            needed, limit = d.needed_nm(margin), own.safety.torque_max_nm[j]
            if needed > limit:
                joint = f"{leg.name} {d.joint}" if leg.name else d.joint
                kept = f" (peak {d.peak_nm:.1f} N·m + a {margin:.0%} margin)" if margin else ""
                return (
                    f"torque budget: the {joint} needs {needed:.1f} N·m{kept} for {describe(g)} on the "
                    f"{own.model.params} leg; its motor may give {limit:g} N·m (safety.torque_max_nm)"
                )
    return None
