"""The JSON schemas of every channel exoctl publishes and records, in the form Foxglove loads.

Foxglove's JSON-schema parser (mcap-support/src/parseJsonSchema.ts in foxglove/studio)
takes one `type` per field, `properties` on every object, `items` on every array (of
scalars or objects, never of arrays) and enums as `oneOf` of numeric `const`s with a
`title`; `loadable_problems` checks those rules. A field that may be `null` (a
non-finite number, a value not known yet) says so with `"nullable": true` and in its
description: its type stays one (tests/support/schemas.py's validator honours the keyword).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from exoctl.core.feeds import feed_of_key
from exoctl.core.vocabulary import JOINTS
from exoctl.record.records import FIELDS, MODES, PER_JOINT, PHASES, SCHEMA_VERSION, STOP_PHASES, TIMING, RowLayout

JSON_SAFE_INT = 2**53  # beyond this a JavaScript reader loses digits
_TYPE = {"d": "number", "f": "number", "q": "integer", "h": "integer", "B": "integer", "?": "boolean"}


def obj(props: dict[str, Any], required: Sequence[str] = (), **extra: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": props, **extra}
    if required:
        out["required"] = list(required)
    return out


def arr(items: dict[str, Any], **extra: Any) -> dict[str, Any]:
    return {"type": "array", "items": items, **extra}


def scalar(kind: str, doc: str = "", nullable: bool = False, **extra: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"type": kind, **extra}
    if nullable:
        out["nullable"] = True
    if doc:
        out["description"] = doc
    return out


TIME = obj({"sec": scalar("integer"), "nsec": scalar("integer")}, ("sec", "nsec"))
STAMP = {**TIME, "description": "stamp_ns as seconds and nanoseconds (exact in JavaScript; stamp_ns is not)"}
STAMP_NS = scalar("integer", "wall clock, ns (beyond 2^53: JavaScript readers take `stamp`)")
VEC3 = obj({k: scalar("number") for k in "xyz"}, tuple("xyz"))
QUAT = obj({k: scalar("number") for k in "xyzw"}, tuple("xyzw"))


# -- the cycle (exoctl.Cycle) -----------------------------------------------------------------------
NULL_WHEN = {
    "feedback_age_ms": "null: no reply from the driver yet",
    "temperature_c": "null: not reported",
    "stop_phase": "null: not stopping",
    "gait_cycles": "null: not walking on the gait",
}


def cycle_schema(layout: RowLayout) -> dict[str, Any]:
    joints = layout.joints
    n = len(joints)
    order = f"[{', '.join(joints)}]"
    props: dict[str, Any] = {
        "v": scalar("integer", f"schema version ({SCHEMA_VERSION})", const=SCHEMA_VERSION),
        "joints": arr(scalar("string"), description="the order of every per-joint list"),
        "stamp": STAMP,
    }
    for f in FIELDS:
        if f.name in TIMING:
            continue
        why = NULL_WHEN.get(f.name, "")
        item = scalar(_TYPE[f.code], nullable=bool(why))
        doc = " ".join(x for x in (f.doc, why) if x)
        if f.name in PER_JOINT:
            props[f.name] = arr(item, minItems=n, maxItems=n, description=f"{order} {doc}".strip())
        else:
            props[f.name] = {**item, **({"description": doc} if doc else {})}
    props["stamp_ns"] = STAMP_NS
    props["mode"] = scalar("string", "the mode machine's mode", enum=list(MODES))
    props["stop_phase"] = scalar(
        "string", NULL_WHEN["stop_phase"], nullable=True, enum=[p for p in STOP_PHASES if p] + [None]
    )
    props["temperature_c"] = arr(
        scalar("integer", nullable=True), description=f"{order} °C; {NULL_WHEN['temperature_c']}"
    )
    props["motor_mode"] = arr(scalar("boolean"), description=f"{order} the driver is taken to be in motor mode")
    props["timing"] = obj(
        {
            "lateness_us": scalar("number", "the cycle's start after its deadline"),
            "work_us": scalar("number", "the previous cycle's work"),
            "phase_us": obj({p: scalar("number") for p in PHASES}, description="per phase, µs"),
        }
    )
    return obj(
        props,
        ("v", "joints", "seq", "t_s", "stamp_ns", "mode", "q_d_rad", "q_r_rad", "q_rad", "dq_radps")
        + ("tau_sent_nm", "tau_ext_hat_nm", "estimate_valid"),
        title="exoctl.Cycle",
        description="One control cycle of exoctld (angles rad, velocities rad/s, torques N·m, joint space).",
    )


# -- Foxglove's own messages ----------------------------------------------------------------------------
JOINT_STATES_SCHEMA: dict[str, Any] = obj(
    {
        "timestamp": TIME,
        "joints": arr(
            obj(
                {
                    "name": scalar("string"),
                    "position": scalar("number", "rad"),
                    "velocity": scalar("number", "rad/s"),
                    "effort": scalar("number", "N·m, the torque sent"),
                },
                ("name",),
            )
        ),
    },
    ("timestamp", "joints"),
    title="foxglove.JointStates",
)

LOG_LEVELS = ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")
LOG_SCHEMA: dict[str, Any] = obj(
    {
        "timestamp": TIME,
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [{"title": name, "const": i} for i, name in enumerate(LOG_LEVELS)],
        },
        "message": scalar("string"),
        "name": scalar("string"),
        "file": scalar("string"),
        "line": scalar("integer"),
    },
    ("timestamp", "level", "message", "name", "file", "line"),
    title="foxglove.Log",
)

FRAME_TRANSFORMS_SCHEMA: dict[str, Any] = obj(
    {
        "transforms": arr(
            obj(
                {
                    "timestamp": TIME,
                    "parent_frame_id": scalar("string"),
                    "child_frame_id": scalar("string"),
                    "translation": VEC3,
                    "rotation": QUAT,
                },
                ("timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"),
            )
        )
    },
    ("transforms",),
    title="foxglove.FrameTransforms",
)

ROBOT_DESCRIPTION_SCHEMA: dict[str, Any] = obj(
    {"data": scalar("string", "the robot's URDF (XML)")},
    ("data",),
    title="std_msgs/String",
    description="The robot description, as Foxglove's 3D panel takes it from a topic.",
)


# -- status and parameters ------------------------------------------------------------------------------
def params_props() -> dict[str, Any]:
    """One property per live parameter (config/params.py's keys): a pair per joint of the
    leg, a number, or the walk's mode."""
    from exoctl.config.params import KEYS, PAIR_KEYS, SCALAR_KEYS
    from exoctl.core.gait import GAIT_KINDS

    def typed(key: str) -> dict[str, Any]:
        if key in PAIR_KEYS:
            return arr(scalar("number"), minItems=2, maxItems=2, description="[hip, knee]")
        if key in SCALAR_KEYS:
            return scalar("number")
        if key == "gait.kind":
            return scalar("string", " | ".join(GAIT_KINDS) + " (read-only)", enum=list(GAIT_KINDS))
        return scalar("string", "active | passive", enum=["active", "passive"])

    return {k: typed(k) for k in KEYS}


def _summary() -> dict[str, Any]:
    return obj({k: scalar("number") for k in ("p50", "p99", "p999", "max", "mean")} | {"n": scalar("integer")})


def _ints(*names: str) -> dict[str, Any]:
    return {k: scalar("integer") for k in names}


def status_schema(joints: Sequence[str], legs: Sequence[str] = ()) -> dict[str, Any]:
    motor = obj(
        {
            "id": scalar("integer", "CAN id"),
            "model": scalar("string"),
            "position_rad": scalar("number", "null: no reply yet", nullable=True),
            "velocity_radps": scalar("number", "null: no reply yet", nullable=True),
            "torque_nm": scalar("number", "the torque that acted; null: no reply yet", nullable=True),
            "temperature_c": scalar("integer", "null: not reported", nullable=True),
            "error": scalar("integer", "the driver's error code"),
            "feedback_age_ms": scalar("number", "null: no reply yet", nullable=True),
            "motor_mode": scalar("boolean", "null: before the handshake", nullable=True),
            "out_of_motor_mode": scalar("string", "why not; null: in motor mode", nullable=True),
            "thermal": scalar(
                "string",
                "its temperature's band (config/motor_models.toml): ok, warm (said), derating (the torque"
                " limit falls), hot (the walk stops safely); null: before the loop said",
                enum=["ok", "warm", "derating", "hot"],
                nullable=True,
            ),
        }
    )
    leg = obj({"mode": scalar("string", enum=list(MODES)), "stop_phase": scalar("string", nullable=True)})
    fault = obj({"t_s": scalar("number"), "cause": scalar("string"), "kind": scalar("string")})
    loop = obj(
        _ints("cycles", "overruns", "skipped", "late_starts", "stale_cycles", "rows_dropped")
        | _ints("messages_dropped", "interface_restarts")
        | {
            "period_us": scalar("number"),
            "lateness_us": _summary(),
            "work_us": _summary(),
            "phase_us": obj({p: _summary() for p in PHASES}),
        }
    )
    mcap = obj(
        _ints("written", "dropped", "queued")
        | {"files": arr(scalar("string")), "error": scalar("string", "null: none", nullable=True)},
        nullable=True,
        description="the daemon's record; null: not recording",
    )
    return obj(
        {
            "v": scalar("integer"),
            "stamp_ns": STAMP_NS,
            "stamp": STAMP,
            "robot": scalar("string"),
            "source": scalar(
                "string", "the Zenoh id whose telemetry is the daemon's (provenance); null: no Zenoh", nullable=True
            ),
            "source_seq": scalar(
                "integer",
                "the latest cycle that session published before this status: a sample of it at or below is"
                " a replay; null: none yet",
                nullable=True,
            ),
            "joints": arr(scalar("string")),
            "legs": obj({name: leg for name in legs}, nullable=True, description="per leg; null: a one-leg robot"),
            "mode": scalar("string", enum=list(MODES)),
            "walking": scalar("boolean"),
            "stop_phase": scalar("string", "null: not stopping", nullable=True),
            "note": scalar("string"),
            "t_s": scalar("number"),
            "fault": obj(
                {"cause": scalar("string"), "kind": scalar("string")}, nullable=True, description="null: none"
            ),
            "faults": arr(fault, description="the latest faults, oldest first"),
            "loop": loop,
            "realtime": obj(
                {
                    "policy": scalar("string"),
                    "priority": scalar("integer"),
                    "mlockall": scalar("boolean"),
                    "cpu_affinity": arr(scalar("integer")),
                }
            ),
            "motors": obj({j: motor for j in joints}, description="per joint"),
            "params": obj(params_props()),
            "bus": scalar("string"),
            "bus_stats": obj(_ints("sent", "received", "echoes_dropped", "undecodable", "send_errors")),
            "telemetry": obj(
                _ints("published", "publish_errors", "dropped", "queries", "busy", "behind_rows", "shed")
                | {"mcap": mcap}
            ),
            "interface": obj(_ints("pid", "generation", "restarts")),
            "uptime_s": scalar("number"),
            "final": scalar("boolean", "the last status of the daemon's run"),
            "session": _session_status(),
        },
        ("v", "stamp_ns", "mode", "loop", "motors"),
        title="exoctl.Status",
        description="exoctld status, a few times a second: mode, faults, loop statistics, motors, parameters.",
    )


def params_schema() -> dict[str, Any]:
    props = params_props()
    return obj(
        {
            "v": scalar("integer"),
            "stamp_ns": STAMP_NS,
            "stamp": STAMP,
            "by": scalar("string", "who set them"),
            "changed": obj(props, description="the keys that changed, with their new values"),
            "params": obj(props),
        },
        ("v", "stamp_ns", "params"),
        title="exoctl.Params",
        description="The live parameters after an accepted change, with who changed what.",
    )


# -- sessions: strides, begin and end (record/sessions.py, core/strides.py) --------------------------
def _per_joint(doc: str, nullable: bool = False) -> dict[str, Any]:
    return arr(scalar("number", nullable=nullable), description=f"per joint, in `joints` order: {doc}")


STRIDE_PROPS: dict[str, Any] = {
    "leg": scalar("string", "the leg's name (leg: a one-leg robot)"),
    "index": scalar("integer", "1, 2, ... per leg in its session"),
    "start_t_s": scalar("number", "loop time at the stride's start"),
    "duration_s": scalar("number"),
    "cadence_per_min": scalar("number", "60 / duration_s"),
    "joints": arr(scalar("string")),
    "rom_rad": _per_joint("range of motion, max q - min q"),
    "rom_gait_rad": _per_joint("the gait's own range of motion over the stride"),
    "work_j": _per_joint("the patient's work, sum of tau_hat*dq*dt over valid cycles (> 0: drove, < 0: resisted)"),
    "work_truth_j": {**_per_joint("the same of the emulator's true torque"), "nullable": True},
    "mean_abs_tau_stance_nm": _per_joint("mean |tau_hat| in stance (first 60 % of the cycle); null: none valid", True),
    "mean_abs_tau_swing_nm": _per_joint("mean |tau_hat| in swing; null: none valid", True),
    "guidance_rms_rad": _per_joint("RMS of q_r - q_d: how far the admittance moved the gait"),
    "guidance_max_rad": _per_joint("max |q_r - q_d|"),
    "valid_fraction": scalar("number", "of the stride's cycles with a valid estimate"),
}
STRIDE_SCHEMA: dict[str, Any] = obj(
    {"session": scalar("string", "the session's id", nullable=True), "stamp": STAMP, **STRIDE_PROPS},
    ("leg", "index", "duration_s", "joints", "work_j"),
    title="exoctl.Stride",
    description="One completed gait cycle of one leg: what the patient did in it.",
)


def session_schema() -> dict[str, Any]:
    """exoctl.Session: a walk's begin (patient, operator, parameters) and end (its summary)."""
    summary = obj(
        {
            "v": scalar("integer"),
            "id": scalar("string"),
            "patient": scalar("string", "pseudonymous ID; null: none given", nullable=True),
            "operator": scalar("string", "who started it", nullable=True),
            "robot": scalar("string"),
            "started": {**TIME, "description": "the walk's first cycle"},
            "ended": {**TIME, "description": "the session's end"},
            "record": scalar("string", nullable=True),
            "recovered": scalar("boolean", "summarised from the record after its daemon was killed"),
            "complete": scalar("boolean"),
            "joints": arr(scalar("string")),
            "legs": arr(scalar("string")),
            "walk_time_s": scalar("number", "time on the gait"),
            "steps": scalar("integer", "completed gait cycles, every leg's"),
            "cadence_per_min": scalar("number", "gait cycles a minute; null: none completed", nullable=True),
            "rom_rad": _per_joint("mean range of motion per stride (the walk's, with no whole stride)", True),
            "rom_gait_rad": _per_joint("the gait's", True),
            "participation_j": _per_joint("the patient's work over the session, J"),
            "participation_truth_j": {**_per_joint("the same of the true torque"), "nullable": True},
            "valid_fraction": scalar("number"),
            "strides": arr(obj(STRIDE_PROPS)),
            "params": obj(params_props()),
        },
        nullable=True,
    )
    return obj(
        {
            "v": scalar("integer"),
            "event": scalar("string", "begin | end", enum=["begin", "end"]),
            "id": scalar("string"),
            "patient": scalar("string", "pseudonymous ID; null: none given", nullable=True),
            "operator": scalar("string", nullable=True),
            "robot": scalar("string"),
            "stamp_ns": STAMP_NS,
            "stamp": STAMP,
            "params": obj(params_props()),
            "config": scalar("string"),
            "summary": summary,
        },
        ("v", "event", "id"),
        title="exoctl.Session",
        description="A session begins (who walks, who runs it, with what) and ends (what the patient did).",
    )


def _session_status() -> dict[str, Any]:
    current = obj(
        {
            "leg": scalar("string"),
            "stride": scalar("integer", "the stride under way; null: off the gait", nullable=True),
            "counts": scalar("boolean", "seen from its start: it will count"),
            "work_j": {**_per_joint("the patient's work in it so far; null: off the gait"), "nullable": True},
        }
    )
    return obj(
        {
            "id": scalar("string", nullable=True),
            "patient": scalar("string", nullable=True),
            "walking": scalar("boolean"),
            "steps": scalar("integer"),
            "walk_time_s": scalar("number"),
            "participation_j": _per_joint("the session's so far"),
            "current": arr(current),
            "strides": arr(obj({"leg": scalar("string"), "index": scalar("integer"), "work_j": _per_joint("J")})),
            "last_session": obj(
                {
                    "id": scalar("string"),
                    "patient": scalar("string", nullable=True),
                    "walk_time_s": scalar("number"),
                    "steps": scalar("integer"),
                    "participation_j": _per_joint("J"),
                },
                nullable=True,
            ),
        },
        nullable=True,
        description="the session under way (biofeedback: the recent strides' participation); null: none kept",
    )


_TRUTH_PAIR = arr(scalar("number"), minItems=2, maxItems=2, description="[hip, knee]")
TRUTH_SCHEMA: dict[str, Any] = obj(
    {
        "v": scalar("integer", "schema version"),
        "t_s": scalar("number", "session time, s since the host entered motor mode"),
        "q_rad": _TRUTH_PAIR,
        "dq_radps": _TRUTH_PAIR,
        "tau_ext_nm": {**_TRUTH_PAIR, "description": "[hip, knee] the patient's torque on each joint"},
        "tau_motor_nm": {**_TRUTH_PAIR, "description": "[hip, knee] what the drivers applied"},
        "stuck": arr(scalar("boolean")),
        "stamp_ns": STAMP_NS,
        "stamp": STAMP,
    },
    ("t_s", "q_rad", "dq_radps", "tau_ext_nm", "tau_motor_nm"),
    title="exoctl.SimTruth",
    description="True state of the emulated leg and the patient's torque (joint space, hip then knee).",
)


# -- the rules ---------------------------------------------------------------------------------------------
_SCALARS = ("boolean", "string", "number", "integer")


def loadable_problems(schema: dict[str, Any], path: str = "") -> list[str]:
    """Where Foxglove's JSON-schema parser would throw on this schema (none: it loads)."""
    out: list[str] = []
    where = path or "(root)"
    if schema.get("type") != "object":
        return [f'{where}: expected "type": "object", got {schema.get("type")!r}']
    props = schema.get("properties")
    if not isinstance(props, dict):
        return [f"{where}: an object without properties"]
    for name, field in props.items():
        at = f"{path}.{name}" if path else name
        if not isinstance(field, dict):
            out.append(f"{at}: not a schema")
            continue
        if "oneOf" in field:
            alts = field["oneOf"]
            if not (isinstance(alts, list) and all(isinstance(a.get("const"), int | float) for a in alts)):
                out.append(f"{at}: oneOf alternatives must have number values")
            continue
        kind = field.get("type")
        if kind in ("boolean", "number", "integer"):
            continue
        if kind == "string":
            if field.get("contentEncoding") not in (None, "base64"):
                out.append(f"{at}: unsupported contentEncoding {field['contentEncoding']!r}")
        elif kind == "object":
            out += loadable_problems(field, at)
        elif kind == "array":
            item = field.get("items")
            if not isinstance(item, dict):
                out.append(f"{at}: an array without items")
            elif item.get("type") == "object":
                out += loadable_problems(item, f"{at}[]")
            elif item.get("type") not in _SCALARS:
                out.append(f"{at}[]: unsupported array item type {item.get('type')!r}")
            elif item.get("type") == "string" and item.get("contentEncoding") is not None:
                out.append(f"{at}[]: unsupported contentEncoding for an array item")
        else:
            out.append(f"{at}: unsupported type {kind!r}")
    return out


def schema_named(name: str, layout: RowLayout, legs: Sequence[str] = ()) -> dict[str, Any]:
    """The schema a feed names (core/feeds.py), for a robot of this row layout and these legs."""
    if name == "exoctl.Cycle":
        return cycle_schema(layout)
    if name == "exoctl.Status":
        return status_schema(layout.joints, legs)
    fixed = {
        "foxglove.JointStates": JOINT_STATES_SCHEMA,
        "foxglove.Log": LOG_SCHEMA,
        "exoctl.Stride": STRIDE_SCHEMA,
        "exoctl.Params": params_schema(),
        "exoctl.Session": session_schema(),
        "exoctl.SimTruth": TRUTH_SCHEMA,
        "foxglove.FrameTransforms": FRAME_TRANSFORMS_SCHEMA,
        "std_msgs/String": ROBOT_DESCRIPTION_SCHEMA,
    }
    return fixed[name]


MAX_JOINTS = 16  # a sample naming more is no exoskeleton's (two legs are 4): not a schema of its own


def for_sample(key: str, payload: Any) -> tuple[str, dict[str, Any]]:
    """(schema name, schema) of a sample published under key (exo/<robot>/...), from its
    decoded payload where the schema depends on the robot (its joints, its legs). Any local
    peer may publish under exo/**: a payload whose joints are not a short list of names gets
    the one-leg schema (its messages then fail it), never an exception in the recorder."""
    from exoctl.record.records import row_layout

    feed = feed_of_key(key)
    if feed is None:
        return "json", obj({}, description="a sample exoctl has no schema for")
    body = payload if isinstance(payload, dict) else {}
    named = body.get("joints")
    joints = JOINTS
    if isinstance(named, list) and 0 < len(named) <= MAX_JOINTS and all(isinstance(j, str) for j in named):
        joints = tuple(named)
    if feed.schema == "exoctl.Status":
        legs = body.get("legs")
        return feed.schema, schema_named(
            feed.schema, row_layout(joints), [str(n) for n in legs] if isinstance(legs, dict) else []
        )
    if feed.schema == "exoctl.Cycle":
        return feed.schema, schema_named(feed.schema, row_layout(joints))
    # The other feeds' schemas do not depend on the robot (a joint-states sample's
    # "joints" are its readings, not a joint list).
    return feed.schema, schema_named(feed.schema, row_layout(JOINTS))
