"""The interface process as the loop process sees it: started, greeted, watched, restarted
and ended. Everything the loop says to it goes through the shared ring and never waits;
what happens while none runs is kept and told to the next one."""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from exoctl.config.settings import ExoConfig
from exoctl.core.errors import EXIT_USAGE
from exoctl.core.modes import TORQUE_MODES, Mode, Request, RequestKind
from exoctl.runtime.ipc import Bye, Event, H, Message, Region, pack
from exoctl.runtime.loop import Counters
from exoctl.runtime.sdnotify import Notifier

log = logging.getLogger("exoctld")

# At the end, the interface may be behind (a starved CPU): it is waited for while it records,
# killed after this long without progress (its record then ends at its last chunk), or this long in all.
INTERFACE_STALL_S = 15.0
INTERFACE_FINISH_MAX_S = 180.0
STARTUP_S = 60.0  # an interface process not up after this is killed and started again
# A silent interface whose main thread stayed runnable (state R) at STARVED_RUNNABLE of the
# looks over a probe of PROBE_S, yet ran under STARVED_CPU of it, waits for a CPU: starved,
# not stuck. Killing it helps nothing (its replacement needs seconds of CPU to start; measured
# on one CPU where the loop's system calls left the rest 5 %: each replacement was killed in
# turn before it was up). Stopped, blocked or running flat out without beating: stuck.
STARVED_RUNNABLE = 0.8
STARVED_CPU = 0.5
PROBE_S = 0.5


