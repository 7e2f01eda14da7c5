"""The bus of one test: host-local udp_multicast on its own port, or vcan0."""

from __future__ import annotations

import json
import os
import random
import socket
from dataclasses import dataclass, field

from conftest import has_vcan0

from exoctl.wire.bus import BusSettings


def free_udp_port() -> int:
    """A UDP port nobody on this host is bound to (each test its own bus)."""
    for _ in range(100):
        port = random.randint(40000, 60000)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free UDP port")


@dataclass
class BusUnderTest:
    """One bus for one test: its environment for child processes and its settings."""

    kind: str  # "udp" | "socketcan"
    port: int = 0
    channel: str = "vcan0"
    env: dict[str, str] = field(default_factory=dict)

    @classmethod
    def make(cls, kind: str) -> BusUnderTest:
        if kind == "udp":
            port = free_udp_port()
            return cls(
                "udp",
                port,
                "239.74.163.2",
                {"CAN_INTERFACE": "udp_multicast", "CAN_CONFIG": json.dumps({"port": port})},
            )
        return cls("socketcan", 0, "vcan0", {"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "vcan0"})

    def settings(self) -> BusSettings:
        if self.kind == "udp":
            return BusSettings("udp_multicast", self.channel, {"port": self.port, "hop_limit": 0, "fd": False})
        return BusSettings("socketcan", self.channel, {"fd": False})

    def child_env(self, **extra: str) -> dict[str, str]:
        env = dict(os.environ)
        for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG"):
            env.pop(k, None)
        env.update(self.env)
        env.update(extra)
        env["PYTHONUNBUFFERED"] = "1"
        return env


BUS_KINDS = ["udp", "socketcan"]


def bus_param(request) -> BusUnderTest:
    if request.param == "socketcan" and not has_vcan0():
        import pytest

        pytest.skip("no SocketCAN vcan0 on this kernel (tools/dev.py test runs these inside vcan-vm)")
    return BusUnderTest.make(request.param)
