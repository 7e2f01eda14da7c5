"""The emulator's patients who walk with the exoskeleton: passive (supplies nothing), active (a
fraction α of their leg's own dynamics, rising over a session as a recovering patient's would),
resisting (a spastic knee). Judged on the loop's cycle against the emulated drivers and leg
(in-process), with the daemon's own estimate and the sent torque."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIG

from exoctl.config.settings import load_config
from exoctl.core.model import NAMED_PARAMS, LegModel
from exoctl.core.patient import Active, Resisting, make_patient
from exoctl.engine.cycle import Request
from exoctl.record.score import patient_work_j
from firmware_sim.inproc import InProcessRig


def walk(tmp_path, *sim_sets: str, seconds: float = 10.0) -> dict[str, np.ndarray]:
    gait = tmp_path / "normal.toml"
    gait.write_text('[gait]\nkind = "normal"\nspeed_kmh = 2.0\nstart_s = 1.0\n')
    rig = InProcessRig(load_config([CONFIG, gait]), list(sim_sets))
    rig.handshake()
    rig.run(seconds, {0.0: [Request("start", None, "test", 1)]})
    t = rig.trace.array("t_s")
    out = {k: rig.trace.array(k) for k in ("tau_sent", "tau_hat", "truth_tau", "dq", "q", "q_r")}
    out["mode"] = np.array(rig.trace.rows["mode"])
    out["t"] = t
    out["late"] = t > 4.0  # on the gait, the patient acting (from 3 s of the session)
    return out


@pytest.mark.slow
def test_an_active_patient_carries_their_part_and_the_estimate_and_participation_say_so(tmp_path) -> None:
    passive = walk(tmp_path, "patient.scenario=passive")
    active = walk(tmp_path, "patient.scenario=active", 'patient.options={"alpha": 0.5, "start_s": 3.0}')
    for run in (passive, active):
        assert "fault" not in set(run["mode"])
    w = active["late"]
    rms = lambda x: np.sqrt(np.mean(x**2, axis=0))  # noqa: E731
    # the exoskeleton gives about half of what it gave the passive patient's leg
    ratio = rms(active["tau_sent"][w]) / rms(passive["tau_sent"][passive["late"]])
    assert (ratio > 0.35).all() and (ratio < 0.65).all(), ratio
    # the daemon's estimate follows the patient's true torque, and their work is positive
    err = rms(active["tau_hat"][w] - active["truth_tau"][w]) / rms(active["truth_tau"][w])
    assert (err < 0.35).all(), err
    # what the daemon estimates the patient carried, against what the leg took with no one in it:
    # about α (their net work over a stride is ~0: the leg's inverse dynamics are lossless)
    share = rms(active["tau_hat"][w]) / rms(passive["tau_sent"][passive["late"]])
    assert (share > 0.35).all() and (share < 0.65).all(), share
    assert np.sqrt(np.mean((active["q_r"][w] - active["q"][w]) ** 2, axis=0)).max() < 0.01


@pytest.mark.slow
def test_a_resisting_knee_shows_as_negative_work_and_more_knee_torque(tmp_path) -> None:
    passive = walk(tmp_path, "patient.scenario=passive")
    resisting = walk(tmp_path, "patient.scenario=resisting", 'patient.options={"start_s": 3.0}')
    assert "fault" not in set(resisting["mode"])
    w = resisting["late"]
    work = patient_work_j(resisting["tau_hat"], resisting["dq"], resisting["t"], w)
    assert work[1] < -0.5 and abs(work[0]) < 0.3 * abs(work[1]), work  # the knee resists, the hip is free
    knee = lambda r: np.sqrt(np.mean(r["tau_sent"][r["late"], 1] ** 2))  # noqa: E731
    assert knee(resisting) > 1.3 * knee(passive)


def test_alpha_rises_over_the_session_to_its_ceiling() -> None:
    p = Active(LegModel(NAMED_PARAMS["exo"]), alpha=0.2, alpha_per_min=0.1, alpha_max=0.5, start_s=5.0)
    assert p.alpha_at(0.0) == 0.2 and p.alpha_at(5.0 + 60.0) == pytest.approx(0.3)
    assert p.alpha_at(5.0 + 3600.0) == 0.5


def test_an_active_patient_supplies_alpha_of_the_legs_dynamics() -> None:
    leg = LegModel(NAMED_PARAMS["winter"])
    p = Active(leg, alpha=0.4, start_s=0.0, activation_s=1e-9)  # no activation lag: exactly α of it
    q, dq0, dq1, dt = (0.3, 0.6), (1.0, -2.0), (1.01, -1.98), 1e-3
    assert p(0.0, q, dq0) == (0.0, 0.0)  # no acceleration known from one call
    tau = p(dt, q, dq1)
    full = leg.reference_torque(*q, *dq1, *dq1, 10.0, 20.0)
    assert tau == pytest.approx((0.4 * full[0], 0.4 * full[1]), rel=1e-6)
    assert p(1.0, q, dq1) == tau  # across a pause of the host: held, no acceleration from it
    # through the muscles' activation (40 ms): a steady need is reached, first order
    lagged = Active(leg, alpha=0.4, start_s=0.0)
    steady = leg.reference_torque(*q, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # held still: gravity
    out = [lagged(k * 1e-3, q, (0.0, 0.0)) for k in range(201)]
    assert out[41][0] == pytest.approx(0.4 * steady[0] * (1 - np.exp(-1.0)), rel=0.03)  # one time constant
    assert out[200][0] == pytest.approx(0.4 * steady[0], rel=0.01)


def test_a_spastic_knee_catches_beyond_its_velocity() -> None:
    r = Resisting(stiffness_nm_per_rad=0.0, damping_nms_per_rad=0.0, catch_radps=1.0, catch_nms_per_rad=3.0, start_s=0)
    assert r(1.0, (0.0, 0.5), (0.0, 0.8)) == (0.0, 0.0)
    assert r(1.0, (0.0, 0.5), (0.0, 2.0)) == (0.0, -3.0)
    assert r(1.0, (0.0, 0.5), (0.0, -2.0)) == (0.0, 3.0)


@pytest.mark.parametrize(
    ("name", "options", "says"),
    [
        ("active", {"alpha": 1.2}, "alpha must lie in [0, 1)"),
        ("active", {"alpha_max": float("nan")}, "alpha_max must lie in [0, 1)"),
        ("active", {"beta": 1.0}, "beta"),
    ],
)
def test_bad_patient_options_are_refused_in_one_line(name: str, options: dict, says: str) -> None:
    with pytest.raises((ValueError, TypeError)) as err:
        make_patient(name, 0, options, LegModel(NAMED_PARAMS["exo"]))
    assert says in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("options", "says"),
    [
        ('{"alpha": "x"}', "must be real number"),
        ('{"alpha": 1.5}', "alpha must lie in [0, 1)"),
        ('{"beta": 1}', "beta"),
    ],
)
def test_the_emulator_refuses_bad_patient_options_in_one_line_before_the_bus(options: str, says: str) -> None:
    import subprocess

    from conftest import ROOT, exe

    r = subprocess.run(
        [exe("exo-motorsim"), "--config", str(ROOT / "config" / "motorsim.toml"), "--set", "patient.scenario=active",
         "--set", f"patient.options={options}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and says in r.stderr and "patient.options: active" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "ready on" not in r.stderr
