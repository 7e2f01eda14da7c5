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
from exoctl.zenoh_link import free_loopback_port, write_loopback_config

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

    def wait_exit(self, timeout_s: float) -> int:
        """Its exit code, once it has exited by itself (and its output is all in)."""
        self.p.wait(timeout_s)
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
            except socket.timeout:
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


# One CPU for daemon, emulator and test, in a guest whose syscalls are slow (vcan-vm:
# a CAN frame costs ~100 µs there): measured, the 1 kHz loop overruns a third of its
# cycles and the light exo-only leg (knee M_eff ≈ 0.1 kg·m²) goes unstable on the
# resulting delays even at 500 Hz. What that host can run is the leg with the patient
# in it (Winter's set, the realistic case) at 250 Hz, telemetry and truth at 50 Hz.
SINGLE_CPU_OVERLAY = '[model]\nparams = "winter"\n[loop]\nperiod_us = 4000\nspin_us = 50\n'
SINGLE_CPU_TELEMETRY = 'decimation = 5\n'
SINGLE_CPU_SIM_OVERLAY = '[plant]\nparams = "winter"\n'
SINGLE_CPU_TRUTH = 'rate_hz = 50.0\n'


class Rig:
    """One hardware-in-the-loop setup: its own bus, Zenoh port, files, overlays.

    The shared-host overlays are used (these machines pause processes for up to
    ~100 ms, see config/shared-host.toml), unless a test asks for the defaults.
    """

    def __init__(self, bus: BusUnderTest, tmp: Path) -> None:
        self.bus = bus
        self.tmp = tmp
        self.zport = free_loopback_port()
        self.zenoh = write_loopback_config(tmp / "zenoh.json5", self.zport)
        self.daemon_overlay = tmp / "daemon-test.toml"
        text = f'[telemetry]\nzenoh_config = "{self.zenoh}"\nlog_dir = "{tmp / "logs"}"\n'
        sim_text = f'[truth]\nzenoh_config = "{self.zenoh}"\n'
        self.single_cpu = os.cpu_count() == 1
        if self.single_cpu:
            text += SINGLE_CPU_TELEMETRY + SINGLE_CPU_OVERLAY
            sim_text += SINGLE_CPU_TRUTH + SINGLE_CPU_SIM_OVERLAY
        self.daemon_overlay.write_text(text)
        self.sim_overlay = tmp / "motorsim-test.toml"
        self.sim_overlay.write_text(sim_text)
        self.truth = tmp / "truth.mcap"
        self.mcap = tmp / "exoctld.mcap"
        self.stats = tmp / "motorsim-stats.json"
        self.procs: list[Proc] = []
        self.notify: NotifyListener | None = None

    def require_steady_loop(self) -> None:
        """Skip a test of control quality where the loop cannot hold its rate."""
        if self.single_cpu:
            import pytest

            # Measured in vcan-vm (one CPU, slow syscalls): even at 250 Hz with the heavy
            # leg, pauses of 50-120 ms and ~10 % overruns fault a walk within seconds.
            pytest.skip("one CPU: exoctld cannot walk steadily beside the emulator here "
                        "(control quality is tested on this host's udp_multicast bus)")

    def config_paths(self) -> list[Path]:
        """The daemon's config files as the rig layers them (for offline references)."""
        return [CONFIG, ROOT / "config" / "shared-host.toml", self.daemon_overlay]

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zport}"

    def overlay(self, name: str, text: str) -> Path:
        path = self.tmp / name
        path.write_text(text)
        return path

    def start_motorsim(self, *sets: str, shared_host: bool = True, truth: bool = True) -> Proc:
        args = [exe("exo-motorsim"), "--config", str(ROOT / "config" / "motorsim.toml")]
        if shared_host:
            args += ["--config", str(ROOT / "config" / "shared-host-motorsim.toml")]
        args += ["--config", str(self.sim_overlay), "--stats", str(self.stats)]
        if truth:
            args += ["--truth", str(self.truth)]
        for s in sets:
            args += ["--set", s]
        proc = Proc(args, self.bus.child_env())
        self.procs.append(proc)
        proc.wait_for("ready on")
        return proc

    def start_daemon(self, *args: str, overlays: tuple[Path, ...] = (), shared_host: bool = True,
                     notify: bool = True, watchdog_usec: int | None = None, wait_ready: bool = True) -> Proc:
        cmd = [exe("exoctld"), "--config", str(CONFIG)]
        if shared_host:
            cmd += ["--config", str(ROOT / "config" / "shared-host.toml")]
        cmd += ["--config", str(self.daemon_overlay)]
        for o in overlays:
            cmd += ["--config", str(o)]
        cmd += ["--mcap", str(self.mcap), *args]
        extra: dict[str, str] = {}
        if notify:
            self.notify = NotifyListener(self.tmp / "notify.sock")
            extra["NOTIFY_SOCKET"] = str(self.tmp / "notify.sock")
        if watchdog_usec:
            extra["WATCHDOG_USEC"] = str(watchdog_usec)
        proc = Proc(cmd, self.bus.child_env(**extra))
        self.procs.append(proc)
        if wait_ready and notify:
            self.notify.wait_for("READY=1", 20.0)
        return proc

    def client(self):
        from exoctl.zenoh_link import Client

        return Client("leg1", [self.endpoint], timeout_s=3.0)

    def cli(self, *args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
        return subprocess.run([exe("exoctl"), "--config", str(CONFIG), *args[:1], "--connect", self.endpoint,
                               *args[1:]], capture_output=True, text=True, timeout=timeout_s, env=self.bus.child_env())

    def close(self) -> None:
        for p in self.procs:
            try:
                p.stop(10)
            except Exception:
                p.kill()
        if self.notify is not None:
            self.notify.close()
