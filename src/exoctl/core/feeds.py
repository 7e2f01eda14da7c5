"""The feeds and the key space: one table that every key, topic and schema name derives from.

A feed is what a robot's programs publish or record: its one name, its key under
`exo/<robot>/` (on Zenoh, and its topic in a record that `exoctl record` makes), its
topic in its publisher's own MCAP record (the daemon's, the emulator's), the name of its schema (`record/schemas.py`
builds each by that name), who publishes it, how often, and how a client knows it is
the daemon's. The queries (`params`, `status`, `robot_description`, `cmd/<command>`),
the identity space (`as/<CN>/`) and the router's register are here too: nothing else in
`src/` spells a key or a topic.

Adding a feed is one row here: the daemon's record gets its channel, `exoctl record`
and the Foxglove bridge its schema, a remote client the right to subscribe (`remote`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

ROOT = "exo"
IDENTITY_SPACE = "as"  # exo/<robot>/as/<CN>/...: a remote certificate's own queries (remote/access.py)
FLEET_REGISTRY = f"{ROOT}/fleet/robots"  # the clinic router's queryable: every robot it has seen
COMMANDS = ("start", "stop", "estop", "reset")  # each exo/<robot>/cmd/<command>, a queryable
QUERIES = ("params", "status", "robot_description")  # answered from the interface's snapshot
ALIVE = "alive"  # exo/<robot>/alive: a robot's liveliness token at the clinic's router


class Vouch(Enum):
    """How a client knows a sample is the daemon's."""

    SEALED = "sealed"  # signed with the launch's key, with a sequence and a stamp (remote/identity.py)
    TAGGED = "tagged"  # the daemon's Zenoh session id and the cycle, vouched for by the status (provenance.py)
    ANSWERED = "answered"  # only ever a signed answer to a query, never published
    NOT = "not"  # no claim: the emulator's, or derived by the reader


@dataclass(frozen=True)
class Ros2Topic:
    """What a feed is on a ROS 2 graph and in a rosbag2 (`record/ros2.py` builds its messages)."""

    topic: str  # relative (joint_states: under the node's namespace) or absolute (/tf), as ROS 2 names resolve
    msgtype: str  # the ROS 2 type, e.g. sensor_msgs/msg/JointState
    latched: bool = False  # a late subscriber still gets the last one (a bag: transient-local; live: sent again)

    def resolved(self, namespace: str = "") -> str:
        """The topic's full name for a node in `namespace` ("" or /a/b)."""
        return self.topic if self.topic.startswith("/") else f"{namespace.rstrip('/')}/{self.topic}"


@dataclass(frozen=True)
class Feed:
    name: str
    key: str | None  # under exo/<robot>/ (None: only in the daemon's record)
    topic: str | None  # in its publisher's MCAP record (None: in none)
    schema: str  # the schema's name (record/schemas.py builds it)
    publisher: str  # the program that publishes (and records) it
    rate: str
    vouch: Vouch
    remote: bool = False  # a remote certificate (and the clinic's router) may subscribe to it
    ros2: Ros2Topic | None = None  # its ROS 2 topic: live with [ros2] enabled, and in `exoctl export --rosbag2`


FEEDS: tuple[Feed, ...] = (
    Feed(
        "telemetry",
        "telemetry",
        "/exo/cycle",
        "exoctl.Cycle",
        "exoctld",
        "every cycle, or one in [telemetry] decimation",
        Vouch.TAGGED,
        remote=True,
    ),
    Feed(
        "joint_states",
        "joint_states",
        "/exo/joint_states",
        "foxglove.JointStates",
        "exoctld",
        "about 100 Hz on Zenoh, every cycle in the record",
        Vouch.TAGGED,
        remote=True,
        ros2=Ros2Topic("joint_states", "sensor_msgs/msg/JointState"),
    ),
    Feed(
        "status",
        "status",
        "/exo/status",
        "exoctl.Status",
        "exoctld",
        "[telemetry] status_hz and on every change; also a query",
        Vouch.SEALED,
        remote=True,
        ros2=Ros2Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
    ),
    Feed("events", "events", "/exo/events", "foxglove.Log", "exoctld", "each event", Vouch.SEALED, remote=True),
    Feed(
        "strides",
        "strides",
        "/exo/stride",
        "exoctl.Stride",
        "exoctld",
        "each completed stride",
        Vouch.SEALED,
        remote=True,
    ),
    Feed(
        "params_changed", "params/changed", "/exo/params", "exoctl.Params", "exoctld", "each accepted set", Vouch.SEALED
    ),
    Feed("session", None, "/exo/session", "exoctl.Session", "exoctld", "a session's start and its end", Vouch.NOT),
    Feed(
        "tf",
        "tf",
        "/tf",
        "foxglove.FrameTransforms",
        "exoctld",
        "100 Hz, from the joint states (exoctl record and the Foxglove bridge derive their own)",
        Vouch.NOT,
        ros2=Ros2Topic("/tf", "tf2_msgs/msg/TFMessage"),
    ),
    Feed(
        "robot_description",
        "robot_description",
        "/robot_description",
        "std_msgs/String",
        "exoctld",
        "latched: once a record, a query",
        Vouch.ANSWERED,
        ros2=Ros2Topic("robot_description", "std_msgs/msg/String", latched=True),  # as robot_state_publisher
    ),
    Feed("truth", "sim/truth", "/sim/truth", "exoctl.SimTruth", "exo-motorsim", "[truth] rate_hz", Vouch.NOT),
)

