"""The torque budget before the first step: the leg model's inverse dynamics along the
configured gait against each motor's limit; a gait the motors cannot carry is refused by
`exoctl config check`, by exoctld before any motor moves, and as a live set, in one line."""

from __future__ import annotations

import subprocess
import threading
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import CONFIG, exe

from exoctl.config.params import LiveParams
from exoctl.config.settings import load_config
from exoctl.core.gait import GaitGenerator
from exoctl.core.model import NAMED_PARAMS, LegModel
from exoctl.core.torque_budget import gait_demand
from exoctl.engine.preflight import torque_refusal
from exoctl.runtime.setter import ParamSetter

WINTER_4KMH = '[model]\nparams = "winter"\n[gait]\nkind = "normal"\nspeed_kmh = 4.0\n'


def test_the_demand_is_the_inverse_dynamics_at_its_peak() -> None:
    """At the instant of each joint's peak, the forward dynamics under the demanded torques give
    back the gait's own acceleration: the demand is M·q̈ + C·q̇ + G along the gait."""
    model = LegModel(NAMED_PARAMS["winter"])
    for demand in gait_demand(model, GaitGenerator(kind="normal", speed_kmh=3.0)):
        gait = GaitGenerator(kind="normal", speed_kmh=3.0)
        gait.walk_now(0.0)
        q1, q2, v1, v2, a1, a2 = gait.evaluate(demand.at_s)
        tau = model.reference_torque(q1, q2, v1, v2, v1, v2, a1, a2)
        assert model.accel(q1, q2, v1, v2, *tau) == pytest.approx((a1, a2), abs=1e-6)
        assert abs(tau[("hip", "knee").index(demand.joint)]) == pytest.approx(demand.peak_nm)


def test_a_faster_walk_and_a_heavier_leg_ask_more() -> None:
    def peaks(params: str, kmh: float) -> tuple[float, ...]:
        gait = GaitGenerator(kind="normal", speed_kmh=kmh)
        return tuple(d.peak_nm for d in gait_demand(LegModel(NAMED_PARAMS[params]), gait))

    assert all(a < b for a, b in zip(peaks("winter", 2.0), peaks("winter", 4.0)))
    assert all(a < b for a, b in zip(peaks("exo", 3.0), peaks("winter", 3.0)))
    hip, knee = peaks("winter", 4.0)
    assert 20.0 < hip < 30.0 and 8.0 < knee < 15.0  # N·m: an adult's leg at a brisk walk


def test_the_shipped_config_carries_its_gait_and_the_refusal_names_joint_and_both_torques(tmp_path: Path) -> None:
    cfg = load_config(CONFIG)
    assert torque_refusal(cfg) is None
    heavy = tmp_path / "w4.toml"
    heavy.write_text(WINTER_4KMH)
    why = torque_refusal(load_config([CONFIG, heavy]))
    assert why is not None and "\n" not in why
    assert "hip needs 24." in why and "may give 15 N·m" in why and "4 km/h" in why, why
    margin = tmp_path / "margin.toml"
    margin.write_text("[safety]\ntorque_margin = 3.0\n")  # beyond the field's range: a config error
    with pytest.raises(Exception, match="safety.torque_margin"):
        load_config([CONFIG, margin])
    wide = replace(cfg, safety=replace(cfg.safety, torque_margin=2.0))  # 5.0 N·m × 3 = 14.9: still fits 15
    assert torque_refusal(wide) is None
    knee = replace(wide, safety=replace(wide.safety, torque_max_nm=(15.0, 10.0)))  # 3.4 × 3 = 10.2 > 10
    assert "knee needs 10.2 N·m (peak 3.4 N·m + a 200% margin)" in (torque_refusal(knee) or "")


