"""The daemon's configuration (`config/exo.toml`): typed sections, validated on load.

Every section is a frozen dataclass; `load_config` reads TOML with `tomllib` and
refuses an unknown key, a wrong type or an out-of-range value with the key's path.
Relative file names inside a config resolve against the config file's folder.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from exoctl.config.files import find_config, layer_files, read_toml
from exoctl.config.legs import Leg, LegConfig, bus_loads, check_buses
from exoctl.core.admittance import AdmittanceParams
from exoctl.core.control import AsmcParams, SmcParams
from exoctl.core.friction import Friction
from exoctl.core.gait import GAIT_KINDS, GaitGenerator
from exoctl.core.model import NAMED_PARAMS, LegModel, LinkParams
from exoctl.core.normative import WALKING_SPEED_KMH
from exoctl.core.observer import EsoGains, ShesoGains
from exoctl.core.spec import ConfigError, build, check_value, spec
from exoctl.core.vocabulary import JOINTS, Pair
from exoctl.wire.protocol import MotorConfig, MotorLimits, check_motors
from exoctl.wire.selection import BusConfig


@dataclass(frozen=True)
class RobotConfig:
    name: str = spec("leg1", doc="robot name in the Zenoh key space exo/<name>/...")

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            raise ConfigError(f"robot.name: letters, digits, '-' and '_' only, got {self.name!r}")


@dataclass(frozen=True)
class ModelConfig:
    params: str = spec("exo", doc="which named link-parameter set the controller uses")
    sets: dict[str, LinkParams] = spec(factory=dict, doc="sets of the site's, besides the built-in NAMED_PARAMS")

    def __post_init__(self) -> None:
        object.__setattr__(self, "sets", {**NAMED_PARAMS, **self.sets})  # frozen: set once, here
        if self.params not in self.sets:
            raise ConfigError(f"model.params: no set named {self.params!r} (have: {', '.join(sorted(self.sets))})")

    @property
    def link(self) -> LinkParams:
        return self.sets[self.params]

    def leg(self) -> LegModel:
        return LegModel(self.link)


@dataclass(frozen=True)
class GaitConfig:
    kind: str = spec("paper", choices=GAIT_KINDS, doc="paper: eq. 31; normal: a healthy adult's stride at speed_kmh")
    speed: float = spec(1.0, lo=0.2, hi=2.0, doc="the paper gait's cadence factor")
    speed_kmh: float = spec(
        2.0, lo=WALKING_SPEED_KMH[0], hi=WALKING_SPEED_KMH[1], doc="the normal gait's walking speed, km/h"
    )
    body_height_m: float = spec(
        1.75, lo=1.0, hi=2.2, doc="the patient's height: the normal gait's stride scales with it"
    )
    amplitude: float = spec(1.0, lo=0.0, hi=1.5, doc="range-of-motion factor about the mean")
    transition_s: float = spec(2.0, lo=0.1, hi=30.0, doc="quintic transition of speed / amplitude")
    start_s: float = spec(3.0, lo=0.5, hi=30.0, doc="minimum-jerk blend from the pose into the gait")
    stop_s: float = spec(3.0, lo=0.5, hi=30.0, doc="minimum-jerk blend from the gait to standing")
    stand_rad: Pair = spec((0.0, 0.0), lo=-1.0, hi=1.5, doc="standing pose (hip, knee)")
    start_mode: str = spec("active", choices=("active", "passive"), doc="walk mode of a start request")
    phase_offset: float = spec(
        0.0, lo=0.0, lt=1.0, doc="this leg's gait behind phase 0, in gait cycles (set per leg by [[legs]])"
    )

    def generator(self) -> GaitGenerator:
        """The desired trajectory this section describes."""
        return GaitGenerator(
            speed=self.speed,
            amplitude=self.amplitude,
            transition_s=self.transition_s,
            start_s=self.start_s,
            stop_s=self.stop_s,
            stand_rad=self.stand_rad,
            phase_offset=self.phase_offset,
            kind=self.kind,
            speed_kmh=self.speed_kmh,
            body_height_m=self.body_height_m,
        )


@dataclass(frozen=True)
class ObserverConfig:
    kind: str = spec("sheso", choices=("sheso", "eso"))
    settle_s: float = spec(
        0.2,
        lo=0.0,
        hi=10.0,
        doc="after a reset or re-seat (or torque coming on), the estimate counts as valid only after this",
    )
    torque_source: str = spec(
        "reported",
        choices=("reported", "sent"),
        doc="the torque that acted between two replies: as the drivers report it, "
        "or the one sent two cycles before (replies are packed on receipt of the "
        "next command, so that is what acted in between)",
    )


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
    sched_fifo: bool = spec(True, doc="ask for SCHED_FIFO (warns once and goes on without it)")
    priority: int = spec(80, lo=1, hi=99)
    cpu_affinity: tuple[int, ...] = spec((), lo=0, hi=1023)
    mlockall: bool = spec(True, doc="lock the loop's memory (warns once and goes on without it)")
    max_consecutive_overruns: int = spec(50, lo=1, hi=100000, doc="→ fault; watchdog pings stop")

    def __post_init__(self) -> None:
        if self.spin_us >= self.period_us:
            raise ConfigError(f"loop.spin_us: must be below loop.period_us ({self.period_us}), got {self.spin_us}")


@dataclass(frozen=True)
class SafetyConfig:
    position_min_rad: Pair = spec((-0.6, -0.45), lo=-3.2, hi=3.2)
    position_max_rad: Pair = spec((0.9, 1.5), lo=-3.2, hi=3.2)
    velocity_max_radps: Pair = spec((4.0, 6.0), gt=0.0, hi=50.0)
    torque_max_nm: Pair = spec((15.0, 15.0), gt=0.0, hi=150.0)
    torque_margin: float = spec(
        0.0,
        lo=0.0,
        hi=2.0,
        doc="the gait's inverse-dynamics peak times (1 + this) must fit torque_max_nm: room kept for the "
        "controller's corrections and the patient's pushes (checked before the first step)",
    )
    temperature_hold_nm: Pair = spec(
        (6.0, 4.0),
        gt=0.0,
        hi=150.0,
        doc="the torque limit a motor keeps at its temperature stop: enough to blend to standing and hold",
    )
    tracking_error_max_rad: Pair = spec((0.2, 0.2), gt=0.0, hi=3.2)
    feedback_timeout_ms: float = spec(10.0, gt=0.0, hi=1000.0)
    start_timeout_s: float = spec(2.0, gt=0.0, hi=60.0)
    fault_action: str = spec("damping", choices=("zero", "damping"), doc="drivers after a fault")
    estop_action: str = spec("damping", choices=("zero", "damping"), doc="drivers after an e-stop")
    idle_action: str = spec("damping", choices=("zero", "damping"), doc="drivers while idle (after a stop)")
    damping_nms_per_rad: Pair = spec(
        (5.0, 3.0), lo=0.0, hi=50.0, doc="the drivers' own kd with zero torque (MIT kd), per joint"
    )
    ramp_down_s: float = spec(0.05, lo=0.0, hi=2.0, doc="torque ramp into damping on a release")
    driver_error_faults: bool = spec(True, doc="a driver's error code → fault")
    limp_min_command_nm: float = spec(0.5, gt=0.0, hi=100.0, doc="limp check: commands at least this")
    limp_max_ratio: float = spec(0.2, gt=0.0, lt=1.0, doc="limp check: |reported| ≤ this × |commanded|")
    limp_cycles: int = spec(10, lo=1, hi=1000, doc="limp check: cycles in a row → fault")

    def __post_init__(self) -> None:
        for j, name in enumerate(JOINTS):
            if self.position_min_rad[j] >= self.position_max_rad[j]:
                raise ConfigError(f"safety.position_min_rad[{j}]: must be below position_max_rad[{j}] ({name})")


@dataclass(frozen=True)
class StopConfig:
    release_below_nm: Pair = spec((1.0, 1.0), gt=0.0, hi=100.0, doc="release once |τ̂| stays under this per joint ...")
    release_after_s: float = spec(0.5, lo=0.0, hi=60.0, doc="... for this long")
    hold_max_s: float = spec(
        0.0,
        lo=0.0,
        hi=3600.0,
        doc="an operator's stop holds at most this (0: until the patient relaxes or `exoctl stop --release`)",
    )
    shutdown_hold_s: float = spec(5.0, lo=0.0, hi=600.0, doc="a shutdown (SIGTERM, --duration) holds at most this")


@dataclass(frozen=True)
class InterfaceConfig:
    restart_after_s: float = spec(1.0, gt=0.0, hi=60.0, doc="restart a dead interface process after this")
    stuck_after_s: float = spec(3.0, gt=0.0, hi=600.0, doc="an interface silent this long is killed, restarted")
    max_outage_s: float = spec(
        10.0, gt=0.0, hi=3600.0, doc="walking with no interface this long: the loop stops the walk safely"
    )
    client_rate_hz: float = spec(200.0, gt=0.0, hi=1e6, doc="queries per second per client (then: busy)")
    client_burst: int = spec(100, lo=1, hi=1_000_000)
    max_pending: int = spec(16, lo=1, hi=1024, doc="requests waiting for the loop (then: busy)")
    answer_timeout_s: float = spec(1.0, gt=0.0, hi=60.0, doc="the loop answers a request within this")
    ready_wait_s: float = spec(
        30.0, gt=0.0, hi=600.0, doc="at start, wait this long at most for the interface before the motors"
    )
    nice: int = spec(
        -10, lo=-20, hi=19, doc="the interface's nice value: ahead of ordinary programs on the CPUs it shares"
    )
    share_loop_cpu: bool = spec(
        False,
        doc="may run on the loop's CPU too (the loop's SCHED_FIFO preempts it): where a CPU-bound "
        "real-time process (the motor emulator) holds the others",
    )
    identity_dir: str = spec(
        "/run/exoctl",
        doc="where the interface writes <robot>.pub, the key local clients check its replies with "
        "(a folder only its owner may write; relative: to this file)",
    )
    daemon_user: str = spec(
        "exoctl",
        doc="the user exoctld runs as (the shipped unit's User=): local clients believe a key file of "
        "root's, their own, or this user's",
    )


@dataclass(frozen=True)
class TelemetryConfig:
    zenoh: bool = spec(True, doc="publish on Zenoh and serve params / commands")
    zenoh_config: str = spec("zenoh.json5", doc="Zenoh session config (relative: to this file)")
    decimation: int = spec(1, lo=1, hi=1000, doc="publish one telemetry sample per N cycles")
    status_hz: float = spec(4.0, gt=0.0, hi=100.0)
    mcap: bool = spec(True)
    log_dir: str = spec("logs", doc="MCAP files (relative: to the working directory)")
    sessions: bool = spec(
        True, doc="index every session (log_dir/sessions.sqlite) and write its summary page (log_dir/sessions/)"
    )
    chunk_kib: int = spec(256, lo=16, hi=65536, doc="MCAP chunk size")
    flush_s: float = spec(0.5, gt=0.0, hi=10.0, doc="close a chunk at least this often")
    rotate_mib: float = spec(512.0, gt=0.0, hi=1e6)
    rotate_s: float = spec(3600.0, gt=0.0, hi=1e6)
    queue_len: int = spec(20000, lo=100, hi=10_000_000, doc="cycle records waiting for the writer")
    ring_rows: int = spec(16384, lo=256, hi=1_048_576, doc="cycle rows the loop can hand over unread")
    live_within_ms: float = spec(
        1000.0,
        lo=0.0,
        hi=60_000.0,
        doc="a cycle older than this when the interface gets to it is recorded, not published (0: publish all)",
    )


def _tls_endpoints(endpoints: tuple[str, ...]) -> None:
    for e in endpoints:
        if not e.startswith("tls/"):
            raise ConfigError(f"remote.listen: {e!r}: remote endpoints are tls/HOST:PORT only")


@dataclass(frozen=True)
class RemoteConfig:
    """Remote operation over Zenoh with mutual TLS and access control (off by default)."""

    enabled: bool = spec(False, doc="listen for remote clients (mTLS + ACL from certs_dir)")
    listen: tuple[str, ...] = spec(("tls/127.0.0.1:7448",), doc="tls/HOST:PORT endpoints for remote clients")
    certs_dir: str = spec(
        "certs", doc="exoctl certs folder: ca.pem, robot.pem/.key, roles.toml (relative: to this file)"
    )
    local: bool = spec(True, doc="keep the config file's loopback endpoint for tools on the robot itself")
    allow_plain_off_loopback: bool = spec(
        False,
        doc="let the Zenoh file listen or connect in plain TCP beyond loopback: whoever reaches that "
        "address then has a local tool's full control (never on a robot a patient stands in)",
    )

    def __post_init__(self) -> None:
        _tls_endpoints(self.listen)
        if self.enabled and not self.listen:
            raise ConfigError("remote.listen: at least one tls/HOST:PORT endpoint when remote.enabled")


@dataclass(frozen=True)
class FleetConfig:
    """A clinic's fleet: the interface joins the clinic's Zenoh router over mutual TLS (off: "")."""

    router: str = spec("", doc="the clinic router's tls/HOST:PORT (empty: no fleet)")
    certs_dir: str = spec(
        "certs", doc="the clinic's certificates: ca.pem, <robot name>.pem/.key, roles.toml (relative: to this file)"
    )

    def __post_init__(self) -> None:
        if self.router:
            _tls_endpoints((self.router,))


@dataclass(frozen=True)
class Ros2Config:
    """The robot on a ROS 2 graph, laid out as ROS 2's Zenoh middleware (rmw_zenoh) lays one
    out: its interface process publishes; nothing from ROS 2 is read (docs/ros2.md)."""

    enabled: bool = spec(False, doc="publish joint states, /tf, the URDF and diagnostics for ROS 2 (rmw_zenoh)")
    domain_id: int = spec(0, lo=0, hi=232, doc="the ROS domain (ROS_DOMAIN_ID)")
    namespace: str = spec("", doc="the node's namespace, e.g. /exo (empty: none)")
    node_name: str = spec("exoctld", doc="the node's name on the graph")
    joint_states_hz: float = spec(100.0, gt=0.0, hi=1000.0, doc="/joint_states (one per N cycles, N whole)")
    tf_hz: float = spec(50.0, gt=0.0, hi=1000.0, doc="/tf from the same joint angles")
    description_every_s: float = spec(1.0, gt=0.0, hi=60.0, doc="/robot_description again this often")

    def __post_init__(self) -> None:
        name = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # a ROS 2 name's part: it lands in Zenoh keys as it is
        if not name.fullmatch(self.node_name):
            raise ConfigError(f"ros2.node_name: {self.node_name!r} is no ROS 2 node name (letters, digits, _)")
        ns = self.namespace
        if ns and not (ns.startswith("/") and all(name.fullmatch(p) for p in ns[1:].split("/"))):
            raise ConfigError(f"ros2.namespace: {ns!r} is no ROS 2 namespace (empty, or /a/b)")


@dataclass(frozen=True)
class TorqueCalibration:
    """One joint's reported torque against the torque its motor applied (joint side):
    reported = report_factor · applied + report_offset_nm; the host takes it off."""

    report_factor: float = spec(1.0, gt=0.05, hi=20.0, doc="the torque a reply reports per N·m applied")
    report_offset_nm: float = spec(0.0, lo=-10.0, hi=10.0, doc="what a reply reports with nothing applied")
    fitted: str = spec("", doc="when and from what record it was fitted (exoctl calibrate torque)")


@dataclass(frozen=True)
class CalibrationConfig:
    torque: dict[str, TorqueCalibration] = spec(
        factory=dict, doc="per joint (hip, knee; left_hip, ...): written by `exoctl calibrate torque`"
    )


@dataclass(frozen=True)
class ExoConfig:
    robot: RobotConfig = spec(factory=RobotConfig)
    model: ModelConfig = spec(factory=ModelConfig)
    gait: GaitConfig = spec(factory=GaitConfig, on_reload="live")
    observer: ObserverConfig = spec(factory=ObserverConfig)
    sheso: ShesoGains = spec(factory=ShesoGains)
    eso: EsoGains = spec(factory=EsoGains)
    admittance: AdmittanceParams = spec(factory=AdmittanceParams, on_reload="live")
    controller: ControllerConfig = spec(factory=ControllerConfig)
    asmc: AsmcParams = spec(factory=AsmcParams, on_reload="live")
    smc: SmcParams = spec(factory=SmcParams)
    sim: SimConfig = spec(factory=SimConfig, on_reload="unread")  # the offline simulator's, not exoctld's
    loop: LoopConfig = spec(factory=LoopConfig)
    bus: BusConfig = spec(factory=BusConfig)
    motor_models: str = spec("motor_models.toml", doc="table of motor models (relative: to this file)")
    motors: tuple[MotorConfig, ...] = spec((MotorConfig("hip", 1), MotorConfig("knee", 2)))
    legs: tuple[LegConfig, ...] = spec((), doc="two or more legs, each with its motors and bus (none: one leg)")
    safety: SafetyConfig = spec(factory=SafetyConfig, on_reload="live")  # the new envelope of live sets
    stop: StopConfig = spec(factory=StopConfig)
    interface: InterfaceConfig = spec(factory=InterfaceConfig)
    telemetry: TelemetryConfig = spec(factory=TelemetryConfig)
    remote: RemoteConfig = spec(factory=RemoteConfig)
    fleet: FleetConfig = spec(factory=FleetConfig)
    ros2: Ros2Config = spec(factory=Ros2Config)
    friction: Friction = spec(factory=Friction)
    calibration: CalibrationConfig = spec(factory=CalibrationConfig)
    # Filled by load_config, not read from the file:
    path: str = spec("", doc="(set on load)", on_reload="unread")
    paths: tuple[str, ...] = spec((), doc="(set on load: every file read, in order)", on_reload="unread")
    motor_limits: dict[str, MotorLimits] = spec(factory=dict, doc="(set on load)")

    def __post_init__(self) -> None:
        check_motors(self.motors)
        names = [leg.name for leg in self.legs]
        if len(self.legs) == 1:
            raise ConfigError(
                "legs: one [[legs]] entry; a one-leg robot uses [[motors]] and [bus] (its joints: hip, knee)"
            )
        if len(set(names)) != len(names):
            raise ConfigError(f"legs: names must differ, got {names}")
        for leg in self.legs:
            if leg.params and leg.params not in self.model.sets:
                have = ", ".join(sorted(self.model.sets))
                raise ConfigError(f"legs ({leg.name}).params: no set named {leg.params!r} (have: {have})")
        check_buses(self.robot_legs())

    def robot_legs(self) -> tuple[Leg, ...]:
        """The legs with every default filled in; the one-leg robot's single leg is named ""."""
        s = self.safety
        if not self.legs:
            return (Leg("", self.motors, self.bus, self.model.params, 0.0, s.position_min_rad, s.position_max_rad),)
        return tuple(
            Leg(
                leg.name,
                leg.motors,
                leg.bus or self.bus,
                leg.params or self.model.params,
                leg.phase_offset,
                leg.position_min_rad or s.position_min_rad,
                leg.position_max_rad or s.position_max_rad,
            )
            for leg in self.legs
        )

    def leg_config(self, leg: Leg) -> ExoConfig:
        """One leg's view of the robot's config: a one-leg config of its motors, bus, link set,
        gait phase and limits (what each leg's control core runs on)."""
        if not self.legs:
            return self
        return replace(
            self,
            motors=leg.motors,
            legs=(),
            bus=leg.bus,
            model=replace(self.model, params=leg.params),
            gait=replace(self.gait, phase_offset=leg.phase_offset),
            safety=replace(self.safety, position_min_rad=leg.position_min_rad, position_max_rad=leg.position_max_rad),
            motor_limits={m.joint: self.motor_limits[f"{leg.name}_{m.joint}"] for m in leg.motors},
            calibration=CalibrationConfig(
                {j: cal for name, cal in self.calibration.torque.items() for j in JOINTS if name == f"{leg.name}_{j}"}
            ),
        )

    def torque_scale(self) -> dict[str, tuple[float, float]]:
        """A one-leg config's drivers' calibrated torque scale: joint → (factor, offset N·m)."""
        return {j: (c.report_factor, c.report_offset_nm) for j, c in self.calibration.torque.items()}

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Every joint's name in every output, leg by leg (hip, knee on a one-leg robot)."""
        return tuple(j for leg in self.robot_legs() for j in leg.joints)

    def motor(self, joint: str) -> MotorConfig:
        return next(m for m in self.motors if m.joint == joint)

    def resolve(self, name: str) -> Path:
        """A file named in the config, relative to the config file's folder."""
        p = Path(name)
        if p.is_absolute() or not self.path:
            return p
        return Path(self.path).parent / p


