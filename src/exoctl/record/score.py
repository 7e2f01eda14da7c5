"""Scoring a session: the daemon's record against the emulator's ground truth.

Both files are MCAP with wall-clock log times (one host), so the truth is
interpolated at each cycle's stamp. Tracking error is q_r − q over the cycles whose
torque the controller drove (passive, active, stopping, holding); the estimation
error τ_ext − τ̂ over those of them whose estimate was valid. Works on truncated files (a killed
daemon): what was written is scored.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from exoctl.core.feeds import feed_of_topic
from exoctl.core.metrics import max_abs, rmse
from exoctl.core.modes import TORQUE_MODES
from exoctl.record.mcaplog import read_messages
from exoctl.record.records import row_joints

TRACKING_MODES = frozenset(m.value for m in TORQUE_MODES)  # the controller tracks a reference


@dataclass
class Session:
    """The cycles of a daemon record as arrays (joint arrays are (N, joints))."""

    stamp_ns: np.ndarray
    t_s: np.ndarray
    seq: np.ndarray
    mode: list[str]
    q_d: np.ndarray
    q_r: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau_sent: np.ndarray
    tau_hat: np.ndarray
    k_hat: np.ndarray
    lateness_us: np.ndarray
    work_us: np.ndarray
    events: list[dict[str, Any]] = field(default_factory=list)
    stale: np.ndarray | None = None  # cycles without fresh feedback
    valid: np.ndarray | None = None  # the estimate meant something (torque on and acting, ...)
    joints: list[str] = field(default_factory=lambda: ["hip", "knee"])  # the columns of every joint array
    gait_cycles: np.ndarray | None = None  # the legs' gait phase in cycles (NaN: not walking; None: v<4 rows)
    session_records: list[dict[str, Any]] = field(default_factory=list)  # the record's /exo/session messages
    tau_acted: np.ndarray | None = None  # the torque the observer was told acted (None: rows without it)
    tau_cmd: np.ndarray | None = None  # the controller's demand before the safety limits (None: rows without it)
    duplicate_rows: int = 0  # cycles whose seq was already in the record (a peer's or a replay), not taken
    rejected_rows: int = 0  # messages on a cycle topic that are not a cycle record (wrong fields or types)

    @property
    def walking(self) -> np.ndarray:
        return np.array([m in TRACKING_MODES for m in self.mode], dtype=bool)

    @property
    def estimate_shown(self) -> np.ndarray:
        """τ̂ for figures: NaN (a gap in the curve) where the estimate was not valid, so
        that a released or faulted leg's numbers are never plotted as an estimate."""
        if self.valid is None:
            return self.tau_hat
        out = self.tau_hat.copy()
        out[~self.valid] = np.nan
        return out


@dataclass
class CycleRows:
    """A record's cycle rows as a reader keeps them: each well-formed row of one joint count,
    each cycle (seq) once, the first kept; what is refused, counted."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    width: int | None = None
    duplicates: int = 0
    rejected: int = 0
    _seen: set[int] = field(default_factory=set)

    def offer(self, msg: Any) -> bool:
        """Keep msg if it is a new cycle of this record's shape; True if kept."""
        n_joints = cycle_width(msg)
        if n_joints is None or (self.width is not None and n_joints != self.width):
            self.rejected += 1
            return False
        if msg["seq"] in self._seen:
            self.duplicates += 1
            return False
        self.width = n_joints
        self._seen.add(msg["seq"])
        self.rows.append(msg)
        return True


def load_session(paths: Iterable[str | Path]) -> Session:
    """The cycles (and events) of one or more consecutive MCAP files (rotation).

    A record of Zenoh (`exoctl record`) may hold what a local peer published beside the
    daemon: a row whose seq was already taken is dropped (the first stays), a row that is
    not a cycle record (fields missing, wrong types, another joint count) is refused;
    both are counted, never a traceback."""
    cycles = CycleRows()
    events: list[dict[str, Any]] = []
    sessions: list[dict[str, Any]] = []
    for path in paths:
        for topic, log_ns, msg in read_messages(path):
            # the daemon's own file (/exo/cycle) or `exoctl record` of Zenoh (exo/<robot>/telemetry)
            feed = feed_of_topic(topic)
            name = feed.name if feed is not None else None
            if name == "telemetry":
                cycles.offer(msg)
            elif name == "events":
                if isinstance(msg, dict) and isinstance(msg.get("message", ""), str):
                    events.append({"stamp_ns": log_ns, "level": msg.get("level"), "message": msg.get("message", "")})
            elif name == "session" and isinstance(msg, dict):
                sessions.append(msg)
    rows, width, duplicates, rejected = cycles.rows, cycles.width, cycles.duplicates, cycles.rejected
    if not rows:
        refused = f" ({rejected} messages were not cycle records)" if rejected else ""
        raise ValueError("no cycle records in " + ", ".join(map(str, paths)) + refused)

    def arr(key: str) -> np.ndarray:
        return np.array([r[key] for r in rows], dtype=float)

    return Session(
        stamp_ns=np.array([r["stamp_ns"] for r in rows], dtype=np.int64),
        t_s=arr("t_s"),
        seq=np.array([r["seq"] for r in rows], dtype=np.int64),
        mode=[r["mode"] for r in rows],
        q_d=arr("q_d_rad"),
        q_r=arr("q_r_rad"),
        q=arr("q_rad"),
        dq=arr("dq_radps"),
        tau_sent=arr("tau_sent_nm"),
        tau_hat=arr("tau_ext_hat_nm"),
        k_hat=arr("k_hat_nm") if all("k_hat_nm" in r for r in rows) else np.zeros((len(rows), width or 2)),
        lateness_us=np.array([r["timing"]["lateness_us"] for r in rows]),
        work_us=np.array([r["timing"]["work_us"] for r in rows]),
        events=events,
        stale=np.array([bool(r.get("stale", False)) for r in rows]),
        valid=np.array([bool(r.get("estimate_valid", True)) for r in rows]),
        joints=row_joints(rows[0]),
        gait_cycles=_cycles(rows) if all("gait_cycles" in r for r in rows) else None,
        session_records=sessions,
        tau_acted=arr("tau_acted_nm") if all("tau_acted_nm" in r for r in rows) else None,
        tau_cmd=arr("tau_cmd_nm") if all("tau_cmd_nm" in r for r in rows) else None,
        duplicate_rows=duplicates,
        rejected_rows=rejected,
    )


