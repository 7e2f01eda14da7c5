"""Config files: reading, layering, `KEY=VALUE` assignments, and where the shipped
files are. Both processes (exoctld, exo-motorsim) and the CLI read their files here.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tomllib
from collections.abc import Iterable
from importlib import resources
from pathlib import Path
from typing import Any

from exoctl.core.spec import ConfigError

#: what the shipped config folder holds (copied out by `exoctl config init`)
SHIPPED_FILES = (
    "exo.toml",
    "motor_models.toml",
    "motorsim.toml",
    "shared-host.toml",
    "shared-host-motorsim.toml",
    "motorsim-real-drivers.toml",
    "bilateral.toml",
    "bilateral-one-bus.toml",
    "zenoh.json5",
    "exo.dbc",
    "exoctld.service",
)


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


def merge_tables(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    """`overlay` on top of `base`: tables merge key by key, anything else is replaced."""
    out = dict(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def layer_files(
    paths: Iterable[str | os.PathLike[str]],
    reserved: tuple[str, ...] = (),
    supersedes: tuple[tuple[str, str], ...] = (),
    _within: tuple[Path, ...] = (),
) -> dict[str, Any]:
    """The files read in order, each overriding the keys it sets; `reserved` keys
    (filled in on load) may appear in none of them. A file's `base = "FILE"` (relative to
    it) is read first, under it: an overlay that names what it overlays. (new, old) in
    `supersedes`: a file that sets `new` drops the `old` of the files under it, and may not
    set both."""
    table: dict[str, Any] = {}
    for p in paths:
        layer = read_toml(p)
        for key in reserved:
            if key in layer:
                raise ConfigError(f"{p}: {key}: unknown key")
        if "base" in layer:
            base = layer.pop("base")
            if not isinstance(base, str) or not base:
                raise ConfigError(f"{p}: base: expected a file name, got {base!r}")
            base_path = Path(p).parent / base
            here = Path(p).resolve()
            if base_path.resolve() in (*_within, here):
                raise ConfigError(f"{p}: base: {base} is based on {Path(p).name} again (a loop)")
            table = merge_tables(table, layer_files([base_path], reserved, supersedes, (*_within, here)))
        for new, old in supersedes:
            if new in layer:
                if old in layer:
                    raise ConfigError(f"{p}: {old}: not beside {new} (each of the {new} has its own)")
                table.pop(old, None)
        table = merge_tables(table, layer)
    return table


def parse_value(text: str) -> Any:
    """One value as typed on a command line: JSON, a list of numbers as `80,80`, or a word."""
    text = text.strip()
    try:
        value: Any = json.loads(text)
    except json.JSONDecodeError:
        if "," in text:
            try:
                value = [float(x) for x in text.split(",")]
            except ValueError:
                raise ConfigError(f"{text!r} is not a list of numbers") from None
        else:
            value = text
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"must be finite, got {text}")
    return value


def parse_assignments(items: Iterable[str]) -> dict[str, Any]:
    """`section.key=value` words (see parse_value), in order; a one-line ConfigError otherwise."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"{item!r}: expected KEY=VALUE (e.g. admittance.kd=80,80)")
        try:
            out[key] = parse_value(text)
        except ConfigError as exc:
            raise ConfigError(f"{key}: {exc}") from None
    return out


def set_dotted(table: dict[str, Any], assignments: dict[str, Any]) -> None:
    """Put `section.key` values into a TOML table (creating sections)."""
    for key, value in assignments.items():
        node = table
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{key}: {part} is not a table")
        node[parts[-1]] = value


def shipped_dir() -> Path:
    """The config files installed with the package (the repository's config/)."""
    return Path(str(resources.files("exoctl.shipped")))


def find_config(name: str, env_var: str) -> Path:
    """$env_var, ./config/NAME, or the shipped NAME: the file a program reads by default."""
    env = os.environ.get(env_var)
    if env:
        return Path(env)
    local = Path("config") / name
    if local.exists():
        return local
    return shipped_dir() / name


def init_dir(target: Path, force: bool = False) -> list[Path]:
    """Copy the shipped config files into `target` for editing; refuses to overwrite."""
    src = shipped_dir()
    target.mkdir(parents=True, exist_ok=True)
    clash = [n for n in SHIPPED_FILES if (target / n).exists()]
    if clash and not force:
        raise ConfigError(f"{target}: already has {', '.join(clash)} (--force to overwrite)")
    out = []
    for n in SHIPPED_FILES:
        shutil.copyfile(src / n, target / n)
        out.append(target / n)
    return out
