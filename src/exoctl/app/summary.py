"""One page for the clinician: a session's summary as HTML with its PNG figures.

`python -m exoctl.app.summary SUMMARY.json --out DIR` (the daemon's interface runs it
at the end of each session, in a child process) and `exoctl report` draw the same page.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from exoctl.app.plots import _pyplot, save_figure
from exoctl.record.outputs import write_file

DEG = 180.0 / math.pi


def fmt(x: Any, spec: str = ".2f", unit: str = "") -> str:
    """A number for the page ("—": none)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:{spec}}{unit}"


def when(stamp_ns: int | None) -> str:
    if not stamp_ns:
        return "—"
    return time.strftime("%Y-%m-%d %H:%M", time.localtime(stamp_ns / 1e9))


def per_stride_figures(summary: dict[str, Any], out: Path) -> list[Path]:
    """Participation per stride (estimate, and truth where known), and range of motion per stride."""
    strides = summary.get("strides") or []
    joints = summary.get("joints") or []
    plt = _pyplot()
    figs: list[Path] = []
    fig, axes = plt.subplots(1, max(len(joints), 1), figsize=(4.2 * max(len(joints), 1), 3.2), squeeze=False)
    for j, joint in enumerate(joints):
        ax = axes[0][j]
        xs, est, true = [], [], []
        for k, s in enumerate(strides):
            if joint in s["joints"]:
                i = s["joints"].index(joint)
                xs.append(k + 1)
                est.append(s["work_j"][i])
                true.append(s["work_truth_j"][i] if s.get("work_truth_j") else None)
        if xs:
            ax.bar([x - 0.18 for x in xs], est, width=0.36, label="estimated", color="#2a7ab9")
            if any(t is not None for t in true):
                ax.bar([x + 0.18 for x in xs], [t or 0.0 for t in true], width=0.36, label="true", color="#999")
            ax.set_xticks(xs)
            ax.set_xlim(0.3, max(xs) + 0.7)
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no whole stride", ha="center", va="center", transform=ax.transAxes)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(f"{joint}: patient's work per stride")
        ax.set_xlabel("stride")
        ax.set_ylabel("J  (> 0 drove, < 0 resisted)")
    figs.append(save_figure(fig, out / "participation.png"))
    fig, axes = plt.subplots(1, max(len(joints), 1), figsize=(4.2 * max(len(joints), 1), 3.2), squeeze=False)
    for j, joint in enumerate(joints):
        ax = axes[0][j]
        pts = [
            (k + 1, s["rom_rad"][s["joints"].index(joint)], s["rom_gait_rad"][s["joints"].index(joint)])
            for k, s in enumerate(strides)
            if joint in s["joints"]
        ]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] * DEG for p in pts], "o-", label="patient")
            ax.plot([p[0] for p in pts], [p[2] * DEG for p in pts], "s--", color="#999", label="gait")
            ax.set_xticks([p[0] for p in pts])
            ax.set_xlim(0.5, len(pts) + 0.5)
            ax.set_ylim(bottom=0.0)  # a range from zero: a few degrees must not look like a collapse
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no whole stride", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(f"{joint}: range of motion")
        ax.set_xlabel("stride")
        ax.set_ylabel("°")
    figs.append(save_figure(fig, out / "rom.png"))
    return figs


STRIDE_HEAD: tuple[str, ...] = ("leg", "stride", "joint", "duration", "ROM", "work", "true work")
STRIDE_HEAD += ("mean |τ̂| stance", "mean |τ̂| swing", "guidance RMS")


def _row(cells: Sequence[str], tag: str = "td") -> str:
    return "<tr>" + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>"


