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
        if len(outs) == 1:
            self._pack_one_leg(off, t_s, outs[0], phases_us)
        else:
            self._pack_legs(off, t_s, outs, phases_us)
        rows.commit(off)

    def _pack_one_leg(self, off: int, t_s: float, out: Output, phases_us: tuple[float, ...]) -> None:
        """The one-leg row straight from the leg's tuples (no joining: the usual robot's cost)."""
        res = out.result
        assert res is not None
        fb0, fb1 = self.ports[0].ordered[0].feedback, self.ports[0].ordered[1].feedback
        loop = self.loop
        phase = self.robot.machine.stop_phase
        self.pack_row(
            self.rows.buf,
            off,
            seq=self.counters.cycles,
            t_s=t_s,
            stamp_ns=time.time_ns(),
            mode=out.mode.code,
            stop_phase=STOP_PHASES.index(phase) if phase else 0,
            q_d_rad=res.q_d,
            dq_d_radps=res.q_d[2:4],
            q_r_rad=res.q_r,
            dq_r_radps=res.q_r[2:4],
            q_rad=out.q,
            dq_radps=out.dq,
            tau_cmd_nm=res.tau_nm,
            tau_sent_nm=self.robot.cores[0].sent_nm,
            kd_sent_nms=out.kd_nms,
            tau_acted_nm=out.acted_nm,
            tau_ext_hat_nm=res.tau_ext_nm,
            estimate_valid=out.estimate_valid,
            k_hat_nm=res.k_hat_nm,
            s2=res.s2,
            feedback_age_ms=out.ages_ms,
            silence_ms=out.silence_ms,
            stale=out.stale,
            t_ctrl_s=out.t_ctrl_s,
            acting=out.acting,
            motor_mode=out.motor_mode,
            temperature_c=(
                fb0.temperature_c if fb0.temperature_c is not None else -1,
                fb1.temperature_c if fb1.temperature_c is not None else -1,
            ),
            driver_error=(fb0.error & 0xFF, fb1.error & 0xFF),
            lateness_us=loop.last_lateness_us,
            work_us=loop.last_work_us,
            phase_us=phases_us,
        )

    def _pack_legs(self, off: int, t_s: float, outs: Sequence[Output], phases_us: tuple[float, ...]) -> None:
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
            q_d_rad=q_d,
            dq_d_radps=dq_d,
            q_r_rad=q_r,
            dq_r_radps=dq_r,
            q_rad=q,
            dq_radps=dq,
            tau_cmd_nm=tau_cmd,
            tau_sent_nm=sent,
            kd_sent_nms=kd,
            tau_acted_nm=acted,
            tau_ext_hat_nm=tau_hat,
            estimate_valid=valid,
            k_hat_nm=k_hat,
            s2=s2,
            feedback_age_ms=ages,
            silence_ms=silence,
            stale=stale,
            t_ctrl_s=outs[0].t_ctrl_s,
            acting=acting,
            motor_mode=motor_mode,
            temperature_c=temperature,
            driver_error=errors,
            lateness_us=loop.last_lateness_us,
            work_us=loop.last_work_us,
            phase_us=phases_us,
        )
