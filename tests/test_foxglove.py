"""Foxglove: strict JSON with schemas Foxglove's parser loads, the leg's URDF and frames in
every record, and `exoctl foxglove` serving a live session over Foxglove's WebSocket
protocol (a real protocol client against the real daemon and emulator)."""

from __future__ import annotations

import io
import json
import math
import struct
import subprocess
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
from support.schemas import check_record, validator

from exoctl.config.files import shipped_dir
from exoctl.config.settings import load_config
from exoctl.record.records import ONE_LEG, row_layout
from exoctl.record.schemas import (
    FRAME_TRANSFORMS_SCHEMA,
    JOINT_STATES_SCHEMA,
    LOG_SCHEMA,
    ROBOT_DESCRIPTION_SCHEMA,
    STRIDE_SCHEMA,
    TRUTH_SCHEMA,
    cycle_schema,
    loadable_problems,
    params_schema,
    session_schema,
    status_schema,
)
from exoctl.record.strict_json import dumps, loads
from exoctl.record.urdf import chain_points, frame_transforms, legs_from_urdf, legs_of, urdf

FOUR = ("left_hip", "left_knee", "right_hip", "right_knee")
ALL_SCHEMAS = {
    "exoctl.Cycle": cycle_schema(ONE_LEG),
    "exoctl.Cycle (4 joints)": cycle_schema(row_layout(FOUR)),
    "exoctl.Status": status_schema(("hip", "knee")),
    "exoctl.Status (2 legs)": status_schema(FOUR, ("left", "right")),
    "exoctl.Params": params_schema(),
    "foxglove.JointStates": JOINT_STATES_SCHEMA,
    "foxglove.Log": LOG_SCHEMA,
    "foxglove.FrameTransforms": FRAME_TRANSFORMS_SCHEMA,
    "std_msgs/String": ROBOT_DESCRIPTION_SCHEMA,
    "exoctl.SimTruth": TRUTH_SCHEMA,
    "exoctl.Stride": STRIDE_SCHEMA,
    "exoctl.Session": session_schema(),
}


# -- the parser's rules ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(ALL_SCHEMAS))
def test_every_schema_passes_foxglove_s_parser_rules(name: str) -> None:
    assert loadable_problems(ALL_SCHEMAS[name]) == []


@pytest.mark.parametrize(
    "field, problem",
    [  # what the schemas had before (the parser throws on each)
        ({"type": ["string", "null"]}, "unsupported type"),
        ({"type": "array", "items": {"type": ["integer", "null"]}}, "unsupported array item type"),
        ({"type": "object"}, "without properties"),
        ({"type": "array"}, "without items"),
        ({"type": "array", "items": {"type": "array", "items": {"type": "number"}}}, "unsupported array item"),
        ({"oneOf": [{"const": "a"}]}, "number values"),
    ],
)
def test_the_rules_refuse_what_foxglove_s_parser_throws_on(field: dict[str, Any], problem: str) -> None:
    got = loadable_problems({"type": "object", "properties": {"x": field}})
    assert len(got) == 1 and problem in got[0] and got[0].startswith("x"), got


def test_log_levels_are_an_enum_foxglove_names() -> None:
    level = LOG_SCHEMA["properties"]["level"]
    assert [(a["title"], a["const"]) for a in level["oneOf"]][1:3] == [("DEBUG", 1), ("INFO", 2)]


# -- strict JSON ---------------------------------------------------------------------------------------
def test_a_row_before_the_first_reply_is_strict_json_with_null_and_validates() -> None:
    lay = ONE_LEG
    v = list(lay.struct.unpack(bytes(lay.size)))
    v[lay.index["stamp_ns"]] = 1_797_000_000_123_456_789  # beyond 2**53
    age = lay.index["feedback_age_ms"]
    v[age] = math.inf  # no reply yet
    v[lay.index["temperature_c"]] = -1  # not reported
    payload = lay.cycle_json(tuple(v))
    assert b"Infinity" not in payload and b"NaN" not in payload
    row = loads(payload)  # orjson refuses NaN / Infinity
    assert row["feedback_age_ms"][0] is None and row["temperature_c"][0] is None
    assert row["stamp"]["sec"] * 10**9 + row["stamp"]["nsec"] == 1_797_000_000_123_456_789
    assert list(validator(cycle_schema(lay)).iter_errors(row)) == []
    row["q_rad"][0] = None  # a null where the schema does not allow one is caught
    assert list(validator(cycle_schema(lay)).iter_errors(row))