def page(summary: dict[str, Any], figures: Sequence[str]) -> str:
    """The summary page's HTML (every value from the summary escaped)."""
    e = lambda v: html.escape(str(v if v is not None else "—"))  # noqa: E731
    joints = summary.get("joints") or []
    total = [
        ("Patient", e(summary.get("patient") or "(none given)")),
        ("Session", e(summary.get("id"))),
        ("Started", e(when(summary.get("started_ns")))),
        ("Robot", e(summary.get("robot"))),
        ("Run by", e(summary.get("operator"))),
        ("Walk time", fmt(summary.get("walk_time_s"), ".0f", " s")),
        ("Steps (gait cycles)", e(summary.get("steps", 0))),
        ("Cadence", fmt(summary.get("cadence_per_min"), ".2f", " cycles/min")),
        ("Estimate valid", fmt(100.0 * summary.get("valid_fraction", 0.0), ".0f", " % of the cycles")),
    ]
    if summary.get("recovered"):
        total.append(("Note", "recovered from the record of a daemon that was stopped without closing the session"))
    head = ["", *map(e, joints)]
    rom, rom_gait = summary.get("rom_rad") or [], summary.get("rom_gait_rad") or []
    work = summary.get("participation_j") or []
    truth = summary.get("participation_truth_j")
    per_joint = [
        ["Range of motion", *(fmt(r * DEG if r is not None else None, ".1f", "°") for r in rom)],
        ["The gait's range", *(fmt(r * DEG if r is not None else None, ".1f", "°") for r in rom_gait)],
        ["Patient's work (participation)", *(fmt(w, "+.2f", " J") for w in work)],
    ]
    if truth:
        per_joint.append(["True patient's work (emulator)", *(fmt(w, "+.2f", " J") for w in truth)])
    strides = summary.get("strides") or []
    stride_rows = []
    for s in strides:
        for i, joint in enumerate(s["joints"]):
            stride_rows.append(
                _row(
                    [
                        e(s["leg"]),
                        e(s["index"]),
                        e(joint),
                        fmt(s["duration_s"], ".1f", " s"),
                        fmt(s["rom_rad"][i] * DEG, ".1f", "°"),
                        fmt(s["work_j"][i], "+.2f", " J"),
                        fmt((s.get("work_truth_j") or [None] * 9)[i], "+.2f", " J"),
                        fmt(s["mean_abs_tau_stance_nm"][i], ".2f", " N·m"),
                        fmt(s["mean_abs_tau_swing_nm"][i], ".2f", " N·m"),
                        fmt(s["guidance_rms_rad"][i] * DEG, ".2f", "°"),
                    ]
                )
            )
    imgs = "".join(f'<img src="{html.escape(f)}" alt="{html.escape(f)}">' for f in figures)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src 'self'; style-src 'unsafe-inline'">
<title>Session {e(summary.get("id"))}</title>
<style>
body {{ font: 15px/1.4 system-ui, sans-serif; margin: 2em; color: #222; max-width: 72em }}
table {{ border-collapse: collapse; margin: 0.5em 0 1.5em }}
td, th {{ border-bottom: 1px solid #ddd; padding: 0.25em 0.8em; text-align: left }}
th {{ background: #f3f3f3 }}
img {{ max-width: 100%; margin: 0.5em 0 }}
.small {{ color: #666; font-size: 13px }}
</style></head><body>
<h1>Session summary</h1>
<table>{"".join(_row([k, v]) for k, v in total)}</table>
<h2>Per joint, whole session</h2>
<table>{_row(head, "th")}{"".join(_row(r) for r in per_joint)}</table>
<p class="small">Participation is the patient's mechanical work, the torque estimate times the joint's speed,
summed over the cycles with a valid estimate: positive, the patient drove the movement; negative, they
resisted it; near zero, they rode along. Range of motion is the mean per stride.</p>
{imgs}
<h2>Per stride</h2>
<table>{_row(STRIDE_HEAD, "th")}
{"".join(stride_rows) or _row(["no whole stride in this session"])}</table>
<p class="small">Stance: the first 60 % of each gait cycle. Guidance: how far the admittance moved the gait
(RMS of q_r − q_d). docs/therapist.md says how each number is computed.</p>
</body></html>
"""


def write_summary(summary: dict[str, Any], out: Path, name: str = "summary.html") -> Path:
    """The page and its figures in `out`; its path."""
    out.mkdir(mode=0o700, parents=True, exist_ok=True)
    figs = per_stride_figures(summary, out)
    path = out / name
    write_file(path, page(summary, [f.name for f in figs]))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="exoctl-summary", description="a session's summary page from its summary.json")
    ap.add_argument("summary", help="summary.json (the session index's row)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--nice", type=int, default=0, help="lower this process's priority first")
    a = ap.parse_args(argv)
    if a.nice:
        os.nice(a.nice)
    os.umask(0o077)  # the patient's page: the owner's alone
    try:
        summary = json.loads(Path(a.summary).read_text())
        print(write_summary(summary, Path(a.out)))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"exoctl-summary: {a.summary}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