_JOINT_ARRAYS = ("q_d_rad", "q_r_rad", "q_rad", "dq_radps", "tau_sent_nm", "tau_ext_hat_nm")


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def cycle_width(msg: Any) -> int | None:
    """The joint count of a well-formed cycle record, else None."""
    if not isinstance(msg, dict):
        return None
    timing = msg.get("timing")
    if not (
        isinstance(msg.get("seq"), int)
        and isinstance(msg.get("stamp_ns"), int)
        and _number(msg.get("t_s"))
        and isinstance(msg.get("mode"), str)
        and isinstance(timing, dict)
        and _number(timing.get("lateness_us"))
        and _number(timing.get("work_us"))
    ):
        return None
    arrays = [msg.get(k) for k in _JOINT_ARRAYS]
    if "k_hat_nm" in msg:
        arrays.append(msg["k_hat_nm"])
    width = len(arrays[0]) if isinstance(arrays[0], list) else 0
    if not 0 < width <= 16 or not all(isinstance(a, list) and len(a) == width and all(map(_number, a)) for a in arrays):
        return None
    cycles = msg.get("gait_cycles")  # one per leg
    if cycles is not None and not (
        isinstance(cycles, list) and 0 < len(cycles) <= width and all(c is None or _number(c) for c in cycles)
    ):
        return None
    joints = msg.get("joints")
    if joints is not None and not (
        isinstance(joints, list) and len(joints) == width and all(isinstance(j, str) for j in joints)
    ):
        return None
    return width


def _cycles(rows: list[dict[str, Any]]) -> np.ndarray:
    """gait_cycles, null (not walking) as NaN."""
    return np.array([[math.nan if c is None else c for c in r["gait_cycles"]] for r in rows], dtype=float)


@dataclass
class Truth:
    """The emulator's ground truth of a session, as arrays."""

    stamp_ns: np.ndarray
    t_s: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau_ext: np.ndarray
    tau_motor: np.ndarray


def _is_truth(topic: str) -> bool:
    feed = feed_of_topic(topic)
    return feed is not None and feed.name == "truth"


def load_truth(path: str | Path) -> Truth:
    """exo-motorsim's --truth file, or the sim/truth channel of an `exoctl record` file."""
    rows = [(m.get("stamp_ns", log_ns), m) for topic, log_ns, m in read_messages(path) if _is_truth(topic)]
    if not rows:
        raise ValueError(f"no ground truth in {path}")
    return Truth(
        stamp_ns=np.array([t for t, _ in rows], dtype=np.int64),
        t_s=np.array([m["t_s"] for _, m in rows]),
        q=np.array([m["q_rad"] for _, m in rows]),
        dq=np.array([m["dq_radps"] for _, m in rows]),
        tau_ext=np.array([m["tau_ext_nm"] for _, m in rows]),
        tau_motor=np.array([m["tau_motor_nm"] for _, m in rows]),
    )


def truth_window(session: Session, truth: Truth) -> np.ndarray:
    """The session's cycles that fall inside the ground truth's time span."""
    return (session.stamp_ns >= truth.stamp_ns[0]) & (session.stamp_ns <= truth.stamp_ns[-1])


def _interpolated(truth: Truth, values: np.ndarray, stamp_ns: np.ndarray) -> np.ndarray:
    x = (truth.stamp_ns - truth.stamp_ns[0]).astype(float)
    xi = (stamp_ns - truth.stamp_ns[0]).astype(float)
    return np.stack([np.interp(xi, x, values[:, j]) for j in range(values.shape[1])], axis=1)


def truth_at(truth: Truth, stamp_ns: np.ndarray) -> np.ndarray:
    """The true τ_ext (N, joints) at the given wall-clock stamps (linear interpolation)."""
    return _interpolated(truth, truth.tau_ext, stamp_ns)


