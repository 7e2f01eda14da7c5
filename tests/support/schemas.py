"""Checking messages against the channels' schemas (src/exoctl/record/schemas.py): a
jsonschema validator that takes `null` where a field says `nullable`, and the keys a
message carries that its schema does not declare. The jsonschema package is a test extra."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any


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
