"""A wire with delay: what is sent arrives a delay later, in the order it was sent.

One CAN bus (and one socket at the host) delivers frames in order, so a frame sent
later never arrives earlier even when its own delay is shorter (jitter, a host pause
on the way back). The offline simulation's bus and the in-process rig's both use it."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class DelayLine(Generic[T]):
    """Items in flight, each with the instant it arrives (any unit, the caller's clock)."""

    def __init__(self) -> None:
        self._in_flight: deque[tuple[float, T]] = deque()
        self._last_arrival = -float("inf")

    def send(self, item: T, arrives_at: float) -> float:
        """Send item, due at arrives_at or, if later, when the item sent before it arrives."""
        at = max(arrives_at, self._last_arrival)
        self._last_arrival = at
        self._in_flight.append((at, item))
        return at

    def arrived(self, by: float, inclusive: bool = True) -> Iterator[tuple[float, T]]:
        """(arrival, item) of each item due by `by` (strictly before it: inclusive False), in order, taken off."""
        q = self._in_flight
        while q and (q[0][0] <= by if inclusive else q[0][0] < by):
            yield q.popleft()

    def take(self, by: float) -> T | None:
        """The first item due by `by`, taken off; None if none is."""
        q = self._in_flight
        return q.popleft()[1] if q and q[0][0] <= by else None

    def __len__(self) -> int:
        return len(self._in_flight)