def truth_velocity_at(truth: Truth, stamp_ns: np.ndarray) -> np.ndarray:
    """The true q̇ (N, joints) at the given wall-clock stamps (linear interpolation)."""
    return _interpolated(truth, truth.dq, stamp_ns)


def joined_truth(truths: Sequence[Truth]) -> Truth:
    """Every leg's emulator's truth as one, its joints leg after leg, on the first's instants
    (the others interpolated to them; the span: where all overlap)."""
    if len(truths) == 1:
        return truths[0]
    lo = max(t.stamp_ns[0] for t in truths)
    hi = min(t.stamp_ns[-1] for t in truths)
    base = truths[0]
    keep = (base.stamp_ns >= lo) & (base.stamp_ns <= hi)
    stamps = base.stamp_ns[keep]

    def at(t: Truth, a: np.ndarray) -> np.ndarray:
        x = (t.stamp_ns - lo).astype(float)
        xi = (stamps - lo).astype(float)
        return np.stack([np.interp(xi, x, a[:, j]) for j in range(a.shape[1])], axis=1)

    return Truth(
        stamp_ns=stamps,
        t_s=base.t_s[keep],
        q=np.hstack([at(t, t.q) for t in truths]),
        dq=np.hstack([at(t, t.dq) for t in truths]),
        tau_ext=np.hstack([at(t, t.tau_ext) for t in truths]),
        tau_motor=np.hstack([at(t, t.tau_motor) for t in truths]),
    )


def percentiles(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return {
        "p50": float(np.percentile(values, 50)),
        "p99": float(np.percentile(values, 99)),
        "max": float(np.max(values)),
    }


def patient_work_j(tau_nm: np.ndarray, dq_radps: np.ndarray, t_s: np.ndarray, sel: np.ndarray) -> list[float]:
    """The patient's mechanical work per joint over the selected cycles, J: the sum of
    τ·q̇·Δt (positive: the patient drove the motion; negative: they resisted it). A cycle's
    Δt is its time since the one before, at most 5 periods (a pause is not work)."""
    dt = np.diff(t_s, prepend=t_s[0] if len(t_s) else 0.0)
    period = float(np.median(dt[1:])) if len(dt) > 1 else 0.0
    dt = np.clip(dt, 0.0, 5.0 * period)
    return [float(np.sum(tau_nm[sel, j] * dq_radps[sel, j] * dt[sel])) for j in range(tau_nm.shape[1])]


SATURATION_NM = 0.1  # the demand this far beyond what was sent: the limit clamped it (a 12-bit LSB is ≤ 0.03 N·m)


def torque_saturated_cycles(session: Session) -> list[int]:
    """Per joint, the walking cycles whose torque demand the safety limit clamped: |τ_cmd| above
    |τ_sent| by more than the codec's rounding. Walking: on the gait or blending off it (a
    hold's release ramps the torque down on purpose)."""
    assert session.tau_cmd is not None
    walk = np.array([m in ("active", "passive", "stopping") for m in session.mode], dtype=bool)
    over = np.abs(session.tau_cmd[walk]) - np.abs(session.tau_sent[walk]) > SATURATION_NM
    return [int(over[:, j].sum()) for j in range(over.shape[1])]


def score(session: Session, truth: Truth | None) -> dict[str, Any]:
    """Tracking and estimation errors over the walking cycles, and loop timing."""
    walk = session.walking
    err = (session.q_r - session.q)[walk]
    joints = range(len(session.joints))
    none = [None for _ in joints]
    out: dict[str, Any] = {
        "joints": list(session.joints),
        "cycles": int(len(session.seq)),
        "walking_cycles": int(walk.sum()),
        "tracking_rmse_rad": [rmse(err[:, j]) for j in joints] if walk.any() else none,
        "tracking_max_rad": [max_abs(err[:, j]) for j in joints] if walk.any() else none,
        "lateness_us": percentiles(session.lateness_us[1:]),
        "work_us": percentiles(session.work_us[1:]),
    }
    if session.tau_cmd is not None:
        out["torque_saturated_cycles"] = torque_saturated_cycles(session)
    counted = walk & (session.valid if session.valid is not None else True)  # only a valid estimate counts
    if truth is None:
        out["participation_j"] = patient_work_j(session.tau_hat, session.dq, session.t_s, counted)
        return out
    counted &= truth_window(session, truth)  # the same cycles for the estimate and the truth
    true_tau, true_dq = truth_at(truth, session.stamp_ns), truth_velocity_at(truth, session.stamp_ns)
    out["participation_j"] = patient_work_j(session.tau_hat, session.dq, session.t_s, counted)
    out["participation_truth_j"] = patient_work_j(true_tau, true_dq, session.t_s, counted)
    if counted.any():
        est_err = true_tau[counted] - session.tau_hat[counted]
        out["estimation_rmse_nm"] = [rmse(est_err[:, j]) for j in joints]
        out["estimation_max_nm"] = [max_abs(est_err[:, j]) for j in joints]
    else:
        out["estimation_rmse_nm"] = none
    return out
