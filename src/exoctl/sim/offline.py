"""Offline closed-loop simulation (paper Section 4), no I/O but the progress callback.

The plant is the leg integrated with RK4 at `plant_dt_s` (the patient's torque
evaluated at each sub-step's midpoint and held over it); observers, admittance and
controller run at `control_dt_s` with zero-order hold on the torque. The patient's
torque acts on the plant only: the controller never sees it.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from exoctl.config.settings import ExoConfig, GaitConfig
from exoctl.core.admittance import Admittance, AdmittanceParams
from exoctl.core.control import Asmc, AsmcParams, SmcParams, make_controller
from exoctl.core.friction import Friction
from exoctl.core.metrics import error_metrics, max_abs, rmse
from exoctl.core.model import LegModel, LinkParams
from exoctl.core.observer import EsoGains, ShesoGains, make_observer
from exoctl.core.patient import PaperEq32, PaperEq33, PatientTorque
from exoctl.core.pipeline import ControlPipeline
from exoctl.core.vocabulary import JOINTS
from exoctl.sim.wire_delay import DelayLine
from exoctl.wire.protocol import MotorLimits, float_to_uint, uint_to_float

Progress = Callable[[float], None]  # fraction done, 0..1
SCENARIOS = ("paper-observer", "paper-tracking")
WIRE_S = 2e-4  # a command's (and a reply's) time on a 1 Mbit/s bus: the bus model of the daemon's twins


@dataclass(frozen=True)
class SimSettings:
    """One offline run's leg, plant, gains, rates and bus model."""

    link: LinkParams
    duration_s: float = 20.0
    control_dt_s: float = 1e-3
    plant_dt_s: float = 5e-4
    seed: int = 0
    sheso: ShesoGains = ShesoGains()
    eso: EsoGains = EsoGains()
    admittance: AdmittanceParams = AdmittanceParams()
    asmc: AsmcParams = AsmcParams()
    smc: SmcParams = SmcParams()
    pd_kp: float = 400.0
    pd_kv: float = 40.0
    plant_link: LinkParams | None = None  # a mismatched plant; None: the model's own
    bus_delay_s: float = 0.0  # > 0: each command acts this long after its cycle starts
    reply_delay_s: float = 0.0  # the reply (the state when the command arrived) takes this long back
    bus_jitter_s: float = 0.0  # each one-way delay gets U(0, jitter) more (frames keep their order)
    quantize: MotorLimits | None = None  # values through the MIT codec of this motor model
    plant_viscous_nms: tuple[float, float] = (0.0, 0.0)  # joint friction of the plant, unknown to the model
    plant_coulomb_nm: tuple[float, float] = (0.0, 0.0)
    friction_ff: Friction | None = None  # the remedy: a friction model fed forward and taken out of τ̂
    phase_offset: float = 0.0  # this leg's gait and eq. 33, in their cycles behind the other leg's
    gait: GaitConfig = GaitConfig()  # its kind, speeds, amplitude and blends (its phase_offset: the field above)

    def __post_init__(self) -> None:
        for name in ("duration_s", "control_dt_s", "plant_dt_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and positive, got {v!r}")
        if self.plant_dt_s > self.control_dt_s * (1 + 1e-9):
            raise ValueError("plant_dt_s must not exceed control_dt_s")

    @classmethod
    def from_config(cls, cfg: ExoConfig, at_loop_rate: bool = False, **overrides: Any) -> SimSettings:
        """The offline run of a config: its leg, gains and [sim] section; `at_loop_rate`: at
        the daemon's period instead (the demo's references, the study's twins of a HIL run),
        the plant's step no coarser. Overrides are fields of this class."""
        sim = cfg.sim
        control_dt_s = overrides.pop("control_dt_s", cfg.loop.period_us * 1e-6 if at_loop_rate else sim.control_dt_s)
        fields: dict[str, Any] = {
            "link": cfg.model.link,
            "duration_s": sim.duration_s,
            "control_dt_s": control_dt_s,
            "plant_dt_s": min(sim.plant_dt_s, control_dt_s),
            "seed": sim.seed,
            "sheso": cfg.sheso,
            "eso": cfg.eso,
            "admittance": cfg.admittance,
            "asmc": cfg.asmc,
            "smc": cfg.smc,
            "pd_kp": sim.pd_kp,
            "pd_kv": sim.pd_kv,
            "gait": cfg.gait,
            "phase_offset": cfg.gait.phase_offset,
        }
        return cls(**(fields | overrides))


