"""Test-side bus plumbing: per-test bus settings, the real processes, a protocol client.

The client below is a test instrument (enter motor mode, send torques, read replies),
not a second controller.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from conftest import CONFIG, ROOT, exe, has_vcan0

from exoctl.app.demo import rig_cpu
from exoctl.config.settings import load_config
from exoctl.remote.zenoh_link import free_loopback_port, write_loopback_config
from exoctl.wire.bus import BusSettings, CanLink, open_bus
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


class Proc:
    """A child process whose stderr is collected in the background."""

    def __init__(self, args: list[str], env: dict[str, str], cwd: Path = ROOT) -> None:
        self.args = args
        self.p = subprocess.Popen(args, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.err_lines: list[str] = []
        self.out_lines: list[str] = []
        self._threads = [
            threading.Thread(target=self._pump, args=(self.p.stderr, self.err_lines), daemon=True),
            threading.Thread(target=self._pump, args=(self.p.stdout, self.out_lines), daemon=True),
        ]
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


def start_motorsim(
    bus: BusUnderTest, *sets: str, truth: Path | None = None, stats: Path | None = None, config: Path = MOTORSIM_CONFIG
) -> Proc:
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


# One CPU for daemon, emulator and test, in a guest whose syscalls are slow (vcan-vm:
# a CAN frame costs ~100 µs there): measured, the 1 kHz loop overruns a third of its
# cycles and the light exo-only leg (knee M_eff ≈ 0.1 kg·m²) goes unstable on the
# resulting delays even at 500 Hz. What that host can run is the leg with the patient
# in it (Winter's set, the realistic case) at 200 Hz, telemetry at 40 Hz and truth at 50 Hz.
SINGLE_CPU_PERIOD_US = 5000  # what leaves one CPU room and keeps a pushed stop stable (docs/testing.md)
SINGLE_CPU_OVERLAY = f'[model]\nparams = "winter"\n[loop]\nperiod_us = {SINGLE_CPU_PERIOD_US}\nspin_us = 50\n'
SINGLE_CPU_TELEMETRY = "decimation = 5\n"
# On one CPU the two SCHED_FIFO processes must leave the interface and the clients some: a
# 1 kHz plant (accurate enough for Winter's leg at 200 Hz) and fewer idle wake-ups (docs/testing.md).
SINGLE_CPU_SIM_OVERLAY = '[plant]\nparams = "winter"\nplant_dt_s = 0.001\n[realtime]\nidle_wake_ms = 4.0\n'
SINGLE_CPU_TRUTH_HZ = 50.0
# On two CPUs the ground truth at 250 Hz, not 1 kHz: at 1 kHz the rig no longer fits a slowed host.
HOST_TRUTH_HZ = 250.0


# When a host is too starved for a hardware-in-the-loop test to judge the code (docs/testing.md,
# "The host check", says what these were measured against):
OVERLOAD_OVERRUN_FRACTION = 0.01  # the daemon overran more than this of its cycles
OVERLOAD_WORK_OF_PERIOD = 0.75  # ...or its median work took more than this of the period
OVERLOAD_PROBE_LATE = 0.02  # a bare sleeper at the loop's rate woke over half a period late this often
SLOW_HOST_WORK_OF_PERIOD = 0.45  # a host at about half speed (the rig then does not fit) ...
COMPUTE_PROBE_MS = 12.0  # ... confirmed by a fixed pure-Python workload (best of 5, a good spell)
SLOW_HOST_PROBE_RATIO = 1.5  # taking this many times COMPUTE_PROBE_MS, so a slow cycle of ours still fails


def compute_probe_ms() -> float:
    """The best of five timings of a fixed pure-Python workload, in ms."""
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        x = 0
        for i in range(100_000):
            x += i * i % 7
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


# The hypervisor's steal time, as a share of all CPUs' time over the test: 0 % on healthy
# runs here; 14-25 % in three runs of a bad spell here, whose loops overran 11-21 % of their
# cycles (a SCHED_FIFO process stolen from mid-cycle).
OVERLOAD_STEAL = 0.05


def cpu_times() -> tuple[int, int]:
    """(all CPUs' time, the part the hypervisor took: steal), in clock ticks since boot."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return sum(fields[:8]), fields[7] if len(fields) > 7 else 0


_PROBE = """
import os, sys, time
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
except OSError:
    pass
period = int(sys.argv[2]) * 1000
t0 = time.monotonic_ns()
lates = []
for k in range(1, int(sys.argv[1]) + 1):
    deadline = t0 + k * period
    time.sleep(max(0, deadline - time.monotonic_ns()) * 1e-9)
    lates.append(time.monotonic_ns() - deadline)
print(sum(late > period // 2 for late in lates) / len(lates), max(lates) / 1e6)
"""


def probe_host(period_us: int = 1000, seconds: float = 3.0) -> tuple[float, float]:
    """(fraction of a bare SCHED_FIFO sleeper's wake-ups, one per period, later than half a
    period; its worst lateness in ms)."""
    wakes = str(int(seconds * 1e6 / period_us))
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, wakes, str(period_us)], capture_output=True, text=True, timeout=30 + seconds
    )
    late, worst = out.stdout.split()
    return float(late), float(worst)


