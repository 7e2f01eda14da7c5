"""The robot's legs (`[[legs]]`): one leg today's way (the top-level `[bus]`, `[[motors]]`,
`[model]` and `[safety]`), or several, each with its own drivers, bus, link parameters,
gait phase and patient-side limits. Which buses the legs use, and what each carries."""

from __future__ import annotations

from dataclasses import dataclass

from exoctl.core.spec import ConfigError, spec
from exoctl.core.vocabulary import JOINTS, Pair
from exoctl.wire.budget import BusLoad
from exoctl.wire.protocol import MotorConfig, check_motors
from exoctl.wire.selection import BusConfig


@dataclass(frozen=True)
class LegConfig:
    """One `[[legs]]` entry: a leg's name, drivers, bus, link-parameter set, gait phase and limits."""

    name: str = spec(doc="left, right, ...: its joints are NAME_hip and NAME_knee in every output")
    motors: tuple[MotorConfig, ...] = spec(doc="one per joint (hip, knee)")
    bus: BusConfig | None = spec(None, doc="its bus (default: the top-level [bus])")
    params: str = spec("", doc="its link-parameter set (default: [model] params)")
    phase_offset: float = spec(0.0, lo=0.0, lt=1.0, doc="its gait's lag, in gait cycles (0.5: half a cycle)")
    position_min_rad: Pair | None = spec(None, lo=-3.2, hi=3.2, doc="patient-side limits (default: [safety])")
    position_max_rad: Pair | None = spec(None, lo=-3.2, hi=3.2)

    def __post_init__(self) -> None:
        if not self.name or not (self.name.isascii() and self.name.isalnum() and self.name.islower()):
            raise ConfigError(f"legs.name: lower-case letters and digits only (left, right), got {self.name!r}")
        try:
            check_motors(self.motors)
        except ConfigError as exc:
            raise ConfigError(f"legs ({self.name}).{exc}") from None
        lo, hi = self.position_min_rad, self.position_max_rad
        for j, joint in enumerate(JOINTS):
            if lo is not None and hi is not None and lo[j] >= hi[j]:
                raise ConfigError(f"legs ({self.name}).position_min_rad[{j}]: must be below position_max_rad ({joint})")


@dataclass(frozen=True)
class Leg:
    """A leg as the robot has it, the one-leg case included: every default filled in."""

    name: str  # "" on a one-leg robot: its joints keep the names hip, knee
    motors: tuple[MotorConfig, ...]
    bus: BusConfig
    params: str
    phase_offset: float
    position_min_rad: Pair
    position_max_rad: Pair

    @property
    def joints(self) -> tuple[str, ...]:
        """Its joints' names in every output: hip, knee, or left_hip, left_knee."""
        return tuple(f"{self.name}_{j}" if self.name else j for j in JOINTS)


def bus_name(bus: BusConfig) -> str:
    """The bus as the config names it: its channel, or its host-local group and port."""
    if bus.interface == "udp_multicast":
        return f"udp {bus.udp_group}:{bus.udp_port}"
    return bus.channel


def check_buses(legs: tuple[Leg, ...]) -> None:
    """Legs share a bus only when they name the same one, configured alike, with ids that differ;
    two buses never become one host-local bus where `auto` finds no SocketCAN."""
    by_name: dict[str, list[Leg]] = {}
    for leg in legs:
        by_name.setdefault(bus_name(leg.bus), []).append(leg)
    becomes: dict[str, str] = {}  # host-local bus -> the configured bus that opens it
    for name, members in by_name.items():
        ids = [m.id for leg in members for m in leg.motors]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"legs: motor ids on bus {name} must differ, got {ids}")
        bus = members[0].bus
        if any(leg.bus != bus for leg in members):
            legs_named = ", ".join(leg.name for leg in members)
            raise ConfigError(f"legs: bus {name} is configured differently by legs {legs_named}")
        local = f"udp {bus.udp_group}:{bus.udp_port}" if bus.interface in ("auto", "udp_multicast") else name
        if becomes.setdefault(local, name) != name:
            raise ConfigError(
                f"legs: buses {becomes[local]} and {name} would both be the host-local bus {local} where there "
                "is no SocketCAN (one bus, silently): give each its own udp_port"
            )


def bus_loads(legs: tuple[Leg, ...], period_us: int) -> list[BusLoad]:
    """Each bus's load from its motors, the loop's rate and its bitrate, in the legs' order."""
    counts: dict[str, tuple[int, int]] = {}
    for leg in legs:
        name = bus_name(leg.bus)
        n, _ = counts.get(name, (0, 0))
        counts[name] = (n + len(leg.motors), leg.bus.bitrate)
    return [BusLoad(name, n, period_us, bitrate) for name, (n, bitrate) in counts.items() if bitrate]