def main_thread(pid: int) -> tuple[str, float] | None:
    """The state letter and CPU time (s) of the main thread of `pid`, from procfs (a read of
    kernel memory, never the disk); None where it cannot be read."""
    try:
        with open(f"/proc/{pid}/task/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return fields[0].decode(), (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
    except (OSError, ValueError, IndexError):
        return None


CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


class InterfaceSupervisor:
    """The interface process of one daemon: its process, its generation, the messages to it."""

    def __init__(
        self,
        cfg: ExoConfig,
        args: argparse.Namespace,
        region: Region,
        ring: Any,
        rows: Any,
        counters: Counters,
        notifier: Notifier,
        greeting: Callable[[], list[Message]],
    ) -> None:
        """ring: the loop's messages to it (the loop's writer of it); rows: the cycle rows'
        ring, for how far behind it is."""
        self.cfg = cfg
        self.args = args
        self.region = region
        self.ring = ring
        self.rows = rows
        self.counters = counters
        self.notifier = notifier
        self.greeting = greeting  # the hello and the state a new interface is told first
        self.proc: subprocess.Popen | None = None
        self.generation = 0
        self.greet_on_spawn = False  # once the motors answered, a new interface is greeted at once
        self._kept: deque[tuple[int, str, str]] = deque(maxlen=2000)  # events while none runs
        self._spawned_ns = 0
        self._restart_at = 0.0
        self._stop_asked = False
        self._beat_seen = 0
        self._heard_s: float | None = None  # when an interface last beat (None: not yet watched)
        self._probe: tuple[float, float, int, int] | None = None  # a silent one's: since, CPU s, looks, runnable
        self._starved_said = False
        self._killed = False

    # -- talking to it ---------------------------------------------------------------------------
    def send(self, msg: Message) -> bool:
        """Put a message in the ring (False: none runs, or the ring is full)."""
        if self.proc is None:
            return False
        return self.ring.put(pack(msg))

    def event(self, level: str, message: str) -> None:
        stamp = time.time_ns()
        if not self.send(Event(stamp, level, message)):
            self._kept.append((stamp, level, message))

    def greet(self) -> None:
        """The hello, the state, and what happened while no interface ran."""
        for msg in self.greeting():
            self.send(msg)
        while self._kept:
            stamp, level, message = self._kept[0]
            if not self.send(Event(stamp, level, message)):
                break
            self._kept.popleft()

    # -- its life ----------------------------------------------------------------------------------
    def spawn(self) -> None:
        """Start the interface process on the shared memory (it inherits the fd)."""
        r = self.region
        self.generation += 1
        r.header[H["interface_heartbeat_ns"]] = 0  # it beats once it is up
        self._spawned_ns = time.monotonic_ns()
        self._beat_seen, self._probe, self._starved_said, self._killed = 0, None, False, False
        os.set_inheritable(r.fd, True)
        self.proc = subprocess.Popen(self._command(), pass_fds=(r.fd,), stdin=subprocess.DEVNULL, close_fds=True)
        if self.greet_on_spawn:
            self.greet()

    def _command(self) -> list[str]:
        a, t = self.args, self.cfg.telemetry
        cmd = [sys.executable, "-m", "exoctl.runtime.interface", "--fd", str(self.region.fd)]
        cmd += ["--parent", str(os.getpid()), "--generation", str(self.generation)]
        for p in self.cfg.paths:
            cmd += ["--config", p]
        cmd += ["--mcap", a.mcap] if a.mcap else []
        cmd += ["--log-dir", a.log_dir] if a.log_dir else []
        cmd += ["--patient", a.patient] if getattr(a, "patient", None) and self.generation == 1 else []
        cmd += [] if t.mcap else ["--no-mcap"]
        cmd += [] if t.zenoh else ["--no-zenoh"]
        cmd += ["-v"] if a.verbose else []
        return cmd

    def wait_up(self, stopping: Callable[[], bool]) -> None:
        """Until its first heartbeat, its exit, a stop or [interface] ready_wait_s."""
        assert self.proc is not None
        self.notifier.notify("STATUS=starting the interface process")
        t0 = time.monotonic()
        deadline = t0 + self.cfg.interface.ready_wait_s
        while not self.region.header[H["interface_heartbeat_ns"]]:
            if self.proc.poll() is not None or stopping():
                return  # exited: supervised (restarted) once the loop runs
            if time.monotonic() >= deadline:
                log.warning(
                    "interface process not up after %.0f s: going on (the loop runs without it meanwhile)",
                    time.monotonic() - t0,
                )
                return
            time.sleep(0.02)
        log.debug("interface process up after %.2f s", time.monotonic() - t0)

    @property
    def refused_to_start(self) -> bool:
        """It exited as a usage error: no command channel (a broken [remote], no Zenoh, no key)."""
        return self.proc is not None and self.proc.poll() == EXIT_USAGE

    def supervise(self, now_s: float, mode: Mode, ending: bool) -> Request | None:
        """Restart a dead or stuck interface (a starved one is left to run); after too long
        without one that beats, the stop to ask for. now_s: time.monotonic()."""
        cfg = self.cfg.interface
        if self._heard_s is None:
            self._heard_s = now_s  # the outage clock starts with the first watch
        p = self.proc
        if p is not None:
            beat = self.region.header[H["interface_heartbeat_ns"]]
            if beat != self._beat_seen:
                self._beat_seen, self._heard_s = beat, now_s
                self._probe, self._starved_said, self._stop_asked = None, False, False
            code = p.poll()
            if code is None:
                if beat:
                    silent_s, limit_s, what = (time.monotonic_ns() - beat) * 1e-9, cfg.stuck_after_s, "silent"
                else:  # still starting (imports, Zenoh, the record): a loaded host takes seconds
                    silent_s, limit_s, what = (time.monotonic_ns() - self._spawned_ns) * 1e-9, STARTUP_S, "not up"
                if silent_s > limit_s and not self._killed and self._stuck(p.pid, now_s, silent_s, what):
                    self.event("error", f"interface process {p.pid} {what} after {silent_s:.1f} s: killed, restarting")
                    p.kill()
                    self._killed = True
                return self._outage(now_s, mode, ending)
            self.proc = None
            self._restart_at = now_s + cfg.restart_after_s
            self.event(
                "error",
                f"interface process {p.pid} exited (code {code}); restarting in "
                f"{cfg.restart_after_s:g} s (the loop walks on)",
            )
            return None
        if ending:
            return None
        stop = self._outage(now_s, mode, ending)
        if now_s >= self._restart_at:
            self.counters.interface_restarts += 1
            self.spawn()
            self.event("info", f"interface process restarted (generation {self.generation})")
        return stop

    def _stuck(self, pid: int, now_s: float, silent_s: float, what: str) -> bool:
        """Whether a silent interface is stuck, not starved (STARVED_RUNNABLE, STARVED_CPU) over
        a probe of PROBE_S; undecided (False) while the probe runs; stuck where procfs says nothing."""
        seen = main_thread(pid)
        if seen is None:
            return True
        state, cpu_s = seen
        if self._probe is None:
            self._probe = (now_s, cpu_s, 0, 0)
            return False
        t0, cpu0, looks, runnable = self._probe
        looks, runnable = looks + 1, runnable + (state == "R")
        if now_s - t0 < PROBE_S:
            self._probe = (t0, cpu0, looks, runnable)
            return False
        self._probe = (now_s, cpu_s, 0, 0)
        ran = (cpu_s - cpu0) / (now_s - t0)
        if runnable < STARVED_RUNNABLE * looks or ran >= STARVED_CPU:
            return True
        if not self._starved_said:
            self._starved_said = True
            self.event(
                "warning",
                f"interface process {pid} {what} after {silent_s:.1f} s, waiting for a CPU (it ran "
                f"{100 * ran:.0f} % of the last {now_s - t0:.1f} s): starved, not stuck, so not killed",
            )
        return False

    def _outage(self, now_s: float, mode: Mode, ending: bool) -> Request | None:
        """The loop's own stop, once an outage (no interface beating: dead, stuck, starved or
        starting) has lasted max_outage_s of a walk: the operator has lost the controls."""
        down = now_s - (self._heard_s if self._heard_s is not None else now_s)
        if ending or down < self.cfg.interface.max_outage_s or mode not in TORQUE_MODES or self._stop_asked:
            return None
        self._stop_asked = True
        return Request(RequestKind.STOP, {"bounded": "no interface"}, f"exoctld (no interface for {down:.0f} s)")

    def end(self, bye: Callable[[], Bye]) -> None:
        """Tell it the session ended (it closes the record) and wait for it; then say what
        no interface recorded."""
        if self.proc is not None and self.proc.poll() is None:
            self.send(bye())
            self._await()
        for _stamp, level, message in self._kept:
            getattr(log, level if level != "fatal" else "critical")("%s", message)
        self._kept.clear()

    def _await(self) -> None:
        """Wait while it records what it has yet to: a starved one may be seconds behind, and
        killing it then truncates the record."""
        assert self.proc is not None
        t0 = last_progress = time.monotonic()
        behind = self.rows.backlog
        while True:
            try:
                self.proc.wait(0.5)
                return
            except subprocess.TimeoutExpired:
                pass
            now = time.monotonic()
            if self.rows.backlog < behind:
                behind, last_progress = self.rows.backlog, now
                # systemd's TimeoutStopSec would kill it mid-record: the stop is extended while it writes
                self.notifier.notify(
                    f"EXTEND_TIMEOUT_USEC={int(INTERFACE_STALL_S * 1e6)}",
                    "WATCHDOG=1",
                    f"STATUS=finishing the record: {behind} cycles to write",
                )
            if now - last_progress >= INTERFACE_STALL_S or now - t0 >= INTERFACE_FINISH_MAX_S:
                log.warning(
                    "interface process did not finish in %.0f s (%d cycles unrecorded, no progress for %.0f s): killed",
                    now - t0,
                    self.rows.backlog,
                    now - last_progress,
                )
                self.proc.kill()
                self.proc.wait()
                return
