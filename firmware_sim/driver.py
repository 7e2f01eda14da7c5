"""One emulated MIT-mode motor driver (CubeMars AK series), as its firmware behaves.

- disabled after power-up (and after a restart: `restart`); FF×7 FC enters motor
  mode, …FD exits, …FE zeroes the position; a command outside motor mode is
  ignored (the firmware unpacks commands in MOTOR_MODE only); every frame is
  answered by one reply, packed *before* the frame is acted on (as the reference
  firmware's CAN interrupt does): position, velocity, and the torque applied (zero
  outside motor mode; MIT mode has no mode bit);
- commands decode in single precision exactly as the firmware's unpack_cmd;
- torque τ = kp(p_des − p) + kd(v_des − v) + t_ff, clamped to the model's range,
  applied only in motor mode, without an active error, and while commands keep
  coming: no command for `timeout_ms` → zero torque until the next command;
- a first-order thermal model drives the temperature byte and over-temperature;
- as real drivers are reported to (DriverConfig, config/motorsim-real-drivers.toml): the
  torque a reply reports is report_factor × the torque applied + report_offset_nm, the
  temperature byte carries the firmware's offset, and a set-zero silences the driver for
  zero_silence_s (no reply to any frame, that one included).
"""

from __future__ import annotations

import math

from exoctl.wire.protocol import (
    Command,
    DriverError,
    MotorConfig,
    MotorLimits,
    decode_command_f32,
    encode_reply,
    prepare_f32_decoding,
    special_kind,
)

from .config import DriverConfig


class EmulatedDriver:
    """One CubeMars MIT-mode driver on the bus: motor mode, its watchdog, its replies, its faults."""

    def __init__(self, motor: MotorConfig, limits: MotorLimits, cfg: DriverConfig, error_disables: bool = True) -> None:
        self.motor = motor
        self.error_disables = error_disables
        self.id = motor.id
        self.joint = motor.joint
        self.limits = limits
        prepare_f32_decoding(limits)  # a driver answers its first frame as fast as the next
        self.cfg = cfg
        self.direction = motor.direction
        self.zero_offset_rad = motor.zero_offset_rad
        self.enabled = False
        self.command = Command()
        self.last_command_s: float | None = None
        self.timed_out = False
        self.temperature_c = cfg.ambient_c
        self.forced_error = 0  # injected by fault config or signal
        self.over_temperature = False
        self.silent_until_s = -math.inf  # zeroing: no reply before this
        self.counters = {
            "commands": 0,
            "special": 0,
            "replies": 0,
            "watchdog_trips": 0,
            "ignored_disabled": 0,
            "restarts": 0,
            "unanswered_zeroing": 0,
        }

    def restart(self) -> None:
        """A brown-out or power cycle: back in the power-on state (out of motor mode, no
        command, no latched error); the temperature is the motor's, it stays."""
        self.enabled = False
        self.command = Command()
        self.last_command_s = None
        self.timed_out = False
        self.forced_error = 0
        self.over_temperature = False
        self.counters["restarts"] += 1

    # -- joint <-> motor (the mounting: one place) ---------------------------------------
    def motor_position(self, q_joint_rad: float) -> float:
        return self.direction * q_joint_rad + self.zero_offset_rad

    def motor_velocity(self, dq_joint_radps: float) -> float:
        return self.direction * dq_joint_radps

    @property
    def error(self) -> int:
        if self.forced_error:
            return self.forced_error
        return int(DriverError.OVER_TEMPERATURE) if self.over_temperature else 0

    def torque_nm(self, p_motor_rad: float, v_motor_radps: float) -> float:
        """Motor-side torque the driver applies now."""
        if not self.enabled or self.timed_out or (self.error and self.error_disables):
            return 0.0
        c = self.command
        tau = c.kp * (c.p_des_rad - p_motor_rad) + c.kd * (c.v_des_radps - v_motor_radps) + c.t_ff_nm
        return min(max(tau, self.limits.t_min_nm), self.limits.t_max_nm)

    def joint_torque_nm(self, q_rad: float, dq_radps: float) -> float:
        return self.direction * self.torque_nm(self.motor_position(q_rad), self.motor_velocity(dq_radps))

    # -- time -------------------------------------------------------------------------------
    def tick(self, now_s: float, dt_s: float, q_rad: float, dq_radps: float) -> None:
        """Watchdog and temperature, called as the emulator's clock advances."""
        if self.enabled and self.last_command_s is not None and not self.timed_out:
            if now_s - self.last_command_s > self.cfg.timeout_ms * 1e-3:
                self.timed_out = True
                self.command = Command()
                self.counters["watchdog_trips"] += 1
        if dt_s > 0.0:
            tau = self.joint_torque_nm(q_rad, dq_radps)
            target = self.cfg.ambient_c + self.cfg.thermal_c_per_nm2 * tau * tau
            self.temperature_c += (target - self.temperature_c) * (
                1.0 - math.exp(-dt_s / self.cfg.thermal_time_constant_s)
            )
            if self.temperature_c > self.cfg.over_temperature_c:
                self.over_temperature = True
            elif self.temperature_c < self.cfg.over_temperature_c - 10.0:
                self.over_temperature = False

    # -- frames -----------------------------------------------------------------------------
    def reply(self, q_rad: float, dq_radps: float) -> bytes:
        p = self.motor_position(q_rad)
        v = self.motor_velocity(dq_radps)
        tau = self.torque_nm(p, v) * self.cfg.report_factor + self.cfg.report_offset_nm
        self.counters["replies"] += 1
        if self.cfg.reply_bytes == 6:
            return encode_reply(self.id, p, v, tau, self.limits)
        byte_c = int(round(self.temperature_c)) + self.cfg.temperature_offset_c
        return encode_reply(self.id, p, v, tau, self.limits, temperature_c=byte_c, error=self.error)

    def handle(self, data: bytes, now_s: float, q_rad: float, dq_radps: float) -> bytes | None:
        """Act on one 8-byte frame addressed to this driver; return the reply (None: silent, zeroing)."""
        if now_s < self.silent_until_s:
            self.counters["unanswered_zeroing"] += 1
            return None
        reply = self.reply(q_rad, dq_radps)  # packed before acting, like the firmware
        kind = special_kind(data)
        if kind is not None:
            self.counters["special"] += 1
            if kind == "enter":
                if not self.enabled:
                    self.command = Command()  # the firmware starts motor mode with zero commands
                self.enabled = True
            elif kind == "exit":
                was_enabled, self.enabled = self.enabled, False
                self.command = Command()
                if not was_enabled and not self.cfg.replies_out_of_motor_mode:
                    return None
            else:  # zero: the present position becomes 0
                self.zero_offset_rad = -self.direction * q_rad
                if self.cfg.zero_silence_s > 0.0:
                    self.silent_until_s = now_s + self.cfg.zero_silence_s
                    self.counters["unanswered_zeroing"] += 1
                    return None
            return reply
        if not self.enabled:
            self.counters["ignored_disabled"] += 1
            return reply if self.cfg.replies_out_of_motor_mode else None
        self.counters["commands"] += 1
        self.command = decode_command_f32(data, self.limits)
        self.last_command_s = now_s
        self.timed_out = False
        return reply
