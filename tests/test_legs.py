"""The robot's legs from config: the one-leg case unchanged, two legs on two buses or one,
each bus's load at the loop's rate, and every config a bus cannot carry refused in one line."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from exoctl.config import files
from exoctl.config.legs import bus_loads
from exoctl.config.settings import load_config
from exoctl.core.modes import Request
from exoctl.core.spec import ConfigError
from exoctl.wire.budget import BusLoad
from exoctl.wire.selection import BusConfig, BusError, resolve_buses

SHIPPED = files.shipped_dir()
LEG = """
[[legs]]
name = "{name}"
{extra}
[[legs.motors]]
joint = "hip"
id = {hip}
[[legs.motors]]
joint = "knee"
id = {knee}
"""


def leg(name: str, hip: int, knee: int, extra: str = "") -> str:
    return LEG.format(name=name, hip=hip, knee=knee, extra=extra)


def overlay(tmp_path: Path, text: str, name: str = "over.toml") -> list[Path]:
    p = tmp_path / name
    p.write_text(text)
    return [SHIPPED / "exo.toml", p]


def test_a_one_leg_config_is_one_leg_named_hip_and_knee_at_52_percent_of_its_bus() -> None:
    cfg = load_config(SHIPPED / "exo.toml")
    (only,) = cfg.robot_legs()
    assert only.name == "" and only.joints == ("hip", "knee") and cfg.joint_names == ("hip", "knee")
    assert only.motors == cfg.motors and only.bus == cfg.bus
    (load,) = bus_loads(cfg.robot_legs(), cfg.loop.period_us)
    assert load.bus == "vcan0" and load.motors == 2 and load.load == pytest.approx(0.52)


def test_the_shipped_bilateral_configs_load_with_four_joints_and_fit_their_buses() -> None:
    two = load_config(SHIPPED / "bilateral.toml")
    assert two.joint_names == ("left_hip", "left_knee", "right_hip", "right_knee")
    assert [leg.phase_offset for leg in two.robot_legs()] == [0.0, 0.5]
    assert two.asmc == load_config(SHIPPED / "exo.toml").asmc  # `base = "exo.toml"`: the tuned values kept
    loads = bus_loads(two.robot_legs(), two.loop.period_us)
    assert [(x.bus, x.motors, round(x.load, 2)) for x in loads] == [("vcan0", 2, 0.52), ("vcan1", 2, 0.52)]
    one = load_config(SHIPPED / "bilateral-one-bus.toml")
    (load,) = bus_loads(one.robot_legs(), one.loop.period_us)
    assert (load.motors, load.period_us, round(load.load, 2), load.min_period_us) == (4, 2000, 0.52, 1300)


def test_four_motors_on_one_bus_at_1_khz_are_refused_in_one_line_naming_the_bus_and_the_way_out(
    tmp_path: Path,
) -> None:
    paths = [SHIPPED / "bilateral-one-bus.toml", tmp_path / "1k.toml"]
    paths[1].write_text("[loop]\nperiod_us = 1000\n")
    with pytest.raises(ConfigError) as exc:
        load_config(paths)
    text = str(exc.value)
    assert "\n" not in text and "bus vcan0: 4 motors at 1000 Hz need 1040 kbit/s, 104 %" in text
    assert "second bus" in text and "period_us to at least 1300" in text
    # three motors at 1 kHz are 78 %: they fit (DESIGN.md: "at most 3 motors at 1 kHz with room")
    assert BusLoad("can0", 3, 1000, 1_000_000).fits and not BusLoad("can0", 4, 1000, 1_000_000).fits
    assert BusLoad("can0", 2, 1000, 500_000).load == pytest.approx(1.04)


def test_a_bus_budget_applies_to_one_leg_too_and_a_host_local_bus_may_have_no_bit_rate(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="bus vcan0: 2 motors at 4000 Hz .* at least 650"):
        load_config(overlay(tmp_path, "[loop]\nperiod_us = 250\nspin_us = 50\n"))
    fast_local = '[loop]\nperiod_us = 250\nspin_us = 50\n[bus]\ninterface = "udp_multicast"\nbitrate = 0\n'
    assert bus_loads(load_config(overlay(tmp_path, fast_local)).robot_legs(), 250) == []
    with pytest.raises(ConfigError, match="bus.bitrate: 0 .* udp_multicast or virtual only, not auto"):
        load_config(overlay(tmp_path, "[bus]\nbitrate = 0\n"))


@pytest.mark.parametrize(
    ("text", "error"),
    [
        (leg("left", 1, 2), "one \\[\\[legs\\]\\] entry"),
        (leg("left", 1, 2) + leg("left", 3, 4), "names must differ"),
        (leg("Left", 1, 2) + leg("right", 3, 4), "legs.name: lower-case"),
        (leg("left", 1, 2) + leg("right", 2, 3), "motor ids on bus vcan0 must differ, got \\[1, 2, 2, 3\\]"),
        (leg("left", 1, 2) + leg("right", 3, 4, 'params = "nope"'), "legs \\(right\\).params: no set named 'nope'"),
        (
            leg("left", 1, 2, '[legs.bus]\nchannel = "can0"') + leg("right", 1, 2, '[legs.bus]\nchannel = "can1"'),
            "buses can0 and can1 would both be the host-local bus udp 239.74.163.2:43113",
        ),
        (
            leg("left", 1, 2, "position_min_rad = [0.5, 0.0]\nposition_max_rad = [0.4, 1.0]") + leg("right", 3, 4),
            "legs \\(left\\).position_min_rad\\[0\\]: must be below",
        ),
        ('[[motors]]\njoint = "hip"\nid = 1\n' + leg("left", 1, 2) + leg("right", 3, 4), "motors: not beside legs"),
    ],
)
def test_a_broken_legs_config_is_refused_in_one_line(tmp_path: Path, text: str, error: str) -> None:
    with pytest.raises(ConfigError, match=error) as exc:
        load_config(overlay(tmp_path, text))
    assert "\n" not in str(exc.value)


def test_a_base_that_loops_is_refused(tmp_path: Path) -> None:
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n')
    with pytest.raises(ConfigError, match="a loop"):
        load_config(tmp_path / "a.toml")


def test_python_cans_one_bus_variables_are_refused_for_a_robot_with_two_buses() -> None:
    a, b = BusConfig(channel="vcan0", udp_port=43113), BusConfig(channel="vcan1", udp_port=43114)
    for env in ({"CAN_CHANNEL": "vcan0"}, {"CAN_CONFIG": '{"port": 45000}'}):
        with pytest.raises(BusError, match="names one bus and this robot has 2"):
            resolve_buses([a, b], env)
    both = resolve_buses([a, b], {"CAN_INTERFACE": "udp_multicast"})
    assert [s.kwargs["port"] for s in both] == [43113, 43114]  # CAN_INTERFACE applies to each, ports kept
    (one,) = resolve_buses([a], {"CAN_CONFIG": '{"port": 45000}'})  # one bus: as before
    assert one.kwargs["port"] == 45000


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=60)


def test_config_check_prints_each_bus_and_exoctld_refuses_an_over_budget_config_the_same_way(tmp_path: Path) -> None:
    ok = run("exoctl.app.cli", "config", "check", "--config", str(SHIPPED / "bilateral.toml"))
    assert ok.returncode == 0, ok.stderr
    assert "joints left_hip, left_knee, right_hip, right_knee" in ok.stdout
    assert "bus vcan0: 2 motors at 1000 Hz need 520 kbit/s, 52 %" in ok.stdout
    assert "bus vcan1: 2 motors" in ok.stdout
    over = tmp_path / "1k.toml"
    over.write_text("[loop]\nperiod_us = 1000\n")
    base = str(SHIPPED / "bilateral-one-bus.toml")
    check = run("exoctl.app.cli", "config", "check", "--config", base, "--config", str(over))
    daemon = run("exoctl.runtime.daemon", "--config", base, "--config", str(over), "--no-zenoh", "--no-mcap")
    for p, prog in ((check, "exoctl"), (daemon, "exoctld")):
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1, p.stderr
        assert lines[0].startswith(f"{prog}: ") and "bus vcan0: 4 motors at 1000 Hz need 1040 kbit/s, 104 %" in lines[0]


# -- two legs offline: the gait and the patient half a cycle apart, the same pipeline on each -----
def test_a_leg_half_a_cycle_behind_follows_the_same_gait_half_a_hip_cycle_later() -> None:
    from exoctl.core.gait import PAPER_HIP, GaitGenerator
    from exoctl.core.patient import PaperEq33

    left, right = GaitGenerator(), GaitGenerator(phase_offset=0.5)
    left.walk_now(0.0)
    right.walk_now(0.0)
    half_s = 0.5 * PAPER_HIP.cycle_s
    assert half_s == pytest.approx(14.45, abs=0.01)  # the hip's fundamental, 0.2174 rad/s
    for t in (0.0, 3.3, 20.0):
        assert right.evaluate(t + half_s) == pytest.approx(left.evaluate(t), abs=1e-12)
    assert abs(right.evaluate(0.0)[0] - left.evaluate(0.0)[0]) > 0.05  # not the same pose now
    eq33, behind = PaperEq33(start_s=0.0), PaperEq33(start_s=0.0, lag=0.5)
    for t in (1.0, 7.5):
        assert behind(t + np.pi, (0, 0), (0, 0)) == pytest.approx(eq33(t, (0, 0), (0, 0)), abs=1e-12)
    with pytest.raises(ValueError, match="phase_offset must be in"):
        GaitGenerator(phase_offset=1.0)


@pytest.mark.slow
def test_the_tracking_experiment_on_two_legs_is_the_one_leg_run_on_the_left_and_as_good_on_the_right() -> None:
    from exoctl.core.model import EXO_PARAMS
    from exoctl.sim.offline import SimSettings, paper_tracking, paper_tracking_legs

    s = SimSettings(link=EXO_PARAMS, duration_s=12.0)
    one, _ = paper_tracking(s, jobs=1)
    two, records = paper_tracking_legs([("left", s), ("right", replace(s, phase_offset=0.5))], jobs=1)
    assert two["joints"] == ["left_hip", "left_knee", "right_hip", "right_knee"] and set(records) == {"left", "right"}
    a1, a2 = one["controllers"]["asmc"], two["controllers"]["asmc"]
    assert a2["tracking_rmse_rad"][:2] == a1["tracking_rmse_rad"]  # the same code, the same numbers
    assert a2["estimation_rmse_nm"][:2] == a1["estimation_rmse_nm"]
    for j in (0, 1):  # the right leg, half a cycle on: as well tracked, ASMC still ahead of SMC
        assert a2["tracking_rmse_rad"][2 + j] < 2 * a1["tracking_rmse_rad"][j]
        assert a2["tracking_rmse_rad"][2 + j] < 0.3 * two["controllers"]["smc"]["tracking_rmse_rad"][2 + j]
        assert a2["estimation_rmse_nm"][2 + j] < 0.2


# -- two legs in-process: the daemon's cycle on each leg's emulated drivers (virtual clock) --------
def bilateral_rig(tmp_path: Path, right: list[str], both: list[str] | None = None, extra: str = "") -> Any:
    from firmware_sim.inproc import InProcessRig

    paths = [SHIPPED / "bilateral.toml"]
    if extra:
        paths.append(tmp_path / "extra.toml")
        paths[-1].write_text(extra)
    rig = InProcessRig(load_config(paths), both or [], leg_sim_sets={"right": right})
    rig.handshake()
    return rig


def leg_modes(rig: Any, k: int) -> np.ndarray:
    return np.array(rig.legs[k].trace.rows["mode"])


def tracking_rmse(rig: Any, k: int, mask: np.ndarray) -> np.ndarray:
    t = rig.legs[k].trace
    err = t.array("q_r")[mask] - t.array("q")[mask]
    return np.sqrt(np.mean(err**2, axis=0))


@pytest.mark.slow
def test_two_legs_walk_half_a_cycle_apart_each_tracking_as_one_leg_does(tmp_path: Path) -> None:
    from firmware_sim.inproc import InProcessRig

    start = {0.0: [Request("start", None, "test", 1)]}
    rig = bilateral_rig(tmp_path, ["patient.options.lag=0.5"], ["patient.scenario=paper-eq33"])
    rig.run(12.0, start)
    one = InProcessRig(load_config(SHIPPED / "exo.toml"), ["patient.scenario=paper-eq33"])
    one.handshake()
    one.run(12.0, start)
    assert [a for a in rig.trace.answers if a[0] == 1] == [(1, {"ok": True, "mode": "active"})]
    w = leg_modes(rig, 0) == "active"
    assert w.sum() > 11_000 and (leg_modes(rig, 1) == leg_modes(rig, 0)).all()  # in step, every cycle
    # the left leg is the one-leg robot, cycle for cycle; the right one, half a cycle on, as good
    assert np.array_equal(rig.legs[0].trace.array("q"), one.trace.array("q"))
    base = tracking_rmse(one, 0, np.array(one.trace.rows["mode"]) == "active")
    assert (tracking_rmse(rig, 1, w) < 2 * base).all(), (tracking_rmse(rig, 1, w), base)
    q_d = [rig.legs[k].trace.array("q_d") for k in (0, 1)]
    assert np.abs(q_d[0] - q_d[1]).max() > 0.05  # not the same gait now: the right leg's lags
    tau = [rig.legs[k].trace.array("truth_tau") for k in (0, 1)]
    t = rig.trace.array("t_s")
    late = t > 6.0
    assert np.abs(tau[0][late] - tau[1][late]).max() > 1.0  # each patient its own eq. 33


@pytest.mark.slow
def test_a_fault_on_the_right_knee_takes_the_left_leg_to_the_fault_action_within_a_cycle_or_two(
    tmp_path: Path,
) -> None:
    rig = bilateral_rig(tmp_path, ['faults.errors=[{"motor": 2, "code": 2, "at_s": 4.0}]'])
    rig.run(6.0, {0.0: [Request("start", None, "test", 1)]})
    t = rig.trace.array("t_s")
    left, right = leg_modes(rig, 0), leg_modes(rig, 1)
    k_right = int(np.argmax(right == "fault"))
    k_left = int(np.argmax(left == "fault"))
    assert right[k_right] == "fault" and left[k_left] == "fault"
    assert 3.99 <= t[k_right] < 4.01  # the driver's error (at 4 s of the emulator's session time), at once
    assert 0 < k_left - k_right <= 2  # the left leg: the next cycle (bound: feedback timeout + 2 cycles)
    assert (left[k_left:] == "fault").all() and (right[k_right:] == "fault").all()
    kd = rig.legs[0].trace.array("kd_sent")[k_left + 1 :]
    assert (kd > 0).all()  # the left leg in the drivers' damping (the fault action)
    causes = [e for _, e in rig.trace.events if "→ fault" in e]
    assert any("right_knee" in c for c in causes) and any("right leg:" in c for c in causes), causes


@pytest.mark.slow
def test_a_stop_holds_both_legs_while_only_the_right_patient_pushes(tmp_path: Path) -> None:
    push = ["patient.scenario=step", "patient.options.torque_nm=[4.0, 2.0]", "patient.options.start_s=2.0"]
    rig = bilateral_rig(tmp_path, [*push, "patient.options.end_s=12.0"], ["patient.scenario=none"])
    rig.run(16.0, {0.0: [Request("start", None, "test", 1)], 6.0: [Request("stop", None, "test", 2)]})
    t = rig.trace.array("t_s")
    left, right = leg_modes(rig, 0), leg_modes(rig, 1)
    assert (left == right).mean() > 0.999  # a cycle apart at most, at a change
    holding = t[left == "holding"]
    assert holding.size and holding.min() < 11.0 and holding.max() >= 12.0  # held while the right leg pushed
    left_tau = np.abs(rig.legs[0].trace.array("tau_hat")[left == "holding"]).max()
    assert left_tau < 1.0  # the left patient relaxed all along: held for the right one
    assert left[-1] == "idle" and right[-1] == "idle"


# -- two legs, the real processes: a bus and an emulator per leg, one daemon ------------------------
@pytest.fixture
def legs_rig(bus, tmp_path):
    from support.legs import BilateralRig

    r = BilateralRig(bus, tmp_path)
    yield r
    r.close()


def recorded(rig: Any) -> tuple[list[dict[str, Any]], list[tuple[int, str]]]:
    """The daemon's cycle rows and (stamp, message) events."""
    from exoctl.record.mcaplog import read_messages, record_files

    rows: list[dict[str, Any]] = []
    events: list[tuple[int, str]] = []
    for path in record_files(Path(rig.mcap)):
        for topic, log_ns, m in read_messages(path, {"/exo/cycle", "/exo/events"}):
            if topic == "/exo/cycle":
                rows.append(m)
            else:
                events.append((log_ns, m["message"]))
    return rows, events


