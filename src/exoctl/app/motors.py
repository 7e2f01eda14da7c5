"""`exoctl motors scan` and `exoctl motors zero`: a lab's first hour with real drivers.

Both speak to the drivers directly, so both first listen to the bus: a host's commands on
it (exoctld running, idle or walking) and they refuse, since a frame of theirs would turn a
driver off or move its zero under the daemon. Scan sends each id the exit-motor-mode frame
(a driver off is the safe state; MIT-mode firmware answers it with its state; firmware that
answers only in motor mode is asked with enter, then exit at once) and lists who answers.
Zero checks the joint is held still, sends the set-zero frame, waits out the driver's
silence after it (about a second on CubeMars firmware) and confirms the new zero by a
reply that reads it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from typing import Any

from exoctl.config.settings import ExoConfig
from exoctl.core.errors import EXIT_FAILED, EXIT_OK, EXIT_USAGE, ExoError
from exoctl.wire.bus import CanLink, open_bus
from exoctl.wire.link_state import check_link
from exoctl.wire.protocol import (
    AK80_9,
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    HOST_ID,
    ZERO_POSITION,
    DriverError,
    MotorLimits,
    ProtocolError,
    Reply,
    decode_reply,
)
from exoctl.wire.selection import BusError, resolve_buses

LISTEN_S = 0.3  # a daemon's frames come every period: 0.3 s of silence says there is none
ANSWER_S = 0.02  # a driver answers within ~0.2 ms; a USB adapter within a few ms
STILL_RADPS = 0.05  # a joint to be zeroed must read slower than this in every probe
PROBES = 5
ZERO_SILENCE_MAX_S = 3.0  # the firmware's silence after set-zero (about 1 s; DFKI's driver waits 1.5 s)
ZEROED_RAD = 0.01  # the first reply after the silence reads within this of 0


@dataclass(frozen=True)
class Found:
    """One driver that answered, its reply decoded with the config's table for its model."""

    motor_id: int
    joint: str | None  # the config's joint for this id (None: an id the config does not name)
    model: str
    reply_bytes: int
    reply: Reply

    def as_dict(self) -> dict[str, Any]:
        r = self.reply
        return {
            "id": self.motor_id,
            "joint": self.joint,
            "model": self.model,
            "reply_bytes": self.reply_bytes,
            "firmware": firmware_of(self.reply_bytes),
            "position_rad": r.position_rad,
            "velocity_radps": r.velocity_radps,
            "torque_nm": r.torque_nm,
            "temperature_c": r.temperature_c,
            "error": r.error,
        }


def firmware_of(reply_bytes: int) -> str:
    if reply_bytes == 8:
        return "CubeMars (8-byte replies: temperature and error code)"
    return "MIT reference (6-byte replies: no temperature, no error code)"


def _motors_by_id(cfg: ExoConfig) -> dict[int, tuple[str, str, MotorLimits]]:
    """Every configured driver: id → (joint name as outputs spell it, model, its ranges)."""
    out: dict[int, tuple[str, str, MotorLimits]] = {}
    for leg in cfg.robot_legs():
        for m in leg.motors:
            name = f"{leg.name}_{m.joint}" if leg.name else m.joint
            out[m.id] = (name, m.model, cfg.motor_limits.get(name, AK80_9))
    return out


def _open(cfg: ExoConfig, leg_index: int) -> CanLink:
    leg = cfg.robot_legs()[leg_index]
    try:
        settings = resolve_buses([leg.bus])[0]
        if settings.interface == "socketcan":
            check_link(settings.channel, leg.bus.bitrate)
    except BusError as exc:
        raise ExoError(str(exc), EXIT_USAGE) from None
    return open_bus(settings, tag="exoctl-motors")


def _refuse_if_driven(link: CanLink, what: str) -> None:
    """A host's command frame on the bus within LISTEN_S: another controller owns it."""
    deadline = time.monotonic() + LISTEN_S
    while (left := deadline - time.monotonic()) > 0:
        msg = link.recv(left)
        if msg is not None and msg.arbitration_id != HOST_ID and len(msg.data) == 8:
            raise ExoError(
                f"{what}: the bus carries another host's commands (to id {msg.arbitration_id}): stop exoctld "
                "(or the other controller) first",
                EXIT_FAILED,
            )


def _ask(link: CanLink, motor_id: int, data: bytes, limits: MotorLimits, wait_s: float = ANSWER_S) -> Found | None:
    """Send one frame; that driver's reply (None: it did not answer within wait_s)."""
    link.send(motor_id, data)
    deadline = time.monotonic() + wait_s
    while (left := deadline - time.monotonic()) > 0:
        msg = link.recv(left)
        if msg is None or msg.arbitration_id != HOST_ID or not msg.data or msg.data[0] != motor_id:
            continue
        raw = bytes(msg.data)
        try:
            reply = decode_reply(raw, limits)
        except ProtocolError:
            continue
        reply = replace(reply, temperature_c=limits.celsius(reply.temperature_c))
        return Found(motor_id, None, "", len(raw), reply)
    return None


