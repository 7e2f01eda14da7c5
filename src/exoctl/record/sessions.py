"""A session in the record and in the index: who walked, who ran it, and what the patient did.

The interface writes a "begin" message on /exo/session when a walk begins (the patient's
pseudonymous ID, the operator, the parameters, the config) and an "end" message with the
session's summary when it ends; both land in the record, and the summary in the index.
A record whose session has no end (a killed daemon) is summarised from its cycle rows
when it is recovered: the same meter (core/strides.py) over the same rows.
"""

from __future__ import annotations

import json
import secrets
import time
from pathlib import Path
from typing import Any

import numpy as np

from exoctl.core.feeds import topic
from exoctl.core.strides import SessionMeter
from exoctl.record.index import SessionIndex
from exoctl.record.mcaplog import read_messages
from exoctl.record.outputs import write_file
from exoctl.record.records import foxglove_time
from exoctl.record.score import TRACKING_MODES, Session, Truth, truth_at, truth_velocity_at, truth_window

SUMMARY_VERSION = 1
MATCH_NS = 1_000_000_000  # a begin message this close to a walk's first row is that walk's


def new_session_id(robot: str, started_ns: int) -> str:
    """Unique and sortable: the robot, the UTC start, a random tail (two sessions in a second)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(started_ns / 1e9))
    return f"{robot}-{stamp}-{secrets.token_hex(3)}"


def begin_record(
    session_id: str,
    patient: str | None,
    operator: str | None,
    robot: str,
    started_ns: int,
    params: dict[str, Any],
    config: str,
) -> dict[str, Any]:
    """The /exo/session message a walk begins with."""
    return {
        "v": SUMMARY_VERSION,
        "event": "begin",
        "id": session_id,
        "patient": patient,
        "operator": operator,
        "robot": robot,
        "stamp_ns": started_ns,  # the walk's first row
        "stamp": foxglove_time(started_ns),
        "params": params,
        "config": config,
    }


def summary_of(
    meter: SessionMeter,
    begin: dict[str, Any],
    ended_ns: int,
    record: str | None,
    recovered: bool = False,
) -> dict[str, Any]:
    """The session's summary: the index's row and the end message's body."""
    return {
        "v": SUMMARY_VERSION,
        "id": begin["id"],
        "patient": begin.get("patient"),
        "operator": begin.get("operator"),
        "robot": begin.get("robot"),
        "started_ns": begin["stamp_ns"],
        "ended_ns": ended_ns,
        "record": record,
        "recovered": recovered,
        **meter.totals(),
        "strides": [s.as_dict() for s in meter.strides],
        "params": begin.get("params", {}),
    }


def end_record(summary: dict[str, Any]) -> dict[str, Any]:
    """The /exo/session message a walk ends with: its summary, times as {sec, nsec} (a
    JavaScript reader, Foxglove's, loses digits of an integer in ns)."""
    body = {k: v for k, v in summary.items() if k not in ("started_ns", "ended_ns")}
    body["started"] = foxglove_time(summary["started_ns"])
    body["ended"] = foxglove_time(summary["ended_ns"])
    return {
        "v": SUMMARY_VERSION,
        "event": "end",
        "id": summary["id"],
        "stamp_ns": summary["ended_ns"],
        "stamp": foxglove_time(summary["ended_ns"]),
        "summary": body,
    }


def sessions_of(
    session: Session,
    truth: Truth | None = None,
    period_s: float | None = None,
    record: str | None = None,
    robot: str = "",
) -> list[dict[str, Any]]:
    """The summaries of every walk in a record's cycles (begin messages give their patient
    and operator); with a truth, the true patient's work beside the estimate's."""
    if session.gait_cycles is None:
        return []  # rows before schema 4 carry no gait phase
    n = len(session.t_s)
    if period_s is None:
        period_s = float(np.median(np.diff(session.t_s))) if n > 1 else 0.001
    tau_true = dq_true = None
    counted = np.ones(n, dtype=bool)
    if truth is not None:
        tau_true = truth_at(truth, session.stamp_ns).tolist()
        dq_true = truth_velocity_at(truth, session.stamp_ns).tolist()
        counted = truth_window(session, truth)  # outside the truth's span the estimate is not compared
    valid = (session.valid if session.valid is not None else np.ones(n, dtype=bool)) & counted
    driving = [m in TRACKING_MODES for m in session.mode]
    cols = [a.tolist() for a in (session.gait_cycles, session.q, session.q_d, session.q_r, session.dq, session.tau_hat)]
    t = session.t_s.tolist()
    valid_l = valid.tolist()
    begins = [r for r in session.session_records if r.get("event") == "begin"]
    ends = {r["id"]: r for r in session.session_records if r.get("event") == "end" and "id" in r}
    out: list[dict[str, Any]] = []
    meter: SessionMeter | None = None
    first_ns = 0
    for i in range(n):
        if meter is None:
            meter = SessionMeter(session.joints, period_s, truth=truth is not None)
        was_started = meter.started
        meter.add(
            t[i],
            driving[i],
            valid_l[i],
            cols[0][i],
            cols[1][i],
            cols[2][i],
            cols[3][i],
            cols[4][i],
            cols[5][i],
            tau_true[i] if tau_true is not None else None,
            dq_true[i] if dq_true is not None else None,
        )
        if meter.started and not was_started:
            first_ns = int(session.stamp_ns[i])
        if meter.ended:
            out.append(_summarised(meter, begins, ends, first_ns, int(session.stamp_ns[i]), record, robot))
            meter = None
    if meter is not None and meter.started:  # the record ends mid-session (killed, or still running)
        out.append(_summarised(meter, begins, ends, first_ns, int(session.stamp_ns[-1]), record, robot, cut=True))
    return out


def _summarised(
    meter: SessionMeter,
    begins: list[dict[str, Any]],
    ends: dict[str, dict[str, Any]],
    first_ns: int,
    last_ns: int,
    record: str | None,
    robot: str,
    cut: bool = False,
) -> dict[str, Any]:
    near = [b for b in begins if abs(int(b.get("stamp_ns", 0)) - first_ns) <= MATCH_NS]
    begin = (
        near[-1]
        if near
        else begin_record(new_session_id(robot or "exo", first_ns), None, None, robot, first_ns, {}, "")
    )
    summary = summary_of(meter, begin, last_ns, record, recovered=cut and begin["id"] not in ends)
    summary["complete"] = not cut
    return summary


def store_summary(index: SessionIndex, pages: Path, summary: dict[str, Any]) -> Path:
    """A session filed: its summary.json (owner-only) in pages/<id>/ and its row in the index;
    the JSON's path (the page is drawn from it)."""
    folder = pages / summary["id"]
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    summary["page"] = str(folder / "summary.html")
    data = folder / "summary.json"
    write_file(data, json.dumps(summary, indent=1, allow_nan=False))
    index.add(summary)
    return data


def open_sessions(path: Path) -> set[str]:
    """The ids of the sessions a record begins and never ends (its daemon was killed)."""
    begun: set[str] = set()
    ended: set[str] = set()
    for _, _, m in read_messages(path, {topic("session")}):
        if isinstance(m, dict) and isinstance(m.get("id"), str):
            (begun if m.get("event") == "begin" else ended).add(m["id"])
    return begun - ended
