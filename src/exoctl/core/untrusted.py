"""Input from outside the daemon (a Zenoh query, a console message), read defensively.

Every way in parses through `parse_object`: a bounded size, strict JSON (no NaN or
Infinity), bounded nesting and element count, and whole numbers JavaScript and a
float can hold. Whatever it refuses is one line of `BadInput`; nothing else escapes.
"""

from __future__ import annotations

import json
import re
from typing import Any

from exoctl.core.errors import UsageError

MAX_DEPTH = 16
MAX_ITEMS = 4096
MAX_INT = 2**53  # beyond this a JSON reader in a browser loses digits, and no parameter is that large
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069]")


class BadInput(UsageError):
    """A payload refused before anything looked at its meaning (one line)."""


def _no_constant(name: str) -> Any:
    raise BadInput(f"{name} is not JSON (a number must be finite)")


def _check_shape(value: Any) -> None:
    """Depth, element count and integer size, walked without recursion."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    items = 0
    while stack:
        v, depth = stack.pop()
        if isinstance(v, dict | list):
            if depth > MAX_DEPTH:
                raise BadInput(f"nested deeper than {MAX_DEPTH} levels")
            children = v.values() if isinstance(v, dict) else v
            items += len(v)
            if items > MAX_ITEMS:
                raise BadInput(f"more than {MAX_ITEMS} elements")
            stack.extend((c, depth + 1) for c in children)
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > MAX_INT:
            raise BadInput(f"a whole number of {len(str(abs(v)))} digits (at most 2^53)")


def parse_object(payload: bytes | str, max_bytes: int) -> dict[str, Any]:
    """The JSON object in payload, or BadInput."""
    size = len(payload)
    if size > max_bytes:
        raise BadInput(f"payload of {size} bytes refused (at most {max_bytes})")
    try:
        if isinstance(payload, bytes):
            payload = payload.decode("utf-8")
        value = json.loads(payload, parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise BadInput("not UTF-8") from None
    except RecursionError:
        raise BadInput(f"nested deeper than {MAX_DEPTH} levels") from None
    except ValueError as exc:  # JSONDecodeError, and Python's limit on digits in a number
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BadInput(f"malformed JSON: {msg[:160]}") from None
    if not isinstance(value, dict):
        raise BadInput(f"expected a JSON object, got {type(value).__name__}")
    _check_shape(value)
    return value


def clean_text(value: Any, limit: int = 100) -> str:
    """A caller-supplied name for a log line: no control or bidi characters, bounded."""
    if not isinstance(value, str):
        return ""
    return _CONTROL.sub("", value)[:limit].strip()


ROBOT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,40}")  # a robot's name: a key's chunk, a file's name
PATIENT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{1,31}")


def patient_id(value: Any) -> str:
    """A pseudonymous patient ID (P001, ward3-017): 2–32 letters, digits, '-' or '_', with at
    least one digit, so that a name ("anna", "Anna Smith") is refused and never stored."""
    if not isinstance(value, str):
        raise BadInput(f"patient: expected a pseudonymous ID such as P001, got {type(value).__name__}")
    if not PATIENT_ID.fullmatch(value) or not any(ch.isdigit() for ch in value):
        shown = clean_text(value, 40)
        raise BadInput(
            f"patient: {shown!r} is not a pseudonymous ID (2-32 letters, digits, - or _, with a digit; no names)"
        )
    return value


def patient_arg(value: str) -> str:
    """patient_id for argparse (`type=`): a bad ID is a usage error on one line."""
    import argparse

    try:
        return patient_id(value)
    except BadInput as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
