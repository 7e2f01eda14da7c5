"""Opening the CAN bus through python-can, as exoctl.wire.selection chose it.

`udp_multicast` (the host-local bus where the kernel has no SocketCAN) always runs
with hop_limit = 0 and an IPv4 group: with TTL 0 the kernel loops frames back to local
sockets and never puts them on a wire. Any other hop limit is refused. A sender there
receives its own frames; `CanLink` tags what it sends and drops its own echoes.
"""

from __future__ import annotations

import collections
import errno
import logging
import os
import struct
import time

import can

from exoctl.wire.bus_errors import ControllerState
from exoctl.wire.selection import INTERFACES, BusConfig, BusError, BusSettings, resolve, socketcan_present

__all__ = ["INTERFACES", "BusConfig", "BusError", "BusSettings", "CanLink", "open_bus", "resolve", "socketcan_present"]

log = logging.getLogger("exoctl.wire.bus")


def open_bus(settings: BusSettings, tag: str) -> CanLink:
    """Open the bus; a missing interface or kernel support is a one-line BusError."""
    try:
        bus = can.Bus(interface=settings.interface, channel=settings.channel, **settings.kwargs)
    except (OSError, can.CanError) as exc:
        raise BusError(_explain(settings, exc)) from None
    _enlarge_receive_buffer(bus)
    return CanLink(bus, settings, tag)


def _enlarge_receive_buffer(bus: can.BusABC, size: int = 4 << 20) -> None:
    """Best effort: a 1 kHz peer that stalls for a moment must not lose frames."""
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None) or getattr(bus, "socket", None)
    if sock is None:
        return
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            return
        except OSError:
            continue


def _drop_own_echoes(bus: can.BusABC, tag: str) -> bool:
    """Have the kernel drop this process's own udp_multicast frames (every member of the
    group hears them; reading and unpacking each costs the loop ~13 µs here).

    A classic BPF socket filter compares the bytes where python-can's msgpack payload
    holds the sender's channel tag with ours: an exact match is dropped, anything else
    is kept. False (nothing attached) where that cannot be done: CanLink.recv then
    drops the echoes itself, as before."""
    import ctypes
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    so_attach_filter = 26  # <asm-generic/socket.h>
    if sock is None or not hasattr(socket, "SOL_SOCKET"):
        return False
    try:
        from can.interfaces.udp_multicast.utils import pack_message
    except ImportError:
        return False
    if len(tag.encode()) > 31:
        return False
    header = bytes([0xA0 | len(tag.encode())]) + tag.encode()
    offsets = {
        pack_message(can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False, channel=tag, timestamp=t)).find(
            header
        )
        for i in (0, 1, 127)
        for t in (0.0, 1.7e9)
    }
    if len(offsets) != 1 or -1 in offsets:
        return False  # python-can packs frames differently than this filter expects
    start = 8 + offsets.pop()  # the filter sees the UDP header (8 bytes), then the payload
    chunks = []
    i = 0
    while i < len(header):
        step = 4 if len(header) - i >= 4 else (2 if len(header) - i >= 2 else 1)
        chunks.append((start + i, header[i : i + step]))
        i += step
    n = 2 + 2 * len(chunks) + 2
    accept = n - 1
    ins = [(0x80, 0, 0, 0), (0x35, 0, accept - 2, start + len(header))]  # A = len; len >= end, else accept
    for off, part in chunks:
        size = {4: 0x00, 2: 0x08, 1: 0x10}[len(part)]
        ins.append((0x20 | size, 0, 0, off))  # A = packet[off]
        ins.append((0x15, 0, accept - len(ins) - 1, int.from_bytes(part, "big")))  # A == ours, else accept
    ins += [(0x06, 0, 0, 0), (0x06, 0, 0, 0xFFFFFFFF)]  # drop; accept
    code = b"".join(struct.pack("HBBI", *i) for i in ins)
    buf = ctypes.create_string_buffer(code, len(code))
    prog = struct.pack("HL", len(ins), ctypes.addressof(buf))
    try:
        sock.setsockopt(socket.SOL_SOCKET, so_attach_filter, prog)
    except OSError:
        return False
    return True


def _explain(settings: BusSettings, exc: BaseException) -> str:
    err = exc
    while err.__cause__ is not None and not isinstance(err, OSError):
        err = err.__cause__
    code = getattr(err, "errno", None)
    where = f"{settings.interface} {settings.channel}"
    if settings.interface == "socketcan":
        if code == errno.ENODEV or "No such device" in str(exc):
            return (
                f"bus {where}: no such CAN interface; create it: ip link add dev {settings.channel} type vcan"
                f' && ip link set {settings.channel} up (or set [bus] interface = "auto")'
            )
        if code in (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT) or "Address family not supported" in str(exc):
            return (
                f'bus {where}: this kernel has no SocketCAN (CONFIG_CAN); use [bus] interface = "auto" '
                f'or "udp_multicast" (host-local)'
            )
        if code == errno.ENETDOWN:
            return f"bus {where}: interface is down; bring it up: ip link set {settings.channel} up"
    if settings.interface == "udp_multicast" and "msgpack" in str(exc):
        return "bus udp_multicast: python-can needs the msgpack package (pip install msgpack)"
    return f"bus {where}: cannot open: {exc}"


