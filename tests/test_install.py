"""A plain (not editable) install works from any folder, with the shipped configs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_plain_install_runs_from_an_empty_folder_with_its_shipped_configs(tmp_path: Path) -> None:
    target = tmp_path / "site"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--target",
            str(target),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if r.returncode != 0 and "No module named" in r.stderr:
        pytest.skip(f"cannot build here: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("EXOCTL_CONFIG", "EXO_MOTORSIM_CONFIG")}
    env["PYTHONPATH"] = str(target)

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, *args], cwd=empty, env=env, capture_output=True, text=True, timeout=120)

    where = run("-c", "import exoctl, exoctl.config.files as f; print(exoctl.__file__); print(f.shipped_dir())")
    assert where.returncode == 0, where.stderr
    pkg, shipped = where.stdout.split()
    assert (
        pkg.startswith(str(target)) and Path(shipped, "exo.toml").is_file() and Path(shipped, "motorsim.toml").is_file()
    )
    sim = run("-m", "exoctl.app.cli", "sim", "--scenario", "paper-observer", "--duration", "1", "--no-figures")
    assert sim.returncode == 0, sim.stderr
    assert (empty / "out" / "sim-paper-observer-exo" / "metrics.json").is_file()
    init = run("-m", "exoctl.app.cli", "config", "init", "site-config")
    assert init.returncode == 0, init.stderr
    check = run(
        "-c", "from exoctl.config.settings import load_config as l; print(l('site-config/exo.toml').loop.period_us)"
    )
    assert check.stdout.strip() == "1000", check.stderr
    again = run("-m", "exoctl.app.cli", "config", "init", "site-config")
    assert again.returncode == 2 and "already has" in again.stderr
