"""The session for ROS 2: our feeds as ROS 2 messages (CDR by rosbags), and `exoctl export
--rosbag2` of a record, read back with rosbags' own reader; bad input one line, nothing written."""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import CONFIG, exe
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from exoctl.config.settings import load_config
from exoctl.record import ros2
from exoctl.record.urdf import urdf

# sensor_msgs/msg/JointState's RIHS01 as rmw_zenoh and rosbag2 name it (REP 2011; the issue's,
# computed with rosbags' hash_rihs01): the same in Humble, Jazzy and Kilted
JOINT_STATE_RIHS01 = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
T0_NS = 1_766_000_000_000_000_000
INDEPENDENT = get_typestore(Stores.ROS2_KILTED)  # the reader's store: not the one exoctl writes with


def cycle_row(k: int, joints: tuple[str, ...] = ("hip", "knee"), **change: Any) -> dict[str, Any]:
    n = len(joints)
    ns = T0_NS + k * 1_000_000
    row: dict[str, Any] = {
        "joints": list(joints),
        "seq": k,
        "stamp_ns": ns,
        "t_s": k * 1e-3,
        "mode": "active",
        "timing": {"lateness_us": 3.0, "work_us": 200.0},
        "q_d_rad": [0.1] * n,
        "q_r_rad": [0.1] * n,
        "q_rad": [0.2 * math.sin(k * 1e-3 + j) for j in range(n)],
        "dq_radps": [0.2 * math.cos(k * 1e-3 + j) for j in range(n)],
        "tau_sent_nm": [1.0] * n,
        "tau_acted_nm": [1.5 + 0.001 * k + j for j in range(n)],
        "tau_ext_hat_nm": [0.0] * n,
    }
    row.update(change)
    return row


def status(k: int, mode: str = "active", thermal: str = "ok", fault: str | None = None) -> dict[str, Any]:
    motor = {"id": 1, "model": "AK80-9", "temperature_c": 41, "thermal": thermal, "error": 0, "motor_mode": True}
    return {
        "robot": "leg1",
        "stamp_ns": T0_NS + k * 1_000_000,
        "mode": mode,
        "fault": None if fault is None else {"cause": fault},
        "loop": {"cycles": k, "overruns": 0, "period_us": 1e3, "lateness_us": {"p99": 30.0}, "work_us": {"p99": 3e2}},
        "motors": {"hip": motor, "knee": dict(motor, id=2, thermal="ok")},
    }


def write_record(path: Path, messages: list[tuple[str, int, Any]]) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("any", "jsonschema", b"{}")
        channels: dict[str, int] = {}
        for topic, ns, msg in messages:
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "json", sid)
            w.add_message(channels[topic], ns, json.dumps(msg).encode(), ns)
        w.finish()
    return path


