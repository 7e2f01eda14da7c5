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


def check_record(path: Path, per_shape: bool = True) -> dict[str, int]:
    """Every message strict JSON, valid against its channel's schema, every key declared,
    every integer one JavaScript holds (stamp_ns with an exact `stamp` beside it);
    every schema loadable. Returns the messages per topic.

    A message of the same shape as one already validated on its topic (shape_of: the same
    keys, lists, strings, booleans and nulls, the numbers of the same kind) is valid the same
    way: jsonschema is then not asked again (it costs ~0.5 ms a message, 18 s for a 17 s
    record). Its stamps are still checked, each message. per_shape=False asks jsonschema of
    every message (bench/bench_record_check.py times both)."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    checks: dict[str, tuple[Any, dict[str, Any], frozenset[float] | None, set[Any]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in checks:
                sch = loads(schema.data)
                assert loadable_problems(sch) == [], (channel.topic, loadable_problems(sch))
                keep_numbers = compared_numbers(sch) if per_shape else None
                checks[channel.topic] = (validator(sch), sch, keep_numbers, set())
            check, sch, keep, seen = checks[channel.topic]
            body = loads(message.data)
            big: list[int] = []
            shape = shape_of(body, keep, big) if keep is not None else None
            if shape is None or shape not in seen:
                errors = [e.message for e in check.iter_errors(body)]
                assert not errors, (channel.topic, errors[:3])
                assert undeclared(body, sch) == [], (channel.topic, undeclared(body, sch))
                found = big_ints(body)
                for where, _ in found:
                    assert where.endswith("stamp_ns") and "stamp" in body, (channel.topic, where)
                big = [v for _, v in found]
                if shape is not None:
                    seen.add(shape)
            for value in big:
                assert body["stamp"]["sec"] * 10**9 + body["stamp"]["nsec"] == value, (channel.topic, value)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


# The keywords a shape decides: a schema with any other (minimum, pattern, ...) is validated message by message.
SHAPE_KEYWORDS = {"type", "properties", "required", "items", "minItems", "maxItems", "nullable", "enum", "const"}
SHAPE_KEYWORDS |= {"oneOf", "title", "description", "$schema", "$id"}


def compared_numbers(schema: Any) -> frozenset[float] | None:
    """The numbers a schema compares values with (its const and enum numbers), or None where it
    uses a keyword a message's shape does not decide."""
    found: set[float] = set()

    def walk(node: Any) -> bool:
        if isinstance(node, list):
            return all(walk(n) for n in node)
        if not isinstance(node, dict):
            return True
        if not set(node) <= SHAPE_KEYWORDS:
            return False
        for v in [node.get("const"), *node.get("enum", ())]:
            if isinstance(v, int | float) and not isinstance(v, bool):
                found.add(v)
        return all(walk(v) for v in node.get("properties", {}).values()) and all(
            walk(node[k]) for k in ("items", "oneOf") if k in node
        )

    return frozenset(found) if walk(schema) else None


def shape_of(x: Any, keep: frozenset[float], big: list[int]) -> Any:
    """What of a message its schema can judge: keys, lists, strings, booleans and nulls as they
    are; a number as its kind (an integer, a float with or without a fraction), or as itself
    where the schema compares with it; an integer beyond 2^53 as such (its value in `big`)."""
    if x is None or isinstance(x, bool | str):
        return x
    if isinstance(x, int):
        if abs(x) > JSON_SAFE_INT:
            big.append(x)
            return "<big int>"
        return x if x in keep else "<int>"
    if isinstance(x, float):
        return x if x in keep else ("<float>", x.is_integer())
    if isinstance(x, list):
        return ("<list>", *(shape_of(v, keep, big) for v in x))
    if isinstance(x, dict):
        return ("<object>", *((k, shape_of(v, keep, big)) for k, v in x.items()))
    return ("<other>", repr(x))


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
