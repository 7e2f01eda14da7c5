"""What the daemon publishes and logs: one schema for Zenoh telemetry and MCAP alike.

The loop packs one fixed-size row per cycle into shared memory (`RowLayout.pack_row`);
the interface process turns it into the versioned JSON payload below
(`RowLayout.cycle_json`), for Zenoh and MCAP alike. Schema version: `v`.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from exoctl.core.modes import Mode as _Mode
from exoctl.core.vocabulary import JOINTS
from exoctl.record.strict_json import dumps

SCHEMA_VERSION = 4  # 4: gait_cycles (3: the row names its joints; 2: hip, knee, one leg)
MODES = tuple(m.value for m in _Mode)
MODE_CODE = {m: i for i, m in enumerate(MODES)}
STOP_PHASES = ("", "blend", "hold", "release")
PHASES = ("receive", "decode", "models", "safety", "encode", "send", "handoff")


@dataclass(frozen=True)
class Field:
    name: str
    code: str  # struct code: d float64, f float32, q int64, h int16, B uint8, ? bool
    count: int = 1  # JOINT: one per joint, in the layout's joint order
    doc: str = ""


JOINT = -1  # a Field's count: one value per joint

# The cycle row: what the loop hands over every cycle, in this order. Everything else
# (the struct layout, the packer the loop calls with named arguments, the JSON
# payload and its schema) is derived from this one table and the robot's joints.
FIELDS: tuple[Field, ...] = (
    Field("seq", "q", 1, "cycle number; consecutive in an undecimated stream"),
    Field("t_s", "d", 1, "loop time since the daemon's loop started"),
    Field("stamp_ns", "q", 1, "wall clock (CLOCK_REALTIME) at the cycle"),
    Field("mode", "B", 1, "index into MODES"),
    Field("stop_phase", "B", 1, "index into STOP_PHASES"),
    Field("q_d_rad", "d", JOINT, "the gait"),
    Field("dq_d_radps", "d", JOINT),
    Field("q_r_rad", "d", JOINT, "the reference reshaped by the admittance"),
    Field("dq_r_radps", "d", JOINT),
    Field("q_rad", "d", JOINT, "measured"),
    Field("dq_radps", "d", JOINT),
    Field("tau_cmd_nm", "d", JOINT, "controller demand before safety"),
    Field("tau_sent_nm", "d", JOINT, "t_ff sent, as the drivers decode it"),
    Field("kd_sent_nms", "d", JOINT, "the drivers' damping gain sent (MIT kd)"),
    Field("tau_acted_nm", "d", JOINT, "the torque the observer was told acted since the last reply"),
    Field("tau_ext_hat_nm", "d", JOINT, "observer's interaction-torque estimate"),
    Field(
        "estimate_valid",
        "?",
        1,
        "the estimate means something (torque on and acting, fresh feedback, "
        "observer settled, positions inside the encoder's range)",
    ),
    Field("k_hat_nm", "d", JOINT),
    Field("s2", "d", JOINT),
    Field("feedback_age_ms", "d", JOINT, "since the latest reply"),
    Field("silence_ms", "d", JOINT, "since the first command the driver has left unanswered (0: it answered)"),
    Field("stale", "?", 1, "no fresh reply: models waited, last command held"),
    Field("t_ctrl_s", "d", 1, "control time (the gait's clock; stops on stale feedback)"),
    Field("gait_cycles", "d", JOINT, "the joint's leg's gait cycles since its start (null: not walking)"),
    Field("acting", "?", JOINT, "the joint's torque acts as commanded (else no adaptation)"),
    Field("motor_mode", "B", JOINT, "1: the driver is taken to be in motor mode"),
    Field("temperature_c", "h", JOINT, "-1: not reported"),
    Field("driver_error", "B", JOINT),
    Field("lateness_us", "f", 1),
    Field("work_us", "f", 1),
    Field(
        "phase_us", "f", len(PHASES), "receive, decode, models, safety, encode, send, and the previous cycle's hand-off"
    ),
)
PER_JOINT = frozenset(f.name for f in FIELDS if f.count == JOINT)
_JSON_BOOL = ("false", "true")
TIMING = ("lateness_us", "work_us", "phase_us")  # the row's fields the payload nests under "timing"


def foxglove_time(stamp_ns: int) -> dict[str, int]:
    """A wall-clock stamp as Foxglove's time, {sec, nsec}: exact in JavaScript, which
    stamp_ns (~1.8·10¹⁸, beyond 2⁵³) is not."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