def read_bag(folder: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = {}
    with Reader(folder) as r:
        for conn, ns, data in r.messages():
            out.setdefault(conn.topic, []).append((ns, INDEPENDENT.deserialize_cdr(data, conn.msgtype)))
    return out


def metadata(folder: Path) -> dict[str, Any]:
    from ruamel.yaml import YAML

    return YAML(typ="safe").load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_joint_states_type_hash_is_the_one_ros2_names_it_by() -> None:
    assert ros2.type_hash("sensor_msgs/msg/JointState") == JOINT_STATE_RIHS01
    for msgtype in ros2.TOPICS.values():
        assert ros2.type_hash(msgtype.msgtype) == INDEPENDENT.hash_rihs01(msgtype.msgtype)


def test_a_joint_state_is_little_endian_cdr_of_the_rows_measured_joints() -> None:
    row = cycle_row(7, ("left_hip", "left_knee", "right_hip", "right_knee"))
    data = ros2.serialize(ros2.joint_state(row))
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR, little-endian encapsulation
    msg = INDEPENDENT.deserialize_cdr(data, "sensor_msgs/msg/JointState")
    assert msg.name == row["joints"]
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(row["stamp_ns"], 10**9)
    np.testing.assert_array_equal(msg.position, row["q_rad"])
    np.testing.assert_array_equal(msg.velocity, row["dq_radps"])
    np.testing.assert_array_equal(msg.effort, row["tau_acted_nm"])  # the torque the drivers applied, not sent


@pytest.mark.parametrize(
    ("st", "level", "says"),
    [
        (status(1), ros2.OK, "active"),
        (status(1, thermal="derate"), ros2.WARN, "active"),
        (status(1, mode="fault", fault="position limit: knee 0.93 rad"), ros2.ERROR, "fault: position limit: knee"),
        (status(1, mode="estop", fault="e-stop by root@vm"), ros2.ERROR, "estop: e-stop by"),
    ],
    ids=["walking", "a motor derating", "a fault", "an e-stop"],
)
def test_diagnostics_say_the_mode_the_fault_and_each_motor(st: dict[str, Any], level: int, says: str) -> None:
    msg = INDEPENDENT.deserialize_cdr(ros2.serialize(ros2.diagnostics(st)), "diagnostic_msgs/msg/DiagnosticArray")
    robot, hip, knee = msg.status
    assert robot.level == level and robot.message.startswith(says), (robot.level, robot.message)
    assert {v.key: v.value for v in robot.values}["mode"] == st["mode"]
    assert hip.name.endswith("hip motor") and "41 °C" in hip.message
    assert hip.level == (ros2.WARN if st["motors"]["hip"]["thermal"] != "ok" else ros2.OK) and knee.level == ros2.OK


def test_a_record_exports_as_a_rosbag2_its_own_reader_reads(tmp_path: Path) -> None:
    description = urdf(load_config([CONFIG]))
    rows = [cycle_row(k) for k in range(2000)]
    msgs: list[tuple[str, int, Any]] = [("/robot_description", T0_NS, {"data": description})]
    msgs += [("/exo/status", T0_NS + k * 1_000_000, status(k)) for k in range(0, 2000, 500)]
    msgs += [("/exo/cycle", r["stamp_ns"], r) for r in rows]
    # what a record of Zenoh may hold beside the daemon's rows: none of it exported
    msgs += [
        ("/exo/cycle", T0_NS + 5, dict(rows[5], q_rad=[9.0, 9.0])),  # a seq already taken
        ("/exo/cycle", T0_NS + 6, cycle_row(2001, ("hip", "knee", "ankle"))),  # another joint count
        ("/exo/cycle", T0_NS + 7, [1, 2, 3]),  # not a row
        ("/exo/cycle", T0_NS + 8, dict(cycle_row(2002), tau_acted_nm="lots")),
        ("/exo/cycle", T0_NS + 9, dict(cycle_row(2003), stamp_ns=-5)),  # no time a bag can hold
        ("/exo/cycle", T0_NS + 10, dict(cycle_row(2004), joints=[1, 2])),
        # a status of no shape: its diagnostics say what they can, stamped at 0
        ("/exo/status", T0_NS + 11, {"stamp_ns": "soon", "motors": {"hip": "hot"}, "loop": None}),
    ]
    record = write_record(tmp_path / "rec.mcap", msgs)
    r = subprocess.run(
        [exe("exoctl"), "export", str(record), "--rosbag2", str(tmp_path / "bag")], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    got = read_bag(tmp_path / "bag")
    meta = metadata(tmp_path / "bag")
    assert meta["storage_identifier"] == "mcap" and meta["version"] == 9
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts == {t: len(v) for t, v in got.items()}
    assert counts["/joint_states"] == 2000 and counts["/robot_description"] == 1 and counts["/diagnostics"] == 5
    assert counts["/tf"] == 200  # 2 s at 100 Hz
    for (ns, msg), row in zip(got["/joint_states"], rows):
        assert ns == row["stamp_ns"] and list(msg.position) == row["q_rad"] and list(msg.effort) == row["tau_acted_nm"]
    assert got["/robot_description"][0][1].data == description
    latched = next(t for t in meta["topics_with_message_count"] if t["topic_metadata"]["name"] == "/robot_description")
    assert latched["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    thigh, shank, ankle = got["/tf"][0][1].transforms
    assert (thigh.header.frame_id, thigh.child_frame_id, shank.child_frame_id) == ("pelvis", "thigh", "shank")
    assert shank.transform.translation.z == pytest.approx(-load_config([CONFIG]).model.link.l1_m)
    assert ankle.child_frame_id == "ankle"
    # the hip turns about −y by q1: the quaternion's y is −sin(q1/2)
    q1 = rows[0]["q_rad"][0]
    assert thigh.transform.rotation.y == pytest.approx(-math.sin(q1 / 2))


def bad_export(tmp_path: Path, record: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [exe("exoctl"), "export", str(record), "--rosbag2", str(out)], capture_output=True, text=True, cwd=tmp_path
    )


def test_bad_input_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    record = write_record(tmp_path / "rec.mcap", [("/exo/cycle", T0_NS, cycle_row(0))])
    garbage = tmp_path / "notes.mcap"
    garbage.write_bytes(b"not an mcap file at all")
    empty = write_record(tmp_path / "empty.mcap", [("/exo/events", T0_NS, {"message": "hello"})])
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "mine.txt").write_text("keep")
    target = tmp_path / "elsewhere"
    target.mkdir()
    link = tmp_path / "planted"
    os.symlink(target, link)
    for rec, out, says in (
        (tmp_path / "missing.mcap", tmp_path / "b1", "no such record"),
        (garbage, tmp_path / "b2", "no cycle records"),
        (empty, tmp_path / "b3", "no cycle records"),
        (record, taken, "it exists; name a new folder"),
        (record, link, "it exists; name a new folder"),
    ):
        r = bad_export(tmp_path, rec, out)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and says in lines[0], (rec, out, r.stderr)
    assert not any((tmp_path / b).exists() for b in ("b1", "b2", "b3"))
    assert [p.name for p in taken.iterdir()] == ["mine.txt"] and not any(target.iterdir())


def test_a_walk_of_the_real_processes_exports_as_its_record_holds_it(rig, tmp_path: Path) -> None:
    """The daemon's own record of a walk (a patient pushing): every cycle a JointState with the
    record's names, positions and efforts; the daemon's URDF; its statuses as diagnostics."""
    from exoctl.record.mcaplog import read_messages

    rig.start_motorsim("patient.scenario=step", 'patient.options={"torque_nm": [2.0, 1.0], "start_s": 1.5}')
    d = rig.start_daemon("--autostart", "--duration", "4")
    assert d.wait_exit(40) == 0, d.stderr
    r = subprocess.run(
        [exe("exoctl"), "export", str(rig.mcap), "--rosbag2", str(tmp_path / "bag")], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    rows = [m for _, _, m in read_messages(rig.mcap, {"/exo/cycle"})]
    statuses = [m for _, _, m in read_messages(rig.mcap, {"/exo/status"})]
    got = read_bag(tmp_path / "bag")
    assert len(got["/joint_states"]) == len(rows) > 4000 and len(got["/diagnostics"]) == len(statuses)
    for (ns, msg), row in zip(got["/joint_states"], rows):
        assert ns == row["stamp_ns"] and msg.name == row["joints"]
        assert list(msg.position) == row["q_rad"] and list(msg.effort) == row["tau_acted_nm"]
    assert max(abs(e) for _, m in got["/joint_states"] for e in m.effort) > 0.5  # the leg held against the push
    assert "<robot" in got["/robot_description"][0][1].data
    modes = {m.status[0].values[0].value for _, m in got["/diagnostics"]}
    assert "active" in modes and not any(m.status[0].level == ros2.ERROR for _, m in got["/diagnostics"])


# -- the live graph: as rmw_zenoh lays one out, spelled here from its design and source --------
# ros2/rmw_zenoh liveliness_utils.cpp (TopicInfo, Entity, qos_to_keyexpr) and attachment_helpers.cpp
DOMAIN, NAMESPACE, NODE_NAME = 7, "/exo", "leg1_exo"
TYPES = {
    "/exo/joint_states": "sensor_msgs/msg/JointState",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/exo/robot_description": "std_msgs/msg/String",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}


def rmw_key(topic: str, msgtype: str) -> str:
    package, kind, name = msgtype.split("/")
    return f"{DOMAIN}/{topic.strip('/')}/{package}::{kind}::dds_::{name}_/{INDEPENDENT.hash_rihs01(msgtype)}"


def test_a_ros2_graph_lists_the_node_and_gets_every_joint_state_as_the_daemon_publishes_it(rig) -> None:
    import struct
    import time

    import zenoh
    from support.rig import wait_mode

    from exoctl.remote.zenoh_link import make_config, open_session

    on = rig.overlay(
        "ros2.toml",
        f'[ros2]\nenabled = true\ndomain_id = {DOMAIN}\nnamespace = "{NAMESPACE}"\nnode_name = "{NODE_NAME}"\n',
    )
    rig.start_motorsim("patient.scenario=step", 'patient.options={"torque_nm": [2.0, 1.0], "start_s": 1.0}')
    d = rig.start_daemon("--autostart", overlays=(on,))
    peer = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=[rig.endpoint]))
    samples: dict[str, list[tuple[bytes, bytes | None]]] = {t: [] for t in TYPES}
    telemetry: list[dict[str, Any]] = []

    def keep(topic: str):
        def on(s: zenoh.Sample) -> None:
            samples[topic].append((s.payload.to_bytes(), None if s.attachment is None else s.attachment.to_bytes()))

        return on

    try:
        subs = [peer.declare_subscriber(rmw_key(t, m), keep(t)) for t, m in TYPES.items()]
        subs.append(
            peer.declare_subscriber("exo/leg1/telemetry", lambda s: telemetry.append(json.loads(s.payload.to_bytes())))
        )
        with rig.client() as c:
            st = wait_mode(c, "active")
            time.sleep(3.0)
            tokens = [str(r.ok.key_expr) for r in peer.liveliness().get(f"@ros2_lv/{DOMAIN}/**") if r.ok is not None]
            for s in subs:  # what the graph got; the test's own puts below would reach them too
                s.undeclare()
            # hostile samples on every key of the node's, and a forged token beside its own: it reads none
            for t, m in TYPES.items():
                for body in (b"", b"\x00\x01\x00\x00garbage", b'{"cmd": "estop"}'):
                    peer.put(rmw_key(t, m), body)
            forged = peer.liveliness().declare_token(f"@ros2_lv/{DOMAIN}/{st['source']}/0/0/NN/%/%exo/{NODE_NAME}_x")
            time.sleep(0.5)
            after = c.status()
            forged.undeclare()
    finally:  # closed also when a check above fails: its thread would outlive the test
        peer.close()
    d.signal(__import__("signal").SIGTERM)
    assert d.wait_exit(30) == 0, d.stderr
    assert after["mode"] == "active" and after["fault"] is None  # nothing heard moved or stopped it

    zid = st["source"]  # the daemon's Zenoh session id, as its signed status names it
    node = [t.split("/") for t in tokens if "/NN/" in t]
    assert [p[:3] + p[5:] for p in node] == [["@ros2_lv", str(DOMAIN), zid, "NN", "%", "%exo", NODE_NAME]], tokens
    pubs = {p[9].replace("%", "/"): p for p in (t.split("/") for t in tokens if "/MP/" in t)}
    assert set(pubs) == set(TYPES), tokens
    for topic, p in pubs.items():
        msgtype = TYPES[topic]
        package, kind, name = msgtype.split("/")
        assert len(p) == 13 and p[2] == zid and p[6:9] == ["%", "%exo", NODE_NAME], p
        assert p[10] == f"{package}::{kind}::dds_::{name}_" and p[11] == INDEPENDENT.hash_rihs01(msgtype), p
        assert p[12] == ("::,1:,:,:,," if topic.endswith("robot_description") else "::,10:,:,:,,"), p

    by_stamp = {m["stamp_ns"]: m for m in telemetry}
    states = samples["/exo/joint_states"]
    assert len(states) > 250, len(states)  # 100 Hz for over 3 s
    matched = 0
    seqs, gids = [], set()
    for payload, att in states:
        assert payload[:4] == b"\x00\x01\x00\x00" and att is not None and len(att) == 33
        seq, stamp_ns, gid_len = struct.unpack_from("<qqB", att)
        msg = INDEPENDENT.deserialize_cdr(payload, "sensor_msgs/msg/JointState")
        assert gid_len == 16 and stamp_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        seqs.append(seq)
        gids.add(att[17:])
        row = by_stamp.get(stamp_ns)
        if row is not None:
            matched += 1
            assert msg.name == row["joints"] and list(msg.position) == row["q_rad"], (msg, row)
            assert list(msg.effort) == row["tau_acted_nm"] and list(msg.velocity) == row["dq_radps"]
    assert matched > 0.9 * len(states), (matched, len(states))
    assert np.all(np.diff(seqs) == 1) and len(gids) == 1, (seqs[:5], gids)
    assert (
        max(abs(e) for p, _ in states for e in INDEPENDENT.deserialize_cdr(p, "sensor_msgs/msg/JointState").effort)
        > 0.5
    )
    for topic in ("/tf", "/exo/robot_description", "/diagnostics"):
        assert samples[topic], topic
    tf = INDEPENDENT.deserialize_cdr(samples["/tf"][0][0], "tf2_msgs/msg/TFMessage")
    assert [t.child_frame_id for t in tf.transforms] == ["thigh", "shank", "ankle"]
    desc = INDEPENDENT.deserialize_cdr(samples["/exo/robot_description"][0][0], "std_msgs/msg/String")
    assert desc.data.startswith("<?xml") and 'name="hip"' in desc.data
    diag = INDEPENDENT.deserialize_cdr(samples["/diagnostics"][-1][0], "diagnostic_msgs/msg/DiagnosticArray")
    assert (
        diag.status[0].name == "exoctld: leg1" and {v.key: v.value for v in diag.status[0].values}["mode"] == "active"
    )


@pytest.mark.parametrize(
    ("line", "says"),
    [
        ('node_name = "a/b"', "ros2.node_name: 'a/b' is no ROS 2 node name"),
        ('node_name = "9lives"', "ros2.node_name: '9lives' is no ROS 2 node name"),
        ('namespace = "exo"', "ros2.namespace: 'exo' is no ROS 2 namespace"),
        ('namespace = "/exo/**"', "ros2.namespace: '/exo/**' is no ROS 2 namespace"),  # a Zenoh wildcard
        ("domain_id = 300", "ros2.domain_id: must be <= 232"),
    ],
)
def test_the_config_refuses_a_name_or_domain_a_ros2_graph_cannot_carry(tmp_path: Path, line: str, says: str) -> None:
    from exoctl.core.spec import ConfigError

    overlay = tmp_path / "ros2.toml"
    overlay.write_text(f"[ros2]\nenabled = true\n{line}\n")
    with pytest.raises(ConfigError) as err:
        load_config([CONFIG, overlay])
    assert says in str(err.value) and "\n" not in str(err.value)