BY_NAME: dict[str, Feed] = {f.name: f for f in FEEDS}
_BY_KEY: dict[str, Feed] = {f.key: f for f in FEEDS if f.key is not None}
_BY_TOPIC: dict[str, Feed] = {f.topic: f for f in FEEDS if f.topic is not None}


def base(robot: str) -> str:
    """exo/<robot>: everything of one robot is under it."""
    return f"{ROOT}/{robot}"


def key(robot: str, name: str) -> str:
    """The key of a feed, a query or a command (`cmd/estop`), by its name."""
    f = BY_NAME.get(name)
    if f is not None:
        if f.key is None:
            raise KeyError(f"feed {name!r} is not published")
        return f"{base(robot)}/{f.key}"
    if name in QUERIES or name == ALIVE or name == "cmd" or name.startswith("cmd/"):
        return f"{base(robot)}/{name}"
    raise KeyError(f"no feed or query {name!r}")


def keys(robot: str) -> dict[str, str]:
    """Every feed's and query's key of one robot, by name (`cmd`: the commands' prefix)."""
    out = {f.name: f"{base(robot)}/{f.key}" for f in FEEDS if f.key is not None}
    out.update({q: f"{base(robot)}/{q}" for q in QUERIES})
    out["cmd"] = f"{base(robot)}/cmd"
    out[ALIVE] = f"{base(robot)}/{ALIVE}"
    return out


def identity_space(robot: str, cn: str = "") -> str:
    """exo/<robot>/as/<CN>: where a remote certificate named CN asks (the ACL binds it there);
    without a CN, exo/<robot>/as, above every certificate's."""
    return f"{base(robot)}/{IDENTITY_SPACE}" + (f"/{cn}" if cn else "")


def identity_key(robot: str, cn: str, name: str) -> str:
    """A query's key in CN's identity space (`status`, `params`, `cmd/estop`)."""
    if name not in QUERIES and name != "cmd" and not name.startswith("cmd/"):
        raise KeyError(f"no query {name!r}")
    return f"{identity_space(robot, cn)}/{name}"


def identity_of(key_expr: str, robot: str) -> str | None:
    """The CN in exo/<robot>/as/<CN>/..., or None for any other key."""
    prefix = identity_space(robot) + "/"
    if not key_expr.startswith(prefix):
        return None
    name = key_expr[len(prefix) :].split("/", 1)[0]
    return name or None


def remote_keys(robot: str) -> list[str]:
    """The feeds a remote certificate may subscribe to, each by its exact key."""
    return [f"{base(robot)}/{f.key}" for f in FEEDS if f.remote and f.key is not None]


def split(key_expr: str) -> tuple[str, str] | None:
    """(robot, the rest) of exo/<robot>/<rest>, or None for a key outside any robot's space."""
    parts = key_expr.split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT or not parts[1] or not parts[2]:
        return None
    return parts[1], parts[2]


def feed_of_key(key_expr: str) -> Feed | None:
    """The feed published under key_expr (exo/<robot>/<its key>), or None."""
    where = split(key_expr)
    return _BY_KEY.get(where[1]) if where is not None else None


def feed_of_topic(topic: str) -> Feed | None:
    """The feed of a topic, in the daemon's record (/exo/cycle) or in one of `exoctl record`'s
    (the key: exo/<robot>/telemetry)."""
    return _BY_TOPIC.get(topic) or feed_of_key(topic)


def topic(name: str) -> str:
    """A feed's topic in its publisher's MCAP record, by the feed's name."""
    t = BY_NAME[name].topic
    if t is None:
        raise KeyError(f"feed {name!r} is in no record of its publisher's")
    return t


def ros2_topics() -> dict[str, Ros2Topic]:
    """Each feed that has a ROS 2 topic, by the feed's name."""
    return {f.name: f.ros2 for f in FEEDS if f.ros2 is not None}
