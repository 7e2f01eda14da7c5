"""Checking messages against the channels' schemas (src/exoctl/record/schemas.py): a
jsonschema validator that takes `null` where a field says `nullable`, and the keys a
message carries that its schema does not declare. The jsonschema package is a test extra."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from exoctl.record.schemas import JSON_SAFE_INT, loadable_problems
from exoctl.record.strict_json import loads


def validator(schema: dict[str, Any]) -> Any:
    """A jsonschema validator of this schema that takes `null` where a field says `nullable`."""
    import jsonschema

    base = jsonschema.Draft202012Validator
    type_check = base.VALIDATORS["type"]
    enum_check = base.VALIDATORS["enum"]

    def nullable_type(v: Any, types: Any, instance: Any, sch: dict[str, Any]) -> Iterator[Any]:
        if instance is None and sch.get("nullable"):
            return iter(())
        return type_check(v, types, instance, sch)

    def nullable_enum(v: Any, enums: Any, instance: Any, sch: dict[str, Any]) -> Iterator[Any]:
        if instance is None and sch.get("nullable"):
            return iter(())
        return enum_check(v, enums, instance, sch)

    cls = jsonschema.validators.extend(base, {"type": nullable_type, "enum": nullable_enum})
    return cls(schema)


def undeclared(message: Any, schema: dict[str, Any], path: str = "") -> list[str]:
    """Keys a message carries that its schema does not declare (Foxglove would not offer them)."""
    out: list[str] = []
    if isinstance(message, dict) and schema.get("type") == "object":
        props = schema.get("properties", {})
        for k, v in message.items():
            at = f"{path}.{k}" if path else k
            if k not in props:
                out.append(at)
            else:
                out += undeclared(v, props[k], at)
    elif isinstance(message, list) and schema.get("type") == "array":
        for v in message[:1]:
            out += undeclared(v, schema.get("items", {}), f"{path}[]")
    return out


def check_record(path: Path) -> dict[str, int]:
    """Every message strict JSON, valid against its channel's schema, every key declared,
    every integer one JavaScript holds (stamp_ns with an exact `stamp` beside it);
    every schema loadable. Returns the messages per topic."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    checks: dict[str, tuple[Any, dict[str, Any]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in checks:
                sch = loads(schema.data)
                assert loadable_problems(sch) == [], (channel.topic, loadable_problems(sch))
                checks[channel.topic] = (validator(sch), sch)
            check, sch = checks[channel.topic]
            body = loads(message.data)
            errors = [e.message for e in check.iter_errors(body)]
            assert not errors, (channel.topic, errors[:3])
            assert undeclared(body, sch) == [], (channel.topic, undeclared(body, sch))
            for where, value in big_ints(body):
                assert where.endswith("stamp_ns") and "stamp" in body, (channel.topic, where, value)
                assert body["stamp"]["sec"] * 10**9 + body["stamp"]["nsec"] == value
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def big_ints(x: Any, path: str = "") -> list[tuple[str, int]]:
    if isinstance(x, bool):
        return []
    if isinstance(x, int):
        return [(path, x)] if abs(x) > JSON_SAFE_INT else []
    if isinstance(x, dict):
        return [b for k, v in x.items() for b in big_ints(v, f"{path}.{k}")]
    if isinstance(x, list):
        return [b for v in x for b in big_ints(v, f"{path}[]")]
    return []
