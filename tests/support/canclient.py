"""A test instrument on the bus (enter motor mode, send torques, read replies), not a second controller."""

from __future__ import annotations

import time
from collections.abc import Iterator

from exoctl.wire.bus import CanLink, open_bus
from exoctl.wire.protocol import (
    AK80_9,
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    Command,
    Reply,
    decode_reply,
    encode_command,
    encode_torque,
)
from support.bus import BusUnderTest


class CanClient:
    """Speaks MIT mode to the emulated drivers over the real bus (a test instrument)."""

    def __init__(self, bus: BusUnderTest) -> None:
        self.link: CanLink = open_bus(bus.settings(), tag="testclient")

    def close(self) -> None:
        self.link.close()

    def send(self, motor_id: int, data: bytes) -> None:
        assert self.link.send(motor_id, data)

    def replies(self, timeout_s: float) -> Iterator[tuple[float, Reply]]:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            msg = self.link.recv(left)
            if msg is None:
                return
            if msg.arbitration_id == 0 and len(msg.data) in (6, 8):
                yield time.monotonic(), decode_reply(bytes(msg.data), AK80_9)

    def exchange(self, motor_id: int, data: bytes, timeout_s: float = 0.2) -> Reply | None:
        """Send one frame, return that motor's reply (None if none came)."""
        self.send(motor_id, data)
        for _, r in self.replies(timeout_s):
            if r.motor_id == motor_id:
                return r
        return None

    def enter(self, motor_id: int, tries: int = 50) -> Reply:
        for _ in range(tries):
            r = self.exchange(motor_id, ENTER_MOTOR_MODE, 0.1)
            if r is not None:
                return r
        raise AssertionError(f"motor {motor_id} never answered")

    def torque(self, motor_id: int, tau_nm: float, timeout_s: float = 0.2) -> Reply | None:
        return self.exchange(motor_id, encode_torque(tau_nm, AK80_9), timeout_s)

    def command(self, motor_id: int, cmd: Command) -> Reply | None:
        return self.exchange(motor_id, encode_command(cmd, AK80_9))

    def exit(self, motor_id: int) -> Reply | None:
        return self.exchange(motor_id, EXIT_MOTOR_MODE)
