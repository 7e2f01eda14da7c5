"""The tests' rig writes its own config overlays (tests/support/rig.py): they must load as
exoctld loads them on every host the suite runs on, one CPU (vcan-vm) and several."""

from __future__ import annotations

from pathlib import Path

import pytest

from exoctl.config.settings import load_config
from firmware_sim.config import load_motorsim_config


@pytest.mark.parametrize("cpus", [1, 2, 8])
def test_the_rigs_overlays_load_on_one_cpu_and_on_many(tmp_path: Path, monkeypatch, cpus: int) -> None:
    import support.rig as rig_module
    from support.bus import BusUnderTest

    monkeypatch.setattr(rig_module.os, "cpu_count", lambda: cpus)
    monkeypatch.setattr(rig_module, "rig_cpu", lambda: None if cpus == 1 else cpus - 1)
    rig = rig_module.Rig(BusUnderTest.make("udp"), tmp_path)
    cfg = load_config(rig.config_paths())
    assert (cfg.gait.start_s, cfg.gait.stop_s) == (1.0, 1.0)
    assert cfg.telemetry.decimation == (5 if cpus == 1 else 1) and cfg.telemetry.log_dir == str(tmp_path / "logs")
    assert cfg.loop.period_us == (rig_module.SINGLE_CPU_PERIOD_US if cpus == 1 else 1000)
    root = Path(rig_module.ROOT) / "config"
    sim = load_motorsim_config(
        [str(root / "motorsim.toml"), str(root / "shared-host-motorsim.toml"), str(rig.sim_overlay)]
    )
    assert (sim.plant.plant_dt_s == 0.001) == (cpus == 1)  # one CPU: the 1 kHz plant