@pytest.mark.slow
@pytest.mark.bus_layer
def test_two_legs_on_two_buses_walk_and_track_within_twice_the_offline_simulator(legs_rig: Any) -> None:
    from exoctl.app.demo import reference_run, steady_mask
    from exoctl.record.score import joined_truth, load_session, load_truth, score

    legs_rig.require_steady_loop()
    for leg in ("left", "right"):
        legs_rig.start_leg(leg, "patient.scenario=paper-eq33", *(["patient.options.lag=0.5"] if leg == "right" else []))
    daemon = legs_rig.start_daemon("--autostart", "--duration", "14")
    assert daemon.wait_exit(90) == 0, daemon.stderr[-2000:]
    legs_rig.close()  # the emulators' truth files complete
    session = load_session([legs_rig.mcap])
    truth = joined_truth([load_truth(legs_rig.truths[leg]) for leg in ("left", "right")])
    m = score(session, truth)
    assert m["joints"] == ["left_hip", "left_knee", "right_hip", "right_knee"]
    cfg = load_config(legs_rig.config_paths())
    ref = reference_run(cfg, "paper-eq33", 14.0, 0)
    # away from the host's pauses (demo.steady_mask), as one leg's walk is judged (test_daemon.py)
    steady = steady_mask(session.t_s, session.lateness_us, settle_s=0.5, stale=session.stale) & session.walking
    late = int((session.lateness_us > 3000).sum())  # what put the rest aside: the host's figures
    assert steady.sum() > 0.5 * session.walking.sum(), (
        f"steady {steady.sum()} of {session.walking.sum()} walking cycles; stale {int(session.stale.sum())}, "
        f"woke over 3 ms late {late}, median work {np.median(session.work_us):.0f} µs"
    )
    rms_steady = np.sqrt(np.mean((session.q_r - session.q)[steady] ** 2, axis=0))
    for j, name in enumerate(m["joints"]):
        assert rms_steady[j] < 2 * ref["tracking_rmse_rad"][j], (name, rms_steady, m["tracking_rmse_rad"], ref)
        assert m["tracking_max_rad"][j] < 0.35, (name, m["tracking_max_rad"])  # never near the tracking limit
        assert m["estimation_rmse_nm"][j] < 0.5, (name, m["estimation_rmse_nm"])
    modes = set(session.mode)
    assert "fault" not in modes and "active" in modes


