"""The registry of feeds (core/feeds.py): every key, topic and schema name comes from it.

A feed added as one row reaches the daemon's record, its Zenoh publishers, the clients'
checks, the ACLs and the recorders' schemas; no module spells a key or a topic itself."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from exoctl.core.feeds import FEEDS, QUERIES, Vouch, feed_of_key, feed_of_topic, identity_of, key, keys, split
from exoctl.record.records import row_layout
from exoctl.record.schemas import for_sample, loadable_problems, schema_named

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "exoctl"
REGISTRY = SRC / "core" / "feeds.py"


def test_each_feed_has_one_name_one_key_one_topic_and_a_schema_foxglove_loads() -> None:
    names = [f.name for f in FEEDS]
    published = [f.key for f in FEEDS if f.key is not None]
    topics = [f.topic for f in FEEDS if f.topic is not None]
    assert len(set(names)) == len(names) and len(set(published)) == len(published) and len(set(topics)) == len(topics)
    assert not set(names) & set(QUERIES) - {"status", "robot_description"}  # a query is a feed's key or its own
    two_legs = row_layout(("left_hip", "left_knee", "right_hip", "right_knee"))
    for f in FEEDS:
        schema = schema_named(f.schema, two_legs, ("left", "right"))
        assert schema.get("title", f.schema) == f.schema or f.schema.startswith(("foxglove.", "std_msgs/"))
        assert loadable_problems(schema) == [], f.name
        if f.key is not None:
            assert feed_of_key(key("leg1", f.name)) is f and for_sample(key("leg1", f.name), {})[0] == f.schema
        if f.topic is not None:
            assert feed_of_topic(f.topic) is f
    # the daemon's own feeds are vouched for: sealed (10 Hz and rarer) or tagged (the loop's rate)
    assert {f.name for f in FEEDS if f.vouch is Vouch.TAGGED} == {"telemetry", "joint_states"}
    assert {"status", "events", "strides", "params_changed"} <= {f.name for f in FEEDS if f.vouch is Vouch.SEALED}


def test_a_sample_as_published_is_given_its_feeds_schema() -> None:
    # a joint-states sample's "joints" are readings (dicts), not a joint list: a recorder
    # once died on them (unhashable) and the record had no channels
    readings = {"joints": [{"name": "hip", "position": 0.1, "velocity": 0.0, "effort": 1.0}], "timestamp": {}}
    assert for_sample("exo/leg1/joint_states", readings)[0] == "foxglove.JointStates"
    two_legs = {"joints": ["left_hip", "left_knee", "right_hip", "right_knee"]}
    name, schema = for_sample("exo/leg1/telemetry", two_legs)
    assert name == "exoctl.Cycle" and "left_knee" in str(schema) and "right_hip" in str(schema)
    assert for_sample("exo/leg1/events", [1, 2])[0] == "foxglove.Log"
    # a peer's hostile joints (any local peer may publish under exo/**): the one-leg schema, no exception
    one_leg = for_sample("exo/leg1/telemetry", {"joints": ["hip", "knee"]})[1]
    for joints in (5, [1, 2], "hipknee", [{"a": 1}], ["j"] * 1000, []):
        assert for_sample("exo/leg1/telemetry", {"joints": joints}) == ("exoctl.Cycle", one_leg), joints
        assert for_sample("exo/leg1/status", {"joints": joints})[0] == "exoctl.Status"


def test_keys_are_split_and_named_back_and_nothing_else_passes_for_one() -> None:
    k = keys("leg1")
    assert k["telemetry"] == "exo/leg1/telemetry" and k["params_changed"] == "exo/leg1/params/changed"
    assert (
        k["truth"] == "exo/leg1/sim/truth"
        and k["cmd"] == "exo/leg1/cmd"
        and key("leg1", "cmd/estop") == "exo/leg1/cmd/estop"
    )
    assert split("exo/leg1/sim/truth") == ("leg1", "sim/truth")
    for outside in ("exo", "exo/leg1", "exo//telemetry", "exo/leg1/", "foo/leg1/telemetry", ""):
        assert split(outside) is None and feed_of_key(outside) is None, outside
    assert feed_of_key("exo/leg1/telemetry/x") is None and feed_of_topic("/exo/nothing") is None
    assert (
        identity_of("exo/leg1/as/bob.1f/cmd/stop", "leg1") == "bob.1f" and identity_of("exo/leg1/as/", "leg1") is None
    )
    for wrong in ("session", "nothing", "cmdx"):
        try:
            key("leg1", wrong)
        except KeyError:
            continue
        raise AssertionError(f"key('leg1', {wrong!r}) gave a key")


def _literals(path: Path) -> list[tuple[int, str]]:
    """The string constants of a module's code (f-strings' fixed parts too), not its docstrings."""
    tree = ast.parse(path.read_text())
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    return [
        (node.lineno, node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
    ]


def test_no_module_but_the_registry_spells_a_key_or_a_topic() -> None:
    topics = {f.topic for f in FEEDS if f.topic is not None}
    relative = {f.key for f in FEEDS if f.key is not None and "/" in f.key}  # params/changed, sim/truth
    tails = {f"/{f.key}" for f in FEEDS if f.key is not None} | {f"/{q}" for q in QUERIES}  # f"{base}/status"
    spelled = []
    for path in sorted(SRC.rglob("*.py")) + sorted((ROOT / "firmware_sim").glob("*.py")):
        if path == REGISTRY:
            continue
        for line, text in _literals(path):
            if text.startswith(("exo/", "/exo/")) or text in topics | relative | tails:
                spelled.append(f"{path.relative_to(ROOT)}:{line}: {text!r}")
    assert not spelled, "\n".join(spelled)


NEW_FEED = (
    '    Feed("guidance", "guidance", "/exo/guidance", "exoctl.Stride", "exoctld", "each stride", '
    "Vouch.SEALED, remote=True),\n"
)

PROBE = r"""
import json
from exoctl.record.records import row_layout
from exoctl.record.schemas import for_sample
from exoctl.remote.access import acl
from exoctl.remote.zenoh_link import SIGNED_FEEDS, keys
from exoctl.runtime.interface import channels
from exoctl.runtime.zenoh_front import PUBLISHED

