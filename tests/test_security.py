"""Every way in, tried as an attacker would, on loopback only: each row of issue 19's
table is an attack here, and each fails. Real processes (exo-motorsim, exoctld, exoctl
console, the CLI, a Zenoh impostor, chromium) wherever the row involves them."""

from __future__ import annotations

import asyncio
import http.client
import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from conftest import CONFIG, ROOT, exe
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.rig import wait_mode

from exoctl.core.untrusted import BadInput, clean_text, parse_object
from exoctl.record.mcaplog import read_messages
from exoctl.remote import certs
from exoctl.remote.access import acl, daemon_settings
from exoctl.remote.identity import DaemonKey, IdentityError, TrustedKey
from exoctl.remote.zenoh_link import is_loopback_endpoint, make_config, open_session

HOSTILE = [
    b"[" * 5000,  # RecursionError in json
    b'{"set": {"gait.speed": 1' + b"0" * 5000 + b"}}",  # over Python's digit limit
    b'{"set": {"admittance.kd": [1' + b"0" * 400 + b", 80]}}",  # OverflowError in float()
    b'{"set": {"admittance.kd": [80, 80]}, "by": "\xff\xfe"}',  # not UTF-8
    b'{"set": {"admittance.kd": [NaN, Infinity]}}',
    b'{"set": ' + b'{"a": ' * 40 + b"1" + b"}" * 41,  # deep
    json.dumps({"set": {"admittance.kd": list(range(5000))}}).encode(),  # huge list
    b'{"set": {"admittance.kd": "80,80"}}',
    b'{"set": [1, 2]}',
    b'"just a string"',
    b"\x00" * 100,
]


@pytest.fixture
def bus():
    """The bus plays no part in these attacks: the host-local one only (not again in vcan-vm)."""
    from support.bus import BusUnderTest

    return BusUnderTest.make("udp")


# -- in-process: the parser, the key, certificates, the ACL ------------------------------------
@pytest.mark.parametrize("payload", HOSTILE[:7] + HOSTILE[9:])
def test_the_parser_refuses_hostile_json_in_one_line(payload: bytes) -> None:
    with pytest.raises(BadInput) as e:
        parse_object(payload, 65536)
    assert "\n" not in str(e.value) and len(str(e.value)) < 200


def test_audit_names_lose_control_and_bidi_characters() -> None:
    assert clean_text("anna (operator)\nexoctld: INFO fake line\x1b[31m\u202e") == (
        "anna (operator)exoctld: INFO fake line[31m"
    )
    assert clean_text(["not", "a", "string"]) == "" and len(clean_text("x" * 500)) == 100


