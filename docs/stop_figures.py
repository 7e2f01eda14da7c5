#!/usr/bin/env python3
"""The figures (docs/figures/, shown in docs/safety.md) of what a stop, a release, a fault and an e-stop do to the leg.

    python docs/stop_figures.py [--out docs/figures]

Each runs the daemon's real cycle (ControlCore, MotorClient) against the emulator's
drivers, plant and patient in-process on a virtual clock (firmware_sim/inproc.py),
with the shipped config/exo.toml: deterministic, a few seconds each.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from exoctl.config.settings import load_config  # noqa: E402
from exoctl.core.modes import Request, RequestKind  # noqa: E402
from firmware_sim.inproc import InProcessRig  # noqa: E402

COLOURS = {
    "active": "#dff0d8",
    "stopping": "#fcf8e3",
    "holding": "#d9edf7",
    "idle": "#f5f5f5",
    "fault": "#f2dede",
    "estop": "#ebccd1",
}


def scenarios() -> dict[str, dict]:
    push = ("patient.scenario=step", 'patient.options={"torque_nm": [2.0, 2.5], "start_s": 1.0, "end_s": 12.0}')
    eq33 = ("patient.scenario=paper-eq33", 'patient.options={"start_s": 1.0}')
    return {
        "stop": {
            "title": "exoctl stop while the patient pushes (2.0 / 2.5 N·m until 12 s): blend, hold, "
            "release once relaxed",
            "sets": push,
            "seconds": 16.0,
            "requests": {5.0: [Request(RequestKind.STOP, None, "therapist", 2)]},
        },
        "release": {
            "title": "exoctl stop --release while the patient pushes (eq. 33): into the drivers' damping",
            "sets": eq33,
            "seconds": 14.0,
            "requests": {5.0: [Request(RequestKind.STOP, {"release": True}, "therapist", 2)]},
        },
        "fault": {
            "title": "a fault (knee position limit tightened to 0.5 rad): a damped fall, the estimate void",
            "sets": eq33,
            "seconds": 12.0,
            "requests": {},
            "overlay": "[safety]\nposition_max_rad = [0.9, 0.5]\n",
        },
        "estop": {
            "title": "exoctl estop while walking with eq. 33: no torque at once, the drivers' damping, latched",
            "sets": eq33,
            "seconds": 12.0,
            "requests": {6.0: [Request(RequestKind.ESTOP, None, "therapist", 2)]},
        },
    }


def run(name: str, sc: dict, tmp: Path) -> InProcessRig:
    paths = [ROOT / "config" / "exo.toml"]
    if sc.get("overlay"):
        extra = tmp / f"{name}.toml"
        extra.write_text(sc["overlay"])
        paths.append(extra)
    rig = InProcessRig(load_config(paths), list(sc["sets"]))
    rig.handshake()
    rig.run(sc["seconds"], {0.0: [Request(RequestKind.START, None, "therapist", 1)], **sc["requests"]})
    return rig


def figure(name: str, sc: dict, rig: InProcessRig, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = rig.trace
    t = tr.array("t_s")
    mode = np.array(tr.rows["mode"])
    q, q_r, dq = tr.array("plant_q"), tr.array("q_r"), tr.array("plant_dq")
    tau, kd = tr.array("tau_sent"), tr.array("kd_sent")
    est, truth, valid = tr.array("tau_hat"), tr.array("truth_tau"), tr.array("valid")
    shown = est.copy()
    shown[~valid] = np.nan
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for ax in axes:
        start = 0
        for i in range(1, len(mode) + 1):
            if i == len(mode) or mode[i] != mode[start]:
                ax.axvspan(t[start], t[min(i, len(t) - 1)], color=COLOURS.get(mode[start], "white"), lw=0)
                start = i
    for j, (name_j, c) in enumerate((("hip", "C0"), ("knee", "C1"))):
        axes[0].plot(t, q[:, j], c, lw=1.0, label=f"q {name_j}")
        axes[0].plot(t, q_r[:, j], c + "--", lw=0.8, label=f"q_r {name_j}")
        axes[1].plot(t, dq[:, j], c, lw=0.9, label=f"q̇ {name_j}")
        axes[2].plot(t, tau[:, j], c, lw=0.9, label=f"t_ff sent {name_j}")
        axes[2].plot(t, -kd[:, j] * dq[:, j], c + ":", lw=0.9, label=f"damping −kd·q̇ {name_j}")
        axes[3].plot(t, truth[:, j], c, lw=0.8, alpha=0.5, label=f"true τ_ext {name_j}")
        axes[3].plot(t, shown[:, j], c + "--", lw=1.0, label=f"τ̂ {name_j} (valid only)")
    for v, _joint in ((4.0, "hip"), (6.0, "knee")):
        axes[1].axhline(v, color="C3", lw=0.6, ls=":")
        axes[1].axhline(-v, color="C3", lw=0.6, ls=":")
    axes[0].set(ylabel="angle (rad)", title=sc["title"])
    axes[1].set(ylabel="velocity (rad/s)")
    axes[2].set(ylabel="motor torque (N·m)")
    axes[3].set(
        ylabel="patient torque (N·m)",
        xlabel="t (s); background: mode (green active, yellow stopping, blue holding, grey idle, red fault / e-stop)",
    )
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="upper left")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        for name, sc in scenarios().items():
            rig = run(name, sc, Path(d))
            path = figure(name, sc, rig, Path(args.out))
            mode = np.array(rig.trace.rows["mode"])
            after = np.flatnonzero(mode != "active")
            after = after[after > np.flatnonzero(mode == "active")[0]]
            dq = np.abs(rig.trace.array("plant_dq")[after[0] :]).max(axis=0)
            faults = [e for _, e in rig.trace.events if "→ fault" in e or "→ estop" in e]
            print(
                f"{path}: after the {name}, max |q̇| {dq[0]:.2f} / {dq[1]:.2f} rad/s (hip / knee); "
                f"{faults or 'no fault'}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
