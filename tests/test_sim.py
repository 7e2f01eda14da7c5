"""The offline simulator reproduces the paper's results (Table 1, Figs. 3-9) in kind."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from conftest import exe

from exoctl.core.model import EXO_PARAMS, WINTER_PARAMS
from exoctl.core.patient import PaperEq32, PaperEq33
from exoctl.sim.offline import SimSettings, paper_observer, paper_tracking, simulate


@pytest.mark.slow
def test_plant_step_is_accurate() -> None:
    """0.5 ms RK4 (the default) against 0.05 ms on the closed loop with eq. 33 torques.

    The patient's torque is held at each sub-step's midpoint (so that eq. 32's held
    noise lands in its own sample), which makes the error second order: 2e-6 rad at
    0.5 ms, 0.2 % of ASMC's tracking RMSE."""
    coarse = simulate(SimSettings(EXO_PARAMS, duration_s=8.0, plant_dt_s=5e-4), PaperEq33(), "asmc", ("sheso",), True)
    fine = simulate(SimSettings(EXO_PARAMS, duration_s=8.0, plant_dt_s=5e-5), PaperEq33(), "asmc", ("sheso",), True)
    assert np.max(np.abs(coarse.q - fine.q)) < 1e-5
    assert np.max(np.abs(coarse.estimates_nm["sheso"] - fine.estimates_nm["sheso"])) < 1e-5


def test_eq32_noise_is_seeded_held_and_sparse() -> None:
    a, b = PaperEq32(seed=3), PaperEq32(seed=3)
    ts = np.arange(0.0, 20.0, 1e-3)
    va = np.array([a(float(t), None, None)[0] - 3 * np.cos(2 * t) for t in ts])
    vb = np.array([b(float(t) + 4e-4, None, None)[0] - 3 * np.cos(2 * (t + 4e-4)) for t in ts])
    assert np.allclose(va, vb)  # held over each 1 ms sample, same seed → same draw
    frac = np.mean(va != 0.0)
    assert 0.08 < frac < 0.12  # U > 0.9
    assert np.std(va[va != 0.0]) == pytest.approx(0.8, rel=0.1)
    assert a(1.0, None, None)[1] == 0.0  # hip only


@pytest.fixture(scope="module")
def observer_exo():
    return paper_observer(SimSettings(EXO_PARAMS))[0]


@pytest.mark.slow
def test_paper_observer_reproduces_table1_for_the_exo_set(observer_exo) -> None:
    eso, sheso = observer_exo["observers"]["eso"], observer_exo["observers"]["sheso"]
    assert sheso["mae"] <= 0.4 * eso["mae"]
    assert sheso["iae"] <= 0.4 * eso["iae"]
    assert sheso["rmse"] <= 0.6 * eso["rmse"]
    # the SHESO column is reproducible: paper MAE 0.1414, RMSE 0.2817, MAXAE 3.0, IAE 2.8
    assert sheso["mae"] == pytest.approx(0.1414, rel=0.05)
    assert sheso["rmse"] == pytest.approx(0.2817, rel=0.05)
    assert sheso["maxae"] == pytest.approx(3.0, abs=1e-6)  # the initial error, x̂3(0) = 0
    assert sheso["iae"] == pytest.approx(2.8, rel=0.05)