def test_strict_dumps_writes_non_finite_numbers_as_null() -> None:
    assert loads(dumps({"a": math.nan, "b": [math.inf, -math.inf, 1.5]})) == {"a": None, "b": [None, None, 1.5]}


# -- the robot description ------------------------------------------------------------------------------
@pytest.mark.parametrize("config, legs", [("exo.toml", 1), ("bilateral.toml", 2)])
def test_the_urdf_loads_with_two_revolute_joints_per_leg_and_its_frames_put_the_ankle_where_the_model_does(
    config: str, legs: int
) -> None:
    yourdfpy = pytest.importorskip("yourdfpy", reason="yourdfpy (the test extra) is not installed")
    cfg = load_config(shipped_dir() / config)
    text = urdf(cfg)
    robot = yourdfpy.URDF.load(io.StringIO(text), build_scene_graph=True, load_meshes=False)
    revolute = [j.name for j in robot.robot.joints if j.type == "revolute"]
    assert revolute == list(cfg.joint_names) and len(revolute) == 2 * legs
    descs = legs_of(cfg)
    assert [(d.hip, d.knee, d.l1_m, d.l2_m) for d in legs_from_urdf(text)] == [
        (d.hip, d.knee, d.l1_m, d.l2_m) for d in descs
    ]
    q = [0.4, 0.9, -0.2, 0.1][: 2 * legs]  # hip forward and knee bent; the other leg behind
    robot.update_cfg(dict(zip(revolute, q)))
    tf = frame_transforms(descs, q, 0)["transforms"]
    for k, leg in enumerate(descs):
        want = chain_points(leg, q[2 * k], q[2 * k + 1])[2]
        got = robot.get_transform(leg.frame("ankle"), "pelvis")[:3, 3]
        assert got == pytest.approx(want, abs=1e-9)
        # the same ankle from the /tf chain pelvis → thigh → shank → ankle
        chain = tf[3 * k : 3 * k + 3]
        assert [t["child_frame_id"] for t in chain] == [leg.frame(p) for p in ("thigh", "shank", "ankle")]
        pos = compose(chain)
        assert pos == pytest.approx(want, abs=1e-9)
    ankle_x = chain_points(descs[0], 0.4, 0.9)[2][0]
    assert ankle_x == pytest.approx(0.42875 * math.sin(0.4) + descs[0].l2_m * math.sin(-0.5))


def compose(chain: list[dict[str, Any]]) -> tuple[float, float, float]:
    """The last frame's origin in the first one's parent, through translations and rotations."""
    import numpy as np

    def rot(q: dict[str, float]) -> Any:
        x, y, z, w = q["x"], q["y"], q["z"], q["w"]
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )

    r, p = np.eye(3), np.zeros(3)
    for t in chain:
        tr = t["translation"]
        p = p + r @ np.array([tr["x"], tr["y"], tr["z"]])
        r = r @ rot(t["rotation"])
    return tuple(p)  # type: ignore[return-value]


