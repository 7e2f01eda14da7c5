"""Whether the loop holds its configured rate, walked offline as the bus runs it (the reply a
cycle old, the MIT codec): what exoctld (below 1 kHz) and `exoctl config check` refuse, and what
the study's rate axis predicts."""

from __future__ import annotations

import subprocess

import pytest
from conftest import CONFIG, exe

from exoctl.config.settings import load_config
from exoctl.sim.offline import SimSettings
from exoctl.sim.stability import loop_checks, rate_refusal
from exoctl.sim.study import Task, run_task

LIGHT_250 = "[loop]\nperiod_us = 4000\n"


def test_the_light_leg_does_not_hold_250_hz_and_winters_does(tmp_path) -> None:
    (one,) = loop_checks(load_config(CONFIG))
    assert one.rate_hz == 1000.0 and one.fault is None and max(one.velocity_of_limit) < 0.3
    slow = tmp_path / "250.toml"
    slow.write_text(LIGHT_250)
    why = rate_refusal(load_config([CONFIG, slow]))
    assert why is not None and "\n" not in why
    assert why.startswith("loop rate: 250 Hz does not hold the leg (exo)") and "velocity knee" in why, why
    heavy = tmp_path / "w250.toml"
    heavy.write_text('[model]\nparams = "winter"\n' + LIGHT_250)
    assert rate_refusal(load_config([CONFIG, heavy])) is None  # the leg with the patient in it holds


@pytest.mark.slow
def test_the_studys_rate_axis_predicts_what_the_bus_does() -> None:
    """Its 250 Hz point breaks a limit for the light leg (the bus's walk faulted ~6 s in); 500 Hz
    and 1 kHz hold."""
    cfg = load_config(CONFIG)
    base = SimSettings.from_config(cfg, duration_s=8.0)
    got = {hz: run_task(Task("rate_hz", hz, "paper-tracking", "asmc", None), base)[0] for hz in (250.0, 500.0, 1000.0)}
    assert got[250.0]["would_fault"] and got[250.0]["would_fault"].startswith("velocity knee")
    assert got[500.0]["would_fault"] is None and got[1000.0]["would_fault"] is None


def test_exoctld_refuses_a_rate_its_leg_cannot_hold_before_its_bus(tmp_path) -> None:
    slow = tmp_path / "250.toml"
    slow.write_text(LIGHT_250)
    r = subprocess.run(
        [exe("exoctld"), "--config", str(CONFIG), "--config", str(slow), "--no-zenoh", "--no-mcap"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "exoctld: loop rate: 250 Hz does not hold" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    check = subprocess.run(
        [exe("exoctl"), "config", "check", "--config", str(CONFIG), "--config", str(slow)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert check.returncode == 2 and "loop rate: 250 Hz" in check.stderr
    assert "loop at 250 Hz, the leg walked offline" in check.stdout and "velocity knee" in check.stdout
