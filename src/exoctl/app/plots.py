"""Figures of a run (PNG, matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

JOINT_NAMES = ("hip", "knee")


def save_figure(fig: Any, path: Path, dpi: int = 110) -> Path:
    """Lay the figure out, write it as PNG and free it; its path."""
    import io

    import matplotlib.pyplot as plt

    from exoctl.record.outputs import write_file

    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, dpi=dpi, format="png")
    plt.close(fig)
    return write_file(path, png.getvalue())  # a patient's figure: owner-only, never through a link


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def observer_figures(
    t_s: np.ndarray,
    truth_nm: np.ndarray,
    estimates_nm: Mapping[str, np.ndarray],
    out_dir: Path,
    joint: int = 0,
    prefix: str = "",
) -> list[Path]:
    """Fig. 3 (estimation errors of the observers) and Fig. 4 (estimate vs true torque)."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    name = JOINT_NAMES[joint]
    paths = []
    fig, ax = plt.subplots(figsize=(9, 3.6))
    for label, est in estimates_nm.items():
        ax.plot(t_s, truth_nm[:, joint] - est[:, joint], lw=0.7, label=label.upper())
    ax.set(xlabel="t (s)", ylabel="estimation error (N·m)", title=f"Estimation errors of the observers, {name}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(out_dir / f"{prefix}fig3_estimation_error_{name}.png")
    save_figure(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.plot(t_s, truth_nm[:, joint], "k", lw=0.8, label="true τ_ext")
    for label, est in estimates_nm.items():
        ax.plot(t_s, est[:, joint], lw=0.8, label=label.upper())
    ax.set(xlabel="t (s)", ylabel="torque (N·m)", title=f"External torque of the {name} joint")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(out_dir / f"{prefix}fig3b_torque_estimates_{name}.png")
    save_figure(fig, paths[-1])
    return paths


def estimate_figures(
    t_s: np.ndarray,
    truth_nm: np.ndarray,
    estimate_nm: np.ndarray,
    out_dir: Path,
    label: str = "SHESO",
    prefix: str = "",
    first_fig: int = 4,
    joints: Sequence[str] = JOINT_NAMES,
) -> list[Path]:
    """Figs. 4-5: estimated vs true interaction torque, per joint."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for j, name in enumerate(joints):
        fig, ax = plt.subplots(figsize=(9, 3.6))
        ax.plot(t_s, truth_nm[:, j], "k", lw=0.9, label="true τ_ext")
        ax.plot(t_s, estimate_nm[:, j], "C3--", lw=0.9, label=f"{label} estimate")
        ax.set(xlabel="t (s)", ylabel="torque (N·m)", title=f"Estimation of the external torque, {name}")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths.append(out_dir / f"{prefix}fig{first_fig + j}_torque_estimate_{name}.png")
        save_figure(fig, paths[-1])
    return paths


def tracking_figures(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    out_dir: Path,
    prefix: str = "",
    joints: Sequence[str] = JOINT_NAMES,
) -> list[Path]:
    """Figs. 6-9 (one leg): q_d, q_r and q per joint, and tracking errors q_r − q, per controller.

    runs: controller name → {"t_s", "q_d", "q_r", "q"}.
    """
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    n = len(joints)
    for j, name in enumerate(joints):
        fig, ax = plt.subplots(figsize=(9, 3.8))
        first = next(iter(runs.values()))
        ax.plot(first["t_s"], first["q_d"][:, j], "k:", lw=1.0, label="q_d (gait)")
        for i, (label, run) in enumerate(runs.items()):
            ax.plot(run["t_s"], run["q_r"][:, j], f"C{i}--", lw=0.8, label=f"q_r ({label.upper()})")
            ax.plot(run["t_s"], run["q"][:, j], f"C{i}", lw=0.8, alpha=0.8, label=f"q ({label.upper()})")
        ax.set(xlabel="t (s)", ylabel="angle (rad)", title=f"Trajectory tracking, {name}")
        ax.grid(alpha=0.3)
        ax.legend(ncol=3, fontsize=8)
        fig.tight_layout()
        paths.append(out_dir / f"{prefix}fig{6 + j}_tracking_{name}.png")
        save_figure(fig, paths[-1])
    for j, name in enumerate(joints):
        fig, ax = plt.subplots(figsize=(9, 3.6))
        for i, (label, run) in enumerate(runs.items()):
            ax.plot(run["t_s"], run["q_r"][:, j] - run["q"][:, j], f"C{i}", lw=0.8, label=label.upper())
        ax.set(xlabel="t (s)", ylabel="q_r − q (rad)", title=f"Tracking errors, {name}")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths.append(out_dir / f"{prefix}fig{6 + n + j}_tracking_error_{name}.png")
        save_figure(fig, paths[-1])
    return paths


def timing_figure(work_us: np.ndarray, lateness_us: np.ndarray, out_dir: Path, period_us: float) -> Path:
    """Histograms of the daemon's cycle work time and wake-up lateness."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, data, title in ((axes[0], work_us, "cycle work time"), (axes[1], lateness_us, "wake-up lateness")):
        if data.size:
            hi = max(float(np.percentile(data, 99.9)) * 1.2, 1.0)
            ax.hist(np.clip(data, 0, hi), bins=100, color="C0")
        ax.axvline(period_us, color="C3", lw=0.8, label=f"period {period_us:.0f} µs")
        ax.set(xlabel="µs", ylabel="cycles", title=title, yscale="log")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path = out_dir / "timing.png"
    save_figure(fig, path)
    return path


def leg_poses_figure(legs: Sequence[Any], poses_rad: Sequence[Sequence[float]], out: Path, title: str = "") -> Path:
    """The robot's legs in 3D (its URDF's chain, urdf.chain_points) at several recorded
    joint-angle sets, oldest faintest: how Foxglove's 3D panel shows a session."""
    from exoctl.record.urdf import chain_points

    plt = _pyplot()
    fig = plt.figure(figsize=(6.4, 6.0))
    ax = fig.add_subplot(projection="3d")
    n = len(poses_rad)
    for i, q in enumerate(poses_rad):
        alpha = 0.25 + 0.75 * (i + 1) / n
        for k, leg in enumerate(legs):
            pts = np.array(chain_points(leg, q[2 * k], q[2 * k + 1]))
            colour = ("tab:blue", "tab:orange")[k % 2]
            label = (getattr(leg, "name", "") or "leg") if i == n - 1 else None
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-o", color=colour, alpha=alpha, lw=4, ms=5, label=label)
    sides = [getattr(leg, "side_y_m", 0.0) for leg in legs]
    ax.plot([0, 0], [min(sides) - 0.04, max(sides) + 0.04], [0, 0], color="0.3", lw=8)  # the pelvis
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_zlabel("z up (m)")
    ax.set_xlim(-0.5, 0.5)
    ax.set_ylim(-0.5, 0.5)
    ax.set_zlim(-0.95, 0.05)
    ax.view_init(elev=12, azim=-60)
    ax.set_title(title or "the leg from its URDF, posed from a record")
    ax.legend(loc="upper right")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out)
    return out
