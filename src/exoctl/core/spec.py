"""Typed, validated configuration tables from TOML-like dicts.

A config section is a frozen dataclass whose fields carry a `spec(...)` metadata:
type, range and choices. `build(cls, table, path)` turns a dict into the dataclass,
refusing unknown keys, wrong types and out-of-range values with the key's path
(`admittance.kd[1]: must be > 0, got -5`). Used for the config files and for live
parameter sets alike, so both validate the same way.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar

from exoctl.core.errors import UsageError

T = TypeVar("T")


class ConfigError(UsageError):
    """A configuration value that cannot be used; the message names the key."""

    MAX_CHARS = 500  # a hostile value's repr must not make the one line a page

    def __init__(self, message: str, code: int | None = None) -> None:
        one_line = " ".join(str(message).split("\n"))
        if len(one_line) > self.MAX_CHARS:
            one_line = one_line[: self.MAX_CHARS - 1] + "…"
        super().__init__(one_line, code)


@dataclass(frozen=True)
class Spec:
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[Any, ...] | None = None
    length: int | None = None
    doc: str = ""
    on_reload: str = "restart"  # a config section on SIGHUP: "restart" (needs one), "live", "unread"


ON_RELOAD = ("restart", "live", "unread")


def spec(
    default: Any = dataclasses.MISSING,
    *,
    lo: float | None = None,
    hi: float | None = None,
    gt: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    length: int | None = None,
    doc: str = "",
    factory: Any = None,
    on_reload: str = "restart",
) -> Any:
    """A dataclass field with validation metadata (gt/lt: open bounds, lo/hi: closed) and, for a
    section of the daemon's config, what a SIGHUP does with a change to it (`on_reload`)."""
    if on_reload not in ON_RELOAD:
        raise ValueError(f"on_reload must be one of {ON_RELOAD}, got {on_reload!r}")
    meta = {
        "spec": Spec(
            lo=gt if gt is not None else lo,
            hi=lt if lt is not None else hi,
            lo_open=gt is not None,
            hi_open=lt is not None,
            choices=choices,
            length=length,
            doc=doc,
            on_reload=on_reload,
        )
    }
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    if isinstance(default, (list, dict)):
        value = default
        return field(default_factory=lambda: type(value)(value), metadata=meta)
    return field(default=default, metadata=meta)


def _fmt(path: str, msg: str) -> ConfigError:
    return ConfigError(f"{path}: {msg}")


def _check_number(value: Any, path: str, kind: type, sp: Spec) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fmt(
            path, f"expected a {'whole number' if kind is int else 'number'}, got {type(value).__name__} {value!r}"
        )
    if kind is int and not isinstance(value, int):
        if not (isinstance(value, float) and value.is_integer()):
            raise _fmt(path, f"expected a whole number, got {value!r}")
        value = int(value)
    if kind is float:
        try:
            value = float(value)
        except OverflowError:  # a whole number of hundreds of digits
            raise _fmt(path, f"out of range: a number of {len(str(abs(int(value))))} digits") from None
        if not math.isfinite(value):
            raise _fmt(path, f"must be finite, got {value!r}")
    if sp.lo is not None and (value <= sp.lo if sp.lo_open else value < sp.lo):
        raise _fmt(path, f"must be {'>' if sp.lo_open else '>='} {sp.lo:g}, got {value!r}")
    if sp.hi is not None and (value >= sp.hi if sp.hi_open else value > sp.hi):
        raise _fmt(path, f"must be {'<' if sp.hi_open else '<='} {sp.hi:g}, got {value!r}")
    if sp.choices is not None and value not in sp.choices:
        raise _fmt(path, f"must be one of {', '.join(map(str, sp.choices))}, got {value!r}")
    return value


def check_value(tp: Any, value: Any, path: str, sp: Spec = Spec()) -> Any:
    """Validate one value against a type annotation and a Spec; return it normalised."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return check_value(inner[0], value, path, sp)
    if tp is float or tp is int:
        return _check_number(value, path, tp, sp)
    if tp is bool:
        if not isinstance(value, bool):
            raise _fmt(path, f"expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _fmt(path, f"expected a string, got {type(value).__name__} {value!r}")
        if sp.choices is not None and value not in sp.choices:
            raise _fmt(path, f"must be one of {', '.join(map(str, sp.choices))}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _fmt(
                path, f"expected a list of {len(args) if args[-1] is not Ellipsis else 'some'} values, got {value!r}"
            )
        if args and args[-1] is Ellipsis:
            item_specs = [args[0]] * len(value)
        else:
            item_specs = list(args)
            if len(value) != len(item_specs):
                raise _fmt(path, f"expected {len(item_specs)} values (hip, knee), got {len(value)}")
        item_spec = dataclasses.replace(sp, length=None)
        return tuple(check_value(t, v, f"{path}[{i}]", item_spec) for i, (t, v) in enumerate(zip(item_specs, value)))
    if origin is dict:
        if not isinstance(value, dict):
            raise _fmt(path, f"expected a table, got {value!r}")
        key_t, val_t = args
        return {k: check_value(val_t, v, f"{path}.{k}") for k, v in value.items()}
    if origin is list:
        if not isinstance(value, list):
            raise _fmt(path, f"expected a list, got {value!r}")
        out = [check_value(args[0], v, f"{path}[{i}]", sp) for i, v in enumerate(value)]
        if sp.length is not None and len(out) != sp.length:
            raise _fmt(path, f"expected {sp.length} entries, got {len(out)}")
        return out
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        return build(tp, value, path)
    if tp is Any:
        return value
    raise TypeError(f"{path}: unsupported config type {tp!r}")


def build(cls: type[T], table: Any, path: str = "") -> T:
    """The dataclass `cls` from `table`, every field validated; unknown keys refused."""
    where = path or "(top level)"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(table) - names)
    if unknown:
        prefix = f"{path}." if path else ""
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        key_path = f"{path}.{f.name}" if path else f.name
        if f.name in table:
            kwargs[f.name] = check_value(hints[f.name], table[f.name], key_path, f.metadata.get("spec", Spec()))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key_path}: missing (required)")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{where}: {exc}") from None


def to_table(obj: Any) -> Any:
    """A dataclass (nested) as plain dicts / lists (for status, params and logs)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_table(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_table(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_table(v) for k, v in obj.items()}
    return obj
