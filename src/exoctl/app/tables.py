"""Text tables of results, in the layout of the paper's Table 1."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

# Table 1 of the paper (ESO, SHESO), for side-by-side printing.
PAPER_TABLE1 = {"mae": (0.4738, 0.1414), "rmse": (0.7753, 0.2817), "maxae": (12.2111, 3.0000), "iae": (9.5000, 2.8000)}
TABLE1_ROWS = (("mae", "MAE (N·m)"), ("rmse", "RMSE (N·m)"), ("maxae", "MAXAE (N·m)"), ("iae", "IAE (N·m·s)"))


def table1(metrics: Mapping[str, Any], with_paper: bool = True) -> str:
    """Observer errors (paper-observer metrics.json) beside the paper's Table 1."""
    obs = metrics["observers"]
    head = f"{'Error index':<14}{'ESO':>10}{'SHESO':>10}{'SHESO/ESO':>11}"
    if with_paper:
        head += f"   |{'paper ESO':>10}{'paper SHESO':>12}"
    lines = [
        f"Table 1: estimation errors of the observers ({metrics.get('joint', 'hip')}, "
        f"{metrics['duration_s']:g} s, control dt {metrics['control_dt_s'] * 1e3:g} ms)",
        head,
        "-" * len(head),
    ]
    for key, label in TABLE1_ROWS:
        e, s = obs["eso"][key], obs["sheso"][key]
        ratio = s / e if e else float("nan")
        line = f"{label:<14}{e:>10.4f}{s:>10.4f}{ratio:>11.3f}"
        if with_paper:
            pe, ps = PAPER_TABLE1[key]
            line += f"   |{pe:>10.4f}{ps:>12.4f}"
        lines.append(line)
    return "\n".join(lines)


def tracking_table(metrics: Mapping[str, Any]) -> str:
    """Tracking errors q_r − q of ASMC vs SMC and SHESO's estimation error, per joint."""
    ctl = metrics["controllers"]
    joints = list(metrics.get("joints", ("hip", "knee")))
    w = max(12, max(len(j) for j in joints) + 6)
    head = f"{'Controller':<12}" + "".join(f"{'RMSE ' + j:>{w}}" for j in joints)
    head += "".join(f"{'max ' + j:>{w}}" for j in joints) + "   (rad)"
    lines = [
        f"Tracking of q_r ({metrics['duration_s']:g} s, eq. 33 from 5 s, admittance on SHESO)",
        head,
        "-" * len(head),
    ]
    for name in ("asmc", "smc"):
        if name in ctl:
            c = ctl[name]
            values = [*c["tracking_rmse_rad"], *c["tracking_max_rad"]]
            lines.append(f"{name.upper():<12}" + "".join(f"{v:>{w}.5f}" for v in values))
    if "asmc" in ctl and "smc" in ctl:
        ra, rs = ctl["asmc"]["tracking_rmse_rad"], ctl["smc"]["tracking_rmse_rad"]
        lines.append(f"{'ASMC/SMC':<12}" + "".join(f"{a / b:>{w}.3f}" for a, b in zip(ra, rs)))
    est = ctl.get("asmc", {}).get("estimation_rmse_nm")
    if est:
        per_joint = ", ".join(f"{j} {e:.4f} N·m" for j, e in zip(joints, est))
        lines.append(f"SHESO estimation RMSE after the 5 s step: {per_joint}")
    return "\n".join(lines)
