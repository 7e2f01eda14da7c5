"""`exoctl study`: the robustness sweeps (sim/study.py), their study.json, figures, a
summary table, and a few points of each axis through the real processes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from exoctl.app.plots import save_figure
from exoctl.sim.study import AXES, REMEDIES

AXIS_LABEL = {
    "mass": "both link masses (× model)",
    "mass_thigh": "thigh mass (× model)",
    "mass_shank": "shank mass (× model)",
    "com": "centres of mass (× model)",
    "friction_viscous": "viscous friction (N·m·s/rad)",
    "friction_coulomb": "Coulomb friction (N·m)",
    "latency_ms": "bus round trip (ms, ¼ of it jitter each way)",
    "quantisation": "MIT codec quantisation (0 off, 1 on)",
    "rate_hz": "control rate (Hz)",
    "speed_kmh": "walking speed, the normal gait (km/h)",
}


def value_of(p: dict[str, Any]) -> float | None:
    """The headline number of a record: observer RMSE (N·m) or tracking RMSE, hip+knee mean (rad)."""
    m = p.get("metrics")
    if not m:
        return None
    if p["experiment"] == "paper-observer":
        return m["rmse"]
    return float(np.mean(m["tracking_rmse_rad"]))


def figures(points: list[dict[str, Any]], out: Path) -> list[Path]:
    """One figure per axis: SHESO vs ESO estimate RMSE, ASMC vs SMC tracking RMSE and the
    estimate's RMSE under ASMC, remedies dashed, the nominal point marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for axis in dict.fromkeys(p["axis"] for p in points):
        values, nominal = AXES[axis]
        fig, axs = plt.subplots(1, 3, figsize=(14, 3.8))
        panels = (
            ("paper-observer", ("sheso", "eso"), "torque estimate RMSE (N·m)", lambda m: m["rmse"]),
            (
                "paper-tracking",
                ("asmc", "smc"),
                "tracking RMSE, mean of joints (rad)",
                lambda m: float(np.mean(m["tracking_rmse_rad"])),
            ),
            (
                "paper-tracking",
                ("asmc", "smc"),
                "τ̂ RMSE under admittance (N·m)",
                lambda m: float(np.mean(m["estimation_rmse_nm"])),
            ),
        )
        for ax, (exp, methods, title, get) in zip(axs, panels):
            plotted: list[float] = []
            for method in methods:
                mine = [p for p in points if p["axis"] == axis and p["experiment"] == exp and p["method"] == method]
                for remedy in dict.fromkeys((None, REMEDIES.get(axis))):
                    sel = [p for p in mine if p["remedy"] == remedy]
                    if remedy is not None:  # the nominal point belongs to the remedy's curve too
                        sel += [
                            p
                            for p in mine
                            if p["remedy"] is None and p["value"] == nominal and all(q["value"] != nominal for q in sel)
                        ]
                    sel.sort(key=lambda p: p["value"])
                    if not sel:
                        continue
                    x = [p["value"] for p in sel]
                    y = [get(p["metrics"]) if p["metrics"] else np.nan for p in sel]
                    plotted += [v for v in y if np.isfinite(v) and v > 0]
                    (line,) = ax.plot(
                        x,
                        y,
                        "o-" if remedy is None else "s--",
                        ms=4,
                        label=method.upper() + (f" + {remedy}" if remedy else ""),
                    )
                    bad = [(xv, yv) for xv, yv, p in zip(x, y, sel) if p.get("would_fault") or not p["stable"]]
                    if bad:
                        ax.plot(*zip(*bad), "x", ms=10, mew=2, color=line.get_color())
            if plotted:
                ax.set_yscale("log")
            ax.axvline(nominal, color="0.6", lw=1, ls=":")
            ax.set_title(title, fontsize=10)
            ax.set_xlabel(AXIS_LABEL[axis], fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle(f"{axis}: dotted line the nominal point; × would have faulted on the shipped limits", fontsize=10)
        fig.tight_layout()
        path = out / f"study-{axis}.png"
        save_figure(fig, path, dpi=90)
        files.append(path)
    return files


def table(points: list[dict[str, Any]]) -> str:
    """Per axis and value: SHESO / ESO RMSE, ASMC / SMC tracking RMSE (and faults)."""
    lines = [
        f"{'axis':18s} {'value':>7s} {'remedy':12s} {'SHESO':>7s} {'ESO':>7s} {'ASMC mrad':>10s} "
        f"{'SMC mrad':>9s}  faults (shipped limits)"
    ]
    keyed: dict[tuple[str, float, Any], dict[str, dict[str, Any]]] = {}
    for p in points:
        keyed.setdefault((p["axis"], p["value"], p["remedy"]), {})[p["method"]] = p

    def num(rec: dict[str, Any] | None, scale: float = 1.0) -> str:
        v = value_of(rec) if rec else None
        return "—" if v is None else f"{v * scale:.3g}"

    for (axis, value, remedy), by in keyed.items():
        faults = [f"{m}: {by[m]['would_fault']}" for m in ("asmc", "smc") if m in by and by[m].get("would_fault")]
        lines.append(
            f"{axis:18s} {value:7g} {remedy or '':12s} {num(by.get('sheso')):>7s} {num(by.get('eso')):>7s} "
            f"{num(by.get('asmc'), 1e3):>10s} {num(by.get('smc'), 1e3):>9s}  {'; '.join(faults)}"
        )
    return "\n".join(lines)


def write(points: list[dict[str, Any]], out: Path, extra: dict[str, Any]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "study.json"
    path.write_text(json.dumps({"points": points, **extra}, indent=1) + "\n")
    return path


#: the points also run through the real processes (emulator with the plant changed,
#: daemon as shipped): a few per axis that the emulator can change
HIL_POINTS: tuple[tuple[str, float], ...] = (
    ("mass", 1.0),
    ("mass", 0.8),
    ("mass", 1.2),
    ("mass_shank", 1.4),
    ("friction_viscous", 0.2),
    ("friction_coulomb", 0.25),
    ("rate_hz", 500.0),
)


def hil_sets(cfg: Any, axis: str, value: float, folder: Path) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(emulator --set items, daemon overlay files) for one point."""
    from dataclasses import asdict

    from exoctl.sim.study import plant_link

    link = plant_link(cfg.model.link, axis, value)
    sets = [f"plant.link={json.dumps({k: v for k, v in asdict(link).items() if k != 'source'})}"]
    overlays: list[str] = []
    if axis == "friction_viscous":
        sets.append(f"plant.viscous_nms_per_rad=[{value},{value}]")
    elif axis == "friction_coulomb":
        sets.append(f"plant.coulomb_nm=[{value},{value}]")
    elif axis == "rate_hz":
        ov = folder / "rate.toml"
        ov.write_text(f"[loop]\nperiod_us = {round(1e6 / value)}\n")
        overlays.append(str(ov))
    elif axis == "speed_kmh":
        ov = folder / "speed.toml"
        ov.write_text(f'[gait]\nkind = "normal"\nspeed_kmh = {value}\n')
        overlays.append(str(ov))
    return tuple(sets), tuple(overlays)


def offline_twin(cfg: Any, axis: str, value: float, duration_s: float) -> dict[str, Any]:
    """The same point offline, as the demo's reference runs: from rest, blended in, the
    bus's 0.2 ms and the MIT codec, eq. 33 from 5 s."""
    from exoctl.core.patient import make_patient
    from exoctl.sim.offline import WIRE_S, SimSettings, simulate
    from exoctl.sim.study import settings_for

    base = SimSettings.from_config(cfg, at_loop_rate=True, duration_s=duration_s, seed=0)
    s = settings_for(base, axis, value, None)
    from dataclasses import replace

    s = replace(s, bus_delay_s=WIRE_S, quantize=cfg.motor_limits.get("hip"))
    rec = simulate(
        s, make_patient("paper-eq33", 0), cfg.controller.kind, (cfg.observer.kind,), True, start_pose=(0.0, 0.0)
    )
    err = rec.q_r - rec.q
    est = rec.tau_ext_nm - rec.estimates_nm[cfg.observer.kind]
    return {
        "tracking_rmse_rad": [float(np.sqrt(np.mean(err[:, j] ** 2))) for j in (0, 1)],
        "estimation_rmse_nm": [float(np.sqrt(np.mean(est[:, j] ** 2))) for j in (0, 1)],
    }


def run_hil(cfg_paths: list[str], cfg: Any, out: Path, duration_s: float, say: Any) -> list[dict[str, Any]]:
    """HIL_POINTS through exo-motorsim + exoctld (the demo's machinery), each beside its
    offline twin."""
    from exoctl.app.demo import run_demo

    records = []
    for axis, value in HIL_POINTS:
        folder = out / "hil" / f"{axis}-{value:g}"
        folder.mkdir(parents=True, exist_ok=True)
        sets, overlays = hil_sets(cfg, axis, value, folder)
        say(f"HIL {axis} = {value:g}")
        try:
            m = run_demo(cfg_paths, cfg, folder, duration_s, "paper-eq33", None, lambda s: None, 0, sets, overlays)
            metrics = {
                k: m.get(k)
                for k in (
                    "tracking_rmse_rad",
                    "estimation_rmse_nm",
                    "tracking_rmse_steady_rad",
                    "steady_fraction",
                    "overruns",
                    "cycles",
                )
            }
            faults = m.get("faults") or []
        except RuntimeError as exc:
            metrics, faults = None, [{"cause": str(exc).splitlines()[0]}]
        records.append(
            {
                "axis": axis,
                "value": value,
                "experiment": "hil-paper-eq33",
                "method": cfg.controller.kind,
                "remedy": None,
                "metrics": metrics,
                "stable": not faults,
                "faults": [f.get("cause") for f in faults],
                "offline": offline_twin(cfg, axis, value, duration_s),
            }
        )
    return records
