"""SHESO and ESO: the implicit sliding variable, convergence, stability at 1 kHz."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exoctl.core.model import EXO_PARAMS, WINTER_PARAMS
from exoctl.core.observer import sliding_tanh, solve_sliding_variable
from exoctl.core.patient import Step
from exoctl.sim.offline import SimSettings, simulate

SETS = {"exo": EXO_PARAMS, "winter": WINTER_PARAMS}


@pytest.mark.parametrize("a", [0.0, 0.5, 45.0, 39.0, 500.0])
@pytest.mark.parametrize("b", [0.0, 1e-9, -3e-4, 0.02, -0.7, 5.0, -80.0, 1e4])
def test_sliding_variable_solves_the_implicit_equation(a: float, b: float) -> None:
    s = solve_sliding_variable(a, b)
    assert s + a * math.tanh(s) == pytest.approx(b, rel=1e-12, abs=1e-15)
    assert sliding_tanh(a, b) == pytest.approx(math.tanh(s), rel=1e-12, abs=1e-15)


def test_sliding_variable_is_monotone_in_b() -> None:
    bs = np.linspace(-3, 3, 601)
    ss = [solve_sliding_variable(45.0, float(b)) for b in bs]
    assert np.all(np.diff(ss) > 0)


class Sine:
    def __init__(self, amp: tuple[float, float], w: float) -> None:
        self.amp, self.w = amp, w

    def __call__(self, t, q, dq):
        return self.amp[0] * math.sin(self.w * t), self.amp[1] * math.cos(self.w * t)


def run(name: str, patient, duration_s: float = 6.0, observers=("sheso", "eso"), control_dt_s: float = 1e-3):
    settings = SimSettings(
        SETS[name], duration_s=duration_s, control_dt_s=control_dt_s, plant_dt_s=min(5e-4, control_dt_s)
    )
    return simulate(settings, patient, "pd", observers, admittance_on=False)


@pytest.mark.parametrize("name", SETS)
def test_sheso_converges_on_a_constant_torque(name: str) -> None:
    rec = run(name, Step(torque_nm=(2.0, -1.5), start_s=0.0), duration_s=4.0)
    err = rec.tau_ext_nm - rec.estimates_nm["sheso"]
    late = rec.t_s > 2.0
    assert np.max(np.abs(err[late])) < 1e-3
    # and it is faster than the ESO: at 0.5 s SHESO is already far closer
    at = np.searchsorted(rec.t_s, 0.5)
    eso_err = rec.tau_ext_nm - rec.estimates_nm["eso"]
    assert np.abs(err[at]).max() < 0.5 * np.abs(eso_err[at]).max()


@pytest.mark.parametrize("name", SETS)
def test_sheso_tracks_a_sinusoidal_torque(name: str) -> None:
    rec = run(name, Sine((3.0, 1.5), 2.0), duration_s=6.0)
    err = rec.tau_ext_nm - rec.estimates_nm["sheso"]
    late = rec.t_s > 2.0
    rms = np.sqrt(np.mean(err[late] ** 2, axis=0))
    assert np.all(rms < 0.1 * np.array([3.0, 1.5])), rms  # within 10 % of the amplitude
    eso_rms = np.sqrt(np.mean((rec.tau_ext_nm - rec.estimates_nm["eso"])[late] ** 2, axis=0))
    assert np.all(rms < 0.5 * eso_rms)


@pytest.mark.parametrize("name", SETS)
def test_sheso_follows_a_step_within_half_a_second(name: str) -> None:
    rec = run(name, Step(torque_nm=(3.0, 2.0), start_s=1.0), duration_s=3.0)
    err = rec.tau_ext_nm - rec.estimates_nm["sheso"]
    before = rec.t_s < 1.0
    # No torque, (almost) no estimate: what remains is the O(dt²) discretisation of a
    # leg that moves within each period (holding the newest sample gave ~2e-3 N·m).
    assert np.max(np.abs(err[before])) < 1e-4
    settled = rec.t_s > 1.5
    assert np.max(np.abs(err[settled])) < 0.02


@pytest.mark.slow
@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("control_dt_s", [2e-3, 1e-3, 5e-4])
def test_observers_stay_stable_at_the_control_rate(name: str, control_dt_s: float) -> None:
    rec = run(name, Sine((3.0, 2.0), 2.0), duration_s=8.0, control_dt_s=control_dt_s)
    for obs in ("sheso", "eso"):
        est = rec.estimates_nm[obs]
        assert np.all(np.isfinite(est))
        assert np.abs(est[rec.t_s > 4.0]).max() < 6.0  # bounded near the true ±3 N·m


def test_eso_converges_on_a_constant_torque() -> None:
    rec = run("exo", Step(torque_nm=(1.0, 1.0), start_s=0.0), duration_s=5.0, observers=("eso",))
    err = rec.tau_ext_nm - rec.estimates_nm["eso"]
    assert np.max(np.abs(err[rec.t_s > 3.0])) < 1e-2