def fault_events(events: list[tuple[int, str]]) -> list[tuple[int, str]]:
    return [(t, e) for t, e in events if "→ fault" in e]


def test_a_fault_on_the_right_knee_stops_the_left_leg_too_on_the_real_processes(legs_rig: Any) -> None:
    legs_rig.start_leg("left", "patient.scenario=none")
    at_s = 4.0  # past the start blend, and soon (one CPU: before a host's pause faults a leg)
    legs_rig.start_leg("right", "patient.scenario=none", f'faults.errors=[{{"motor": 2, "code": 2, "at_s": {at_s}}}]')
    legs_rig.start_daemon("--autostart")
    with legs_rig.client() as c:
        from support.rig import wait_mode

        st = wait_mode(c, "fault", 30.0 * (5 if legs_rig.single_cpu else 1))
        assert list(st["motors"]) == ["left_hip", "left_knee", "right_hip", "right_knee"]
        assert st["legs"] == {
            "left": {"mode": "fault", "stop_phase": None},
            "right": {"mode": "fault", "stop_phase": None},
        }
        if not legs_rig.single_cpu:  # one CPU, two emulators and the loop: a CLI's start found no answer in 10 s
            time.sleep(0.5)
            status_cli = legs_rig.cli("status")
            out = status_cli.stdout
            assert status_cli.returncode == 0 and "right_knee" in out and "legs: left fault, right fault" in out, out
    legs_rig.close()
    rows, events = recorded(legs_rig)
    faults = fault_events(events)
    assert len(faults) == 2, faults
    (t_first, first), (t_coupled, coupled) = faults
    # one CPU: a 50-120 ms pause may fault either leg first (its own fault, a correct one);
    # the rule under test, the other leg follows naming it, holds whichever it was
    leg = "right" if "right_" in first else "left"
    assert "right_knee" in first or (legs_rig.single_cpu and f"{leg}_" in first), faults
    assert f"{leg} leg:" in coupled, faults
    cfg = load_config(legs_rig.config_paths())
    bound_ns = (cfg.safety.feedback_timeout_ms * 1e-3 + 2 * cfg.loop.period_us * 1e-6) * 1e9
    assert t_coupled - t_first <= bound_ns, (t_coupled - t_first) / 1e6
    after = [r for r in rows if r["mode"] == "fault"][5:]
    tau_lsb = 36.0 / 4095  # the 12-bit torque field's step: zero as the drivers decode it
    worst = max(max(abs(x) for x in r["tau_sent_nm"]) for r in after)
    assert after and worst <= tau_lsb and all(min(r["kd_sent_nms"]) > 0 for r in after), worst  # both damped


