"""The robustness study: the paper's two experiments swept over what a real leg, bus and
loop change, each axis against the nominal point (the paper's perfect conditions).

The daemon's model stays the paper's; the plant, the bus and the rate change. Every
point runs paper-observer (SHESO and ESO on the hip, eq. 32, computed-torque PD) and
paper-tracking (eq. 33 from 5 s, admittance on SHESO; ASMC and SMC). Runs are
independent and go to parallel processes. Remedies (identified masses, friction
feed-forward) run as their own records beside the plain ones. (Scheduling SHESO's
bandwidth with the rate was tried and left out: the observer holds down to 250 Hz as
tuned, and scaling its gains down made it worse, 1.37 against 0.36 N·m at 250 Hz.)
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from exoctl.config.settings import SafetyConfig
from exoctl.core.friction import Friction
from exoctl.core.identify import POSES, fit_gravity, identified_link
from exoctl.core.metrics import error_metrics, max_abs, rmse
from exoctl.core.model import LegModel, LinkParams
from exoctl.core.patient import PaperEq32, PaperEq33
from exoctl.sim.offline import WIRE_S, SimSettings, simulate
from exoctl.wire.protocol import AK80_9

#: axis → (values, nominal value); masses and COM are factors, friction in N·m·s/rad and
#: N·m (both joints), latency the round trip in ms (a quarter of it as jitter each way),
#: quantisation 0 / 1 (off / the AK80-9's 16-bit position, 12-bit velocity and torque), the
#: walking speed in km/h (the normal gait; every other axis walks the base settings' gait)
AXES: dict[str, tuple[tuple[float, ...], float]] = {
    "mass": ((0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4), 1.0),
    "mass_thigh": ((0.6, 0.8, 1.0, 1.2, 1.4), 1.0),
    "mass_shank": ((0.6, 0.8, 1.0, 1.2, 1.4), 1.0),
    "com": ((0.8, 0.9, 1.0, 1.1, 1.2), 1.0),
    "friction_viscous": ((0.0, 0.05, 0.1, 0.2, 0.5), 0.0),
    "friction_coulomb": ((0.0, 0.1, 0.25, 0.5, 1.0), 0.0),
    "latency_ms": ((0.0, 0.25, 0.5, 1.0, 2.0, 3.0), 0.0),
    "quantisation": ((0.0, 1.0), 0.0),
    "rate_hz": ((250.0, 500.0, 1000.0, 2000.0), 1000.0),
    "speed_kmh": ((1.0, 2.0, 3.0, 4.0), 2.0),  # the normal gait at this walking speed (docs/gait.md)
}
#: the standard remedy per axis, and its name in the records
REMEDIES = {
    "mass": "identified",
    "mass_thigh": "identified",
    "mass_shank": "identified",
    "com": "identified",
    "friction_viscous": "friction_ff",
    "friction_coulomb": "friction_ff",
}
START_S = 5.0  # eq. 33 from here (as exoctl sim)
# The rate axis walks the loop as the bus runs it (each cycle reads the reply to the previous
# cycle's command, WIRE_S on the wire, through the MIT codec): without it the light leg looked
# stable at 250 Hz, and over the bus its knee hit the velocity limit 6 s into every walk
# (sim/stability.py).


@dataclass(frozen=True)
class Task:
    """One point of a study's sweep: the setting changed, and what to run there."""

    axis: str
    value: float
    experiment: str  # paper-observer | paper-tracking
    method: str  # for paper-tracking: the controller; for paper-observer: "observers" (both)
    remedy: str | None = None


def plant_link(model: LinkParams, axis: str, value: float) -> LinkParams:
    if axis == "mass":
        return replace(model, m1_kg=model.m1_kg * value, m2_kg=model.m2_kg * value)
    if axis == "mass_thigh":
        return replace(model, m1_kg=model.m1_kg * value)
    if axis == "mass_shank":
        return replace(model, m2_kg=model.m2_kg * value)
    if axis == "com":
        return replace(model, d1_m=model.d1_m * value, d2_m=model.d2_m * value)
    return model


