"""The host side of the drivers: handshake, one command per motor per cycle, replies
demultiplexed by motor id (byte 0: all replies share ID 0), feedback freshness.

The joint ↔ motor mapping (id, direction, zero offset) is applied here and only here:
motor = direction·joint + zero_offset for positions, direction·joint for velocity and
torque, and a reply's torque less the driver's calibrated scale (what it reports per
N·m it applies: `exoctl calibrate torque`). Everything above this module speaks joint space.
"""

from __future__ import annotations

import collections
import logging
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from exoctl.core.vocabulary import JOINTS
from exoctl.wire.bus import CanLink
from exoctl.wire.protocol import (
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    HOST_ID,
    MotorConfig,
    MotorLimits,
    ProtocolError,
    ReplyDecoder,
    TorqueEncoder,
)

log = logging.getLogger("exoctl.wire.motors")
MIN_LATENCY_NS = 20_000  # a reply cannot come back sooner than this after its frame
# A frame unanswered this long is taken as lost (a driver that restarted, a reply dropped):
# the replies that come answer later frames. Real drivers answer within ~0.2 ms; a USB
# adapter or a loaded host may take a few periods, and those replies still find their frame.
MAX_REPLY_LATENCY_NS = 5_000_000
SAMPLES_KEPT = 16  # per motor, replies waiting for the other motor's reply to the same round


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
    received_ns: int = 0  # when the reply arrived (its age, the feedback timeout)
    sampled_ns: int = 0  # when its state was taken: the driver packs a reply as the frame it
    # answers arrives, so the send time of that frame (the observer's clock)
    replies: int = 0
    fresh: bool = False  # a reply arrived since the last cycle
    arrivals: int = 0  # how many (more than one: a backlog, the driver's replies came late)
    unanswered_since_ns: int | None = None  # first command sent since the last reply


class Sample(NamedTuple):
    """One reply of one motor, in joint space: the state when its frame arrived."""

    seq: int
    sampled_ns: int
    position_rad: float
    velocity_radps: float
    torque_nm: float  # applied until that frame arrived


class Measurement(NamedTuple):
    """Both motors' replies to one round of frames: the leg's state at one instant."""

    seq: int
    sampled_ns: int  # the first motor's frame's send time
    q_rad: tuple[float, float]
    dq_radps: tuple[float, float]
    torque_nm: tuple[float, float]  # what the drivers applied before that round's frames


@dataclass
class MotorChannel:
    """One motor's side of the bus: its codec, its latest feedback, the frames it has yet to answer."""

    cfg: MotorConfig
    limits: MotorLimits
    report_factor: float = 1.0  # joint side: reported = report_factor · applied + report_offset_nm
    report_offset_nm: float = 0.0
    feedback: JointFeedback = field(default_factory=JointFeedback)
    encoder: TorqueEncoder = field(init=False)
    decoder: ReplyDecoder = field(init=False)

    sends: collections.deque = field(init=False)  # (round, send time ns) of the frames not yet answered
    samples: collections.deque = field(init=False)  # Sample of each reply not yet paired

    def __post_init__(self) -> None:
        self.encoder = TorqueEncoder(self.limits)
        self.decoder = ReplyDecoder(self.limits)
        self.sends = collections.deque(maxlen=64)
        self.samples = collections.deque(maxlen=SAMPLES_KEPT)

    def answered(self, arrival_ns: int) -> tuple[int, int]:
        """(round, send time) of the frame a reply arriving at arrival_ns answers, or
        (-1, arrival_ns) if none can be known.

        A driver answers every frame once, in order: the oldest frame not yet answered,
        if it was sent at least MIN_LATENCY_NS before. (Taking the latest frame sent
        instead misdates every reply that comes back after the next frame left: the
        observer then integrates over intervals the leg never had.) Frames unanswered
        for MAX_REPLY_LATENCY_NS are dropped as lost.
        """
        sends = self.sends
        while sends and sends[0][1] < arrival_ns - MAX_REPLY_LATENCY_NS:
            sends.popleft()
        if sends and sends[0][1] <= arrival_ns - MIN_LATENCY_NS:
            return sends.popleft()
        return -1, arrival_ns

    def to_motor_position(self, q_rad: float) -> float:
        return self.cfg.direction * q_rad + self.cfg.zero_offset_rad

    def to_joint(self, position: float, velocity: float, torque: float) -> tuple[float, float, float]:
        d = self.cfg.direction
        return (
            d * (position - self.cfg.zero_offset_rad),
            d * velocity,
            (d * torque - self.report_offset_nm) / self.report_factor,
        )


