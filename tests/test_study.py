"""The robustness study: its nominal point is `exoctl sim`'s, its mismatches bias the
estimate the way the physics says, and its remedies remedy."""

from __future__ import annotations

import json
import subprocess
from dataclasses import replace

import numpy as np
import pytest
from conftest import CONFIG, exe

from exoctl.config.settings import load_config
from exoctl.core.identify import POSES, fit_gravity, identified_link
from exoctl.core.model import LegModel
from exoctl.core.patient import PaperEq32
from exoctl.sim.offline import SimSettings, paper_observer, paper_tracking, simulate
from exoctl.sim.study import Task, hold_torques, plant_link, run_study, run_task, settings_for


@pytest.fixture(scope="module")
def base() -> SimSettings:
    cfg = load_config(CONFIG)
    s = cfg.sim
    return SimSettings(
        link=cfg.model.link,
        duration_s=6.0,
        control_dt_s=s.control_dt_s,
        plant_dt_s=s.plant_dt_s,
        seed=s.seed,
        sheso=cfg.sheso,
        eso=cfg.eso,
        admittance=cfg.admittance,
        asmc=cfg.asmc,
        smc=cfg.smc,
        pd_kp=s.pd_kp,
        pd_kv=s.pd_kv,
    )


@pytest.mark.slow
def test_the_nominal_point_is_exoctl_sims_table1_and_tracking(base: SimSettings) -> None:
    got = {r["method"]: r["metrics"] for r in run_task(Task("mass", 1.0, "paper-observer", "observers"), base)}
    ref, _ = paper_observer(base)
    for m in ("sheso", "eso"):
        for k in ("mae", "rmse", "maxae", "iae"):
            assert got[m][k] == pytest.approx(ref["observers"][m][k], rel=1e-12)
    assert got["sheso"]["rmse"] < 0.6 * got["eso"]["rmse"]  # Table 1's ordering
    tr, _ = paper_tracking(replace(base, duration_s=8.0), jobs=1)
    # the mass axis at ×1: the paper's conditions (the rate axis walks the bus's delay and codec even at 1 kHz)
    (asmc,) = run_task(Task("mass", 1.0, "paper-tracking", "asmc"), replace(base, duration_s=8.0))
    assert asmc["metrics"]["tracking_rmse_rad"] == pytest.approx(tr["controllers"]["asmc"]["tracking_rmse_rad"])
    assert asmc["stable"] and asmc["would_fault"] is None


@pytest.mark.slow
def test_a_heavier_leg_shows_up_in_the_estimate_as_the_missing_gravity(base: SimSettings) -> None:
    heavy = settings_for(base, "mass", 1.3, None)
    rec = simulate(heavy, PaperEq32(seed=0, sample_s=1e-3), "pd", ("sheso",), admittance_on=False)
    nominal = simulate(base, PaperEq32(seed=0, sample_s=1e-3), "pd", ("sheso",), admittance_on=False)
    bias = rec.estimates_nm["sheso"] - rec.tau_ext_nm  # τ̂ − τ
    plant, model = LegModel(heavy.plant_link), LegModel(base.link)
    ddq = np.gradient(rec.dq, rec.t_s, axis=0)

    def hip_torque(leg: LegModel, i: int) -> float:  # inverse dynamics, hip row: M q̈ + C q̇ + G
        m11, m12, _ = leg.mass_matrix(rec.q[i, 1])
        c11, c12, _, _ = leg.coriolis_matrix(rec.q[i, 1], rec.dq[i, 0], rec.dq[i, 1])
        return m11 * ddq[i, 0] + m12 * ddq[i, 1] + c11 * rec.dq[i, 0] + c12 * rec.dq[i, 1] + leg.gravity(*rec.q[i])[0]

    missing = np.array([hip_torque(plant, i) - hip_torque(model, i) for i in range(len(rec.t_s))])
    gravity_only = np.array([plant.gravity(*q)[0] - model.gravity(*q)[0] for q in rec.q])
    keep = rec.t_s > 1.0  # past the observer's transient
    slope, _ = np.polyfit(-missing[keep], bias[keep, 0], 1)
    corr = np.corrcoef(-missing[keep], bias[keep, 0])[0, 1]
    assert 0.8 < slope < 1.2 and corr > 0.8, (slope, corr)  # what the model lacks, read as the patient's push
    assert np.corrcoef(-gravity_only[keep], bias[keep, 0])[0, 1] > 0.75  # mostly the weight: a push down
    err = lambda r: float(np.sqrt(np.mean((r.estimates_nm["sheso"][:, 0] - r.tau_ext_nm[:, 0])[keep] ** 2)))
    assert err(rec) > 1.5 * err(nominal)


