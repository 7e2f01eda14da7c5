"""Error metrics of Table 1: MAE, RMSE, MAXAE, IAE (per signal)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def error_metrics(error: Sequence[float] | np.ndarray, dt_s: float) -> dict[str, float]:
    """MAE and RMSE (signal units), MAXAE, and IAE = ∫|e|dt (units·s) of sampled errors."""
    e = np.abs(np.asarray(error, dtype=float))
    if e.size == 0:
        raise ValueError("no samples to score")
    return {
        "mae": float(e.mean()),
        "rmse": float(np.sqrt(np.mean(e * e))),
        "maxae": float(e.max()),
        "iae": float(e.sum() * dt_s),
    }


def rmse(error: Sequence[float] | np.ndarray) -> float:
    e = np.asarray(error, dtype=float)
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def max_abs(error: Sequence[float] | np.ndarray) -> float:
    e = np.asarray(error, dtype=float)
    return float(np.max(np.abs(e))) if e.size else float("nan")
