"""The project's processes as a test starts them: stderr collected, stopped at the end."""

from __future__ import annotations

from pathlib import Path

from conftest import ROOT, exe

from exoctl.app.rig import Child
from support.bus import BusUnderTest

MOTORSIM_CONFIG = ROOT / "config" / "motorsim.toml"


class Proc(Child):
    """A child process of a test: the rig's (its output collected), started from the project's folder."""

    def __init__(self, args: list[str], env: dict[str, str], cwd: Path = ROOT) -> None:
        super().__init__(args, env, cwd)

    def stop(self, timeout_s: float = 10.0) -> int:
        return super().stop(timeout_s)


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
