"""The cycle's record: one row per cycle packed into the shared ring, never waiting (a full
ring drops the row and counts it); with no interface running, the loop fills the phases'
histograms itself. Every leg's values, in the robot's joint order."""

from __future__ import annotations

import time
from collections.abc import Sequence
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
        values = self._one_leg(outs[0]) if len(outs) == 1 else self._joined(outs)
        self._pack(off, t_s, values, phases_us)
        rows.commit(off)

    def _one_leg(self, out: Output) -> tuple[Any, ...]:
        """The row's per-joint values straight from the leg's tuples (the usual robot's cost)."""
        r = out.result
        assert r is not None
        fb0, fb1 = self.ports[0].ordered[0].feedback, self.ports[0].ordered[1].feedback
        return (
            r.q_d,
            r.q_d[2:4],
            r.q_r,
            r.q_r[2:4],
            out.q,
            out.dq,
            r.tau_nm,
            self.robot.cores[0].sent_nm,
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
        )

    def _joined(self, outs: Sequence[Output]) -> tuple[Any, ...]:
        """Every leg's values joined in the robot's joint order (one pass over the legs)."""
        empty: tuple[Any, ...] = ()
        q_d = dq_d = q_r = dq_r = q = dq = tau_cmd = sent = kd = acted = tau_hat = k_hat = s2 = empty
        ages = silence = acting = motor_mode = temperature = errors = empty
        valid, stale = True, False
        for out, core, port in zip(outs, self.robot.cores, self.ports):
            r = out.result
            assert r is not None
            q_d += r.q_d[:2]
            dq_d += r.q_d[2:4]
            q_r += r.q_r[:2]
            dq_r += r.q_r[2:4]
            q += out.q
            dq += out.dq
            tau_cmd += r.tau_nm
            sent += core.sent_nm
            kd += out.kd_nms
            acted += out.acted_nm
            tau_hat += r.tau_ext_nm
            k_hat += r.k_hat_nm
            s2 += r.s2
            ages += out.ages_ms
            silence += out.silence_ms
            acting += out.acting
            motor_mode += out.motor_mode
            valid = valid and out.estimate_valid
            stale = stale or out.stale
            for ch in port.ordered:
                f = ch.feedback
                temperature += (f.temperature_c if f.temperature_c is not None else -1,)
                errors += (f.error & 0xFF,)
        return (
            q_d, dq_d, q_r, dq_r, q, dq, tau_cmd, sent, kd, acted, tau_hat, valid, k_hat, s2,
            ages, silence, stale, acting, motor_mode, temperature, errors,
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
            acting=v[17],
            motor_mode=v[18],
            temperature_c=v[19],
            driver_error=v[20],
            lateness_us=loop.last_lateness_us,
            work_us=loop.last_work_us,
            phase_us=phases_us,
        )