class RowLayout:
    """The cycle row of a robot with these joints: its struct, packer, payload and schema.

    The payload (exoctl.Cycle) names its joints; every per-joint field is a list in that
    order. Rows of schema version 2 (one leg, before there were legs) have no "joints":
    they are hip, knee (`row_joints`)."""

    def __init__(self, joints: tuple[str, ...]) -> None:
        self.joints = tuple(joints)
        n = len(self.joints)
        self.fields = tuple(Field(f.name, f.code, n if f.count == JOINT else f.count, f.doc) for f in FIELDS)
        self.struct = struct.Struct("<" + "".join(f"{f.count}{f.code}" for f in self.fields))
        self.size = self.struct.size
        self.slices: list[tuple[Field, int]] = []
        i = 0
        for f in self.fields:
            self.slices.append((f, i))
            i += f.count
        self.index = {f.name: i for f, i in self.slices}
        self.pack_row = self._make_packer()
        self.cycle_json, self.joint_states_json = self._make_json_encoders()

    def _make_packer(self) -> Callable[..., None]:
        names = ", ".join(f.name for f in self.fields)
        flat = ", ".join(
            f.name if f.count == 1 and f.name not in PER_JOINT else ", ".join(f"{f.name}[{i}]" for i in range(f.count))
            for f in self.fields
        )
        src = f"def pack_row(buf, offset, *, {names}):\n    _pack(buf, offset, {flat})\n"
        scope: dict[str, Any] = {"_pack": self.struct.pack_into}
        exec(src, scope)  # one function with a named argument per field, flattening the per-joint values
        packer: Callable[..., None] = scope["pack_row"]
        packer.__doc__ = "Pack one cycle row into buf at offset; every field by name."
        return packer

    def unpack(self, raw: bytes) -> tuple[Any, ...]:
        return self.struct.unpack(raw)

    def to_dict(self, v: tuple[Any, ...]) -> dict[str, Any]:
        """The telemetry / MCAP payload of one unpacked row (exoctl.Cycle)."""
        out: dict[str, Any] = {"v": SCHEMA_VERSION, "joints": list(self.joints)}
        for f, i in self.slices:
            out[f.name] = list(v[i : i + f.count]) if f.count > 1 or f.name in PER_JOINT else v[i]
        out["stamp"] = foxglove_time(out["stamp_ns"])
        out["mode"] = MODES[out["mode"]]
        out["stop_phase"] = STOP_PHASES[out["stop_phase"]] or None
        out["temperature_c"] = [t if t >= 0 else None for t in out["temperature_c"]]
        out["motor_mode"] = [bool(x) for x in out["motor_mode"]]
        out["timing"] = {
            "lateness_us": out.pop("lateness_us"),
            "work_us": out.pop("work_us"),
            "phase_us": dict(zip(PHASES, out.pop("phase_us"))),
        }
        return out

    # The same payloads from the unpacked row without building a dict: the interface encodes
    # a thousand rows a second, and the dict plus json.dumps cost it ~75 µs a row (~20 µs this
    # way). The same JSON as strict_json.dumps(to_dict(...)) (tests/test_units.py); a row
    # holding a non-finite number takes that slower path, which writes it as null.
    def _make_json_encoders(self) -> tuple[Callable[[tuple[Any, ...]], bytes], Callable[[tuple[Any, ...]], bytes]]:
        import json

        def value(f: Field, i: int) -> tuple[str, str]:  # (format, argument expression)
            if f.name == "mode":
                return "%s", f"_MODE[v[{i}]]"
            if f.name == "stop_phase":
                return "%s", f"_PHASE[v[{i}]]"
            if f.name == "temperature_c":
                return "%s", f"(str(v[{i}]) if v[{i}] >= 0 else 'null')"
            if f.code in "df":
                return "%r", f"v[{i}]"
            if f.code == "?" or f.name == "motor_mode":
                return "%s", f"_BOOL[v[{i}] != 0]"
            return "%d", f"v[{i}]"

        def member(f: Field, i: int, keys: tuple[str, ...] | None = None) -> tuple[str, list[str]]:
            fmts, args = zip(*(value(f, i + k) for k in range(f.count)))
            if keys is not None:
                body = ",".join(f"{json.dumps(k)}:{fmt}" for k, fmt in zip(keys, fmts))
                return f'"{f.name}":{{{body}}}', list(args)
            as_list = f.count > 1 or f.name in PER_JOINT
            return f'"{f.name}":' + ("[" + ",".join(fmts) + "]" if as_list else fmts[0]), list(args)

        joints = json.dumps(list(self.joints), separators=(",", ":")).replace("%", "%%")
        parts, args = [f'{{"v":{SCHEMA_VERSION},"joints":{joints}'], []
        timing_parts: list[str] = []
        timing_args: list[str] = []
        for f, i in self.slices:
            text, a = member(f, i, PHASES if f.name == "phase_us" else None)
            if f.name in TIMING:
                timing_parts.append(text)
                timing_args += a
            else:
                parts.append(text)
                args += a
        st = self.index["stamp_ns"]
        parts.append('"stamp":{"sec":%d,"nsec":%d}')  # stamp_ns exact for a JavaScript reader
        args += [f"v[{st}] // 1_000_000_000", f"v[{st}] % 1_000_000_000"]
        template = ",".join(parts) + ',"timing":{' + ",".join(timing_parts) + "}}"
        names = "".join(self.joints).lower()
        for word in ("nan", "inf"):  # the check below looks for them in the text
            assert word not in (template + "".join(MODES) + "".join(STOP_PHASES)).lower(), word
            assert word not in names, f"a joint name may not hold {word!r}"
        ix = self.index
        q, dq, tau = ix["q_rad"], ix["dq_radps"], ix["tau_sent_nm"]
        entries = ",".join(
            '{"name":' + json.dumps(j).replace("%", "%%") + ',"position":%r,"velocity":%r,"effort":%r}'
            for j in self.joints
        )
        js = '{"timestamp":{"sec":%d,"nsec":%d},"joints":[' + entries + "]}"
        js_args = ", ".join(f"v[{q + k}], v[{dq + k}], v[{tau + k}]" for k in range(len(self.joints)))
        src = (
            "def cycle_json(v):\n"
            f"    s = _T % ({', '.join(args + timing_args)},)\n"
            "    if 'nan' in s or 'inf' in s:\n"
            "        return _slow(v)\n"
            "    return s.encode()\n"
            "def joint_states_json(v):\n"
            f"    sec, nsec = divmod(v[{st}], 1_000_000_000)\n"
            f"    s = _J % (sec, nsec, {js_args})\n"
            "    if 'nan' in s or 'inf' in s:\n"
            "        return _slow_js(v)\n"
            "    return s.encode()\n"
        )
        scope: dict[str, Any] = {
            "_T": template,
            "_J": js,
            "_MODE": tuple(json.dumps(m) for m in MODES),
            "_PHASE": tuple(json.dumps(p or None) for p in STOP_PHASES),
            "_BOOL": _JSON_BOOL,
            "_slow": lambda v: dumps(self.to_dict(v)),  # strict: a non-finite number as null
            "_slow_js": lambda v: dumps(joint_states(self.to_dict(v))),
        }
        exec(src, scope)  # one %-template per payload, its arguments picked from the tuple by index
        return scope["cycle_json"], scope["joint_states_json"]