def load_motor_models(path: str | os.PathLike[str]) -> dict[str, MotorLimits]:
    table = read_toml(path)
    try:
        return check_value(dict[str, MotorLimits], table, Path(path).name)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def motor_limits_for(
    motors: tuple[MotorConfig, ...] | list[MotorConfig], models_path: Path, where: str
) -> dict[str, MotorLimits]:
    """Each joint's motor limits from the motor-model table; every model must be in it."""
    models = load_motor_models(models_path)
    for m in motors:
        if m.model not in models:
            raise ConfigError(
                f"{where}: motors ({m.joint}).model: {m.model!r} is not in "
                f"{models_path.name} (have: {', '.join(sorted(models))})"
            )
    return {m.joint: models[m.model] for m in motors}


def load_config(path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> ExoConfig:
    """Read and validate `config/exo.toml` (and the motor-model table it names).

    A list of files is read in order, each overriding the keys it sets (a site's or a
    machine's overrides on top of the shipped file); relative file names resolve
    against the first file's folder.
    """
    paths = [path] if isinstance(path, (str, os.PathLike)) else list(path)
    table = layer_files(paths, reserved=("path", "paths", "motor_limits"), supersedes=(("legs", "motors"),))
    where = " + ".join(str(p) for p in paths)
    try:
        cfg = build(ExoConfig, table)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    cfg = replace(cfg, path=str(paths[0]))
    for load in bus_loads(cfg.robot_legs(), cfg.loop.period_us):
        if not load.fits:
            raise ConfigError(f"{where}: {load.refusal()}")
    unknown = sorted(set(cfg.calibration.torque) - set(cfg.joint_names))
    if unknown:
        raise ConfigError(
            f"{where}: calibration.torque: {', '.join(unknown)} is no joint of this robot "
            f"(have: {', '.join(cfg.joint_names)})"
        )
    limits = motor_limits_for(cfg.motors, cfg.resolve(cfg.motor_models), where)
    for leg in cfg.legs:
        own = motor_limits_for(leg.motors, cfg.resolve(cfg.motor_models), f"{where}: legs ({leg.name})")
        limits.update({f"{leg.name}_{joint}": lim for joint, lim in own.items()})
        for j, joint in enumerate(JOINTS):
            if cfg.safety.torque_max_nm[j] > own[joint].t_max_nm:
                raise ConfigError(
                    f"{where}: safety.torque_max_nm[{j}]: {cfg.safety.torque_max_nm[j]} exceeds the "
                    f"{leg.name}_{joint} motor's range (±{own[joint].t_max_nm} N·m)"
                )
    for j, joint in enumerate(JOINTS):
        if cfg.safety.torque_max_nm[j] > limits[joint].t_max_nm:
            raise ConfigError(
                f"{where}: safety.torque_max_nm[{j}]: {cfg.safety.torque_max_nm[j]} exceeds "
                f"the {joint} motor's range (±{limits[joint].t_max_nm} N·m)"
            )
        if cfg.safety.damping_nms_per_rad[j] > limits[joint].kd_max:
            raise ConfigError(
                f"{where}: safety.damping_nms_per_rad[{j}]: {cfg.safety.damping_nms_per_rad[j]} "
                f"exceeds the {joint} motor's kd range (0..{limits[joint].kd_max} N·m·s/rad)"
            )
    return replace(cfg, motor_limits=limits, paths=tuple(str(p) for p in paths))


def default_config_path() -> Path:
    """$EXOCTL_CONFIG, ./config/exo.toml, or the shipped exo.toml."""
    return find_config("exo.toml", "EXOCTL_CONFIG")
