"""The session index: every session's summary, one row each, for `exoctl sessions` and
`exoctl progress`.

The embedded default is one SQLite file (Python's sqlite3, WAL, owner-only) beside the
records. Everything else speaks to `SessionIndex`, the three calls below, so a clinic
may put the index on a server database (PostgreSQL) by implementing them; nothing else
changes. Only the pseudonymous patient ID is stored, never a name.
"""

from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Protocol

from exoctl.core.errors import ExoError

SCHEMA_VERSION = 1
INDEX_FILE = "sessions.sqlite"

# What a row holds beside the summary's JSON (the columns a query filters or sorts on).
_COLUMNS = (
    "id",
    "patient",
    "robot",
    "operator",
    "started_ns",
    "ended_ns",
    "walk_time_s",
    "steps",
    "record",
    "recovered",
)

_INSERT = (
    f"INSERT OR IGNORE INTO sessions ({', '.join(_COLUMNS)}, summary) VALUES ({', '.join('?' * (len(_COLUMNS) + 1))})"
)


class SessionIndexError(ExoError):
    """The index cannot be read or written (one line)."""


class SessionIndex(Protocol):
    """Where session summaries go (SQLite here; a server database is the same three calls)."""

    def add(self, summary: dict[str, Any]) -> bool:
        """Store one session's summary (its "id" unique); False if it was there already."""
        ...

    def has(self, session_id: str) -> bool: ...

    def sessions(self, patient: str | None = None) -> list[dict[str, Any]]:
        """The summaries, oldest first; one patient's, or every one."""
        ...


class SqliteIndex:
    """The session index in one SQLite file (WAL: readers never wait on the writer)."""

    def __init__(self, path: str | os.PathLike[str], create: bool = True) -> None:
        self.path = Path(path)
        if not create and not self.path.exists():
            raise SessionIndexError(f"{self.path}: no session index here (a daemon writes it under its log_dir)")
        try:
            if create:
                self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
                os.fchmod(fd, 0o600)  # the patient's: the owner's alone, whatever the umask
                os.close(fd)
            self._db = sqlite3.connect(self.path, timeout=5.0, isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._migrate()
        except (sqlite3.Error, OSError) as exc:
            raise SessionIndexError(f"{self.path}: {exc}") from None
        for side in ("-wal", "-shm"):  # WAL's companions hold the same rows
            p = Path(f"{self.path}{side}")
            if p.exists():
                try:
                    os.chmod(p, 0o600)
                except OSError:
                    pass

    def _migrate(self) -> None:
        db = self._db
        db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        version = int(row[0]) if row else 0
        if version > SCHEMA_VERSION:
            raise SessionIndexError(
                f"{self.path}: schema version {version} is newer than this exoctl's ({SCHEMA_VERSION})"
            )
        if version < 1:
            db.execute(
                "CREATE TABLE IF NOT EXISTS sessions ("
                " id TEXT PRIMARY KEY, patient TEXT, robot TEXT NOT NULL, operator TEXT,"
                " started_ns INTEGER NOT NULL, ended_ns INTEGER, walk_time_s REAL, steps INTEGER,"
                " record TEXT, recovered INTEGER NOT NULL DEFAULT 0, summary TEXT NOT NULL)"
            )
            db.execute("CREATE INDEX IF NOT EXISTS sessions_patient ON sessions (patient, started_ns)")
            db.execute("INSERT OR REPLACE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))

    def add(self, summary: dict[str, Any]) -> bool:
        values = [summary.get(c) for c in _COLUMNS]
        values[_COLUMNS.index("recovered")] = int(bool(summary.get("recovered")))
        try:
            cur = self._db.execute(_INSERT, (*values, json.dumps(summary, allow_nan=False)))
        except (sqlite3.Error, ValueError) as exc:
            raise SessionIndexError(f"{self.path}: {exc}") from None
        return cur.rowcount == 1

    def has(self, session_id: str) -> bool:
        return self._db.execute("SELECT 1 FROM sessions WHERE id = ?", (session_id,)).fetchone() is not None

    def sessions(self, patient: str | None = None) -> list[dict[str, Any]]:
        try:
            if patient is None:
                rows: Iterable[tuple[str]] = self._db.execute("SELECT summary FROM sessions ORDER BY started_ns")
            else:
                rows = self._db.execute(
                    "SELECT summary FROM sessions WHERE patient = ? ORDER BY started_ns", (patient,)
                )
            return [json.loads(r[0]) for r in rows]
        except sqlite3.Error as exc:
            raise SessionIndexError(f"{self.path}: {exc}") from None

    def close(self) -> None:
        self._db.close()