class CanLink:
    """One process's end of the bus: send frames, receive others' frames.

    Counts what it drops: its own echoes (udp_multicast), frames python-can could not
    decode. Error frames and remote frames are counted and not returned.
    """

    def __init__(self, bus: can.BusABC, settings: BusSettings, tag: str) -> None:
        self.bus = bus
        self.settings = settings
        self.tag = f"{tag}-{os.getpid()}"
        self._tagged = settings.interface == "udp_multicast"
        self.echo_filter = "kernel" if self._tagged and _drop_own_echoes(bus, self.tag) else "userspace"
        # udp_multicast: 0 = a non-blocking socket (CPython polls before every send on a
        # socket with a timeout); socketcan waits for room at most this long anyway.
        self._send_timeout = 0.0 if self._tagged else 0.002
        self.sent = 0
        self.received = 0
        self.echoes_dropped = 0
        self.undecodable = 0
        self.send_errors = 0
        self.controller = ControllerState()  # what the kernel's error frames said (socketcan only)
        # (level, words) of each change, said once by the loop
        self.controller_events: collections.deque[tuple[str, str]] = collections.deque(maxlen=16)

    def describe(self) -> str:
        return self.settings.describe()

    def send(self, arbitration_id: int, data: bytes) -> bool:
        """Send one classic frame without waiting; False (counted) if the bus could not
        take it now (a full queue is a lost frame, never a wait)."""
        msg = can.Message(
            arbitration_id=arbitration_id, data=data, is_extended_id=False, channel=self.tag if self._tagged else None
        )
        try:
            self.bus.send(msg, timeout=self._send_timeout)
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            if self.send_errors in (1, 10, 100, 1000) or self.send_errors % 10000 == 0:
                log.warning("send failed (%d so far): %s", self.send_errors, exc)
            return False
        self.sent += 1
        return True

    def recv(self, timeout_s: float | None) -> can.Message | None:
        """The next frame from another node, or None after timeout_s (0: poll; None: block)."""
        if timeout_s == 0.0:
            return self._poll()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        wait = timeout_s
        while True:
            try:
                msg = self.bus.recv(wait)
            except (can.CanOperationError, ValueError, TypeError) as exc:
                self.undecodable += 1
                log.debug("undecodable frame: %s", exc)
                msg = None
                if deadline is not None and time.monotonic() >= deadline:
                    return None
            else:
                if msg is None:
                    return None
                if self._tagged and msg.channel == self.tag:
                    self.echoes_dropped += 1
                elif msg.is_error_frame:
                    self._error_frame(msg)
                elif msg.is_remote_frame:
                    self.undecodable += 1
                else:
                    self.received += 1
                    if self.controller.bus_off:
                        self.controller.heard()
                    return msg
            if deadline is not None:
                wait = max(0.0, deadline - time.monotonic())

    def _poll(self) -> can.Message | None:
        """recv(0): what is waiting, without any clock arithmetic (the loop's path)."""
        recv = self.bus.recv
        while True:
            try:
                msg = recv(0.0)
            except (can.CanOperationError, ValueError, TypeError) as exc:
                self.undecodable += 1
                log.debug("undecodable frame: %s", exc)
                continue
            if msg is None:
                return None
            if self._tagged and msg.channel == self.tag:
                self.echoes_dropped += 1
            elif msg.is_error_frame:
                self._error_frame(msg)
            elif msg.is_remote_frame:
                self.undecodable += 1
            else:
                self.received += 1
                if self.controller.bus_off:
                    self.controller.heard()
                return msg

    def _error_frame(self, msg: can.Message) -> None:
        said = self.controller.take(msg.arbitration_id, bytes(msg.data))
        if said is not None:
            self.controller_events.append((said[0], f"{self.settings.channel}: {said[1]}"))

    def send_error_frame(self, can_id: int, data: bytes) -> bool:
        """An error frame as the kernel delivers one (the emulator's injected bus faults: vcan
        carries them to every reader); False where the bus has none (udp_multicast)."""
        if self._tagged:
            return False
        msg = can.Message(arbitration_id=can_id, data=data, is_error_frame=True, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=self._send_timeout)
        except (can.CanError, OSError) as exc:
            log.warning("error frame not sent: %s", exc)
            return False
        return True

    def fileno(self) -> int:
        return self.bus.fileno()

    def __enter__(self) -> CanLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception as exc:  # closing must never raise on the way out
            log.debug("bus shutdown: %s", exc)

    def stats(self) -> dict[str, int | str]:
        return {
            "sent": self.sent,
            "received": self.received,
            "echoes_dropped": self.echoes_dropped,
            "undecodable": self.undecodable,
            "send_errors": self.send_errors,
            "echo_filter": self.echo_filter,
        }
