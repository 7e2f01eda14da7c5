"""Files the project writes for a user (figures, pages, metrics, exports, layouts): never
through a link planted in a shared folder, never half-written, at the mode the docs say.

Each is written into a fresh temporary file beside its path (O_CREAT|O_EXCL|O_NOFOLLOW:
nothing that was there is opened) and renamed over the path: a link planted at the path is
replaced, not followed, and its target untouched.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from exoctl.core.errors import UsageError

PRIVATE = 0o600  # patient data: the session's figures, pages, metrics, exports
SHARED = 0o644  # what describes the robot, not a patient: layouts, the URDF, a DBC


class OutputError(UsageError):
    """A file that cannot be written where asked (one line)."""


def write_file(path: str | Path, data: bytes | str, mode: int = PRIVATE) -> Path:
    """Write `data` to `path` whole, at `mode`, replacing (never following) what is there."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    folder = path.parent
    tmp = folder / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    try:
        if path.is_dir() and not path.is_symlink():
            raise OutputError(f"{path}: is a folder")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, mode)
        try:
            os.fchmod(fd, mode)  # whatever the umask
            view = memoryview(raw)
            while view:
                view = view[os.write(fd, view) :]
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OutputError:
        raise
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    return path
