"""What the patient did, stride by stride: gait cycles, cadence, range of motion, the
patient's participation (the work of the torque estimate) and the guidance the
admittance gave, from the cycle rows, one row at a time (the interface live, a report
from a record: the same code).

A stride is one gait cycle of a leg, told by its gait phase (the row's gait_cycles: 0.0
at the start, 1.0 one cycle later): it is counted when the phase crosses a whole number
and the meter saw the stride from its beginning. The phase runs on control time, so a
pause in feedback pauses it; a speed change stretches it.

Stance and swing: the first STANCE_FRACTION of a cycle from phase 0 is taken as stance
(heel strike at 0, Perry's 60/40 split of normal gait). The paper's gait is not
annotated with its events, so this split is a convention, said so in docs/therapist.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

STANCE_FRACTION = 0.6  # of a gait cycle from heel strike (phase 0)
START_SLACK_CYCLES = 0.02  # a first row this close after a whole phase saw its stride begin


@dataclass(frozen=True)
class Stride:
    """One leg's completed gait cycle; per-joint lists in `joints` order."""

    leg: str
    index: int  # 1, 2, ... per leg
    start_t_s: float  # loop time at its start
    duration_s: float
    joints: list[str]
    rom_rad: list[float]  # max q − min q
    rom_gait_rad: list[float]  # the same of the gait q_d
    work_j: list[float]  # Σ τ̂·q̇·Δt over valid cycles: > 0 the patient drove, < 0 resisted
    work_truth_j: list[float] | None  # the same of the true τ_ext, q̇ (a report with a truth)
    mean_abs_tau_stance_nm: list[float | None]
    mean_abs_tau_swing_nm: list[float | None]
    guidance_rms_rad: list[float]  # RMS of q_r − q_d: how far the admittance moved the gait
    guidance_max_rad: list[float]
    valid_fraction: float  # of the stride's cycles with a valid estimate

    @property
    def cadence_per_min(self) -> float:
        return 60.0 / self.duration_s if self.duration_s > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cadence_per_min"] = self.cadence_per_min
        return d


class _JointSums:
    __slots__ = (
        "q_min",
        "q_max",
        "qd_min",
        "qd_max",
        "work",
        "work_true",
        "st_sum",
        "st_n",
        "sw_sum",
        "sw_n",
        "g2",
        "gmax",
    )

    def __init__(self) -> None:
        self.q_min = self.qd_min = math.inf
        self.q_max = self.qd_max = -math.inf
        self.work = self.work_true = self.st_sum = self.sw_sum = self.g2 = self.gmax = 0.0
        self.st_n = self.sw_n = 0


class _LegStride:
    """The stride under way on one leg."""

    def __init__(self, whole: int, from_start: bool, t_s: float, n_joints: int) -> None:
        self.whole = whole  # floor of the phase: which cycle this is
        self.from_start = from_start  # seen from its first row: it may count
        self.t0_s = t_s
        self.rows = 0
        self.valid_rows = 0
        self.sums = [_JointSums() for _ in range(n_joints)]


def legs_of_joints(joints: Sequence[str]) -> list[tuple[str, list[int]]]:
    """(leg name, its joints' indices) in row order: pairs of joints, named by the prefix
    before the joint's own name ("left_hip" → "left"; "hip" → "leg")."""
    out: list[tuple[str, list[int]]] = []
    for k in range(0, len(joints), 2):
        name = joints[k].rpartition("_")[0] or "leg"
        out.append((name, list(range(k, min(k + 2, len(joints))))))
    return out


