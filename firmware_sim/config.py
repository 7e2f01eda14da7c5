"""`config/motorsim.toml`: the emulated drivers, the leg they move, the patient, faults."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from exoctl.config.files import find_config, layer_files, parse_assignments, set_dotted
from exoctl.config.settings import motor_limits_for
from exoctl.core.model import NAMED_PARAMS, LegModel, LinkParams
from exoctl.core.patient import SCENARIOS, make_patient
from exoctl.core.spec import ConfigError, build, spec
from exoctl.core.vocabulary import Pair
from exoctl.wire.protocol import MotorConfig, MotorLimits, check_motors
from exoctl.wire.selection import BusConfig

from .plant import EndStops


@dataclass(frozen=True)
class DriverConfig:
    timeout_ms: float = spec(25.0, gt=0.0, hi=10000.0, doc="no command this long → zero torque")
    reply_bytes: int = spec(8, choices=(6, 8), doc="6: MIT reference firmware; 8: + temperature, error")
    ambient_c: float = spec(30.0, lo=-20.0, hi=80.0)
    thermal_time_constant_s: float = spec(120.0, gt=0.0, hi=1e5)
    thermal_c_per_nm2: float = spec(0.05, lo=0.0, hi=100.0, doc="steady temperature rise per N·m²")
    over_temperature_c: float = spec(90.0, gt=0.0, hi=200.0)
    # How real drivers differ from the exact twin (config/motorsim-real-drivers.toml names the sources)
    report_factor: float = spec(
        1.0, gt=0.0, hi=10.0, doc="the torque a reply reports per N·m the driver applies (1: exact)"
    )
    report_offset_nm: float = spec(0.0, lo=-5.0, hi=5.0, doc="added to the torque a reply reports")
    temperature_offset_c: int = spec(0, lo=-100, hi=100, doc="added to the temperature byte (sent: T + this)")
    zero_silence_s: float = spec(
        0.0, lo=0.0, hi=5.0, doc="after a set-zero frame, no reply to any frame for this long (0: none)"
    )
    replies_out_of_motor_mode: bool = spec(
        True, doc="false: out of motor mode a driver answers only the enter frame (it replies once in it)"
    )
    drop_late_replies_ms: float = spec(
        0.0,
        lo=0.0,
        hi=10000.0,
        doc="0: off. Else a reply this much later than its frame's arrival "
        "(this process was paused) is not sent: a real driver would have "
        "answered at once, and a reply from the past misleads the host",
    )
    hold_through_host_gaps_ms: float = spec(
        0.0,
        lo=0.0,
        hi=10000.0,
        doc="0: off. Else, while a driver is enabled, a gap in the "
        "host's frames longer than this (the daemon was paused) "
        "is taken out of the plant's time, up to timeout_ms (then "
        "the host is gone and the watchdog acts)",
    )
    skip_own_pauses_ms: float = spec(
        0.0,
        lo=0.0,
        hi=10000.0,
        doc="0: off. Else a pause of this process longer than this, with "
        "no frame arriving in it, is taken out of the plant's time (the "
        "whole host paused: see config/shared-host-motorsim.toml)",
    )
    replay_own_pauses_max_ms: float = spec(
        0.0,
        lo=0.0,
        hi=10000.0,
        doc="0: a pause of this process in which frames arrived is always replayed (the leg "
        "moves under them at their arrival times). Else such a pause longer than this is taken "
        "out of the plant's time too: the frames of it were computed without the replies this "
        "process did not send, which no real driver would have withheld",
    )


@dataclass(frozen=True)
class PlantConfig:
    params: str = spec("exo", doc="a built-in link set (exo, winter) unless `link` is given")
    link: LinkParams | None = spec(None, doc="inline link parameters (override `params`)")
    mass_factor: float = spec(1.0, gt=0.0, hi=10.0, doc="mismatch against the daemon's model")
    length_factor: float = spec(1.0, gt=0.0, hi=10.0)
    viscous_nms_per_rad: Pair = spec((0.0, 0.0), lo=0.0, hi=100.0)
    coulomb_nm: Pair = spec((0.0, 0.0), lo=0.0, hi=100.0)
    stiction_nm: Pair = spec((0.0, 0.0), lo=0.0, hi=100.0, doc="breakaway torque (≥ coulomb)")
    stick_velocity_radps: float = spec(1e-3, gt=0.0, hi=1.0)
    q0_rad: Pair = spec((0.0, 0.0), lo=-3.2, hi=3.2, doc="initial pose (default: hanging)")
    dq0_radps: Pair = spec((0.0, 0.0), lo=-50.0, hi=50.0)
    support_until_motor_mode: bool = spec(
        False, doc="the leg rests on a support at q0 until the host enters motor mode (a raised start pose stays put)"
    )
    hip_range_rad: Pair = spec((-0.8, 1.6), lo=-3.2, hi=3.2, doc="the hip's mechanical end stops")
    knee_range_rad: Pair = spec((-0.6, 2.0), lo=-3.2, hi=3.2, doc="the knee's mechanical end stops")
    end_stop_stiffness_nm_per_rad: float = spec(2000.0, lo=0.0, hi=1e5)
    end_stop_damping_nms_per_rad: float = spec(20.0, lo=0.0, hi=1e4)
    plant_dt_s: float = spec(
        1e-4, gt=0.0, hi=1e-3, doc="RK4 step: 0.1 ms; up to 1 ms where a host cannot integrate at 10 kHz"
    )

    def __post_init__(self) -> None:
        for name in ("hip_range_rad", "knee_range_rad"):
            lo, hi = getattr(self, name)
            if lo >= hi:
                raise ConfigError(f"plant.{name}: the low stop must be below the high one, got [{lo}, {hi}]")
        if self.link is None and self.params not in NAMED_PARAMS:
            raise ConfigError(f"plant.params: no built-in set {self.params!r} (have: {', '.join(NAMED_PARAMS)})")

    def end_stops(self) -> EndStops:
        return EndStops(
            (self.hip_range_rad[0], self.knee_range_rad[0]),
            (self.hip_range_rad[1], self.knee_range_rad[1]),
            self.end_stop_stiffness_nm_per_rad,
            self.end_stop_damping_nms_per_rad,
        )

    def link_params(self) -> LinkParams:
        base = self.link or NAMED_PARAMS[self.params]
        if self.mass_factor == 1.0 and self.length_factor == 1.0:
            return base
        return base.scaled(self.mass_factor, self.length_factor)


@dataclass(frozen=True)
class PatientConfig:
    scenario: str = spec("none", doc=f"one of {', '.join(SCENARIOS)}")
    seed: int = spec(0, lo=0, hi=2**32 - 1)
    options: dict[str, Any] = spec(factory=dict, doc="the scenario's own keywords")

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS[:-1] and not self.scenario.startswith("csv:"):
            raise ConfigError(f"patient.scenario: {self.scenario!r} is not one of {', '.join(SCENARIOS)}")
        try:  # the scenario built once with its options: a bad one is this line, not a traceback at start
            make_patient(self.scenario, self.seed, self.options, LegModel(NAMED_PARAMS["exo"]))
        except (TypeError, ValueError, OSError) as exc:
            raise ConfigError(f"patient.options: {self.scenario}: {exc}") from None


@dataclass(frozen=True)
class ErrorFault:
    motor: int = spec(lo=1, hi=127)
    code: int = spec(lo=1, hi=255)
    at_s: float = spec(0.0, lo=0.0)
    until_s: float = spec(math.inf, lo=0.0)


@dataclass(frozen=True)
class RestartFault:
    """A driver restarts (brown-out, power cycle, its watchdog): back in its power-on state."""

    motor: int = spec(lo=1, hi=127)
    at_s: float = spec(0.0, lo=0.0, doc="session time")
    gap_ms: float = spec(0.0, lo=0.0, hi=60000.0, doc="silent this long while it boots (0: answers at once)")


@dataclass(frozen=True)
class FaultConfig:
    seed: int = spec(1, lo=0, hi=2**32 - 1)
    drop_fraction: float = spec(0.0, lo=0.0, hi=1.0, doc="replies dropped at random")
    delay_ms: float = spec(0.0, lo=0.0, hi=1000.0, doc="replies sent this late")
    silent: tuple[tuple[float, float], ...] = spec((), lo=0.0, doc="[[start_s, end_s], ...]: deaf and mute")
    errors: tuple[ErrorFault, ...] = spec(())
    error_disables: bool = spec(True, doc="a driver reporting an error applies no torque")
    die_at_s: float = spec(math.inf, gt=0.0, doc="the process dies (no clean stop) at this session time")
    signal_silence_s: float = spec(1.0, gt=0.0, hi=3600.0, doc="SIGUSR1: go silent this long")
    signal_error_code: int = spec(2, lo=1, hi=255, doc="SIGUSR2: toggle this error code on all motors")
    restarts: tuple[RestartFault, ...] = spec(())
    signal_restart_motor: int = spec(2, lo=1, hi=127, doc="SIGRTMIN: this driver restarts")
    signal_restart_gap_ms: float = spec(0.0, lo=0.0, hi=60000.0, doc="SIGRTMIN: silent this long meanwhile")
    bus_off: tuple[tuple[float, float], ...] = spec(
        (),
        lo=0.0,
        doc="[[start_s, end_s], ...] (SocketCAN): the bus goes off, as the kernel reports it: an error frame "
        "(bus-off), no frame either way, then one (restarted)",
    )
    signal_bus_off_ms: float = spec(300.0, gt=0.0, hi=60000.0, doc="SIGRTMIN+1 (SocketCAN): the bus off this long")


@dataclass(frozen=True)
class TruthConfig:
    file: str = spec("", doc="MCAP of the true τ_ext, q, q̇ (--truth overrides)")
    rate_hz: float = spec(1000.0, gt=0.0, hi=10000.0)
    zenoh: bool = spec(False, doc="also publish exo/<robot>/sim/truth")
    zenoh_config: str = spec("zenoh.json5")
    robot: str = spec("leg1")


@dataclass(frozen=True)
class RealtimeConfig:
    sched_fifo: bool = spec(True, doc="SCHED_FIFO for the emulator's loop (warns once and goes on without it)")
    priority: int = spec(70, lo=1, hi=99, doc="below exoctld's loop (80): the daemon's cycle comes first")
    cpu_affinity: tuple[int, ...] = spec((), lo=0, hi=1023)
    mlockall: bool = spec(False)
    idle_wake_ms: float = spec(
        1.0, lo=1.0, hi=20.0, doc="with no frame due, wake this often to advance the leg (exact either way)"
    )


@dataclass(frozen=True)
class MotorsimConfig:
    motor_models: str = spec("motor_models.toml")
    bus: BusConfig = spec(factory=BusConfig)
    motors: tuple[MotorConfig, ...] = spec((MotorConfig("hip", 1), MotorConfig("knee", 2)))
    driver: DriverConfig = spec(factory=DriverConfig)
    plant: PlantConfig = spec(factory=PlantConfig)
    patient: PatientConfig = spec(factory=PatientConfig)
    faults: FaultConfig = spec(factory=FaultConfig)
    truth: TruthConfig = spec(factory=TruthConfig)
    realtime: RealtimeConfig = spec(factory=RealtimeConfig)
    path: str = spec("", doc="(set on load)")
    motor_limits: dict[str, MotorLimits] = spec(factory=dict, doc="(set on load)")

    def __post_init__(self) -> None:
        check_motors(self.motors)
        for j in range(2):
            if self.plant.stiction_nm[j] and self.plant.stiction_nm[j] < self.plant.coulomb_nm[j]:
                raise ConfigError(f"plant.stiction_nm[{j}]: must be at least coulomb_nm[{j}]")


def default_motorsim_config() -> Path:
    """$EXO_MOTORSIM_CONFIG, ./config/motorsim.toml, or the shipped motorsim.toml."""
    return find_config("motorsim.toml", "EXO_MOTORSIM_CONFIG")


def load_motorsim_config(path: str | list[str], overrides: list[str] | None = None) -> MotorsimConfig:
    """Read and validate the emulator's config (files layered in order), then apply
    command-line overrides (`section.key=value`)."""
    paths = [path] if isinstance(path, str) else list(path)
    table = layer_files(paths, reserved=("path", "motor_limits"))
    path = paths[0]
    try:
        set_dotted(table, parse_assignments(overrides or []))
    except ConfigError as exc:
        raise ConfigError(f"--set {exc}") from None
    try:
        cfg = build(MotorsimConfig, table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    models_path = Path(cfg.motor_models)
    if not models_path.is_absolute():
        models_path = Path(path).parent / models_path
    return replace(cfg, path=str(path), motor_limits=motor_limits_for(cfg.motors, models_path, str(path)))
