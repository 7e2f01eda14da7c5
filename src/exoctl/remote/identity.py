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

What it publishes (status, events, accepted sets) is signed under its own prefix, with the
sample's sequence number and wall-clock stamp (8 + 8 bytes, little-endian) in place of the
nonce; the attachment is the signature, then those 16 bytes:

    "exoctl-pub/1" NUL seal NUL key NUL the payload

(Were it the reply's form, a client could ask for the status with a nonce that reads as a
seal of any sequence, and publish the signed answer as a status every client would take.)

A subscriber takes a sample only under the key file there now (a new launch, a new key),
newer than every sample of that key it took, and stamped within `FRESH_S` of its own
clock: a recording replayed while the daemon runs, or once it is gone, is never believed.
The interface removes its key file when it ends, so a client can tell "no daemon" from "a
daemon that says nothing".
"""

from __future__ import annotations

import hashlib
import os
import stat
import struct
import tempfile
import threading
import time
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from exoctl.core.errors import UsageError

NONCE_BYTES = 16
SIGNATURE_BYTES = 64
SEAL = struct.Struct("<QQ")  # a publication's sequence number and stamp (ns since the epoch)
FRESH_S = 5.0  # a publication stamped further than this from the subscriber's clock is stale
REPLY_MAGIC = b"exoctl-reply/1"
PUBLICATION_MAGIC = b"exoctl-pub/1"
DEFAULT_DIR = "/run/exoctl"


class IdentityError(UsageError):
    """The daemon's key cannot be written or trusted (one line)."""


def signed_message(nonce: bytes, key: str, query_payload: bytes, reply_payload: bytes) -> bytes:
    return b"\0".join((REPLY_MAGIC, nonce, key.encode(), hashlib.sha256(query_payload).digest(), reply_payload))


def published_message(seal: bytes, key: str, payload: bytes) -> bytes:
    return b"\0".join((PUBLICATION_MAGIC, seal, key.encode(), payload))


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


def trusted_owners(daemon_user: str | None = None) -> frozenset[int]:
    """Whose key files a client believes: root's, its own, and those of the user the daemon
    is configured to run as (`[interface] daemon_user`: the shipped unit's User=exoctl)."""
    owners = {0, os.geteuid()}
    if daemon_user:
        import pwd

        try:
            owners.add(pwd.getpwnam(daemon_user).pw_uid)
        except KeyError:
            pass  # no such user here: the daemon runs as root or as the client
    return frozenset(owners)


def _check_folder(folder: Path, owners: frozenset[int] | None = None) -> os.stat_result:
    """Refuse a folder that someone else could write (they could swap the key in it), or a link."""
    st = os.stat(folder, follow_symlinks=False)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise IdentityError(f"{folder}: not a folder (a link?): the daemon's key cannot be trusted there")
    if st.st_uid not in (owners or frozenset({0, os.geteuid()})) or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise IdentityError(
            f"{folder}: writable by others (mode {stat.S_IMODE(st.st_mode):o}, owner uid {st.st_uid}): "
            "the daemon's key cannot be trusted there"
        )
    return st


def ensure_folder(folder: Path) -> None:
    """The key's folder, made readable by every local tool if it is new; refused if it is a
    link, or another's, or others may write it (never adopted: set interface.identity_dir)."""
    try:
        try:
            os.stat(folder, follow_symlinks=False)
        except FileNotFoundError:
            folder.parent.mkdir(parents=True, exist_ok=True)
            os.mkdir(folder, 0o700)  # ours alone while we check it, then readable by the clients
            os.chmod(folder, 0o755)  # the daemon's umask is 077: its clients must read the key
        st = _check_folder(folder)
        if st.st_uid != os.geteuid() and not os.access(folder, os.W_OK):
            raise IdentityError(
                f"interface.identity_dir: {folder} belongs to uid {st.st_uid}, not this user: "
                "not adopted (remove it, or set interface.identity_dir to a folder of the daemon's)"
            )
    except OSError as exc:
        raise IdentityError(f"interface.identity_dir: {folder}: {exc.strerror or exc}") from None


