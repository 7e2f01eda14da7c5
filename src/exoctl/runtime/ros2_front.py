"""The interface process's node on a ROS 2 graph ([ros2] enabled): it publishes the robot's
joint states, /tf, its URDF and its diagnostics on the daemon's Zenoh session as ROS 2's Zenoh
middleware lays a publisher out (`remote/rmw_zenoh.py`), with the liveliness tokens that list
the node and its topics. It reads nothing: no sample on any key moves, stops or changes the
robot (a ROS 2 graph only watches; commands stay with exoctl's confirmed ones).

Called from the interface's main thread only (the row pump, the status); never on the
loop's path. A failed put is counted, never raised: the record and exoctl's own feeds go on.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from exoctl.config.settings import ExoConfig
from exoctl.core.feeds import Ros2Topic, ros2_topics
from exoctl.record import ros2
from exoctl.record.urdf import LegDescription
from exoctl.remote import rmw_zenoh

log = logging.getLogger("exoctld")


@dataclass
class _Publisher:
    publisher: Any
    token: Any
    gid: bytes
    seq: int = 0


class Ros2Front:
    def __init__(
        self,
        session: Any,
        cfg: ExoConfig,
        joints: Sequence[str],
        index: dict[str, int],
        legs: Sequence[LegDescription],
        urdf: str,
    ) -> None:
        r = cfg.ros2
        self.node = rmw_zenoh.Node(r.domain_id, str(session.info.zid()), r.namespace, r.node_name)
        self._node_token = session.liveliness().declare_token(self.node.token())
        self.topics: dict[str, Ros2Topic] = ros2_topics()
        self.keys: dict[str, str] = {}
        self._pubs: dict[str, _Publisher] = {}
        for entity_id, (name, t) in enumerate(self.topics.items(), start=1):
            topic = t.resolved(r.namespace)
            type_hash = ros2.type_hash(t.msgtype)
            # the description is sent again every description_every_s: said as it is, volatile
            qos = rmw_zenoh.Qos(depth=1 if t.latched else 10)
            token = self.node.publisher_token(entity_id, topic, t.msgtype, type_hash, qos)
            key = rmw_zenoh.data_key(r.domain_id, topic, t.msgtype, type_hash)
            self.keys[name] = key
            self._pubs[name] = _Publisher(
                session.declare_publisher(key), session.liveliness().declare_token(token), rmw_zenoh.gid(token)
            )
        period_s = cfg.loop.period_us * 1e-6
        self.joint_states_every = max(1, round(1.0 / (r.joint_states_hz * period_s)))
        self.tf_every = max(1, round(1.0 / (r.tf_hz * period_s)))
        self.description_every_s = r.description_every_s
        self.live_ns = int(cfg.telemetry.live_within_ms * 1e6)
        self.joints = list(joints)
        self.legs = list(legs)
        self.urdf = urdf
        n = len(self.joints)
        self._seq_i, self._stamp_i = index["seq"], index["stamp_ns"]
        self._q = slice(index["q_rad"], index["q_rad"] + n)
        self._dq = slice(index["dq_radps"], index["dq_radps"] + n)
        self._tau = slice(index["tau_acted_nm"], index["tau_acted_nm"] + n)
        self._next_description = 0.0
        self.published = 0
        self.errors = 0

    def _put(self, name: str, msg: Any, stamp_ns: int) -> None:
        p = self._pubs[name]
        p.seq += 1
        try:
            p.publisher.put(ros2.serialize(msg), attachment=rmw_zenoh.attachment(p.seq, stamp_ns, p.gid))
            self.published += 1
        except Exception as exc:  # a network hiccup must not stop the record
            self.errors += 1
            if self.errors in (1, 10, 100) or self.errors % 1000 == 0:
                log.warning("ros2: publish failed (%d so far): %s", self.errors, exc)

    def on_row(self, v: tuple[Any, ...]) -> None:
        """A cycle row (the layout's tuple): a joint state and /tf at their rates, live ones only."""
        seq = v[self._seq_i]
        js, tf = seq % self.joint_states_every == 0, seq % self.tf_every == 0
        if not (js or tf):
            return
        stamp_ns = v[self._stamp_i]
        if self.live_ns and stamp_ns < time.time_ns() - self.live_ns:
            return  # history an interface catches up on: recorded, not shown as now
        q = v[self._q]
        if js:
            msg = ros2.joint_state_of(self.joints, stamp_ns, q, v[self._dq], v[self._tau])
            self._put("joint_states", msg, stamp_ns)
        if tf and self.legs:
            self._put("tf", ros2.tf_message(self.legs, [float(x) for x in q], stamp_ns), stamp_ns)

    def on_status(self, status: dict[str, Any], now_s: float) -> None:
        """Each status the interface publishes, as /diagnostics; the URDF again when due."""
        stamp_ns = int(status.get("stamp_ns") or time.time_ns())
        self._put("status", ros2.diagnostics(status), stamp_ns)
        if now_s >= self._next_description:
            self._next_description = now_s + self.description_every_s
            self._put("robot_description", ros2.robot_description(self.urdf), stamp_ns)

    def close(self) -> None:
        for p in self._pubs.values():
            for part in (p.token, p.publisher):
                try:
                    part.undeclare()
                except Exception:
                    pass
        try:
            self._node_token.undeclare()
        except Exception:
            pass
