"""One bus, several legs: each leg's MotorClient reads only its own motors' replies.

A reply names its motor in its first byte; a view that finds none of its own waiting
takes what the bus holds and leaves the other legs' replies in their queues (bounded:
a leg that never reads loses its oldest). Nothing here waits longer than its caller asked.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Iterable
from typing import Any

QUEUE_FRAMES = 4096


class SharedBus:
    """The one link of a bus that several legs' motors share, and a view of it per leg."""

    def __init__(self, link: Any, ids_per_view: Iterable[Iterable[int]]) -> None:
        self.link = link
        self.views = [LinkView(self, set(ids)) for ids in ids_per_view]
        self._owner = {i: v for v in self.views for i in v.ids}

    def pull(self) -> None:
        """Every frame waiting on the bus into its leg's queue (never waits)."""
        while True:
            msg = self.link.recv(0.0)
            if msg is None:
                return
            self.route(msg)

    def route(self, msg: Any) -> None:
        """A frame into the queue of the leg whose motor sent it (a stranger's: the first leg
        counts it)."""
        data = msg.data
        (self._owner.get(data[0], self.views[0]) if len(data) else self.views[0]).queue.append(msg)

    def __getattr__(self, name: str) -> Any:  # counters and description: the link's
        return getattr(self.link, name)


class LinkView:
    """One leg's end of a shared bus, with the CanLink methods MotorClient uses."""

    def __init__(self, shared: SharedBus, ids: set[int]) -> None:
        self.shared = shared
        self.ids = ids
        self.queue: collections.deque[Any] = collections.deque(maxlen=QUEUE_FRAMES)

    def send(self, arbitration_id: int, data: bytes) -> bool:
        return bool(self.shared.link.send(arbitration_id, data))

    def recv(self, timeout_s: float | None) -> Any:
        """Its next frame, or None after timeout_s (0: poll)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if self.queue:
                return self.queue.popleft()
            self.shared.pull()
            if self.queue:
                return self.queue.popleft()
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            msg = self.shared.link.recv(min(left, 0.001) if left is not None else 0.001)
            if msg is not None:
                self.shared.route(msg)

    @property
    def controller(self) -> Any:  # the one controller the views share (its events: the link's, said by the loop)
        return self.shared.link.controller

    def fileno(self) -> int:
        return int(self.shared.link.fileno())

    def describe(self) -> str:
        return str(self.shared.link.describe())

    def close(self) -> None:
        pass  # the shared link closes once, with the bus
