"""`exo-motorsim`: emulated motor drivers on the CAN bus, moving an emulated leg.

    exo-motorsim --config config/motorsim.toml [--truth FILE.mcap] [--duration S] [--stats FILE.json]

It behaves on the bus like the real drivers (MIT mode, one reply per frame, the
drivers' watchdog), so that exoctld cannot tell it from hardware, and it integrates
the leg's dynamics under the drivers' and the patient's torques in real time.
SIGTERM / SIGINT: a clean stop (files closed, exit 0). SIGUSR1: go silent for a
while; SIGUSR2: toggle a driver error code; SIGRTMIN: a driver restarts; SIGRTMIN+1: the
bus goes off for a while (SocketCAN: as the kernel reports it) (see [faults]).
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import logging
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from exoctl.core.patient import make_patient
from exoctl.core.spec import ConfigError
from exoctl.runtime.loop import lock_memory, set_affinity, set_fifo
from exoctl.wire.bus import BusError, CanLink, open_bus, resolve
from exoctl.wire.bus_errors import CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE, CAN_ERR_RESTARTED
from exoctl.wire.protocol import HOST_ID

from .config import MotorsimConfig, default_motorsim_config, load_motorsim_config
from .driver import EmulatedDriver
from .faults import Faults
from .host_pauses import IDLE_S, HostPauses
from .plant import Friction, Plant
from .truth import TruthOutput

log = logging.getLogger("exo-motorsim")


class Emulator(HostPauses):
    """exo-motorsim: the drivers, the leg's plant and the patient, answering the bus in real time."""

    def __init__(self, cfg: MotorsimConfig, link: CanLink, truth_path: str | None = None) -> None:
        self.cfg = cfg
        self.link = link
        p = cfg.plant
        self.plant = Plant(
            p.link_params(),
            Friction(p.viscous_nms_per_rad, p.coulomb_nm, p.stiction_nm, p.stick_velocity_radps),
            p.plant_dt_s,
            p.q0_rad,
            p.dq0_radps,
            p.end_stops(),
        )
        self.drivers = {
            m.id: EmulatedDriver(m, cfg.motor_limits[m.joint], cfg.driver, cfg.faults.error_disables)
            for m in cfg.motors
        }
        self.hip = next(d for d in self.drivers.values() if d.joint == "hip")
        self.knee = next(d for d in self.drivers.values() if d.joint == "knee")
        self.patient = make_patient(cfg.patient.scenario, cfg.patient.seed, cfg.patient.options, self.plant.model)
        self.faults = Faults(cfg.faults)
        self.session_t0_s: float | None = None
        self.pending: collections.deque[tuple[float, bytes]] = collections.deque()
        self.counts = {
            "frames": 0,
            "ignored_unknown_id": 0,
            "ignored_bad_dlc": 0,
            "ignored_other": 0,
            "foreign_replies": 0,
            "replies_sent": 0,
            "max_loop_gap_ms": 0.0,
            "loop_gaps_over_5ms": 0,
            "pauses_skipped": 0,
            "paused_s_skipped": 0.0,
            "pauses_frozen_with_frames": 0,
            "backlog_frames_frozen": 0,
            "backlog_s_frozen": 0.0,
            "late_replies_dropped": 0,
            "host_gaps_held": 0,
            "host_gap_s_held": 0.0,
            "max_wake_late_ms": 0.0,
            "max_step_ms": 0.0,
        }
        self.stop_requested = False
        self.init_host_pauses()
        self.wall_t0_ns = time.time_ns()
        self._wall_minus_mono_s = 0.0
        self._offset_until_mono = -1.0
        self._truth_period = 1.0 / cfg.truth.rate_hz
        self._next_truth_s = 0.0
        self.truth: TruthOutput | None = None
        zenoh_config = None
        if cfg.truth.zenoh:
            zpath = Path(cfg.truth.zenoh_config)
            zenoh_config = str(zpath if zpath.is_absolute() else Path(cfg.path).parent / zpath)
        if truth_path or zenoh_config:
            self.truth = TruthOutput(
                truth_path,
                zenoh_config,
                cfg.truth.robot,
                {"config": cfg.path, "patient": cfg.patient.scenario, "link": self.plant.model.params.source},
            )

    # -- clock --------------------------------------------------------------------------------
    def now_s(self) -> float:
        return time.monotonic() - self.t0

    def arrival_s(self, msg, mono: float | None = None) -> float:
        """A frame's kernel receive time (python-can stamps it, CLOCK_REALTIME) on our
        clock (mono: time.monotonic() just read, if the caller has it)."""
        if mono is None:
            mono = time.monotonic()
        stamp = getattr(msg, "timestamp", 0.0) or 0.0
        if stamp <= 0.0:
            return mono - self.t0
        if mono >= self._offset_until_mono:
            # Read afresh every 0.2 s, not per frame: the wall clock may be stepped any
            # time, but a clock read is a syscall where there is no vDSO (16 µs in vcan-vm).
            self._wall_minus_mono_s = time.time() - time.monotonic()
            self._offset_until_mono = mono + 0.2
        return min(stamp - self._wall_minus_mono_s, mono) - self.t0

    def session_s(self, t_s: float) -> float | None:
        return None if self.session_t0_s is None else t_s - self.session_t0_s

    def _motor_torque(self, q1: float, q2: float, dq1: float, dq2: float) -> tuple[float, float]:
        return self.hip.joint_torque_nm(q1, dq1), self.knee.joint_torque_nm(q2, dq2)

    def _on_step(self, plant: Plant) -> None:
        if plant.t_s + 1e-9 < self._next_truth_s or self.session_t0_s is None or self.truth is None:
            return
        self._next_truth_s += self._truth_period
        if self._next_truth_s < plant.t_s:
            self._next_truth_s = plant.t_s + self._truth_period
        if self.truth is None:
            return
        # plant time → wall clock (skipped host pauses moved t0: they count as wall time)
        t_ns = self.wall_t0_ns + int((plant.t_s + self.taken_out_s) * 1e9)
        self.truth.put(t_ns, plant.t_s - self.session_t0_s, plant.x, plant.tau_ext_nm, plant.tau_motor_nm, plant.stuck)

    def advance(self, t_s: float) -> None:
        """Integrate the leg to t_s, stopping at each driver's watchdog deadline."""
        while True:
            deadlines = [
                d.last_command_s + d.cfg.timeout_ms * 1e-3
                for d in self.drivers.values()
                if d.enabled and not d.timed_out and d.last_command_s is not None
            ]
            stop = min([t_s] + [x + 1e-9 for x in deadlines if x + 1e-9 > self.plant.t_s])
            t_prev = self.plant.t_s
            if self.session_t0_s is None and self.cfg.plant.support_until_motor_mode:
                self.plant.t_s = stop  # on its support: time passes, the leg stays
            else:
                self.plant.advance(stop, self._motor_torque, self.patient, self.session_t0_s, self._on_step)
            session = self.session_s(stop)
            for motor_id in self.faults.restarts_due(session, stop):
                driver = self.drivers.get(motor_id)
                if driver is not None:
                    driver.restart()
                    log.warning("fault injection: driver %d restarted (power-on state)", motor_id)
            q1, q2, dq1, dq2 = self.plant.x
            for d, q, dq in ((self.hip, q1, dq1), (self.knee, q2, dq2)):
                d.forced_error = self.faults.error_code(d.id, session)
                d.tick(stop, stop - t_prev, q, dq)
            if stop >= t_s:
                return

    # -- frames -------------------------------------------------------------------------------
    def handle(self, msg, t_s: float, mono: float | None = None, backlog: bool = False) -> None:
        """mono: time.monotonic() as the caller last read it (read here if not given);
        backlog: a frame left over from a frozen pause (acted on, its reply not sent)."""
        if mono is None:
            mono = time.monotonic()
        self.counts["frames"] += 1
        if msg.is_extended_id or getattr(msg, "is_fd", False):
            self.counts["ignored_other"] += 1
            return
        if msg.arbitration_id == HOST_ID:
            self.counts["foreign_replies"] += 1
            return
        driver = self.drivers.get(msg.arbitration_id)
        if driver is None:
            self.counts["ignored_unknown_id"] += 1
            return
        self.saw_host_frame(t_s, mono)
        data = bytes(msg.data)
        if len(data) != 8:
            self.counts["ignored_bad_dlc"] += 1
            return
        if self.faults.silent(self.session_s(t_s), t_s) or self.faults.booting(driver.id, t_s):
            self.faults.counts["frames_ignored_silent"] += 1
            return
        q1, q2, dq1, dq2 = self.plant.x
        q, dq = (q1, dq1) if driver is self.hip else (q2, dq2)
        was_enabled = driver.enabled
        reply = driver.handle(data, t_s, q, dq)
        if driver.enabled and not was_enabled and self.session_t0_s is None:
            self.session_t0_s = t_s
            self._next_truth_s = t_s
            log.info("session starts: motor mode entered on motor %d", driver.id)
        if reply is None:  # the driver zeroes: silent
            return
        if self.faults.drop_reply():
            return
        late = self.cfg.driver.drop_late_replies_ms
        if backlog or (late and (mono - self.t0 - t_s) * 1e3 > late):
            self.counts["late_replies_dropped"] += 1
            return
        self.pending.append((t_s + self.faults.reply_delay_s(), reply))

    def send_due(self, t_s: float) -> None:
        while self.pending and self.pending[0][0] <= t_s:
            _, frame = self.pending.popleft()
            if self.link.send(HOST_ID, frame):
                self.counts["replies_sent"] += 1

    def run(self, duration_s: float | None = None) -> int:
        # The clock is read twice a pass (after the wait, after the work), not at every use:
        # where there is no vDSO a read is a syscall, and the emulator is a pass per frame.
        mono = time.monotonic()
        last = mono - self.t0
        idle_s = self.cfg.realtime.idle_wake_ms * 1e-3
        asked_s = IDLE_S  # what the last pass waited for, at least IDLE_S: the rest of a gap is a pause
        while not self.stop_requested:
            t_s = mono - self.t0  # nothing ran since mono was read, at the end of the last pass
            gap_ms = (t_s - last) * 1e3
            last = t_s
            if gap_ms > self.counts["max_loop_gap_ms"]:
                self.counts["max_loop_gap_ms"] = round(gap_ms, 3)
            if gap_ms > 5.0:
                self.counts["loop_gaps_over_5ms"] += 1
            skip = self.cfg.driver.skip_own_pauses_ms
            if skip and gap_ms > skip + (asked_s - IDLE_S) * 1e3:
                held = self._skip_pause(gap_ms * 1e-3, skip * 1e-3, asked_s)
                mono = time.monotonic()
                t_s = last = mono - self.t0
                if held is not None:
                    self.advance(min(max(self.arrival_s(held, mono), self.plant.t_s), t_s))
                    mono = time.monotonic()
                    self.handle(held, self.plant.t_s, mono, backlog=self.in_backlog)
                    self.send_due(mono - self.t0)
                    continue
            if duration_s is not None and t_s >= duration_s:
                break
            backlog = False
            timeout = idle_s
            if self.pending:
                timeout = max(0.0, min(timeout, self.pending[0][0] - t_s))
            asked_s = max(timeout, IDLE_S)
            msg = self.link.recv(timeout)
            woke = time.monotonic()
            now = woke - self.t0
            waited_ms = (woke - mono - timeout) * 1e3  # beyond what it asked: not scheduled
            if waited_ms > self.counts["max_wake_late_ms"]:
                self.counts["max_wake_late_ms"] = round(waited_ms, 3)
            if msg is None:
                self.backlog_read_through()
                now = self._hold_through_host_gap(now, woke)
                self.advance(now)
            else:
                # Act at the frame's kernel arrival time: when this process was not
                # scheduled for a while (a busy host), the frames that queued up meanwhile
                # still move the leg when they really arrived, as a driver's would.
                t_arrival = self.arrival_s(msg, woke)
                t_frame = min(max(t_arrival, self.plant.t_s), now)
                # (a frame from before a frozen pause's end: host_pauses.py)
                backlog, now = self._freeze_backlog(t_arrival, now)
                self.advance(t_frame)
            mono = time.monotonic()
            step_ms = (mono - woke) * 1e3  # integrating the leg
            if step_ms > self.counts["max_step_ms"]:
                self.counts["max_step_ms"] = round(step_ms, 3)
            session = self.session_s(self.plant.t_s)
            if self.faults.should_die(session):
                log.warning("fault injection: dying now (no clean stop)")
                sys.stderr.flush()
                os._exit(3)
            if msg is not None:
                self.handle(msg, self.plant.t_s, mono, backlog=backlog)
            self._bus_faults(session, mono - self.t0)
            self.send_due(mono - self.t0)
        return 0

    def _bus_faults(self, session_s: float | None, t_s: float) -> None:
        """A bus-off begun or ended: the error frames the host's kernel would deliver (SocketCAN)."""
        edge = self.faults.bus_off_edge(session_s, t_s)
        if edge is None:
            return
        if edge == "off":
            self.pending.clear()  # nothing leaves a controller that is off the bus
            frame = (CAN_ERR_BUSOFF | CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0]))
        else:
            frame = (CAN_ERR_RESTARTED, bytes(8))
        if not self.link.send_error_frame(*frame):
            log.warning("fault injection: bus %s, but this bus carries no error frames (udp_multicast)", edge)
        else:
            log.warning("fault injection: bus %s (an error frame as the kernel delivers one)", edge)

    def stats(self) -> dict[str, Any]:
        return {
            "counts": self.counts,
            "faults": self.faults.counts,
            "bus": self.link.stats(),
            "drivers": {
                d.joint: {**d.counters, "enabled": d.enabled, "temperature_c": d.temperature_c}
                for d in self.drivers.values()
            },
            "plant": {
                "t_s": self.plant.t_s,
                "q_rad": list(self.plant.x[:2]),
                "dq_radps": list(self.plant.x[2:]),
                "end_stop_hits": self.plant.stop_hits,
            },
            "truth": self.truth.stats() if self.truth else None,
        }

    def close(self) -> None:
        if self.truth is not None:
            self.truth.close()


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="exo-motorsim", description="Emulated MIT-mode motor drivers and leg.")
    ap.add_argument(
        "--config",
        action="append",
        help="config file (default: $EXO_MOTORSIM_CONFIG, ./config/motorsim.toml or the shipped one); "
        "repeat to layer overrides on top",
    )
    ap.add_argument("--truth", help="write the ground truth to this MCAP file")
    ap.add_argument("--duration", type=float, help="stop after this many seconds")
    ap.add_argument("--stats", help="write counters as JSON here on exit")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=JSON",
        help="override one config value, e.g. plant.q0_rad=[0.4,0.2] (repeatable)",
    )
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="exo-motorsim: %(message)s", stream=sys.stderr
    )
    try:
        cfg = load_motorsim_config(args.config or [str(default_motorsim_config())], args.set)
        settings = resolve(cfg.bus)
        link = open_bus(settings, tag="motorsim")
    except (ConfigError, BusError) as exc:
        print(f"exo-motorsim: {exc}", file=sys.stderr)
        return 2
    # One Python thread here (the truth is recorded by a child process, see truth.py),
    # real-time; its children schedule normally.
    rt = cfg.realtime
    warnings = [
        w
        for w in (
            (set_fifo(rt.priority, reset_on_fork=True) if rt.sched_fifo else None),
            (lock_memory() if rt.mlockall else None),
        )
        if w
    ]
    policy = "SCHED_FIFO" if rt.sched_fifo and not any("SCHED_FIFO" in w for w in warnings) else "SCHED_OTHER"
    truth_path = args.truth or (cfg.truth.file or None)
    emulator = Emulator(cfg, link, truth_path)

    def on_stop(signum: int, frame: Any) -> None:
        emulator.stop_requested = True

    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGUSR1, lambda s, f: emulator.faults.request_silence())
    signal.signal(signal.SIGUSR2, lambda s, f: emulator.faults.toggle_error())
    signal.signal(signal.SIGRTMIN, lambda s, f: emulator.faults.request_restart())
    signal.signal(signal.SIGRTMIN + 1, lambda s, f: emulator.faults.request_bus_off())
    gc.collect()
    gc.freeze()
    gc.set_threshold(50_000, 50, 100)
    if rt.cpu_affinity:
        warnings += [w for w in (set_affinity(rt.cpu_affinity),) if w]
    for w in warnings:
        log.warning("%s", w)
    motors = ", ".join(f"{d.joint}={d.id} ({d.motor.model})" for d in emulator.drivers.values())
    log.info(
        "ready on %s (%s); motors %s; patient %s; plant %s; %s",
        settings.describe(),
        settings.reason,
        motors,
        cfg.patient.scenario,
        emulator.plant.model.params.source or cfg.plant.params,
        policy,
    )
    try:
        rc = emulator.run(args.duration)
    finally:
        emulator.close()
        link.close()
        if args.stats:
            Path(args.stats).write_text(json.dumps(emulator.stats(), indent=2) + "\n")
    log.info("stopped: %s", json.dumps(emulator.counts))
    return rc


if __name__ == "__main__":
    sys.exit(main())
