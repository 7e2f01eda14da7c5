"""How ROS 2's Zenoh middleware (rmw_zenoh) lays a graph out on Zenoh, for a publisher of
ours to appear on it: the data key, the liveliness tokens of a node and its publishers, the
QoS in a token, and each sample's attachment. Pure: no session here.

From ros2/rmw_zenoh `rmw_zenoh_cpp/src/detail/liveliness_utils.cpp` (TopicInfo, Entity,
qos_to_keyexpr, mangle_name) and `attachment_helpers.cpp` (AttachmentData), the releases
whose attachment is unlabelled (Rolling 0.6+, Jazzy 0.2.4+, Kilted):

- data key `<domain>/<topic without its leading slash>/<type in DDS form>/<RIHS01 hash>`;
- token `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP>/<enclave>/<namespace>/<node>`
  then, for a publisher, `/<topic>/<type>/<hash>/<qos>`, each name with `/` mangled to `%`
  (an empty one is `%`);
- QoS: `reliability:durability:history,depth:deadline s,ns:lifespan s,ns:liveliness,s,ns`,
  each field empty where it is rmw_zenoh's default (`qos.cpp`: reliable, volatile, keep last
  42, infinite durations, automatic liveliness);
- attachment: the sequence number (int64), the source timestamp (int64 ns) and the
  publisher's 16-byte GID as zenoh-ext's serializer writes them: 8 + 8 + 1 (the length,
  16) + 16 = 33 bytes.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER = "NN", "MP"
GID_BYTES = 16
# rmw's enums (rmw/types.h) where a token names a value other than the default
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST = 1
DEFAULT_DEPTH = 42  # rmw_zenoh's, where a profile asks for depth 0


def dds_type(msgtype: str) -> str:
    """sensor_msgs/msg/JointState → sensor_msgs::msg::dds_::JointState_ (the form keys carry)."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    return name.replace("/", "%") or "%"


def data_key(domain_id: int, topic: str, msgtype: str, type_hash: str) -> str:
    return f"{domain_id}/{topic.strip('/')}/{dds_type(msgtype)}/{type_hash}"


@dataclass(frozen=True)
class Qos:
    reliable: bool = True
    transient_local: bool = False
    depth: int = 10  # rclcpp's default profile's

    def key(self) -> str:
        reliability = "" if self.reliable else str(BEST_EFFORT)
        durability = str(TRANSIENT_LOCAL) if self.transient_local else ""
        depth = "" if self.depth == DEFAULT_DEPTH else str(self.depth)
        return f"{reliability}:{durability}:,{depth}:,:,:,,"


@dataclass(frozen=True)
class Node:
    domain_id: int
    zid: str  # the Zenoh session's id, as Zenoh writes it
    namespace: str
    name: str
    node_id: int = 0
    enclave: str = ""

    def _head(self, entity_id: int, entity: str) -> str:
        return (
            f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{entity_id}/{entity}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{mangle(self.name)}"
        )

    def token(self) -> str:
        return self._head(self.node_id, NODE)

    def publisher_token(self, entity_id: int, topic: str, msgtype: str, type_hash: str, qos: Qos) -> str:
        return (
            f"{self._head(entity_id, PUBLISHER)}/{mangle(topic)}/{mangle(dds_type(msgtype))}/"
            f"{mangle(type_hash)}/{qos.key()}"
        )


def gid(token: str) -> bytes:
    """A publisher's 16-byte GID from its token (rmw_zenoh hashes the token with XXH3-128;
    subscribers use the GID to tell publishers apart, and never recompute it)."""
    return hashlib.blake2b(token.encode(), digest_size=GID_BYTES).digest()


def attachment(seq: int, source_timestamp_ns: int, source_gid: bytes) -> bytes:
    """The 33 bytes each sample carries (zenoh-ext's serializer: two int64 LE, then the GID
    as a sequence of 16 bytes with its length first)."""
    from zenoh.ext import Int64, z_serialize

    if len(source_gid) != GID_BYTES:
        raise ValueError(f"a GID is {GID_BYTES} bytes")
    return bytes(z_serialize((Int64(seq), Int64(source_timestamp_ns), source_gid)).to_bytes())
