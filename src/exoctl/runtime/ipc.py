"""Shared memory between exoctld's control loop and its interface process.

One region (a memfd, inherited by the interface process) holds:
  - a header: sizes, the two processes' ids and heartbeats;
  - counters and histograms the loop updates in place (the interface reads them:
    percentiles are never computed on the loop's side);
  - three single-producer / single-consumer rings: cycle rows (loop → interface),
    messages (loop → interface: events, answers, state) and requests
    (interface → loop).

Nothing here blocks or takes a lock: a producer that finds its ring full drops the
record and counts it. Each record carries a CRC32 of its bytes, written before the
ring's head moves on; a consumer that sees a record whose CRC does not match (its
bytes not yet all visible on a weakly ordered CPU) leaves it for its next poll.
"""

from __future__ import annotations

import dataclasses
import enum
import mmap
import os
import struct
import threading
import zlib
from dataclasses import dataclass
from typing import Any

import msgpack

MAGIC = 0x45584F43544C3031  # "EXOCTL01"
HEADER_BYTES = 4096
RING_HEADER_BYTES = 64
_WRAP = 0xFFFFFFFF
_U64 = struct.Struct("<Q")
_LEN_CRC = struct.Struct("<II")


def _align8(n: int) -> int:
    return (n + 7) & ~7


# -- header ----------------------------------------------------------------------------------
# int64 fields of the header, by index (8 bytes each).
HEADER_FIELDS = (
    "magic",
    "version",
    "counters_off",
    "counters_n",
    "hist_off",
    "hist_n",
    "hist_buckets",
    "rows_off",
    "row_bytes",
    "row_slots",
    "out_off",
    "out_bytes",
    "in_off",
    "in_bytes",
    "loop_pid",
    "interface_pid",
    "loop_heartbeat_ns",
    "interface_heartbeat_ns",
)
H = {name: i for i, name in enumerate(HEADER_FIELDS)}


@dataclass(frozen=True)
class Layout:
    """Where everything lives in the region (computed once, written to the header)."""

    counters_n: int
    hist_n: int
    hist_buckets: int
    row_bytes: int
    row_slots: int
    out_bytes: int
    in_bytes: int

    @property
    def counters_off(self) -> int:
        return HEADER_BYTES

    @property
    def hist_off(self) -> int:
        return _align8(self.counters_off + 8 * self.counters_n)

    @property
    def hist_stride(self) -> int:
        """Per histogram: counts, then n, total, peak (3 × 8 bytes)."""
        return 8 * self.hist_buckets + 24

    @property
    def rows_off(self) -> int:
        return _align8(self.hist_off + self.hist_n * self.hist_stride)

    @property
    def slot_bytes(self) -> int:
        return _align8(self.row_bytes + 4)

    @property
    def out_off(self) -> int:
        return self.rows_off + RING_HEADER_BYTES + self.row_slots * self.slot_bytes

    @property
    def in_off(self) -> int:
        return self.out_off + RING_HEADER_BYTES + self.out_bytes

    @property
    def size(self) -> int:
        return self.in_off + RING_HEADER_BYTES + self.in_bytes