# -- the record, the status and the screens name every joint ----------------------------------------
def four_joint_row(layout: Any, k: int, non_finite: bool = False) -> tuple[Any, ...]:
    values: list[Any] = []
    for f in layout.fields:
        if f.name == "seq":
            values.append(k)
        elif f.name == "stamp_ns":
            values.append(1_766_000_000_000_000_000 + k)
        elif f.name in ("mode", "stop_phase"):
            values.append(1)
        elif f.code in "?B":
            values += [1] * f.count
        elif f.code == "h":
            values += [31 + i for i in range(f.count)]
        else:
            values += [0.1 * (1 + i) + k for i in range(f.count)]
    if non_finite:
        values[layout.index["feedback_age_ms"] + 3] = float("inf")
    return layout.unpack(layout.struct.pack(*values))  # as the interface reads it (bools as bools)


def test_a_four_joint_row_names_its_joints_and_encodes_as_its_dict_in_strict_json() -> None:

    from exoctl.record.records import ONE_LEG, joint_states, row_joints, row_layout
    from exoctl.record.schemas import cycle_schema
    from exoctl.record.strict_json import dumps, loads

    names = ("left_hip", "left_knee", "right_hip", "right_knee")
    lay = row_layout(names)
    assert (
        row_layout(names) is lay
        and lay.size > ONE_LEG.size
        and cycle_schema(lay)["properties"]["q_rad"]["minItems"] == 4
    )
    for non_finite in (False, True):  # the fast template, and the slow path of a row holding inf
        v = four_joint_row(lay, 7, non_finite)
        d = lay.to_dict(v)
        assert loads(lay.cycle_json(v)) == loads(dumps(d))  # strict JSON: a non-finite number as null
        assert d["joints"] == list(names) and len(d["q_rad"]) == 4 and d["temperature_c"] == [31, 32, 33, 34]
        js = loads(lay.joint_states_json(v))
        assert js == loads(dumps(joint_states(d))) and [j["name"] for j in js["joints"]] == list(names)
    buf = bytearray(lay.size)
    kw = {f.name: v[i : i + f.count] if f.count > 1 else v[i] for f, i in lay.slices}
    lay.pack_row(buf, 0, **kw)
    assert lay.unpack(bytes(buf)) == v
    old = {k: x for k, x in ONE_LEG.to_dict(ONE_LEG.unpack(bytes(ONE_LEG.size))).items() if k != "joints"}
    assert row_joints(old) == ["hip", "knee"]  # a version-2 row (one leg, no "joints")


