"""The drivers' torque scale (issue 31): the fit against the leg's model, the overlay it
writes, the observer on the calibrated torque, and `exoctl calibrate torque` on the real
processes' record of a walk with the leg free."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, ROOT, exe

from exoctl.config.settings import load_config
from exoctl.core.calibration import applied_torque, fit_torque
from exoctl.core.friction import Friction
from exoctl.core.model import NAMED_PARAMS, LegModel
from exoctl.core.modes import Request
from exoctl.core.spec import ConfigError

JOINTS = ("hip", "knee")


def slow_walk(seconds: float = 20.0, rate_hz: float = 1000.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(0.0, seconds, 1.0 / rate_hz)
    q = np.column_stack([0.4 * np.sin(0.22 * t) + 0.1, 0.6 * (1 - np.cos(0.31 * t))])
    dq = np.column_stack([0.4 * 0.22 * np.cos(0.22 * t), 0.6 * 0.31 * np.sin(0.31 * t)])
    return t, q, dq


@pytest.mark.every_python
def test_the_fit_finds_the_drivers_factor_and_offset_and_refuses_what_it_cannot_trust() -> None:
    model = LegModel(NAMED_PARAMS["exo"])
    t, q, dq = slow_walk()
    rng = np.random.default_rng(3)
    ddq = np.gradient(dq, t, axis=0)
    applied = applied_torque(model, Friction(), q, dq, ddq)
    lsb = 36.0 / 4095  # the reply's 12-bit torque over ±18 N·m
    reported = np.floor((0.6 * applied + np.array([0.05, -0.02])) / lsb) * lsb + rng.normal(0, 0.01, applied.shape)
    use = np.ones(len(t), dtype=bool)
    fits = fit_torque(JOINTS, model, Friction(), t, q, dq, reported, use)
    for f, offset in zip(fits, (0.05, -0.02)):
        assert f.report_factor == pytest.approx(0.6, rel=0.01) and f.factor_ci < 0.005, f
        assert abs(f.report_offset_nm - offset) < 0.01 and f.r2 > 0.99 and f.problem() is None, f
    # a patient's push (not the leg's dynamics) in the reports: R² falls, refused naming why
    pushed = reported + np.column_stack([2.0 * np.sin(1.3 * t), 1.5 * np.sin(0.9 * t + 1.0)])
    problem = fit_torque(JOINTS, model, Friction(), t, q, dq, pushed, use)[0].problem()
    assert problem is not None and problem.startswith("hip: the reported torque does not follow"), problem
    # a leg held at one pose: nothing to scale against
    still_q = np.tile([0.02, 0.05], (len(t), 1))
    still = fit_torque(JOINTS, model, Friction(), t, still_q, 0 * dq, 0.6 * applied[:1].repeat(len(t), 0), use)
    assert "varied only" in (still[0].problem() or ""), still[0]
    assert "usable cycles" in (
        fit_torque(JOINTS, model, Friction(), t, q, dq, reported, use & (t < 0.05))[0].problem() or ""
    )


@pytest.mark.every_python
def test_a_calibration_names_a_joint_of_the_robot_and_a_positive_factor(tmp_path: Path) -> None:
    overlay = tmp_path / "cal.toml"
    overlay.write_text('[calibration.torque.knee]\nreport_factor = 0.6\nreport_offset_nm = 0.02\nfitted = "t"\n')
    cfg = load_config([CONFIG, overlay])
    assert cfg.torque_scale() == {"knee": (0.6, 0.02)}
    for body, says in (
        ("[calibration.torque.ankle]\nreport_factor = 0.6\n", "ankle is no joint of this robot (have: hip, knee)"),
        ("[calibration.torque.hip]\nreport_factor = 0\n", "calibration.torque.hip.report_factor: must be > 0.05"),
    ):
        overlay.write_text(body)
        with pytest.raises(ConfigError) as exc:
            load_config([CONFIG, overlay])
        assert says in str(exc.value) and "\n" not in str(exc.value), exc.value


def estimate_rmse(tmp_path: Path, sim_sets: list[str], overlay: str = "") -> np.ndarray:
    """An in-process walk with the paper's patient: the estimate's RMSE against the truth, per joint."""
    from firmware_sim.inproc import InProcessRig

    paths = [CONFIG]
    if overlay:
        paths.append(tmp_path / "overlay.toml")
        paths[-1].write_text(overlay)
    rig = InProcessRig(load_config(paths), ["patient.scenario=paper-eq33", *sim_sets])
    rig.handshake()
    tr = rig.run(10.0, {0.0: [Request("start", None, "test", 1)]})
    valid = tr.array("valid")
    err = tr.array("tau_hat")[valid] - tr.array("truth_tau")[valid]
    return np.sqrt(np.mean(err**2, axis=0))


@pytest.mark.slow
def test_the_observer_on_the_calibrated_torque_estimates_as_on_exact_drivers(tmp_path: Path) -> None:
    """Drivers that report 0.6× what they apply: uncalibrated, the estimate is off by the
    missing 40 % of the motors' torque; with the calibration, within 1.2× of exact drivers'."""
    exact = estimate_rmse(tmp_path, [])
    scaled = ["driver.report_factor=0.6"]
    uncalibrated = estimate_rmse(tmp_path, scaled)
    cal = "[calibration.torque.hip]\nreport_factor = 0.6\n[calibration.torque.knee]\nreport_factor = 0.6\n"
    calibrated = estimate_rmse(tmp_path, scaled, cal)
    assert (uncalibrated > 5 * exact).all(), (uncalibrated, exact)
    assert (calibrated < 1.2 * exact).all(), (calibrated, exact)


def calibrate(rig, out: Path, *more: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [exe("exoctl"), "--config", str(CONFIG), "calibrate", "torque", str(rig.mcap), "--out", str(out), *more],
        capture_output=True,
        text=True,
        timeout=rig.patience_s(120.0),
    )


@pytest.mark.slow
def test_calibrate_torque_fits_the_drivers_factor_from_a_walk_with_the_leg_free(rig, tmp_path: Path) -> None:
    """The emulated drivers as real ones (config/motorsim-real-drivers.toml: they report 0.6×
    the torque they apply, answer nothing out of motor mode but the enter frame); a 12 s walk
    with nobody on the leg, then `exoctl calibrate torque` on exoctld's record: each joint's
    factor within 3 % of 0.6, the overlay loads, and says so."""
    rig.start_motorsim("patient.scenario=none", configs=(ROOT / "config" / "motorsim-real-drivers.toml",))
    d = rig.start_daemon("--autostart", "--duration", "12")
    assert d.wait_exit(60) == 0, d.stderr
    out = tmp_path / "torque.toml"
    r = calibrate(rig, out, "--json")
    assert r.returncode == 0, r.stderr
    fits = {f["joint"]: f for f in json.loads(r.stdout)["joints"]}
    for joint in JOINTS:
        assert fits[joint]["report_factor"] == pytest.approx(0.6, rel=0.03), fits[joint]
        assert fits[joint]["r2"] > 0.97 and math.isfinite(fits[joint]["factor_ci"]), fits[joint]
    scale = load_config([CONFIG, out]).torque_scale()
    assert scale["hip"][0] == pytest.approx(fits["hip"]["report_factor"], rel=1e-5)


@pytest.mark.slow
def test_calibrate_torque_refuses_a_record_with_a_patient_in_it_and_writes_nothing(rig, tmp_path: Path) -> None:
    rig.start_motorsim("patient.scenario=paper-eq33", "driver.report_factor=0.6")
    d = rig.start_daemon("--autostart", "--patient", "P-CAL-1", "--duration", "4")
    assert d.wait_exit(60) == 0, d.stderr
    out = tmp_path / "torque.toml"
    r = calibrate(rig, out)
    assert r.returncode == 1 and not out.exists(), (r.returncode, r.stdout)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "a patient (P-CAL-1) walked in this record" in lines[0], r.stderr
