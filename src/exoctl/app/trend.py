"""A patient's progress across sessions: the trend of walk time, steps, cadence, range of
motion and participation per joint, as PNGs and one HTML page (`exoctl progress`)."""

from __future__ import annotations

import csv
import html
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from exoctl.app.plots import _pyplot, save_figure
from exoctl.app.summary import DEG, fmt, when
from exoctl.record.outputs import write_file

# (title, unit, value of a session; per joint or not)
SERIES: tuple[tuple[str, str, str, bool], ...] = (
    ("walk_time", "walk time, s", "walk_time_s", False),
    ("steps", "steps (gait cycles)", "steps", False),
    ("cadence", "cadence, cycles/min", "cadence_per_min", False),
    ("rom", "range of motion, °", "rom_rad", True),
    ("participation", "patient's work, J", "participation_j", True),
)


def _joints(sessions: Sequence[dict[str, Any]]) -> list[str]:
    seen: list[str] = []
    for s in sessions:
        for j in s.get("joints") or []:
            if j not in seen:
                seen.append(j)
    return seen


def _value(s: dict[str, Any], key: str, joint: str | None) -> float | None:
    v = s.get(key)
    if joint is not None:
        joints = s.get("joints") or []
        v = v[joints.index(joint)] if isinstance(v, list) and joint in joints else None
    if v is None or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v) * (DEG if key == "rom_rad" else 1.0)


def trend_figures(sessions: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """One PNG per series, sessions in order (x: session number, its date below)."""
    plt = _pyplot()
    joints = _joints(sessions)
    xs = list(range(1, len(sessions) + 1))
    labels = [when(s.get("started_ns"))[5:] for s in sessions]  # MM-DD HH:MM
    figs = []
    for name, unit, key, per_joint in SERIES:
        fig, ax = plt.subplots(figsize=(6.4, 3.2))
        for joint in joints if per_joint else [None]:
            ys = [_value(s, key, joint) for s in sessions]
            pts = [(x, y) for x, y in zip(xs, ys) if y is not None]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=joint or None)
        if per_joint and joints:
            ax.legend(fontsize=8)
        if key == "participation_j":
            ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xticks(xs)
        ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=7)
        ax.set_ylabel(unit)
        ax.set_title(unit.split(",")[0].capitalize() + " per session")
        figs.append(save_figure(fig, out / f"trend-{name}.png"))
    return figs


def write_progress(patient: str, sessions: Sequence[dict[str, Any]], out: Path) -> Path:
    """progress.html and its figures in `out` for one patient's sessions (oldest first)."""
    out.mkdir(mode=0o700, parents=True, exist_ok=True)
    figs = trend_figures(sessions, out)
    e = html.escape
    joints = _joints(sessions)
    head = ["#", "started", "walk time", "steps", "cadence"]
    head += [f"ROM {j}" for j in joints] + [f"work {j}" for j in joints]
    rows = []
    for k, s in enumerate(sessions, 1):
        cells = [str(k), when(s.get("started_ns")), fmt(s.get("walk_time_s"), ".0f", " s"), str(s.get("steps", 0))]
        cells.append(fmt(s.get("cadence_per_min"), ".2f"))
        cells += [fmt(_value(s, "rom_rad", j), ".1f", "°") for j in joints]
        cells += [fmt(_value(s, "participation_j", j), "+.2f", " J") for j in joints]
        rows.append("<tr>" + "".join(f"<td>{e(c)}</td>" for c in cells) + "</tr>")
    imgs = "".join(f'<img src="{e(f.name)}" alt="{e(f.name)}">' for f in figs)
    path = out / "progress.html"
    write_file(
        path,
        f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src 'self'; style-src 'unsafe-inline'">
<title>Progress {e(patient)}</title>
<style>
body {{ font: 15px/1.4 system-ui, sans-serif; margin: 2em; color: #222; max-width: 72em }}
table {{ border-collapse: collapse; margin: 0.5em 0 1.5em }}
td, th {{ border-bottom: 1px solid #ddd; padding: 0.25em 0.8em; text-align: left }}
th {{ background: #f3f3f3 }}
img {{ max-width: 48%; margin: 0.5em 0.5% }}
</style></head><body>
<h1>Progress of patient {e(patient)}</h1>
<p>{len(sessions)} sessions, {e(when(sessions[0].get("started_ns")))} to {e(when(sessions[-1].get("started_ns")))}.</p>
<table><tr>{"".join(f"<th>{e(h)}</th>" for h in head)}</tr>{"".join(rows)}</table>
{imgs}
</body></html>
""",
    )
    return path


CSV_FIELDS = ("id", "patient", "robot", "operator", "started", "walk_time_s", "steps", "cadence_per_min", "recovered")


def sessions_csv(sessions: Sequence[dict[str, Any]]) -> str:
    """One row per session: the columns above, then ROM and participation per joint."""
    joints = _joints(sessions)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*CSV_FIELDS, *(f"rom_deg_{j}" for j in joints), *(f"participation_j_{j}" for j in joints)])
    for s in sessions:
        row: list[Any] = [s.get(k) if k != "started" else when(s.get("started_ns")) for k in CSV_FIELDS]
        row += [_value(s, "rom_rad", j) for j in joints] + [_value(s, "participation_j", j) for j in joints]
        w.writerow(["" if v is None else v for v in row])
    return buf.getvalue()
