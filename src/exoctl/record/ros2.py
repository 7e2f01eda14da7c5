"""The robot's feeds as ROS 2 messages: sensor_msgs/JointState, tf2_msgs/TFMessage,
std_msgs/String (the URDF) and diagnostic_msgs/DiagnosticArray, built from the daemon's own
rows and status and serialised as CDR by rosbags' typestore (no ROS on the robot).

The four types' definitions are the same in Humble, Jazzy and Kilted (the same RIHS01 type
hash in rosbags' stores of each), so one store serves them all. Which ROS 2 topic each feed
becomes is in the feed registry (`core/feeds.py`, `Feed.ros2`). Pure: no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from exoctl.core.feeds import ros2_topics
from exoctl.record.records import row_joints
from exoctl.record.urdf import LegDescription, frame_transforms

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
TOPICS = ros2_topics()
JOINT_STATE = TOPICS["joint_states"].msgtype
TF_MESSAGE = TOPICS["tf"].msgtype
STRING = TOPICS["robot_description"].msgtype
DIAGNOSTIC_ARRAY = TOPICS["status"].msgtype
OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels
ERROR_MODES = ("fault", "estop")


def type_hash(msgtype: str) -> str:
    """The type's RIHS01 hash (REP 2011), as rmw_zenoh puts it in its keys and rosbag2 in its metadata."""
    return str(STORE.hash_rihs01(msgtype))


def serialize(msg: Any) -> bytes:
    """CDR, little-endian, with its encapsulation header."""
    return bytes(STORE.serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes, msgtype: str) -> Any:
    return STORE.deserialize_cdr(data, msgtype)


def ros_time(stamp_ns: int) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def header(stamp_ns: int, frame_id: str = "") -> Any:
    return T["std_msgs/msg/Header"](stamp=ros_time(stamp_ns), frame_id=frame_id)


def joint_state_of(
    names: Sequence[str], stamp_ns: int, q_rad: Sequence[float], dq_radps: Sequence[float], tau_nm: Sequence[float]
) -> Any:
    """The joints: position and velocity measured, effort the torque the drivers report they
    applied (after any calibration: `tau_acted_nm`)."""
    return T[JOINT_STATE](
        header=header(stamp_ns),
        name=list(names),
        position=np.asarray(q_rad, dtype=np.float64),
        velocity=np.asarray(dq_radps, dtype=np.float64),
        effort=np.asarray(tau_nm, dtype=np.float64),
    )


def joint_state(row: dict[str, Any]) -> Any:
    """A cycle row (its dict) as a JointState."""
    return joint_state_of(row_joints(row), row["stamp_ns"], row["q_rad"], row["dq_radps"], row["tau_acted_nm"])


def tf_message(legs: Sequence[LegDescription], q_rad: Sequence[float], stamp_ns: int) -> Any:
    """Every leg's thigh, shank and ankle frames at these joint angles (the URDF's frames)."""
    out = []
    for t in frame_transforms(legs, q_rad, stamp_ns)["transforms"]:
        tr, rot = t["translation"], t["rotation"]
        out.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=header(stamp_ns, t["parent_frame_id"]),
                child_frame_id=t["child_frame_id"],
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=tr["x"], y=tr["y"], z=tr["z"]),
                    rotation=T["geometry_msgs/msg/Quaternion"](x=rot["x"], y=rot["y"], z=rot["z"], w=rot["w"]),
                ),
            )
        )
    return T[TF_MESSAGE](transforms=out)


def robot_description(urdf: str) -> Any:
    return T[STRING](data=urdf)


def _kv(key: str, value: Any) -> Any:
    return T["diagnostic_msgs/msg/KeyValue"](key=key, value="" if value is None else str(value))


def diagnostics(status: dict[str, Any]) -> Any:
    """The daemon's status as /diagnostics: one entry for the robot (mode, fault, the loop's
    timing) and one per motor (temperature, its thermal band, the driver's error)."""
    robot = str(status.get("robot", ""))
    mode = str(status.get("mode", ""))
    fault = status.get("fault") or {}
    loop = status.get("loop") or {}
    motors = status.get("motors") or {}
    bands = {str(m.get("thermal", "ok")) for m in motors.values() if isinstance(m, dict)}
    level = ERROR if mode in ERROR_MODES else WARN if bands - {"ok"} else OK
    message = mode if not fault else f"{mode}: {fault.get('cause', '')}"
    lateness, work = loop.get("lateness_us") or {}, loop.get("work_us") or {}
    entries = [
        T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=level,
            name=f"exoctld: {robot}",
            message=message,
            hardware_id=robot,
            values=[
                _kv("mode", mode),
                _kv("fault", fault.get("cause")),
                _kv("cycles", loop.get("cycles")),
                _kv("overruns", loop.get("overruns")),
                _kv("period_us", loop.get("period_us")),
                _kv("lateness_p99_us", lateness.get("p99")),
                _kv("work_p99_us", work.get("p99")),
            ],
        )
    ]
    for joint, m in motors.items():
        if not isinstance(m, dict):
            continue
        band = str(m.get("thermal", "ok"))
        error = m.get("error") or 0
        joint_level = ERROR if error or band == "stop" else WARN if band != "ok" else OK
        entries.append(
            T["diagnostic_msgs/msg/DiagnosticStatus"](
                level=joint_level,
                name=f"exoctld: {robot}: {joint} motor",
                message=f"{m.get('temperature_c')} °C, {band}" + (f", driver error {error}" if error else ""),
                hardware_id=f"{robot}/{joint} id {m.get('id')} ({m.get('model')})",
                values=[
                    _kv("temperature_c", m.get("temperature_c")),
                    _kv("thermal", band),
                    _kv("driver_error", error),
                    _kv("motor_mode", m.get("motor_mode")),
                    _kv("feedback_age_ms", m.get("feedback_age_ms")),
                ],
            )
        )
    stamp_ns = status.get("stamp_ns")
    stamp_ns = stamp_ns if isinstance(stamp_ns, int) and 0 <= stamp_ns < 2**63 else 0
    return T[DIAGNOSTIC_ARRAY](header=header(stamp_ns), status=entries)
