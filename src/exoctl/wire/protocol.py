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

import functools
import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from exoctl.core.spec import ConfigError, spec
from exoctl.core.vocabulary import JOINTS

HOST_ID = 0
ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
ZERO_POSITION = bytes([0xFF] * 7 + [0xFE])
SPECIAL_FRAMES = {ENTER_MOTOR_MODE: "enter", EXIT_MOTOR_MODE: "exit", ZERO_POSITION: "zero"}


@dataclass(frozen=True)
class MotorConfig:
    """One driver on the bus: the joint it moves, its CAN id and model, its mounting."""

    joint: str = spec(choices=JOINTS)
    id: int = spec(lo=1, hi=127, doc="CAN id of the driver")
    model: str = spec("AK80-9")
    direction: int = spec(1, choices=(1, -1), doc="motor rotation per joint rotation")
    zero_offset_rad: float = spec(0.0, lo=-12.5, hi=12.5, doc="motor angle at joint angle 0")


def check_motors(motors: tuple[MotorConfig, ...] | list[MotorConfig]) -> None:
    """One driver per joint, each on its own CAN id (a one-line ConfigError otherwise)."""
    joints = [m.joint for m in motors]
    if sorted(joints) != sorted(JOINTS):
        raise ConfigError(f"motors: need exactly one motor per joint ({', '.join(JOINTS)}), got {joints}")
    ids = [m.id for m in motors]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"motors: ids must differ, got {ids}")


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
    # The temperature byte and its bands (the AK drivers' case limit, 80 °C: opensourceleg's
    # TMotor actuator, MAX_CASE_TEMPERATURE); the driver's own cut-out comes later, mid-stride.
    temperature_offset_c: int = spec(0, lo=-100, hi=100, doc="the temperature byte is °C + this (some firmware: 40)")
    temperature_warn_c: float = spec(60.0, gt=0.0, hi=200.0, doc="a warning above this")
    temperature_derate_c: float = spec(
        70.0, gt=0.0, hi=200.0, doc="above this the torque limit falls linearly to safety.temperature_hold_nm ..."
    )
    temperature_stop_c: float = spec(80.0, gt=0.0, hi=200.0, doc="... reached here, where the walk stops safely")
    source: str = spec("", doc="where the ranges come from")

    def __post_init__(self) -> None:
        for lo, hi in (
            ("p_min_rad", "p_max_rad"),
            ("v_min_radps", "v_max_radps"),
            ("t_min_nm", "t_max_nm"),
            ("kp_min", "kp_max"),
            ("kd_min", "kd_max"),
        ):
            if not getattr(self, lo) < getattr(self, hi):
                raise ValueError(f"{lo} must be below {hi}")
        if not self.temperature_warn_c <= self.temperature_derate_c < self.temperature_stop_c:
            raise ValueError("temperature_warn_c ≤ temperature_derate_c < temperature_stop_c, in that order")

    def celsius(self, temperature_byte: int | None) -> int | None:
        """A reply's temperature byte as °C (this firmware's offset taken off; None: not reported)."""
        return None if temperature_byte is None else temperature_byte - self.temperature_offset_c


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


@functools.lru_cache(maxsize=64)
def _f32_range(x_min: float, x_max: float) -> tuple[float, float]:
    """(lo, span) of a range in single precision (the firmware computes them every call)."""
    lo = _f32(x_min)
    return lo, _f32(_f32(x_max) - lo)


def float_to_uint_f32(x: float, x_min: float, x_max: float, bits: int) -> int:
    """The firmware's float_to_uint in single precision, input clamped first."""
    x = _f32(min(max(x, x_min), x_max))
    lo, span = _f32_range(x_min, x_max)
    return int(_f32(_f32(_f32(x - lo) * float((1 << bits) - 1)) / span))


def _uint_to_float_f32(x_int: int, x_min: float, x_max: float, bits: int) -> float:
    lo, span = _f32_range(x_min, x_max)
    return _f32(_f32(_f32(float(x_int) * span) / float((1 << bits) - 1)) + lo)


