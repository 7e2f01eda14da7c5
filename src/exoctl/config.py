"""The daemon's configuration (`config/exo.toml`): typed sections, validated on load.

Every section is a frozen dataclass; `load_config` reads TOML with `tomllib` and
refuses an unknown key, a wrong type or an out-of-range value with the key's path.
Relative file names inside a config resolve against the config file's folder.
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .admittance import AdmittanceParams
from .control import AsmcParams, SmcParams
from .model import EXO_PARAMS, WINTER_PARAMS, LegModel, LinkParams
from .observer import EsoGains, ShesoGains
from .protocol import MotorLimits
from .schema import ConfigError, build, check_value, spec

JOINTS = ("hip", "knee")
Pair = tuple[float, float]


@dataclass(frozen=True)
class RobotConfig:
    name: str = spec("leg1", doc="robot name in the Zenoh key space exo/<name>/...")

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            raise ConfigError(f"robot.name: letters, digits, '-' and '_' only, got {self.name!r}")


@dataclass(frozen=True)
class ModelConfig:
    params: str = spec("exo", doc="which named link-parameter set the controller uses")
    sets: dict[str, LinkParams] = spec(factory=lambda: {"exo": EXO_PARAMS, "winter": WINTER_PARAMS})

    def __post_init__(self) -> None:
        if self.params not in self.sets:
            raise ConfigError(f"model.params: no set named {self.params!r} (have: {', '.join(sorted(self.sets))})")

    @property
    def link(self) -> LinkParams:
        return self.sets[self.params]

    def leg(self) -> LegModel:
        return LegModel(self.link)


@dataclass(frozen=True)
class GaitConfig:
    speed: float = spec(1.0, lo=0.2, hi=2.0, doc="cadence factor")
    amplitude: float = spec(1.0, lo=0.0, hi=1.5, doc="range-of-motion factor about the mean")
    transition_s: float = spec(2.0, lo=0.1, hi=30.0, doc="quintic transition of speed / amplitude")
    start_s: float = spec(3.0, lo=0.5, hi=30.0, doc="minimum-jerk blend from the pose into the gait")
    stop_s: float = spec(3.0, lo=0.5, hi=30.0, doc="minimum-jerk blend from the gait to standing")
    stand_rad: Pair = spec((0.0, 0.0), lo=-1.0, hi=1.5, doc="standing pose (hip, knee)")
    start_mode: str = spec("active", choices=("active", "passive"), doc="walk mode of a start request")


@dataclass(frozen=True)
class ObserverConfig:
    kind: str = spec("sheso", choices=("sheso", "eso"))
    torque_source: str = spec("reported", choices=("reported", "sent"),
                              doc="the torque that acted between two replies: as the drivers report it, "
                                  "or the one sent two cycles before (replies are packed on receipt of the "
                                  "next command, so that is what acted in between)")


@dataclass(frozen=True)
class ControllerConfig:
    kind: str = spec("asmc", choices=("asmc", "smc"))


@dataclass(frozen=True)
class SimConfig:
    plant_dt_s: float = spec(5e-4, gt=0.0, hi=1e-3, doc="RK4 step of the offline plant")
    control_dt_s: float = spec(1e-3, lo=1e-4, hi=1e-2)
    duration_s: float = spec(20.0, gt=0.0, hi=3600.0)
    seed: int = spec(0, lo=0, hi=2**32 - 1, doc="seed of eq. 32's noise")
    pd_kp: float = spec(400.0, gt=0.0, lt=1e5, doc="computed-torque PD, 1/s²")
    pd_kv: float = spec(40.0, gt=0.0, lt=1e4, doc="computed-torque PD, 1/s")


@dataclass(frozen=True)
class LoopConfig:
    period_us: int = spec(1000, lo=100, hi=20000)
    spin_us: int = spec(150, lo=0, hi=5000, doc="busy-wait the last part of each period")
    sched_fifo: bool = spec(False, doc="ask for SCHED_FIFO (warns and goes on without it)")
    priority: int = spec(80, lo=1, hi=99)
    cpu_affinity: tuple[int, ...] = spec((), lo=0, hi=1023)
    mlockall: bool = spec(False)
    max_consecutive_overruns: int = spec(50, lo=1, hi=100000, doc="→ fault; watchdog pings stop")

    def __post_init__(self) -> None:
        if self.spin_us >= self.period_us:
            raise ConfigError(f"loop.spin_us: must be below loop.period_us ({self.period_us}), got {self.spin_us}")


@dataclass(frozen=True)
class BusConfig:
    interface: str = spec("auto", choices=("auto", "socketcan", "udp_multicast", "virtual"))
    channel: str = spec("vcan0", doc="socketcan interface, or the virtual bus' name")
    udp_group: str = spec("239.74.163.2", doc="IPv4 multicast group of the host-local bus")
    udp_port: int = spec(43113, lo=1024, hi=65535)
    hop_limit: int = spec(0, choices=(0,), doc="0 only: frames never leave the host")
    kwargs: dict[str, Any] = spec(factory=dict, doc="extra python-can keyword arguments")


@dataclass(frozen=True)
class MotorConfig:
    joint: str = spec(choices=JOINTS)
    id: int = spec(lo=1, hi=127, doc="CAN id of the driver")
    model: str = spec("AK80-9")
    direction: int = spec(1, choices=(1, -1), doc="motor rotation per joint rotation")
    zero_offset_rad: float = spec(0.0, lo=-12.5, hi=12.5, doc="motor angle at joint angle 0")


@dataclass(frozen=True)
class SafetyConfig:
    position_min_rad: Pair = spec((-0.6, -0.45), lo=-3.2, hi=3.2)
    position_max_rad: Pair = spec((0.9, 1.5), lo=-3.2, hi=3.2)
    velocity_max_radps: Pair = spec((4.0, 6.0), gt=0.0, hi=50.0)
    torque_max_nm: Pair = spec((15.0, 15.0), gt=0.0, hi=150.0)
    tracking_error_max_rad: Pair = spec((0.2, 0.2), gt=0.0, hi=3.2)
    feedback_timeout_ms: float = spec(10.0, gt=0.0, hi=1000.0)
    start_timeout_s: float = spec(2.0, gt=0.0, hi=60.0)
    fault_action: str = spec("zero", choices=("zero", "damping"))
    damping_nms_per_rad: Pair = spec((1.0, 1.0), lo=0.0, hi=50.0)
    ramp_down_s: float = spec(0.05, lo=0.0, hi=2.0, doc="torque ramp to zero on a safe stop")
    driver_error_faults: bool = spec(True, doc="a driver's error code → fault")

    def __post_init__(self) -> None:
        for j, name in enumerate(JOINTS):
            if self.position_min_rad[j] >= self.position_max_rad[j]:
                raise ConfigError(f"safety.position_min_rad[{j}]: must be below position_max_rad[{j}] ({name})")


@dataclass(frozen=True)
class TelemetryConfig:
    zenoh: bool = spec(True, doc="publish on Zenoh and serve params / commands")
    zenoh_config: str = spec("zenoh.json5", doc="Zenoh session config (relative: to this file)")
    decimation: int = spec(1, lo=1, hi=1000, doc="publish one telemetry sample per N cycles")
    status_hz: float = spec(4.0, gt=0.0, hi=100.0)
    mcap: bool = spec(True)
    log_dir: str = spec("logs", doc="MCAP files (relative: to the working directory)")
    chunk_kib: int = spec(256, lo=16, hi=65536, doc="MCAP chunk size")
    flush_s: float = spec(0.5, gt=0.0, hi=10.0, doc="close a chunk at least this often")
    rotate_mib: float = spec(512.0, gt=0.0, hi=1e6)
    rotate_s: float = spec(3600.0, gt=0.0, hi=1e6)
    queue_len: int = spec(20000, lo=100, hi=10_000_000, doc="cycle records waiting for the writer")


@dataclass(frozen=True)
class ExoConfig:
    robot: RobotConfig = spec(factory=RobotConfig)
    model: ModelConfig = spec(factory=ModelConfig)
    gait: GaitConfig = spec(factory=GaitConfig)
    observer: ObserverConfig = spec(factory=ObserverConfig)
    sheso: ShesoGains = spec(factory=ShesoGains)
    eso: EsoGains = spec(factory=EsoGains)
    admittance: AdmittanceParams = spec(factory=AdmittanceParams)
    controller: ControllerConfig = spec(factory=ControllerConfig)
    asmc: AsmcParams = spec(factory=AsmcParams)
    smc: SmcParams = spec(factory=SmcParams)
    sim: SimConfig = spec(factory=SimConfig)
    loop: LoopConfig = spec(factory=LoopConfig)
    bus: BusConfig = spec(factory=BusConfig)
    motor_models: str = spec("motor_models.toml", doc="table of motor models (relative: to this file)")
    motors: tuple[MotorConfig, ...] = spec((MotorConfig("hip", 1), MotorConfig("knee", 2)))
    safety: SafetyConfig = spec(factory=SafetyConfig)
    telemetry: TelemetryConfig = spec(factory=TelemetryConfig)
    # Filled by load_config, not read from the file:
    path: str = spec("", doc="(set on load)")
    paths: tuple[str, ...] = spec((), doc="(set on load: every file read, in order)")
    motor_limits: dict[str, MotorLimits] = spec(factory=dict, doc="(set on load)")

    def __post_init__(self) -> None:
        joints = [m.joint for m in self.motors]
        if sorted(joints) != sorted(JOINTS):
            raise ConfigError(f"motors: need exactly one motor per joint ({', '.join(JOINTS)}), got {joints}")
        ids = [m.id for m in self.motors]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"motors: ids must differ, got {ids}")

    def motor(self, joint: str) -> MotorConfig:
        return next(m for m in self.motors if m.joint == joint)

    def resolve(self, name: str) -> Path:
        """A file named in the config, relative to the config file's folder."""
        p = Path(name)
        if p.is_absolute() or not self.path:
            return p
        return Path(self.path).parent / p


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A TOML file as a dict, or a one-line ConfigError."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror}") from None


