"""The SocketCAN interface as the kernel reports it (wire/link_state.py): what the daemon reads
of `ip -details link show`, and what it refuses to start on. The replies below are in
iproute2 6.1's form (Debian 12's; ip/iplink_can.c prints the same fields since 4.x)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from conftest import CONFIG, exe

from exoctl.wire.link_state import LinkStateError, parse_ip_details, refusal, warnings

CAN0_OK = """\
3: can0: <NOARP,UP,LOWER_UP,ECHO> mtu 16 qdisc pfifo_fast state UP mode DEFAULT group default qlen 10
    link/can  promiscuity 0 allmulti 0 minmtu 0 maxmtu 0
    can state ERROR-ACTIVE (berr-counter tx 0 rx 0) restart-ms 100
\t  bitrate 1000000 sample-point 0.750
\t  tq 62 prop-seg 5 phase-seg1 6 phase-seg2 4 sjw 1 brp 1
\t  mcp251x: tseg1 3..16 tseg2 2..8 sjw 1..4 brp 1..64 brp-inc 1
\t  clock 8000000 numtxqueues 1 numrxqueues 1 gso_max_size 65536 gso_max_segs 65535
"""


def reply(state: str = "ERROR-ACTIVE", bitrate: int = 1_000_000, restart_ms: int = 100, up: bool = True) -> str:
    text = CAN0_OK.replace("state ERROR-ACTIVE", f"state {state}").replace("restart-ms 100", f"restart-ms {restart_ms}")
    text = text.replace("bitrate 1000000", f"bitrate {bitrate}")
    return text if up else text.replace("<NOARP,UP,LOWER_UP,ECHO>", "<NOARP,ECHO>").replace("state UP", "state DOWN")


VCAN0 = """\
4: vcan0: <NOARP,UP,LOWER_UP> mtu 72 qdisc noqueue state UNKNOWN mode DEFAULT group default qlen 1000
    link/can  promiscuity 0 allmulti 0 minmtu 0 maxmtu 0
    vcan numtxqueues 1 numrxqueues 1 gso_max_size 65536 gso_max_segs 65535 tso_max_size 65536
"""

CAN_FD = """\
5: can1: <NOARP,UP,LOWER_UP,ECHO> mtu 72 qdisc pfifo_fast state UP mode DEFAULT group default qlen 10
    link/can  promiscuity 0 minmtu 0 maxmtu 0
    can <FD> state ERROR-PASSIVE (berr-counter tx 128 rx 0) restart-ms 0
\t  bitrate 500000 sample-point 0.800
\t  tq 25 prop-seg 31 phase-seg1 32 phase-seg2 16 sjw 1 brp 1
\t  dbitrate 2000000 dsample-point 0.750
"""


def test_a_can_controller_up_at_the_configured_rate_is_read_and_accepted() -> None:
    s = parse_ip_details("can0", CAN0_OK)
    assert (s.kind, s.up, s.can_state, s.bitrate, s.restart_ms) == ("can", True, "ERROR-ACTIVE", 1_000_000, 100)
    assert refusal(s, 1_000_000) is None and warnings(s) == []


def test_another_bit_rate_is_refused_in_one_line_naming_both_and_the_fix() -> None:
    why = refusal(parse_ip_details("can0", reply(bitrate=500_000)), 1_000_000)
    assert why is not None and "\n" not in why
    assert "500000 bit/s" in why and "bus.bitrate is 1000000" in why and "bitrate 1000000 restart-ms 100" in why


@pytest.mark.parametrize("state", ["BUS-OFF", "STOPPED", "SLEEPING"])
def test_a_controller_that_cannot_send_is_refused(state: str) -> None:
    why = refusal(parse_ip_details("can0", reply(state=state)), 1_000_000)
    assert why is not None and state in why and "\n" not in why


def test_a_down_interface_is_refused_with_the_command_that_brings_it_up() -> None:
    why = refusal(parse_ip_details("can0", reply(state="STOPPED", up=False)), 1_000_000)
    assert why == "can0 is down: ip link set can0 up type can bitrate 1000000 restart-ms 100"
    down_vcan = VCAN0.replace("<NOARP,UP,LOWER_UP>", "<NOARP>").replace("UNKNOWN", "DOWN")
    assert refusal(parse_ip_details("vcan0", down_vcan), 1_000_000) == "vcan0 is down: ip link set vcan0 up"


def test_no_automatic_restart_and_error_passive_are_said_and_started_on() -> None:
    s = parse_ip_details("can1", CAN_FD)
    assert (s.can_state, s.bitrate, s.restart_ms) == ("ERROR-PASSIVE", 500_000, 0)  # the nominal rate, not dbitrate
    assert refusal(s, 500_000) is None
    said = warnings(s)
    assert len(said) == 2 and "restart-ms 0" in said[0] and "ERROR-PASSIVE" in said[1]


def test_a_virtual_interface_has_nothing_to_check_but_being_up() -> None:
    s = parse_ip_details("vcan0", VCAN0)
    assert (s.kind, s.controller, s.up, s.can_state, s.bitrate) == ("vcan", False, True, None, None)
    assert refusal(s, 1_000_000) is None and warnings(s) == []


@pytest.mark.parametrize("text", ["", 'Device "can0" does not exist.\n', VCAN0])
def test_a_reply_naming_no_such_interface_is_an_error(text: str) -> None:
    with pytest.raises(LinkStateError):
        parse_ip_details("can0", text)


@pytest.mark.slow
def test_exoctld_on_a_can0_at_another_rate_exits_2_naming_it_before_any_frame(tmp_path: Path) -> None:
    """The daemon reads the link before it opens the bus: an `ip` that answers as a can0 at
    500 kbit/s (this kernel has no can0) makes it exit 2 with that line, nothing opened."""
    (tmp_path / "bin").mkdir()
    (tmp_path / "reply.txt").write_text(reply(bitrate=500_000))
    fake_ip = tmp_path / "bin" / "ip"
    fake_ip.write_text(f'#!/bin/sh\ncat "{tmp_path / "reply.txt"}"\n')
    fake_ip.chmod(0o755)
    overlay = tmp_path / "can0.toml"
    overlay.write_text('[bus]\ninterface = "socketcan"\nchannel = "can0"\n')
    env = dict(os.environ, PATH=f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}")
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG"):
        env.pop(var, None)
    r = subprocess.run(
        [exe("exoctld"), "--config", str(CONFIG), "--config", str(overlay), "--no-zenoh", "--no-mcap"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        cwd=tmp_path,
    )
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("exoctld: can0 runs at 500000 bit/s and the config's bus.bitrate is 1000000"), r.stderr
    assert "motors answered" not in r.stderr and "handshake" not in r.stderr.lower()
