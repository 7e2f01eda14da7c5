"""A clinic's fleet end to end: `exoctl router` (mTLS, the clinic's ACL) and two robots, each
a daemon and its emulator on a host-local bus of its own, joined to it; people's commands
through the router, as their certificates allow, per robot.

Two daemons and two emulators share this host's two CPUs: they run at 250 Hz with
Winter's leg (the emulator's plant at 1 ms), as the one-CPU rig does (support/rig.py).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import CONFIG, exe
from support.bus import BusUnderTest
from support.procs import Proc
from support.rig import Rig, wait_mode

from exoctl.record.mcaplog import is_complete, read_messages
from exoctl.remote import certs
from exoctl.remote.access import client_settings
from exoctl.remote.fleet import router_acl
from exoctl.remote.zenoh_link import free_loopback_port, make_config

FLEET_RATE = '[model]\nparams = "winter"\n[loop]\nperiod_us = 4000\n'
SIM_RATE = '[plant]\nparams = "winter"\nplant_dt_s = 0.001\n'


def clinic(folder: Path) -> None:
    certs.init(folder)  # the clinic's CA alone
    certs.issue(folder, "router", "router")
    for robot in ("leg1", "leg2"):
        certs.issue(folder, robot, "robot")
    certs.issue(folder, "anna", "operator", robots=("leg1",), elsewhere="viewer")
    certs.issue(folder, "bob", "operator")  # every robot


def test_a_clinic_ca_alone_and_roles_per_robot(tmp_path) -> None:
    written = certs.init(tmp_path / "c")
    assert {p.name for p in written} == {"ca.pem", "ca.key", "roles.toml", "revoked.toml"}
    clinic(tmp_path / "d")
    d = tmp_path / "d"
    by = {c.name: c for c in certs.read_roles(d)}
    assert by["anna"].robots == ("leg1",) and by["anna"].elsewhere == "viewer"
    assert (by["anna"].role_on("leg1"), by["anna"].role_on("leg2")) == ("operator", "viewer")
    assert by["bob"].role_on("leg9") == "operator" and by["leg1"].role_on("leg1") is None
    on_leg2 = certs.valid_identities(d, robot="leg2")
    assert on_leg2 == {by["anna"].identity: "viewer", by["bob"].identity: "operator"}  # no robot, no router
    certs.issue(d, "carl", "viewer", robots=("leg2",))
    assert by["anna"].identity in certs.valid_identities(d, robot="leg1")
    assert certs.read_roles(d)[[c.name for c in certs.read_roles(d)].index("carl")].role_on("leg1") is None
    # the router's certificate answers to its hosts; the others are clients'
    from cryptography import x509

    pem = x509.load_pem_x509_certificate((d / "router.pem").read_bytes())
    sans = pem.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in sans.get_values_for_type(x509.DNSName)


@pytest.mark.parametrize(
    "kw, said",
    [
        ({"role": "robot", "robots": ("leg1",)}, "takes no robots"),
        ({"role": "operator", "elsewhere": "viewer"}, "goes with --robots"),
        ({"role": "operator", "robots": ("leg1",), "elsewhere": "operator"}, "viewer or nothing"),
        ({"role": "viewer", "hosts": ("10.0.0.9",)}, "only a router"),
        ({"role": "operator", "robots": ("leg/1",)}, "robot name"),
        ({"role": "admin"}, "role must be one of"),
    ],
)
def test_a_bad_issue_is_one_line_and_writes_nothing(tmp_path, kw, said) -> None:
    certs.init(tmp_path)
    before = (tmp_path / "roles.toml").read_text()
    with pytest.raises(certs.CertError, match=said) as e:
        certs.issue(tmp_path, "zed", **kw)
    assert "\n" not in str(e.value)
    assert (tmp_path / "roles.toml").read_text() == before and not (tmp_path / "zed.pem").exists()


def test_the_router_acl_holds_each_certificate_to_its_role_per_robot(tmp_path) -> None:
    clinic(tmp_path)
    acl = router_acl(certs.valid_clients(tmp_path))
    rules = {r["id"]: r for r in acl["rules"]}
    ident = {c.name: c.identity for c in certs.read_roles(tmp_path)}
    assert acl["default_permission"] == "deny"
    # a robot publishes and answers under its own keys only
    out = rules[f"cn-{ident['leg2']}-out"]
    assert out["flows"] == ["ingress"] and out["key_exprs"] == ["exo/leg2/**"]
    assert not any(
        "exo/leg1" in k for r in acl["rules"] if r["id"].startswith(f"cn-{ident['leg2']}") for k in r["key_exprs"]
    )
    # anna: all of her identity space on leg1, the viewer's keys on leg2, and never another's space
    assert rules[f"cn-{ident['anna']}-leg1-ask"]["key_exprs"] == [f"exo/leg1/as/{ident['anna']}/**"]
    asks2 = rules[f"cn-{ident['anna']}-leg2-ask"]["key_exprs"]
    assert f"exo/leg2/as/{ident['anna']}/cmd/estop" in asks2 and not any("cmd/start" in k or "**" in k for k in asks2)
    for r in acl["rules"]:
        if r["id"].startswith(f"cn-{ident['anna']}") and "query" in r["messages"]:
            assert all(k == "exo/fleet/robots" or f"/as/{ident['anna']}/" in k for k in r["key_exprs"]), r
    # a revoked certificate is out of the ACL at the router's next reload
    certs.revoke(tmp_path, "anna")
    assert not any(ident["anna"] in json.dumps(s) for s in router_acl(certs.valid_clients(tmp_path))["subjects"])


class Fleet:
    """The router and two robots on this host (each its own bus, Zenoh port, files)."""

    def __init__(self, rig: Rig, tmp: Path) -> None:
        self.certs = tmp / "certs"
        clinic(self.certs)
        self.port = free_loopback_port()
        self.router_ep = f"tls/127.0.0.1:{self.port}"
        self.router: Proc | None = None
        (tmp / "leg2").mkdir(exist_ok=True)
        self.rigs = {"leg1": rig, "leg2": Rig(BusUnderTest.make("udp"), tmp / "leg2")}
        self.daemons: dict[str, Proc] = {}
        for name, r in self.rigs.items():
            joins = f'[fleet]\nrouter = "{self.router_ep}"\ncerts_dir = "{self.certs}"\n'
            r.fleet_overlay = r.overlay("fleet.toml", f'{FLEET_RATE}[robot]\nname = "{name}"\n{joins}')
            r.sim_rate = r.overlay("sim-rate.toml", SIM_RATE)

    def start_router(self) -> None:
        self.router = Proc(
            [exe("exoctl"), "router", "--listen", self.router_ep, "--certs", str(self.certs)],
            self.rigs["leg1"].bus.child_env(),
        )
        self.router.wait_for("listening on", 20.0)

    def start_robots(self) -> None:
        for r in self.rigs.values():
            r.start_motorsim("patient.scenario=none", configs=(r.sim_rate,))
        for name, r in self.rigs.items():
            self.daemons[name] = r.start_daemon(overlays=(r.fleet_overlay,))

    def local(self, name: str):
        """A local client of robot `name` (on the robot itself, loopback)."""
        from exoctl.remote.zenoh_link import Client

        r = self.rigs[name]
        c = Client(name, [r.endpoint], timeout_s=3.0, identity_dir=r.identity_dir)
        r.clients.append(c)
        return c

    def cli(self, who: str, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
        """exoctl COMMAND through the router with `who`'s certificate."""
        cmd = [exe("exoctl"), "--config", str(CONFIG), args[0], "--connect", self.router_ep]
        cmd += ["--cert", str(self.certs / who), "--timeout", "5", *args[1:]]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)

    def fleet(self, who: str = "bob") -> dict[str, dict]:
        r = self.cli(who, "fleet", "--json")
        assert r.returncode == 0, r.stderr
        return {x["robot"]: x for x in json.loads(r.stdout)["robots"]}

    def wait_fleet(self, want: dict[str, str], timeout_s: float) -> dict[str, dict]:
        """Until every robot named shows that mode (or "gone"); what it showed."""
        deadline = time.monotonic() + timeout_s
        seen: dict[str, dict] = {}
        while time.monotonic() < deadline:
            seen = self.fleet()
            if all(
                (m == "gone" and name in seen and not seen[name]["alive"])
                or (name in seen and seen[name].get("mode") == m)
                for name, m in want.items()
            ):
                return seen
            time.sleep(0.3)
        raise AssertionError(f"the fleet did not show {want} within {timeout_s} s: {seen}")

    def close(self) -> None:
        if self.router is not None:
            self.router.kill()
        self.rigs["leg2"].close()


