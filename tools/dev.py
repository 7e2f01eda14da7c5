#!/usr/bin/env python3
"""Set up the project's virtual environment and run the main job or the tests.

    python3 tools/dev.py demo [exoctl demo options]   # motor emulator + daemon + report (2 km/h)
    python3 tools/dev.py test [pytest options]        # ruff, mypy, the test suite (and SocketCAN via vcan-vm)

Needs nothing but Python 3.11+: it creates `.venv/` beside this repository's
pyproject.toml and installs the project (editable, with its test extras) there,
again whenever pyproject.toml changes.

`test` then runs the fast tier and the tests marked every_python (the e-stop end to end)
on each other Python on this machine that pyproject.toml says is supported (Debian's
/usr/bin/python3, python3.X on PATH, pyenv's), each in its own `.venv-<version>/`:
a bug that only one Python shows is still a bug. EXOCTL_PYTHONS=/path/a:/path/b names
them instead; EXOCTL_SKIP_OTHER_PYTHONS=1 skips them.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / ".venv"
BIN = VENV / "bin"
STAMP = VENV / ".exoctl-installed"


def _say(msg: str) -> None:
    print(f"[dev] {msg}", file=sys.stderr, flush=True)


def ensure_venv(base: str | None = None, folder: Path = VENV) -> Path:
    """The venv's python, with the project installed (re-installed when pyproject changes);
    made with this Python, or with the interpreter `base`."""
    if sys.version_info < (3, 11):  # noqa: UP036 (a user may run it with an older python3)
        sys.exit(f"[dev] Python 3.11 or newer is needed, this is {sys.version.split()[0]}")
    python = folder / "bin" / "python"
    stamp = folder / STAMP.name
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if python.exists() and stamp.exists() and stamp.read_text().strip() == digest:
        return python
    if not python.exists():
        _say(f"creating {folder}" + (f" with {base}" if base else ""))
        if base is None:
            venv.EnvBuilder(with_pip=True, clear=False).create(folder)
        else:
            subprocess.run([base, "-m", "venv", str(folder)], check=True)
    _say(f"installing exoctl and its dependencies in {folder.name} (pip install -e '.[test]')")
    subprocess.run(
        [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-e", f"{ROOT}[test]"],
        check=True,
        cwd=ROOT,
    )
    stamp.write_text(digest + "\n")
    return python


IN_PROCESS = "not hil"  # no process of ours, no bus (conftest.py marks `hil` from the fixtures)
HIL = "hil"
EVERY_PYTHON = "(not hil and not slow) or every_python"  # what runs again on each other Python


def supported_minors() -> set[str]:
    """The Python versions (3.X) pyproject.toml's classifiers name."""
    import re

    text = (ROOT / "pyproject.toml").read_text()
    return set(re.findall(r'"Programming Language :: Python :: (3\.\d+)"', text))


def other_pythons(main: Path) -> list[tuple[str, str]]:
    """(version, interpreter) of each supported Python here other than the main venv's."""
    listed = os.environ.get("EXOCTL_PYTHONS")
    if listed:
        candidates = [c for c in listed.split(os.pathsep) if c]
    else:
        candidates = ["/usr/bin/python3"]
        candidates += [shutil.which(f"python{m}") or "" for m in sorted(supported_minors())]
        pyenv = Path(os.environ.get("PYENV_ROOT", Path.home() / ".pyenv")) / "versions"
        candidates += sorted(str(p) for p in pyenv.glob("3.*/bin/python3")) if pyenv.is_dir() else []
    ask = "import sys; print('%d.%d.%d' % sys.version_info[:3])"
    found: dict[str, str] = {}
    main_version = subprocess.run([str(main), "-c", ask], capture_output=True, text=True).stdout.strip()
    for c in candidates:
        if not c or not os.access(c, os.X_OK):
            continue
        r = subprocess.run([c, "-c", ask], capture_output=True, text=True)
        version = r.stdout.strip()
        if r.returncode != 0 or version == main_version or version in found:
            continue
        if version.rpartition(".")[0] in supported_minors():
            found[version] = c
    return sorted(found.items())


def run_other_pythons(main: Path) -> int:
    """The fast tier and the every_python tests on each other supported Python here."""
    if os.environ.get("EXOCTL_SKIP_OTHER_PYTHONS"):
        _say("EXOCTL_SKIP_OTHER_PYTHONS set: only the main venv's Python was tested")
        return 0
    others = other_pythons(main)
    if not others:
        _say("no other supported Python on this machine")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for version, base in others:
        python = ensure_venv(base, ROOT / f".venv-{version}")
        env["PATH"] = f"{python.parent}{os.pathsep}{os.environ.get('PATH', '')}"
        _say(f"Python {version} ({base}): the fast tier and the e-stop end to end")
        rc = subprocess.run(
            [str(python), "-m", "pytest", "-m", EVERY_PYTHON, "-p", "no:cacheprovider", "-q"],
            cwd=ROOT,
            env=env,
        ).returncode
        if rc != 0:
            _say(f"Python {version} ({base}) failed (exit {rc})")
            return rc
    return 0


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


def run_host_suite(python: Path, env: dict[str, str]) -> int:
    """Every in-process test (the fast tier and the slow in-process ones) on two workers: they
    take no CPU of a rig's; then the real processes one at a time (a rig's loop needs a CPU of
    its own, and two rigs would put two loops on one)."""
    for what, args in (
        (
            "the in-process tests (-m 'not hil': the fast tier and the slow ones), two workers",
            ["-m", IN_PROCESS, "-n", "2", "--dist", "worksteal"],
        ),
        ("the real processes (-m hil), one at a time", ["-m", HIL]),
    ):
        _say(what)
        t0 = time.monotonic()
        rc = subprocess.run([str(python), "-m", "pytest", *args], cwd=ROOT, env=env).returncode
        _say(f"{what}: exit {rc} in {time.monotonic() - t0:.1f} s")
        if rc != 0:
            return rc
    return 0


def run_tests(python: Path, extra: list[str]) -> int:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if not os.environ.get("EXOCTL_SKIP_CHECKS"):
        rc = run_checks(python)
        if rc != 0:
            return rc
    if extra:  # the tests asked for, as asked
        rc = subprocess.run([str(python), "-m", "pytest", *extra], cwd=ROOT, env=env).returncode
    else:
        rc = run_host_suite(python, env)
    if rc != 0:
        return rc
    rc = run_other_pythons(python)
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
    return subprocess.run([str(BIN / "exoctl"), "demo", *demo_args(rest)], cwd=ROOT).returncode


def demo_args(rest: list[str]) -> list[str]:
    """The main job walks as a patient walks, a healthy adult's stride at 2 km/h, unless the
    options name a gait (`--gait paper`: the paper's eq. 31, whose 29 s cycle is longer
    than the demo)."""
    if any(a == "--gait" or a.startswith("--gait=") for a in rest):
        return rest
    speed = [] if any(a == "--speed" or a.startswith("--speed=") for a in rest) else ["--speed", "2"]
    return ["--gait", "normal", *speed, *rest]


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
