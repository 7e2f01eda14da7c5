"""MIT-mode CAN frames (MIT Mini Cheetah / CubeMars AK series): pure encode / decode.

Command, host → motor (ID = motor id, 8 bytes, big-endian bit packing):
  p_des 16 bit, v_des 12, kp 12, kd 12, t_ff 12
  [p>>8, p&FF, v>>4, (v&F)<<4 | kp>>8, kp&FF, kd>>4, (kd&F)<<4 | t>>8, t&FF]
Reply, motor → host (ID = host id 0, 6 bytes, or 8 with temperature °C and error):
  [motor id, p>>8, p&FF, v>>4, (v&F)<<4 | i>>8, i&FF, temp, err]   (i = torque)
Special frames: FF×7 then FC (enter motor mode), FD (exit), FE (zero position).

Floats map linearly to unsigned ints over [min, max] of the motor model: clamp, then
truncate (`float_to_uint`), as the reference firmware (bgkatz/motorcontrol,
math_ops.c) does. The host side computes in double precision; `*_f32` functions
reproduce the drivers' single-precision arithmetic bit for bit, for the emulator.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from .schema import spec

HOST_ID = 0
ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
ZERO_POSITION = bytes([0xFF] * 7 + [0xFE])
SPECIAL_FRAMES = {ENTER_MOTOR_MODE: "enter", EXIT_MOTOR_MODE: "exit", ZERO_POSITION: "zero"}


class ProtocolError(ValueError):
    """A frame that is not a valid MIT-mode frame (one line, says why)."""


class DriverError(IntEnum):
    """Error byte of a CubeMars reply."""

    NONE = 0
    OVER_TEMPERATURE = 1
    OVER_CURRENT = 2
    OVER_VOLTAGE = 3
    UNDER_VOLTAGE = 4
    ENCODER = 5
    PHASE_IMBALANCE = 6

    @classmethod
    def describe(cls, code: int) -> str:
        try:
            return cls(code).name.lower().replace("_", "-")
        except ValueError:
            return f"unknown-{code}"


@dataclass(frozen=True)
class MotorLimits:
    """Value ranges of one motor model and firmware (config/motor_models.toml)."""

    p_min_rad: float = spec(-12.5)
    p_max_rad: float = spec(12.5)
    v_min_radps: float = spec(-50.0)
    v_max_radps: float = spec(50.0)
    t_min_nm: float = spec(-18.0)
    t_max_nm: float = spec(18.0)
    kp_min: float = spec(0.0, lo=0.0)
    kp_max: float = spec(500.0, gt=0.0)
    kd_min: float = spec(0.0, lo=0.0)
    kd_max: float = spec(5.0, gt=0.0)
    source: str = spec("", doc="where the ranges come from")

    def __post_init__(self) -> None:
        for lo, hi in (("p_min_rad", "p_max_rad"), ("v_min_radps", "v_max_radps"),
                       ("t_min_nm", "t_max_nm"), ("kp_min", "kp_max"), ("kd_min", "kd_max")):
            if not getattr(self, lo) < getattr(self, hi):
                raise ValueError(f"{lo} must be below {hi}")


# The table shipped in config/motor_models.toml, for code that runs without a config.
AK80_9 = MotorLimits(source="CubeMars AK80-9, MIT mode")


# -- scalar maps -----------------------------------------------------------------------
def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Clamp to [x_min, x_max], then truncate to an unsigned `bits`-bit integer."""
    if not math.isfinite(x):
        raise ProtocolError(f"cannot encode a non-finite value {x!r}")
    if x < x_min:
        x = x_min
    elif x > x_max:
        x = x_max
    return int((x - x_min) * float((1 << bits) - 1) / (x_max - x_min))


def uint_to_float(x_int: int, x_min: float, x_max: float, bits: int) -> float:
    return x_int * (x_max - x_min) / float((1 << bits) - 1) + x_min


_F32 = struct.Struct("<f")


def _f32(x: float) -> float:
    """Round to IEEE single precision (each op rounded so is exact float32 arithmetic)."""
    return _F32.unpack(_F32.pack(x))[0]


def float_to_uint_f32(x: float, x_min: float, x_max: float, bits: int) -> int:
    """The firmware's float_to_uint in single precision, input clamped first."""
    x = _f32(min(max(x, x_min), x_max))
    lo = _f32(x_min)
    span = _f32(_f32(x_max) - lo)
    return int(_f32(_f32(_f32(x - lo) * float((1 << bits) - 1)) / span))


def uint_to_float_f32(x_int: int, x_min: float, x_max: float, bits: int) -> float:
    """The firmware's uint_to_float in single precision."""
    lo = _f32(x_min)
    span = _f32(_f32(x_max) - lo)
    return _f32(_f32(_f32(float(x_int) * span) / float((1 << bits) - 1)) + lo)


# -- frames ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Command:
    p_des_rad: float = 0.0
    v_des_radps: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    t_ff_nm: float = 0.0


@dataclass(frozen=True)
class Reply:
    motor_id: int
    position_rad: float
    velocity_radps: float
    torque_nm: float
    temperature_c: int | None = None
    error: int | None = None


