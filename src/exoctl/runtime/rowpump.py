"""The cycle rows from the loop's ring into the record (every one) and onto Zenoh (decimated,
while still live): the interface process's main job, in slices that leave room for its others."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

from exoctl.config.settings import TelemetryConfig
from exoctl.core.feeds import topic
from exoctl.record.mcaplog import McapLogger
from exoctl.record.records import ONE_LEG, RowLayout
from exoctl.runtime.ipc import H, RowRing
from exoctl.runtime.loop import Counters, Histogram

CYCLE_TOPIC, JOINTS_TOPIC, TF_TOPIC = topic("telemetry"), topic("joint_states"), topic("tf")
# Rows go to the MCAP writer in batches at most this old (a wake-up per record is dear); a kill loses as much.
HANDOVER_S = 0.05
HANDOVER_RECORDS = 512  # or this many (two per row)
# How long one pass records before the interface reads the loop's messages (answers, state, events).
PUMP_SLICE_NS = 20_000_000


class Publisher(Protocol):
    published: int
    publish_errors: int

    def publish(self, key: str, payload: bytes, seq: int = 0) -> None: ...


class RowPump:
    """Reads the cycle rows, records and publishes them, and keeps the latest one and the
    latest valid torque estimate for the status."""

    def __init__(
        self,
        telemetry: TelemetryConfig,
        rows: RowRing,
        header: Any,
        counters: Counters,
        phase_hists: list[Histogram],
        mcap: McapLogger | None,
        zenoh: Publisher | None,
        layout: RowLayout = ONE_LEG,
        transforms: Callable[[list[float], int], dict[str, Any]] | None = None,
        tf_every: int = 10,
        on_row: Callable[[tuple[Any, ...]], None] | None = None,
    ) -> None:
        """header: the region's header (its heartbeat); phase_hists: the cycle phases'
        histograms, in the row's order (filled here, from the rows); layout: the robot's row;
        transforms(q_rad, stamp_ns): the links' frames (foxglove.FrameTransforms) recorded on
        /tf every tf_every-th cycle."""
        self.transforms = transforms
        self.on_row = on_row  # every row, unpacked (the session meter)
        self.tf_every = max(1, tf_every)
        # joint states on Zenoh at about the /tf rate, on telemetry samples (a view needs no more)
        self.joints_every = telemetry.decimation * max(1, round(self.tf_every / telemetry.decimation))
        self.layout = layout
        self.rows = rows
        self.header = header
        self.counters = counters
        self.phase_hists = phase_hists
        self.mcap = mcap
        self.zenoh = zenoh
        self.decimation = telemetry.decimation
        self.live_ns = int(telemetry.live_within_ms * 1e6)
        self.latest: tuple[Any, ...] | None = None  # the latest cycle, as unpacked
        self.published_seq: int | None = None  # the latest cycle put on Zenoh (the status vouches up to it)
        self.last_estimate: tuple[float, list[float]] = (-1e9, [0.0] * len(layout.joints))  # (monotonic s, τ̂ N·m)
        self._records: list[tuple[str, int, Any]] = []  # for the writer's next batch (bytes, or a dict it encodes)
        self._handed_at = 0.0
        self._latest_dict: tuple[tuple[Any, ...] | None, dict[str, Any] | None] = (None, None)

    @property
    def idle(self) -> bool:
        return self.rows.backlog <= 0 and not self._records

    def pump(self, n: int) -> int:
        """Record (and publish) up to n rows, for at most PUMP_SLICE_NS; the rows done."""
        if self.idle:
            return 0  # nothing to do, and no clock read for it
        mcap, z = self.mcap, self.zenoh
        if mcap is not None and mcap.error is None:  # rows the writer has no room for wait in the ring
            n = min(n, (mcap.room - len(self._records)) // 2)
        decim = self.decimation
        # A cycle this old is history: recorded in full, but a live feed that shows it now
        # would show the past (an interface starved of CPU catches up faster without it).
        stale_before_ns = time.time_ns() - self.live_ns if self.live_ns and z is not None else -1
        lay = self.layout
        unpack, cycle_json, joint_states_json = lay.struct.unpack, lay.cycle_json, lay.joint_states_json
        seq_i, stamp_i, valid_i, tau_i = (lay.index[k] for k in ("seq", "stamp_ns", "estimate_valid", "tau_ext_hat_nm"))
        q_i = lay.index["q_rad"]
        transforms, tf_every, joints_every, on_row = self.transforms, self.tf_every, self.joints_every, self.on_row
        n_joints = len(lay.joints)
        phase_hists = tuple(enumerate(self.phase_hists, lay.index["phase_us"]))
        shed = done = 0
        v: tuple[Any, ...] | None = None
        header, beat = self.header, H["interface_heartbeat_ns"]
        add = self._records.append
        now_ns = time.monotonic_ns()
        until_ns = now_ns + PUMP_SLICE_NS
        while done < n:
            # a clock read per 64 rows, not per row: where there is no vDSO each is a syscall
            rows = self.rows.read(min(64, n - done))
            if not rows:
                break
            estimate = None
            for raw in rows:
                v = unpack(raw)
                for i, hist in phase_hists:
                    hist.add(v[i])
                payload = cycle_json(v)
                stamp = v[stamp_i]
                seq = v[seq_i]
                joints = None
                if mcap is not None:
                    joints = joint_states_json(v)
                    add((CYCLE_TOPIC, stamp, payload))
                    add((JOINTS_TOPIC, stamp, joints))
                    if transforms is not None and seq % tf_every == 0:  # encoded by the writer's thread
                        add((TF_TOPIC, stamp, transforms(list(v[q_i : q_i + n_joints]), stamp)))
                if z is not None and seq % decim == 0:
                    if stamp >= stale_before_ns:
                        z.publish("telemetry", payload, seq)
                        self.published_seq = seq
                        if seq % joints_every == 0:
                            z.publish("joint_states", joints or joint_states_json(v), seq)
                    else:
                        shed += 1
                if v[valid_i]:
                    estimate = list(v[tau_i : tau_i + n_joints])
                if on_row is not None:
                    on_row(v)
            done += len(rows)
            now_ns = time.monotonic_ns()
            header[beat] = now_ns  # alive while it catches up
            if estimate is not None:
                self.last_estimate = (now_ns * 1e-9, estimate)
            if now_ns >= until_ns:
                break
        if v is not None:
            self.latest = v
        self.hand_over(now_ns * 1e-9)
        if done:
            self._count(done, shed)
        return done

    def _count(self, done: int, shed: int) -> None:
        c = self.counters
        c.iface_rows += done
        if shed:
            c.iface_shed += shed
        if self.mcap is not None:
            c.iface_mcap_written, c.iface_mcap_dropped = self.mcap.written, self.mcap.dropped
        if self.zenoh is not None:
            c.iface_published, c.iface_publish_errors = self.zenoh.published, self.zenoh.publish_errors

    def hand_over(self, now_s: float, force: bool = False) -> None:
        """The encoded rows to the writer, in one batch, when it is big or old enough."""
        recs = self._records
        if recs and (force or len(recs) >= HANDOVER_RECORDS or now_s - self._handed_at >= HANDOVER_S):
            if self.mcap is not None:
                self.mcap.log_many(recs)
            self._records = []
            self._handed_at = now_s

    @property
    def latest_dict(self) -> dict[str, Any] | None:
        """The latest cycle as its payload's dict (decoded when asked: status, not every row)."""
        v = self.latest
        seen, d = self._latest_dict
        if v is not seen:
            d = None if v is None else self.layout.to_dict(v)
            self._latest_dict = (v, d)
        return d
