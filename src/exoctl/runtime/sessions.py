"""The interface's sessions: what the patient did, live, and where it goes.

Every cycle row feeds the session meter (core/strides.py). A walk's session begins at
its first row on the gait and is the patient's the confirmed start named
(`exoctl start --patient P001`); each completed stride goes into the record
(/exo/stride) and onto Zenoh (exo/<robot>/strides, the console's biofeedback), and the
status carries the running numbers. When the session ends, its summary goes into the
record (/exo/session), into the session index (a worker thread: the pump never waits
on the disk) and onto one page for the clinician, drawn by a child process
(`python -m exoctl.app.summary`: matplotlib must not share this process's CPU time
with the rows).

On start, records in the recording folder whose session never ended (a killed daemon)
are summarised from their rows and indexed by a child process (`exoctl.app.recover`).
"""

from __future__ import annotations

import json
import logging
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from exoctl.core.feeds import topic
from exoctl.core.modes import TORQUE_MODES
from exoctl.core.strides import SessionMeter
from exoctl.record.index import INDEX_FILE, SessionIndexError, SqliteIndex
from exoctl.record.mcaplog import McapLogger
from exoctl.record.records import MODES, RowLayout, foxglove_time
from exoctl.record.sessions import begin_record, end_record, new_session_id, store_summary, summary_of
from exoctl.record.strict_json import dumps

log = logging.getLogger("exoctld")

NAME_WITHIN_S = 2.0  # a confirmed start names the walk that began this long before its answer came
LAST_STRIDES = 12  # the status's biofeedback: this many recent strides
PAGE_WAIT_S = 120.0  # a summary page's drawing, at most
MAX_PAGES_BEHIND = 5  # sessions waiting to be indexed beyond which pages are not drawn (the index still is)
DRIVING = frozenset(m.value for m in TORQUE_MODES)  # a session goes on while the controller drives
ROW_FIELDS: tuple[str, ...] = (
    "t_s",
    "stamp_ns",
    "mode",
    "estimate_valid",
    "gait_cycles",
)  # what the meter reads of a row
ROW_FIELDS += ("q_rad", "q_d_rad", "q_r_rad", "dq_radps", "tau_ext_hat_nm")


