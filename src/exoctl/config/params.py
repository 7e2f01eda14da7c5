"""Live parameters: what an operator may change while a patient walks, and the rules.

Keys (values in JSON): `admittance.md|bd|kd` [hip, knee] > 0; `gait.speed` (the paper gait's
cadence factor), `gait.speed_kmh` (the normal gait's walking speed), `gait.amplitude` (range of
motion); `mode` ("active" | "passive");
`asmc.phi|lam|mu|sigma|kmax_nm` [hip, knee] > 0; `safety.position_min_rad|
position_max_rad|velocity_max_radps|torque_max_nm|tracking_error_max_rad` [hip, knee].

Every value is checked (type, finite, range, positive-definiteness of the diagonal
matrices); a set is all-or-nothing. Safety limits may be tightened, and loosened back
only as far as the config file allows: the file (the lab's) is the envelope.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from exoctl.config import files
from exoctl.config.settings import ExoConfig, GaitConfig, SafetyConfig
from exoctl.core.admittance import AdmittanceParams
from exoctl.core.control import AsmcParams
from exoctl.core.spec import ConfigError, Spec, check_value

MAX_SET_BYTES = 8192


class ParamError(ConfigError):
    """A refused parameter set (one line, bounded: which key, why)."""


PAIR_KEYS = {
    "admittance.md": ("admittance", "md"),
    "admittance.bd": ("admittance", "bd"),
    "admittance.kd": ("admittance", "kd"),
    "asmc.phi": ("asmc", "phi"),
    "asmc.lam": ("asmc", "lam"),
    "asmc.mu": ("asmc", "mu"),
    "asmc.sigma": ("asmc", "sigma"),
    "asmc.kmax_nm": ("asmc", "kmax_nm"),
    "safety.position_min_rad": ("safety", "position_min_rad"),
    "safety.position_max_rad": ("safety", "position_max_rad"),
    "safety.velocity_max_radps": ("safety", "velocity_max_radps"),
    "safety.torque_max_nm": ("safety", "torque_max_nm"),
    "safety.tracking_error_max_rad": ("safety", "tracking_error_max_rad"),
}
SCALAR_KEYS = {
    "gait.speed": ("gait", "speed"),
    "gait.speed_kmh": ("gait", "speed_kmh"),
    "gait.amplitude": ("gait", "amplitude"),
}
# the speed that moves each kind of gait; a set of the other kind's is refused (it would not act)
SPEED_KEY_OF_KIND = {"paper": "gait.speed", "normal": "gait.speed_kmh"}
READ_ONLY_KEYS = {"gait.kind": ("gait", "kind")}  # shown with the rest, changed by the config file and a restart
KEYS = tuple(sorted([*PAIR_KEYS, *SCALAR_KEYS, *READ_ONLY_KEYS, "mode"]))
# the [gait] fields a live set or a reload applies; a reload that changes another says it needs a restart
LIVE_GAIT_FIELDS = tuple(name for section, name in SCALAR_KEYS.values() if section == "gait")


@dataclass(frozen=True)
class LiveParams:
    """The parameters a live set may change, as the loop applies them all or nothing."""

    admittance: AdmittanceParams
    asmc: AsmcParams
    gait: GaitConfig
    safety: SafetyConfig
    mode: str = "active"

    @classmethod
    def from_config(cls, cfg: ExoConfig, mode: str = "active") -> LiveParams:
        return cls(cfg.admittance, cfg.asmc, cfg.gait, cfg.safety, mode)

    def get(self, key: str) -> Any:
        if key == "mode":
            return self.mode
        section, name = PAIR_KEYS.get(key) or SCALAR_KEYS.get(key) or READ_ONLY_KEYS[key]
        value = getattr(getattr(self, section), name)
        return list(value) if isinstance(value, tuple) else value

    def as_dict(self) -> dict[str, Any]:
        return {k: self.get(k) for k in KEYS}


def _spec_of(section_obj: Any, name: str) -> tuple[Any, Spec]:
    import typing

    f = next(f for f in dataclasses.fields(section_obj) if f.name == name)
    return typing.get_type_hints(type(section_obj))[name], f.metadata.get("spec", Spec())


def apply_changes(current: LiveParams, changes: Mapping[str, Any], envelope: SafetyConfig) -> LiveParams:
    """The new parameters, or ParamError naming the first bad key (nothing changes)."""
    if not isinstance(changes, Mapping) or not changes:
        raise ParamError("expected a non-empty object of key: value")
    sections: dict[str, dict[str, Any]] = {"admittance": {}, "asmc": {}, "gait": {}, "safety": {}}
    mode = current.mode
    for key, value in changes.items():
        if key in READ_ONLY_KEYS:
            raise ParamError(f"{key}: not live (the config file's, a restart changes it)")
        if not isinstance(key, str) or (key not in PAIR_KEYS and key not in SCALAR_KEYS and key != "mode"):
            raise ParamError(f"{key}: unknown parameter (known: {', '.join(KEYS)})")
        if key in SPEED_KEY_OF_KIND.values() and key != SPEED_KEY_OF_KIND[current.gait.kind]:
            raise ParamError(
                f"{key}: the {current.gait.kind} gait's speed is {SPEED_KEY_OF_KIND[current.gait.kind]} (gait.kind)"
            )
        if key == "mode":
            if value not in ("active", "passive"):
                raise ParamError(f'mode: must be "active" or "passive", got {value!r}')
            mode = value
            continue
        section, name = PAIR_KEYS.get(key) or SCALAR_KEYS[key]
        obj = getattr(current, section)
        tp, sp = _spec_of(obj, name)
        if key in PAIR_KEYS:
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                raise ParamError(f"{key}: expected [hip, knee], two numbers, got {value!r}")
            tp = tuple[float, float]
        try:
            sections[section][name] = check_value(tp, value, key, sp)
        except ConfigError as exc:
            raise ParamError(str(exc)) from None
    try:
        new = LiveParams(
            admittance=replace(current.admittance, **sections["admittance"])
            if sections["admittance"]
            else current.admittance,
            asmc=replace(current.asmc, **sections["asmc"]) if sections["asmc"] else current.asmc,
            gait=replace(current.gait, **sections["gait"]) if sections["gait"] else current.gait,
            safety=replace(current.safety, **sections["safety"]) if sections["safety"] else current.safety,
            mode=mode,
        )
    except (ValueError, ConfigError) as exc:
        raise ParamError(str(exc)) from None
    _check_envelope(new.safety, envelope)
    return new


def _check_envelope(s: SafetyConfig, env: SafetyConfig) -> None:
    for j, joint in enumerate(("hip", "knee")):
        checks = (
            (
                "safety.position_min_rad",
                s.position_min_rad[j] >= env.position_min_rad[j],
                env.position_min_rad[j],
                ">=",
            ),
            (
                "safety.position_max_rad",
                s.position_max_rad[j] <= env.position_max_rad[j],
                env.position_max_rad[j],
                "<=",
            ),
            (
                "safety.velocity_max_radps",
                s.velocity_max_radps[j] <= env.velocity_max_radps[j],
                env.velocity_max_radps[j],
                "<=",
            ),
            ("safety.torque_max_nm", s.torque_max_nm[j] <= env.torque_max_nm[j], env.torque_max_nm[j], "<="),
            (
                "safety.tracking_error_max_rad",
                s.tracking_error_max_rad[j] <= env.tracking_error_max_rad[j],
                env.tracking_error_max_rad[j],
                "<=",
            ),
        )
        for key, ok, bound, rel in checks:
            if not ok:
                raise ParamError(f"{key}[{j}]: {joint} must stay {rel} {bound:g}, the config file's limit")


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """`key=value` words of the CLI (files.parse_assignments), as a ParamError."""
    try:
        changes = files.parse_assignments(items)
    except ConfigError as exc:
        raise ParamError(str(exc)) from None
    for key, value in changes.items():  # strict JSON carries no NaN or infinity: say so here, not as a parse error
        for j, x in enumerate(value if isinstance(value, list) else [value]):
            if isinstance(x, float) and not math.isfinite(x):
                where = f"{key}[{j}]" if isinstance(value, list) else key
                raise ParamError(f"{where}: must be finite, got {x!r}")
    return changes
