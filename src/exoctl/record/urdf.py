"""The robot's description (URDF) from its legs' link parameters, and where its links are
at given joint angles (the frame transforms Foxglove's 3D panel moves them with).

Frames: `pelvis` is the root (x forward, y left, z up). Each leg hangs from a hip at
`HIP_OFFSET_Y_M` to the side; its thigh frame turns with the hip angle q1 (thigh from the
downward vertical, positive forward), its shank frame with the knee flexion q2 (the
shank's absolute angle is q1 − q2, model.py), so the hip turns about −y and the knee
about +y. Joint names are the robot's (JointStates): hip, knee or left_hip, ...
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from exoctl.core.model import LinkParams
from exoctl.record.records import foxglove_time

ROOT_FRAME = "pelvis"
TF_HZ = 100.0  # the links' frames in a record (the daemon's, a rosbag2 of it): a 3D view needs no more
HIP_OFFSET_Y_M = 0.09  # display only: half the distance between the hip joints (not in the model)
LINK_RADIUS_M = 0.035  # display only: the links drawn as cylinders this thick
HIP_AXIS = (0.0, -1.0, 0.0)
KNEE_AXIS = (0.0, 1.0, 0.0)


@dataclass(frozen=True)
class LegDescription:
    """One leg of the description: its side, joints and links."""

    name: str  # "" for a one-leg robot
    hip: str
    knee: str
    l1_m: float  # thigh: hip to knee
    l2_m: float  # shank: knee to ankle
    side_y_m: float
    link: LinkParams | None = field(default=None, compare=False)  # masses, inertia (None: read from a URDF)

    def frame(self, part: str) -> str:
        return f"{self.name}_{part}" if self.name else part


def legs_of(cfg: Any) -> list[LegDescription]:
    """The description's legs from an ExoConfig: each leg's joints and link set."""
    legs = cfg.robot_legs()
    out = []
    for i, leg in enumerate(legs):
        side = 0.0 if len(legs) == 1 else _side_y_m(leg.name, i)
        hip, knee = leg.joints
        link = cfg.leg_config(leg).model.link
        out.append(LegDescription(leg.name if len(legs) > 1 else "", hip, knee, link.l1_m, link.l2_m, side, link))
    return out


def _side_y_m(name: str, index: int) -> float:
    """Where a leg's hip is drawn: a left leg on +y, a right one on −y, others by order."""
    if name.startswith("left"):
        return HIP_OFFSET_Y_M
    if name.startswith("right"):
        return -HIP_OFFSET_Y_M
    return HIP_OFFSET_Y_M if index == 0 else -HIP_OFFSET_Y_M


def legs_from_urdf(text: str) -> list[LegDescription]:
    """The legs of a URDF this module wrote (a robot's answer): joints, lengths, sides.
    [] for a description it cannot read as one."""
    try:
        robot = ET.fromstring(text)
    except ET.ParseError:
        return []
    joints = {j.get("name", ""): j for j in robot.iter("joint")}
    by_parent: dict[str, ET.Element] = {}
    for j in joints.values():
        parent = j.find("parent")
        if parent is not None:
            by_parent[parent.get("link", "")] = j

    def xyz(j: ET.Element) -> tuple[float, ...]:
        o = j.find("origin")
        return tuple(float(x) for x in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split())

    out = []
    try:
        for hip in (j for j in joints.values() if (p := j.find("parent")) is not None and p.get("link") == ROOT_FRAME):
            thigh = hip.find("child").get("link", "")  # type: ignore[union-attr]
            knee = by_parent[thigh]
            ankle = by_parent[knee.find("child").get("link", "")]  # type: ignore[union-attr]
            name = thigh[: -len("_thigh")] if thigh.endswith("_thigh") else ""
            out.append(
                LegDescription(
                    name, hip.get("name", ""), knee.get("name", ""), -xyz(knee)[2], -xyz(ankle)[2], xyz(hip)[1]
                )
            )
    except (KeyError, AttributeError, ValueError, IndexError):
        return []
    return out


def _f(x: float) -> str:
    return f"{x:.6g}"


def _xyz(*v: float) -> str:
    return " ".join(_f(x) for x in v)


def _link(robot: ET.Element, name: str, mass_kg: float, com_m: float, inertia_kgm2: float, length_m: float) -> None:
    link = ET.SubElement(robot, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_xyz(0, 0, -com_m), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_f(mass_kg))
    small = 0.5 * mass_kg * LINK_RADIUS_M**2  # about the link's own axis
    ET.SubElement(
        inertial,
        "inertia",
        ixx=_f(inertia_kgm2),
        ixy="0",
        ixz="0",
        iyy=_f(inertia_kgm2),
        iyz="0",
        izz=_f(small),
    )
    visual = ET.SubElement(link, "visual")
    ET.SubElement(visual, "origin", xyz=_xyz(0, 0, -length_m / 2), rpy="0 0 0")
    geometry = ET.SubElement(visual, "geometry")
    ET.SubElement(geometry, "cylinder", radius=_f(LINK_RADIUS_M), length=_f(length_m))
    ET.SubElement(visual, "material", name="exo")


