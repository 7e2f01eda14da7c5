"""A cycle row as the loop writes one, made up for a record a test or a bench needs."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from exoctl.record.records import MODES, RowLayout

T0_NS = 1_766_000_000_000_000_000


def made_row(lay: RowLayout, k: int, mode: str, value: Callable[[int, int], float]) -> tuple[Any, ...]:
    """Cycle k's row at 1 kHz from T0_NS: its mode, every flag set, temperatures 31 °C, each
    float field's i-th value value(k, i)."""
    v: list[Any] = []
    for f in lay.fields:
        if f.name == "mode":
            v.append(MODES.index(mode))
        elif f.name == "stop_phase":
            v.append(0)
        elif f.code in "?B":
            v += [1] * f.count
        elif f.code == "h":
            v += [31] * f.count
        else:
            v += [value(k, i) for i in range(f.count)]
    v[lay.index["seq"]], v[lay.index["t_s"]], v[lay.index["stamp_ns"]] = k, k * 1e-3, T0_NS + k * 1_000_000
    return tuple(v)
