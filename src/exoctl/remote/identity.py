"""The daemon's own signature on its answers, so that no other process can answer for it.

On loopback any local user can join the daemon's Zenoh mesh and declare a queryable on
`exo/<robot>/cmd/estop`; Zenoh gives a querier no identity of the replier that such a
peer cannot choose. So the interface process makes an Ed25519 key at each launch, writes
its public half to `<identity_dir>/<robot>.pub` (a folder only its owner may write), and
signs every reply over what the client asked:

    "exoctl-reply/1" NUL nonce NUL key NUL sha256(query payload) NUL reply payload

The client sends a fresh 16-byte nonce in the query's attachment and takes only a reply
whose signature checks against that file: an impostor's answer, a replayed one, or the
daemon's answer to another question is ignored (and counted).
"""

from __future__ import annotations

import hashlib
import os
import stat
import tempfile
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from exoctl.core.errors import UsageError

NONCE_BYTES = 16
SIGNATURE_BYTES = 64
MAGIC = b"exoctl-reply/1"
DEFAULT_DIR = "/run/exoctl"


class IdentityError(UsageError):
    """The daemon's key cannot be written or trusted (one line)."""


def signed_message(nonce: bytes, key: str, query_payload: bytes, reply_payload: bytes) -> bytes:
    return b"\0".join((MAGIC, nonce, key.encode(), hashlib.sha256(query_payload).digest(), reply_payload))


def key_path(folder: Path, robot: str) -> Path:
    return folder / f"{robot}.pub"


def candidate_dirs(configured: Path) -> list[Path]:
    """Where the key is: the configured folder; for the shipped default (/run/exoctl, which
    only root or systemd's RuntimeDirectory= can make) also this user's runtime folder."""
    if str(configured) != DEFAULT_DIR:
        return [configured]
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    own = Path(runtime) / "exoctl" if runtime else Path(tempfile.gettempdir()) / f"exoctl-{os.geteuid()}"
    return [configured, own]


def _check_folder(folder: Path) -> None:
    """Refuse a folder that someone else could write (they could swap the key in it)."""
    st = folder.stat()
    if st.st_uid not in (0, os.geteuid()) or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise IdentityError(
            f"{folder}: writable by others (mode {stat.S_IMODE(st.st_mode):o}, owner uid {st.st_uid}): "
            "the daemon's key cannot be trusted there"
        )


def ensure_folder(folder: Path) -> None:
    """The key's folder, made readable by every local tool if it is new; refused if others may write it."""
    try:
        if not folder.exists():
            folder.mkdir(parents=True, exist_ok=True)
            os.chmod(folder, 0o755)  # the daemon's umask is 077: its clients must read the key
        _check_folder(folder)
    except OSError as exc:
        raise IdentityError(f"interface.identity_dir: {folder}: {exc.strerror or exc}") from None


class DaemonKey:
    """The interface process's signing key, made anew at each launch."""

    def __init__(self) -> None:
        self._key = Ed25519PrivateKey.generate()
        self.public_bytes = self._key.public_key().public_bytes_raw()

    def sign(self, nonce: bytes, key: str, query_payload: bytes, reply_payload: bytes) -> bytes:
        return self._key.sign(signed_message(nonce, key, query_payload, reply_payload))

    def publish(self, folder: Path, robot: str) -> Path:
        """Write the public key (hex) for the clients, atomically, never through a link."""
        ensure_folder(folder)
        try:
            path = key_path(folder, robot)
            tmp = folder / f".{robot}.pub.{os.getpid()}"
            tmp.unlink(missing_ok=True)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
            with os.fdopen(fd, "w") as f:
                f.write(self.public_bytes.hex() + "\n")
            os.chmod(tmp, 0o644)  # readable by every local tool, whatever the umask
            os.replace(tmp, path)
        except OSError as exc:
            raise IdentityError(
                f"interface.identity_dir: cannot write the daemon's key in {folder}: {exc.strerror or exc}"
            ) from None
        return path


def writable_dir(configured: Path) -> Path:
    """The first candidate folder this process can make and write (IdentityError if none)."""
    problems = []
    for folder in candidate_dirs(configured):
        try:
            ensure_folder(folder)
        except IdentityError as exc:
            problems.append(str(exc))
            continue
        if os.access(folder, os.W_OK):
            return folder
        problems.append(f"interface.identity_dir: {folder} is not writable by this user")
    raise IdentityError("; ".join(problems))


class TrustedKey:
    """A client's copy of the daemon's public key, from the first candidate folder that
    holds one and is trusted (identity_dir, candidate_dirs)."""

    def __init__(self, folder: Path, robot: str) -> None:
        self.keys = [_KeyFile(key_path(d, robot)) for d in candidate_dirs(folder)]

    @property
    def problem(self) -> str | None:
        problems = [k.problem for k in self.keys if k.problem]
        return problems[0] if len(problems) == len(self.keys) else None

    def verify(self, signature: bytes, nonce: bytes, key: str, query_payload: bytes, reply_payload: bytes) -> bool:
        return any(k.verify(signature, nonce, key, query_payload, reply_payload) for k in self.keys)


class _KeyFile:
    """One key file, re-read when it changes (a restarted interface process makes a new key)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._seen: tuple[int, int] | None = None
        self._key: Ed25519PublicKey | None = None
        self.problem: str | None = None

    def load(self) -> Ed25519PublicKey | None:
        try:
            st = os.stat(self.path, follow_symlinks=False)
        except OSError:
            self._key, self._seen = None, None
            self.problem = f"no daemon key at {self.path} (is exoctld running with this config?)"
            return None
        if (st.st_ino, st.st_mtime_ns) == self._seen and self._key is not None:
            return self._key
        self._key, self._seen = None, (st.st_ino, st.st_mtime_ns)
        try:
            if not stat.S_ISREG(st.st_mode):
                raise IdentityError(f"{self.path}: not a regular file")
            if st.st_uid not in (0, os.geteuid()) or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
                raise IdentityError(f"{self.path}: writable by others: not trusted")
            _check_folder(self.path.parent)
            raw = bytes.fromhex(self.path.read_text().strip())
            self._key = Ed25519PublicKey.from_public_bytes(raw)
            self.problem = None
        except (IdentityError, OSError, ValueError) as exc:
            self.problem = f"daemon key {self.path} not trusted: {exc}"
        return self._key

    def verify(self, signature: bytes, nonce: bytes, key: str, query_payload: bytes, reply_payload: bytes) -> bool:
        pub = self.load()
        if pub is None or len(signature) != SIGNATURE_BYTES:
            return False
        try:
            pub.verify(signature, signed_message(nonce, key, query_payload, reply_payload))
            return True
        except InvalidSignature:
            return False
