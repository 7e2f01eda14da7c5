"""The project's processes as a test starts them: stderr collected, stopped at the end."""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from pathlib import Path

from conftest import ROOT, exe

from support.bus import BusUnderTest

MOTORSIM_CONFIG = ROOT / "config" / "motorsim.toml"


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
