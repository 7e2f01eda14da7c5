"""Which bus to open: the `[bus]` config, then python-can's environment on top.

python-can's own environment configuration overrides the config file: CAN_INTERFACE,
CAN_CHANNEL and CAN_CONFIG (a JSON object of keyword arguments, e.g. {"port": 45123}).
Tests and operators point both processes at one bus that way. Plain data and checks, no
python-can: the config (and so the operator's CLI) imports this, not the bus itself.
"""

from __future__ import annotations

import ipaddress
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from exoctl.core.spec import ConfigError, spec

INTERFACES = ("auto", "socketcan", "udp_multicast", "virtual")


@dataclass(frozen=True)
class BusConfig:
    interface: str = spec("auto", choices=("auto", "socketcan", "udp_multicast", "virtual"))
    channel: str = spec("vcan0", doc="socketcan interface, or the virtual bus' name")
    udp_group: str = spec("239.74.163.2", doc="IPv4 multicast group of the host-local bus")
    udp_port: int = spec(43113, lo=1024, hi=65535)
    hop_limit: int = spec(0, choices=(0,), doc="0 only: frames never leave the host")
    bitrate: int = spec(
        1_000_000,
        lo=0,
        hi=1_000_000,
        doc="the bus's bit rate (classic CAN), for its load at the loop's rate (0: a host-local bus "
        "with no bit rate, interface udp_multicast or virtual only)",
    )

    def __post_init__(self) -> None:
        if self.bitrate == 0 and self.interface not in ("udp_multicast", "virtual"):
            raise ConfigError(
                f"bus.bitrate: 0 (no bit rate) is for udp_multicast or virtual only, not {self.interface}"
            )
        if 0 < self.bitrate < 10_000:
            raise ConfigError(f"bus.bitrate: at least 10000 bit/s, got {self.bitrate}")

    kwargs: dict[str, Any] = spec(factory=dict, doc="extra python-can keyword arguments")


class BusError(RuntimeError):
    """The bus cannot be opened or used (one line, names the fix where there is one)."""


@dataclass(frozen=True)
class BusSettings:
    interface: str
    channel: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    reason: str = ""

    def describe(self) -> str:
        extra = "".join(f" {k}={v}" for k, v in sorted(self.kwargs.items()) if k != "fd")
        return f"{self.interface} {self.channel}{extra}"


def socketcan_present(channel: str) -> bool:
    """True when the kernel has a network interface of that name (can0, vcan0, ...)."""
    return Path("/sys/class/net", channel).exists()


def resolve(cfg: BusConfig, environ: Mapping[str, str] | None = None) -> BusSettings:
    """Which bus to open: config, then python-can's environment variables on top."""
    env = os.environ if environ is None else environ
    interface = env.get("CAN_INTERFACE") or cfg.interface
    channel_env = env.get("CAN_CHANNEL")
    kwargs: dict[str, Any] = dict(cfg.kwargs)
    if env.get("CAN_CONFIG"):
        try:
            extra = json.loads(env["CAN_CONFIG"])
        except json.JSONDecodeError as exc:
            raise BusError(f"CAN_CONFIG is not valid JSON: {exc.msg} at char {exc.pos}") from None
        if not isinstance(extra, dict):
            raise BusError('CAN_CONFIG must be a JSON object of keyword arguments, e.g. {"port": 45123}')
        kwargs.update(extra)
    if interface not in INTERFACES:
        raise BusError(f"bus interface {interface!r} is not supported (one of: {', '.join(INTERFACES)})")
    reason = "configured"
    if interface == "auto":
        if socketcan_present(cfg.channel if channel_env is None else channel_env):
            interface, reason = "socketcan", f"auto: {channel_env or cfg.channel} exists"
        else:
            interface = "udp_multicast"
            reason = f"auto: no SocketCAN interface {channel_env or cfg.channel}, host-local udp_multicast"
            channel_env = None if channel_env and not _is_ipv4_multicast(channel_env) else channel_env
    if interface == "udp_multicast":
        channel = channel_env or str(kwargs.pop("channel", cfg.udp_group))
        hop = kwargs.pop("hop_limit", cfg.hop_limit)
        if hop != 0:
            raise BusError(f"udp_multicast hop_limit must be 0 (frames must not leave this host), got {hop!r}")
        if not _is_ipv4_multicast(channel):
            raise BusError(f"udp_multicast needs an IPv4 multicast group (224.0.0.0/4), got {channel!r}")
        port = kwargs.pop("port", cfg.udp_port)
        if not isinstance(port, int) or not 1 <= port <= 65535:
            raise BusError(f"udp_multicast port must be 1..65535, got {port!r}")
        kwargs.update(port=port, hop_limit=0, fd=False)
        return BusSettings("udp_multicast", channel, kwargs, reason)
    channel = channel_env or cfg.channel
    kwargs.pop("hop_limit", None)
    kwargs.pop("port", None)
    if interface == "socketcan":
        kwargs.setdefault("fd", False)
    return BusSettings(interface, channel, kwargs, reason)


def resolve_buses(cfgs: list[BusConfig], environ: Mapping[str, str] | None = None) -> list[BusSettings]:
    """Every bus of a robot: CAN_INTERFACE applies to each; CAN_CHANNEL and CAN_CONFIG name
    one bus, so a robot with two or more refuses them (they would put both legs on one bus)."""
    env = os.environ if environ is None else environ
    distinct: list[BusConfig] = []
    for c in cfgs:
        if c not in distinct:  # BusConfig holds a dict: compared, not hashed
            distinct.append(c)
    if len(distinct) > 1:
        for var in ("CAN_CHANNEL", "CAN_CONFIG"):
            if env.get(var):
                raise BusError(
                    f"{var} names one bus and this robot has {len(distinct)}: unset it and give each leg its "
                    "bus in [[legs]] (CAN_INTERFACE still applies to all)"
                )
    return [resolve(c, env) for c in cfgs]


def _is_ipv4_multicast(text: str) -> bool:
    try:
        return ipaddress.ip_address(text).version == 4 and ipaddress.ip_address(text).is_multicast
    except ValueError:
        return False
