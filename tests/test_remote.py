"""Remote operation over mutual TLS with access control: real processes (exo-motorsim,
exoctld with [remote] on, the CLI as operator and viewer) on loopback only."""

from __future__ import annotations

import datetime as dt
import json
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from conftest import CONFIG, exe

from exoctl.core.feeds import identity_of
from exoctl.record.mcaplog import read_messages
from exoctl.remote import certs
from exoctl.remote.access import acl, refusal
from exoctl.remote.zenoh_link import Client, ZenohError, free_loopback_port


# -- in-process: the rules themselves -------------------------------------------------------
def test_roles_allow_what_the_issue_says_and_refuse_the_rest_in_one_line() -> None:
    assert refusal("operator", "olga", "set") is None and refusal("operator", "olga", "start") is None
    for action in ("status", "get", "estop"):
        assert refusal("viewer", "bob", action) is None
    assert refusal("viewer", "bob", "set") == "viewer 'bob' may not set parameters"
    assert refusal("viewer", "bob", "start") == "viewer 'bob' may not start a walk"
    assert refusal("none", "zed", "status") is not None
    assert identity_of("exo/leg1/as/bob/cmd/stop", "leg1") == "bob"
    assert identity_of("exo/leg1/cmd/stop", "leg1") is None and identity_of("exo/leg2/as/bob/x", "leg1") is None


def test_the_acl_gives_each_certificate_its_own_key_space_only() -> None:
    a = acl("leg1", {"bob": "viewer", "olga": "operator"}, local=True)
    assert a["default_permission"] == "deny"
    rules = {r["id"]: r for r in a["rules"]}
    assert rules["as-bob-query"]["key_exprs"] == ["exo/leg1/as/bob/**"]
    assert rules["local-no-identity"]["permission"] == "deny"  # no loopback tool may speak as bob
    subjects = {s["id"]: s for s in a["subjects"]}
    assert subjects["cn-bob"] == {"id": "cn-bob", "cert_common_names": ["bob"], "link_protocols": ["tls"]}
    assert subjects["loopback"] == {"id": "loopback", "interfaces": ["lo"], "link_protocols": ["tcp"]}
    assert "loopback" not in {s["id"] for s in acl("leg1", {}, local=False)["subjects"]}


def test_certificates_are_issued_with_their_role_keys_0600_and_revoked(tmp_path: Path) -> None:
    d = tmp_path / "certs"
    certs.init(d, robot="leg1", hosts=("10.0.0.5", "exo.lab"))
    certs.issue(d, "bob", "viewer")
    assert {c.name: c.role for c in certs.read_roles(d)} == {"bob": "viewer"}
    for key in ("ca.key", "robot.key", "bob.key"):
        assert (d / key).stat().st_mode & 0o777 == 0o600
    assert certs.common_name(d / "bob.pem").startswith("bob.")  # its own identity: NAME.SERIAL
    with pytest.raises(certs.CertError, match="already there"):
        certs.init(d)
    with pytest.raises(certs.CertError, match="role must be"):
        certs.issue(d, "eve", "admin")
    with pytest.raises(certs.CertError, match="letters, digits"):
        certs.issue(d, "a/b", "viewer")
    certs.revoke(d, "bob")
    assert certs.read_roles(d) == [] and not (d / "bob.pem").exists()
    assert [r.name for r in certs.read_revoked(d)] == ["bob"]


# -- processes on loopback ------------------------------------------------------------------
@pytest.fixture
def remote(rig, tmp_path: Path):
    """A daemon with [remote] on, its certificates, and what the clients hold."""
    d = tmp_path / "certs"
    certs.init(d, robot="leg1")
    certs.issue(d, "olga", "operator")
    certs.issue(d, "bob", "viewer")
    certs.issue(d, "old", "operator", days=1, not_before=dt.datetime.now(dt.UTC) - dt.timedelta(days=3))
    certs.issue(d, "zed", "operator")
    kept = tmp_path / "kept"  # zed keeps a copy of the files the revocation deletes
    kept.mkdir()
    for f in ("zed.pem", "zed.key"):
        shutil.copy(d / f, kept / f)
    shutil.copy(d / "ca.pem", kept / "ca.pem")
    certs.revoke(d, "zed")
    rogue = tmp_path / "rogue"
    certs.init(rogue, robot="leg1")
    certs.issue(rogue, "eve", "operator")
    port = free_loopback_port()
    overlay = rig.overlay(
        "remote.toml", f'[remote]\nenabled = true\nlisten = ["tls/127.0.0.1:{port}"]\ncerts_dir = "{d}"\n'
    )
    rig.start_motorsim("patient.scenario=none")
    daemon = rig.start_daemon(overlays=(overlay,))
    return {"daemon": daemon, "endpoint": f"tls/127.0.0.1:{port}", "certs": d, "kept": kept, "rogue": rogue}


def remote_cli(rig, remote, cert: Path | None, *args: str) -> subprocess.CompletedProcess:
    """exoctl COMMAND --connect tls/... [--cert DIR/NAME] ARGS..., as from another machine."""
    cmd = [exe("exoctl"), "--config", str(CONFIG), args[0], "--connect", remote["endpoint"], *args[1:]]
    if cert:
        cmd += ["--cert", str(cert)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=40, env=rig.bus.child_env())