@pytest.fixture
def fleet(rig, tmp_path):
    f = Fleet(rig, tmp_path)
    yield f
    f.close()


@pytest.mark.slow
@pytest.mark.parametrize("bus", ["udp"], indirect=True)
def test_two_robots_through_one_router(fleet) -> None:
    fleet.start_router()
    fleet.start_robots()
    leg1, leg2 = fleet.local("leg1"), fleet.local("leg2")
    wait_mode(leg1, "idle")
    wait_mode(leg2, "idle")
    seen = fleet.wait_fleet({"leg1": "idle", "leg2": "idle"}, 15.0)
    assert all(seen[n]["alive"] and seen[n]["temperature_c"] is not None for n in ("leg1", "leg2"))
    # the clinic's record, on the server: one file per robot and session, as robots come and go
    records = fleet.certs.parent / "clinic-record"
    recorder = subprocess.Popen(
        [exe("exoctl"), "--config", str(CONFIG), "record", "--keys", "exo/**", "--out", str(records)]
        + ["--connect", fleet.router_ep, "--cert", str(fleet.certs / "bob"), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    fleet.rigs["leg1"].extra_procs.append(recorder)

    # anna operates leg1 and is a viewer on leg2: she cannot start it
    r = fleet.cli("anna", "start", "--robot", "leg2")
    assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    time.sleep(1.0)
    assert leg2.status()["mode"] == "idle"
    # a start on leg2 through the router walks leg2 only
    r = fleet.cli("bob", "start", "--robot", "leg2")
    assert r.returncode == 0, r.stderr
    wait_mode(leg2, "active")
    assert leg1.status()["mode"] == "idle"
    # and she can start leg1, but not stop leg2
    r = fleet.cli("anna", "start", "--robot", "leg1")
    assert r.returncode == 0, r.stderr
    wait_mode(leg1, "active")
    r = fleet.cli("anna", "stop", "--robot", "leg2")
    assert r.returncode != 0 and leg2.status()["mode"] == "active"

    # a robot's certificate publishes under its own keys only: leg2's, speaking as leg1, reaches nobody
    got: list[str] = []
    lock = threading.Lock()
    watcher = fleet_session(fleet, "bob")
    impostor = fleet_session(fleet, "leg2")
    try:
        # a person subscribes to each robot's feeds by their keys (the ACL takes no wildcard there)
        subs = [
            watcher.declare_subscriber(f"exo/{n}/{k}", lambda s: _keep(got, lock, s))
            for n in ("leg1", "leg2")
            for k in ("events", "status")
        ]
        time.sleep(1.0)
        for _ in range(5):
            impostor.put("exo/leg1/events", b'{"message": "impostor"}')
            impostor.put("exo/leg1/status", b'{"mode": "idle"}')
            impostor.put("exo/leg2/events", b'{"message": "own key"}')
            time.sleep(0.1)
        time.sleep(1.0)
        for sub in subs:
            sub.undeclare()
    finally:
        impostor.close()
        watcher.close()
    with lock:
        assert any("own key" in g for g in got)  # the path works: its own key went through
        assert not any("impostor" in g for g in got)
        assert not any(g == '{"mode": "idle"}' for g in got)  # nor a status of its making for leg1

    # the router killed while both walk: no fault, both walk on; back in the fleet after a restart
    assert fleet.router is not None
    fleet.router.signal(signal.SIGKILL)
    fleet.router.wait_exit(10)
    time.sleep(3.0)
    for c in (leg1, leg2):
        st = c.status()
        assert st["mode"] == "active" and not st["faults"], st["faults"]
    t_restart = time.monotonic()
    fleet.start_router()
    fleet.wait_fleet({"leg1": "active", "leg2": "active"}, 10.0)
    assert time.monotonic() - t_restart < 10.0

    # an e-stop on leg1 (anna) stops leg1 only
    r = fleet.cli("anna", "estop", "--robot", "leg1")
    assert r.returncode == 0, r.stderr
    wait_mode(leg1, "estop")
    assert leg2.status()["mode"] == "active"

    # a robot that leaves is gone from the fleet within 2 s
    fleet.daemons["leg2"].signal(signal.SIGTERM)
    t_stop = time.monotonic()
    assert fleet.daemons["leg2"].wait_exit(40) == 0
    fleet.wait_fleet({"leg2": "gone"}, 2.0 + (time.monotonic() - t_stop))
    # the audit names the person through the hop: the certificate's identity, never what a client typed
    bob = {c.name: c.identity for c in certs.read_roles(fleet.certs)}["bob"]
    said = [m["message"] for _, _, m in read_messages(fleet.rigs["leg2"].mcap, {"/exo/events"})]
    assert any(f"start requested by [cert] {bob} (operator)" in x for x in said), said[-10:]
    assert not any("anna" in x for x in said)  # her refused start never reached leg2

    # leg2's file was finished when it left, while the recorder runs on for leg1
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not any(is_complete(p) for p in (records / "leg2").glob("*.mcap")):
        time.sleep(0.2)
    leg2_files = sorted((records / "leg2").glob("*.mcap"))
    assert leg2_files and is_complete(leg2_files[-1]) and recorder.poll() is None
    recorder.send_signal(signal.SIGINT)
    out, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err
    done = json.loads(out)["files"]
    assert {f["robot"] for f in done} == {"leg1", "leg2"}
    for robot in ("leg1", "leg2"):
        files = sorted((records / robot).glob("*.mcap"))
        assert files and all(is_complete(p) for p in files)
        topics = {t for p in files for t, _, _ in read_messages(p)}
        assert f"exo/{robot}/status" in topics and all(t.startswith(f"exo/{robot}/") for t in topics), topics


@pytest.mark.slow
@pytest.mark.parametrize("bus", ["udp"], indirect=True)
def test_a_certificate_revoked_at_a_live_router_reaches_no_robot_after_its_reload(fleet) -> None:
    fleet.start_router()
    r1 = fleet.rigs["leg1"]
    r1.start_motorsim("patient.scenario=none", configs=(r1.sim_rate,))
    r1.start_daemon(overlays=(r1.fleet_overlay,))
    leg1 = fleet.local("leg1")
    wait_mode(leg1, "idle")
    fleet.wait_fleet({"leg1": "idle"}, 15.0)
    r = fleet.cli("anna", "status", "--robot", "leg1")
    assert r.returncode == 0 and "idle" in r.stdout, r.stderr  # her operator's role on leg1, through the router

    certs.revoke(fleet.certs, "anna")
    assert fleet.router is not None
    fleet.router.signal(signal.SIGHUP)  # the router alone re-reads: what it refuses, no robot sees
    fleet.router.wait_for("re-read", 10.0)
    fleet.wait_fleet({"leg1": "idle"}, 15.0)  # the robot and bob are back through the new ACL
    for args in (("start", "--robot", "leg1"), ("status", "--robot", "leg1"), ("estop", "--robot", "leg1")):
        r = fleet.cli("anna", *args)
        assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
    time.sleep(0.5)
    assert leg1.status()["mode"] == "idle"  # neither her start nor her e-stop reached it
    r = fleet.cli("bob", "status", "--robot", "leg1")
    assert r.returncode == 0 and "idle" in r.stdout, r.stderr

    # a roles.toml broken before a reload: one line, and the ACL in force stays (anna still out, bob in)
    (fleet.certs / "roles.toml").write_text('[[cert]\nname = "anna"\x00')
    fleet.router.signal(signal.SIGHUP)
    fleet.router.wait_for("the previous ACL stays", 10.0)
    r = fleet.cli("bob", "status", "--robot", "leg1")
    assert r.returncode == 0 and "idle" in r.stdout, r.stderr
    r = fleet.cli("anna", "status", "--robot", "leg1")
    assert r.returncode != 0 and "roles.toml" not in r.stderr, r.stderr  # refused at the router, not by the file


def _keep(got: list[str], lock: threading.Lock, sample) -> None:
    with lock:
        got.append(sample.payload.to_string())


def fleet_session(fleet: Fleet, who: str) -> zenoh.Session:
    """A raw Zenoh client session at the router with `who`'s certificate."""
    inserts, _ = client_settings(fleet.certs / who, [fleet.router_ep])
    cfg = make_config(listen=[], connect=[fleet.router_ep])
    cfg.insert_json5("mode", '"client"')
    for path, value in inserts.items():
        cfg.insert_json5(path, value)
    return zenoh.open(cfg)


def test_a_fleet_router_that_is_not_tls_is_a_config_error_in_one_line(tmp_path) -> None:
    from exoctl.config.settings import load_config
    from exoctl.core.spec import ConfigError

    bad = tmp_path / "fleet.toml"
    bad.write_text('[fleet]\nrouter = "tcp/10.0.0.2:7450"\n')
    with pytest.raises(ConfigError) as e:
        load_config([CONFIG, bad])
    assert "tls/HOST:PORT" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.slow
@pytest.mark.parametrize("bus", ["udp"], indirect=True)
def test_a_robot_without_its_fleet_certificate_does_not_start(rig, tmp_path) -> None:
    """Joining a router without the robot's certificate is refused in one line: never a
    robot on the clinic's network that the router cannot tell from another."""
    certs.init(tmp_path / "clinic")
    overlay = rig.overlay("fleet.toml", f'[fleet]\nrouter = "tls/127.0.0.1:9"\ncerts_dir = "{tmp_path / "clinic"}"\n')
    rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon(overlays=(overlay,), wait_ready=False)
    assert d.wait_exit(60) != 0
    said = [line for line in d.stderr.splitlines() if "fleet:" in line]
    assert said and "leg1.pem missing" in said[0], d.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.parametrize("bus", ["udp"], indirect=True)
def test_the_console_at_the_router_opens_on_the_fleet_with_an_e_stop_per_robot(fleet, page, tmp_path) -> None:
    import re
    import urllib.parse

    fleet.start_router()
    fleet.start_robots()
    leg1, leg2 = fleet.local("leg1"), fleet.local("leg2")
    wait_mode(leg1, "idle")
    wait_mode(leg2, "idle")
    fleet.wait_fleet({"leg1": "idle", "leg2": "idle"}, 15.0)
    console = subprocess.Popen(
        [exe("exoctl"), "--config", str(CONFIG), "console", "--connect", fleet.router_ep]
        + ["--cert", str(fleet.certs / "bob"), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    fleet.rigs["leg1"].extra_procs.append(console)
    line = console.stdout.readline()
    m = re.search(r"http://127\.0\.0\.1:(\d+)/\?token=[A-Za-z0-9_-]+", line)
    assert m, (line, console.stderr.read() if console.poll() is not None else "")
    page.goto(m.group(0))
    page.wait_for_selector('#fleet .tile[data-robot="leg2"][data-mode="idle"]', timeout=15000)
    page.wait_for_selector('#fleet .tile[data-robot="leg1"][data-mode="idle"]', timeout=5000)
    assert fleet.cli("bob", "start", "--robot", "leg2").returncode == 0
    page.wait_for_selector('#fleet .tile[data-robot="leg2"][data-mode="active"]', timeout=15000)
    shot = tmp_path / "console-fleet.png"
    page.screenshot(path=str(shot), full_page=True)
    if os.environ.get("EXOCTL_SCREENSHOT_DIR"):
        shutil.copy(shot, Path(os.environ["EXOCTL_SCREENSHOT_DIR"]) / "console-fleet.png")
    # a page asks only for the fleet's robots: an unknown or hostile name is refused, nothing sent
    import urllib.error
    import urllib.request

    base = m.group(0).split("/?")[0]
    token = m.group(0).split("token=")[1]
    for evil in ("leg9", "../leg1", "x" * 5000, "leg1%00", "*"):
        req = urllib.request.Request(
            f"{base}/ws?token={token}&robot={urllib.parse.quote(evil)}",
            headers={
                "Origin": base,
                "Connection": "Upgrade",
                "Upgrade": "websocket",
                "Sec-WebSocket-Version": "13",
                "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==",
            },
        )
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=5)
        assert e.value.code == 404, evil
    for evil in ("leg9", "../leg2", 7, None):
        r = page.evaluate("(robot) => send({type: 'cmd', cmd: 'estop', robot})", evil)
        assert r["ok"] is False and ("no such robot" in r["error"] or "could not" in r["error"]), (evil, r)
    assert leg2.status()["mode"] == "active" and leg1.status()["mode"] == "idle"
    # the tile's e-stop stops that robot, and only it
    page.click('#fleet .tile[data-robot="leg2"] .tile-estop')
    wait_mode(leg2, "estop", 5.0)
    page.wait_for_selector('#fleet .tile[data-robot="leg2"][data-mode="estop"]', timeout=5000)
    assert leg1.status()["mode"] == "idle"
    # a tile opens that robot's page, as a one-robot console shows it
    page.click('#fleet .tile[data-robot="leg2"] a')
    page.wait_for_selector('#mode[data-mode="estop"]', timeout=10000)
    assert "leg2" in page.inner_text("#robot")
    page.wait_for_selector('#fleet .tile.shown[data-robot="leg2"]', timeout=5000)