ONE_LEG = RowLayout(JOINTS)  # the one-leg robot's row: joints hip, knee
_LAYOUTS: dict[tuple[str, ...], RowLayout] = {JOINTS: ONE_LEG}


def row_layout(joints: tuple[str, ...]) -> RowLayout:
    """The row of a robot with these joints (made once per joint list)."""
    key = tuple(joints)
    if key not in _LAYOUTS:
        _LAYOUTS[key] = RowLayout(key)
    return _LAYOUTS[key]


def row_joints(row: dict[str, Any]) -> list[str]:
    """A cycle payload's joints (a version-2 row has none: hip, knee)."""
    return list(row.get("joints") or JOINTS)


class SequenceGaps:
    """Breaks in a stream of cycle numbers that steps by its decimation: the smallest
    step seen is the stream's own, any other step is a gap."""

    def __init__(self) -> None:
        self.steps: dict[int, int] = {}
        self.last: int | None = None

    def add(self, seq: int) -> None:
        if self.last is not None:
            step = seq - self.last
            self.steps[step] = self.steps.get(step, 0) + 1
        self.last = seq

    @property
    def gaps(self) -> int:
        usual = min((s for s in self.steps if s > 0), default=None)
        return sum(n for s, n in self.steps.items() if s != usual)


def joint_states(row: dict[str, Any]) -> dict[str, Any]:
    """foxglove.JointStates of the measured joints (effort: the torque sent)."""
    q, dq, tau = row["q_rad"], row["dq_radps"], row["tau_sent_nm"]
    return {
        "timestamp": foxglove_time(row["stamp_ns"]),
        "joints": [
            {"name": name, "position": q[j], "velocity": dq[j], "effort": tau[j]}
            for j, name in enumerate(row_joints(row))
        ],
    }


LOG_LEVEL = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def log_record(stamp_ns: int, level: str, message: str, name: str = "exoctld") -> dict[str, Any]:
    """foxglove.Log (events, mode transitions, faults, parameter changes)."""
    return {
        "timestamp": foxglove_time(stamp_ns),
        "level": LOG_LEVEL[level],
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    }


# -- exo-motorsim's ground truth (its --truth file, exo/<robot>/sim/truth) ------------------------
def truth_record(
    t_s: float,
    x: tuple[float, float, float, float],
    tau_ext: tuple[float, float],
    tau_motor: tuple[float, float],
    stuck: list[bool],
) -> dict[str, Any]:
    return {
        "v": 1,
        "t_s": t_s,
        "q_rad": [x[0], x[1]],
        "dq_radps": [x[2], x[3]],
        "tau_ext_nm": [tau_ext[0], tau_ext[1]],
        "tau_motor_nm": [tau_motor[0], tau_motor[1]],
        "stuck": list(stuck),
    }
