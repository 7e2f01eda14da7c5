"""The daemon's outbound record: cycle rows → JSON → MCAP (every cycle) and Zenoh.

The loop calls `cycle()` / `event()` / `status()`: each puts a record on a bounded
queue and returns at once (a full queue drops and counts). A background thread
encodes each record once and hands the bytes to the MCAP writer and to the
publisher (Zenoh, decimated by config), so neither the disk nor the network can
make the loop wait.
"""
from __future__ import annotations

import json
import logging
import queue
import threading
import time
from typing import Any, Callable

from .mcaplog import ChannelSpec, McapLogger
from .records import (CYCLE_SCHEMA, JOINT_STATES_SCHEMA, LOG_SCHEMA, PARAMS_SCHEMA, STATUS_SCHEMA, TOPIC_CYCLE,
                      TOPIC_EVENTS, TOPIC_JOINTS, TOPIC_PARAMS, TOPIC_STATUS, CycleRow, cycle_to_dict,
                      joint_states, log_record)

log = logging.getLogger("exoctl.telemetry")

CHANNELS = {
    TOPIC_CYCLE: ChannelSpec(TOPIC_CYCLE, "exoctl.Cycle", CYCLE_SCHEMA),
    TOPIC_JOINTS: ChannelSpec(TOPIC_JOINTS, "foxglove.JointStates", JOINT_STATES_SCHEMA),
    TOPIC_EVENTS: ChannelSpec(TOPIC_EVENTS, "foxglove.Log", LOG_SCHEMA),
    TOPIC_STATUS: ChannelSpec(TOPIC_STATUS, "exoctl.Status", STATUS_SCHEMA),
    TOPIC_PARAMS: ChannelSpec(TOPIC_PARAMS, "exoctl.Params", PARAMS_SCHEMA),
}

# A publisher takes (kind, payload bytes): kind is "telemetry", "status", "event" or "params".
Publisher = Callable[[str, bytes], None]


class Telemetry:
    def __init__(self, mcap: McapLogger | None, publisher: Publisher | None = None, decimation: int = 1,
                 queue_len: int = 20000) -> None:
        self.mcap = mcap
        self.publisher = publisher
        self.decimation = max(1, decimation)
        self._q: queue.Queue[tuple[str, int, Any] | None] = queue.Queue(maxsize=queue_len)
        self.dropped = 0
        self.published = 0
        self.publish_errors = 0
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    # -- producers (the loop) ------------------------------------------------------------------
    def _put(self, kind: str, stamp_ns: int, obj: Any) -> None:
        try:
            self._q.put_nowait((kind, stamp_ns, obj))
        except queue.Full:
            self.dropped += 1

    def cycle(self, row: CycleRow) -> None:
        self._put("cycle", row[2], row)

    def event(self, level: str, message: str) -> None:
        self._put("event", time.time_ns(), (level, message))

    def status(self, status: dict[str, Any] | Callable[[], dict[str, Any]]) -> None:
        """A status record, or a function that builds one (called on the telemetry thread)."""
        self._put("status", time.time_ns(), status)

    def params(self, record: dict[str, Any]) -> None:
        self._put("params", record.get("stamp_ns", time.time_ns()), record)

    # -- the thread ------------------------------------------------------------------------------
    def _publish(self, kind: str, payload: bytes) -> None:
        if self.publisher is None:
            return
        try:
            self.publisher(kind, payload)
            self.published += 1
        except Exception as exc:  # a network hiccup must not stop the record
            self.publish_errors += 1
            if self.publish_errors in (1, 10, 100) or self.publish_errors % 1000 == 0:
                log.warning("publish failed (%d so far): %s", self.publish_errors, exc)

    def _run(self) -> None:
        encode = json.JSONEncoder(separators=(",", ":"), allow_nan=True).encode
        mcap = self.mcap
        publishing = self.publisher is not None
        while True:
            item = self._q.get()
            if item is None:
                return
            kind, stamp_ns, obj = item
            try:
                if kind == "cycle":
                    if mcap is None and not (publishing and obj[0] % self.decimation == 0):
                        continue
                    payload = encode(cycle_to_dict(obj)).encode()
                    if mcap is not None:
                        mcap.log(TOPIC_CYCLE, payload, stamp_ns)
                        mcap.log(TOPIC_JOINTS, encode(joint_states(obj)).encode(), stamp_ns)
                    if obj[0] % self.decimation == 0:
                        self._publish("telemetry", payload)
                elif kind == "event":
                    level, message = obj
                    payload = encode(log_record(stamp_ns, level, message)).encode()
                    if mcap is not None:
                        mcap.log(TOPIC_EVENTS, payload, stamp_ns)
                    self._publish("event", payload)
                elif kind == "status":
                    if callable(obj):
                        obj = obj()
                    payload = encode(obj).encode()
                    if mcap is not None:
                        mcap.log(TOPIC_STATUS, payload, stamp_ns)
                    self._publish("status", payload)
                elif kind == "params":
                    payload = encode(obj).encode()
                    if mcap is not None:
                        mcap.log(TOPIC_PARAMS, payload, stamp_ns)
                    self._publish("params", payload)
            except Exception as exc:
                self.dropped += 1
                log.warning("telemetry record dropped: %s", exc)

    def close(self, timeout_s: float = 10.0) -> None:
        """Send what is queued, then close the MCAP file (complete, with its summary)."""
        if self._thread.is_alive():
            self._q.put(None)
            self._thread.join(timeout_s)
        if self.mcap is not None:
            self.mcap.close(timeout_s)

    def stats(self) -> dict[str, Any]:
        return {"dropped": self.dropped + (self.mcap.dropped if self.mcap else 0), "queued": self._q.qsize(),
                "published": self.published, "publish_errors": self.publish_errors,
                "mcap": self.mcap.stats() if self.mcap else None}
