"""The normal gait: a healthy adult's stride (Winter 1991, natural cadence) at a walking speed,
cadence by Grieve & Gear (1966), stride scaled to body height (Hof 1996). The source's numbers
are in src/exoctl/core/normative.py; here they are checked from the generator's own output."""

from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest
from conftest import CONFIG, exe

from exoctl.config.params import LiveParams, ParamError, apply_changes
from exoctl.config.settings import load_config
from exoctl.core import normative
from exoctl.core.gait import GaitGenerator
from exoctl.core.spec import ConfigError

SOURCE_KMH = normative.SPEED_MPS * 3.6  # the source's own walk: cadence and excursion factors 1
SOURCE_HEIGHT_M = normative.BODY_HEIGHT_M


def stride(gait: GaitGenerator, t0_s: float = 0.0, dt_s: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """One stride of q_d from t0_s (the gait on its phase 0 there), in degrees, sampled at 2 %."""
    gait.walk_now(t0_s)
    period_s = normative.stride_time_s(gait.speed_kmh, gait.body_height_m)
    q = np.array([gait.evaluate(t0_s + k * 0.02 * period_s)[:2] for k in range(50)])
    return np.degrees(q[:, 0]), np.degrees(q[:, 1])


def test_the_curves_reproduce_the_source_table_at_the_source_speed() -> None:
    hip, knee = stride(GaitGenerator(kind="normal", speed_kmh=SOURCE_KMH, body_height_m=SOURCE_HEIGHT_M))
    for name, got, table in (("hip", hip, normative.HIP_MEAN_DEG), ("knee", knee, normative.KNEE_MEAN_DEG)):
        err = got - np.array(table)
        assert np.sqrt(np.mean(err**2)) < 0.3 and np.abs(err).max() < 1.0, (name, np.abs(err).max())


@pytest.mark.parametrize("percent", [0, 25, 50, 75])
def test_hip_and_knee_at_the_quarter_phases_lie_in_the_normative_band(percent: int) -> None:
    """Within the source's mean ± 1 SD (25 % and 75 % lie between its 2 % samples: the band there
    is the neighbours' interpolated)."""
    gait = GaitGenerator(kind="normal", speed_kmh=SOURCE_KMH, body_height_m=SOURCE_HEIGHT_M)
    gait.walk_now(0.0)
    q = np.degrees(gait.evaluate(percent / 100.0 * normative.STRIDE_S)[:2])
    grid = np.array(normative.PERCENT + (100.0,))
    for j, (mean, sd) in enumerate(
        ((normative.HIP_MEAN_DEG, normative.HIP_SD_DEG), (normative.KNEE_MEAN_DEG, normative.KNEE_SD_DEG))
    ):
        m = np.interp(percent, grid, np.array(mean + mean[:1]))
        s = np.interp(percent, grid, np.array(sd + sd[:1]))
        assert abs(q[j] - m) <= s, (percent, j, q[j], m, s)
    # and where the source says a healthy stride is: heel strike with the hip flexed and the knee
    # nearly straight, the hip's extension late in stance, the knee's peak in swing
    if percent == 0:
        assert q[0] > 15.0 and q[1] < 8.0
    if percent == 50:
        assert q[0] < -5.0
    if percent == 75:
        assert q[1] > 55.0


def measured_stride_s(gait: GaitGenerator, dt_s: float = 1e-3) -> float:
    """The time between the first and second heel strikes after the start, by the generator's
    own phase (its stride counter), each interpolated within its step."""
    gait.walk_now(0.0)
    strikes: list[float] = []
    t, last = 0.0, 0.0
    while len(strikes) < 2:
        t += dt_s
        gait.evaluate(t)
        c = gait.cycles()
        if math.floor(c) > math.floor(last):
            strikes.append(t - dt_s * (c - math.floor(c)) / (c - last))
        last = c
    return strikes[1] - strikes[0]


@pytest.mark.parametrize("speed_kmh", [1.0, 2.0, 3.0])
def test_the_stride_time_follows_grieve_and_gears_law(speed_kmh: float) -> None:
    """Step frequency ∝ v^0.58 (Grieve & Gear 1966, adults), anchored at the source's stride."""
    got = measured_stride_s(GaitGenerator(kind="normal", speed_kmh=speed_kmh, body_height_m=SOURCE_HEIGHT_M))
    law = normative.STRIDE_S * (speed_kmh / SOURCE_KMH) ** -0.58
    assert got == pytest.approx(law, rel=2e-3)
    cadence = 2 * 60.0 / got  # steps a minute
    assert {1.0: 40 < cadence < 45, 2.0: 60 < cadence < 67, 3.0: 77 < cadence < 84}[speed_kmh], cadence


def test_a_taller_patient_walks_longer_slower_strides_at_the_same_speed() -> None:
    short = measured_stride_s(GaitGenerator(kind="normal", speed_kmh=2.0, body_height_m=1.55))
    tall = measured_stride_s(GaitGenerator(kind="normal", speed_kmh=2.0, body_height_m=1.90))
    assert tall / short == pytest.approx((1.90 / 1.55) ** 0.79, rel=3e-3)  # f ∝ L^-0.79 at one speed
    assert normative.stride_length_m(2.0, 1.90) > normative.stride_length_m(2.0, 1.55)


def test_a_slower_walk_swings_less_and_the_knee_still_straightens() -> None:
    hip_fast, knee_fast = stride(GaitGenerator(kind="normal", speed_kmh=SOURCE_KMH, body_height_m=1.75))
    hip_slow, knee_slow = stride(GaitGenerator(kind="normal", speed_kmh=1.0, body_height_m=1.75))
    rom = np.ptp
    assert rom(hip_slow) < 0.7 * rom(hip_fast) and rom(knee_slow) < 0.7 * rom(knee_fast)
    assert knee_slow.min() == pytest.approx(knee_fast.min(), abs=1.0)  # about full extension, not the mean


def test_a_live_speed_change_keeps_the_phase_and_the_reference_continuous() -> None:
    gait = GaitGenerator(kind="normal", speed_kmh=1.0, body_height_m=1.75, transition_s=2.0)
    gait.walk_now(0.0)
    dt = 1e-3
    ts = np.arange(0.0, 12.0, dt)
    rows = []
    for t in ts:
        if abs(t - 4.0) < dt / 2:
            gait.set_walking_speed(t, 3.0)
        rows.append((*gait.evaluate(t), gait.cycles()))
    a = np.array(rows)
    cycles = a[:, 6]
    assert np.all(np.diff(cycles) > 0)  # the phase only advances
    for j in (0, 1):  # q_d and q̇_d move per step as the gait's own velocity and acceleration allow
        assert np.abs(np.diff(a[:, j])).max() <= np.abs(a[:, 2 + j]).max() * dt * 1.01
        assert np.abs(np.diff(a[:, 2 + j])).max() <= np.abs(a[:, 4 + j]).max() * dt * 1.01
    # settled after the transition: the new speed's stride
    after = ts > 7.0
    rate = np.polyfit(ts[after], cycles[after], 1)[0]
    assert 1.0 / rate == pytest.approx(normative.stride_time_s(3.0, 1.75), rel=1e-3)


def test_two_legs_walk_half_a_stride_apart() -> None:
    left = GaitGenerator(kind="normal", speed_kmh=2.0)
    right = GaitGenerator(kind="normal", speed_kmh=2.0, phase_offset=0.5)
    left.walk_now(0.0)
    right.walk_now(0.0)
    period = normative.stride_time_s(2.0, 1.75)
    for t in np.linspace(period, 3 * period, 17):
        assert right.evaluate(t)[:2] == pytest.approx(left.evaluate(t - period / 2)[:2], abs=1e-9)


def test_the_config_refuses_a_bad_kind_or_speed_in_one_line(tmp_path) -> None:
    for text, key in (
        ('[gait]\nkind = "walk"\n', "gait.kind"),
        ("[gait]\nspeed_kmh = 9.0\n", "gait.speed_kmh"),
        ("[gait]\nbody_height_m = 0.3\n", "gait.body_height_m"),
    ):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_config([CONFIG, bad])
        assert key in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_a_live_set_of_the_other_gaits_speed_is_refused_and_changes_nothing(tmp_path) -> None:
    normal = tmp_path / "normal.toml"
    normal.write_text('[gait]\nkind = "normal"\n')
    cfg = load_config([CONFIG, normal])
    live = LiveParams.from_config(cfg)
    with pytest.raises(ParamError, match="gait.speed_kmh") as err:
        apply_changes(live, {"gait.speed": 1.5}, cfg.safety)
    assert "\n" not in str(err.value)
    assert apply_changes(live, {"gait.speed_kmh": 3.0}, cfg.safety).gait.speed_kmh == 3.0
    paper = LiveParams.from_config(load_config(CONFIG))
    with pytest.raises(ParamError, match="gait.speed"):
        apply_changes(paper, {"gait.speed_kmh": 3.0}, cfg.safety)
    with pytest.raises(ParamError):
        apply_changes(live, {"gait.speed_kmh": 4.5}, cfg.safety)  # beyond the config's range


def test_the_pipeline_walks_what_the_config_says(tmp_path) -> None:
    from exoctl.engine.pipeline import make_pipeline

    normal = tmp_path / "normal.toml"
    normal.write_text('[gait]\nkind = "normal"\nspeed_kmh = 3.0\nbody_height_m = 1.6\n')
    gait = make_pipeline(load_config([CONFIG, normal]), 1e-3).gait
    assert (gait.kind, gait.speed_kmh, gait.body_height_m) == ("normal", 3.0, 1.6)
    assert measured_stride_s(gait) == pytest.approx(normative.stride_time_s(3.0, 1.6), rel=2e-3)


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--speed", "2"], "--gait normal"),
        (["--gait", "normal", "--speed", "9"], "0.5-4 km/h"),
        (["--gait", "normal", "--speed", "nan"], "0.5-4 km/h"),
        (["--motorsim-config", "/nonexistent/motorsim.toml"], "--motorsim-config: no file"),
    ],
)
def test_the_demo_refuses_a_speed_it_cannot_walk_in_one_line_and_writes_nothing(tmp_path, args, says) -> None:
    out = tmp_path / "demo"
    r = subprocess.run([exe("exoctl"), "demo", "--out", str(out), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


def test_the_source_numbers_are_whole() -> None:
    for table in (normative.HIP_MEAN_DEG, normative.HIP_SD_DEG, normative.KNEE_MEAN_DEG, normative.KNEE_SD_DEG):
        assert len(table) == 50 and all(math.isfinite(x) for x in table)
    assert min(normative.HIP_SD_DEG) > 0 and min(normative.KNEE_SD_DEG) > 0


@pytest.mark.slow
def test_the_loop_walks_the_normal_gait_and_a_live_speed_set_changes_its_cadence(tmp_path) -> None:
    """The daemon's cycle against the emulated drivers and leg (in-process, the bus's delay in it),
    the shipped light leg with no patient: 2 km/h, then 3 km/h set live."""
    from exoctl.engine.cycle import Request
    from firmware_sim.inproc import InProcessRig

    normal = tmp_path / "normal.toml"
    normal.write_text('[gait]\nkind = "normal"\nspeed_kmh = 2.0\nstart_s = 1.0\n')
    cfg = load_config([CONFIG, normal])
    rig = InProcessRig(cfg, ["patient.scenario=none"])
    rig.handshake()
    rig.run(9.0, {0.0: [Request("start", None, "test", 1)]})
    changed = apply_changes(rig.core.params, {"gait.speed_kmh": 3.0}, cfg.safety)
    rig.run(11.0, {rig.k * rig.period_s: [Request("set", changed, "test", 2)]})
    assert dict(rig.trace.answers)[2]["ok"]
    mode = np.array(rig.trace.rows["mode"])
    assert "fault" not in set(mode) and mode[-1] == "active"
    t, q_d, q = rig.trace.array("t_s"), rig.trace.array("q_d"), rig.trace.array("q")

    def stride_s(window: np.ndarray) -> float:  # the hip's period: the spacing of its heel strikes
        hip = q_d[window, 0] - q_d[window, 0].mean()
        up = np.flatnonzero((hip[:-1] < 0) & (hip[1:] >= 0))
        return float(np.median(np.diff(t[window][up])))

    t_set = t[len(t) - int(round(11.0 / rig.period_s))]
    assert stride_s((t > 3.0) & (t < t_set)) == pytest.approx(normative.stride_time_s(2.0, 1.75), rel=0.02)
    assert stride_s(t > t_set + 3.0) == pytest.approx(normative.stride_time_s(3.0, 1.75), rel=0.02)
    walking = t > 2.0
    rmse = np.sqrt(np.mean((rig.trace.array("q_r")[walking] - q[walking]) ** 2, axis=0))
    assert (rmse < 0.01).all(), rmse  # rad: the light leg tracks a walking stride as it does eq. 31


def test_the_gaits_kind_is_shown_with_the_parameters_and_a_set_of_it_is_refused() -> None:
    live = LiveParams.from_config(load_config(CONFIG))
    assert live.as_dict()["gait.kind"] == "paper"
    with pytest.raises(ParamError, match="gait.kind: not live") as err:
        apply_changes(live, {"gait.kind": "normal"}, live.safety)
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_a_reloaded_paper_speed_on_a_normal_gait_changes_nothing_and_ends_no_cycle(tmp_path) -> None:
    """A SIGHUP's file may change the other kind's speed: the loop applies what moves its own gait."""
    from dataclasses import replace

    from exoctl.engine.cycle import Request
    from firmware_sim.inproc import InProcessRig

    normal = tmp_path / "normal.toml"
    normal.write_text('[gait]\nkind = "normal"\nspeed_kmh = 2.0\nstart_s = 1.0\n')
    cfg = load_config([CONFIG, normal])
    rig = InProcessRig(cfg, ["patient.scenario=none"])
    rig.handshake()
    rig.run(3.0, {0.0: [Request("start", None, "test", 1)]})
    reloaded = replace(rig.core.params, gait=replace(rig.core.params.gait, speed=1.7))
    rig.run(2.0, {rig.k * rig.period_s: [Request("set", reloaded, "test (reload)", 2)]})
    assert dict(rig.trace.answers)[2]["ok"]
    assert rig.robot.cores[0].pipeline.gait.pattern.speed.target == pytest.approx(
        normative.STRIDE_S / normative.stride_time_s(2.0, 1.75)
    )
    assert np.array(rig.trace.rows["mode"])[-1] == "active"