@pytest.mark.slow
def test_static_holds_identify_the_masses_and_the_remedy_restores_the_estimate(base: SimSettings) -> None:
    for axis, factor in (("mass", 1.4), ("mass_thigh", 0.6), ("mass_shank", 1.2)):
        truth = plant_link(base.link, axis, factor)
        g1, g2 = fit_gravity(POSES, hold_torques(truth))
        got = identified_link(base.link, g1, g2)
        assert got.m1_kg == pytest.approx(truth.m1_kg, rel=0.02) and got.m2_kg == pytest.approx(truth.m2_kg, rel=0.02)
    plain, fixed = (run_task(Task("mass", 1.3, "paper-observer", "observers", r), base) for r in (None, "identified"))
    nominal = run_task(Task("mass", 1.0, "paper-observer", "observers"), base)
    rmse = lambda recs: next(r["metrics"]["rmse"] for r in recs if r["method"] == "sheso")
    assert rmse(fixed) < 1.1 * rmse(nominal) < rmse(plain)


@pytest.mark.slow
def test_friction_feed_forward_takes_friction_out_of_the_estimate(base: SimSettings) -> None:
    plain, fixed = (
        run_task(Task("friction_coulomb", 0.5, "paper-observer", "observers", r), base) for r in (None, "friction_ff")
    )
    nominal = run_task(Task("friction_coulomb", 0.0, "paper-observer", "observers"), base)
    rmse = lambda recs: next(r["metrics"]["rmse"] for r in recs if r["method"] == "sheso")
    assert rmse(fixed) < 0.7 * rmse(plain) and rmse(fixed) < 1.25 * rmse(nominal) < rmse(plain)


@pytest.mark.slow
def test_latency_beyond_a_period_delays_what_the_loop_measures(base: SimSettings) -> None:
    s = settings_for(replace(base, duration_s=2.0), "latency_ms", 3.0, None)
    assert s.bus_delay_s == s.reply_delay_s == pytest.approx(1.5e-3) and s.bus_jitter_s == pytest.approx(0.75e-3)
    (r,) = run_task(Task("latency_ms", 3.0, "paper-tracking", "smc"), replace(base, duration_s=6.0))
    (r0,) = run_task(Task("latency_ms", 0.0, "paper-tracking", "smc"), replace(base, duration_s=6.0))
    assert r["metrics"]["tracking_rmse_rad"][0] > r0["metrics"]["tracking_rmse_rad"][0]


@pytest.mark.slow
def test_a_study_writes_one_record_per_point_and_method(base: SimSettings, tmp_path) -> None:
    points = run_study(replace(base, duration_s=3.0), ["quantisation"], jobs=2)
    assert {(p["value"], p["method"]) for p in points} == {
        (v, m) for v in (0.0, 1.0) for m in ("sheso", "eso", "asmc", "smc")
    }
    for p in points:
        assert set(p) >= {"axis", "value", "experiment", "method", "metrics", "stable"}
    with pytest.raises(ValueError, match="unknown axis"):
        run_study(base, ["nope"])


@pytest.mark.slow
def test_exoctl_study_writes_json_and_figures(tmp_path) -> None:
    r = subprocess.run(
        [
            exe("exoctl"),
            "--config",
            str(CONFIG),
            "study",
            "--axes",
            "quantisation,rate_hz",
            "--duration",
            "3",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "study.json").read_text())
    assert {p["axis"] for p in data["points"]} == {"quantisation", "rate_hz"}
    assert (tmp_path / "study-rate_hz.png").stat().st_size > 10_000
    bad = subprocess.run(
        [exe("exoctl"), "--config", str(CONFIG), "study", "--axes", "weight"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "unknown axis 'weight'" in bad.stderr


def test_the_speed_axis_walks_the_normal_gait_at_each_speed(base: SimSettings) -> None:
    from exoctl.sim.study import AXES, tasks_for

    assert base.gait.kind == "paper"
    for v in AXES["speed_kmh"][0]:
        s = settings_for(base, "speed_kmh", v, None)
        assert (s.gait.kind, s.gait.speed_kmh) == ("normal", v)
        assert settings_for(base, "mass", 1.2, None).gait == base.gait  # the other axes walk the base gait
    assert {t.value for t in tasks_for(["speed_kmh"])} == {1.0, 2.0, 3.0, 4.0}