@dataclass
class SimRecord:
    """Per control period: time and joint signals, each array (N, 2) except t_s (N,)."""

    t_s: np.ndarray
    q_d: np.ndarray
    q_r: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau_nm: np.ndarray
    tau_ext_nm: np.ndarray
    estimates_nm: dict[str, np.ndarray] = field(default_factory=dict)
    k_hat_nm: np.ndarray | None = None
    gait_cycles: np.ndarray | None = None  # (N,): the gait's phase in cycles (NaN: not walking)
    wall_s: float = 0.0


def _quantizer(lim: MotorLimits | None):
    """Round trips through the MIT codec: what a reply or a command can carry."""
    if lim is None:
        return None

    def q(value: float, lo: float, hi: float, bits: int) -> float:
        return uint_to_float(float_to_uint(value, lo, hi, bits), lo, hi, bits)

    def measure(x: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        return (
            q(x[0], lim.p_min_rad, lim.p_max_rad, 16),
            q(x[1], lim.p_min_rad, lim.p_max_rad, 16),
            q(x[2], lim.v_min_radps, lim.v_max_radps, 12),
            q(x[3], lim.v_min_radps, lim.v_max_radps, 12),
        )

    def torque(t: tuple[float, float]) -> tuple[float, float]:
        return q(t[0], lim.t_min_nm, lim.t_max_nm, 12), q(t[1], lim.t_min_nm, lim.t_max_nm, 12)

    return measure, torque


def simulate(
    settings: SimSettings,
    patient: PatientTorque,
    controller: str,
    observers: Sequence[str],
    admittance_on: bool,
    progress: Progress | None = None,
    start_pose: tuple[float, float] | None = None,
) -> SimRecord:
    """One closed-loop run. observers[0] (if any) feeds admittance and controller.

    controller: 'asmc' | 'smc' | 'pd' (computed torque on q_d, no estimate used).
    start_pose: None, the leg starts on the gait (the paper's runs); else it hangs at
    rest there and the gait blends in from it (as exoctld starts).
    With settings.bus_delay_s > 0 (or settings.quantize) the loop sees the leg as the
    daemon does over CAN: each command acts bus_delay_s after its cycle starts, the
    reply to it (the state then, and the torque that acted before it) is what the next
    cycle measures, and values pass through the MIT codec.
    """
    t_wall = time.perf_counter()
    model = LegModel(settings.link)
    plant = LegModel(settings.plant_link or settings.link)
    dt = settings.control_dt_s
    n_steps = int(round(settings.duration_s / dt))
    n_sub = max(1, int(round(dt / settings.plant_dt_s)))
    h = dt / n_sub
    bus = (
        settings.bus_delay_s > 0.0
        or settings.reply_delay_s > 0.0
        or settings.bus_jitter_s > 0.0
        or settings.quantize is not None
    )
    quant = _quantizer(settings.quantize)
    rng = np.random.default_rng(settings.seed + 1)
    jitter = settings.bus_jitter_s
    plant_friction = Friction(viscous_nms_per_rad=settings.plant_viscous_nms, coulomb_nm=settings.plant_coulomb_nm)
    has_friction = plant_friction.active
    ff = settings.friction_ff

    gait = replace(settings.gait, phase_offset=settings.phase_offset).generator()
    if not observers:
        raise ValueError("simulate: at least one observer (the first feeds admittance and controller)")
    obs_list = [make_observer(name, model, settings.sheso, settings.eso) for name in observers]
    ctl = make_controller(controller, model, settings.asmc, settings.smc, (settings.pd_kp, settings.pd_kv))
    # the daemon's own pipeline (core/pipeline.py), built from this scenario's parts
    pipe = ControlPipeline(
        model, gait, obs_list[0], Admittance(settings.admittance, dt), ctl, dt, friction=ff, watchers=obs_list[1:]
    )
    mode = "active" if admittance_on else "passive"
    if start_pose is None:
        pipe.walk_now(0.0, mode)
        r0 = gait.evaluate(0.0)
        x = (r0[0], r0[1], r0[2], r0[3])
    else:
        pipe.start(0.0, start_pose, mode)
        x = (start_pose[0], start_pose[1], 0.0, 0.0)

    rows: list[tuple[float, ...]] = []
    est_rows: list[tuple[float, ...]] = []
    k_rows: list[tuple[float, float]] = []
    cycle_rows: list[float] = []
    tau = (0.0, 0.0)  # the torque acting on the leg now
    tau_acted = (0.0, 0.0)  # what the observer is told acted over the last interval
    measured = x  # what this cycle measures
    step = plant.rk4_step
    tick = max(1, n_steps // 100)
    record_k = isinstance(ctl, Asmc)

    def integrate(x, t0: float, span: float, torque: tuple[float, float]):
        if span <= 0.0:
            return x
        n = max(1, int(math.ceil(span / h - 1e-9)))
        hs = span / n
        for i in range(n):
            e1, e2 = patient(t0 + (i + 0.5) * hs, (x[0], x[1]), (x[2], x[3]))
            if has_friction:  # the plant's joint friction, held over a sub-step
                e1, e2 = plant_friction.taken_out((e1, e2), (x[2], x[3]))
            x = step(x[0], x[1], x[2], x[3], torque[0] + e1, torque[1] + e2, hs)
        return x

    # the bus: commands in flight (arrival time, torque), replies in flight (arrival, state, the
    # torque that acted before the command, the instant sampled); each in its sending order
    in_flight: DelayLine[tuple[float, float]] = DelayLine()
    replies: DelayLine[tuple[tuple[float, float, float, float], tuple[float, float], float]] = DelayLine()
    sampled_s = settings.bus_delay_s - dt  # when the measurement in hand was taken (the first interval: dt)

    def sample(state: tuple[float, float, float, float], t_s: float, acted: tuple[float, float]):
        sx = quant[0](state) if quant is not None else state
        return (t_s, (sx[0], sx[1]), (sx[2], sx[3]), acted)

    for k in range(n_steps):
        t = k * dt
        if k == 0:  # what the observer starts from: the leg as it stands
            came = [sample(x, sampled_s if bus else t, (0.0, 0.0))]
        elif bus:  # every reply that came since the last cycle, in order (as exoctld's cycle)
            came = []
            for _, (measured, tau_acted, t_sample) in replies.arrived(t + 1e-12):
                came.append(sample(measured, t_sample, tau_acted))
        else:
            came = [sample(x, t, tau)]
        mx = measured if bus else x
        if quant is not None:
            mx = quant[0](mx)
        q = (mx[0], mx[1])
        dq = (mx[2], mx[3])
        out = pipe.step(t, q, dq, came)
        est = out.tau_ext_nm
        truth = patient(t, (x[0], x[1]), (x[2], x[3]))
        q_d, ref, cmd = out.q_d, out.q_r, out.tau_nm
        if quant is not None:
            cmd = quant[1](cmd)
        rows.append((t, q_d[0], q_d[1], ref[0], ref[1], x[0], x[1], x[2], x[3], cmd[0], cmd[1], truth[0], truth[1]))
        est_rows.append(sum((o.tau_ext_nm for o in obs_list), ()) if len(obs_list) > 1 else est)
        cycle_rows.append(out.gait_cycles)
        if record_k:
            k_rows.append(out.k_hat_nm)
        if bus:
            in_flight.send(cmd, t + settings.bus_delay_s + (rng.uniform(0.0, jitter) if jitter else 0.0))
            now = t
            for arrival, c in in_flight.arrived(t + dt, inclusive=False):
                x = integrate(x, now, arrival - now, tau)
                now = max(now, arrival)
                back = arrival + settings.reply_delay_s + (rng.uniform(0.0, jitter) if jitter else 0.0)
                replies.send((x, tau, arrival), back)  # the reply, packed as the command arrives
                tau = c
            x = integrate(x, now, t + dt - now, tau)
        else:
            tau = cmd
            x = integrate(x, t, dt, tau)
        if k % tick == 0:
            if progress is not None:
                progress(k / n_steps)
            if not all(map(math.isfinite, x)):
                raise FloatingPointError(f"the simulated leg diverged at t = {t:.3f} s")
    if not all(map(math.isfinite, x)):
        raise FloatingPointError("the simulated leg diverged")
    if progress is not None:
        progress(1.0)

    a = np.asarray(rows)
    record = SimRecord(
        t_s=a[:, 0], q_d=a[:, 1:3], q_r=a[:, 3:5], q=a[:, 5:7], dq=a[:, 7:9], tau_nm=a[:, 9:11], tau_ext_nm=a[:, 11:13]
    )
    if est_rows:
        e = np.asarray(est_rows)
        for i, name in enumerate(observers):
            record.estimates_nm[name] = e[:, 2 * i : 2 * i + 2]
    if k_rows:
        record.k_hat_nm = np.asarray(k_rows)
    record.gait_cycles = np.asarray(cycle_rows, dtype=float)
    record.wall_s = time.perf_counter() - t_wall
    return record


def paper_observer(settings: SimSettings, progress: Progress | None = None) -> tuple[dict, dict[str, SimRecord]]:
    """Eq. 32 on the hip, computed-torque PD on q_d, ESO and SHESO side by side."""
    patient = PaperEq32(seed=settings.seed, sample_s=1e-3)
    rec = simulate(settings, patient, "pd", ("eso", "sheso"), admittance_on=False, progress=progress)
    observers = {}
    for name in ("eso", "sheso"):
        err = rec.tau_ext_nm[:, 0] - rec.estimates_nm[name][:, 0]
        observers[name] = error_metrics(err, settings.control_dt_s)
    metrics = {
        "scenario": "paper-observer",
        "duration_s": settings.duration_s,
        "control_dt_s": settings.control_dt_s,
        "joint": "hip",
        "observers": observers,
        "params": settings.link.source,
        "seed": settings.seed,
        "plant_dt_s": settings.plant_dt_s,
        "wall_s": rec.wall_s,
    }
    return metrics, {"observer": rec}


def _tracking_run(
    settings: SimSettings, controller: str, start_s: float, progress: Progress | None = None
) -> SimRecord:
    patient = PaperEq33(start_s=start_s, lag=settings.phase_offset)
    return simulate(settings, patient, controller, ("sheso",), admittance_on=True, progress=progress)


def _tracking_worker(settings: SimSettings, controller: str, start_s: float, slot: int, shared, conn) -> None:
    def report(f: float) -> None:
        shared[slot] = f

    try:
        conn.send(("ok", _tracking_run(settings, controller, start_s, report)))
    except BaseException as exc:  # the parent re-raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def _run_controllers(
    settings: SimSettings, names: Sequence[str], start_s: float, progress: Progress | None, jobs: int
) -> dict[str, SimRecord]:
    """The runs of each controller, in parallel processes when jobs > 1 (fork, Linux)."""
    if jobs > 1 and len(names) > 1 and "fork" in mp.get_all_start_methods():
        ctx = mp.get_context("fork")
        shared = ctx.Array("d", len(names), lock=False)
        procs = []
        for i, name in enumerate(names):
            parent, child = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_tracking_worker, args=(settings, name, start_s, i, shared, child), daemon=True)
            proc.start()
            child.close()
            procs.append((name, proc, parent))
        records = {}
        try:
            for name, proc, conn in procs:
                while not conn.poll(0.05):
                    if progress is not None:
                        progress(sum(shared) / len(names))
                    if not proc.is_alive() and not conn.poll(0):
                        raise RuntimeError(f"the {name} simulation process died (exit {proc.exitcode})")
                status, payload = conn.recv()
                if status != "ok":
                    raise RuntimeError(f"the {name} simulation failed: {payload}")
                records[name] = payload
        finally:
            for _, proc, conn in procs:
                conn.close()
                proc.join(timeout=5)
                if proc.is_alive():
                    proc.kill()
        if progress is not None:
            progress(1.0)
        return records
    records = {}
    for i, name in enumerate(names):
        sub = None if progress is None else (lambda f, i=i: progress((i + f) / len(names)))
        records[name] = _tracking_run(settings, name, start_s, sub)
    return records