def hold_torques(
    plant: LinkParams, poses: Sequence[tuple[float, float]] = POSES, dt_s: float = 1e-3
) -> list[tuple[float, float]]:
    """The torque that holds the (unknown) plant still at each pose: a PID hold run to rest,
    averaged over its last 1 s of 8 (what a lab measures before the session)."""
    leg = LegModel(plant)
    out = []
    for q_star in poses:
        x = (q_star[0], q_star[1], 0.0, 0.0)
        integ = [0.0, 0.0]
        taus = []
        for k in range(8000):
            e = (q_star[0] - x[0], q_star[1] - x[1])
            integ = [integ[0] + e[0] * dt_s, integ[1] + e[1] * dt_s]
            tau = (60.0 * e[0] - 3.0 * x[2] + 120.0 * integ[0], 60.0 * e[1] - 3.0 * x[3] + 120.0 * integ[1])
            for _ in range(2):
                x = leg.rk4_step(x[0], x[1], x[2], x[3], tau[0], tau[1], dt_s / 2)
            if k >= 7000:
                taus.append(tau)
        out.append((float(np.mean([t[0] for t in taus])), float(np.mean([t[1] for t in taus]))))
    return out


def settings_for(base: SimSettings, axis: str, value: float, remedy: str | None) -> SimSettings:
    s = replace(base, plant_link=plant_link(base.link, axis, value))
    if axis == "friction_viscous":
        s = replace(s, plant_viscous_nms=(value, value))
    elif axis == "friction_coulomb":
        s = replace(s, plant_coulomb_nm=(value, value))
    elif axis == "latency_ms":
        half = value * 1e-3 / 2
        s = replace(s, bus_delay_s=half, reply_delay_s=half, bus_jitter_s=value * 1e-3 / 4)
    elif axis == "quantisation":
        s = replace(s, quantize=AK80_9 if value else None)
    elif axis == "rate_hz":  # as the bus runs it: a slower rate reads a reply a whole (longer) cycle old
        dt = 1.0 / value
        s = replace(
            s,
            control_dt_s=dt,
            plant_dt_s=min(base.plant_dt_s, dt / 2),
            bus_delay_s=max(base.bus_delay_s, WIRE_S),
            quantize=base.quantize or AK80_9,
        )
    elif axis == "speed_kmh":
        s = replace(s, gait=replace(base.gait, kind="normal", speed_kmh=value))
    if remedy == "identified":
        g1, g2 = fit_gravity(POSES, hold_torques(s.plant_link or s.link))
        s = replace(s, link=identified_link(base.link, g1, g2))
    elif remedy == "friction_ff":
        s = replace(s, friction_ff=Friction(viscous_nms_per_rad=s.plant_viscous_nms, coulomb_nm=s.plant_coulomb_nm))
    return s


def would_fault(rec: Any, limits: SafetyConfig) -> str | None:
    """The first of the shipped safety limits the run would have broken (None: none)."""
    checks = (
        ("velocity", np.abs(rec.dq), limits.velocity_max_radps),
        ("tracking", np.abs(rec.q_r - rec.q), limits.tracking_error_max_rad),
        ("torque", np.abs(rec.tau_nm), limits.torque_max_nm),
    )
    first: tuple[float, str] | None = None
    for name, values, lim in checks:
        for j in (0, 1):
            over = np.flatnonzero(values[:, j] > lim[j])
            if over.size and (first is None or rec.t_s[over[0]] < first[0]):
                first = (float(rec.t_s[over[0]]), f"{name} {('hip', 'knee')[j]} at {rec.t_s[over[0]]:.2f} s")
    for j in (0, 1):
        out = np.flatnonzero((rec.q[:, j] < limits.position_min_rad[j]) | (rec.q[:, j] > limits.position_max_rad[j]))
        if out.size and (first is None or rec.t_s[out[0]] < first[0]):
            first = (float(rec.t_s[out[0]]), f"position {('hip', 'knee')[j]} at {rec.t_s[out[0]]:.2f} s")
    return first[1] if first else None