@pytest.mark.slow
def test_operator_acts_viewer_watches_and_strangers_get_nothing(rig, remote) -> None:
    rig.require_steady_loop()  # 1 kHz telemetry over TLS is the claim; one CPU (vcan-vm) cannot hold it
    d = remote["certs"]
    olga, bob = d / "olga", d / "bob"
    olga_id, bob_id = certs.common_name(d / "olga.pem"), certs.common_name(d / "bob.pem")  # NAME.SERIAL
    with rig.client() as local:
        r = remote_cli(rig, remote, olga, "set", "admittance.kd=80,60")
        assert r.returncode == 0 and "admittance.kd" in r.stdout, r.stderr
        r = remote_cli(rig, remote, olga, "start")
        assert r.returncode == 0, r.stderr
        deadline = time.monotonic() + 15
        while local.status()["mode"] != "active" and time.monotonic() < deadline:
            time.sleep(0.1)
        assert local.status()["mode"] == "active"
        after_set = local.params()["params"]
        assert after_set["admittance.kd"] == [80.0, 60.0]

        # the viewer: status and telemetry, and every other command refused, nothing changed
        r = remote_cli(rig, remote, bob, "status", "--json")
        assert r.returncode == 0 and json.loads(r.stdout)["mode"] == "active", r.stderr
        for args, what in (
            (("set", "admittance.kd=10,10"), "set parameters"),
            (("stop",), "stop a walk"),
            (("reset",), "reset a fault"),
            (("start",), "start a walk"),
        ):
            r = remote_cli(rig, remote, bob, *args)
            refused = f"exoctl: refused: viewer '{bob_id}' may not {what}"
            assert r.returncode == 1 and r.stderr.strip() == refused, r.stderr
        assert local.params()["params"] == after_set and local.status()["mode"] == "active"
        # a live interface (one over telemetry.live_within_ms behind publishes nothing: CI, at half speed)
        deadline = time.monotonic() + 30
        while local.status()["telemetry"]["behind_rows"] > 0.2 * rig.cycle_hz and time.monotonic() < deadline:
            time.sleep(0.1)
        with Client("leg1", [remote["endpoint"]], timeout_s=3.0, cert=bob) as viewer:
            seqs: list[int] = []
            sub = viewer.subscribe(viewer.k["telemetry"], lambda k, p: seqs.append(json.loads(p)["seq"]))
            time.sleep(2.0)
            sub.undeclare()
            assert len(seqs) > 1000  # 1 kHz over TLS
            js: list[bytes] = []
            sub = viewer.subscribe(viewer.k["joint_states"], lambda k, p: js.append(p))
            time.sleep(1.0)
            sub.undeclare()
            assert len(js) > 50  # foxglove.JointStates, ~100 Hz, a feed of the viewer's too
            description = viewer.robot_description()  # the URDF: who may read the status may read it
            assert description is not None and '<joint name="hip" type="revolute">' in description
            assert viewer.query("exo/leg1/as/olga/cmd/stop", b"{}", timeout_s=1.0) is None  # not bob's to ask
            assert viewer.query("exo/leg1/cmd/stop", b"{}", timeout_s=1.0) is None  # nor the local keys

        # strangers: a revoked certificate of our CA is let in by TLS and then refused everything
        with Client("leg1", [remote["endpoint"]], timeout_s=1.5, cert=remote["kept"] / "zed") as revoked:
            # answered with a one-line refusal that says why, and nothing else: no status, no URDF
            for answer in (revoked.status(), revoked.command("stop", {})):
                assert answer is not None and answer.get("denied") is True and "revoked" in answer["error"]
                assert set(answer) == {"ok", "denied", "error"} and answer["ok"] is False
            assert revoked.robot_description() is None
        for cert in (d / "old", remote["rogue"] / "eve"):  # expired; another CA: no session at all
            with pytest.raises(ZenohError):
                Client("leg1", [remote["endpoint"]], timeout_s=1.0, cert=cert)
        r = remote_cli(rig, remote, remote["rogue"] / "eve", "estop")
        assert r.returncode == 3, r.stderr
        r = remote_cli(rig, remote, None, "status")  # no certificate
        assert r.returncode == 2 and "needs --cert" in r.stderr
        assert _tls_without_client_cert(remote) == "refused"
        # a loopback tool cannot speak as someone else
        assert local.query("exo/leg1/as/olga/cmd/stop", b"{}", timeout_s=1.0) is None
        assert local.status()["mode"] == "active" and local.params()["params"] == after_set

        r = remote_cli(rig, remote, bob, "estop")  # anyone who can see the patient may stop the exoskeleton
        assert r.returncode == 0, r.stderr
        assert local.status()["mode"] == "estop"
    remote["daemon"].signal(signal.SIGTERM)
    assert remote["daemon"].wait_exit(30) == 0
    events = [m["message"] for _, _, m in read_messages(rig.mcap, {"/exo/events"})]
    params = [m for _, _, m in read_messages(rig.mcap, {"/exo/params"})]
    olga_said = f"[cert] {olga_id} (operator)"
    assert any(p.get("by") == olga_said and "admittance.kd" in p.get("changed", {}) for p in params), params
    assert any(f"[cert] {olga_id} (operator)" in e and "active" in e for e in events), events
    assert any(f"[cert] {bob_id} (viewer)" in e and "estop" in e for e in events), events
    assert not any("zed" in e or "eve" in e or "old" in e.split() for e in events)


def _tls_without_client_cert(remote) -> str:
    """A TLS session that trusts the robot but brings no certificate of its own."""
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([remote["endpoint"]]))
    c.insert_json5("connect/timeout_ms", "1500")
    c.insert_json5("connect/exit_on_failure", "true")
    c.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(remote["certs"] / "ca.pem")}))
    try:
        s = zenoh.open(c)
    except Exception:
        return "refused"
    try:
        replies = list(s.get("exo/leg1/status", timeout=1.0))
        return "answered" if any(r.ok for r in replies) else "silent"
    finally:
        s.close()