def paper_tracking(
    settings: SimSettings, progress: Progress | None = None, start_s: float = 5.0, jobs: int | None = None
) -> tuple[dict, dict[str, SimRecord]]:
    """Eq. 33 from 5 s, admittance on the SHESO estimate; ASMC and SMC in their own runs
    (in two processes where there are two CPUs: the runs are independent)."""
    t_wall = time.perf_counter()
    if jobs is None:
        jobs = min(2, os.cpu_count() or 1)
    records = _run_controllers(settings, ("asmc", "smc"), start_s, progress, jobs)
    controllers = {}
    for name, rec in records.items():
        err = rec.q_r - rec.q
        entry: dict[str, Any] = {
            "tracking_rmse_rad": [rmse(err[:, j]) for j in (0, 1)],
            "tracking_max_rad": [max_abs(err[:, j]) for j in (0, 1)],
        }
        if name == "asmc":
            after = rec.t_s >= start_s
            est_err = rec.tau_ext_nm[after] - rec.estimates_nm["sheso"][after]
            entry["estimation_rmse_nm"] = [rmse(est_err[:, j]) for j in (0, 1)]
            entry["k_hat_final_nm"] = [float(v) for v in rec.k_hat_nm[-1]] if rec.k_hat_nm is not None else None
        controllers[name] = entry
    metrics = {
        "scenario": "paper-tracking",
        "duration_s": settings.duration_s,
        "control_dt_s": settings.control_dt_s,
        "controllers": controllers,
        "params": settings.link.source,
        "plant_dt_s": settings.plant_dt_s,
        "jobs": jobs,
        "wall_s": time.perf_counter() - t_wall,
    }
    return metrics, records


