"""The shared memory between the loop and its interface: rings that never block."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import pytest

from exoctl.core.modes import Request
from exoctl.record.records import ONE_LEG
from exoctl.runtime.ipc import ByteRing, Layout, Region, RowRing, pack, unpack


def region(row_slots: int = 8, out_bytes: int = 256, in_bytes: int = 256) -> Region:
    return Region.create(
        Layout(
            counters_n=4,
            hist_n=2,
            hist_buckets=16,
            row_bytes=ONE_LEG.size,
            row_slots=row_slots,
            out_bytes=out_bytes,
            in_bytes=in_bytes,
        )
    )


def row(seq: int) -> dict:
    kw = {f.name: (0 if f.count == 1 else (0,) * f.count) for f in ONE_LEG.fields}
    kw.update(seq=seq, t_s=seq * 1e-3, q_rad=(0.1 * seq, -0.2))
    return kw


def test_rows_round_trip_in_order_and_a_full_ring_drops_new_rows_and_counts() -> None:
    r = region(row_slots=8)
    rows = r.rows()
    for k in range(8):
        off = rows.reserve()
        assert off >= 0
        ONE_LEG.pack_row(rows.buf, off, **row(k))
        rows.commit(off)
    assert rows.reserve() == -1 and rows.dropped == 1  # full: the loop moves on
    got = [ONE_LEG.to_dict(ONE_LEG.struct.unpack(b)) for b in rows.read(100)]
    assert [g["seq"] for g in got] == list(range(8)) and got[3]["q_rad"] == [pytest.approx(0.3), -0.2]
    for k in range(8, 20):  # wraps around
        off = rows.reserve()
        ONE_LEG.pack_row(rows.buf, off, **row(k))
        rows.commit(off)
        assert [ONE_LEG.to_dict(ONE_LEG.struct.unpack(b))["seq"] for b in rows.read(5)] == [k]
    assert rows.dropped == 1 and rows.backlog == 0


def test_a_torn_row_is_left_for_the_next_poll() -> None:
    r = region()
    rows = r.rows()
    off = rows.reserve()
    ONE_LEG.pack_row(rows.buf, off, **row(1))
    rows.commit(off)
    saved = bytes(rows.buf[off : off + 8])
    rows.buf[off : off + 8] = b"\xff" * 8  # bytes not yet visible to the reader
    assert rows.read(10) == [] and rows.backlog == 1
    rows.buf[off : off + 8] = saved
    assert [ONE_LEG.to_dict(ONE_LEG.struct.unpack(b))["seq"] for b in rows.read(10)] == [1]


def test_messages_wrap_and_a_full_ring_refuses_without_blocking() -> None:
    r = region(out_bytes=256)
    ring = r.out_ring()
    sent = []
    for i in range(200):
        msg = bytes([i % 251]) * (1 + i % 37)
        if ring.put(msg):
            sent.append(msg)
        if i % 3 == 0:
            got = ring.get()
            assert got == sent.pop(0)
    while (got := ring.get()) is not None:
        assert got == sent.pop(0)
    assert sent == [] and ring.dropped > 0  # the ring filled up now and then: refused, counted
    assert not ring.put(b"x" * 200)  # more than half the ring: never fits


def test_requests_cross_processes_through_an_inherited_fd() -> None:
    r = region(in_bytes=4096)
    inbox = r.in_ring()
    code = (
        "import sys\n"
        "from exoctl.runtime.ipc import Region, pack\n"
        "from exoctl.core.modes import Request\n"
        "r = Region.attach(int(sys.argv[1]))\n"
        "ring = r.in_ring()\n"
        "for i in range(5):\n"
        "    assert ring.put(pack(Request('start', None, f'child-{i}', i + 1)))\n"
        "r.header[15] = 4242\n"
    )
    os.set_inheritable(r.fd, True)
    subprocess.run([sys.executable, "-c", code, str(r.fd)], pass_fds=(r.fd,), check=True, timeout=60)
    got = [unpack(inbox.get()) for _ in range(5)]
    assert [(g.kind, g.by, g.id) for g in got] == [("start", f"child-{i}", i + 1) for i in range(5)]
    assert inbox.get() is None and r.header[15] == 4242


def test_attaching_to_something_else_is_refused() -> None:
    fd = os.memfd_create("not-exoctld")
    os.ftruncate(fd, 8192)
    try:
        with pytest.raises(ValueError, match="not an exoctld shared-memory region"):
            Region.attach(fd)
    finally:
        os.close(fd)


def test_byte_ring_rejects_a_bad_capacity() -> None:
    buf = memoryview(bytearray(1024))
    with pytest.raises(ValueError):
        ByteRing(buf, 0, 100)
    RowRing(buf, 0, 32, 4)


def test_the_channel_carries_data_and_the_projects_classes_never_a_callable() -> None:
    """A message is data: the format names only the project's listed classes, and decoding
    calls nothing a message names (pickle's REDUCE would run `builtins.eval` in the loop)."""

    from exoctl.config.params import LiveParams
    from exoctl.config.settings import ExoConfig
    from exoctl.core.modes import Mode, Request, RequestKind
    from exoctl.runtime.ipc import Answer, ChannelError, Event, State, unpack

    params = LiveParams.from_config(ExoConfig())
    for msg in (
        Event(1, "info", "x"),
        Answer(7, {"ok": True, "q": [0.1, float("inf")], "pair": [1.0, 2.0], "mode": "active"}),
        Request(RequestKind.STOP),
        Request(RequestKind.SET, params, "[local] t", 9),
        State({"mode": "fault", "faults": ["knee: lost"]}, params),
    ):
        back = unpack(pack(msg))
        assert back == msg and type(back) is type(msg)
    # in plain data a tuple comes back a list and an enum its value (as JSON carries them);
    # a dataclass's typed fields come back typed
    assert unpack(pack(Answer(1, {"pair": (1.0, 2.0), "mode": Mode.ACTIVE}))).body == {
        "pair": [1.0, 2.0],
        "mode": "active",
    }
    assert type(unpack(pack(params)).safety.torque_max_nm) is tuple
    assert type(unpack(pack(Request(RequestKind.ESTOP))).kind) is RequestKind

    class Evil:
        def __reduce__(self):
            return (eval, ("__import__('os').getpid()",))

    with pytest.raises(TypeError, match="cannot cross"):
        pack(Evil())
    with pytest.raises(TypeError, match="cannot cross"):
        pack({1, 2})
    for hostile in (pickle.dumps(Evil()), pickle.dumps(Request(RequestKind.ESTOP)), b"", b"\xc1", b"\x92\x01"):
        with pytest.raises(ChannelError):
            unpack(hostile)


def test_the_channels_bytes_are_fixed_and_refuse_what_is_not_listed() -> None:
    """The same bytes on every Python the project supports (CI runs this file on each): a
    golden e-stop request, and a named class or member the channel does not list refused."""
    import msgpack

    from exoctl.core.modes import RequestKind
    from exoctl.runtime.ipc import ChannelError, unpack

    estop = pack(Request(RequestKind.ESTOP, None, "[local] t", 5))
    assert estop.hex() == ("95c7070152657175657374a56573746f70c0a95b6c6f63616c5d207405")
    assert unpack(bytes.fromhex(estop.hex())) == Request(RequestKind.ESTOP, None, "[local] t", 5)

    def named(name: str, *fields: object, code: int = 1) -> bytes:
        return msgpack.packb([msgpack.ExtType(code, name.encode()), *fields])

    with pytest.raises(ChannelError, match="not allowed"):
        unpack(named("Popen", ["sh"]))
    with pytest.raises(ChannelError, match="no member"):
        unpack(named("Request", "launch", None, "x", 1))
    with pytest.raises(ChannelError, match="fields"):
        unpack(named("Event", 1))
    with pytest.raises(ChannelError, match="extension type 2"):
        unpack(named("Event", 1, "info", "x", code=2))
    with pytest.raises(ChannelError, match="alone"):
        unpack(msgpack.packb(msgpack.ExtType(1, b"Event")))