def _joint(
    robot: ET.Element,
    name: str,
    parent: str,
    child: str,
    xyz: Sequence[float],
    axis: Sequence[float] | None,
    limits: tuple[float, float] | None = None,
) -> None:
    joint = ET.SubElement(robot, "joint", name=name, type="revolute" if axis else "fixed")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    ET.SubElement(joint, "origin", xyz=_xyz(*xyz), rpy="0 0 0")
    if axis:
        ET.SubElement(joint, "axis", xyz=_xyz(*axis))
        lo, hi = limits or (-math.pi, math.pi)
        ET.SubElement(joint, "limit", lower=_f(lo), upper=_f(hi), effort="100", velocity="10")


def urdf(cfg: Any) -> str:
    """The robot's URDF (XML text): a revolute hip and knee per leg, named as in JointStates."""
    robot = ET.Element("robot", name=cfg.robot.name)
    material = ET.SubElement(robot, "material", name="exo")
    ET.SubElement(material, "color", rgba="0.2 0.45 0.8 1")
    root = ET.SubElement(robot, "link", name=ROOT_FRAME)
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "origin", xyz="0 0 0", rpy="0 0 0")
    geometry = ET.SubElement(visual, "geometry")
    ET.SubElement(geometry, "box", size=_xyz(0.08, 2 * HIP_OFFSET_Y_M + 0.08, 0.08))
    ET.SubElement(visual, "material", name="exo")
    for configured, leg in zip(cfg.robot_legs(), legs_of(cfg)):
        p = leg.link
        assert p is not None
        i1, i2 = p.inertia_kgm2()
        safety = cfg.leg_config(configured).safety
        lo, hi = safety.position_min_rad, safety.position_max_rad
        _link(robot, leg.frame("thigh"), p.m1_kg, p.d1_m, i1, p.l1_m)
        _link(robot, leg.frame("shank"), p.m2_kg, p.d2_m, i2, p.l2_m)
        ET.SubElement(robot, "link", name=leg.frame("ankle"))
        _joint(robot, leg.hip, ROOT_FRAME, leg.frame("thigh"), (0, leg.side_y_m, 0), HIP_AXIS, (lo[0], hi[0]))
        _joint(robot, leg.knee, leg.frame("thigh"), leg.frame("shank"), (0, 0, -p.l1_m), KNEE_AXIS, (lo[1], hi[1]))
        _joint(robot, leg.frame("ankle_fixed"), leg.frame("shank"), leg.frame("ankle"), (0, 0, -p.l2_m), None)
    ET.indent(robot)
    head = f'<?xml version="1.0"?>\n<!-- exoctl robot description: links from [model] sets ({cfg.model.params}) -->\n'
    return head + ET.tostring(robot, encoding="unicode") + "\n"


def _quat(axis: Sequence[float], angle_rad: float) -> dict[str, float]:
    s = math.sin(angle_rad / 2)
    return {"x": axis[0] * s, "y": axis[1] * s, "z": axis[2] * s, "w": math.cos(angle_rad / 2)}


def frame_transforms(legs: Sequence[LegDescription], q_rad: Sequence[float], stamp_ns: int) -> dict[str, Any]:
    """foxglove.FrameTransforms of every leg's thigh and shank at these joint angles (the
    robot's joint order: each leg's hip then knee)."""
    t = foxglove_time(stamp_ns)
    out = []
    for k, leg in enumerate(legs):
        q1, q2 = q_rad[2 * k], q_rad[2 * k + 1]
        out.append(
            {
                "timestamp": t,
                "parent_frame_id": ROOT_FRAME,
                "child_frame_id": leg.frame("thigh"),
                "translation": {"x": 0.0, "y": leg.side_y_m, "z": 0.0},
                "rotation": _quat(HIP_AXIS, q1),
            }
        )
        out.append(
            {
                "timestamp": t,
                "parent_frame_id": leg.frame("thigh"),
                "child_frame_id": leg.frame("shank"),
                "translation": {"x": 0.0, "y": 0.0, "z": -leg.l1_m},
                "rotation": _quat(KNEE_AXIS, q2),
            }
        )
        out.append(
            {
                "timestamp": t,
                "parent_frame_id": leg.frame("shank"),
                "child_frame_id": leg.frame("ankle"),
                "translation": {"x": 0.0, "y": 0.0, "z": -leg.l2_m},
                "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            }
        )
    return {"transforms": out}


def chain_points(leg: LegDescription, q1_rad: float, q2_rad: float) -> list[tuple[float, float, float]]:
    """Hip, knee and ankle positions (m, pelvis frame) at these angles."""
    knee = (leg.l1_m * math.sin(q1_rad), leg.side_y_m, -leg.l1_m * math.cos(q1_rad))
    shank = q1_rad - q2_rad
    ankle = (knee[0] + leg.l2_m * math.sin(shank), leg.side_y_m, knee[2] - leg.l2_m * math.cos(shank))
    return [(0.0, leg.side_y_m, 0.0), knee, ankle]
