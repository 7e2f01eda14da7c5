"""Sessions a killed daemon never closed, summarised from their records and indexed.

`python -m exoctl.app.recover FOLDER --index FILE --pages DIR` (exoctld's interface runs it as
a child at its start): every exoctld*.mcap in FOLDER but --exclude whose session began and
never ended is summarised from its cycle rows (the same meter as live), marked `recovered`,
filed in the index and given its page.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from exoctl.app.summary import write_summary
from exoctl.record.index import SqliteIndex
from exoctl.record.score import load_session
from exoctl.record.sessions import open_sessions, sessions_of, store_summary


def recover(folder: Path, index: SqliteIndex, pages: Path, period_s: float, robot: str, exclude: Path | None) -> int:
    """The sessions indexed now."""
    done = 0
    for path in sorted(folder.glob("exoctld*.mcap")):
        if exclude is not None and path.resolve() == exclude.resolve():
            continue
        try:
            wanted = {i for i in open_sessions(path) if not index.has(i)}
            if not wanted:
                continue
            found = sessions_of(load_session([path]), None, period_s, str(path), robot)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"exoctl-recover: {path}: {exc}", file=sys.stderr)
            continue
        for summary in found:
            if summary["id"] in wanted:
                summary["recovered"] = True
                data = store_summary(index, pages, summary)
                write_summary(summary, data.parent)
                print(f"exoctl-recover: session {summary['id']} indexed from {path}", file=sys.stderr)
                done += 1
    return done


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="exoctl-recover", description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--index", required=True)
    ap.add_argument("--pages", required=True)
    ap.add_argument("--period", type=float, default=0.001)
    ap.add_argument("--robot", default="")
    ap.add_argument("--exclude")
    ap.add_argument("--nice", type=int, default=0)
    a = ap.parse_args(argv)
    if a.nice:
        os.nice(a.nice)
    os.umask(0o077)
    index = SqliteIndex(a.index)
    try:
        recover(Path(a.folder), index, Path(a.pages), a.period, a.robot, Path(a.exclude) if a.exclude else None)
    finally:
        index.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
