"""Whose telemetry this is: the daemon's own session's, once each.

Telemetry and joint states go out at the loop's rate, unsigned (an Ed25519 signature
costs more than the sample). Each carries an attachment of its source, the daemon's
Zenoh session id, and its cycle number: `SOURCE_TAG` = (zid, seq). The daemon's signed
status announces the zid (`status["source"]`), so a client takes a sample only from the
session the daemon vouched for, and each cycle once; the status also says the latest cycle
published before it (`status["source_seq"]`), so a replay of an older one is refused even as
the first sample a client sees. This contains a peer's rows (another
session, a replay, a copy beside the daemon's); it is not a signature: a peer that copies
the zid into its own attachment still gets new cycle numbers through (docs/security.md).
"""

from __future__ import annotations

import collections
import struct

SOURCE_TAG = struct.Struct("<16sQ")  # the publishing session's zid (16 bytes), the cycle's seq
WINDOW = 8192  # cycle numbers remembered per feed: a duplicate within them is dropped, one before them too


def zid_bytes(zid_hex: str) -> bytes:
    """A Zenoh id as printed (hex, least significant byte first, up to 32 digits) as 16 bytes."""
    return bytes.fromhex(zid_hex.rjust(32, "0"))[:16]


def source_tag(zid: bytes, seq: int) -> bytes:
    return SOURCE_TAG.pack(zid, seq)


class Provenance:
    """The daemon's session as its signed status said, and the cycles already taken per feed.

    `take` runs on Zenoh's threads, one callback at a time per subscriber; the counters are
    for the caller's summary."""

    def __init__(self) -> None:
        self.source: bytes | None = None  # None: no signed status seen yet
        self.foreign = 0  # samples of another session (or none said), dropped
        self.duplicates = 0  # cycles already taken, or older than any taken (a replay), dropped
        self._seen: dict[str, _Taken] = {}
        self._floor = 0  # the cycle after the latest the signed status vouched for: a feed's first is not older

    def learn(self, status: object) -> None:
        """From a status the daemon signed: its session (a new launch starts the cycles anew)
        and the latest cycle it had published, below which no feed's first sample may be."""
        if not isinstance(status, dict):
            return
        zid = status.get("source")
        if not isinstance(zid, str):
            return
        try:
            source = zid_bytes(zid)
        except ValueError:
            return
        if source != self.source:
            self.source = source
            self._seen.clear()
            self._floor = 0
        seq = status.get("source_seq")
        if isinstance(seq, int) and not isinstance(seq, bool):
            self._floor = max(self._floor, seq + 1)

    def take(self, key: str, attachment: bytes | None, vouched: bool = True) -> bool:
        """True: a cycle of the daemon's session not taken before on `key`. With `vouched`
        False (a remote link, whose ACL admits only the robot's certificate there) the source
        is not checked, only duplicates."""
        if attachment is None or len(attachment) != SOURCE_TAG.size:
            self.foreign += 1
            return False
        zid, seq = SOURCE_TAG.unpack(attachment)
        if vouched and zid != self.source:
            self.foreign += 1
            return False
        taken = self._seen.get(key)
        if taken is None:
            if seq < self._floor:  # older than the status said was out: a replay, even as the first seen
                self.duplicates += 1
                return False
            taken = self._seen[key] = _Taken(seq)
        if seq < taken.floor or seq in taken.seqs:
            self.duplicates += 1
            return False
        taken.seqs.add(seq)
        taken.order.append(seq)
        if len(taken.order) > WINDOW:
            oldest = taken.order.popleft()
            taken.seqs.discard(oldest)
            taken.floor = max(taken.floor, oldest + 1)
        return True


class _Taken:
    """A feed's cycles taken: the daemon publishes them in order, so one below the first taken
    (or below the window) is a replay; one in the window, a copy."""

    def __init__(self, first: int) -> None:
        self.floor = first
        self.seqs: set[int] = set()
        self.order: collections.deque[int] = collections.deque()