def test_status_and_monitor_screens_show_four_joints_and_one_leg_still_two() -> None:
    from exoctl.app.operator import _monitor_screen, format_status
    from exoctl.record.records import ONE_LEG, row_layout

    names = ("left_hip", "left_knee", "right_hip", "right_knee")
    lay = row_layout(names)
    four = _monitor_screen(lay.to_dict(four_joint_row(lay, 3)), {}, 10, 0)
    assert [line.split()[0] for line in four.splitlines()[2:6]] == list(names)
    two = _monitor_screen(ONE_LEG.to_dict(four_joint_row(ONE_LEG, 3)), {"tau_ext_nm": [1.0, 2.0]}, 10, 0)
    assert [line.split()[0] for line in two.splitlines()[2:4]] == ["hip", "knee"] and "+1.00" in two
    motors = {n: {"id": 1 + i % 2, "model": "AK80-9", "position_rad": 0.1} for i, n in enumerate(names)}
    legs = {"left": {"mode": "fault"}, "right": {"mode": "fault"}}
    st = {"robot": "leg1", "mode": "fault", "motors": motors, "legs": legs}
    text = format_status(st)
    assert "legs: left fault, right fault" in text and all(f"  {n} " in text for n in names)


@pytest.mark.slow
def test_a_shutdown_ends_the_session_when_the_legs_release_cycles_apart(tmp_path: Path) -> None:
    """Each leg's machine says `finished` in the one cycle its release ends; when the right
    patient's push makes the legs release a cycle or two apart, the session still ends
    (found in a demo: both legs holding at zero torque, the loop running on until killed)."""
    from exoctl.core.modes import RequestKind

    push = ["patient.scenario=step", "patient.options.torque_nm=[4.0, 2.0]", "patient.options.start_s=2.0"]
    rig = bilateral_rig(tmp_path, [*push, "patient.options.end_s=11.0"], ["patient.scenario=none"])
    rig.run(30.0, {0.0: [Request("start", None, "test", 1)], 6.0: [Request(RequestKind.SHUTDOWN, None, "test", 0)]})
    t = rig.trace.array("t_s")
    assert rig.robot.decision.finished and t[-1] < 14.0, t[-1]
    assert all(rig.robot._ended)


