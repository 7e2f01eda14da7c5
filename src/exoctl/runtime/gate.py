"""The interface process's gate for requests to the loop: who may ask how often, and what
waits for the loop's answer. Zenoh's threads come in; the loop is never waited for."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from exoctl.config.settings import InterfaceConfig
from exoctl.core.modes import Request, RequestKind
from exoctl.remote.zenoh_link import URGENT
from exoctl.runtime.ipc import pack

LOCAL_SHARE = 4  # all local clients together: this many times one client's rate and burst
Answered = Callable[[dict[str, Any]], None]


class TokenBucket:
    """A rate limit: `rate` takes a second, up to `burst` at once."""

    __slots__ = ("rate", "burst", "tokens", "t")

    def __init__(self, rate: float, burst: int) -> None:
        self.rate, self.burst, self.tokens, self.t = rate, burst, float(burst), time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


@dataclass
class Pending:
    """A request handed to the loop, and what to do with its answer."""

    deadline: float
    on_answer: Answered


class RequestGate:
    """Rate limits per client, and the requests waiting for the loop (bounded; E-stop and Stop
    never refused as busy), answered, timed out, or failed at the end."""

    def __init__(self, cfg: InterfaceConfig, inbox: Any, generation: int) -> None:
        self.cfg = cfg
        self.inbox = inbox  # the ring to the loop (the interface's writer of it)
        self.pending: dict[int, Pending] = {}
        self._lock = threading.Lock()  # Zenoh's threads and the setter add; the pump takes
        self._next_id = (generation << 24) + 1  # a restarted interface's ids never meet its predecessor's
        self._buckets: dict[str, TokenBucket] = {}
        # Every local client together: the tag that tells them apart is theirs to choose.
        self._local_bucket = TokenBucket(LOCAL_SHARE * cfg.client_rate_hz, LOCAL_SHARE * cfg.client_burst)

    def admit(self, client: str) -> bool:
        """A query from this client may be served now: its own token bucket has one, and,
        for a local client, so has the bucket all local clients share (a client that
        changes its tag gets a fresh bucket of its own, never a fresh share)."""
        b = self._buckets.get(client)
        if b is None:
            if len(self._buckets) > 1000:
                self._buckets.clear()
            b = self._buckets[client] = TokenBucket(self.cfg.client_rate_hz, self.cfg.client_burst)
        if not b.take():
            return False
        return not client.startswith("local:") or self._local_bucket.take()

    def forward(self, kind: str, payload: Any, by: str, on_answer: Answered) -> str | None:
        """Hand a request to the loop; on_answer gets its answer (on the pump thread). A
        reason is returned instead when it cannot be taken now (busy)."""
        with self._lock:
            if len(self.pending) >= self.cfg.max_pending and kind not in URGENT:
                return f"busy: {len(self.pending)} requests are waiting for the control loop"
            rid = self._next_id
            self._next_id += 1
            self.pending[rid] = Pending(time.monotonic() + self.cfg.answer_timeout_s, on_answer)
            if not self.inbox.put(pack(Request(RequestKind(kind), payload, by, rid))):
                del self.pending[rid]
                return "busy: the control loop's request queue is full"
        return None

    def take(self, request_id: int) -> Pending | None:
        """The request the loop answered (None: it timed out already, or was never ours)."""
        return self.pending.pop(request_id, None)

    def expire(self, now: float) -> None:
        """Answer the requests the loop did not answer in time."""
        if not self.pending:
            return
        late = [rid for rid, p in self.pending.items() if p.deadline < now]
        for rid in late:
            p = self.pending.pop(rid, None)
            if p is not None:
                p.on_answer({"ok": False, "error": "the control loop did not answer in time"})

    def fail_all(self, why: str) -> None:
        for p in list(self.pending.values()):
            p.on_answer({"ok": False, "error": why})
        self.pending.clear()