def paper_tracking_legs(
    legs: Sequence[tuple[str, SimSettings]], progress: Progress | None = None, jobs: int | None = None
) -> tuple[dict, dict[str, dict[str, SimRecord]]]:
    """The tracking experiment on each leg (its own model, gait phase and eq. 33), one after
    the other; every per-joint figure a list in `joints` order (LEG_JOINT)."""
    t_wall = time.perf_counter()
    per_leg: dict[str, tuple[dict, dict[str, SimRecord]]] = {}
    for i, (name, settings) in enumerate(legs):
        sub = None if progress is None else (lambda f, i=i: progress((i + f) / len(legs)))
        per_leg[name] = paper_tracking(settings, sub, jobs=jobs)
    first = per_leg[legs[0][0]][0]
    controllers: dict[str, dict[str, Any]] = {}
    for ctl in first["controllers"]:
        merged: dict[str, Any] = {}
        for key in first["controllers"][ctl]:
            values = [per_leg[name][0]["controllers"][ctl][key] for name, _ in legs]
            merged[key] = None if any(v is None for v in values) else [x for v in values for x in v]
        controllers[ctl] = merged
    metrics = {
        **first,
        "joints": [f"{name}_{j}" for name, _ in legs for j in JOINTS],
        "legs": {name: {"phase_offset": s.phase_offset, "params": s.link.source} for name, s in legs},
        "controllers": controllers,
        "wall_s": time.perf_counter() - t_wall,
    }
    return metrics, {name: recs for name, (_, recs) in per_leg.items()}


def run_scenario(
    name: str, settings: SimSettings, progress: Progress | None = None, jobs: int | None = None
) -> tuple[dict, dict[str, SimRecord]]:
    if name == "paper-observer":
        return paper_observer(settings, progress)
    if name == "paper-tracking":
        return paper_tracking(settings, progress, jobs=jobs)
    raise ValueError(f"unknown scenario {name!r} (one of: {', '.join(SCENARIOS)})")