@pytest.mark.slow  # seconds: beyond the fast tier
def test_a_report_of_two_legs_takes_each_legs_truth_and_refuses_one_in_a_line(tmp_path: Path) -> None:
    """exoctl report on a four-joint record: each leg's truth joined; one leg's alone is refused."""
    from exoctl.record.mcaplog import ChannelSpec, McapLogger
    from exoctl.record.records import row_layout, truth_record
    from exoctl.record.schemas import TRUTH_SCHEMA
    from exoctl.runtime.interface import channels

    lay = row_layout(("left_hip", "left_knee", "right_hip", "right_knee"))
    rec = McapLogger(str(tmp_path), "rec", channels(lay), path=str(tmp_path / "rec.mcap"))
    t0 = 1_766_000_000_000_000_000
    for k in range(400):
        v = list(four_joint_row(lay, 0))
        v[lay.index["seq"]], v[lay.index["t_s"]], v[lay.index["stamp_ns"]] = k, k * 1e-3, t0 + k * 1_000_000
        v[lay.index["mode"]] = 1  # walking
        rec.log("/exo/cycle", lay.cycle_json(tuple(v)), t0 + k * 1_000_000)
    rec.close()
    truths = []
    for leg in ("left", "right"):
        t = McapLogger(
            str(tmp_path),
            leg,
            {"/sim/truth": ChannelSpec("/sim/truth", "exoctl.SimTruth", TRUTH_SCHEMA)},
            path=str(tmp_path / f"truth-{leg}.mcap"),
        )
        for k in range(0, 400, 4):
            r = truth_record(k * 1e-3, (0.0, 0.0, 0.0, 0.0), (1.0, 2.0), (0.0, 0.0), [False, False])
            r["stamp_ns"] = t0 + k * 1_000_000
            t.log("/sim/truth", json.dumps(r).encode(), t0 + k * 1_000_000)
        t.close()
        truths.append(str(tmp_path / f"truth-{leg}.mcap"))
    base = ["exoctl.app.cli", "report", str(tmp_path / "rec.mcap"), "--json", "--out", str(tmp_path / "out")]
    both = run(*base, "--truth", truths[0], "--truth", truths[1])
    assert both.returncode == 0, both.stderr
    m = json.loads(both.stdout)
    assert m["joints"] == ["left_hip", "left_knee", "right_hip", "right_knee"] and len(m["estimation_rmse_nm"]) == 4
    one = run(*base, "--truth", truths[0])
    lines = one.stderr.strip().splitlines()
    assert one.returncode == 2 and len(lines) == 1 and "give each leg's --truth" in lines[0], one.stderr


