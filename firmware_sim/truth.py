"""Ground truth of the emulated leg: what the daemon's estimate is scored against."""
from __future__ import annotations

from typing import Any

from exoctl.mcaplog import ChannelSpec, McapLogger

TRUTH_TOPIC = "/sim/truth"
_PAIR = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}
TRUTH_SCHEMA: dict[str, Any] = {
    "title": "exoctl.SimTruth",
    "description": "True state of the emulated leg and the patient's torque (joint space, hip then knee).",
    "type": "object",
    "properties": {
        "v": {"type": "integer", "description": "schema version"},
        "t_s": {"type": "number", "description": "session time, s since the host entered motor mode"},
        "q_rad": _PAIR, "dq_radps": _PAIR,
        "tau_ext_nm": {**_PAIR, "description": "the patient's torque on each joint"},
        "tau_motor_nm": {**_PAIR, "description": "what the drivers applied"},
        "stuck": {"type": "array", "items": {"type": "boolean"}},
    },
    "required": ["t_s", "q_rad", "dq_radps", "tau_ext_nm", "tau_motor_nm"],
}


def truth_record(t_s: float, x: tuple[float, float, float, float], tau_ext: tuple[float, float],
                 tau_motor: tuple[float, float], stuck: list[bool]) -> dict[str, Any]:
    return {"v": 1, "t_s": t_s, "q_rad": [x[0], x[1]], "dq_radps": [x[2], x[3]],
            "tau_ext_nm": [tau_ext[0], tau_ext[1]], "tau_motor_nm": [tau_motor[0], tau_motor[1]],
            "stuck": list(stuck)}


def open_truth_log(path: str, metadata: dict[str, str]) -> McapLogger:
    return McapLogger(".", "truth", {TRUTH_TOPIC: ChannelSpec(TRUTH_TOPIC, "exoctl.SimTruth", TRUTH_SCHEMA)},
                      chunk_kib=128, flush_s=0.5, queue_len=200_000, metadata=metadata, path=path)
