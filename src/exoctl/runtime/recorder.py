"""The cycle's record: one row per cycle packed into the shared ring, never waiting (a full
ring drops the row and counts it); with no interface running, the loop fills the phases'
histograms itself."""

from __future__ import annotations

import time

from exoctl.engine.cycle import ControlCore, Output
from exoctl.record.records import STOP_PHASES, pack_row
from exoctl.runtime.ipc import RowRing
from exoctl.runtime.loop import Counters, FixedRateLoop, Histogram
from exoctl.wire.motors import MotorClient


class CycleRecorder:
    """Packs each cycle's row (what was read, estimated, commanded and sent, and what it cost)."""

    def __init__(
        self,
        rows: RowRing,
        core: ControlCore,
        motors: MotorClient,
        loop: FixedRateLoop,
        counters: Counters,
        phase_hists: list[Histogram],
    ) -> None:
        self.rows = rows
        self.core = core
        self.motors = motors
        self.loop = loop
        self.counters = counters
        self.phase_hists = phase_hists

    def record(self, t_s: float, out: Output, handoff_ns: int, fill_histograms: bool) -> None:
        """fill_histograms: no interface runs to build the phases' histograms from the rows."""
        rows = self.rows
        off = rows.reserve()
        if off < 0:
            return  # counted by the ring: the interface is behind or gone
        res = out.result
        assert res is not None
        m = self.motors
        fb0, fb1 = m.ordered[0].feedback, m.ordered[1].feedback
        loop = self.loop
        phases_us = (
            m.recv_ns * 1e-3,
            m.decode_ns * 1e-3,
            out.models_ns * 1e-3,
            out.safety_ns * 1e-3,
            m.encode_ns * 1e-3,
            m.send_ns * 1e-3,
            handoff_ns * 1e-3,
        )
        if fill_histograms:
            for hist, value in zip(self.phase_hists, phases_us):
                hist.add(value)
        phase = self.core.machine.stop_phase
        pack_row(
            rows.buf,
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
            tau_sent_nm=self.core.sent_nm,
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
        rows.commit(off)
