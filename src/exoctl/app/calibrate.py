"""`exoctl calibrate torque`: the drivers' torque scale from a walk with the leg free.

The lab walks the leg in the air (no patient: `exoctld --autostart` with the `passive`
mode, or any walk nobody touches), then fits each joint's reported torque against what
the leg's model says its motor applied along that walk (core/calibration.py). The fit
goes into a config overlay, `[calibration.torque.<joint>]`, which exoctld takes as
`--config`: from then on the observer is told the torque the motors applied, not what
they report. A record with a patient in it, or a fit that does not hold, is refused in
one line and nothing is written.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from exoctl.config.settings import ExoConfig
from exoctl.core.calibration import TorqueFit, fit_torque
from exoctl.core.errors import EXIT_FAILED, EXIT_OK, EXIT_USAGE, ExoError
from exoctl.core.model import LegModel
from exoctl.core.modes import Mode
from exoctl.record.outputs import SHARED, write_file
from exoctl.record.score import load_session

SETTLE_S = 1.0  # the cycles this close after a walk's start (the blend from standing) are left out
WALKS = (Mode.ACTIVE.value, Mode.PASSIVE.value)


def calibrate_torque(cfg: ExoConfig, records: list[Path], out: Path, as_json: bool) -> int:
    """Fit, print, and write the overlay (exit 0); a refusal is one line, exit 1 (or 2: usage)."""
    if cfg.observer.torque_source != "reported":
        raise ExoError(
            "calibrate torque: observer.torque_source is 'sent': the observer does not read the reported torque",
            EXIT_USAGE,
        )
    try:
        session = load_session(records)
    except (OSError, ValueError) as exc:
        raise ExoError(f"calibrate torque: {exc}", EXIT_USAGE) from None
    if session.tau_acted is None:
        raise ExoError("calibrate torque: the record's cycles carry no tau_acted_nm (an older record)", EXIT_USAGE)
    patients = sorted({str(s["patient"]) for s in session.session_records if s.get("patient")})
    if patients:
        raise ExoError(
            f"calibrate torque: a patient ({', '.join(patients)}) walked in this record: calibrate with the leg "
            "in the air and nobody on it",
            EXIT_FAILED,
        )
    if list(session.joints) != list(cfg.joint_names):
        raise ExoError(
            f"calibrate torque: the record's joints ({', '.join(session.joints)}) are not this config's "
            f"({', '.join(cfg.joint_names)})",
            EXIT_USAGE,
        )
    use = _cycles_to_use(session.t_s, session.mode, session.stale)
    fits: list[TorqueFit] = []
    for k, leg in enumerate(cfg.robot_legs()):
        cols = slice(2 * k, 2 * k + 2)
        names = (leg.joints[0], leg.joints[1])
        model = LegModel(cfg.model.sets[leg.params])
        raw = fit_torque(
            names,
            model,
            cfg.friction,
            session.t_s,
            session.q[:, cols],
            session.dq[:, cols],
            session.tau_acted[:, cols],
            use,
        )
        fits += [_as_raw(cfg, f) for f in raw]
    problems = [p for f in fits if (p := f.problem()) is not None]
    if problems:
        raise ExoError(f"calibrate torque: refused, {problems[0]}", EXIT_FAILED)
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    source = f"{stamp} from {', '.join(str(r) for r in records)}"
    write_file(out, overlay_text(fits, source), SHARED)
    if as_json:
        print(json.dumps({"overlay": str(out), "fitted": source, "joints": [_fit_dict(f) for f in fits]}))
    else:
        for f in fits:
            print(
                f"{f.joint}: reports {f.report_factor:.4f} ± {f.factor_ci:.4f} × the applied torque "
                f"{f.report_offset_nm:+.3f} ± {f.offset_ci_nm:.3f} N·m (R² {f.r2:.4f}, residual "
                f"{f.residual_nm:.3f} N·m, {f.samples} cycles over {f.span_nm:.1f} N·m)"
            )
        print(f"wrote {out}: run exoctld with --config {out} (after the others) to use it")
    return EXIT_OK


def _cycles_to_use(t_s: np.ndarray, mode: list[str], stale: np.ndarray | None) -> np.ndarray:
    """Walking, fresh, and past each walk's first SETTLE_S (the blend from standing)."""
    walking = np.array([m in WALKS for m in mode], dtype=bool)
    use = walking & ~(stale if stale is not None else np.zeros(len(mode), dtype=bool))
    began = -np.inf
    for k in range(len(mode)):
        if walking[k] and (k == 0 or not walking[k - 1]):
            began = t_s[k]
        if t_s[k] - began < SETTLE_S:
            use[k] = False
    return use


def _as_raw(cfg: ExoConfig, fit: TorqueFit) -> TorqueFit:
    """A fit on torques the config's calibration had already taken off, as the drivers' own:
    recorded = (raw − o₀)/f₀, so raw = f₀·a·applied + (f₀·b + o₀)."""
    old = cfg.calibration.torque.get(fit.joint)
    if old is None:
        return fit
    f0, o0 = old.report_factor, old.report_offset_nm
    return TorqueFit(
        fit.joint,
        f0 * fit.report_factor,
        f0 * fit.report_offset_nm + o0,
        f0 * fit.factor_ci,
        f0 * fit.offset_ci_nm,
        f0 * fit.residual_nm,
        fit.r2,
        fit.samples,
        fit.span_nm,
    )


def overlay_text(fits: list[TorqueFit], source: str) -> str:
    lines = [
        "# The drivers' torque scale, fitted by `exoctl calibrate torque` (docs/hardware.md):",
        "# each reply's torque = report_factor × the torque applied + report_offset_nm (joint side).",
    ]
    for f in fits:
        lines += [
            "",
            f"[calibration.torque.{f.joint}]",
            f"report_factor = {f.report_factor:.6f}  # ± {f.factor_ci:.6f} (95 %), R² {f.r2:.4f}",
            f"report_offset_nm = {f.report_offset_nm:.6f}  # ± {f.offset_ci_nm:.6f} N·m",
            f"fitted = {json.dumps(source)}",
        ]
    return "\n".join(lines) + "\n"


def _fit_dict(f: TorqueFit) -> dict[str, Any]:
    return {
        "joint": f.joint,
        "report_factor": f.report_factor,
        "factor_ci": f.factor_ci,
        "report_offset_nm": f.report_offset_nm,
        "offset_ci_nm": f.offset_ci_nm,
        "r2": f.r2,
        "residual_nm": f.residual_nm,
        "samples": f.samples,
        "span_nm": f.span_nm,
    }
