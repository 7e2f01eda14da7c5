"""Test-side bus plumbing: per-test bus settings, the real processes, a protocol client.

The client below is a test instrument (enter motor mode, send torques, read replies),
not a second controller.
"""
from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from conftest import CONFIG, ROOT, exe, has_vcan0
from exoctl.bus import BusSettings, CanLink, open_bus
from exoctl.protocol import (AK80_9, ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, Command, Reply, decode_reply,
                             encode_command, encode_torque)

MOTORSIM_CONFIG = ROOT / "config" / "motorsim.toml"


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
    def make(cls, kind: str) -> "BusUnderTest":
        if kind == "udp":
            port = free_udp_port()
            return cls("udp", port, "239.74.163.2",
                       {"CAN_INTERFACE": "udp_multicast", "CAN_CONFIG": json.dumps({"port": port})})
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


class Proc:
    """A child process whose stderr is collected in the background."""

    def __init__(self, args: list[str], env: dict[str, str], cwd: Path = ROOT) -> None:
        self.args = args
        self.p = subprocess.Popen(args, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True)
        self.err_lines: list[str] = []
        self.out_lines: list[str] = []
        self._threads = [threading.Thread(target=self._pump, args=(self.p.stderr, self.err_lines), daemon=True),
                         threading.Thread(target=self._pump, args=(self.p.stdout, self.out_lines), daemon=True)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream, sink: list[str]) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))

    @property
    def stderr(self) -> str:
        return "\n".join(self.err_lines)

    def wait_for(self, needle: str, timeout_s: float = 15.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(needle in line for line in self.err_lines + self.out_lines):
                return
            if self.p.poll() is not None:
                time.sleep(0.1)
                raise AssertionError(f"{self.args[0]} exited {self.p.returncode} before '{needle}':\n{self.stderr}")
            time.sleep(0.01)
        raise AssertionError(f"no '{needle}' from {self.args[0]} within {timeout_s} s:\n{self.stderr}")

    def signal(self, sig: int) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait; SIGKILL if it does not go."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        for t in self._threads:
            t.join(2)
        return self.p.returncode

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(5)


def start_motorsim(bus: BusUnderTest, *sets: str, truth: Path | None = None, stats: Path | None = None,
                   config: Path = MOTORSIM_CONFIG) -> Proc:
    args = [exe("exo-motorsim"), "--config", str(config)]
    for s in sets:
        args += ["--set", s]
    if truth:
        args += ["--truth", str(truth)]
    if stats:
        args += ["--stats", str(stats)]
    proc = Proc(args, bus.child_env())
    proc.wait_for("ready on")
    return proc


class Client:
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


def bus_param(request) -> BusUnderTest:
    if request.param == "socketcan" and not has_vcan0():
        import pytest
        pytest.skip("no SocketCAN vcan0 on this kernel (tools/dev.py test runs these inside vcan-vm)")
    return BusUnderTest.make(request.param)


__all__ = ["BusUnderTest", "Proc", "Client", "start_motorsim", "BUS_KINDS", "bus_param", "CONFIG"]
