"""The rig: exo-motorsim (one per leg) and exoctld as real processes on one bus.

`exoctl demo`, the benchmarks and the tests' fixtures all start it here: where the
programs are, how the config files are layered (the shared-host overlays, the
placement on CPUs), how a child's output is kept, and how everything is stopped
safely (the daemon first, with SIGTERM: a safe stop; then the emulators)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from contextlib import suppress
from pathlib import Path
from typing import IO

SHARED_HOST_PAUSE_MS = 2.0  # a real-time host wakes a 0.5 ms sleeper within well under 1 ms
STOP_WAIT_S = 15.0  # a safe stop's longest path (the hold, the release) fits in it


def program(name: str) -> str:
    """A console script of this project (exoctld, exo-motorsim, exoctl), from the running
    interpreter's own environment first (a venv not on PATH), else PATH's."""
    path = Path(sys.executable).parent / name
    return str(path) if path.exists() else name


# -- the host --------------------------------------------------------------------------
def host_pauses_ms(seconds: float = 1.0) -> float:
    """The longest time this process was not scheduled while sleeping 0.5 ms steps."""
    worst = 0.0
    t0 = last = time.monotonic()
    while last - t0 < seconds:
        time.sleep(0.0005)
        now = time.monotonic()
        worst = max(worst, (now - last) * 1e3)
        last = now
    return worst


def realtime_kernel() -> bool:
    """A PREEMPT_RT kernel (what the shipped 10 ms feedback timeout assumes)."""
    try:
        return Path("/sys/kernel/realtime").read_text().strip() == "1"
    except OSError:
        return False


def is_shared_host(worst_pause_ms: float) -> bool:
    """Whether this host calls for config/shared-host*.toml: no real-time kernel, or
    pauses seen. A 1 s probe alone is not enough: measured here, one saw 0.9 ms and the
    demo that followed a 180 ms pause (a feedback-timeout fault)."""
    return not realtime_kernel() or worst_pause_ms > SHARED_HOST_PAUSE_MS


def rig_cpu() -> int | None:
    """The CPU the rig gives the loop: the last of several, so that the interface, the
    clients and everything else run on the others; None with one CPU."""
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[-1] if len(cpus) >= 2 else None


def placement_overlays(folder: Path) -> tuple[list[str], list[str]]:
    """(exoctld --config files, exo-motorsim --set items): the loop alone on rig_cpu(), the
    emulated drivers on another CPU (sharing one, a pause of it silenced them for the loop),
    and the interface allowed what the loop leaves of its CPU (kept off it, it starved beside
    the real-time emulator). Why, measured: docs/shared-hosts.md."""
    cpu = rig_cpu()
    if cpu is None:
        return [], []
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "placement.toml"
    path.write_text(
        f"# written by exoctl: the loop alone on CPU {cpu} at SCHED_FIFO, the emulated drivers elsewhere;\n"
        "# the interface may use what the loop leaves of its CPU\n"
        f"[loop]\ncpu_affinity = [{cpu}]\n[interface]\nshare_loop_cpu = true\n"
    )
    others = sorted(set(os.sched_getaffinity(0)) - {cpu})
    return [str(path)], [f"realtime.cpu_affinity={others[-1:]}"]


def rig_configs(
    config_dir: Path,
    daemon_base: Sequence[str | Path],
    shared_host: bool,
    folder: Path,
    daemon_overlays: Sequence[str | Path] = (),
    shared_host_sim: bool | None = None,
    placed: bool = True,
) -> tuple[list[str], list[str], list[str]]:
    """(the emulator's config files, the daemon's, the emulator's --set items), layered as
    the rig runs them: the shipped files, the shared-host overlays where the host needs them,
    the placement on CPUs (written in `folder`), then the caller's overlays."""
    sim = [str(config_dir / "motorsim.toml")]
    if shared_host if shared_host_sim is None else shared_host_sim:
        sim.append(str(config_dir / "shared-host-motorsim.toml"))
    daemon = [str(p) for p in daemon_base]
    if shared_host:
        daemon.append(str(config_dir / "shared-host.toml"))
    placed_cfgs, placed_sets = placement_overlays(folder) if placed else ([], [])
    return sim, daemon + placed_cfgs + [str(p) for p in daemon_overlays], placed_sets


def with_files(flag: str, paths: Sequence[str | Path]) -> list[str]:
    """`--config A --config B ...` (or any repeated flag)."""
    return [x for p in paths for x in (flag, str(p))]


# -- a child ---------------------------------------------------------------------------
OUTPUT_QUIET_S = 0.2  # an exited process's pipes silent this long: what it wrote is all read


class Child:
    """A started process of the rig: its stderr and stdout kept in memory as lines (and
    stderr written to `log` as it comes, where given), stopped safely."""

    def __init__(self, args: list[str], env: dict[str, str], cwd: Path | None = None, log: Path | None = None) -> None:
        self.args = args
        self._log_file: IO[str] | None = open(log, "w") if log is not None else None
        self.p = subprocess.Popen(args, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.err_lines: list[str] = []
        self.out_lines: list[str] = []
        self._heard_s = time.monotonic()  # when its pipes last gave a line
        self._threads = [
            threading.Thread(target=self._pump, args=(self.p.stderr, self.err_lines, self._log_file), daemon=True),
            threading.Thread(target=self._pump, args=(self.p.stdout, self.out_lines, None), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _pump(self, stream: IO[str] | None, sink: list[str], log: IO[str] | None) -> None:
        if stream is None:
            return
        for line in stream:
            sink.append(line.rstrip("\n"))
            self._heard_s = time.monotonic()
            if log is not None:
                with suppress(ValueError, OSError):  # closed by _finish while a grandchild still writes
                    log.write(line)
                    log.flush()

    @property
    def stderr(self) -> str:
        return "\n".join(self.err_lines)

    @property
    def returncode(self) -> int | None:
        return self.p.poll()

    def wait_for(self, needle: str, timeout_s: float = 15.0) -> None:
        """Until a line of its output holds `needle`; AssertionError (with its stderr) if it
        exits first or the time runs out."""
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

    def stop(self, timeout_s: float = STOP_WAIT_S) -> int:
        """SIGTERM (for exoctld: a safe stop), wait; SIGKILL if it does not go. Its exit code."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._finish()
        return self.p.returncode

    def wait_exit(self, timeout_s: float) -> int:
        """Its exit code, once it has exited by itself (and its output is all in)."""
        self.p.wait(timeout_s)
        self._finish()
        return self.p.returncode

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(5)
        self._finish()

    def _finish(self) -> None:
        """Its output all in: until its pipes close, or, where a grandchild holds them open
        (exoctld's session pages are drawn by a child that outlives it by a second or more),
        until no line has come for OUTPUT_QUIET_S after it exited."""
        deadline = time.monotonic() + 2.0
        for t in self._threads:
            while t.is_alive() and time.monotonic() < deadline:
                if time.monotonic() - self._heard_s >= OUTPUT_QUIET_S:
                    break
                t.join(0.02)
        if self._log_file is not None:
            with suppress(OSError):
                self._log_file.close()


# -- the rig ---------------------------------------------------------------------------
class Rig:
    """The emulators and the daemon of one session; `close()` (or leaving the `with`) stops
    the daemons first, safely, then the emulators, whatever happened."""

    def __init__(self, env: dict[str, str], cwd: Path | None = None) -> None:
        self.env = env
        self.cwd = cwd
        self.emulators: list[Child] = []
        self.daemons: list[Child] = []

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start_emulator(
        self, args: list[str], log: Path | None = None, ready: str | None = "ready on", timeout_s: float = 20.0
    ) -> Child:
        """exo-motorsim with these arguments, once it says it is on the bus (`ready`)."""
        child = Child([program("exo-motorsim"), *args], self.env, self.cwd, log)
        self.emulators.append(child)
        if ready is not None:
            child.wait_for(ready, timeout_s)
        return child

    def start_daemon(self, args: list[str], log: Path | None = None, env: dict[str, str] | None = None) -> Child:
        """exoctld with these arguments (readiness is the caller's: sd_notify, a status)."""
        child = Child([program("exoctld"), *args], env or self.env, self.cwd, log)
        self.daemons.append(child)
        return child

    def close(self) -> None:
        for child in self.daemons:
            child.stop()
        for child in self.emulators:
            child.stop()
