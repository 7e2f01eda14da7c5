"""What the daemon publishes and logs: one schema for Zenoh telemetry and MCAP alike.

The loop hands over a flat tuple (`CycleRow`, cheap to build at 1 kHz); the telemetry
thread turns it into the versioned JSON payload below. Schema version: `v`.
"""
from __future__ import annotations

from typing import Any

SCHEMA_VERSION = 1
MODES = ("idle", "passive", "active", "stopping", "fault", "estop")
MODE_CODE = {m: i for i, m in enumerate(MODES)}

# CycleRow layout (indices), filled by the daemon's loop.
ROW_FIELDS = ("seq", "t_s", "stamp_ns", "mode",
              "q_d0", "q_d1", "dq_d0", "dq_d1", "q_r0", "q_r1", "dq_r0", "dq_r1",
              "q0", "q1", "dq0", "dq1", "tau_cmd0", "tau_cmd1", "tau_sent0", "tau_sent1",
              "tau_hat0", "tau_hat1", "k_hat0", "k_hat1", "s2_0", "s2_1", "age0_ms", "age1_ms",
              "lateness_us", "work_us", "tau_acted0", "tau_acted1", "stale", "t_ctrl_s")
CycleRow = tuple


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


def cycle_to_dict(r: CycleRow) -> dict[str, Any]:
    """The telemetry / MCAP payload of one cycle (exoctl.Cycle, version 1)."""
    return {"v": SCHEMA_VERSION, "seq": r[0], "t_s": r[1], "stamp_ns": r[2], "mode": MODES[r[3]],
            "q_d_rad": [r[4], r[5]], "dq_d_radps": [r[6], r[7]], "q_r_rad": [r[8], r[9]], "dq_r_radps": [r[10], r[11]],
            "q_rad": [r[12], r[13]], "dq_radps": [r[14], r[15]], "tau_cmd_nm": [r[16], r[17]],
            "tau_sent_nm": [r[18], r[19]], "tau_ext_hat_nm": [r[20], r[21]], "k_hat_nm": [r[22], r[23]],
            "s2": [r[24], r[25]], "feedback_age_ms": [r[26], r[27]],
            "timing": {"lateness_us": r[28], "work_us": r[29]},
            "tau_acted_nm": [r[30], r[31]], "stale": r[32], "t_ctrl_s": r[33]}


def joint_states(r: CycleRow) -> dict[str, Any]:
    """foxglove.JointStates of the measured joints (effort: the torque sent)."""
    sec, nsec = divmod(r[2], 1_000_000_000)
    return {"timestamp": {"sec": sec, "nsec": nsec},
            "joints": [{"name": "hip", "position": r[12], "velocity": r[14], "effort": r[18]},
                       {"name": "knee", "position": r[13], "velocity": r[15], "effort": r[19]}]}


LOG_LEVEL = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def log_record(stamp_ns: int, level: str, message: str, name: str = "exoctld") -> dict[str, Any]:
    """foxglove.Log (events, mode transitions, faults, parameter changes)."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {"timestamp": {"sec": sec, "nsec": nsec}, "level": LOG_LEVEL[level], "message": message,
            "name": name, "file": "", "line": 0}


_PAIR = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2,
         "description": "[hip, knee]"}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
         "required": ["sec", "nsec"]}

CYCLE_SCHEMA: dict[str, Any] = {
    "title": "exoctl.Cycle",
    "description": "One control cycle of exoctld (angles rad, velocities rad/s, torques N·m, joint space).",
    "type": "object",
    "properties": {
        "v": {"type": "integer", "const": SCHEMA_VERSION},
        "seq": {"type": "integer", "description": "cycle number; consecutive in an undecimated stream"},
        "t_s": {"type": "number", "description": "loop time since the daemon's loop started"},
        "stamp_ns": {"type": "integer", "description": "wall clock (CLOCK_REALTIME) at the cycle"},
        "mode": {"type": "string", "enum": list(MODES)},
        "q_d_rad": _PAIR, "dq_d_radps": _PAIR, "q_r_rad": _PAIR, "dq_r_radps": _PAIR,
        "q_rad": _PAIR, "dq_radps": _PAIR,
        "tau_cmd_nm": {**_PAIR, "description": "controller demand before safety"},
        "tau_sent_nm": {**_PAIR, "description": "what was sent, as the drivers decode it"},
        "tau_ext_hat_nm": {**_PAIR, "description": "observer's interaction-torque estimate"},
        "k_hat_nm": _PAIR, "s2": _PAIR, "feedback_age_ms": _PAIR,
        "tau_acted_nm": {**_PAIR, "description": "the torque the observer was told acted since the last reply"},
        "stale": {"type": "boolean", "description": "no fresh reply: models waited, last command held"},
        "t_ctrl_s": {"type": "number", "description": "control time (the gait's clock; stops on stale feedback)"},
        "timing": {"type": "object", "properties": {"lateness_us": {"type": "number"},
                                                    "work_us": {"type": "number"}}},
    },
    "required": ["v", "seq", "t_s", "stamp_ns", "mode", "q_d_rad", "q_r_rad", "q_rad", "dq_radps",
                 "tau_sent_nm", "tau_ext_hat_nm"],
}

JOINT_STATES_SCHEMA: dict[str, Any] = {
    "title": "foxglove.JointStates",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "joints": {"type": "array", "items": {"type": "object", "properties": {
            "name": {"type": "string"}, "position": {"type": "number"}, "velocity": {"type": "number"},
            "acceleration": {"type": "number"}, "effort": {"type": "number"}}, "required": ["name"]}},
    },
    "required": ["timestamp", "joints"],
}

LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
        "line": {"type": "integer"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

STATUS_SCHEMA: dict[str, Any] = {
    "title": "exoctl.Status",
    "description": "exoctld status, a few times a second: mode, faults, loop statistics, motors, parameters.",
    "type": "object",
    "properties": {
        "v": {"type": "integer"}, "stamp_ns": {"type": "integer"}, "robot": {"type": "string"},
        "mode": {"type": "string", "enum": list(MODES)}, "walking": {"type": "boolean"},
        "fault": {"type": ["object", "null"]}, "faults": {"type": "array"},
        "loop": {"type": "object"}, "motors": {"type": "object"}, "params": {"type": "object"},
        "bus": {"type": "string"}, "telemetry": {"type": "object"}, "uptime_s": {"type": "number"},
    },
    "required": ["v", "stamp_ns", "mode", "loop", "motors"],
}

PARAMS_SCHEMA: dict[str, Any] = {
    "title": "exoctl.Params",
    "description": "The live parameters after an accepted change, with who changed what.",
    "type": "object",
    "properties": {"v": {"type": "integer"}, "stamp_ns": {"type": "integer"}, "by": {"type": "string"},
                   "changed": {"type": "object"}, "params": {"type": "object"}},
    "required": ["v", "stamp_ns", "params"],
}

TOPIC_CYCLE = "/exo/cycle"
TOPIC_JOINTS = "/exo/joint_states"
TOPIC_EVENTS = "/exo/events"
TOPIC_STATUS = "/exo/status"
TOPIC_PARAMS = "/exo/params"
