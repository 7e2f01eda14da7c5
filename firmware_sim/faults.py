"""Fault injection: dropped and delayed replies, silence, driver error codes, death.

Times are session times (seconds since the host first entered motor mode). Signals
add to the configured faults: SIGUSR1 silences every driver for `signal_silence_s`,
SIGUSR2 toggles `signal_error_code` on every driver.
"""
from __future__ import annotations

import random

from .config import FaultConfig


class Faults:
    def __init__(self, cfg: FaultConfig) -> None:
        self.cfg = cfg
        self._rng = random.Random(cfg.seed)
        self._signal_silent_until_s: float | None = None
        self._signal_silence_pending = False
        self.signal_error = False
        self.counts = {"replies_dropped": 0, "replies_delayed": 0, "frames_ignored_silent": 0}

    # -- from signal handlers (only set flags: the loop applies them) ---------------------
    def request_silence(self) -> None:
        self._signal_silence_pending = True

    def toggle_error(self) -> None:
        self.signal_error = not self.signal_error

    # -- queried by the loop ------------------------------------------------------------------
    def silent(self, session_s: float | None, now_s: float) -> bool:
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
