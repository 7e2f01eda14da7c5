"""The therapist's record: patient IDs, the session index, its pages and CSV (no daemon here;
tests/test_daemon.py walks real sessions into it)."""

from __future__ import annotations

import csv
import io
import json
import sqlite3
import stat
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, exe

from exoctl.app.summary import page, write_summary
from exoctl.app.trend import sessions_csv, write_progress
from exoctl.core.gait import PAPER_HIP
from exoctl.core.strides import SessionMeter
from exoctl.core.untrusted import BadInput, patient_id
from exoctl.record.index import SCHEMA_VERSION, SessionIndexError, SqliteIndex
from exoctl.record.sessions import begin_record, summary_of

GOOD_IDS = ("P001", "ward3-017", "S_12", "42")
BAD_IDS = ("anna", "Anna Smith", "P 001", "P001\n", "", "x", "P" * 40 + "1", "<script>1", "Zoë1", 17, ["P001"])


@pytest.mark.parametrize("value", GOOD_IDS)
def test_a_pseudonymous_id_is_taken(value) -> None:
    assert patient_id(value) == value


@pytest.mark.parametrize("value", BAD_IDS, ids=repr)
def test_a_name_or_anything_else_is_refused_in_one_line(value) -> None:
    with pytest.raises(BadInput) as e:
        patient_id(value)
    assert "\n" not in str(e.value) and "pseudonymous" in str(e.value)


def summary(patient: str, walked_cycles: float, work: float, started_ns: int, operator: str = "[local] t") -> dict:
    """A real meter's summary over a synthetic walk: τ̂ = work-shaped, q̇ = 1."""
    m = SessionMeter(("hip", "knee"), 0.01)
    t = np.arange(0.0, walked_cycles * PAPER_HIP.cycle_s, 0.01)
    for x in t:
        c = x / PAPER_HIP.cycle_s
        q = 0.3 * np.sin(2 * np.pi * c)
        m.add(float(x), True, True, (c, c), (q, q), (q, q), (q, q), (1.0, 1.0), (work, -work))
    b = begin_record(f"leg1-{started_ns}", patient, operator, "leg1", started_ns, {}, "exo.toml")
    return summary_of(m, b, started_ns + int(t[-1] * 1e9), "rec.mcap")


def test_the_index_is_owner_only_versioned_and_keeps_one_row_per_session(tmp_path) -> None:
    path = tmp_path / "logs" / "sessions.sqlite"
    idx = SqliteIndex(path)
    a = summary("P001", 1.5, 0.2, 1_800_000_000_000_000_000)
    b = summary("P002", 2.2, 0.1, 1_800_000_100_000_000_000)
    assert idx.add(a) and idx.add(b)
    assert not idx.add(a)  # a recovered session indexed twice is one row
    assert [s["id"] for s in idx.sessions("P001")] == [a["id"]]
    assert len(idx.sessions()) == 2
    idx.close()
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0] == str(SCHEMA_VERSION)
    names = {r[0] for r in db.execute("SELECT name FROM pragma_table_info('sessions')")}
    assert "patient" in names and not any("name" in n for n in names)  # an ID, never a name column
    db.execute("UPDATE meta SET value='99' WHERE key='schema_version'")
    db.commit()
    db.close()
    with pytest.raises(SessionIndexError, match="newer"):
        SqliteIndex(path)


def test_a_broken_index_file_is_one_line(tmp_path) -> None:
    path = tmp_path / "sessions.sqlite"
    path.write_bytes(b"this is not a database" * 100)
    with pytest.raises(SessionIndexError) as e:
        SqliteIndex(path).sessions()
    assert "\n" not in str(e.value)


def test_the_summary_page_escapes_what_it_shows(tmp_path) -> None:
    s = summary("P001", 1.2, 0.3, 1_800_000_000_000_000_000, operator='[local] <img src=x onerror="alert(1)">')
    html = page(s, ["participation.png"])
    assert "<img src=x" not in html and "&lt;img src=x" in html
    assert "default-src 'none'" in html  # no script runs on it, whatever a field holds
    path = write_summary(s, tmp_path / "page")
    assert (tmp_path / "page" / "participation.png").stat().st_size > 5000
    assert "+" in path.read_text() and "Steps (gait cycles)" in path.read_text()


def test_the_trend_page_and_csv_of_three_sessions(tmp_path) -> None:
    rows = [summary("P001", 1.2 + k, 0.1 * (k + 1), 1_800_000_000_000_000_000 + k * 86_400 * 10**9) for k in range(3)]
    write_progress("P001", rows, tmp_path)
    for name in ("walk_time", "steps", "cadence", "rom", "participation"):
        assert (tmp_path / f"trend-{name}.png").stat().st_size > 5000
    assert "Progress of patient P001" in (tmp_path / "progress.html").read_text()
    table = list(csv.DictReader(io.StringIO(sessions_csv(rows))))
    assert [int(r["steps"]) for r in table] == [1, 2, 3]
    works = [float(r["participation_j_hip"]) for r in table]
    assert works == sorted(works) and works[0] > 0  # more work each week: the trend the page draws


def test_exoctl_sessions_progress_and_export_from_an_index(tmp_path) -> None:
    idx = SqliteIndex(tmp_path / "sessions.sqlite")
    for k in range(2):
        idx.add(summary("P001", 1.3, 0.2, 1_800_000_000_000_000_000 + k * 10**12))
    idx.add(summary("P002", 1.3, 0.2, 1_800_000_000_000_000_000))
    idx.close()
    base = [exe("exoctl"), "--config", str(CONFIG)]
    ix = ["--index", str(tmp_path / "sessions.sqlite")]
    r = subprocess.run([*base, "sessions", "--patient", "P001", "--json", *ix], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert len(rows) == 2 and all(x["steps"] == 1 and x["patient"] == "P001" for x in rows)
    out = tmp_path / "P001.csv"
    r = subprocess.run([*base, "sessions", "--export", "P001", "--out", str(out), *ix], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    assert len(list(csv.DictReader(out.open()))) == 2 and "P002" not in out.read_text()
    r = subprocess.run(
        [*base, "progress", "--patient", "P001", "--out", str(tmp_path / "p"), *ix], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "p" / "progress.html").exists() and (tmp_path / "p" / "trend-participation.png").exists()


@pytest.mark.parametrize(
    "args",
    [
        ("start", "--patient", "Anna Smith", "--connect", "tcp/127.0.0.1:9"),
        ("sessions", "--patient", "anna"),
        ("progress", "--patient", "a b", "--out", "OUT"),
        ("demo", "--patient", "<x>"),
    ],
    ids=lambda a: a[0],
)
def test_a_bad_patient_id_on_the_command_line_is_one_line_and_nothing_is_done(tmp_path, args) -> None:
    cmd = [exe("exoctl"), "--config", str(CONFIG), *[a.replace("OUT", str(tmp_path / "out")) for a in args]]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pseudonymous" in lines[0], r.stderr
    assert not list(Path(tmp_path).iterdir())  # no record, no index, no page


def test_sessions_without_an_index_says_where_it_looked(tmp_path) -> None:
    r = subprocess.run(
        [exe("exoctl"), "--config", str(CONFIG), "sessions", "--index", str(tmp_path / "none.sqlite")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1 and "no session index" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "none.sqlite").exists()
