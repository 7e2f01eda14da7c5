"""Bus selection: config, python-can's environment on top, the host-local safety rules."""

from __future__ import annotations

import subprocess

import pytest
from conftest import exe
from support.bus import BusUnderTest, free_udp_port

from exoctl.core.spec import ConfigError, build
from exoctl.wire.bus import BusConfig, BusError, BusSettings, open_bus, resolve, socketcan_present


def test_auto_falls_back_to_host_local_udp_multicast_with_ttl_zero() -> None:
    if socketcan_present("vcan0"):
        pytest.skip("this kernel has vcan0: auto picks socketcan")
    s = resolve(BusConfig(), environ={})
    assert s.interface == "udp_multicast" and s.channel == "239.74.163.2"
    assert s.kwargs["hop_limit"] == 0 and s.kwargs["port"] == 43113
    assert "auto" in s.reason


def test_auto_picks_socketcan_where_the_interface_exists() -> None:
    s = resolve(BusConfig(channel="lo"), environ={})  # any existing interface name will do for the choice
    assert (s.interface, s.channel) == ("socketcan", "lo")


def test_environment_overrides_the_config() -> None:
    s = resolve(
        BusConfig(interface="socketcan", channel="can0"),
        environ={"CAN_INTERFACE": "udp_multicast", "CAN_CONFIG": '{"port": 45123}'},
    )
    assert s.interface == "udp_multicast" and s.kwargs["port"] == 45123 and s.kwargs["hop_limit"] == 0
    s = resolve(BusConfig(interface="socketcan"), environ={"CAN_CHANNEL": "vcan1"})
    assert (s.interface, s.channel) == ("socketcan", "vcan1")


@pytest.mark.parametrize(
    "env, needle",
    [
        ({"CAN_INTERFACE": "udp_multicast", "CAN_CONFIG": '{"hop_limit": 1}'}, "hop_limit must be 0"),
        (
            {"CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173"},
            "IPv4 multicast",
        ),
        ({"CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "192.168.1.10"}, "IPv4 multicast"),
        ({"CAN_CONFIG": "{port: 1}"}, "CAN_CONFIG is not valid JSON"),
        ({"CAN_CONFIG": "[1, 2]"}, "JSON object"),
        ({"CAN_INTERFACE": "pcan"}, "not supported"),
    ],
)
def test_unsafe_or_malformed_bus_settings_are_refused(env, needle) -> None:
    with pytest.raises(BusError, match=needle):
        resolve(BusConfig(), environ=env)


def test_config_refuses_a_hop_limit_other_than_zero() -> None:
    with pytest.raises(ConfigError, match=r"bus.hop_limit: must be one of 0"):
        build(BusConfig, {"hop_limit": 1}, "bus")


def test_missing_socketcan_interface_is_one_line_naming_the_fix() -> None:
    with pytest.raises(BusError) as exc:
        open_bus(BusSettings("socketcan", "vcan9", {"fd": False}), "t")
    msg = str(exc.value)
    assert "\n" not in msg and "vcan9" in msg
    assert "ip link add dev vcan9 type vcan" in msg or "no SocketCAN" in msg


@pytest.mark.slow
def test_motorsim_on_a_missing_bus_exits_2_with_one_line(tmp_path) -> None:
    r = subprocess.run(
        [exe("exo-motorsim"), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=30,
        env={**BusUnderTest.make("udp").child_env(), "CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "vcan9"},
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "vcan9" in lines[0]


@pytest.mark.slow
@pytest.mark.parametrize("where", ["kernel", "userspace"])
def test_own_echoes_are_dropped_on_udp_multicast(where, monkeypatch) -> None:
    """Every member of the group hears a frame, its sender too: the kernel drops the
    sender's own (a socket filter on its tag), or, where none can be attached,
    CanLink.recv does; the other member gets every frame either way."""
    import exoctl.wire.bus as busmod

    if where == "userspace":
        monkeypatch.setattr(busmod, "_drop_own_echoes", lambda bus, tag: False)
    port = free_udp_port()
    s = BusSettings("udp_multicast", "239.74.163.2", {"port": port, "hop_limit": 0, "fd": False})
    a, b = open_bus(s, "a"), open_bus(s, "b")
    try:
        assert a.echo_filter == b.echo_filter == where
        for i in range(5):
            assert a.send(1, bytes([i] * 8))
        assert b.send(2, b"\x09" * 8)
        got_b = [bytes(m.data) for m in iter(lambda: b.recv(0.2), None)]
        assert got_b == [bytes([i] * 8) for i in range(5)]  # all of a's, none of its own
        got_a = [bytes(m.data) for m in iter(lambda: a.recv(0.2), None)]
        assert got_a == [b"\x09" * 8]
        assert a.stats()["echoes_dropped"] == (5 if where == "userspace" else 0)
    finally:
        a.close()
        b.close()


def test_udp_multicast_never_leaves_the_host() -> None:
    """TTL 0 on the socket python-can opened (the kernel then loops back only)."""
    import socket

    port = free_udp_port()
    link = open_bus(BusSettings("udp_multicast", "239.74.163.2", {"port": port, "hop_limit": 0, "fd": False}), "t")
    try:
        sock = link.bus._multicast._socket
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
    finally:
        link.close()


@pytest.mark.every_python
def test_the_controllers_error_frames_are_a_state_said_once_per_change() -> None:
    """The kernel's error frames (linux/can/error.h): warning, passive, bus-off said once each,
    a restart (or any frame heard) back on the bus."""
    from exoctl.wire.bus_errors import (
        CAN_ERR_BUSOFF,
        CAN_ERR_CRTL,
        CAN_ERR_CRTL_ACTIVE,
        CAN_ERR_CRTL_TX_PASSIVE,
        CAN_ERR_CRTL_TX_WARNING,
        CAN_ERR_RESTARTED,
        ControllerState,
    )

    c = ControllerState()
    crtl = lambda bits: bytes([0, bits, 0, 0, 0, 0, 0, 0])  # noqa: E731 - the controller byte, four uses
    said = [
        c.take(CAN_ERR_CRTL, crtl(CAN_ERR_CRTL_TX_WARNING)),
        c.take(CAN_ERR_CRTL, crtl(CAN_ERR_CRTL_TX_WARNING)),
        c.take(CAN_ERR_CRTL, crtl(CAN_ERR_CRTL_TX_PASSIVE)),
        c.take(CAN_ERR_BUSOFF | CAN_ERR_CRTL, crtl(CAN_ERR_CRTL_TX_PASSIVE)),
        c.take(CAN_ERR_BUSOFF, bytes(8)),
    ]
    assert [s[0] if s else None for s in said] == ["warning", None, "warning", "error", None], said
    assert said[3] is not None and said[3][1].startswith("bus-off") and c.bus_off and c.bus_offs == 1
    restarted = c.take(CAN_ERR_RESTARTED, bytes(8))
    assert restarted == ("info", "restarted: the controller is back on the bus (error-active)") and not c.bus_off
    assert not c.passive and c.take(CAN_ERR_CRTL, crtl(CAN_ERR_CRTL_ACTIVE)) is None
    c.take(CAN_ERR_BUSOFF, bytes(8))
    c.heard()  # a reply from a driver: the controller restarted though its error frame was lost
    assert not c.bus_off and c.error_frames == 8 and c.restarts == 1