def test_exoctl_urdf_prints_it_and_a_bad_render_request_is_one_line(tmp_path: Path) -> None:
    from support.procs import exe

    r = subprocess.run([exe("exoctl"), "urdf"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("<?xml") and '<joint name="knee" type="revolute">' in r.stdout
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"nothing")
    r = subprocess.run(
        [exe("exoctl"), "urdf", "--render", str(tmp_path / "x.png"), "--record", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.png").exists()


# -- a record, checked message by message -----------------------------------------------------------------
# -- live, over Foxglove's WebSocket protocol -------------------------------------------------------------
def ws_url(proc: subprocess.Popen, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "ws://" in line:
            return line.split("ws://", 1)[1].split()[0].rstrip(",")
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"exoctl foxglove printed no URL (exit {proc.poll()})")


class FoxgloveClient:
    """The protocol's client side (subprotocol foxglove.sdk.v1, foxglove.websocket.v1's successor,
    which foxglove-sdk's server takes): advertisements, subscriptions, message data frames
    (opcode 1: subscription id, log time, payload)."""

    def __init__(self, url: str, stack: ExitStack) -> None:
        from websockets.sync.client import connect

        self.ws = stack.enter_context(
            connect(f"ws://{url}", subprotocols=["foxglove.sdk.v1"], open_timeout=10, max_size=None)
        )
        self.channels: dict[str, dict[str, Any]] = {}
        self.by_sub: dict[int, str] = {}
        self.messages: dict[str, list[tuple[int, bytes, float]]] = {}
        self.server_info: dict[str, Any] | None = None

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                m = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(m, str):
                op = json.loads(m)
                if op.get("op") == "serverInfo":
                    self.server_info = op
                elif op.get("op") == "advertise":
                    for ch in op["channels"]:
                        self.channels[ch["topic"]] = ch
            elif m[0] == 1:
                sub, log_time = struct.unpack_from("<IQ", m, 1)
                topic = self.by_sub.get(sub, "?")
                self.messages.setdefault(topic, []).append((log_time, m[13:], time.monotonic()))

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sid = len(self.by_sub) + 1
            self.by_sub[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def test_exoctl_foxglove_serves_the_live_session_and_its_record_loads_in_foxglove(rig: Any, tmp_path: Path) -> None:
    pytest.importorskip("websockets", reason="websockets (the test extra) is not installed")
    rig.require_steady_loop()
    rig.start_motorsim()
    rig.start_daemon("--autostart")
    with rig.client() as c:
        from support.rig import wait_mode

        wait_mode(c, "active", 30.0)
        before = c.status()["loop"]["overruns"]
    rate_hz = 60.0
    bridge = subprocess.Popen(
        rig.cli_args("foxglove", "--port", "0", "--rate", f"{rate_hz:g}", "--duration", "40"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=rig.bus.child_env(),
    )
    rig.extra_procs.append(bridge)
    recorder = subprocess.Popen(
        rig.cli_args("record", "--out", str(tmp_path / "rec.mcap"), "--duration", "8"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=rig.bus.child_env(),
    )
    rig.extra_procs.append(recorder)
    url = ws_url(bridge, 60.0)
    assert url.startswith("127.0.0.1:")
    with ExitStack() as stack:
        fox = FoxgloveClient(url, stack)
        fox.pump(3.0)
        assert fox.server_info is not None and not fox.server_info.get("capabilities"), fox.server_info  # read-only
        want = {"/exo/cycle", "/exo/joint_states", "/tf", "/exo/status", "/robot_description"}
        assert want <= set(fox.channels), sorted(fox.channels)
        for topic, ch in fox.channels.items():
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
            assert loadable_problems(json.loads(ch["schema"])) == [], topic
        fox.subscribe("/exo/cycle", "/exo/joint_states", "/tf", "/robot_description")
        # strangers meanwhile: garbage, a huge frame, a publish the server never offered
        from websockets.sync.client import connect

        for junk in ("not json", json.dumps({"op": "advertise", "channels": [{"id": 1, "topic": "/cmd"}]}), "[" * 5000):
            h = stack.enter_context(
                connect(f"ws://{url}", subprotocols=["foxglove.sdk.v1"], open_timeout=10, max_size=None)
            )
            h.send(junk)
        h.send(b"\x01" + b"\x00" * 2_000_000)  # client message data on no channel
        deadline = time.monotonic() + 60
        while recorder.poll() is None and time.monotonic() < deadline:  # the client keeps reading meanwhile
            fox.pump(0.1)  # (exoctl record keeps what is published, an impostor's too: not its test)
        # a local impostor on the unsigned telemetry key: junk, a 1000-joint sample, joints of ints
        import zenoh

        from exoctl.remote.zenoh_link import make_config, open_session

        impostor = stack.enter_context(open_session(make_config(listen=[], connect=[rig.endpoint])))
        fake = lambda joints: json.dumps({"seq": 0, "t_s": 1.0, "stamp_ns": 1, "joints": joints}).encode()  # noqa: E731
        junk = [b"not json", b"[" * 5000, fake([f"j{i}" for i in range(1000)]), fake([1, 2]), fake(["knee", "hip"])]
        pub = impostor.declare_publisher("exo/leg1/telemetry", congestion_control=zenoh.CongestionControl.DROP)
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:
            for j in junk:
                pub.put(j)
            fox.pump(0.05)
    js = fox.messages.get("/exo/joint_states", [])
    cycles = fox.messages.get("/exo/cycle", [])
    span_s = js[-1][2] - js[0][2] if len(js) > 1 else 0.0
    assert span_s > 9.0 and (len(js) - 1) / span_s >= 50.0, (len(js), span_s)
    assert all(loads(p)["joints"] == ["hip", "knee"] for _, p, _ in cycles)  # none of the impostor's
    assert json.loads(fox.channels["/exo/cycle"]["schema"])["properties"]["q_rad"]["maxItems"] == 2
    seqs = [loads(p)["seq"] for _, p, _ in cycles]
    steps = {b - a for a, b in zip(seqs, seqs[1:])}
    assert len(steps) == 1, sorted(steps)[:10]  # no gap in their sequence
    angles = [[j["position"] for j in loads(p)["joints"]] for _, p, _ in js]
    assert all(-0.6 < q[0] < 0.9 and -0.45 < q[1] < 1.5 for q in angles)
    assert max(q[0] for q in angles) - min(q[0] for q in angles) > 0.05  # the leg moves
    assert fox.messages.get("/tf") and fox.messages.get("/robot_description")
    assert "<robot" in loads(fox.messages["/robot_description"][0][1])["data"]
    # the leg's real angles: each sample is the daemon's own cycle of that stamp
    by_stamp = {loads(p)["stamp_ns"]: loads(p)["q_rad"] for _, p, _ in cycles}
    for log_time, p, _ in js[:50]:
        assert [j["position"] for j in loads(p)["joints"]] == by_stamp[log_time]
    assert bridge.poll() is None, "a stranger's frames ended the server"
    with rig.client() as c:
        after = c.status()["loop"]["overruns"]
    recorder.wait(60)
    bridge.terminate()
    out, _ = bridge.communicate(timeout=30)
    refused = int(out.rsplit("dropped (", 1)[1].split()[0])
    assert refused > 100, out  # the impostor's samples: not the daemon's session, counted and dropped
    rig.close()
    # the daemon's record and `exoctl record`'s: every message valid, the URDF and /tf in both
    from mcap.reader import make_reader

    with open(rig.mcap, "rb") as f:
        attached = {a.name: a.data for a in make_reader(f).iter_attachments()}
    assert legs_from_urdf(attached["robot.urdf"].decode()) == legs_of(load_config(rig.config_paths()))
    check_record(rig.truth)
    counts = check_record(rig.mcap)
    assert counts["/robot_description"] >= 1 and counts["/tf"] > 0 and counts["/exo/cycle"] > 10 * counts["/tf"] / 2
    rec = check_record(tmp_path / "rec.mcap")
    assert rec.get("exo/leg1/joint_states", 0) > 100 and rec.get("exo/leg1/tf", 0) > 100, rec
    assert rec.get("exo/leg1/robot_description") == 1
    print(
        f"joint states {(len(js) - 1) / span_s:.1f} Hz over {span_s:.1f} s, one cycle in {steps.pop()}; "
        f"overruns while walking: {after - before} with exoctl foxglove and exoctl record running"
    )


# -- the shipped layout ------------------------------------------------------------------------------------
def panels(node: Any) -> list[dict[str, Any]]:
    if isinstance(node, dict):
        if node.get("type") == "panel":
            return [node]
        return [p for v in node.values() for p in panels(v)]
    if isinstance(node, list):
        return [p for v in node for p in panels(v)]
    return []


def test_the_shipped_layout_is_the_robot_s_and_every_plot_path_names_a_field_of_the_cycle() -> None:
    from exoctl.app.foxglove_layout import layout_json

    root = Path(__file__).resolve().parent.parent
    shipped = json.loads((root / "docs" / "foxglove-layout.json").read_text())
    assert shipped == json.loads(layout_json(("hip", "knee"))), "docs/foxglove-layout.json: regenerate it"
    props = cycle_schema(ONE_LEG)["properties"]
    found = panels(shipped)
    kinds = {p["panelType"] for p in found}
    assert kinds == {"Plot", "ThreeDee", "Log"}, kinds  # foxglove-sdk's names
    paths = [s["value"] for p in found if p["panelType"] == "Plot" for s in p["config"]["paths"]]
    assert len(paths) == 10  # per joint: q_d, q_r, q; τ̂, τ sent
    for path in paths:
        topic, _, rest = path.partition(".")
        field, _, index = rest.partition("[")
        assert topic == "/exo/cycle" and props[field]["type"] == "array" and int(index.rstrip("]")) < 2, path
    three_d = next(p for p in found if p["panelType"] == "ThreeDee")
    urdf_layer = three_d["config"]["layers"]["urdf"]
    assert urdf_layer["sourceType"] == "topic" and urdf_layer["topic"] == "/robot_description"
    assert three_d["config"]["followTf"] == "pelvis"


@pytest.mark.parametrize(
    "args, said",
    [
        (["--host", "0.0.0.0"], "loopback only"),
        (["--rate", "0"], "--rate must be in"),
        (["--rate", "nan"], "--rate must be in"),
        (["--port", "70000"], "--port must be 0..65535"),
    ],
)
def test_exoctl_foxglove_refuses_a_bad_option_in_one_line_and_serves_nothing(args: list[str], said: str) -> None:
    from support.procs import exe

    r = subprocess.run(
        [exe("exoctl"), "foxglove", *args, "--duration", "1"], capture_output=True, text=True, timeout=60
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and said in lines[0] and "ws://" not in r.stdout, (r.stdout, r.stderr)
