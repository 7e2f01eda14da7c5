"""A stand-in for systemd's NOTIFY_SOCKET."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path


class NotifyListener:
    """A stand-in for systemd's NOTIFY_SOCKET: collects sd_notify datagrams."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []
        self._stop = False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            for line in data.decode().splitlines():
                self.messages.append((time.monotonic(), line))

    def wait_for(self, text: str, timeout_s: float) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, m in self.messages:
                if m == text:
                    return t
            time.sleep(0.02)
        raise AssertionError(f"no {text} on NOTIFY_SOCKET within {timeout_s} s: {self.messages[-5:]}")

    def count(self, text: str) -> int:
        return sum(1 for _, m in self.messages if m == text)

    def close(self) -> None:
        self._stop = True
        self.sock.close()