def load_motor_models(path: str | os.PathLike[str]) -> dict[str, MotorLimits]:
    table = read_toml(path)
    try:
        return check_value(dict[str, MotorLimits], table, Path(path).name)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def merge_tables(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    """`overlay` on top of `base`: tables merge key by key, anything else is replaced."""
    out = dict(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def load_config(path: str | os.PathLike[str] | list[str | os.PathLike[str]]) -> ExoConfig:
    """Read and validate `config/exo.toml` (and the motor-model table it names).

    A list of files is read in order, each overriding the keys it sets (a site's or a
    machine's overrides on top of the shipped file); relative file names resolve
    against the first file's folder.
    """
    paths = [path] if not isinstance(path, list) else path
    table: dict[str, Any] = {}
    for p in paths:
        layer = read_toml(p)
        for key in ("path", "paths", "motor_limits"):
            if key in layer:
                raise ConfigError(f"{p}: {key}: unknown key")
        table = merge_tables(table, layer)
    where = " + ".join(str(p) for p in paths)
    try:
        cfg = build(ExoConfig, table)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    cfg = replace(cfg, path=str(paths[0]))
    models = load_motor_models(cfg.resolve(cfg.motor_models))
    for m in cfg.motors:
        if m.model not in models:
            raise ConfigError(f"{where}: motors ({m.joint}).model: {m.model!r} is not in "
                              f"{cfg.motor_models} (have: {', '.join(sorted(models))})")
    limits = {m.joint: models[m.model] for m in cfg.motors}
    for j, joint in enumerate(JOINTS):
        if cfg.safety.torque_max_nm[j] > limits[joint].t_max_nm:
            raise ConfigError(f"{where}: safety.torque_max_nm[{j}]: {cfg.safety.torque_max_nm[j]} exceeds "
                              f"the {joint} motor's range (±{limits[joint].t_max_nm} N·m)")
    return replace(cfg, motor_limits=limits, paths=tuple(str(p) for p in paths))


def default_config_path() -> Path:
    """$EXOCTL_CONFIG, ./config/exo.toml, or the repository's config/exo.toml."""
    env = os.environ.get("EXOCTL_CONFIG")
    if env:
        return Path(env)
    local = Path("config/exo.toml")
    if local.exists():
        return local
    return Path(__file__).resolve().parents[2] / "config" / "exo.toml"
