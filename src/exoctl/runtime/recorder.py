"""The cycle's record: one row per cycle packed into the shared ring, never waiting (a full
ring drops the row and counts it); with no interface running, the loop fills the phases'
histograms itself. Every leg's values, in the robot's joint order."""

from __future__ import annotations

import time
from collections.abc import Sequence
from functools import reduce
from typing import Any

from exoctl.engine.cycle import Output
from exoctl.engine.robot import Robot
from exoctl.record.records import STOP_PHASES, row_layout
from exoctl.runtime.ipc import RowRing
from exoctl.runtime.loop import Counters, FixedRateLoop, Histogram
from exoctl.wire.motors import MotorClient


class CycleRecorder:
    """Packs each cycle's row (what was read, estimated, commanded and sent, and what it cost)."""

    def __init__(
        self,
        rows: RowRing,
        robot: Robot,
        ports: Sequence[MotorClient],
        loop: FixedRateLoop,
        counters: Counters,
        phase_hists: list[Histogram],
    ) -> None:
        self.rows = rows
        self.robot = robot
        self.ports = list(ports)
        self.loop = loop
        self.counters = counters
        self.phase_hists = phase_hists
        self.pack_row = row_layout(robot.joint_names).pack_row

    def record(self, t_s: float, outs: Sequence[Output], handoff_ns: int, fill_histograms: bool) -> None:
        """fill_histograms: no interface runs to build the phases' histograms from the rows."""
        rows = self.rows
        off = rows.reserve()
        if off < 0:
            return  # counted by the ring: the interface is behind or gone
        ports = self.ports
        phases_us = (
            sum(p.recv_ns for p in ports) * 1e-3,
            sum(p.decode_ns for p in ports) * 1e-3,
            sum(o.models_ns for o in outs) * 1e-3,
            sum(o.safety_ns for o in outs) * 1e-3,
            sum(p.encode_ns for p in ports) * 1e-3,
            sum(p.send_ns for p in ports) * 1e-3,
            handoff_ns * 1e-3,
        )
        if fill_histograms:
            for hist, value in zip(self.phase_hists, phases_us):
                hist.add(value)
        robot, ports = self.robot, self.ports
        if len(outs) == 1:
            values = self._leg(outs[0], robot.cores[0], ports[0])
        else:  # every leg's values, then joined in the robot's joint order
            values = reduce(self._join, [self._leg(o, c, p) for o, c, p in zip(outs, robot.cores, ports)])
        self._pack(off, t_s, values, phases_us)
        rows.commit(off)

    @staticmethod
    def _leg(out: Output, core: Any, port: MotorClient) -> tuple[Any, ...]:
        """One leg's row values: a tuple per per-joint field (its two joints), and the two flags."""
        r = out.result
        assert r is not None
        fb0, fb1 = port.ordered[0].feedback, port.ordered[1].feedback
        return (
            r.q_d[:2],
            r.q_d[2:4],
            r.q_r[:2],
            r.q_r[2:4],
            out.q,
            out.dq,
            r.tau_nm,
            core.sent_nm,
            out.kd_nms,
            out.acted_nm,
            r.tau_ext_nm,
            out.estimate_valid,
            r.k_hat_nm,
            r.s2,
            out.ages_ms,
            out.silence_ms,
            out.stale,
            out.acting,
            out.motor_mode,
            (
                fb0.temperature_c if fb0.temperature_c is not None else -1,
                fb1.temperature_c if fb1.temperature_c is not None else -1,
            ),
            (fb0.error & 0xFF, fb1.error & 0xFF),
            (r.gait_cycles, r.gait_cycles),
        )

    @staticmethod
    def _join(a: tuple[Any, ...], b: tuple[Any, ...]) -> tuple[Any, ...]:
        """Two legs' values in joint order (a's joints, then b's): the estimate valid if both
        legs' are, the feedback stale if either's is. Spelt out: ~1 µs, a loop ~10."""
        return (
            a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3], a[4] + b[4], a[5] + b[5],
            a[6] + b[6], a[7] + b[7], a[8] + b[8], a[9] + b[9], a[10] + b[10],
            a[11] and b[11],
            a[12] + b[12], a[13] + b[13], a[14] + b[14], a[15] + b[15],
            a[16] or b[16],
            a[17] + b[17], a[18] + b[18], a[19] + b[19], a[20] + b[20], a[21] + b[21],
        )  # fmt: skip

    def _pack(self, off: int, t_s: float, v: tuple[Any, ...], phases_us: tuple[float, ...]) -> None:
        m = self.robot.machine
        phase = m.stop_phase
        loop = self.loop
        self.pack_row(
            self.rows.buf,
            off,
            seq=self.counters.cycles,
            t_s=t_s,
            stamp_ns=time.time_ns(),
            mode=m.mode.code,
            stop_phase=STOP_PHASES.index(phase) if phase else 0,
            q_d_rad=v[0],
            dq_d_radps=v[1],
            q_r_rad=v[2],
            dq_r_radps=v[3],
            q_rad=v[4],
            dq_radps=v[5],
            tau_cmd_nm=v[6],
            tau_sent_nm=v[7],
            kd_sent_nms=v[8],
            tau_acted_nm=v[9],
            tau_ext_hat_nm=v[10],
            estimate_valid=v[11],
            k_hat_nm=v[12],
            s2=v[13],
            feedback_age_ms=v[14],
            silence_ms=v[15],
            stale=v[16],
            t_ctrl_s=self.robot.cores[0].out.t_ctrl_s,
            gait_cycles=v[21],
            acting=v[17],
            motor_mode=v[18],
            temperature_c=v[19],
            driver_error=v[20],
            lateness_us=loop.last_lateness_us,
            work_us=loop.last_work_us,
            phase_us=phases_us,
        )
