"""A SocketCAN interface as the kernel reports it (`ip -details link show DEV`): up or down,
a CAN controller or a virtual one, its controller state, bit rate and automatic restart;
and whether the daemon may start on it.

The text form is read, not `ip -json`: iproute2 prints the controller's state outside its
JSON in some versions (ip/iplink_can.c, can_print_opt: `fprintf(f, "state %s ", ...)`), and
the text has named the same fields the same way since the CAN support came in. A virtual
interface (vcan) has no bit rate, no controller state and no bus-off: there is nothing to
check but that it is up; udp_multicast has none of these either.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import subprocess
from dataclasses import dataclass

from exoctl.wire.selection import BusError

log = logging.getLogger("exoctl.wire.link_state")

# The controller states iproute2 names (can_state_names): the bus usable in the first three
CAN_STATES = ("ERROR-ACTIVE", "ERROR-WARNING", "ERROR-PASSIVE", "BUS-OFF", "STOPPED", "SLEEPING")
SENDS = ("ERROR-ACTIVE", "ERROR-WARNING", "ERROR-PASSIVE")
IP_TIMEOUT_S = 2.0

_HEAD = re.compile(r"^\d+:\s+(?P<name>[^:@\s]+)(?:@\S+)?:\s+<(?P<flags>[^>]*)>")
_KIND_LINE = re.compile(r"^\s+(?P<kind>[a-z][a-z0-9_]*)\b(?P<rest>.*)$")
_CAN_STATE = re.compile(r"\bstate (?P<state>[A-Z][A-Z-]+)")
_RESTART = re.compile(r"\brestart-ms (?P<ms>\d+)")
_BITRATE = re.compile(r"(?<![\w-])bitrate (?P<bps>\d+)")


class LinkStateError(ValueError):
    """`ip -details link show` said something this module cannot read."""


@dataclass(frozen=True)
class LinkState:
    """One interface as the kernel reports it."""

    channel: str
    kind: str  # "can" (a controller), "vcan", or whatever the kernel names it
    up: bool  # IFF_UP: the administrator brought it up
    can_state: str | None  # ERROR-ACTIVE ... BUS-OFF, STOPPED; None: not a CAN controller
    bitrate: int | None  # bit/s; None: none set or none to set (vcan)
    restart_ms: int | None  # the automatic restart after a bus-off; 0: never

    @property
    def controller(self) -> bool:
        return self.kind == "can"


def parse_ip_details(channel: str, text: str) -> LinkState:
    """The LinkState in `ip -details link show CHANNEL`'s text; LinkStateError when it is not one."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    head = _HEAD.match(lines[0]) if lines else None
    if head is None or head["name"] != channel:
        raise LinkStateError(f"ip named no interface {channel!r} in its reply")
    up = "UP" in head["flags"].split(",")
    kind, can_state, bitrate, restart_ms = "", None, None, None
    for ln in lines[1:]:
        if ln.strip().startswith("link/"):
            continue
        m = _KIND_LINE.match(ln)
        if m is None or kind:
            continue
        kind = m["kind"]
        if kind == "can":
            rest = m["rest"]
            state = _CAN_STATE.search(rest)
            can_state = state["state"] if state and state["state"] in CAN_STATES else "UNKNOWN"
            restart = _RESTART.search(rest)
            restart_ms = int(restart["ms"]) if restart else None
    if kind == "can":
        rate = _BITRATE.search(text)
        bitrate = int(rate["bps"]) if rate else None
    return LinkState(channel, kind or "unknown", up, can_state, bitrate, restart_ms)


def read_link_state(channel: str) -> LinkState | None:
    """The interface as the kernel reports it now; None where `ip` is not installed (one cannot
    tell then). LinkStateError where it does not answer or names no such interface."""
    ip = shutil.which("ip", path=os.pathsep.join((os.environ.get("PATH", ""), "/usr/sbin", "/sbin")))
    if ip is None:
        return None
    try:
        r = subprocess.run(
            [ip, "-details", "link", "show", "dev", channel], capture_output=True, text=True, timeout=IP_TIMEOUT_S
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise LinkStateError(f"ip -details link show {channel}: {exc}") from None
    if r.returncode != 0:
        said = (r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[0]
        raise LinkStateError(f"ip -details link show {channel}: {said}")
    return parse_ip_details(channel, r.stdout)


def refusal(state: LinkState, bitrate: int) -> str | None:
    """Why the daemon must not start on this interface (one line naming the fix), or None."""
    ch = state.channel
    if not state.up:
        fix = (
            f"ip link set {ch} up type can bitrate {bitrate} restart-ms 100"
            if state.controller
            else f"ip link set {ch} up"
        )
        return f"{ch} is down: {fix}"
    if not state.controller:
        return None
    if state.bitrate is not None and bitrate and state.bitrate != bitrate:
        return (
            f"{ch} runs at {state.bitrate} bit/s and the config's bus.bitrate is {bitrate}: the drivers answer at "
            f"one rate only (ip link set {ch} down; ip link set {ch} up type can bitrate {bitrate} restart-ms 100, "
            "or correct bus.bitrate)"
        )
    if state.can_state not in SENDS:
        return (
            f"{ch}'s controller is {state.can_state} (a loose connector, a missing terminator or another bit rate "
            f"on the bus): check the wiring, then ip link set {ch} down; ip link set {ch} up"
        )
    return None


def warnings(state: LinkState) -> list[str]:
    """What the daemon says and starts anyway."""
    out = []
    if state.controller and state.restart_ms == 0:
        out.append(
            f"{state.channel} has no automatic restart (restart-ms 0): after a bus-off it stays off until restarted "
            f"by hand; ip link set {state.channel} type can restart-ms 100 (with the interface down)"
        )
    if state.controller and state.can_state in ("ERROR-WARNING", "ERROR-PASSIVE"):
        out.append(f"{state.channel}'s controller is {state.can_state}: the bus has errors (wiring, termination)")
    return out


def check_link(channel: str, bitrate: int) -> None:
    """The SocketCAN interface as the kernel has it, before a frame is sent: BusError (one line,
    the fix) where it is down, at another bit rate than the config's, or its controller bus-off
    or stopped; its warnings said (no automatic restart, error-passive)."""
    try:
        state = read_link_state(channel)
    except LinkStateError as exc:
        log.warning("%s: the link's state could not be read (%s); starting without that check", channel, exc)
        return
    if state is None:
        log.warning("%s: no `ip` here to read the link's bit rate and state; starting without that check", channel)
        return
    why = refusal(state, bitrate)
    if why:
        raise BusError(why)
    for w in warnings(state):
        log.warning("%s", w)
    if state.controller:
        log.info("%s: %s at %s bit/s, restart-ms %s", channel, state.can_state, state.bitrate, state.restart_ms)
    else:
        log.info("%s: a %s interface: no bit rate nor controller state to check", channel, state.kind)