def test_exoctld_and_config_check_refuse_a_gait_the_motors_cannot_carry(tmp_path: Path) -> None:
    heavy = tmp_path / "w4.toml"
    heavy.write_text(WINTER_4KMH)
    for cmd in (
        [exe("exoctld"), "--config", str(CONFIG), "--config", str(heavy), "--no-zenoh", "--no-mcap"],
        [exe("exoctl"), "config", "check", "--config", str(CONFIG), "--config", str(heavy)],
    ):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (cmd, r.stderr)
        (line,) = [x for x in r.stderr.splitlines() if "torque budget" in x]
        assert "the hip needs 24.4 N·m" in line and "15 N·m" in line, r.stderr
    assert "motor mode" not in r.stderr  # exoctld stopped before its bus


class Host:
    """The interface process as the setter sees it; the loop would answer every set at once."""

    def __init__(self, params: LiveParams) -> None:
        self.params = params
        self.counters = type("Counters", (), {"iface_refused": 0})()
        self.forwarded: list[LiveParams] = []

    def forward(self, kind, payload, by, on_answer):
        self.forwarded.append(payload)
        on_answer({"ok": True, "changed": {}, "params": payload.as_dict()})

    def event(self, level, message, stamp_ns=None) -> None:
        pass

    def record_params(self, record) -> None:
        pass

    def reload_roles(self) -> None:
        pass


def ask(setter: ParamSetter, changes: dict) -> dict:
    answer: dict = {}
    done = threading.Event()
    setter.submit(changes, "test", lambda body: (answer.update(body), done.set()))
    assert done.wait(10.0)
    return answer


def test_a_live_set_of_a_walk_the_motors_cannot_carry_is_refused_and_reaches_no_loop(tmp_path: Path) -> None:
    walk = tmp_path / "w3.toml"
    walk.write_text(WINTER_4KMH.replace("4.0", "3.0"))
    cfg = load_config([CONFIG, walk])  # Winter's leg at 3 km/h: 11.7 N·m of the hip's 15
    host = Host(LiveParams.from_config(cfg))
    setter = ParamSetter(cfg, host)
    too_fast = ask(setter, {"gait.speed_kmh": 4.0})
    assert not too_fast["ok"] and "torque budget: the hip needs 24.4 N·m" in too_fast["error"], too_fast
    assert host.forwarded == [] and host.counters.iface_refused == 1
    tightened = ask(setter, {"safety.torque_max_nm": [11.0, 15.0]})  # below the walk's own 11.7 N·m
    assert not tightened["ok"] and "hip needs 11.7" in tightened["error"], tightened
    slower = ask(setter, {"gait.speed_kmh": 2.0})
    assert slower["ok"] and host.forwarded[-1].gait.speed_kmh == 2.0


def test_the_report_counts_the_walking_cycles_whose_demand_the_limit_clamped() -> None:
    import numpy as np

    from exoctl.record.score import Session, torque_saturated_cycles

    n = 10
    cmd = np.zeros((n, 2))
    sent = np.zeros((n, 2))
    cmd[2:5, 0], sent[2:5, 0] = 20.0, 15.0  # clamped to the hip's 15 N·m three cycles
    cmd[6, 1], sent[6, 1] = -4.02, -4.0  # the codec's rounding: not a clamp
    cmd[8, 0], sent[8, 0] = 30.0, 0.0  # clamped, but not walking (a fault's zero torque)
    mode = ["active"] * 8 + ["fault"] * 2
    z = np.zeros((n, 2))
    s = Session(
        stamp_ns=np.arange(n, dtype=np.int64),
        t_s=np.arange(n) * 1e-3,
        seq=np.arange(n, dtype=np.int64),
        mode=mode,
        q_d=z, q_r=z, q=z, dq=z,
        tau_sent=sent,
        tau_hat=z,
        k_hat=z,
        lateness_us=np.zeros(n),
        work_us=np.zeros(n),
        tau_cmd=cmd,
    )  # fmt: skip
    assert torque_saturated_cycles(s) == [3, 0]