class SessionMeter:
    """One session's strides and totals, fed a cycle row at a time.

    A session begins at the first row on the gait (a finite phase) and ends at the first
    row after it where the controller no longer drives (idle, fault, e-stop): the stop's
    blend and hold belong to it, and the patient's work there counts in the totals.
    """

    def __init__(self, joints: Sequence[str], period_s: float, truth: bool = False) -> None:
        self.joints = list(joints)
        self.legs = legs_of_joints(self.joints)
        self.period_s = period_s
        self.truth = truth
        self.started = False
        self.ended = False
        self.start_t_s = 0.0
        self.end_t_s = 0.0
        self.walk_time_s = 0.0  # rows on the gait
        self.strides: list[Stride] = []
        n = len(self.joints)
        self.work_j = [0.0] * n
        self.work_truth_j = [0.0] * n
        self.valid_rows = 0
        self.rows = 0
        self._q_min = [math.inf] * n
        self._q_max = [-math.inf] * n
        self._under_way: list[_LegStride | None] = [None] * len(self.legs)
        self._last_t_s: float | None = None

    def add(
        self,
        t_s: float,
        driving: bool,
        valid: bool,
        cycles: Sequence[float],
        q: Sequence[float],
        q_d: Sequence[float],
        q_r: Sequence[float],
        dq: Sequence[float],
        tau_hat: Sequence[float],
        tau_true: Sequence[float] | None = None,
        dq_true: Sequence[float] | None = None,
    ) -> list[Stride]:
        """One row; the strides it completed (usually none)."""
        if self.ended:
            return []
        on_gait = [c == c for c in cycles]  # NaN: not walking
        if not self.started:
            if not driving or not any(on_gait):
                return []  # a leg held after a fault keeps its gait's phase: no session begins there
            self.started = True
            self.start_t_s = t_s
        elif not driving:
            self.ended = True
            self.end_t_s = t_s
            return []
        # a pause is not work: a cycle counts at most 5 periods (record.score does the same)
        prev = self._last_t_s
        dt = 0.0 if prev is None else min(max(t_s - prev, 0.0), 5.0 * self.period_s)
        self._last_t_s = t_s
        self.rows += 1
        if any(on_gait):
            self.walk_time_s += dt
        if valid:
            self.valid_rows += 1
            w, wt = self.work_j, self.work_truth_j
            for j in range(len(w)):
                w[j] += tau_hat[j] * dq[j] * dt
                if tau_true is not None and dq_true is not None:
                    wt[j] += tau_true[j] * dq_true[j] * dt
        done: list[Stride] = []
        for k, (leg, idx) in enumerate(self.legs):
            c = cycles[idx[0]]
            if c != c:
                self._under_way[k] = None  # off the gait (stopping): the stride under way does not count
                continue
            for j in idx:
                if q[j] < self._q_min[j]:
                    self._q_min[j] = q[j]
                if q[j] > self._q_max[j]:
                    self._q_max[j] = q[j]
            whole = math.floor(c)
            s = self._under_way[k]
            if s is None or whole != s.whole:
                if s is not None and whole == s.whole + 1 and s.from_start:
                    done.append(self._finish(leg, idx, s, t_s))
                from_start = s is not None or c - whole < START_SLACK_CYCLES
                s = self._under_way[k] = _LegStride(whole, from_start, t_s, len(idx))
            self._accumulate(s, idx, c - whole, dt, valid, q, q_d, q_r, dq, tau_hat, tau_true, dq_true)
        self.strides.extend(done)
        return done

    def _accumulate(
        self,
        s: _LegStride,
        idx: list[int],
        frac: float,
        dt: float,
        valid: bool,
        q: Sequence[float],
        q_d: Sequence[float],
        q_r: Sequence[float],
        dq: Sequence[float],
        tau: Sequence[float],
        tau_true: Sequence[float] | None,
        dq_true: Sequence[float] | None,
    ) -> None:
        s.rows += 1
        s.valid_rows += valid
        stance = frac < STANCE_FRACTION
        for a, j in zip(s.sums, idx):
            qj, qdj = q[j], q_d[j]
            if qj < a.q_min:
                a.q_min = qj
            if qj > a.q_max:
                a.q_max = qj
            if qdj < a.qd_min:
                a.qd_min = qdj
            if qdj > a.qd_max:
                a.qd_max = qdj
            g = q_r[j] - qdj
            a.g2 += g * g
            if abs(g) > a.gmax:
                a.gmax = abs(g)
            if valid:
                a.work += tau[j] * dq[j] * dt
                if tau_true is not None and dq_true is not None:
                    a.work_true += tau_true[j] * dq_true[j] * dt
                if stance:
                    a.st_sum += abs(tau[j])
                    a.st_n += 1
                else:
                    a.sw_sum += abs(tau[j])
                    a.sw_n += 1

    def _finish(self, leg: str, idx: list[int], s: _LegStride, t_end_s: float) -> Stride:
        sums = s.sums
        n = max(s.rows, 1)
        return Stride(
            leg=leg,
            index=self._next_index(leg),
            start_t_s=s.t0_s,
            duration_s=t_end_s - s.t0_s,
            joints=[self.joints[j] for j in idx],
            rom_rad=[a.q_max - a.q_min for a in sums],
            rom_gait_rad=[a.qd_max - a.qd_min for a in sums],
            work_j=[a.work for a in sums],
            work_truth_j=[a.work_true for a in sums] if self.truth else None,
            mean_abs_tau_stance_nm=[a.st_sum / a.st_n if a.st_n else None for a in sums],
            mean_abs_tau_swing_nm=[a.sw_sum / a.sw_n if a.sw_n else None for a in sums],
            guidance_rms_rad=[math.sqrt(a.g2 / n) for a in sums],
            guidance_max_rad=[a.gmax for a in sums],
            valid_fraction=s.valid_rows / n,
        )

    def _next_index(self, leg: str) -> int:
        """The number the leg's next completed stride takes (1, 2, ...)."""
        return sum(1 for x in self.strides if x.leg == leg) + 1

    def current(self) -> list[dict[str, Any]]:
        """Per leg, the stride under way: how far into it (0–1) and the patient's work so far, J."""
        out: list[dict[str, Any]] = []
        for (leg, _), s in zip(self.legs, self._under_way):
            if s is None:
                out.append({"leg": leg, "stride": None, "work_j": None})
                continue
            out.append(
                {
                    "leg": leg,
                    "stride": self._next_index(leg),
                    "counts": s.from_start,
                    "work_j": [a.work for a in s.sums],
                }
            )
        return out

    def totals(self) -> dict[str, Any]:
        """The session in numbers (per-joint lists in `joints` order)."""
        n = len(self.joints)
        rom: list[float | None] = [None] * n
        rom_gait: list[float | None] = [None] * n
        by_joint: list[list[Stride]] = [[] for _ in range(n)]
        for st in self.strides:
            for j_name in st.joints:
                by_joint[self.joints.index(j_name)].append(st)
        for j in range(n):
            mine = by_joint[j]
            if mine:
                k = [st.joints.index(self.joints[j]) for st in mine]
                rom[j] = sum(st.rom_rad[i] for st, i in zip(mine, k)) / len(mine)
                rom_gait[j] = sum(st.rom_gait_rad[i] for st, i in zip(mine, k)) / len(mine)
            elif self._q_max[j] > self._q_min[j]:
                rom[j] = self._q_max[j] - self._q_min[j]  # no whole stride: the walk's own range
        cadence = 0.0
        for leg, _ in self.legs:
            durations = [st.duration_s for st in self.strides if st.leg == leg]
            if durations:
                cadence += 60.0 * len(durations) / sum(durations)
        return {
            "joints": list(self.joints),
            "legs": [leg for leg, _ in self.legs],
            "walk_time_s": self.walk_time_s,
            "steps": len(self.strides),
            "cadence_per_min": cadence if self.strides else None,
            "rom_rad": rom,
            "rom_gait_rad": rom_gait,
            "participation_j": list(self.work_j),
            "participation_truth_j": list(self.work_truth_j) if self.truth else None,
            "valid_fraction": self.valid_rows / self.rows if self.rows else 0.0,
        }