ch = channels(row_layout(("hip", "knee")))
daemon_acl = acl("leg1", {"anna": "operator"}, local=True)
fed = [r["key_exprs"] for r in daemon_acl["rules"] if r["id"] == "feeds-subscribe"][0]
print(json.dumps({
    "channel": [ch["/exo/guidance"].schema_name] if "/exo/guidance" in ch else [],
    "key": keys("leg1").get("guidance"),
    "sealed": "guidance" in SIGNED_FEEDS,
    "published": "guidance" in PUBLISHED,
    "schema": for_sample("exo/leg1/guidance", {})[0],
    "remote": "exo/leg1/guidance" in fed,
}))
"""


def test_a_feed_added_as_one_row_is_in_the_record_the_keys_the_checks_and_the_acl(tmp_path: Path) -> None:
    copy = tmp_path / "exoctl"
    shutil.copytree(SRC, copy, ignore=shutil.ignore_patterns("__pycache__"))
    registry = copy / "core" / "feeds.py"
    text = registry.read_text()
    anchor = '    Feed("session", None,'
    assert anchor in text
    registry.write_text(text.replace(anchor, NEW_FEED + anchor, 1))
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout)
    assert seen == {
        "channel": ["exoctl.Stride"],
        "key": "exo/leg1/guidance",
        "sealed": True,
        "published": True,
        "schema": "exoctl.Stride",
        "remote": True,
    }


def test_the_operations_page_lists_every_feed_as_the_registry_has_it() -> None:
    page = (ROOT / "docs" / "operations.md").read_text()
    rows = {
        line.split("|")[1].strip(): line for line in page.splitlines() if line.startswith("| ") and line.count("|") == 5
    }
    for f in FEEDS:
        assert f.name in rows, f.name
        row = rows[f.name]
        assert (f.key is None or f"`{f.key}`" in row) and (f.topic is None or f"`{f.topic}`" in row), row
        assert f"`{f.schema}`" in row, row
