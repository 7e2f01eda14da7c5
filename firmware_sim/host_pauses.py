"""What no driver does, for a host that pauses: the emulator's workarounds, kept apart.

A real driver runs on its own microcontroller and a real leg on its own physics; the
emulator is a process on a host that may stop it, or the daemon, or both, for tens of
milliseconds (a shared CI machine, a laptop, one CPU in vcan-vm). Integrated through
such a pause the leg would fall under a torque no real hardware would have held that
long, and the daemon would fault on what is the host's doing, not the drivers'.

Each workaround here answers one behaviour of the host, is switched by its own
[driver] setting, and is the only code that takes time out of the plant's clock
(`self.t0`, the monotonic instant of the plant's zero); each is counted in stats:

- the whole host paused (this process and the daemon): the gap is taken out of the
  plant's clock ([driver] skip_own_pauses_ms; counted pauses_skipped, paused_s_skipped);
- only this process paused, long, with frames queued meanwhile: the pause is frozen,
  not replayed under commands the host sent blind (replay_own_pauses_max_ms;
  pauses_frozen_with_frames);
- the frames queued through a frozen pause, read after it: the time spent reading them
  is frozen too and their replies are not sent (backlog_frames_frozen, backlog_s_frozen);
- the daemon paused, this process not: the leg waits for it until timeout_ms of real
  time says it is gone (hold_through_host_gaps_ms; host_gaps_held, host_gap_s_held).

Everything else in the emulator is the hardware's behaviour.
"""

from __future__ import annotations

import time
from typing import Any

IDLE_S = 1e-3  # the shortest wait a pass asks for: beyond what it asked, it was not scheduled


class HostPauses:
    """The workarounds, as a part of the Emulator (which provides cfg, link, plant,
    drivers, counts, now_s and arrival_s)."""

    cfg: Any
    link: Any
    plant: Any
    drivers: dict[int, Any]
    counts: dict[str, Any]

    def now_s(self) -> float:
        raise NotImplementedError

    def arrival_s(self, msg: Any, mono: float | None = None) -> float:
        raise NotImplementedError

    def init_host_pauses(self) -> None:
        self.t0 = time.monotonic()  # moved only by the workarounds below
        self._t0_initial = self.t0
        self._holding = False
        self._backlog_before_s: float | None = None  # after a frozen pause: frames that arrived before this
        self._last_host_frame: tuple[float, float] | None = None  # the host's last frame: (our clock, real)

    @property
    def taken_out_s(self) -> float:
        """The time the workarounds took out of the plant's clock so far (wall time still)."""
        return self.t0 - self._t0_initial

    def saw_host_frame(self, t_s: float, mono: float) -> None:
        self._last_host_frame = (t_s, mono)
        self._holding = False

    @property
    def in_backlog(self) -> bool:
        return self._backlog_before_s is not None

    def backlog_read_through(self) -> None:
        """Nothing queued any more: the host's frames are current again."""
        self._backlog_before_s = None

    # -- the daemon paused ---------------------------------------------------------------
    def _hold_through_host_gap(self, now_s: float, mono: float) -> float:
        """The host sent nothing for a while with a driver enabled: on a shared host
        that is the daemon paused, not silent, and the leg waits for it (the gap is
        taken out of the plant's clock) until timeout_ms of real time says it is gone."""
        hold_s = self.cfg.driver.hold_through_host_gaps_ms * 1e-3
        last = self._last_host_frame
        if not hold_s or last is None or not any(d.enabled for d in self.drivers.values()):
            return now_s
        last_s, last_mono = last
        if mono - last_mono > self.cfg.driver.timeout_ms * 1e-3:
            return now_s
        held_at_s = max(self.plant.t_s, last_s + hold_s)
        excess = now_s - held_at_s
        if excess <= 0.0:
            return now_s
        self.t0 += excess
        self.counts["host_gap_s_held"] = round(self.counts["host_gap_s_held"] + excess, 4)
        if not self._holding:
            self.counts["host_gaps_held"] += 1
            self._holding = True
        return mono - self.t0

    # -- this process (or the whole host) paused --------------------------------------------
    def _skip_pause(self, gap_s: float, threshold_s: float, asked_s: float = IDLE_S) -> Any:
        """This process was not scheduled for gap_s. If no frame arrived meanwhile, the
        whole host was paused (the daemon too): take the gap out of the plant's clock,
        so that the leg does not fall through a pause no real hardware would see.
        Returns a frame it had to read to find out, for the caller to handle."""
        msg = self.link.recv(0.0)
        gap_start = self.now_s() - gap_s
        with_frames = msg is not None and self.arrival_s(msg) < gap_start + gap_s - threshold_s
        if with_frames:
            replay_s = self.cfg.driver.replay_own_pauses_max_ms * 1e-3
            if not replay_s or gap_s <= replay_s:
                return msg  # frames came in the pause: the host ran, only we did not (replayed)
            # A long pause with frames in it: replaying them would move the leg for the whole
            # pause under commands the host held blind (it had no replies); frozen instead.
            self.counts["pauses_frozen_with_frames"] += 1
        self.t0 += gap_s - asked_s
        self.counts["pauses_skipped"] += 1
        self.counts["paused_s_skipped"] = round(self.counts["paused_s_skipped"] + gap_s - asked_s, 4)
        if with_frames:
            self._backlog_before_s = self.now_s()  # what arrived before this is that pause's backlog
        return msg

    def _freeze_backlog(self, t_arrival_s: float, now_s: float) -> tuple[bool, float]:
        """(whether this frame is a frozen pause's backlog, the plant's now). Reading that
        backlog takes tens of ms, and the host, given no replies to those frames, stays
        blind meanwhile, so that time is frozen too: measured (tests/test_isolation.py), the
        leg ran 37 ms under the held 3.3 N·m after a 150 ms pause, the knee to 4 rad/s."""
        if self._backlog_before_s is None or t_arrival_s >= self._backlog_before_s:
            self._backlog_before_s = None  # read through: the host's frames are current again
            return False, now_s
        self.t0 += now_s - self.plant.t_s
        self.counts["backlog_frames_frozen"] += 1
        self.counts["backlog_s_frozen"] = round(self.counts["backlog_s_frozen"] + now_s - self.plant.t_s, 4)
        return True, self.plant.t_s