@functools.lru_cache(maxsize=16)
def _f32_table(x_min: float, x_max: float, bits: int) -> tuple[float, ...]:
    # Every code's value, computed once: the emulator decodes five fields a frame, 2 000
    # frames a second, and each decode was nine single-precision roundings.
    return tuple(_uint_to_float_f32(i, x_min, x_max, bits) for i in range(1 << bits))


def uint_to_float_f32(x_int: int, x_min: float, x_max: float, bits: int) -> float:
    """The firmware's uint_to_float in single precision."""
    return _f32_table(x_min, x_max, bits)[x_int]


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
    return bytes(
        (
            p >> 8,
            p & 0xFF,
            v >> 4,
            ((v & 0xF) << 4) | (kp >> 8),
            kp & 0xFF,
            kd >> 4,
            ((kd & 0xF) << 4) | (t >> 8),
            t & 0xFF,
        )
    )


def unpack_command_ints(data: bytes) -> tuple[int, int, int, int, int]:
    if len(data) != 8:
        raise ProtocolError(f"command frame must have 8 bytes, got {len(data)}")
    return (
        (data[0] << 8) | data[1],
        (data[2] << 4) | (data[3] >> 4),
        ((data[3] & 0xF) << 8) | data[4],
        (data[5] << 4) | (data[6] >> 4),
        ((data[6] & 0xF) << 8) | data[7],
    )


def encode_command(cmd: Command, lim: MotorLimits) -> bytes:
    """An 8-byte command (host side, double precision)."""
    return pack_command_ints(
        float_to_uint(cmd.p_des_rad, lim.p_min_rad, lim.p_max_rad, 16),
        float_to_uint(cmd.v_des_radps, lim.v_min_radps, lim.v_max_radps, 12),
        float_to_uint(cmd.kp, lim.kp_min, lim.kp_max, 12),
        float_to_uint(cmd.kd, lim.kd_min, lim.kd_max, 12),
        float_to_uint(cmd.t_ff_nm, lim.t_min_nm, lim.t_max_nm, 12),
    )


def encode_torque(t_ff_nm: float, lim: MotorLimits) -> bytes:
    """A pure-torque command (kp = kd = 0), what exoctld sends every cycle."""
    return encode_command(Command(t_ff_nm=t_ff_nm), lim)


def _command_ranges(lim: MotorLimits) -> tuple[tuple[float, float, int], ...]:
    """(min, max, bits) of a command's fields in frame order: p, v, kp, kd, t_ff."""
    return (
        (lim.p_min_rad, lim.p_max_rad, 16),
        (lim.v_min_radps, lim.v_max_radps, 12),
        (lim.kp_min, lim.kp_max, 12),
        (lim.kd_min, lim.kd_max, 12),
        (lim.t_min_nm, lim.t_max_nm, 12),
    )


def decode_command(data: bytes, lim: MotorLimits) -> Command:
    """Host-side decode of a command (double precision; tools and tests)."""
    p, v, kp, kd, t = unpack_command_ints(data)
    return Command(
        uint_to_float(p, lim.p_min_rad, lim.p_max_rad, 16),
        uint_to_float(v, lim.v_min_radps, lim.v_max_radps, 12),
        uint_to_float(kp, lim.kp_min, lim.kp_max, 12),
        uint_to_float(kd, lim.kd_min, lim.kd_max, 12),
        uint_to_float(t, lim.t_min_nm, lim.t_max_nm, 12),
    )


@functools.lru_cache(maxsize=16)
def _command_tables(lim: MotorLimits) -> tuple[tuple[float, ...], ...]:
    return tuple(_f32_table(*r) for r in _command_ranges(lim))


def prepare_f32_decoding(lim: MotorLimits) -> None:
    """Build the decode tables of these limits now (~0.1-0.3 s), not at the first frame."""
    _command_tables(lim)


def decode_command_f32(data: bytes, lim: MotorLimits) -> Command:
    """A command decoded exactly as the driver firmware does (unpack_cmd, float32)."""
    p, v, kp, kd, t = unpack_command_ints(data)
    tp, tv, tkp, tkd, tt = _command_tables(lim)
    return Command(tp[p], tv[v], tkp[kp], tkd[kd], tt[t])