class MotorClient:
    """The daemon's drivers on one bus: handshake, torque frames, replies matched to their frames, silence."""

    def __init__(
        self,
        link: CanLink,
        motors: tuple[MotorConfig, ...],
        limits: dict[str, MotorLimits],
        clock_ns: Callable[[], int] = time.monotonic_ns,
        arrival_ns: Callable[[Any, int], int] | None = None,
        torque_scale: dict[str, tuple[float, float]] | None = None,
    ) -> None:
        """torque_scale: per joint, (report_factor, report_offset_nm) of its driver (none: exact)."""
        self.link = link
        self._controller = getattr(link, "controller", None)  # a bus with no controller (in-process) has none
        self.clock_ns = clock_ns
        self.arrival_ns = arrival_ns or self._kernel_arrival_ns
        scale = torque_scale or {}
        self.channels = {m.joint: MotorChannel(m, limits[m.joint], *scale.get(m.joint, (1.0, 0.0))) for m in motors}
        self.by_id = {ch.cfg.id: ch for ch in self.channels.values()}
        self.ordered = [self.channels[j] for j in JOINTS]
        self.seq = 0  # rounds of frames sent (one per cycle): replies are matched to theirs
        self.counts = {"replies": 0, "foreign_frames": 0, "bad_replies": 0, "unknown_motor": 0, "commands": 0}
        # time spent in the last drain / send (ns): the bus vs our own codec; and what
        # waiting between cycles took (wait_and_take)
        self.recv_ns = self.decode_ns = self.encode_ns = self.send_ns = 0
        self.idle_recv_ns = self.idle_decode_ns = self.idle_frames = 0
        try:
            self._fd: int | None = link.fileno()
        except (AttributeError, NotImplementedError, OSError):
            self._fd = None

    def describe(self) -> str:
        return ", ".join(f"{ch.cfg.joint}: id {ch.cfg.id} ({ch.cfg.model})" for ch in self.ordered)

    @property
    def bus_off(self) -> bool:
        """The bus's controller said bus-off (an error frame) and nothing was heard since."""
        controller = self._controller
        return controller is not None and controller.bus_off

    # -- replies -------------------------------------------------------------------------------
    def _kernel_arrival_ns(self, msg: Any, now_ns: int) -> int:
        """When the kernel received the frame (python-can's timestamp, CLOCK_REALTIME),
        on the monotonic clock: a reply that waited in the socket through a pause of
        this process keeps the time it really arrived. The two clocks' offset is read
        each time: the wall clock may be stepped (time synchronisation) at any moment."""
        stamp = getattr(msg, "timestamp", 0.0)
        if not stamp:
            return now_ns
        t = int(stamp * 1e9) - (time.time_ns() - time.monotonic_ns())
        return t if t <= now_ns else now_ns

    def _take(self, msg: Any, now_ns: int) -> None:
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
            _, p, v, t, temperature, error = ch.decoder.decode(data)
        except ProtocolError:
            self.counts["bad_replies"] += 1
            return
        fb = ch.feedback
        fb.position_rad, fb.velocity_radps, fb.torque_nm = ch.to_joint(p, v, t)
        fb.temperature_c = ch.limits.celsius(temperature)
        fb.error = error or 0
        fb.received_ns = self.arrival_ns(msg, now_ns)
        seq, fb.sampled_ns = ch.answered(fb.received_ns)
        if seq >= 0:
            ch.samples.append(Sample(seq, fb.sampled_ns, fb.position_rad, fb.velocity_radps, fb.torque_nm))
        fb.replies += 1
        fb.fresh = True
        fb.arrivals += 1
        fb.unanswered_since_ns = None
        self.counts["replies"] += 1

    def wait_and_take(self, timeout_s: float) -> None:
        """Wait up to timeout_s for frames and take those that came (between cycles:
        the next cycle then starts with its replies already decoded)."""
        if self._fd is None:
            time.sleep(timeout_s)
            return
        ready, _, _ = select.select((self._fd,), (), (), timeout_s)
        if ready:
            self.take_waiting()

    def take_waiting(self) -> None:
        """What came between cycles, taken (its cost counted as idle, not the cycle's)."""
        recv_ns, decode_ns = self.recv_ns, self.decode_ns
        self.idle_frames += self.drain()
        self.idle_recv_ns += self.recv_ns
        self.idle_decode_ns += self.decode_ns
        self.recv_ns, self.decode_ns = recv_ns, decode_ns

    @property
    def fd(self) -> int | None:
        """The bus socket to wait on between cycles (None: none to wait on)."""
        return self._fd

    def drain(self) -> int:
        """Take every reply waiting on the bus (never blocks); returns how many frames."""
        n = 0
        recv = self.link.recv
        mono = self.clock_ns
        clock = time.perf_counter_ns
        t_recv = t_decode = 0
        while True:
            a = clock()
            msg = recv(0.0)
            b = clock()
            t_recv += b - a
            if msg is None:
                break
            self._take(msg, mono())
            t_decode += clock() - b
            n += 1
        self.recv_ns, self.decode_ns = t_recv, t_decode
        return n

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

    def forget_unanswered(self) -> None:
        """Start the silence clock afresh (the loop's first command): what the start-up
        frames left unanswered says nothing about the drivers the loop is about to see."""
        for ch in self.ordered:
            ch.feedback.unanswered_since_ns = None
            ch.sends.clear()
            ch.samples.clear()

    def take_measurements(self) -> list[Measurement]:
        """Every round both motors answered since the last call, oldest first.

        A reply whose partner can no longer come (the other motor already answered a
        later round) is dropped; one whose partner may still come waits for it.
        """
        a, b = self.ordered[0].samples, self.ordered[1].samples
        out: list[Measurement] = []
        while a and b:
            x, y = a[0], b[0]
            if x.seq == y.seq:
                a.popleft()
                b.popleft()
                out.append(
                    Measurement(
                        x.seq,
                        x.sampled_ns,
                        (x.position_rad, y.position_rad),
                        (x.velocity_radps, y.velocity_radps),
                        (x.torque_nm, y.torque_nm),
                    )
                )
            elif x.seq < y.seq:
                a.popleft()
            else:
                b.popleft()
        return out

    def clear_fresh(self) -> None:
        for ch in self.ordered:
            ch.feedback.fresh = False
            ch.feedback.arrivals = 0

    def feedback_age_ms(self, now_ns: int) -> list[float]:
        """Age of each motor's latest reply (what the measurement is worth)."""
        return [
            (now_ns - ch.feedback.received_ns) * 1e-6 if ch.feedback.replies else float("inf") for ch in self.ordered
        ]

    def silence_ms(self, now_ns: int) -> list[float]:
        """How long each motor has left our commands unanswered (0: it answered the last).

        This, not the reply's age, tells a silent driver: if this process itself was
        not scheduled for a while, it sent nothing, and no driver is to blame.
        """
        return [
            0.0 if ch.feedback.unanswered_since_ns is None else (now_ns - ch.feedback.unanswered_since_ns) * 1e-6
            for ch in self.ordered
        ]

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
                raise HandshakeError(
                    f"no reply from {ids} on {self.link.describe()} within {timeout_s:g} s "
                    f"(are the drivers powered, on this bus, with these ids?)"
                )
            for ch in missing:
                self.link.send(ch.cfg.id, ENTER_MOTOR_MODE)
            end = min(deadline, time.monotonic() + retry_s)
            while time.monotonic() < end:
                msg = self.link.recv(max(0.0, end - time.monotonic()))
                if msg is not None:
                    self._take(msg, time.monotonic_ns())
                if all(ch.feedback.replies for ch in self.ordered):
                    return

    def send_commands(
        self, tau_nm: tuple[float, float], kd_nms: tuple[float, float], live: tuple[bool, bool] = (True, True)
    ) -> tuple[float, float]:
        """One command per motor: torque t_ff with the driver's own damping kd (MIT mode,
        kp = 0), or, to a driver not known to be in motor mode, an all-zero frame.

        Returns the joint torques the drivers will decode (the quantised t_ff), which
        is what the observer must be told was sent.
        """
        clock = time.perf_counter_ns
        t_encode = t_send = 0
        sent = [0.0, 0.0]
        self.seq = seq = self.seq + 1
        for j, ch in enumerate(self.ordered):
            a = clock()
            d = ch.cfg.direction
            if live[j]:
                frame, t = ch.encoder.frame(d * tau_nm[j], kd_nms[j])
                sent[j] = d * t
            else:
                frame = ch.encoder.zero
            b = clock()
            sent_at = self.clock_ns()
            if self.link.send(ch.cfg.id, frame):
                ch.sends.append((seq, sent_at))
                if ch.feedback.unanswered_since_ns is None:
                    ch.feedback.unanswered_since_ns = sent_at
            t_send += clock() - b
            t_encode += b - a
            self.counts["commands"] += 1
        self.encode_ns, self.send_ns = t_encode, t_send
        return sent[0], sent[1]

    def send_torques(
        self, tau_nm: tuple[float, float], damping_nms: tuple[float, float] | None = None
    ) -> tuple[float, float]:
        """Pure torque (or, with damping_nms, the drivers' damping and no torque)."""
        if damping_nms is not None:
            self.send_commands((0.0, 0.0), damping_nms)
            return 0.0, 0.0
        return self.send_commands(tau_nm, (0.0, 0.0))

    def enter_motor_mode(self) -> None:
        """The enter-motor-mode frame to every motor (each answers with one reply)."""
        now = self.clock_ns()
        self.seq = seq = self.seq + 1
        for ch in self.ordered:
            if self.link.send(ch.cfg.id, ENTER_MOTOR_MODE):
                ch.sends.append((seq, now))
                if ch.feedback.unanswered_since_ns is None:
                    ch.feedback.unanswered_since_ns = now

    def leave_motor_mode(self) -> None:
        """The end of a session: a zero-torque frame, then exit motor mode, on every motor."""
        for ch in self.ordered:
            self.link.send(ch.cfg.id, ch.encoder.zero)
        time.sleep(0.002)
        for ch in self.ordered:
            self.link.send(ch.cfg.id, EXIT_MOTOR_MODE)
        time.sleep(0.005)
        self.drain()