def test_legs_on_one_bus_each_read_their_own_motors_replies_and_nothing_waits() -> None:
    import collections

    from exoctl.wire.shared_bus import SharedBus

    class Link:
        def __init__(self) -> None:
            self.frames: collections.deque[Any] = collections.deque()
            self.sent: list[tuple[int, bytes]] = []

        def recv(self, timeout_s: float | None) -> Any:
            return self.frames.popleft() if self.frames else None

        def send(self, arbitration_id: int, data: bytes) -> bool:
            self.sent.append((arbitration_id, data))
            return True

        def fileno(self) -> int:
            return 7

        def describe(self) -> str:
            return "test bus"

    class Frame:
        def __init__(self, motor: int) -> None:
            self.data = bytes([motor, 0, 0, 0, 0, 0])

    link = Link()
    left, right = SharedBus(link, [[1, 2], [3, 4]]).views
    for motor in (3, 1, 4, 2, 9):
        link.frames.append(Frame(motor))
    assert [left.recv(0.0).data[0] for _ in range(3)] == [1, 2, 9]  # a stranger's: the first leg counts it
    assert left.recv(0.0) is None
    assert [right.recv(0.0).data[0] for _ in range(2)] == [3, 4] and right.recv(0.0) is None
    t0 = time.monotonic()
    assert right.recv(0.01) is None and time.monotonic() - t0 < 0.5  # waits no longer than asked
    assert right.send(3, b"x") and link.sent == [(3, b"x")] and right.fileno() == 7


def test_the_consoles_joints_come_from_the_signed_status_never_from_a_sample() -> None:
    """Telemetry samples are not signed: a local peer's sample naming a thousand joints must
    not reshape the page; the daemon's status (signed) names them."""
    from exoctl.app.console import Feed

    feed = Feed(every=1)
    sample = {"t_s": 1.0, "stamp_ns": 1, "mode": "idle", "q_d_rad": [0, 0], "q_r_rad": [0, 0], "q_rad": [0, 0]}
    feed.on_telemetry("k", json.dumps({**sample, "tau_ext_hat_nm": [0, 0], "joints": ["x"] * 1000}).encode())
    assert feed.joints == ["hip", "knee"]
    names = ["left_hip", "left_knee", "right_hip", "right_knee"]
    feed.on_status("k", json.dumps({"stamp_ns": 2, "mode": "idle", "joints": names}).encode())
    assert feed.joints == names
    feed.on_status("k", json.dumps({"stamp_ns": 3, "mode": "idle", "joints": ["y" * 500]}).encode())
    assert feed.joints == names  # not a list a page draws: kept as it was