class DaemonKey:
    """The interface process's signing key, made anew at each launch."""

    def __init__(self) -> None:
        self._key = Ed25519PrivateKey.generate()
        self.public_bytes = self._key.public_key().public_bytes_raw()

        self.seq = 0
        self.path: Path | None = None
        self._seal_lock = threading.Lock()  # publishers on more than one thread: each sequence once

    def sign(self, nonce: bytes, key: str, query_payload: bytes, reply_payload: bytes) -> bytes:
        return self._key.sign(signed_message(nonce, key, query_payload, reply_payload))

    def seal(self, key: str, payload: bytes) -> bytes:
        """A publication's attachment: the signature over its sequence, stamp, key and payload,
        then the sequence and stamp (one thread publishes: the interface's)."""
        with self._seal_lock:
            self.seq += 1
            seal = SEAL.pack(self.seq, time.time_ns())
        return self._key.sign(published_message(seal, key, payload)) + seal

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
        self.path = path
        return path

    def withdraw(self) -> None:
        """Remove the key file if it is still this launch's (a successor's is left alone)."""
        if self.path is None:
            return
        try:
            if bytes.fromhex(self.path.read_text().strip()) == self.public_bytes:
                self.path.unlink()
        except (OSError, ValueError):
            pass
        self.path = None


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

    def __init__(self, folder: Path, robot: str, daemon_user: str | None = None) -> None:
        owners = trusted_owners(daemon_user)
        self.keys = [_KeyFile(key_path(d, robot), owners) for d in candidate_dirs(folder)]
        self._last: dict[tuple[bytes, str], int] = {}  # (the launch's key, the sample's key) -> its last sequence
        self.stale = 0  # publications signed, but replayed, out of order or out of date: dropped

    @property
    def present(self) -> bool:
        """A trusted key file is there now (else: no daemon of this robot runs)."""
        return any(k.load() is not None for k in self.keys)

    def verify_published(self, attachment: bytes, key: str, payload: bytes, now_ns: int | None = None) -> bool:
        """A publication of the daemon's running launch, newer than every one taken of this key,
        and fresh (identity.py); anything else is counted in `stale` when signed, and dropped."""
        if len(attachment) != SIGNATURE_BYTES + SEAL.size:
            return False
        signature, seal = attachment[:SIGNATURE_BYTES], attachment[SIGNATURE_BYTES:]
        for k in self.keys:
            if not k.verify_message(signature, published_message(seal, key, payload)):
                continue
            seq, stamp_ns = SEAL.unpack(seal)
            now_ns = time.time_ns() if now_ns is None else now_ns
            slot = (k.raw, key)
            if seq <= self._last.get(slot, 0) or abs(now_ns - stamp_ns) > FRESH_S * 1e9:
                self.stale += 1
                return False
            self._last[slot] = seq
            return True
        return False

    @property
    def problem(self) -> str | None:
        problems = [k.problem for k in self.keys if k.problem]
        return problems[0] if len(problems) == len(self.keys) else None

    def verify(self, signature: bytes, nonce: bytes, key: str, query_payload: bytes, reply_payload: bytes) -> bool:
        return any(k.verify(signature, nonce, key, query_payload, reply_payload) for k in self.keys)


class _KeyFile:
    """One key file, re-read when it changes (a restarted interface process makes a new key)."""

    def __init__(self, path: Path, owners: frozenset[int]) -> None:
        self.path = path
        self.owners = owners
        self._seen: tuple[int, int] | None = None
        self._key: Ed25519PublicKey | None = None
        self.raw = b""
        self.problem: str | None = None

    def load(self) -> Ed25519PublicKey | None:
        try:
            st = os.stat(self.path, follow_symlinks=False)
        except OSError:
            self._key, self._seen, self.raw = None, None, b""
            self.problem = f"no daemon key at {self.path} (is exoctld running with this config?)"
            return None
        if (st.st_ino, st.st_mtime_ns) == self._seen and self._key is not None:
            return self._key
        self._key, self._seen = None, (st.st_ino, st.st_mtime_ns)
        try:
            if not stat.S_ISREG(st.st_mode):
                raise IdentityError(f"{self.path}: not a regular file")
            if st.st_uid not in self.owners or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
                raise IdentityError(f"{self.path}: writable by others: not trusted")
            folder = _check_folder(self.path.parent, self.owners)
            if folder.st_uid not in (0, st.st_uid):  # the key's owner's folder, or root's
                raise IdentityError(f"{self.path.parent}: another user's folder: not trusted")
            raw = bytes.fromhex(self.path.read_text().strip())
            self._key = Ed25519PublicKey.from_public_bytes(raw)
            self.raw = raw
            self.problem = None
        except (IdentityError, OSError, ValueError) as exc:
            self.problem = f"daemon key {self.path} not trusted: {exc}"
        return self._key

    def verify(self, signature: bytes, nonce: bytes, key: str, query_payload: bytes, reply_payload: bytes) -> bool:
        return self.verify_message(signature, signed_message(nonce, key, query_payload, reply_payload))

    def verify_message(self, signature: bytes, message: bytes) -> bool:
        pub = self.load()
        if pub is None or len(signature) != SIGNATURE_BYTES:
            return False
        try:
            pub.verify(signature, message)
            return True
        except InvalidSignature:
            return False
