"""How much of a CAN bus the loop's frames take: each motor gets a command and sends a
reply every cycle, an 8-byte classic frame each (~130 bits with worst-case bit stuffing
and the inter-frame space). Plain arithmetic, checked when a config loads."""

from __future__ import annotations

import math
from dataclasses import dataclass

FRAME_BITS = 130  # 8-byte standard-id frame: 111 bits + up to 19 stuff bits
EXCHANGE_BITS = 2 * FRAME_BITS  # a command and its reply, per motor per cycle
MAX_LOAD = 0.8  # above this, arbitration delays and a retransmission make replies late


@dataclass(frozen=True)
class BusLoad:
    """One bus's share of the loop's traffic."""

    bus: str  # as the config names it: can0, vcan1, udp 239.74.163.2:43113
    motors: int
    period_us: int
    bitrate: int  # bit/s

    @property
    def bits_per_s(self) -> float:
        return self.motors * EXCHANGE_BITS * 1e6 / self.period_us

    @property
    def load(self) -> float:
        """The fraction of the bus's capacity (0.52: 52 %)."""
        return self.bits_per_s / self.bitrate

    @property
    def fits(self) -> bool:
        return self.load <= MAX_LOAD

    @property
    def min_period_us(self) -> int:
        """The shortest loop period at which this bus's motors fit."""
        return math.ceil(self.motors * EXCHANGE_BITS * 1e6 / (MAX_LOAD * self.bitrate))

    def describe(self) -> str:
        return (
            f"bus {self.bus}: {self.motors} motors at {1e6 / self.period_us:g} Hz need "
            f"{self.bits_per_s / 1e3:.0f} kbit/s, {100 * self.load:.0f} % of its {self.bitrate / 1e3:g} kbit/s "
            f"(limit {100 * MAX_LOAD:.0f} %)"
        )

    def refusal(self) -> str:
        """Why a config with this bus is refused, and the ways out (one line)."""
        way_out = f"put some motors on a second bus, or set [loop] period_us to at least {self.min_period_us}"
        return f"{self.describe()}: {way_out}"
