"""Fault injection: dropped and delayed replies, silence, driver error codes,
driver restarts, death.

Times are session times (seconds since the host first entered motor mode). Signals
add to the configured faults: SIGUSR1 silences every driver for `signal_silence_s`,
SIGUSR2 toggles `signal_error_code` on every driver, SIGRTMIN restarts driver
`signal_restart_motor` (silent for `signal_restart_gap_ms` while it boots).
"""

from __future__ import annotations

import random

from .config import FaultConfig


class Faults:
    """The faults the config injects (dropped, delayed, silent replies; error codes; restarts)."""

    def __init__(self, cfg: FaultConfig) -> None:
        self.cfg = cfg
        self._rng = random.Random(cfg.seed)
        self._signal_silent_until_s: float | None = None
        self._signal_silence_pending = False
        self.signal_error = False
        self.counts = {
            "replies_dropped": 0,
            "replies_delayed": 0,
            "frames_ignored_silent": 0,
            "restarts": 0,
            "bus_offs": 0,
        }
        self._signal_bus_off_pending = False
        self._signal_bus_off_until_s: float | None = None
        self.bus_is_off = False  # no frame either way meanwhile
        self._restarts = sorted(cfg.restarts, key=lambda r: r.at_s)
        self._signal_restart_pending = False
        self._booting_until: dict[int, float] = {}  # motor id → until this emulator time it is silent

    # -- from signal handlers (only set flags: the loop applies them) ---------------------
    def request_silence(self) -> None:
        self._signal_silence_pending = True

    def toggle_error(self) -> None:
        self.signal_error = not self.signal_error

    def request_restart(self) -> None:
        self._signal_restart_pending = True

    def request_bus_off(self) -> None:
        self._signal_bus_off_pending = True

    def bus_off_edge(self, session_s: float | None, now_s: float) -> str | None:
        """ "off" as a bus-off begins (signalled or configured), "on" as it ends, else None."""
        if self._signal_bus_off_pending:
            self._signal_bus_off_pending = False
            self._signal_bus_off_until_s = now_s + self.cfg.signal_bus_off_ms * 1e-3
        off = self._signal_bus_off_until_s is not None and now_s < self._signal_bus_off_until_s
        if not off:
            self._signal_bus_off_until_s = None
        if session_s is not None:
            off = off or any(start <= session_s < end for start, end in self.cfg.bus_off)
        if off == self.bus_is_off:
            return None
        self.bus_is_off = off
        if off:
            self.counts["bus_offs"] += 1
        return "off" if off else "on"

    def restarts_due(self, session_s: float | None, now_s: float) -> list[int]:
        """Motor ids that restart now (configured or signalled); starts their boot gap."""
        due: list[tuple[int, float]] = []
        if self._signal_restart_pending:
            self._signal_restart_pending = False
            due.append((self.cfg.signal_restart_motor, self.cfg.signal_restart_gap_ms))
        while session_s is not None and self._restarts and self._restarts[0].at_s <= session_s:
            r = self._restarts.pop(0)
            due.append((r.motor, r.gap_ms))
        for motor, gap_ms in due:
            self.counts["restarts"] += 1
            if gap_ms > 0.0:
                self._booting_until[motor] = now_s + gap_ms * 1e-3
        return [m for m, _ in due]

    def booting(self, motor_id: int, now_s: float) -> bool:
        """Still silent after a restart."""
        until = self._booting_until.get(motor_id)
        if until is None:
            return False
        if now_s < until:
            return True
        del self._booting_until[motor_id]
        return False

    # -- queried by the loop ------------------------------------------------------------------
    def silent(self, session_s: float | None, now_s: float) -> bool:
        if self.bus_is_off:
            return True
        if self._signal_silence_pending:
            self._signal_silence_pending = False
            self._signal_silent_until_s = now_s + self.cfg.signal_silence_s
        if self._signal_silent_until_s is not None:
            if now_s < self._signal_silent_until_s:
                return True
            self._signal_silent_until_s = None
        if session_s is None:
            return False
        return any(start <= session_s < end for start, end in self.cfg.silent)

    def error_code(self, motor_id: int, session_s: float | None) -> int:
        if self.signal_error:
            return self.cfg.signal_error_code
        if session_s is not None:
            for e in self.cfg.errors:
                if e.motor == motor_id and e.at_s <= session_s < e.until_s:
                    return e.code
        return 0

    def drop_reply(self) -> bool:
        if self.cfg.drop_fraction > 0.0 and self._rng.random() < self.cfg.drop_fraction:
            self.counts["replies_dropped"] += 1
            return True
        return False

    def reply_delay_s(self) -> float:
        if self.cfg.delay_ms > 0.0:
            self.counts["replies_delayed"] += 1
        return self.cfg.delay_ms * 1e-3

    def should_die(self, session_s: float | None) -> bool:
        return session_s is not None and session_s >= self.cfg.die_at_s