def test_the_recorder_joins_two_legs_values_in_joint_order_each_cycle(tmp_path: Path) -> None:
    from exoctl.core.modes import Request
    from exoctl.record.records import row_layout
    from exoctl.runtime.ipc import Region
    from exoctl.runtime.loop import Counters, FixedRateLoop, Histogram
    from exoctl.runtime.recorder import CycleRecorder
    from exoctl.runtime.shared import COUNTERS, HISTOGRAMS, shared_layout

    rig = bilateral_rig(tmp_path, [])
    with Region.create(shared_layout(rig.cfg)) as region:
        counters = Counters(COUNTERS, region.counters())
        hists = [Histogram(*region.histogram_buffers(i)) for i in range(len(HISTOGRAMS))]
        loop = FixedRateLoop(rig.cfg.loop.period_us, 0, stats=counters)
        ports = [leg.motors for leg in rig.legs]
        rows = region.rows()
        recorder = CycleRecorder(rows, rig.robot, ports, loop, counters, hists[2:])
        lay = row_layout(rig.cfg.joint_names)
        period_ns = int(rig.period_s * 1e9)
        checked = 0
        for k in range(1500):
            rig.advance(rig.t0_ns + k * period_ns)
            for port in ports:
                port.drain()
            start = [Request("start", None, "test", 1)] if k == 0 else []
            outs = rig.robot.update(rig.robot.read(ports, k * rig.period_s, rig.t0_ns + k * period_ns, start))
            rig.robot.write(ports, outs)
            recorder.record(k * rig.period_s, outs, 0, fill_histograms=False)
            (raw,) = rows.read(1)
            row = lay.to_dict(lay.unpack(raw))
            assert row["q_rad"] == [*outs[0].q, *outs[1].q]
            assert row["tau_ext_hat_nm"] == [*outs[0].result.tau_ext_nm, *outs[1].result.tau_ext_nm]
            assert row["tau_sent_nm"] == [*rig.robot.cores[0].sent_nm, *rig.robot.cores[1].sent_nm]
            assert row["estimate_valid"] == (outs[0].estimate_valid and outs[1].estimate_valid)
            assert row["stale"] == (outs[0].stale or outs[1].stale)
            checked += row["estimate_valid"]
        assert checked > 500  # the walk's estimate became valid: the and of two true flags was seen


def test_a_set_that_tightens_the_range_reaches_a_leg_with_limits_of_its_own(tmp_path: Path) -> None:
    from exoctl.config.params import LiveParams, apply_changes
    from exoctl.core.modes import RequestKind
    from exoctl.engine.robot import Robot

    own = "position_min_rad = [-0.3, -0.2]\nposition_max_rad = [0.5, 1.2]"
    cfg = load_config(
        overlay(
            tmp_path, leg("left", 1, 2, own) + leg("right", 3, 4, '[legs.bus]\nchannel = "vcan1"\nudp_port = 43114')
        )
    )
    robot = Robot(cfg, cfg.loop.period_us * 1e-6)
    live = LiveParams.from_config(cfg)

    def applied(changes: dict[str, Any], k: int) -> tuple[Any, Any]:
        new = apply_changes(live, changes, cfg.safety)  # what the interface checked
        got = robot._for_leg(k, Request(RequestKind.SET, new, "t", 1)).payload
        return got.safety.position_min_rad, got.safety.position_max_rad

    # an unrelated set: each leg keeps its own range (left's own, right's the robot's)
    assert applied({"admittance.kd": [50.0, 40.0]}, 0) == ((-0.3, -0.2), (0.5, 1.2))
    assert applied({"admittance.kd": [50.0, 40.0]}, 1) == (cfg.safety.position_min_rad, cfg.safety.position_max_rad)
    # tightened robot-wide below the left leg's own: both legs take it (it was answered ok
    # and the left leg kept its own 0.5 / 1.2 before)
    assert applied({"safety.position_max_rad": [0.4, 1.0]}, 0) == ((-0.3, -0.2), (0.4, 1.0))
    assert applied({"safety.position_max_rad": [0.4, 1.0]}, 1)[1] == (0.4, 1.0)
    # tightened, but not as far as the left leg's own: the left keeps its tighter own
    assert applied({"safety.position_min_rad": [-0.5, -0.1]}, 0)[0] == (-0.3, -0.1)


@pytest.mark.slow
def test_one_legs_hot_motor_stops_both_legs_safely(tmp_path: Path) -> None:
    """Only the right leg's drivers heat (ambient 56 °C, 5 s): at its hip's 80 °C both legs
    stop by the hold → release path, together, with no fault on either."""
    heat = ["driver.ambient_c=56", "driver.thermal_time_constant_s=5", "driver.thermal_c_per_nm2=8"]
    rig = bilateral_rig(tmp_path, heat, ["patient.scenario=none"])
    rig.run(40.0, {0.0: [Request("start", None, "test", 1)]}, until=lambda out: out.mode.value == "idle")
    events = [e for _, e in rig.legs[0].trace.events]
    assert not any("→ fault" in e for e in events), events
    stops = [e for e in events if "stop requested by exoctld (right_" in e and " °C)" in e]
    assert len(stops) == 1, events
    for k in (0, 1):
        m = leg_modes(rig, k)
        first_stop = int(np.flatnonzero(m == "stopping")[0])
        assert m[-1] == "idle" and abs(first_stop - int(np.flatnonzero(leg_modes(rig, 1 - k) == "stopping")[0])) <= 1
