"""The host side of the drivers: handshake, one command per motor per cycle, replies
demultiplexed by motor id (byte 0: all replies share ID 0), feedback freshness.

The joint ↔ motor mapping (id, direction, zero offset) is applied here and only here:
motor = direction·joint + zero_offset for positions, direction·joint for velocity and
torque. Everything above this module speaks joint space.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from .bus import CanLink
from .config import JOINTS, MotorConfig
from .protocol import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, HOST_ID, Command, MotorLimits, ProtocolError,
                       decode_command, decode_reply, encode_command)

log = logging.getLogger("exoctl.motors")


class HandshakeError(RuntimeError):
    """Some motors never answered the enter-motor-mode frame."""


@dataclass
class JointFeedback:
    """The latest reply of one motor, in joint space."""

    position_rad: float = 0.0
    velocity_radps: float = 0.0
    torque_nm: float = 0.0
    temperature_c: int | None = None
    error: int = 0
    received_ns: int = 0
    replies: int = 0
    fresh: bool = False  # a reply arrived since the last cycle
    unanswered_since_ns: int | None = None  # first command sent since the last reply


@dataclass
class MotorChannel:
    cfg: MotorConfig
    limits: MotorLimits
    feedback: JointFeedback = field(default_factory=JointFeedback)

    def to_motor_position(self, q_rad: float) -> float:
        return self.cfg.direction * q_rad + self.cfg.zero_offset_rad

    def to_joint(self, position: float, velocity: float, torque: float) -> tuple[float, float, float]:
        d = self.cfg.direction
        return d * (position - self.cfg.zero_offset_rad), d * velocity, d * torque


class MotorClient:
    def __init__(self, link: CanLink, motors: tuple[MotorConfig, ...], limits: dict[str, MotorLimits]) -> None:
        self.link = link
        self.channels = {m.joint: MotorChannel(m, limits[m.joint]) for m in motors}
        self.by_id = {ch.cfg.id: ch for ch in self.channels.values()}
        self.ordered = [self.channels[j] for j in JOINTS]
        self.counts = {"replies": 0, "foreign_frames": 0, "bad_replies": 0, "unknown_motor": 0, "commands": 0}

    def describe(self) -> str:
        return ", ".join(f"{ch.cfg.joint}: id {ch.cfg.id} ({ch.cfg.model})" for ch in self.ordered)

    # -- replies -------------------------------------------------------------------------------
    def _take(self, msg, now_ns: int) -> None:
        if msg.arbitration_id != HOST_ID:
            self.counts["foreign_frames"] += 1  # another host's commands, or our own on a shared bus
            return
        data = bytes(msg.data)
        if not data:
            self.counts["bad_replies"] += 1
            return
        ch = self.by_id.get(data[0])
        if ch is None:
            self.counts["unknown_motor"] += 1
            return
        try:
            r = decode_reply(data, ch.limits)
        except ProtocolError:
            self.counts["bad_replies"] += 1
            return
        fb = ch.feedback
        fb.position_rad, fb.velocity_radps, fb.torque_nm = ch.to_joint(r.position_rad, r.velocity_radps, r.torque_nm)
        fb.temperature_c = r.temperature_c
        fb.error = r.error or 0
        fb.received_ns = now_ns
        fb.replies += 1
        fb.fresh = True
        fb.unanswered_since_ns = None
        self.counts["replies"] += 1

    def drain(self) -> int:
        """Take every reply waiting on the bus (never blocks); returns how many frames."""
        n = 0
        recv = self.link.recv
        clock = time.monotonic_ns
        while True:
            msg = recv(0.0)
            if msg is None:
                return n
            self._take(msg, clock())
            n += 1

    def wait_replies(self, timeout_s: float) -> None:
        """Receive until every motor has a fresh reply or timeout_s passes."""
        deadline = time.monotonic() + timeout_s
        while not all(ch.feedback.fresh for ch in self.ordered):
            left = deadline - time.monotonic()
            if left <= 0:
                return
            msg = self.link.recv(left)
            if msg is not None:
                self._take(msg, time.monotonic_ns())

    def clear_fresh(self) -> None:
        for ch in self.ordered:
            ch.feedback.fresh = False

    def feedback_age_ms(self, now_ns: int) -> list[float]:
        """Age of each motor's latest reply (what the measurement is worth)."""
        return [(now_ns - ch.feedback.received_ns) * 1e-6 if ch.feedback.replies else float("inf")
                for ch in self.ordered]

    def silence_ms(self, now_ns: int) -> list[float]:
        """How long each motor has left our commands unanswered (0: it answered the last).

        This, not the reply's age, tells a silent driver: if this process itself was
        not scheduled for a while, it sent nothing, and no driver is to blame.
        """
        return [0.0 if ch.feedback.unanswered_since_ns is None else (now_ns - ch.feedback.unanswered_since_ns) * 1e-6
                for ch in self.ordered]

    # -- commands ------------------------------------------------------------------------------
    def handshake(self, timeout_s: float, retry_s: float = 0.05) -> None:
        """Enter motor mode on every motor and wait for each one's reply.

        No torque is sent here (the firmware enters motor mode with zero commands).
        """
        deadline = time.monotonic() + timeout_s
        for ch in self.ordered:
            ch.feedback = JointFeedback()
        while True:
            missing = [ch for ch in self.ordered if not ch.feedback.replies]
            if not missing:
                return
            if time.monotonic() >= deadline:
                ids = ", ".join(f"{ch.cfg.joint} (id {ch.cfg.id})" for ch in missing)
                raise HandshakeError(f"no reply from {ids} on {self.link.describe()} within {timeout_s:g} s "
                                     f"(are the drivers powered, on this bus, with these ids?)")
            for ch in missing:
                self.link.send(ch.cfg.id, ENTER_MOTOR_MODE)
            end = min(deadline, time.monotonic() + retry_s)
            while time.monotonic() < end:
                msg = self.link.recv(max(0.0, end - time.monotonic()))
                if msg is not None:
                    self._take(msg, time.monotonic_ns())
                if all(ch.feedback.replies for ch in self.ordered):
                    return

    def send_torques(self, tau_nm: tuple[float, float], damping_nms: tuple[float, float] | None = None
                     ) -> tuple[float, float]:
        """One pure-torque command per motor (or a driver-side damping command).

        Returns the joint torques the drivers will decode (the quantised t_ff), which
        is what the observer must be told was applied.
        """
        sent = []
        for j, ch in enumerate(self.ordered):
            d = ch.cfg.direction
            if damping_nms is not None:
                cmd = Command(kd=damping_nms[j])
            else:
                cmd = Command(t_ff_nm=d * tau_nm[j])
            frame = encode_command(cmd, ch.limits)
            if self.link.send(ch.cfg.id, frame) and ch.feedback.unanswered_since_ns is None:
                ch.feedback.unanswered_since_ns = time.monotonic_ns()
            self.counts["commands"] += 1
            sent.append(d * decode_command(frame, ch.limits).t_ff_nm if damping_nms is None else 0.0)
        return sent[0], sent[1]

    def release(self) -> None:
        """The stop sequence: a zero-torque frame, then exit motor mode, on every motor."""
        for ch in self.ordered:
            self.link.send(ch.cfg.id, encode_command(Command(), ch.limits))
        time.sleep(0.002)
        for ch in self.ordered:
            self.link.send(ch.cfg.id, EXIT_MOTOR_MODE)
        time.sleep(0.005)
        self.drain()