@pytest.mark.slow
def test_paper_observer_with_the_winter_set() -> None:
    m = paper_observer(SimSettings(WINTER_PARAMS))[0]
    eso, sheso = m["observers"]["eso"], m["observers"]["sheso"]
    assert sheso["mae"] <= 0.75 * eso["mae"]
    assert sheso["rmse"] <= 0.75 * eso["rmse"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_table1_ratios_hold_for_other_seeds(seed: int) -> None:
    m = paper_observer(SimSettings(EXO_PARAMS, seed=seed))[0]
    eso, sheso = m["observers"]["eso"], m["observers"]["sheso"]
    assert sheso["mae"] <= 0.4 * eso["mae"] and sheso["rmse"] <= 0.6 * eso["rmse"]


@pytest.mark.slow
def test_paper_tracking_asmc_beats_smc_and_sheso_estimates_eq33() -> None:
    m, records = paper_tracking(SimSettings(EXO_PARAMS))
    asmc, smc = m["controllers"]["asmc"], m["controllers"]["smc"]
    for j in (0, 1):
        assert asmc["tracking_rmse_rad"][j] < smc["tracking_rmse_rad"][j]
        assert asmc["estimation_rmse_nm"][j] < 0.1  # "well under 0.2 N·m"
    # admittance really reshaped the gait: q_r departs from q_d by about τ/K_d
    rec = records["asmc"]
    dev = np.abs(rec.q_r - rec.q_d)
    assert dev[rec.t_s < 5.0].max() < 1e-6  # no torque: q_r = q_d
    assert dev[rec.t_s > 6.0].max() > 0.02


def run_cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([exe("exoctl"), *args], capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.mark.slow
def test_cli_writes_the_metrics_contract_and_figures(tmp_path) -> None:
    out = tmp_path / "obs"
    r = run_cli("sim", "--scenario", "paper-observer", "--duration", "3", "--seed", "5", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert json.loads(r.stdout) == m
    assert m["scenario"] == "paper-observer" and m["duration_s"] == 3.0 and m["control_dt_s"] == 0.001
    assert m["joint"] == "hip"
    for obs in ("eso", "sheso"):
        assert set(m["observers"][obs]) >= {"mae", "rmse", "maxae", "iae"}
        assert all(isinstance(v, float) for v in m["observers"][obs].values())
    assert (out / "fig3_estimation_error_hip.png").stat().st_size > 10_000

    out = tmp_path / "trk"
    r = run_cli("sim", "--scenario", "paper-tracking", "--duration", "6", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "ASMC" in r.stdout and "SMC" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    for name in ("asmc", "smc"):
        for key in ("tracking_rmse_rad", "tracking_max_rad"):
            assert len(m["controllers"][name][key]) == 2
    assert len(m["controllers"]["asmc"]["estimation_rmse_nm"]) == 2
    assert sorted(p.name for p in out.glob("fig*.png")) == [
        "fig4_torque_estimate_hip.png",
        "fig5_torque_estimate_knee.png",
        "fig6_tracking_hip.png",
        "fig7_tracking_knee.png",
        "fig8_tracking_error_hip.png",
        "fig9_tracking_error_knee.png",
    ]


@pytest.mark.parametrize(
    "args, needle",
    [
        (("--params", "nope"), "no parameter set 'nope'"),
        (("--duration", "-1"), "duration_s must be finite and positive"),
        (("--control-dt", "0"), "control_dt_s"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, args, needle) -> None:
    r = run_cli("sim", "--scenario", "paper-observer", "--out", str(tmp_path), *args)
    assert r.returncode == 2
    assert needle in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "metrics.json").exists()


def test_cli_broken_config_is_refused(tmp_path) -> None:
    bad = tmp_path / "exo.toml"
    bad.write_text("[admittance]\nkd = [100.0, -5.0]\n")
    r = run_cli("--config", str(bad), "sim", "--scenario", "paper-observer", "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "admittance.kd[1]: must be > 0" in r.stderr


def test_the_wire_keeps_the_sending_order_whatever_each_frames_delay() -> None:
    from exoctl.sim.wire_delay import DelayLine

    wire: DelayLine[str] = DelayLine()
    assert wire.send("a", 5.0) == 5.0
    assert wire.send("b", 3.0) == 5.0  # sent later with a shorter delay: it waits behind "a"
    assert wire.send("c", 9.0) == 9.0
    assert wire.take(4.9) is None and len(wire) == 3
    assert list(wire.arrived(9.0, inclusive=False)) == [(5.0, "a"), (5.0, "b")]
    assert wire.take(9.0) == "c" and len(wire) == 0