class Region:
    """The mapped region: the loop creates it, the interface attaches to its fd."""

    def __init__(self, fd: int, layout: Layout, created: bool) -> None:
        self.fd = fd
        self.layout = layout
        self.map = mmap.mmap(fd, layout.size, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
        self.buf = memoryview(self.map)
        self.header = self.buf[:HEADER_BYTES].cast("q")
        if created:
            values = {
                "magic": MAGIC,
                "version": 1,
                "counters_off": layout.counters_off,
                "counters_n": layout.counters_n,
                "hist_off": layout.hist_off,
                "hist_n": layout.hist_n,
                "hist_buckets": layout.hist_buckets,
                "rows_off": layout.rows_off,
                "row_bytes": layout.row_bytes,
                "row_slots": layout.row_slots,
                "out_off": layout.out_off,
                "out_bytes": layout.out_bytes,
                "in_off": layout.in_off,
                "in_bytes": layout.in_bytes,
            }
            for name, value in values.items():
                self.header[H[name]] = value

    @classmethod
    def create(cls, layout: Layout, name: str = "exoctld") -> Region:
        fd = os.memfd_create(name, os.MFD_CLOEXEC)
        os.ftruncate(fd, layout.size)
        return cls(fd, layout, created=True)

    @classmethod
    def attach(cls, fd: int) -> Region:
        with mmap.mmap(fd, HEADER_BYTES, mmap.MAP_SHARED, mmap.PROT_READ) as m:
            head = memoryview(m).cast("q")
            try:
                if head[H["magic"]] != MAGIC:
                    raise ValueError("not an exoctld shared-memory region")
                layout = Layout(
                    counters_n=head[H["counters_n"]],
                    hist_n=head[H["hist_n"]],
                    hist_buckets=head[H["hist_buckets"]],
                    row_bytes=head[H["row_bytes"]],
                    row_slots=head[H["row_slots"]],
                    out_bytes=head[H["out_bytes"]],
                    in_bytes=head[H["in_bytes"]],
                )
            finally:
                head.release()
        return cls(fd, layout, created=False)

    def counters(self) -> memoryview:
        lay = self.layout
        return self.buf[lay.counters_off : lay.counters_off + 8 * lay.counters_n].cast("q")

    def histogram_buffers(self, i: int) -> tuple[Any, Any]:  # memoryviews cast to int64, float64
        """(counts, [n, total, peak]) of histogram i."""
        lay = self.layout
        off = lay.hist_off + i * lay.hist_stride
        counts = self.buf[off : off + 8 * lay.hist_buckets].cast("q")
        meta = self.buf[off + 8 * lay.hist_buckets : off + lay.hist_stride].cast("d")
        return counts, meta

    def rows(self) -> RowRing:
        lay = self.layout
        return RowRing(self.buf, lay.rows_off, lay.row_bytes, lay.row_slots)

    def out_ring(self) -> ByteRing:
        return ByteRing(self.buf, self.layout.out_off, self.layout.out_bytes)

    def in_ring(self) -> ByteRing:
        return ByteRing(self.buf, self.layout.in_off, self.layout.in_bytes)

    def __enter__(self) -> Region:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the views and the mapping (the fd stays the caller's)."""
        try:
            self.header.release()
            self.buf.release()
            self.map.close()
        except BufferError:  # a view someone still holds: the mapping goes with the process
            pass


class ByteRing:
    """Variable-length messages: [u32 length, u32 crc, payload, pad to 8]."""

    def __init__(self, buf: memoryview, off: int, capacity: int) -> None:
        if capacity % 8 or capacity < 64:
            raise ValueError("ring capacity must be a multiple of 8, at least 64")
        self._h = buf[off : off + RING_HEADER_BYTES].cast("q")  # 0 head, 1 tail, 2 dropped, 3 put, 4 crc_retries
        self._data = buf[off + RING_HEADER_BYTES : off + RING_HEADER_BYTES + capacity]
        self.capacity = capacity

    # -- producer --------------------------------------------------------------------------------
    def put(self, payload: bytes) -> bool:
        """Append one message; False (and counted) when it does not fit now."""
        h = self._h
        n = len(payload)
        need = _align8(8 + n)
        cap = self.capacity
        if need > cap // 2:
            h[2] += 1
            return False
        head = h[0]
        pos = head % cap
        skip = cap - pos if cap - pos < need else 0
        if head + skip + need - h[1] > cap:
            h[2] += 1
            return False
        data = self._data
        if skip:
            _LEN_CRC.pack_into(data, pos, _WRAP, 0)
            head += skip
            pos = 0
        data[pos + 8 : pos + 8 + n] = payload
        _LEN_CRC.pack_into(data, pos, n, zlib.crc32(payload))
        h[0] = head + need
        h[3] += 1
        return True

    # -- consumer --------------------------------------------------------------------------------
    def get(self) -> bytes | None:
        """The next message, or None (empty, or the next one not yet complete)."""
        h = self._h
        cap = self.capacity
        data = self._data
        while True:
            tail = h[1]
            if tail >= h[0]:
                return None
            pos = tail % cap
            n, crc = _LEN_CRC.unpack_from(data, pos)
            if n == _WRAP:
                h[1] = tail + (cap - pos)
                continue
            if n > cap:
                h[4] += 1
                return None
            payload = bytes(data[pos + 8 : pos + 8 + n])
            if zlib.crc32(payload) != crc:
                h[4] += 1
                return None
            h[1] = tail + _align8(8 + n)
            return payload

    @property
    def dropped(self) -> int:
        return self._h[2]

    @property
    def put_count(self) -> int:
        return self._h[3]

    @property
    def pending_bytes(self) -> int:
        return self._h[0] - self._h[1]

    def close(self) -> None:
        """Let go of the views into the region (before the region itself closes)."""
        self._h.release()
        self._data.release()


class RowRing:
    """Fixed-size records: the loop reserves a slot, packs into it, commits."""

    def __init__(self, buf: memoryview, off: int, row_bytes: int, slots: int) -> None:
        self._h = buf[off : off + RING_HEADER_BYTES].cast("q")  # 0 head, 1 tail, 2 dropped, 3 put, 4 crc_retries
        self.slot_bytes = _align8(row_bytes + 4)
        self.row_bytes = row_bytes
        self.slots = slots
        self.base = off + RING_HEADER_BYTES
        self.buf = buf

    # -- producer --------------------------------------------------------------------------------
    def reserve(self) -> int:
        """The byte offset (in the region) to pack the next row at, or -1 when full (counted)."""
        h = self._h
        head = h[0]
        if head - h[1] >= self.slots:
            h[2] += 1
            return -1
        return self.base + (head % self.slots) * self.slot_bytes

    def commit(self, offset: int) -> None:
        """Seal the row packed at `offset` (from reserve) and publish it."""
        n = self.row_bytes
        struct.pack_into("<I", self.buf, offset + n, zlib.crc32(self.buf[offset : offset + n]))
        h = self._h
        h[0] += 1
        h[3] += 1

    # -- consumer --------------------------------------------------------------------------------
    def read(self, max_rows: int) -> list[bytes]:
        """Up to max_rows complete rows, oldest first."""
        h = self._h
        tail = h[1]
        head = h[0]
        n = self.row_bytes
        out: list[bytes] = []
        buf = self.buf
        while tail < head and len(out) < max_rows:
            off = self.base + (tail % self.slots) * self.slot_bytes
            row = bytes(buf[off : off + n])
            (crc,) = struct.unpack_from("<I", buf, off + n)
            if zlib.crc32(row) != crc:
                h[4] += 1
                break
            out.append(row)
            tail += 1
        h[1] = tail
        return out

    @property
    def dropped(self) -> int:
        return self._h[2]

    @property
    def put_count(self) -> int:
        return self._h[3]

    @property
    def backlog(self) -> int:
        return self._h[0] - self._h[1]

    def close(self) -> None:
        """Let go of the view into the region (before the region itself closes)."""
        self._h.release()


# -- messages ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Hello:
    """Loop → interface, first: who the daemon is (version, robot, bus, motors, start time)."""

    info: dict[str, Any]


@dataclass(frozen=True, slots=True)
class State:
    """Loop → interface, on every change: the mode, the stop, the drivers; the live parameters
    when they changed (else None)."""

    state: dict[str, Any]
    params: Any = None


@dataclass(frozen=True, slots=True)
class Event:
    """Loop → interface: a line for the log, the record and the events feed."""

    stamp_ns: int
    level: str
    message: str


@dataclass(frozen=True, slots=True)
class Answer:
    """Loop → interface: the answer to the request of that id."""

    request_id: int
    body: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Reload:
    """Loop → interface: SIGHUP came; read the config files again."""

    by: str


@dataclass(frozen=True, slots=True)
class Bye:
    """Loop → interface, last: the session ended (the loop's summary and final state)."""

    summary: dict[str, Any]
    state: dict[str, Any]


Message = Hello | State | Event | Answer | Reload | Bye


# -- the channel's encoding ---------------------------------------------------------------------
# The project's own format, the same bytes on every supported Python: msgpack for plain data
# (None, bool, int, float, str, bytes, list, dict; a tuple travels as a list, an enum of str or
# int as its value), and one extension type of ours for a dataclass that `WIRE_TYPES` lists:
# its name, then its fields in order. Decoding builds data and those classes, their tuple and
# enum fields typed again from the class's own annotations; it never calls anything a message
# names (pickle did: Python 3.11.2 pickles an Enum member through builtins.getattr, which the
# old restricted unpickler rightly refused, so no e-stop reached the loop).
_EXT_DATACLASS = 1
MAX_MESSAGE_BYTES = 1 << 20


class ChannelError(ValueError):
    """A message that is not of the channel's format (one line)."""


@dataclass(frozen=True)
class _WireType:
    cls: type
    names: tuple[str, ...]
    typed: tuple[tuple[int, Any], ...]  # (field index, the type a decoded value is made again)


def _wire_classes() -> tuple[type, ...]:
    from exoctl.config.params import LiveParams
    from exoctl.config.settings import GaitConfig, SafetyConfig
    from exoctl.core.admittance import AdmittanceParams
    from exoctl.core.control import AsmcParams
    from exoctl.core.modes import Request

    return (Hello, State, Event, Answer, Reload, Bye, Request, LiveParams, AdmittanceParams, AsmcParams,
            GaitConfig, SafetyConfig)  # fmt: skip


def _describe(cls: type) -> _WireType:
    import typing

    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)  # type: ignore[arg-type,unused-ignore]
    typed: list[tuple[int, Any]] = []
    for i, f in enumerate(fields):
        hint = hints.get(f.name)
        if isinstance(hint, type) and issubclass(hint, enum.Enum):
            typed.append((i, hint))
        elif typing.get_origin(hint) is tuple:
            typed.append((i, tuple))
    return _WireType(cls, tuple(f.name for f in fields), tuple(typed))


_BY_NAME: dict[str, _WireType] = {}
_BY_CLASS: dict[type, tuple[str, tuple[str, ...]]] = {}


def _registry() -> dict[str, _WireType]:
    """What may cross the channel by name (built once, on first use: the config layer imports late)."""
    if not _BY_NAME:
        for cls in _wire_classes():
            w = _describe(cls)
            _BY_NAME[cls.__name__] = w
            _BY_CLASS[cls] = (cls.__name__, w.names)
            _NAMES[cls.__name__] = msgpack.ExtType(_EXT_DATACLASS, cls.__name__.encode())
    return _BY_NAME


def _default(obj: Any) -> Any:
    found = _BY_CLASS.get(type(obj))
    if found is not None:  # [its name as our extension, its fields...]: one pass of msgpack's C packer
        name, names = found
        return [_NAMES[name], *[getattr(obj, n) for n in names]]
    if hasattr(obj, "item") and hasattr(obj, "dtype"):  # a numpy scalar
        return obj.item()
    if hasattr(obj, "tolist"):  # a numpy array
        return obj.tolist()
    if isinstance(obj, enum.Enum) and isinstance(obj.value, (str, int)):
        return obj.value
    cls = type(obj)
    raise TypeError(f"{cls.__module__}.{cls.__qualname__} cannot cross the exoctld channel")


_NAMES: dict[str, msgpack.ExtType] = {}


class _Name(str):
    """A decoded class name (our extension), as the first item of the list it heads."""


def _ext_hook(code: int, data: bytes) -> Any:
    if code != _EXT_DATACLASS:
        raise ChannelError(f"extension type {code} is not of the exoctld channel")
    try:
        return _Name(data.decode())
    except UnicodeDecodeError:
        raise ChannelError("a class name that is not UTF-8") from None


def _list_hook(items: list[Any]) -> Any:
    if not items or type(items[0]) is not _Name:
        return items
    w = _BY_NAME.get(items[0])
    if w is None:
        raise ChannelError(f"{items[0][:40]!r} is not allowed on the exoctld channel")
    values = items[1:]
    if len(values) != len(w.names):
        raise ChannelError(f"{w.cls.__name__}: {len(values)} fields, expected {len(w.names)}")
    for i, kind in w.typed:
        v = values[i]
        if kind is tuple:
            if isinstance(v, list):
                values[i] = tuple(v)
        elif v is not None:
            try:
                values[i] = kind(v)  # an enum's lookup by value: no code of the message's
            except ValueError:
                raise ChannelError(f"{w.cls.__name__}.{w.names[i]}: no member {str(v)[:40]!r}") from None
    obj: Any = object.__new__(w.cls)
    for name, value in zip(w.names, values):
        object.__setattr__(obj, name, value)  # data only: no __init__ or __post_init__ runs
    return obj


_LOCAL = threading.local()  # a Packer is not for two threads at once (it calls _default mid-pack)


def _unpackb(data: bytes) -> Any:
    value = msgpack.unpackb(data, ext_hook=_ext_hook, list_hook=_list_hook, raw=False, strict_map_key=False)
    if type(value) is _Name:
        raise ChannelError("a class name alone is not a message")
    return value


def pack(obj: Any) -> bytes:
    """One message in the channel's format (TypeError for what may not cross it)."""
    _registry()
    packer = getattr(_LOCAL, "packer", None)
    if packer is None:
        packer = _LOCAL.packer = msgpack.Packer(default=_default, use_bin_type=True)
    return packer.pack(obj)


def unpack(data: bytes) -> Any:
    """The message in `data`; ChannelError for anything not of the channel's format."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise ChannelError(f"a message of {len(data)} bytes (at most {MAX_MESSAGE_BYTES})")
    _registry()
    try:
        return _unpackb(data)
    except ChannelError:
        raise
    except Exception as exc:  # msgpack's own errors: truncated, extra data, bad types
        raise ChannelError(f"not an exoctld message: {type(exc).__name__}: {str(exc)[:80]}") from None
