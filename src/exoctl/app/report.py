"""The session report: metrics.json and figures of a recorded session.

One report for every caller: `exoctl report FILE` and the demo's end of session.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from exoctl.record.outputs import write_file
from exoctl.record.records import SequenceGaps
from exoctl.record.score import Session, Truth, load_session, load_truth, score, truth_at, truth_window


def sequence_gaps(seq: Any) -> int:
    counter = SequenceGaps()
    for n in seq:
        counter.add(int(n))
    return counter.gaps


def fault_events(session: Session) -> list[str]:
    return [e["message"] for e in session.events if "→ fault" in e["message"] or "→ estop" in e["message"]]


MAX_SUMMARY_PAGES = 20  # a record of many short "walks" (a peer's rows among the daemon's) draws no more


def session_numbers(session: Session, truth: Truth | None, out: Path, period_us: float | None) -> dict[str, Any]:
    """The therapist's numbers of the record's walks (core/strides.py) and each one's page
    (summary.html; summary-2.html, ... for a record of several walks, the first MAX_SUMMARY_PAGES)."""
    from exoctl.app.summary import write_summary
    from exoctl.record.sessions import sessions_of

    found = sessions_of(session, truth, period_us * 1e-6 if period_us else None)
    pages = [
        write_summary(s, out, "summary.html" if k == 0 else f"summary-{k + 1}.html").name
        for k, s in enumerate(found[:MAX_SUMMARY_PAGES])
    ]
    numbers: dict[str, Any] = {
        "steps": sum(s["steps"] for s in found),
        "sessions": found,
        "summary_pages": pages,
        "summary_pages_left_out": max(0, len(found) - MAX_SUMMARY_PAGES),
    }
    if len(found) == 1:  # the usual record: one walk
        numbers.update({k: found[0][k] for k in ("walk_time_s", "cadence_per_min", "rom_rad", "rom_gait_rad")})
        numbers["participation_strides_j"] = [st["work_j"] for st in found[0]["strides"]]
    return numbers


def try_truth(path: Path | None) -> Truth | None:
    """The ground truth in `path` (an emulator's --truth file, or a recording with it), if any."""
    if path is None or not path.exists():
        return None
    try:
        return load_truth(path)
    except (ValueError, KeyError):
        return None


def session_report(
    paths: list[Path],
    truth: Truth | None,
    out: Path,
    period_us: float | None = None,
    extra: dict[str, Any] | None = None,
) -> tuple[Session, dict[str, Any]]:
    """Score the session, draw its figures into `out`, write out/metrics.json."""
    from exoctl.app.plots import estimate_figures, timing_figure, tracking_figures

    session = load_session(paths)
    if truth is not None and truth.tau_ext.shape[1] != len(session.joints):
        raise ValueError(
            f"the ground truth has {truth.tau_ext.shape[1]} joints, the record {len(session.joints)} "
            f"({', '.join(session.joints)}): give each leg's --truth, in the legs' order"
        )
    m = score(session, truth)
    m.update(
        {
            "duration_s": float(session.t_s[-1] - session.t_s[0]) if len(session.t_s) > 1 else 0.0,
            "modes": sorted(set(session.mode)),
            "fault_events": fault_events(session),
            "sequence_gaps": sequence_gaps(session.seq),
            "duplicate_rows": session.duplicate_rows,
            "rejected_rows": session.rejected_rows,
        }
    )
    m.update(extra or {})
    out.mkdir(parents=True, exist_ok=True)
    m.update(session_numbers(session, truth, out, period_us))
    figs = tracking_figures(
        {"exoctld": {"t_s": session.t_s, "q_d": session.q_d, "q_r": session.q_r, "q": session.q}},
        out,
        joints=session.joints,
    )
    if truth is not None:
        inside = truth_window(session, truth)
        if inside.any():
            figs += estimate_figures(
                session.t_s[inside],
                truth_at(truth, session.stamp_ns[inside]),
                session.estimate_shown[inside],
                out,
                joints=session.joints,
            )
    if period_us is None:
        period_us = float(session.t_s[1] - session.t_s[0]) * 1e6 if len(session.t_s) > 1 else 1000.0
    figs.append(timing_figure(session.work_us, session.lateness_us, out, round(period_us)))
    m["figures"] = [p.name for p in figs]
    write_file(out / "metrics.json", json.dumps(m, indent=2) + "\n")
    return session, m
