"""The clinician's commands over the session index: `exoctl sessions` (list, --export CSV)
and `exoctl progress` (a patient's trend)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from exoctl.app.summary import DEG, fmt, when
from exoctl.config.settings import ExoConfig
from exoctl.core.errors import EXIT_OK, EXIT_USAGE, ExoError
from exoctl.record.index import INDEX_FILE, SqliteIndex
from exoctl.record.outputs import write_file


def default_index(cfg: ExoConfig) -> Path:
    """Where the config's daemon indexes its sessions: log_dir (relative: to the working directory)."""
    return Path(cfg.telemetry.log_dir) / INDEX_FILE


def _read(index: Path, patient: str | None) -> list[dict[str, Any]]:
    db = SqliteIndex(index, create=False)
    try:
        return db.sessions(patient)
    finally:
        db.close()


def _pair(values: Any, scale: float = 1.0, spec: str = ".1f") -> str:
    if not isinstance(values, list):
        return "—"
    return "/".join(fmt(v * scale if isinstance(v, (int, float)) else None, spec) for v in values)


def sessions(index: Path, patient: str | None, as_json: bool) -> int:
    rows = _read(index, patient)
    if as_json:
        print(json.dumps(rows, indent=2))
        return EXIT_OK
    if not rows:
        print(f"no sessions{' of ' + patient if patient else ''} in {index}")
        return EXIT_OK
    head: tuple[tuple[str, int, str], ...] = (
        ("started", 16, "<"),
        ("patient", 10, "<"),
        ("robot", 8, "<"),
        ("walk", 6, ">"),
        ("steps", 5, ">"),
    )
    head += ("cadence", 7, ">"), ("ROM °", 11, ">"), ("work J", 13, ">")
    print("  ".join(f"{h:{a}{w}}" for h, w, a in head) + "  id")
    for r in rows:
        print(
            f"{when(r.get('started_ns')):16}  {(r.get('patient') or '—'):10}  {str(r.get('robot')):8}  "
            f"{fmt(r.get('walk_time_s'), '.0f', ' s'):>6}  {r.get('steps', 0):>5}  "
            f"{fmt(r.get('cadence_per_min'), '.2f'):>7}  {_pair(r.get('rom_rad'), DEG):>11}  "
            f"{_pair(r.get('participation_j'), 1.0, '+.2f'):>13}  {r.get('id')}"
            + ("  (recovered)" if r.get("recovered") else "")
        )
    return EXIT_OK


def export(index: Path, patient: str, out: Path | None) -> int:
    from exoctl.app.trend import sessions_csv

    rows = _read(index, patient)
    if not rows:
        raise ExoError(f"no sessions of {patient} in {index}", EXIT_USAGE)
    text = sessions_csv(rows)
    if out is None:
        print(text, end="")
        return EXIT_OK
    write_file(out, text)  # a patient's: owner only, never through a link
    print(f"{len(rows)} sessions of {patient} in {out}")
    return EXIT_OK


def progress(index: Path, patient: str, out: Path, as_json: bool) -> int:
    from exoctl.app.trend import write_progress

    rows = _read(index, patient)
    if not rows:
        raise ExoError(f"no sessions of {patient} in {index}", EXIT_USAGE)
    page = write_progress(patient, rows, out)
    figures = sorted(p.name for p in out.glob("trend-*.png"))
    if as_json:
        print(json.dumps({"patient": patient, "sessions": len(rows), "page": str(page), "figures": figures}, indent=2))
    else:
        print(f"{len(rows)} sessions of {patient}: {page} and {len(figures)} figures")
    return EXIT_OK