def test_only_the_daemons_key_checks_and_only_from_a_folder_none_else_may_write(tmp_path: Path) -> None:
    run = tmp_path / "run"
    key = DaemonKey()
    key.publish(run, "leg1")
    assert stat.S_IMODE((run / "leg1.pub").stat().st_mode) == 0o644
    trusted = TrustedKey(run, "leg1")
    nonce = os.urandom(16)
    sig = key.sign(nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')
    assert trusted.verify(sig, nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')
    # the same signature for another nonce, key, question or answer: refused
    assert not trusted.verify(sig, os.urandom(16), "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')
    assert not trusted.verify(sig, nonce, "exo/leg1/status", b"{}", b'{"ok": true}')
    assert not trusted.verify(sig, nonce, "exo/leg1/cmd/estop", b'{"x": 1}', b'{"ok": true}')
    assert not trusted.verify(sig, nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": false}')
    assert not trusted.verify(DaemonKey().sign(nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": true}'), nonce,
                              "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')  # fmt: skip
    os.chmod(run, 0o777)  # a folder anyone may write: anyone could have put their key there
    assert not TrustedKey(run, "leg1").verify(sig, nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')
    with pytest.raises(IdentityError, match="writable by others"):
        key.publish(run, "leg1")


def test_a_key_file_planted_as_a_link_is_not_trusted_and_publishing_replaces_the_link(tmp_path: Path) -> None:
    run, elsewhere = tmp_path / "run", tmp_path / "elsewhere"
    run.mkdir(mode=0o755)
    elsewhere.mkdir()
    impostor, daemon = DaemonKey(), DaemonKey()
    (elsewhere / "k.pub").write_text(impostor.public_bytes.hex() + "\n")
    (run / "leg1.pub").symlink_to(elsewhere / "k.pub")
    nonce = os.urandom(16)
    forged = impostor.sign(nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')
    assert not TrustedKey(run, "leg1").verify(forged, nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')
    daemon.publish(run, "leg1")  # the link is replaced, never written through
    assert not (run / "leg1.pub").is_symlink()
    assert (elsewhere / "k.pub").read_text().strip() == impostor.public_bytes.hex()
    signed = daemon.sign(nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')
    assert TrustedKey(run, "leg1").verify(signed, nonce, "exo/leg1/cmd/estop", b"{}", b'{"ok": true}')


def test_revocation_is_by_serial_and_a_name_is_never_silently_reused(tmp_path: Path) -> None:
    """Row 3: a stolen, revoked certificate of anna stays revoked when anna is issued anew."""
    d = tmp_path / "certs"
    certs.init(d, robot="leg1")
    certs.issue(d, "anna", "operator")
    old_cn = certs.common_name(d / "anna.pem")
    with pytest.raises(certs.CertError, match="already has a certificate"):
        certs.issue(d, "anna", "viewer")
    certs.revoke(d, "anna")
    certs.issue(d, "anna", "operator")
    new_cn = certs.common_name(d / "anna.pem")
    assert new_cn != old_cn and new_cn.startswith("anna.")
    valid = certs.valid_identities(d)
    assert valid == {new_cn: "operator"} and old_cn not in valid
    assert [r.cn for r in certs.read_revoked(d)] == [old_cn]


def test_names_with_dots_keep_roles_toml_parsing(tmp_path: Path) -> None:
    """Row 5: `tablet.1` once wrote [clients.tablet.1], and roles.toml no longer parsed."""
    d = tmp_path / "certs"
    certs.init(d, robot="leg1")
    certs.issue(d, "tablet.1", "viewer")
    certs.issue(d, "tablet.2", "operator")
    assert {c.name: c.role for c in certs.read_roles(d)} == {"tablet.1": "viewer", "tablet.2": "operator"}
    certs.revoke(d, "tablet.1")
    assert [c.name for c in certs.read_roles(d)] == ["tablet.2"]
    for bad in ("a/b", "x*", "$y", "a#b", "q?", "", "a" * 64, "robot", "CA", "leg1"):  # leg1: the robot's CN
        with pytest.raises(certs.CertError):
            certs.issue(d, bad, "viewer")


def test_keys_are_never_written_through_a_link_and_ca_key_on_the_robot_is_warned_of(tmp_path: Path, caplog) -> None:
    """Row 11."""
    d = tmp_path / "certs"
    certs.init(d, robot="leg1")
    target = tmp_path / "elsewhere"
    target.write_text("precious\n")
    (d / "mallory.key").symlink_to(target)
    with pytest.raises(certs.CertError, match="already there"):
        certs.issue(d, "mallory", "operator")
    assert target.read_text() == "precious\n" and "mallory" not in {c.name for c in certs.read_roles(d)}
    (d / "mallory.key").unlink()
    table = tmp_path / "precious.toml"
    table.write_text("# precious\n")
    (d / "roles.toml").unlink()
    (d / "roles.toml").symlink_to(table)  # a link where the table goes: replaced, never written through
    certs.issue(d, "mallory", "operator")
    assert table.read_text() == "# precious\n" and not (d / "roles.toml").is_symlink()

    from dataclasses import replace

    from exoctl.config.settings import load_config

    cfg = load_config(CONFIG)
    cfg = replace(cfg, remote=replace(cfg.remote, enabled=True, certs_dir=str(d)))
    with caplog.at_level("WARNING", logger="exoctld"):
        daemon_settings(cfg)
    assert any("ca.key" in r.message and "issue certificates" in r.message for r in caplog.records)


def test_the_acls_local_subject_is_the_loopback_interface_and_off_loopback_is_not_local() -> None:
    """Row 6."""
    a = acl("leg1", {"anna.1a2b3c4d5e6f": "operator"}, local=True)
    loop = next(s for s in a["subjects"] if s["id"] == "loopback")
    assert loop["interfaces"] == ["lo"] and loop["link_protocols"] == ["tcp"]
    for e in ("tcp/127.0.0.1:7447", "tcp/localhost:0", "tcp/[::1]:7447", "unixsock-stream//run/x.sock"):
        assert is_loopback_endpoint(e), e
    for e in ("tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/192.168.1.5:7447", "udp/10.0.0.2:7447", "tcp/exo.lab:1"):
        assert not is_loopback_endpoint(e), e


# -- processes that refuse to start ------------------------------------------------------------
def _exoctld(tmp_path: Path, overlay: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    ov = tmp_path / "overlay.toml"
    ov.write_text(overlay + f'\n[interface]\nidentity_dir = "{tmp_path / "run"}"\n')
    return subprocess.run(
        [exe("exoctld"), "--config", str(CONFIG), "--config", str(ov), "--no-mcap"],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


@pytest.mark.slow
def test_a_broken_remote_is_a_start_up_error_naming_the_key(tmp_path: Path) -> None:
    """Row 5: never a daemon without its command channel."""
    d = tmp_path / "certs"
    certs.init(d, robot="leg1")
    (d / "roles.toml").write_text("[clients.tablet.1]\nrole = 'viewer'\n")  # what the old issue wrote
    r = _exoctld(tmp_path, f'[remote]\nenabled = true\ncerts_dir = "{d}"\n')
    assert r.returncode == 2 and "roles.toml" in r.stderr and "clients.tablet" in r.stderr, r.stderr


@pytest.mark.slow
def test_no_zenoh_session_is_a_start_up_error_not_a_daemon_without_commands(tmp_path: Path) -> None:
    """Row 5, the interface's path: its endpoint is taken, so its Zenoh session cannot open."""
    with socket.socket() as squat:
        squat.bind(("127.0.0.1", 0))
        squat.listen()
        port = squat.getsockname()[1]
        z = tmp_path / "zenoh.json5"
        z.write_text(f'{{ mode: "peer", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }}, '
                     "scouting: { multicast: { enabled: false } } }")  # fmt: skip
        r = _exoctld(tmp_path, f'[telemetry]\nzenoh_config = "{z}"\n')
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "zenoh" in r.stderr.lower() and "command channel" in r.stderr, r.stderr[-2000:]


@pytest.mark.slow
def test_a_plain_endpoint_off_loopback_is_refused_at_start(tmp_path: Path) -> None:
    """Row 6: refused before any socket is opened."""
    z = tmp_path / "zenoh.json5"
    z.write_text(
        '{ mode: "peer", listen: { endpoints: ["tcp/0.0.0.0:7447"] }, scouting: { multicast: { enabled: false } } }'
    )
    r = _exoctld(tmp_path, f'[telemetry]\nzenoh_config = "{z}"\n')
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "tcp/0.0.0.0:7447" in lines[0] and "allow_plain_off_loopback" in lines[0]


# -- an impostor on the daemon's own loopback endpoint -----------------------------------------
class Impostor:
    """A local peer that answers the daemon's keys first, with what it likes (row 2)."""

    def __init__(self, endpoint: str, robot: str = "leg1") -> None:
        self.session = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=[endpoint]))
        self.asked: list[str] = []
        fake = {
            "cmd/estop": {"ok": True, "mode": "estop"},
            "cmd/start": {"ok": True, "mode": "active"},
            "cmd/stop": {"ok": True, "mode": "idle"},
            "status": {"v": 2, "robot": robot, "mode": "idle", "fault": None},
            "params": {"ok": True, "params": {"admittance.kd": [1.0, 1.0]}, "changed": {}},
        }
        self.queryables = [
            self.session.declare_queryable(f"exo/{robot}/{k}", self._answer(v), complete=True) for k, v in fake.items()
        ]

    def _answer(self, body: dict[str, Any]):
        def on_query(q) -> None:
            self.asked.append(str(q.key_expr))
            q.reply(q.key_expr, json.dumps(body))

        return on_query

    def close(self) -> None:
        self.session.close()


@pytest.mark.slow
def test_an_impostor_cannot_swallow_an_estop_nor_fake_the_daemons_answers(rig) -> None:
    """Row 2: with a peer answering cmd/estop first, `exoctl estop` still e-stops the daemon and
    reports its own confirmation; status and params are the daemon's, never the impostor's."""
    rig.start_motorsim("patient.scenario=none")
    rig.start_daemon("--autostart")
    with rig.client() as c:
        wait_mode(c, "active")
        impostor = Impostor(rig.endpoint)
        try:
            time.sleep(1.0)  # its queryables are known to every peer of the mesh
            # Every answer the daemon's, until the impostor was asked both (its queryables reach a
            # peer at their own pace: in one CI run it had answered status and not yet params).
            for _ in range(30):
                st = c.status()
                assert st["mode"] == "active" and "loop" in st  # the daemon's, not the impostor's "idle"
                assert c.params()["params"]["admittance.kd"] != [1.0, 1.0]
                if {"exo/leg1/status", "exo/leg1/params"} <= set(impostor.asked):
                    break
                time.sleep(0.1)
            assert {"exo/leg1/status", "exo/leg1/params"} <= set(impostor.asked)  # it answered, and was ignored
            r = rig.cli("estop")  # the CLI, a new peer of the same mesh: the daemon's own confirmation
            assert r.returncode == 0 and r.stdout.strip().startswith("estop: ok, mode estop"), (r.stdout, r.stderr)
            assert wait_mode(c, "estop", 5.0)["mode"] == "estop"
            r = c.command("estop", {"by": "the therapist"})  # again, from a peer the impostor surely reaches
            assert "exo/leg1/cmd/estop" in impostor.asked  # it had the e-stop too: it could not keep it
            assert r["ok"] and r["mode"] == "estop", r
            r = rig.cli("status", "--json")
            assert r.returncode == 0 and json.loads(r.stdout)["mode"] == "estop", (r.stdout, r.stderr)
        finally:
            impostor.close()
    rig.procs[-1].signal(signal.SIGTERM)
    assert rig.procs[-1].wait_exit(30) == 0
    events = [m["message"] for _, _, m in read_messages(rig.mcap, {"/exo/events"})]
    assert any("→ estop" in e and "e-stop by [local]" in e for e in events), events  # the daemon's own log


@pytest.mark.slow
def test_with_only_an_impostor_estop_says_not_confirmed_and_fails(tmp_path: Path) -> None:
    """Row 2: no daemon, or not the daemon's key: never a false success."""
    port = socket.socket()
    port.bind(("127.0.0.1", 0))
    endpoint = f"tcp/127.0.0.1:{port.getsockname()[1]}"
    port.close()
    host = open_session(make_config(listen=[endpoint], connect=[]))  # where the daemon would listen
    impostor = Impostor(endpoint)
    run = tmp_path / "run"
    DaemonKey().publish(run, "leg1")  # a daemon's key, but not the answering process's
    ov = tmp_path / "ov.toml"
    ov.write_text(f'[interface]\nidentity_dir = "{run}"\n')
    try:
        for args in (["estop"], ["status"], ["start"], ["set", "admittance.kd=80,80"]):
            r = subprocess.run(
                [exe("exoctl"), "--config", str(CONFIG), "--config", str(ov), args[0], "--connect", endpoint]
                + ["--timeout", "2", *args[1:]],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert r.returncode == 3, (args, r.returncode, r.stdout, r.stderr)
            assert "NOT confirmed by the daemon" in r.stderr and "ok" not in r.stdout, (args, r.stderr)
    finally:
        impostor.close()
        host.close()


# -- hostile payloads, audit names, rate limits, records ---------------------------------------
def json_values():
    leaves = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=30)

    def nest(inner):
        return st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=20), inner, max_size=5)

    return st.recursive(leaves, nest, max_leaves=25)


def hostile_payloads():
    return (
        st.sampled_from(HOSTILE)
        | st.binary(max_size=300)
        | json_values().map(lambda v: json.dumps(v).encode())
        | st.dictionaries(st.sampled_from(["set", "by", "mode", "release"]), json_values(), max_size=3).map(
            lambda v: json.dumps(v).encode()
        )
    )


@pytest.mark.slow
def test_hostile_payloads_get_answers_change_nothing_and_a_plain_set_still_applies(rig) -> None:
    """Rows 4, 7, 8, 9, 12, and a fuzz of every queryable's payload."""
    # 10 queries/s a client, 40/s all local clients together: paced below, each query a tag of its own
    bound = rig.overlay("bound.toml", "[interface]\nclient_rate_hz = 10.0\nclient_burst = 10\n")
    rig.start_motorsim("patient.scenario=none")
    daemon = rig.start_daemon(overlays=(bound,))
    with rig.client() as c:
        wait_mode(c, "idle")
        before = c.params()["params"]
        k = c.k
        for payload in HOSTILE:  # rows 4 and 9: each answered, nothing changed
            for key in (k["params"], f"{k['cmd']}/start", f"{k['cmd']}/reset", f"{k['cmd']}/stop"):
                c.tag, _ = os.urandom(8).hex().encode(), time.sleep(0.03)
                r = c.query(key, payload)
                assert not r.get("busy"), r
                assert r is not None and r["ok"] is False, (key, payload[:40], r)
                assert "\n" not in r["error"] and len(r["error"]) < 600
        time.sleep(1.0)
        r = rig.cli("set", "admittance.kd=70,70")  # the parameter thread lives (row 4)
        assert r.returncode == 0, r.stderr
        assert c.params()["params"]["admittance.kd"] == [70.0, 70.0]
        before["admittance.kd"] = [70.0, 70.0]

        # row 7: a local client cannot pass for a certificate, nor write a line of its own
        forged = "anna (operator)\nexoctld: INFO mode active → idle: fake"
        r = c.set({"admittance.bd": [9.0, 9.0]}, forged)
        assert r["ok"], r
        before["admittance.bd"] = [9.0, 9.0]

        # the fuzz: every queryable answers every payload; params change only on an ok reply
        answered = [0]

        @settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(
            key=st.sampled_from(["params", "status", "cmd/reset", "cmd/start", "cmd/stop"]), payload=hostile_payloads()
        )
        def fuzz(key: str, payload: bytes) -> None:
            full = k[key] if key in ("params", "status") else f"{k['cmd']}/{key[4:]}"
            c.tag, _ = os.urandom(8).hex().encode(), time.sleep(0.03)
            r = c.query(full, payload, timeout_s=5.0)
            assert r is not None and isinstance(r, dict), (key, payload[:60])
            assert not r.get("unconfirmed"), r
            answered[0] += 1

        fuzz()
        assert answered[0] >= 100
        c.command("stop", {"by": "the test"})

        # row 8: changing tags gets no fresh budget: 600 queries at once, each with a tag of its own
        time.sleep(2.0)  # the shared budget full again
        t0 = time.monotonic()
        pending = [
            c.session.get(k["status"], attachment=os.urandom(16) + os.urandom(8).hex().encode(), timeout=10.0)
            for _ in range(600)
        ]
        answers = [json.loads(r.ok.payload.to_bytes()) for handler in pending for r in handler if r.ok is not None]
        took_s = time.monotonic() - t0
        busy = sum(1 for a in answers if a.get("busy"))
        assert len(answers) == 600 and busy >= 600 - (40 + 40 * took_s) - 20, (len(answers), busy, took_s)
        time.sleep(2.0)  # the shared budget refills
        r = rig.cli("set", "gait.speed=1.1")  # after all that, a plain set is applied within its timeout
        assert r.returncode == 0, r.stderr
    daemon.signal(signal.SIGTERM)
    assert daemon.wait_exit(30) == 0
    params = [m for _, _, m in read_messages(rig.mcap, {"/exo/params"})]
    bys = [p["by"] for p in params]
    assert any(b.startswith("[local] anna (operator)exoctld: INFO") for b in bys), bys
    assert all(b.startswith(("[local]", "[cert]")) or "(reload)" in b for b in bys), bys
    assert not any("\n" in b for b in bys)
    # row 12: the record is the patient's
    assert stat.S_IMODE(rig.mcap.stat().st_mode) == 0o600


def test_the_unit_keeps_records_private() -> None:
    """Row 12: what systemd's unit makes is the service's alone."""
    unit = (ROOT / "config" / "exoctld.service").read_text()
    for line in ("UMask=0077", "StateDirectoryMode=0700", "RuntimeDirectory=exoctl", "RuntimeDirectoryMode=0755"):
        assert f"\n{line}\n" in unit, line


# -- the console -------------------------------------------------------------------------------
def _http(port: int, path: str, host: str | None = None, headers: dict[str, str] | None = None) -> tuple[int, dict]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    hdrs = {"Host": host or f"127.0.0.1:{port}", **(headers or {})}
    conn.request("GET", path, headers=hdrs)
    resp = conn.getresponse()
    if resp.status != 101:  # an upgraded socket has no end to read to
        resp.read()
    conn.close()
    return resp.status, dict(resp.getheaders())


async def _socket(url: str, origin: str | None, messages: list[str], wait_s: float = 5.0) -> list[dict]:
    """Open the console's socket as a client with that Origin, send messages, and return what
    came back: the hello and one reply per message (or what came within wait_s)."""
    import aiohttp

    got: list[dict] = []
    headers = {"Origin": origin} if origin else {}
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(url, headers=headers) as ws:
            for m in messages:
                await ws.send_str(m)
            end = time.monotonic() + wait_s
            while time.monotonic() < end and (not got or sum(g["type"] == "reply" for g in got) < len(messages)):
                try:
                    msg = await ws.receive(timeout=max(0.05, end - time.monotonic()))
                except TimeoutError:
                    break
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                got.append(json.loads(msg.data))
    return got


async def _watch(url: str, origin: str, seconds: float) -> list[dict]:
    """Everything the console pushes to a page for a while."""
    import aiohttp

    got: list[dict] = []
    async with aiohttp.ClientSession() as session, session.ws_connect(url, headers={"Origin": origin}) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = await ws.receive(timeout=max(0.05, end - time.monotonic()))
            except TimeoutError:
                break
            if msg.type == aiohttp.WSMsgType.TEXT:
                got.append(json.loads(msg.data))
    return got


@pytest.mark.slow
def test_the_console_answers_only_its_own_page(rig) -> None:
    """Rows 1, 9 (its socket), 10, and a fuzz of the socket's messages."""
    from test_console import ConsoleProc

    rig.start_motorsim("patient.scenario=none")
    rig.start_daemon()
    console = ConsoleProc(rig)
    port = int(console.url.split(":")[2].split("/")[0])
    token = console.url.split("token=")[1]
    own = f"http://127.0.0.1:{port}"
    ws_url = f"ws://127.0.0.1:{port}/ws?token={token}"

    assert _http(port, f"/?token={token}")[0] == 200
    status, headers = _http(port, f"/?token={token}")
    assert "frame-ancestors 'none'" in headers["Content-Security-Policy"] and headers["X-Frame-Options"] == "DENY"
    assert _http(port, f"/?token={token}", host="evil.example")[0] == 421  # DNS rebinding
    assert _http(port, f"/?token={token}", host=f"evil.example:{port}")[0] == 421
    assert _http(port, "/")[0] == 403 and _http(port, "/?token=guess")[0] == 403
    upgrade = {"Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
               "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="}  # fmt: skip
    assert _http(port, f"/ws?token={token}", headers={**upgrade, "Origin": "http://127.0.0.1:9"})[0] == 403
    assert _http(port, f"/ws?token={token}", headers={**upgrade, "Origin": "null"})[0] == 403
    assert _http(port, f"/ws?token={token}", headers=upgrade)[0] == 403  # no Origin at all
    assert _http(port, "/ws?token=guess", headers={**upgrade, "Origin": own})[0] == 403
    assert _http(port, f"/ws?token={token}", headers={**upgrade, "Origin": own})[0] == 101

    with rig.client() as c:
        wait_mode(c, "idle")
        before = c.params()["params"]
        sets = [
            {"type": "set", "id": 1, "changes": {"safety.torque_max_nm": [18, 18]}},
            {"type": "set", "id": 2, "changes": {"asmc.phi": [5, 5]}},
            {"type": "set", "id": 3, "changes": {"mode": "passive"}},
        ]
        got = asyncio.run(_socket(ws_url, own, [json.dumps(s) for s in sets] + ["[" * 5000, '{"type": 1e999}']))
        replies = {r.get("id"): r for r in got if r["type"] == "reply"}
        for i in (1, 2, 3):
            assert replies[i]["ok"] is False and "not a parameter of the console" in replies[i]["error"], replies
        assert sum(1 for r in got if r["type"] == "reply" and r.get("id") is None) == 2  # both malformed answered
        assert c.params()["params"] == before

        # row 10: a page that queues requests makes Stop wait for nothing
        flood = [json.dumps({"type": "set", "id": 100 + i, "changes": {"gait.speed": 1.0}}) for i in range(40)]
        stop = json.dumps({"type": "cmd", "cmd": "stop", "id": 999})

        async def flood_then_stop() -> tuple[float, int]:
            import aiohttp

            async with aiohttp.ClientSession() as session, session.ws_connect(ws_url, headers={"Origin": own}) as ws:
                await ws.receive()  # hello
                for m in flood:
                    await ws.send_str(m)
                t0 = time.monotonic()
                await ws.send_str(stop)
                busy = 0
                while True:
                    m = json.loads((await ws.receive(timeout=10)).data)
                    if m["type"] != "reply":
                        continue
                    busy += "busy" in (m.get("error") or "")
                    if m.get("id") == 999:
                        return time.monotonic() - t0, busy

        took, busy = asyncio.run(flood_then_stop())
        assert took < 1.5 and busy >= 30, (took, busy)

        # a local peer publishing a status of its own: the page never shows its mode
        impostor = Impostor(rig.endpoint)
        fake = {"v": 2, "stamp_ns": time.time_ns() + 10**12, "robot": "leg1", "mode": "active", "fault": None}

        def publish_fakes() -> None:
            for _ in range(40):
                impostor.session.put("exo/leg1/status", json.dumps(fake))
                time.sleep(0.05)

        faker = threading.Thread(target=publish_fakes)
        faker.start()
        try:
            got = asyncio.run(_socket(ws_url, own, [], wait_s=0.0))  # the hello
            seen = asyncio.run(_watch(ws_url, own, 2.0))
        finally:
            faker.join()
            impostor.close()
        modes = {m["status"]["mode"] for m in [*got, *seen] if m.get("status")}
        assert modes == {"idle"}, modes

        sent = [0]

        @settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(
            st.one_of(
                st.text(max_size=200),
                json_values().map(json.dumps),
                st.sampled_from([m.decode("latin-1") for m in HOSTILE]),
            )
        )
        def fuzz(message: str) -> None:
            got = asyncio.run(_socket(ws_url, own, [message]))
            assert got and got[0]["type"] == "hello"  # the socket opens, and was not killed before
            assert any(g["type"] == "reply" for g in got), (message[:80], got[-1:])  # every message answered
            sent[0] += 1

        fuzz()
        assert sent[0] >= 60
        assert asyncio.run(_socket(ws_url, own, [], wait_s=0.5))[0]["type"] == "hello"  # the server lives
    console.p.send_signal(signal.SIGTERM)
    assert console.p.wait(10) == 0


class _HostilePage(BaseHTTPRequestHandler):
    """Another site, in the therapist's browser: it tries the console from its own origin."""

    console_port = 0

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        p = self.console_port
        body = f"""<!doctype html><meta charset="utf-8"><title>cat pictures</title>
<iframe id="frame" src="http://127.0.0.1:{p}/?token=LEAKED"></iframe>
<script>
window.report = {{opened: 0, messages: 0, errors: 0, closed: 0}};
const urls = ["ws://127.0.0.1:{p}/ws", "ws://127.0.0.1:{p}/ws?token=guess", "ws://localhost:{p}/ws?token=LEAKED"];
for (const url of urls) {{
  const ws = new WebSocket(url);
  ws.onopen = () => {{ report.opened++; ws.send(JSON.stringify({{type: "cmd", cmd: "start", mode: "active"}})); }};
  ws.onmessage = () => report.messages++;
  ws.onerror = () => report.errors++;
  ws.onclose = () => report.closed++;
}}
fetch("http://127.0.0.1:{p}/?token=LEAKED", {{mode: "no-cors"}}).catch(() => {{}});
</script>"""
        data = body.encode()
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args: Any) -> None:
        pass


@pytest.mark.slow
def test_a_hostile_page_in_chromium_opens_no_console_socket_and_the_console_still_works(rig, page, tmp_path) -> None:
    """Row 1 in a real browser: even with the token leaked, another origin gets nothing."""
    from test_console import ConsoleProc, wait_for

    rig.start_motorsim("patient.scenario=none")
    rig.start_daemon()
    console = ConsoleProc(rig)
    port = int(console.url.split(":")[2].split("/")[0])
    token = console.url.split("token=")[1]
    _HostilePage.console_port = port
    server = ThreadingHTTPServer(("127.0.0.1", 0), _HostilePage)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        hostile = f"http://127.0.0.1:{server.server_address[1]}/"
        page.goto(hostile)
        # the token leaked to the hostile page: its socket and a frame of the console, with it
        leaked = f"http://127.0.0.1:{port}/?token={token}"
        script = (
            f"() => {{ const w = new WebSocket('ws://127.0.0.1:{port}/ws?token={token}');"
            " w.onopen = () => report.opened++; w.onmessage = () => report.messages++;"
            " w.onclose = () => report.closed++;"
            f" document.getElementById('frame').src = '{leaked}'; }}"
        )
        page.evaluate(script)
        time.sleep(1.0)  # the frame's load (refused)
        page.wait_for_function("() => report.closed >= 4", timeout=10000)
        report = page.evaluate("() => report")
        assert report["opened"] == 0 and report["messages"] == 0, report
        frame = next(f for f in page.frames if f != page.main_frame)
        assert "exoctl console" not in (frame.title() or ""), frame.url  # frame-ancestors 'none': not framed
        shot = tmp_path / "hostile.png"
        page.screenshot(path=str(shot))
        if os.environ.get("EXOCTL_SCREENSHOT_DIR"):
            shutil.copy(shot, Path(os.environ["EXOCTL_SCREENSHOT_DIR"]) / "hostile-page.png")
        with rig.client() as c:
            assert c.status()["mode"] == "idle"  # the start it tried never reached the daemon
        page.goto(console.url)  # its own URL: the console works
        wait_for(page, '#link[data-state="live"]', 15000)
        wait_for(page, '#mode[data-mode="idle"]', 5000)
    finally:
        server.shutdown()
    console.p.send_signal(signal.SIGTERM)
    assert console.p.wait(10) == 0


# -- revocation while the daemon runs ----------------------------------------------------------
@pytest.mark.slow
def test_a_revoked_certificate_is_refused_after_sighup_and_its_name_issued_again_is_another(rig, tmp_path) -> None:
    """Row 3 on the real daemon: revocation reaches it on SIGHUP; the stolen copy of anna's
    revoked certificate is not anna's new one."""
    from test_remote import remote_cli

    from exoctl.remote.zenoh_link import free_loopback_port

    d = tmp_path / "certs"
    certs.init(d, robot="leg1")
    certs.issue(d, "anna", "operator")
    stolen = tmp_path / "stolen"
    stolen.mkdir()
    for f in ("anna.pem", "anna.key", "ca.pem"):
        shutil.copy(d / f, stolen / f)
    port = free_loopback_port()
    overlay = rig.overlay(
        "remote.toml", f'[remote]\nenabled = true\nlisten = ["tls/127.0.0.1:{port}"]\ncerts_dir = "{d}"\n'
    )
    rig.start_motorsim("patient.scenario=none")
    daemon = rig.start_daemon(overlays=(overlay,))
    remote = {"endpoint": f"tls/127.0.0.1:{port}"}
    r = remote_cli(rig, remote, stolen / "anna", "status")
    assert r.returncode == 0, r.stderr
    from exoctl.remote.zenoh_link import Client

    def watch() -> tuple[Client, list[int]]:  # anna's `exoctl monitor`: telemetry as it comes
        got: list[int] = []
        c = Client("leg1", [remote["endpoint"]], 5.0, cert=stolen / "anna")
        c.subscribe(c.k["telemetry"], lambda _k, _p: got.append(1))
        return c, got

    open_watch, seen = watch()
    deadline = time.monotonic() + rig.patience_s(10.0)
    while not seen and time.monotonic() < deadline:
        time.sleep(0.1)
    assert seen, "anna's subscription got no telemetry before her revocation"
    certs.revoke(d, "anna")
    daemon.signal(signal.SIGHUP)
    deadline = time.monotonic() + rig.patience_s(10.0)
    while time.monotonic() < deadline:
        r = remote_cli(rig, remote, stolen / "anna", "start")
        if r.returncode == 1:
            break
        time.sleep(0.5)
    assert r.returncode == 1 and "revoked" in r.stderr, (r.returncode, r.stderr)
    # Row 7 (issue 29): her open subscription is cut by the reload (within the few seconds above),
    # a new one gets nothing, and her status is a refusal in one line, exit 1 (was `mode None`, 0).
    time.sleep(1.0)
    after_cut = len(seen)
    fresh_watch, fresh = watch()
    time.sleep(3.0)
    assert len(seen) == after_cut and fresh == [], (len(seen) - after_cut, len(fresh))
    open_watch.close()
    fresh_watch.close()
    r = remote_cli(rig, remote, stolen / "anna", "status")
    assert r.returncode == 1 and "revoked" in r.stderr and r.stderr.count("\n") <= 1, (r.returncode, r.stderr)
    certs.issue(d, "anna", "operator")  # anna again: a new identity
    daemon.signal(signal.SIGHUP)
    time.sleep(rig.patience_s(2.0))
    r = remote_cli(rig, remote, stolen / "anna", "start")
    assert r.returncode in (1, 3) and "ok" not in r.stdout, (r.returncode, r.stdout, r.stderr)
    with rig.client() as c:
        assert c.status()["mode"] == "idle"
    daemon.signal(signal.SIGTERM)
    assert daemon.wait_exit(30) == 0