def loop_figures(stderr: str) -> tuple[int, int, float] | None:
    """(cycles, overruns, work p50 in µs) from exoctld's last loop line, if it printed one."""
    found = re.findall(r"loop: (\d+) cycles, (\d+) overruns.*?work p50 (\d+)", stderr)
    if not found:
        return None
    cycles, overruns, work = found[-1]
    return int(cycles), int(overruns), float(work)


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
        self.identity_dir = tmp / "run"  # the daemon's key for its clients (remote/identity.py)
        text = f'[telemetry]\nzenoh_config = "{self.zenoh}"\nlog_dir = "{tmp / "logs"}"\n'
        interface = f'[interface]\nidentity_dir = "{self.identity_dir}"\n'
        sim_text = f'[truth]\nzenoh_config = "{self.zenoh}"\n'
        self.single_cpu = os.cpu_count() == 1
        if self.single_cpu:
            text += SINGLE_CPU_TELEMETRY + SINGLE_CPU_OVERLAY
            sim_text += SINGLE_CPU_SIM_OVERLAY
        self.truth_rate_hz = SINGLE_CPU_TRUTH_HZ if self.single_cpu else HOST_TRUTH_HZ
        cpu = rig_cpu()
        if cpu is not None:  # as the demo places them: the loop alone, the emulated drivers elsewhere
            # the interface may use what the loop leaves of its CPU (src/exoctl/app/demo.py: measured)
            text += f"[loop]\ncpu_affinity = [{cpu}]\n"
            interface += "share_loop_cpu = true\n"
            sim_text += f"[realtime]\ncpu_affinity = [{(os.cpu_count() or 2) - 2}]\n"
        self.daemon_overlay.write_text(text + interface)
        self.sim_overlay = tmp / "motorsim-test.toml"
        self.sim_overlay.write_text(sim_text)
        self.truth = tmp / "truth.mcap"
        self.mcap = tmp / "exoctld.mcap"
        self.stats = tmp / "motorsim-stats.json"
        self.daemon_stats = tmp / "daemon-stats.json"
        self.procs: list[Proc] = []
        self.clients: list = []
        self.extra_procs: list[subprocess.Popen] = []  # clients a test starts: killed at the end
        self.notify: NotifyListener | None = None
        self.cpu_at_start = cpu_times()

    @property
    def cycle_hz(self) -> float:
        """The daemon's rate on this rig, as its layered config files set it."""
        return 1e6 / load_config(self.config_paths()).loop.period_us

    @property
    def truth_hz(self) -> float:
        """The emulator's ground-truth rate on this rig."""
        return self.truth_rate_hz

    def require_steady_loop(self) -> None:
        """Skip a test of control quality where the loop cannot hold its rate."""
        if self.single_cpu:
            import pytest

            # Measured in vcan-vm (one CPU, slow syscalls): even at 250 Hz with the heavy
            # leg, pauses of 50-120 ms and ~10 % overruns fault a walk within seconds.
            pytest.skip(
                "one CPU: exoctld cannot walk steadily beside the emulator here "
                "(control quality is tested on this host's udp_multicast bus)"
            )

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
        args += ["--set", f"truth.rate_hz={self.truth_rate_hz}"]
        for s in sets:
            args += ["--set", s]
        proc = Proc(args, self.bus.child_env())
        self.procs.append(proc)
        proc.wait_for("ready on")
        return proc

    def start_daemon(
        self,
        *args: str,
        overlays: tuple[Path, ...] = (),
        shared_host: bool = True,
        notify: bool = True,
        watchdog_usec: int | None = None,
        wait_ready: bool = True,
    ) -> Proc:
        cmd = [exe("exoctld"), "--config", str(CONFIG)]
        if shared_host:
            cmd += ["--config", str(ROOT / "config" / "shared-host.toml")]
        cmd += ["--config", str(self.daemon_overlay)]
        for o in overlays:
            cmd += ["--config", str(o)]
        cmd += ["--mcap", str(self.mcap), "--stats", str(self.daemon_stats), *args]
        extra: dict[str, str] = {}
        if notify:
            self.notify = NotifyListener(self.tmp / "notify.sock")
            extra["NOTIFY_SOCKET"] = str(self.tmp / "notify.sock")
        if watchdog_usec:
            extra["WATCHDOG_USEC"] = str(watchdog_usec)
        proc = Proc(cmd, self.bus.child_env(**extra))
        self.procs.append(proc)
        if wait_ready and notify:
            self.notify.wait_for("READY=1", 60.0)  # the interface starts first: slow on one loaded CPU
        return proc

    def client(self):
        from exoctl.remote.zenoh_link import Client

        # one CPU (vcan-vm): the interface, starved by the two SCHED_FIFO processes, answered
        # status in over 3 s (zenoh "Timeout" replies: KeyErrors in 3 tests of one run)
        c = Client("leg1", [self.endpoint], timeout_s=10.0 if self.single_cpu else 3.0, identity_dir=self.identity_dir)
        self.clients.append(c)  # closed at the end even when a test fails before it does
        return c

    def patience_s(self, host_s: float) -> float:
        """How long to wait for what needs an ordinary process's CPU (a start, a reload): on one
        CPU beside a walking rig (vcan-vm) a Python start took 4.5x its idle time, measured."""
        return host_s * 5 if self.single_cpu else host_s

    def cli_args(self, *args: str) -> list[str]:
        """exoctl COMMAND --connect <this rig's daemon> ARGS... (on one CPU it waits as long as
        the rig's own client: an `exoctl set` found no answer in its default 2 s there)"""
        wait = ["--timeout", "10"] if self.single_cpu else []
        cfgs = ["--config", str(CONFIG), "--config", str(self.daemon_overlay)]  # the overlay names the key's folder
        return [exe("exoctl"), *cfgs, *args[:1], "--connect", self.endpoint, *wait, *args[1:]]

    def cli(self, *args: str, timeout_s: float | None = None) -> subprocess.CompletedProcess:
        if timeout_s is None:  # one CPU: a CLI's start alone takes 2.65 s of CPU (vcan-vm, idle)
            timeout_s = 120.0 if self.single_cpu else 30.0
        return subprocess.run(
            self.cli_args(*args), capture_output=True, text=True, timeout=timeout_s, env=self.bus.child_env()
        )

    def host_check(self) -> tuple[bool, str]:
        """Whether this test could not judge the loop, and the figures that say so: the rig's
        processes stopped, either the hypervisor took OVERLOAD_STEAL of the CPUs' time over
        the test, or a daemon of it worked SLOW_HOST_WORK_OF_PERIOD of a period
        or more at the median (a host at about half speed), or it overran
        OVERLOAD_OVERRUN_FRACTION of its cycles though its median work fit
        OVERLOAD_WORK_OF_PERIOD of a period (the overruns were pauses, not the cycle's cost),
        and the bare host, nothing of ours running, then still wakes a sleeper at the loop's
        rate over half a period late OVERLOAD_PROBE_LATE of the time."""
        period_us = round(1e6 / self.cycle_hz)
        seen: list[str] = []
        starved = slow = False
        for p in self.procs:
            if Path(p.args[0]).name != "exoctld":
                continue
            p.stop(15)
            figures = loop_figures(p.stderr) or self._recorded_loop_figures()
            if figures is None:
                seen.append("exoctld left no loop figures (nor its record a status)")
                continue
            cycles, overruns, work_us = figures
            share = overruns / cycles if cycles else 0.0
            starved |= share >= OVERLOAD_OVERRUN_FRACTION and work_us < OVERLOAD_WORK_OF_PERIOD * period_us
            slow |= work_us >= SLOW_HOST_WORK_OF_PERIOD * period_us
            seen.append(
                f"exoctld overran {overruns} of {cycles} cycles ({100 * share:.0f} %) "
                f"with a median work of {work_us:.0f} of {period_us} µs"
            )
        total, steal = (b - a for a, b in zip(self.cpu_at_start, cpu_times()))
        stolen = steal / total if total > 0 else 0.0
        if total > 0:
            seen.append(f"the hypervisor took {100 * stolen:.0f} % of the CPUs' time meanwhile (steal)")
        self.close()
        if slow:
            probe_ms = compute_probe_ms()
            slow = probe_ms >= SLOW_HOST_PROBE_RATIO * COMPUTE_PROBE_MS
            seen.append(
                f"a median work over {SLOW_HOST_WORK_OF_PERIOD:.0%} of a period, and a fixed workload took "
                f"{probe_ms:.1f} ms ({COMPUTE_PROBE_MS:.0f} on a good day): "
                + ("the host computed at about half speed" if slow else "the host computes at speed, the cycle is slow")
            )
        late, worst_ms = probe_host(period_us)
        seen.append(
            f"then a bare sleeper at the loop's rate woke over half a period late {100 * late:.1f} % "
            f"of the time (worst {worst_ms:.1f} ms)"
        )
        return stolen >= OVERLOAD_STEAL or slow or (starved and late >= OVERLOAD_PROBE_LATE), "; ".join(seen)

    def recorded_events(self, last: int = 15) -> str:
        """The record's last events (mode changes, faults, refusals), one a line, in seconds
        of the record: what a failed run's daemon did, where its files are not at hand (CI)."""
        from exoctl.record.mcaplog import read_messages, record_files
        from exoctl.record.records import TOPIC_EVENTS

        lines: list[tuple[int, str]] = []
        try:
            for path in record_files(Path(self.mcap)):
                for _, _, m in read_messages(path, {TOPIC_EVENTS}):
                    ts = m.get("timestamp", {})
                    lines.append((ts.get("sec", 0) * 10**9 + ts.get("nsec", 0), str(m.get("message", ""))))
        except (OSError, ValueError) as exc:
            return f"the record could not be read: {exc}"
        if not lines:
            return "the record holds no events"
        t0 = lines[0][0]
        return "\n".join(f"{(t - t0) * 1e-9:8.3f} s  {msg}" for t, msg in lines[-last:])

    def _recorded_loop_figures(self) -> tuple[int, int, float] | None:
        """The loop's figures in the record's last status (a SIGKILLed daemon prints none)."""
        from exoctl.record.mcaplog import read_messages
        from exoctl.record.records import TOPIC_STATUS

        last = None
        try:
            for _, _, msg in read_messages(self.mcap, {TOPIC_STATUS}):
                last = msg.get("loop") or last
        except (OSError, ValueError):
            return None
        if not last:
            return None
        return int(last["cycles"]), int(last["overruns"]), float(last["work_us"]["p50"])

    def close(self) -> None:
        for c in self.clients:  # an open Zenoh session's thread keeps pytest from exiting
            try:
                c.close()
            except Exception:
                pass
        for p in self.extra_procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
        for p in self.procs:
            try:
                p.stop(10)
            except Exception:
                p.kill()
        if self.notify is not None:
            self.notify.close()


def wait_mode(c, mode: str, timeout_s: float = 30.0) -> dict:
    """The daemon's status once it is in `mode` (asked through client `c`), or an error naming
    the mode, fault and note it was in instead."""
    deadline = time.monotonic() + timeout_s
    st: dict = {}
    while time.monotonic() < deadline:
        st = c.status() or {}
        if st.get("mode") == mode:
            return st
        time.sleep(0.1)
    raise AssertionError(f"not {mode} within {timeout_s} s: {st.get('mode')} ({st.get('fault')}; {st.get('note')})")
