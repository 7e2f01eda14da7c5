"""MCAP logs: JSON messages with JSON Schemas (Foxglove reads them), written by a
background thread from a bounded queue, and a reader that survives a truncated file.

The producer never waits on the disk: `log()` (one record) or `log_many()` (a batch: one
hand-over, one wake-up of the writer) queues and returns; what the queue has no room for
is dropped and counted. The writer closes a zstd chunk at least every `flush_s`, so a
killed process loses at most about that much; a clean `close()` writes the summary. Files
rotate by size or age.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import struct
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from exoctl.record.strict_json import dumps

log = logging.getLogger("exoctl.mcap")
METADATA = "\x00metadata"  # a queued record that is an MCAP metadata record, not a message


@dataclass(frozen=True)
class ChannelSpec:
    """One MCAP channel: topic, schema name and its JSON Schema."""

    topic: str
    schema_name: str
    schema: Mapping[str, Any]


class McapFile:
    """A single MCAP file being written (not thread-safe: one writer thread owns it)."""

    def __init__(
        self,
        path: Path,
        channels: Mapping[str, ChannelSpec],
        chunk_kib: int,
        metadata: Mapping[str, str] | None = None,
        profile: str = "exoctl",
        library: str = "exoctl",
        latched: Mapping[str, bytes] | None = None,
        attachments: Mapping[str, tuple[str, bytes]] | None = None,
    ) -> None:
        self.path = path
        # a session record is the patient's: the owner's alone, whatever the umask (and never through a link)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
        os.fchmod(fd, 0o600)
        self._stream = os.fdopen(fd, "wb")
        self._writer = Writer(self._stream, chunk_size=chunk_kib * 1024, compression=CompressionType.ZSTD)
        self._writer.start(profile=profile, library=library)
        self._ids: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        for spec in channels.values():
            self.add_channel(spec)
        if metadata:
            self._writer.add_metadata("exoctl", {k: str(v) for k, v in metadata.items()})
        self.opened_monotonic = time.monotonic()
        self.messages = 0
        now_ns = time.time_ns()
        for name, (media_type, data) in (attachments or {}).items():
            self._writer.add_attachment(now_ns, now_ns, name, media_type, data)
        for topic, payload in (latched or {}).items():  # every file opens on its own (rotation)
            self.write(topic, now_ns, payload)

    @property
    def topics(self) -> list[str]:
        return list(self._ids)

    def add_channel(self, spec: ChannelSpec) -> None:
        """Register a channel (its schema once per name); a file may gain channels as it goes."""
        schema_id = self._schemas.get(spec.schema_name)
        if schema_id is None:
            schema_id = self._schemas[spec.schema_name] = self._writer.register_schema(
                spec.schema_name, "jsonschema", json.dumps(spec.schema).encode()
            )
        self._ids[spec.topic] = self._writer.register_channel(spec.topic, "json", schema_id)
        self._seq[spec.topic] = 0

    def write(self, topic: str, log_time_ns: int, payload: bytes) -> None:
        seq = self._seq[topic] = self._seq[topic] + 1
        self._writer.add_message(
            self._ids[topic], log_time=log_time_ns, data=payload, publish_time=log_time_ns, sequence=seq
        )
        self.messages += 1

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, dict(data))

    def flush(self) -> None:
        """Close the chunk under way and push it to the file."""
        self._writer.flush()

    def size_bytes(self) -> int:
        return self._stream.tell()

    def close(self) -> None:
        """Finish: the summary and footer make the file complete."""
        self._writer.finish()
        self._stream.close()


def record_files(first: Path) -> list[Path]:
    """The session's record: the first file and those a restarted interface continued it in
    (FILE-r1.mcap, FILE-r2.mcap, ...), in order."""
    more = []
    for f in first.parent.glob(f"{first.stem}-r*{first.suffix}"):
        n = f.stem.rpartition("-r")[2]
        if n.isdigit():
            more.append((int(n), f))
    return [first] + [f for _, f in sorted(more)]


class McapLogger:
    """Background MCAP writer: bounded queue, periodic chunk flush, rotation."""

    def __init__(
        self,
        directory: str | os.PathLike[str],
        prefix: str,
        channels: Mapping[str, ChannelSpec],
        chunk_kib: int = 256,
        flush_s: float = 0.5,
        rotate_mib: float = 512.0,
        rotate_s: float = 3600.0,
        queue_len: int = 20000,
        metadata: Mapping[str, str] | None = None,
        path: str | os.PathLike[str] | None = None,
        latched: Mapping[str, bytes] | None = None,
        attachments: Mapping[str, tuple[str, bytes]] | None = None,
    ) -> None:
        """latched: a message per topic at the start of every file (the robot description);
        attachments: name -> (media type, bytes) in every file."""
        self.directory = Path(directory)
        self.prefix = prefix
        self.channels = dict(channels)
        self.chunk_kib = chunk_kib
        self.flush_s = flush_s
        self.rotate_bytes = int(rotate_mib * 1024 * 1024)
        self.rotate_s = rotate_s
        self.metadata = dict(metadata or {})
        self.metadata_records: dict[str, dict[str, str]] = {}  # add_metadata's, for the files that follow
        self.latched = dict(latched or {})
        self.attachments = dict(attachments or {})
        self._fixed_path = Path(path) if path else None
        # Batches, not records: a wake-up per record is dear where a thread switch is (docs/benchmarks.md).
        self._queue: queue.SimpleQueue[list[tuple[str, int, Any]] | None] = queue.SimpleQueue()
        self.queue_len = queue_len
        self._queued = 0  # records handed over, not yet written (under _count_lock)
        self._count_lock = threading.Lock()
        self.dropped = 0
        self.written = 0
        self.files: list[Path] = []
        self.error: str | None = None
        self._file: McapFile | None = None
        self._open_file()  # fail here, in the caller, if the folder is not writable
        self._thread = threading.Thread(target=self._run, name=f"mcap-{prefix}", daemon=True)
        self._thread.start()

    def _next_path(self) -> Path:
        if self._fixed_path is not None and not self.files:
            return self._fixed_path
        stamp = time.strftime("%Y%m%d-%H%M%S")
        base = self._fixed_path.with_suffix("") if self._fixed_path else self.directory / f"{self.prefix}-{stamp}"
        n = len(self.files)
        return Path(f"{base}-{n:03d}.mcap") if self._fixed_path or n else Path(f"{base}.mcap")

    def _open_file(self) -> None:
        path = self._next_path()
        if not path.parent.exists():
            path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        self._file = McapFile(
            path, self.channels, self.chunk_kib, self.metadata, latched=self.latched, attachments=self.attachments
        )
        for name, data in self.metadata_records.items():
            self._file.add_metadata(name, data)
        self.files.append(path)

    @property
    def path(self) -> Path | None:
        return self.files[-1] if self.files else None

    @property
    def room(self) -> int:
        """Messages the queue takes now before it drops."""
        return self.queue_len - self._queued

    @property
    def queued(self) -> int:
        """Messages handed over and not yet written."""
        return self._queued

    def add_metadata(self, name: str, data: Mapping[str, str]) -> bool:
        """An MCAP metadata record (name -> strings) in this file and every later one (rotation)."""
        return self.log(METADATA, (name, dict(data)), 0)

    def log(self, topic: str, obj: Any, log_time_ns: int | None = None) -> bool:
        """Queue one message (never blocks); False if it was dropped (queue full)."""
        return self.log_many([(topic, time.time_ns() if log_time_ns is None else log_time_ns, obj)]) == 1

    def log_many(self, records: list[tuple[str, int, Any]]) -> int:
        """Queue (topic, log_time_ns, payload) records in one hand-over (never blocks); returns
        how many were taken, the rest (no room) are dropped and counted."""
        if not records:
            return 0
        with self._count_lock:  # producers are the interface's own threads, never the loop
            room = self.queue_len - self._queued
            if room < len(records):
                self.dropped += len(records) - max(room, 0)
                records = records[: max(room, 0)]
            self._queued += len(records)
        if records:
            self._queue.put(records)
        return len(records)

    def _written(self, n: int, dropped: int = 0) -> None:
        """n records of the queue are done with, `dropped` of them not written."""
        with self._count_lock:
            self._queued -= n
            self.dropped += dropped

    def _run(self) -> None:
        last_flush = time.monotonic()
        try:
            while True:
                try:
                    batch = self._queue.get(timeout=min(0.1, self.flush_s))
                except queue.Empty:
                    batch = []
                if batch is None:
                    break
                f = self._file
                assert f is not None
                bad = 0
                for topic, t_ns, obj in batch:
                    if topic == METADATA:
                        self.metadata_records[obj[0]] = obj[1]
                        f.add_metadata(*obj)
                        continue
                    try:
                        payload = obj if isinstance(obj, bytes) else dumps(obj)
                    except (TypeError, ValueError) as exc:
                        log.warning("dropping an unencodable %s message: %s", topic, exc)
                        bad += 1
                        continue
                    f.write(topic, t_ns, payload)
                    self.written += 1
                if batch:
                    self._written(len(batch), bad)
                now = time.monotonic()
                if now - last_flush >= self.flush_s:
                    f.flush()
                    last_flush = now
                    if f.size_bytes() >= self.rotate_bytes or now - f.opened_monotonic >= self.rotate_s:
                        f.close()
                        self._open_file()
        except Exception as exc:  # the loop must go on without its log
            self.error = f"{type(exc).__name__}: {exc}"
            log.error("MCAP writer stopped: %s", self.error)
            while True:  # keep draining so that what is queued is counted, never held
                try:
                    batch = self._queue.get(timeout=0.5)
                except queue.Empty:
                    continue
                if batch is None:
                    break
                self._written(len(batch), len(batch))
        finally:
            if self._file is not None:
                try:
                    self._file.close()
                except Exception as exc:
                    log.error("closing %s: %s", self._file.path, exc)
                self._file = None

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, then the summary; returns when the file is complete (or the
        writer wrote nothing for timeout_s)."""
        if not self._thread.is_alive():
            return
        self._queue.put(None)
        last = -1
        while self._thread.is_alive() and self.written != last:  # as long as it writes (a starved CPU)
            last = self.written
            self._thread.join(timeout_s)

    def stats(self) -> dict[str, Any]:
        return {
            "written": self.written,
            "dropped": self.dropped,
            "queued": self._queued,
            "files": [str(p) for p in self.files],
            "error": self.error,
        }


def read_messages(path: str | os.PathLike[str], topics: set[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """(topic, log_time_ns, decoded JSON) for every message in the file, in file order.

    Reads linearly, so a file cut short (a killed writer) yields everything up to its
    last complete chunk and then stops, instead of failing on the missing summary.
    """
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, validate_crcs=False)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is None or (topics is not None and topic not in topics):
                        continue
                    yield topic, record.log_time, json.loads(record.data)
                elif isinstance(record, Schema):
                    continue
        except (McapError, EOFError, ValueError, OSError, KeyError, IndexError, struct.error) as exc:  # cut short
            log.debug("%s: stopped at a truncated or invalid record: %s", path, exc)


def is_complete(path: str | os.PathLike[str]) -> bool:
    """True when the file has its summary (it was closed cleanly)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            return make_reader(f).get_summary() is not None
    except Exception:
        return False
