"""systemd's notify protocol (sd_notify(3)): READY=1, WATCHDOG=1, STATUS=, STOPPING=1.

A datagram to $NOTIFY_SOCKET (a path, or '@' for the abstract namespace); without
that variable (not under systemd) every call is a no-op.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """systemd's notify socket ($NOTIFY_SOCKET): READY, WATCHDOG, STATUS, STOPPING; silent without one."""

    def __init__(self, address: str | None = None) -> None:
        self.address = address if address is not None else os.environ.get("NOTIFY_SOCKET", "")
        self._sock: socket.socket | None = None
        self.errors = 0
        if self.address:
            addr = "\0" + self.address[1:] if self.address.startswith("@") else self.address
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.connect(addr)
                self._sock.setblocking(False)
            except OSError:
                self._sock = None
                self.errors += 1

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.send("\n".join(fields).encode())
            return True
        except OSError:
            self.errors += 1
            return False

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def watchdog_interval_s() -> float | None:
    """Half of $WATCHDOG_USEC (if it is meant for this process), else None."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec:
        return None
    if pid and pid != str(os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 2e6 if value > 0 else None
