#!/usr/bin/env python3
"""Set up the project's virtual environment and run the main job or the tests.

    python3 tools/dev.py demo [exoctl demo options]   # motor emulator + daemon + report
    python3 tools/dev.py test [pytest options]        # ruff, mypy, the test suite (and SocketCAN via vcan-vm)

Needs nothing but Python 3.11+: it creates `.venv/` beside this repository's
pyproject.toml and installs the project (editable, with its test extras) there,
again whenever pyproject.toml changes.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / ".venv"
BIN = VENV / "bin"
STAMP = VENV / ".exoctl-installed"


def _say(msg: str) -> None:
    print(f"[dev] {msg}", file=sys.stderr, flush=True)


def ensure_venv() -> Path:
    """The venv's python, with the project installed (re-installed when pyproject changes)."""
    if sys.version_info < (3, 11):  # noqa: UP036 (a user may run it with an older python3)
        sys.exit(f"[dev] Python 3.11 or newer is needed, this is {sys.version.split()[0]}")
    python = BIN / "python"
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if python.exists() and STAMP.exists() and STAMP.read_text().strip() == digest:
        return python
    if not python.exists():
        _say(f"creating {VENV}")
        venv.EnvBuilder(with_pip=True, clear=False).create(VENV)
    _say("installing exoctl and its dependencies (pip install -e '.[test]')")
    subprocess.run(
        [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-e", f"{ROOT}[test]"],
        check=True,
        cwd=ROOT,
    )
    STAMP.write_text(digest + "\n")
    return python


def find_vcan_vm() -> str | None:
    """The workplace's vcan-vm tool: $VCAN_VM, on PATH, or shared/tools/vcan-vm in a folder above the repo."""
    candidates = [os.environ.get("VCAN_VM"), shutil.which("vcan-vm")]
    candidates += [str(d / "shared" / "tools" / "vcan-vm") for d in ROOT.parents]
    for c in candidates:
        if c and os.access(c, os.X_OK):
            return c
    return None


LINTED = ["src", "firmware_sim", "tests", "bench", "tools", "docs", "config"]


def run_checks(python: Path) -> int:
    """ruff (lint and format) and mypy, as configured in pyproject.toml."""
    for what, cmd in (
        ("ruff check", ["-m", "ruff", "check", *LINTED]),
        ("ruff format --check", ["-m", "ruff", "format", "--check", "--quiet", *LINTED]),
        ("mypy", ["-m", "mypy"]),
    ):
        _say(what)
        rc = subprocess.run([str(python), *cmd], cwd=ROOT).returncode
        if rc != 0:
            _say(f"{what} failed (exit {rc})")
            return rc
    return 0


def run_tests(python: Path, extra: list[str]) -> int:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if not os.environ.get("EXOCTL_SKIP_CHECKS"):
        rc = run_checks(python)
        if rc != 0:
            return rc
    rc = subprocess.run([str(python), "-m", "pytest", *extra], cwd=ROOT, env=env).returncode
    if rc != 0:
        return rc
    if os.environ.get("EXOCTL_SKIP_VCAN_VM"):
        _say("EXOCTL_SKIP_VCAN_VM set: SocketCAN tests not run in a guest kernel")
        return 0
    if Path("/sys/class/net/vcan0").exists():
        return 0  # this kernel has vcan0: the socketcan tests already ran above
    vm = find_vcan_vm()
    if vm is None:
        _say("no vcan-vm here: SocketCAN tests were skipped")
        return 0
    probe = subprocess.run([vm, "--", "true"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    if probe.returncode != 0:
        _say(f"vcan-vm cannot run on this machine (exit {probe.returncode}): SocketCAN tests were skipped")
        return 0
    _say("running the SocketCAN tests on a real vcan0 inside vcan-vm")
    return subprocess.run(
        [
            vm,
            "--timeout",
            "1500",
            "--",
            str(python),
            "-m",
            "pytest",
            "-m",
            "socketcan",
            "-p",
            "no:cacheprovider",
            *extra,
        ],
        cwd=ROOT,
        env=env,
    ).returncode


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("demo", "test", "setup"):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    python = ensure_venv()
    what, rest = argv[0], argv[1:]
    if what == "setup":
        return 0
    if what == "test":
        return run_tests(python, rest)
    return subprocess.run([str(BIN / "exoctl"), "demo", *rest], cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
