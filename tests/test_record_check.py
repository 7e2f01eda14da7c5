"""The tests' record checker (support/schemas.check_record): it asks jsonschema once per shape
of message, so a message unlike any validated before on its topic, or one whose stamp is wrong,
must still fail it however far into the record it comes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from support.schemas import check_record, compared_numbers

from exoctl.record.schemas import STAMP, STAMP_NS, arr, obj, scalar

SCHEMA = obj(
    {
        "v": scalar("integer", const=2),
        "stamp_ns": STAMP_NS,
        "stamp": STAMP,
        "seq": scalar("integer"),
        "mode": scalar("string", enum=["idle", "active"]),
        "level": {"oneOf": [{"title": "info", "const": 2}, {"title": "warning", "const": 3}]},
        "q_rad": arr(scalar("number", nullable=True), minItems=2, maxItems=2),
    },
    ("v", "stamp_ns", "seq", "mode"),
    title="test.Row",
)


def message(k: int, **change: Any) -> dict[str, Any]:
    ns = 1_766_000_000_000_000_000 + k * 1_000_000
    m = {
        "v": 2,
        "stamp_ns": ns,
        "stamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
        "seq": k,
        "mode": "active" if k % 2 else "idle",
        "level": 2,
        "q_rad": [0.1 * k, None if k == 3 else -0.2],
    }
    m.update(change)
    return m


def write(path: Path, messages: list[dict[str, Any]]) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("test.Row", "jsonschema", json.dumps(SCHEMA).encode())
        cid = w.register_channel("/test/row", "json", sid)
        for m in messages:
            w.add_message(cid, m["stamp_ns"], json.dumps(m).encode(), m["stamp_ns"])
        w.finish()
    return path


def test_a_record_of_valid_messages_passes_with_its_counts(tmp_path: Path) -> None:
    assert check_record(write(tmp_path / "ok.mcap", [message(k) for k in range(200)])) == {"/test/row": 200}


BAD = {
    "an enum string it does not name": {"mode": "sprint"},
    "another const number": {"v": 3},
    "a oneOf const it does not name": {"level": 5},
    "a fraction where an integer goes": {"seq": 7.5},
    "a string where a number goes": {"q_rad": [0.1, "0.2"]},
    "a list too long": {"q_rad": [0.1, 0.2, 0.3]},
    "a key the schema does not declare": {"extra": 1},
    "a stamp that is not its stamp_ns": {"stamp": {"sec": 1, "nsec": 0}},
}


@pytest.mark.parametrize("change", BAD.values(), ids=list(BAD))
def test_a_bad_message_late_in_a_record_fails_it(tmp_path: Path, change: dict[str, Any]) -> None:
    messages = [message(k) for k in range(200)]
    messages[150] = message(150, **change)  # after 150 of the same shape were validated
    with pytest.raises(AssertionError):
        check_record(write(tmp_path / "bad.mcap", messages))


def test_a_schema_with_a_keyword_no_shape_decides_is_checked_message_by_message() -> None:
    assert compared_numbers(SCHEMA) == frozenset({2, 3})
    assert compared_numbers(obj({"x": scalar("number", minimum=0.0)})) is None
