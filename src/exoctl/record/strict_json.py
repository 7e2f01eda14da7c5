"""Strict JSON for everything exoctl publishes and records (telemetry, status, events,
parameters, answers, records): a non-finite number goes out as `null` (each schema says
where that can happen), never as `NaN` / `Infinity`, which Foxglove and every strict JSON
reader drop. orjson: maintained, and ~5× faster than json.dumps on a status."""

from __future__ import annotations

from typing import Any

import orjson

_OPTIONS = orjson.OPT_NON_STR_KEYS | orjson.OPT_SERIALIZE_NUMPY


def _default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, set | frozenset):
        return sorted(obj)
    if hasattr(obj, "__fspath__"):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps(obj: Any) -> bytes:
    """obj as strict JSON (UTF-8); TypeError on what JSON cannot hold."""
    return orjson.dumps(obj, default=_default, option=_OPTIONS)


def loads(data: bytes | str) -> Any:
    """Strict JSON in (NaN / Infinity refused: ValueError)."""
    return orjson.loads(data)