def _probe(link: CanLink, motor_id: int, limits: MotorLimits) -> Found | None:
    """A driver's state, leaving it out of motor mode: the exit frame; firmware that answers
    only in motor mode is asked with the enter frame (motor mode begins with zero commands:
    no torque) and sent the exit frame at once after its reply."""
    f = _ask(link, motor_id, EXIT_MOTOR_MODE, limits)
    if f is not None:
        return f
    f = _ask(link, motor_id, ENTER_MOTOR_MODE, limits)
    if f is not None:
        _ask(link, motor_id, EXIT_MOTOR_MODE, limits)  # its reply, if any, read and dropped
    return f


def scan(cfg: ExoConfig, ids: list[int], as_json: bool) -> int:
    """Which ids answer on each leg's bus, and what they say; exit 1 if a configured one is silent."""
    known = _motors_by_id(cfg)
    found: list[Found] = []
    missing: list[str] = []
    for k, leg in enumerate(cfg.robot_legs()):
        leg_ids = [m.id for m in leg.motors]
        asked = sorted(set(ids) | set(leg_ids)) if k == 0 else leg_ids
        with _open(cfg, k) as link:
            _refuse_if_driven(link, "motors scan")
            for motor_id in asked:
                joint, model, limits = known.get(motor_id, (None, "AK80-9", AK80_9))
                f = _probe(link, motor_id, limits)
                if f is not None:
                    found.append(Found(motor_id, joint, model, f.reply_bytes, f.reply))
                elif motor_id in leg_ids:
                    missing.append(f"{joint} motor {motor_id}")
    if as_json:
        print(json.dumps({"found": [f.as_dict() for f in found], "missing": missing}))
    else:
        for f in found:
            r = f.reply
            who = f"{f.joint} ({f.model})" if f.joint else "not in the config (decoded as an AK80-9)"
            temp = "—" if r.temperature_c is None else f"{r.temperature_c} °C"
            err = "—" if r.error is None else f"{DriverError.describe(r.error)} ({r.error})"
            print(
                f"id {f.motor_id}: {who}; {f.reply_bytes}-byte reply, {firmware_of(f.reply_bytes)}; "
                f"position {r.position_rad:+.4f} rad, velocity {r.velocity_radps:+.3f} rad/s, "
                f"torque {r.torque_nm:+.3f} N·m, {temp}, error {err}"
            )
        for m in missing:
            print(f"{m}: no answer (power, wiring, its CAN id, the bit rate)")
        print("every driver that answered is out of motor mode (torque off); the ranges are the config's table")
    return EXIT_FAILED if missing else EXIT_OK


def zero(cfg: ExoConfig, joint: str, as_json: bool) -> int:
    """Set the joint's motor's zero at its present pose, the new zero confirmed by a reply."""
    known = _motors_by_id(cfg)
    by_joint = {name: (motor_id, model, limits) for motor_id, (name, model, limits) in known.items()}
    if joint not in by_joint:
        raise ExoError(f"motors zero: --joint {joint!r}: no such joint (have: {', '.join(by_joint)})", EXIT_USAGE)
    motor_id, _, limits = by_joint[joint]
    leg_index = next(k for k, leg in enumerate(cfg.robot_legs()) if motor_id in [m.id for m in leg.motors])
    what = f"{joint} motor {motor_id}"
    with _open(cfg, leg_index) as link:
        _refuse_if_driven(link, "motors zero")
        probes = []
        for _ in range(PROBES):
            f = _probe(link, motor_id, limits)
            if f is None:
                raise ExoError(f"motors zero: {what} does not answer (exoctl motors scan)", EXIT_FAILED)
            probes.append(f.reply)
            time.sleep(0.02)
        fastest = max(abs(r.velocity_radps) for r in probes)
        moved = max(r.position_rad for r in probes) - min(r.position_rad for r in probes)
        if fastest > STILL_RADPS or moved > 0.01:
            raise ExoError(
                f"motors zero: {what} is moving ({fastest:.2f} rad/s, {moved:.3f} rad in {PROBES} replies): "
                "hold the joint still at the pose that is to be its zero",
                EXIT_FAILED,
            )
        before = probes[-1].position_rad
        link.send(motor_id, ZERO_POSITION)
        sent = time.monotonic()
        after: Reply | None = None
        while after is None and time.monotonic() - sent < ZERO_SILENCE_MAX_S:
            time.sleep(0.1)
            f = _probe(link, motor_id, limits)
            after = f.reply if f is not None else None
        silent_s = time.monotonic() - sent
    if after is None:
        raise ExoError(f"motors zero: {what} has not answered for {ZERO_SILENCE_MAX_S:g} s after the set-zero", 1)
    if abs(after.position_rad) > ZEROED_RAD:
        raise ExoError(
            f"motors zero: {what} reads {after.position_rad:+.4f} rad after the set-zero (was {before:+.4f}): "
            "the zero did not take",
            EXIT_FAILED,
        )
    if as_json:
        print(
            json.dumps(
                {
                    "joint": joint,
                    "id": motor_id,
                    "before_rad": before,
                    "after_rad": after.position_rad,
                    "silent_s": silent_s,
                }
            )
        )
    else:
        print(
            f"{what}: zero set at the present pose (it read {before:+.4f} rad, now {after.position_rad:+.4f} rad; "
            f"answered again {silent_s:.2f} s after the set-zero); the config's zero_offset_rad applies on top"
        )
    return EXIT_OK
