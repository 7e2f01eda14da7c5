"""`exoctl export FILE.mcap --rosbag2 DIR`: a session's record as a rosbag2 (MCAP storage,
the metadata.yaml rosbag2 writes, written by rosbags) that ROS 2's tools read.

Topics (the feed registry's `ros2`): /joint_states every cycle, /tf at TF_HZ from the same
joint angles, /robot_description once (transient-local, as robot_state_publisher offers it),
/diagnostics at each status the record holds.
"""

from __future__ import annotations

import os
import shutil
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer

from exoctl.core.errors import UsageError
from exoctl.core.feeds import feed_of_topic, ros2_topics
from exoctl.record import ros2
from exoctl.record.mcaplog import read_messages, record_files
from exoctl.record.score import CycleRows
from exoctl.record.urdf import TF_HZ, legs_from_urdf

ROSBAG2_VERSION: Literal[9] = 9  # metadata as Jazzy's and Kilted's rosbag2 write it (with each type's RIHS01 hash)
_NEVER = QosTime(sec=2147483647, nsec=4294967295)  # rmw's "infinite" duration, as rosbag2 records it


def _qos(latched: bool) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1 if latched else 10,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=_NEVER,
        lifespan=_NEVER,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_NEVER,
        avoid_ros_namespace_conventions=False,
    )


def export_rosbag2(record: Path, out: Path, say: Callable[[str], None] = print) -> dict[str, int]:
    """Write the session whose first file is `record` (and its continuations) as a rosbag2 in
    the new folder `out`; the messages written per ROS 2 topic."""
    if not record.is_file():
        raise UsageError(f"{record}: no such record")
    if os.path.lexists(out):  # a folder, a file or a planted link: never written into
        raise UsageError(f"--rosbag2 {out}: it exists; name a new folder")
    files = record_files(record)
    rows, statuses, urdf = _read(files)
    if not rows:
        raise UsageError(f"{record}: no cycle records (is it exoctld's MCAP?)")
    legs = legs_from_urdf(urdf) if urdf else []
    counts: Counter[str] = Counter()
    try:
        _write(out, rows, statuses, urdf, legs, counts)
    except (ValueError, TypeError, OverflowError, KeyError) as exc:  # a message no rosbag2 can hold
        shutil.rmtree(out, ignore_errors=True)  # ours: it did not exist before
        why = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
        raise UsageError(f"{record}: a message the rosbag2 cannot hold ({why}); nothing written") from None
    say(f"wrote {out}: " + ", ".join(f"{topic} {n}" for topic, n in sorted(counts.items())))
    return dict(counts)


def _write(
    out: Path,
    rows: list[dict[str, Any]],
    statuses: list[tuple[int, dict[str, Any]]],
    urdf: str,
    legs: list[Any],
    counts: Counter[str],
) -> None:
    topics = ros2_topics()
    with Writer(out, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = {
            name: writer.add_connection(
                t.resolved(), t.msgtype, typestore=ros2.STORE, offered_qos_profiles=[_qos(t.latched)]
            )
            for name, t in topics.items()
            if name != "tf" or legs
        }

        def put(name: str, stamp_ns: int, msg: Any) -> None:
            writer.write(conn[name], stamp_ns, ros2.serialize(msg))
            counts[topics[name].resolved()] += 1

        first_ns = int(rows[0]["stamp_ns"])
        if urdf:
            put("robot_description", first_ns, ros2.robot_description(urdf))
        tf_every_ns, next_tf_ns = int(1e9 / TF_HZ), first_ns
        pending = iter(statuses)
        status = next(pending, None)
        for row in rows:
            stamp_ns = int(row["stamp_ns"])
            while status is not None and status[0] <= stamp_ns:
                put("status", status[0], ros2.diagnostics(status[1]))
                status = next(pending, None)
            put("joint_states", stamp_ns, ros2.joint_state(row))
            if legs and stamp_ns >= next_tf_ns:
                put("tf", stamp_ns, ros2.tf_message(legs, [float(q) for q in row["q_rad"]], stamp_ns))
                next_tf_ns = stamp_ns + tf_every_ns
        while status is not None:
            put("status", status[0], ros2.diagnostics(status[1]))
            status = next(pending, None)


def _read(files: list[Path]) -> tuple[list[dict[str, Any]], list[tuple[int, dict[str, Any]]], str]:
    """The record's well-formed cycle rows (each seq once, in order), its statuses (log time,
    status) and its URDF ("" if it holds none)."""
    cycles = CycleRows()
    statuses: list[tuple[int, dict[str, Any]]] = []
    urdf = ""
    for path in files:
        for topic, log_ns, msg in read_messages(path):
            feed = feed_of_topic(topic)
            name = feed.name if feed is not None else None
            if name == "telemetry":
                acted = msg.get("tau_acted_nm") if isinstance(msg, dict) else None
                stamp_ns = msg.get("stamp_ns") if isinstance(msg, dict) else None
                names = msg.get("joints") if isinstance(msg, dict) else None
                if (
                    isinstance(acted, list)
                    and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in acted)
                    and isinstance(stamp_ns, int)
                    and 0 < stamp_ns < 2**63  # a bag's time is unsigned
                    and isinstance(names, list)
                    and all(isinstance(n, str) for n in names)
                ):
                    cycles.offer(msg)
            elif name == "status" and isinstance(msg, dict):
                statuses.append((int(log_ns), msg))
            elif name == "robot_description" and isinstance(msg, dict) and isinstance(msg.get("data"), str):
                urdf = urdf or msg["data"]
    rows = [r for r in cycles.rows if len(r["tau_acted_nm"]) == cycles.width]
    rows.sort(key=lambda r: r["stamp_ns"])
    statuses.sort(key=lambda s: s[0])
    return rows, statuses, urdf