def pack_command_ints(p: int, v: int, kp: int, kd: int, t: int) -> bytes:
    return bytes((p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (kp >> 8), kp & 0xFF,
                  kd >> 4, ((kd & 0xF) << 4) | (t >> 8), t & 0xFF))


def unpack_command_ints(data: bytes) -> tuple[int, int, int, int, int]:
    if len(data) != 8:
        raise ProtocolError(f"command frame must have 8 bytes, got {len(data)}")
    return ((data[0] << 8) | data[1], (data[2] << 4) | (data[3] >> 4), ((data[3] & 0xF) << 8) | data[4],
            (data[5] << 4) | (data[6] >> 4), ((data[6] & 0xF) << 8) | data[7])


def encode_command(cmd: Command, lim: MotorLimits) -> bytes:
    """An 8-byte command (host side, double precision)."""
    return pack_command_ints(
        float_to_uint(cmd.p_des_rad, lim.p_min_rad, lim.p_max_rad, 16),
        float_to_uint(cmd.v_des_radps, lim.v_min_radps, lim.v_max_radps, 12),
        float_to_uint(cmd.kp, lim.kp_min, lim.kp_max, 12),
        float_to_uint(cmd.kd, lim.kd_min, lim.kd_max, 12),
        float_to_uint(cmd.t_ff_nm, lim.t_min_nm, lim.t_max_nm, 12))


def encode_torque(t_ff_nm: float, lim: MotorLimits) -> bytes:
    """A pure-torque command (kp = kd = 0), what exoctld sends every cycle."""
    return encode_command(Command(t_ff_nm=t_ff_nm), lim)


def decode_command(data: bytes, lim: MotorLimits) -> Command:
    """Host-side decode of a command (double precision; tools and tests)."""
    p, v, kp, kd, t = unpack_command_ints(data)
    return Command(uint_to_float(p, lim.p_min_rad, lim.p_max_rad, 16),
                   uint_to_float(v, lim.v_min_radps, lim.v_max_radps, 12),
                   uint_to_float(kp, lim.kp_min, lim.kp_max, 12),
                   uint_to_float(kd, lim.kd_min, lim.kd_max, 12),
                   uint_to_float(t, lim.t_min_nm, lim.t_max_nm, 12))


def decode_command_f32(data: bytes, lim: MotorLimits) -> Command:
    """A command decoded exactly as the driver firmware does (unpack_cmd, float32)."""
    p, v, kp, kd, t = unpack_command_ints(data)
    return Command(uint_to_float_f32(p, lim.p_min_rad, lim.p_max_rad, 16),
                   uint_to_float_f32(v, lim.v_min_radps, lim.v_max_radps, 12),
                   uint_to_float_f32(kp, lim.kp_min, lim.kp_max, 12),
                   uint_to_float_f32(kd, lim.kd_min, lim.kd_max, 12),
                   uint_to_float_f32(t, lim.t_min_nm, lim.t_max_nm, 12))


def special_kind(data: bytes) -> str | None:
    """'enter', 'exit', 'zero' for a special frame, else None."""
    return SPECIAL_FRAMES.get(bytes(data))


def encode_reply(motor_id: int, position_rad: float, velocity_radps: float, torque_nm: float,
                 lim: MotorLimits, temperature_c: int | None = None, error: int | None = None,
                 f32: bool = True) -> bytes:
    """A reply frame: 6 bytes, or 8 with temperature and error code (driver side)."""
    if not 0 <= motor_id <= 0xFF:
        raise ProtocolError(f"motor id {motor_id} does not fit in a byte")
    to_uint = float_to_uint_f32 if f32 else float_to_uint
    p = to_uint(position_rad, lim.p_min_rad, lim.p_max_rad, 16)
    v = to_uint(velocity_radps, lim.v_min_radps, lim.v_max_radps, 12)
    i = to_uint(torque_nm, lim.t_min_nm, lim.t_max_nm, 12)
    head = bytes((motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (i >> 8), i & 0xFF))
    if temperature_c is None and error is None:
        return head
    temp = min(max(int(temperature_c or 0), 0), 255)
    return head + bytes((temp, int(error or 0) & 0xFF))


def decode_reply(data: bytes, lim: MotorLimits) -> Reply:
    """A reply frame (host side). Raises ProtocolError for a wrong length."""
    n = len(data)
    if n not in (6, 8):
        raise ProtocolError(f"reply frame must have 6 or 8 bytes, got {n}")
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    i = ((data[4] & 0xF) << 8) | data[5]
    return Reply(data[0],
                 uint_to_float(p, lim.p_min_rad, lim.p_max_rad, 16),
                 uint_to_float(v, lim.v_min_radps, lim.v_max_radps, 12),
                 uint_to_float(i, lim.t_min_nm, lim.t_max_nm, 12),
                 data[6] if n == 8 else None, data[7] if n == 8 else None)


def lsb(lim_min: float, lim_max: float, bits: int) -> float:
    """One least-significant bit of a field, in its units."""
    return (lim_max - lim_min) / ((1 << bits) - 1)