def special_kind(data: bytes) -> str | None:
    """'enter', 'exit', 'zero' for a special frame, else None."""
    return SPECIAL_FRAMES.get(bytes(data))


def encode_reply(
    motor_id: int,
    position_rad: float,
    velocity_radps: float,
    torque_nm: float,
    lim: MotorLimits,
    temperature_c: int | None = None,
    error: int | None = None,
    f32: bool = True,
) -> bytes:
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
    return Reply(
        data[0],
        uint_to_float(p, lim.p_min_rad, lim.p_max_rad, 16),
        uint_to_float(v, lim.v_min_radps, lim.v_max_radps, 12),
        uint_to_float(i, lim.t_min_nm, lim.t_max_nm, 12),
        data[6] if n == 8 else None,
        data[7] if n == 8 else None,
    )


class TorqueEncoder:
    """The commands exoctld sends, fast: p_des = v_des = kp = 0, a damping kd and t_ff.

    Same bytes as encode_command(Command(kd=kd, t_ff_nm=t)); returns the torque the
    driver will decode too (what the observer is told was sent)."""

    __slots__ = ("lim", "_p", "_v", "_kp", "_t_lo", "_t_span", "_kd_lo", "_kd_span", "zero")

    def __init__(self, lim: MotorLimits) -> None:
        self.lim = lim
        self._p = float_to_uint(0.0, lim.p_min_rad, lim.p_max_rad, 16)
        self._v = float_to_uint(0.0, lim.v_min_radps, lim.v_max_radps, 12)
        self._kp = float_to_uint(0.0, lim.kp_min, lim.kp_max, 12)
        self._t_lo, self._t_span = lim.t_min_nm, lim.t_max_nm - lim.t_min_nm
        self._kd_lo, self._kd_span = lim.kd_min, lim.kd_max - lim.kd_min
        self.zero = encode_command(Command(), lim)

    def frame(self, t_ff_nm: float, kd: float = 0.0) -> tuple[bytes, float]:
        lim = self.lim
        t = float_to_uint(t_ff_nm, lim.t_min_nm, lim.t_max_nm, 12)
        k = float_to_uint(kd, lim.kd_min, lim.kd_max, 12)
        p, v, kp = self._p, self._v, self._kp
        data = bytes(
            (
                p >> 8,
                p & 0xFF,
                v >> 4,
                ((v & 0xF) << 4) | (kp >> 8),
                kp & 0xFF,
                k >> 4,
                ((k & 0xF) << 4) | (t >> 8),
                t & 0xFF,
            )
        )
        return data, t * self._t_span / 4095.0 + self._t_lo


class ReplyDecoder:
    """decode_reply's values as a plain tuple (id, p, v, τ, temperature, error), fast."""

    __slots__ = ("_p", "_v", "_t")

    def __init__(self, lim: MotorLimits) -> None:
        self._p = (lim.p_min_rad, (lim.p_max_rad - lim.p_min_rad) / 65535.0)
        self._v = (lim.v_min_radps, (lim.v_max_radps - lim.v_min_radps) / 4095.0)
        self._t = (lim.t_min_nm, (lim.t_max_nm - lim.t_min_nm) / 4095.0)

    def decode(self, data: bytes) -> tuple[int, float, float, float, int | None, int | None]:
        n = len(data)
        if n != 6 and n != 8:
            raise ProtocolError(f"reply frame must have 6 or 8 bytes, got {n}")
        p = (data[1] << 8) | data[2]
        v = (data[3] << 4) | (data[4] >> 4)
        i = ((data[4] & 0xF) << 8) | data[5]
        return (
            data[0],
            p * self._p[1] + self._p[0],
            v * self._v[1] + self._v[0],
            i * self._t[1] + self._t[0],
            data[6] if n == 8 else None,
            data[7] if n == 8 else None,
        )


def lsb(lim_min: float, lim_max: float, bits: int) -> float:
    """One least-significant bit of a field, in its units."""
    return (lim_max - lim_min) / ((1 << bits) - 1)
