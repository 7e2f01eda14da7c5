"""`exoctl demo`'s ways to show a realistic setup in one command: --motorsim-set KEY=VALUE to
the emulator, --config FILE on top of the daemon's; bad ones refused in one line, nothing run."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from conftest import CONFIG, exe


def demo(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [exe("exoctl"), "--config", str(CONFIG), "demo", "--out", str(tmp_path / "out"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=120)


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (("--motorsim-set", "driver.report_factor"), "driver.report_factor"),
        (("--motorsim-set", "=0.6"), "=0.6"),
        (("--config", "missing.toml"), "missing.toml: no such config file"),
    ],
    ids=["no value", "no key", "no file"],
)
def test_a_bad_option_is_one_line_and_nothing_runs(tmp_path: Path, args: tuple[str, ...], said: str) -> None:
    r = demo(tmp_path, *args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and said in lines[0], r.stderr
    assert not (tmp_path / "out").exists()


def test_a_bad_overlay_is_refused_as_exoctld_would_refuse_it(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[admittance]\nkd = [100.0, -5.0]\n")
    r = demo(tmp_path, "--config", str(bad))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].endswith(f"{bad}: admittance.kd[1]: must be > 0, got -5.0"), r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_key_the_emulator_does_not_know_is_its_one_line_and_the_daemon_never_starts(tmp_path: Path) -> None:
    r = demo(tmp_path, "--motorsim-set", "driver.report_factr=0.6", "--duration", "8", "--no-shared-host")
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert "driver.report_factr" in last and "exo-motorsim" in last, r.stderr
    assert "starting exoctld" not in r.stderr and not (tmp_path / "out" / "exoctld.mcap").exists()