class SessionKeeper:
    """Sessions of one daemon: meter, record, Zenoh, index, summary page."""

    def __init__(
        self,
        layout: RowLayout,
        robot: str,
        period_s: float,
        folder: Path | None,
        mcap: McapLogger | None,
        publish: Callable[[str, bytes], None] | None,
        params: Callable[[], dict[str, Any]],
        config: str,
        patient: str | None = None,
    ) -> None:
        """folder: where the index and the summary pages go (None: neither); patient: the
        first walk's (a daemon started with --autostart --patient)."""
        self.layout = layout
        self.robot = robot
        self.period_s = period_s
        self.folder = folder
        self.mcap = mcap
        self.publish = publish
        self.params = params
        self.config = config
        self._pending: tuple[str | None, str | None] | None = (
            (patient, "[local] exoctld --autostart") if patient else None
        )
        self._meter = SessionMeter(layout.joints, period_s)
        self._begin: dict[str, Any] | None = None
        self._begun_mono = 0.0
        self._named = False
        self.last: dict[str, Any] | None = None  # the latest session's summary
        lay = layout
        n = len(lay.joints)
        self._n = n
        self._ix = tuple(lay.index[k] for k in ROW_FIELDS)
        self._driving_codes = frozenset(i for i, m in enumerate(MODES) if m in DRIVING)
        self._work: queue.SimpleQueue[tuple[str, Any] | None] = queue.SimpleQueue()
        self._children: list[subprocess.Popen[bytes]] = []
        self._closing = False
        self._thread: threading.Thread | None = None
        if folder is not None:
            self._thread = threading.Thread(target=self._run, name="session-index", daemon=True)
            self._thread.start()

    # -- the rows (the pump, main thread) --------------------------------------------------------
    def add_row(self, v: tuple[Any, ...]) -> None:
        t_i, stamp_i, mode_i, valid_i, c_i, q_i, qd_i, qr_i, dq_i, tau_i = self._ix
        n = self._n
        m = self._meter
        started = m.started
        if not started and all(c != c for c in v[c_i : c_i + n]):
            return  # no walk under way, none beginning: the usual idle row costs this much
        done = m.add(
            v[t_i],
            v[mode_i] in self._driving_codes,
            v[valid_i],
            v[c_i : c_i + n],
            v[q_i : q_i + n],
            v[qd_i : qd_i + n],
            v[qr_i : qr_i + n],
            v[dq_i : dq_i + n],
            v[tau_i : tau_i + n],
        )
        if m.started and not started:
            self._begin_session(v[stamp_i])
        for stride in done:
            self._stride(stride.as_dict(), v[stamp_i])
        if m.ended:
            self._end_session(v[stamp_i])

    def on_started(self, answer: dict[str, Any], patient: str | None, who: str) -> None:
        """A start the loop confirmed: its walk is this patient's (begun already, or next)."""
        if not answer.get("ok"):
            return
        b = self._begin
        if b is not None and not self._named and time.monotonic() - self._begun_mono <= NAME_WITHIN_S:
            b["patient"], b["operator"] = patient, who
            self._write_begin()
        else:
            self._pending = (patient, who)

    def tick(self) -> None:
        """A few times a second: a walk no start named is written down unnamed."""
        if self._begin is not None and not self._named and time.monotonic() - self._begun_mono > NAME_WITHIN_S:
            self._write_begin()

    def _begin_session(self, stamp_ns: int) -> None:
        patient, who = self._pending or (None, None)
        self._pending = None
        self._begin = begin_record(
            new_session_id(self.robot, stamp_ns), patient, who, self.robot, stamp_ns, self.params(), self.config
        )
        self._begun_mono = time.monotonic()
        self._named = False
        if patient is not None:
            self._write_begin()

    def _write_begin(self) -> None:
        b = self._begin
        if b is None or self._named:
            return
        self._named = True
        if self.mcap is not None:
            self.mcap.log(topic("session"), dumps(b), b["stamp_ns"])
            self.mcap.add_metadata(
                f"session {b['id']}",
                {k: str(b[k]) for k in ("id", "patient", "operator", "robot", "stamp_ns", "config")}
                | {"params": json.dumps(b["params"], sort_keys=True)},
            )
        log.info("session %s: patient %s, started by %s", b["id"], b["patient"] or "(none given)", b["operator"])

    def _stride(self, stride: dict[str, Any], stamp_ns: int) -> None:
        b = self._begin
        record = {"session": b["id"] if b else None, "stamp": foxglove_time(stamp_ns), **stride}
        payload = dumps(record)
        if self.mcap is not None:
            self.mcap.log(topic("strides"), payload, stamp_ns)
        if self.publish is not None:
            self.publish("strides", payload)

    def _end_session(self, stamp_ns: int) -> None:
        self._write_begin()
        b = self._begin
        assert b is not None
        summary = summary_of(self._meter, b, stamp_ns, str(self.mcap.path) if self.mcap and self.mcap.path else None)
        summary["complete"] = True
        if self.mcap is not None:
            self.mcap.log(topic("session"), dumps(end_record(summary)), stamp_ns)
        self.last = summary
        log.info(
            "session %s ended: %.0f s walked, %d steps, participation %s J",
            b["id"],
            summary["walk_time_s"],
            summary["steps"],
            " / ".join(f"{w:+.2f}" for w in summary["participation_j"]),
        )
        if self.folder is not None:
            self._work.put(("index", summary))
        self._meter = SessionMeter(self.layout.joints, self.period_s)
        self._begin = None

    def close(self) -> None:
        """The daemon ends: a session under way ends here; the index gets what is queued."""
        self._closing = True  # the last page is drawn after this process is gone, not waited for
        if self._meter.started and not self._meter.ended:
            self._end_session(time.time_ns())
        if self._thread is not None:
            self._work.put(None)
            self._thread.join(10.0)

    # -- the status ------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        m, b = self._meter, self._begin
        last = m.strides[-LAST_STRIDES:] if m.started else []
        return {
            "id": b["id"] if b else None,
            "patient": b["patient"] if b else (self._pending[0] if self._pending else None),
            "walking": m.started and not m.ended,
            "steps": len(m.strides),
            "walk_time_s": m.walk_time_s,
            "participation_j": list(m.work_j),
            "current": m.current(),
            "strides": [{"leg": s.leg, "index": s.index, "work_j": s.work_j} for s in last],
            "last_session": None
            if self.last is None
            else {k: self.last[k] for k in ("id", "patient", "walk_time_s", "steps", "participation_j")},
        }

    # -- the worker thread: the index and the pages; recovery in a child process -----------------------
    def recover(self, folder: Path, current: Path | None) -> None:
        """Index the sessions of records in `folder` that never ended: a child process reads them
        (a long record is minutes of decoding, which must not share this process's CPU time)."""
        if self.folder is None:
            return
        others = [p for p in folder.glob("exoctld*.mcap") if current is None or p.resolve() != current.resolve()]
        if not others:
            return  # nothing to read: no child (a Python start is dear on a small, busy CPU)
        cmd = [sys.executable, "-m", "exoctl.app.recover", str(folder), "--index", str(self.folder / INDEX_FILE)]
        cmd += ["--pages", str(self.folder / "sessions"), "--period", repr(self.period_s), "--robot", self.robot]
        cmd += ["--exclude", str(current)] if current is not None else []
        self._work.put(("spawn", cmd))

    def _run(self) -> None:
        assert self.folder is not None
        try:
            index = SqliteIndex(self.folder / INDEX_FILE)
        except SessionIndexError as exc:
            log.error("session index: %s; sessions are in the record only", exc)
            index = None
        while True:
            job = self._work.get()
            if job is None:
                break
            kind, arg = job
            try:
                if kind == "spawn":
                    self._spawn(arg)
                elif index is not None:
                    page = store_summary(index, self.folder / "sessions", arg)
                    log.info("session %s indexed in %s", arg["id"], index.path)
                    if self._work.qsize() < MAX_PAGES_BEHIND:  # sessions in a burst: their rows first
                        draw = [sys.executable, "-m", "exoctl.app.summary", str(page), "--out", str(page.parent)]
                        self._spawn(draw, wait_s=0.0 if self._closing else PAGE_WAIT_S)
            except Exception as exc:  # an index that fails must not end the interface
                log.error("session index: %s: %s", type(exc).__name__, exc)
        if index is not None:
            index.close()

    def _spawn(self, cmd: list[str], wait_s: float = 0.0) -> None:
        """A child at nice 10 (its own CPU time, never the pump's), reaped on this thread; with
        wait_s, waited for (pages are drawn one at a time, however many sessions end)."""
        self._children = [c for c in self._children if c.poll() is None]
        quiet = subprocess.DEVNULL
        child = subprocess.Popen([*cmd, "--nice", "10"], stdin=quiet, stdout=quiet, stderr=None, close_fds=True)
        if wait_s <= 0:
            self._children.append(child)
            return
        try:
            child.wait(wait_s)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
            log.error("session page: %s took over %.0f s and was stopped", cmd[-3], wait_s)