def run_task(task: Task, base: SimSettings) -> list[dict[str, Any]]:
    """The records of one run: two (SHESO, ESO) for paper-observer, one for a controller."""
    s = settings_for(base, task.axis, task.value, task.remedy)
    head = {"axis": task.axis, "value": task.value, "experiment": task.experiment, "remedy": task.remedy}
    if task.experiment == "paper-observer":
        try:
            rec = simulate(s, PaperEq32(seed=s.seed, sample_s=1e-3), "pd", ("eso", "sheso"), admittance_on=False)
        except FloatingPointError:
            return [{**head, "method": m, "metrics": None, "stable": False} for m in ("sheso", "eso")]
        out = []
        for m in ("sheso", "eso"):
            err = rec.tau_ext_nm[:, 0] - rec.estimates_nm[m][:, 0]
            errors = error_metrics(err, s.control_dt_s)
            bias = float(np.mean(-err))  # τ̂ − τ: what the estimate adds that the patient did not do
            stable = bool(np.isfinite(errors["rmse"]) and errors["rmse"] < 100.0)
            out.append({**head, "method": m, "metrics": {**errors, "bias_nm": bias}, "stable": stable})
        return out
    try:
        rec = simulate(s, PaperEq33(start_s=START_S), task.method, ("sheso",), admittance_on=True)
    except FloatingPointError:
        return [{**head, "method": task.method, "metrics": None, "stable": False, "would_fault": "diverged"}]
    err = rec.q_r - rec.q
    after = rec.t_s >= START_S
    est_err = rec.tau_ext_nm[after] - rec.estimates_nm["sheso"][after]
    metrics: dict[str, list[float]] = {
        "tracking_rmse_rad": [rmse(err[:, j]) for j in (0, 1)],
        "tracking_max_rad": [max_abs(err[:, j]) for j in (0, 1)],
        "estimation_rmse_nm": [rmse(est_err[:, j]) for j in (0, 1)],
    }
    if rec.k_hat_nm is not None:
        metrics["k_hat_final_nm"] = [float(v) for v in rec.k_hat_nm[-1]]
    stable = bool(all(math.isfinite(v) and v < 1.0 for v in metrics["tracking_max_rad"]))
    return [
        {
            **head,
            "method": task.method,
            "metrics": metrics,
            "stable": stable,
            "would_fault": would_fault(rec, SafetyConfig()),
        }
    ]


def tasks_for(axes: Sequence[str], remedies: bool = True) -> list[Task]:
    out: list[Task] = []
    for axis in axes:
        values, nominal = AXES[axis]
        for remedy in (None, REMEDIES.get(axis) if remedies else None):
            if remedy is None and out and any(t.axis == axis and t.remedy is None for t in out):
                continue
            for v in values:
                if remedy is not None and v == nominal:
                    continue  # at the nominal point a remedy has nothing to remedy
                out.append(Task(axis, v, "paper-observer", "observers", remedy))
                out += [Task(axis, v, "paper-tracking", c, remedy) for c in ("asmc", "smc")]
    return out


def _work(args: tuple[Task, SimSettings]) -> list[dict[str, Any]]:
    return run_task(*args)


def run_study(
    base: SimSettings,
    axes: Sequence[str],
    jobs: int | None = None,
    remedies: bool = True,
    progress: Callable[[float], None] | None = None,
) -> list[dict[str, Any]]:
    """Every point of the axes (and its remedy), in `jobs` processes; the records in task order."""
    unknown = [a for a in axes if a not in AXES]
    if unknown:
        raise ValueError(f"unknown axis {unknown[0]!r} (known: {', '.join(AXES)})")
    tasks = tasks_for(axes, remedies)
    jobs = jobs or min(len(tasks), os.cpu_count() or 1)
    results: list[list[dict[str, Any]]] = [[] for _ in tasks]
    if jobs > 1 and "fork" in mp.get_all_start_methods():
        with mp.get_context("fork").Pool(jobs) as pool:
            it = pool.imap(_work, [(t, base) for t in tasks], chunksize=1)
            for i, res in enumerate(it):
                results[i] = res
                if progress:
                    progress((i + 1) / len(tasks))
    else:
        for i, t in enumerate(tasks):
            results[i] = run_task(t, base)
            if progress:
                progress((i + 1) / len(tasks))
    return [r for rs in results for r in rs]
