"""Commands only as meant (issue 29): an e-stop that reaches the loop on every Python, no
command from a wildcard read or an empty body, nothing stale or replayed believed. Real
processes on a real bus wherever the row involves them; each test says the row it holds."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import exe
from support.rig import wait_mode
from support.rows import T0_NS, made_row

from exoctl.record.score import load_session
from exoctl.remote.provenance import source_tag
from exoctl.remote.zenoh_link import make_config, open_session
from exoctl.wire.protocol import lsb

T_LSB = lsb(-18.0, 18.0, 12)


@pytest.fixture
def bus():
    """The bus plays no part in these rows: the host-local one only (not again in vcan-vm)."""
    from support.bus import BusUnderTest

    return BusUnderTest.make("udp")


def _get_all(session: zenoh.Session, key: str, body: bytes | None, timeout_s: float = 2.0) -> list[tuple[str, dict]]:
    """Every reply to one raw query (as a discovery tool sends it: no nonce, no tag)."""
    out = []
    for reply in session.get(
        key,
        payload=body,
        timeout=timeout_s,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    ):
        if reply.ok is not None:
            out.append((str(reply.ok.key_expr), json.loads(reply.ok.payload.to_bytes())))
    return out


@pytest.mark.slow
@pytest.mark.every_python
def test_an_estop_reaches_the_loop_and_no_wildcard_or_empty_body_commands_anything(rig) -> None:
    """Rows 1 and 2. `exoctl estop` puts a walking daemon in estop on the Python running this
    test (CI runs it on each supported one: 3.11.2 pickled Enum members through
    builtins.getattr, which the loop refused). Then a read of `exo/leg1/**` with an empty
    body, `cmd/*` with a body naming reset, an empty body and a body naming another command
    on the exact keys each leave it in estop; each command queryable refuses in one line. The
    record: no torque from the first e-stop cycle on, the latch held until `exoctl reset`."""
    rig.start_motorsim("patient.scenario=none")
    d = rig.start_daemon("--autostart")
    with rig.client() as c:
        wait_mode(c, "active")
        time.sleep(1.5)  # past the start blend: the leg held up against gravity
        r = rig.cli("estop")
        assert r.returncode == 0 and r.stdout.strip().startswith("estop: ok, mode estop"), (r.stdout, r.stderr)
        assert wait_mode(c, "estop", 5.0)["mode"] == "estop"
        st = json.loads(rig.cli("status", "--json").stdout)
        assert st["mode"] == "estop" and "e-stop by" in st["fault"]["cause"], st.get("fault")
        again = rig.cli("start")
        assert again.returncode == 1 and "reset first" in again.stderr, (again.stdout, again.stderr)
        speed = c.params("gait.speed")["params"]["gait.speed"]
        reader = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=[rig.endpoint]))
        try:
            time.sleep(0.5)
            replies = _get_all(reader, "exo/leg1/**", None)
            cmds = {k: v for k, v in replies if "/cmd/" in k}
            assert set(cmds) == {f"exo/leg1/cmd/{c}" for c in ("start", "stop", "estop", "reset")}, replies
            for key, answer in cmds.items():
                assert answer["ok"] is False and "never by a wildcard" in answer["error"], (key, answer)
                assert "\n" not in answer["error"]
            assert any(k == "exo/leg1/status" and v.get("mode") == "estop" for k, v in replies)  # reads still answer
            for key, body in (
                ("exo/leg1/cmd/*", b'{"cmd": "reset"}'),
                ("exo/leg1/**", b'{"cmd": "start"}'),
                ("exo/leg1/cmd/reset", None),
                ("exo/leg1/cmd/reset", b"{}"),
                ("exo/leg1/cmd/reset", b'{"cmd": "start"}'),
                ("exo/leg1/*", b'{"set": {"gait.speed": 1.5}}'),
            ):
                got = [v for k, v in _get_all(reader, key, body) if "/cmd/" in k or k.endswith("/params")]
                assert got and all(v["ok"] is False for v in got), (key, body, got)
        finally:
            reader.close()
        time.sleep(0.3)
        st = c.status()
        assert st["mode"] == "estop", st  # the latch held through every one of them
        assert c.params("gait.speed")["params"]["gait.speed"] == speed  # and no set came through a wildcard
        reset = rig.cli("reset")  # the command as meant still works
        assert reset.returncode == 0 and "mode idle" in reset.stdout, (reset.stdout, reset.stderr)
    d.signal(signal.SIGTERM)
    assert d.wait_exit(20) == 0
    session = load_session([rig.mcap])
    mode = np.array(session.mode)
    first = int(np.flatnonzero(mode == "estop")[0])
    assert mode[first - 1] == "active" and np.abs(session.tau_sent[first - 20 : first]).max() > 0.05
    estopped = mode == "estop"
    assert estopped.sum() > 200 and mode[-1] == "idle"
    # zero from the first e-stop cycle on (within 2 cycles of the request reaching the loop)
    assert np.abs(session.tau_sent[estopped]).max() <= T_LSB
    assert np.abs(session.tau_sent[first : first + 2]).max() <= T_LSB


# -- row 3: confirmation under the shipped unit (User=exoctl) ----------------------------------
@pytest.fixture
def shared_tmp():
    """A folder other users can reach (pytest's own is root's alone), removed after."""
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="exoctl-users-"))
    os.chmod(folder, 0o755)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


SIGN_AS_DAEMON = """
import sys
from pathlib import Path
from exoctl.remote.identity import DaemonKey
key = DaemonKey()
key.publish(Path(sys.argv[1]), "leg1")
sys.stdout.write(key.seal("exo/leg1/status", b'{"mode": "idle"}').hex())
"""
VERIFY_AS_CLIENT = """
import sys
from pathlib import Path
from exoctl.remote.identity import TrustedKey
t = TrustedKey(Path(sys.argv[1]), "leg1", sys.argv[3] or None)
ok = t.verify_published(bytes.fromhex(sys.argv[2]), "exo/leg1/status", b'{"mode": "idle"}')
print("confirmed" if ok else f"NOT confirmed: {t.problem}")
"""


def _as_user(user: str, code: str, *args: str) -> str:
    import subprocess
    import sys

    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": os.pathsep.join(sys.path)}
    r = subprocess.run([sys.executable, "-c", code, *args], user=user, env=env, capture_output=True, text=True,
                       timeout=30)  # fmt: skip
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


@pytest.mark.every_python
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root: a daemon and clients as three users")
def test_a_daemon_running_as_its_own_user_is_confirmed_by_root_and_a_third_user(shared_tmp: Path) -> None:
    """Row 3: the daemon as `nobody` (the shipped unit's User=exoctl stands for it) writes its
    key in its RuntimeDirectory (a folder of its own, 0755, in a root-owned /run); root and a
    third user (`daemon`) confirm its publication when the config names the daemon's user,
    and neither does without it (before the fix: 'writable by others', exit 3)."""
    import pwd
    import shutil
    import sys

    try:
        _as_user("nobody", "pass")
    except PermissionError:  # a venv linked to a Python under /root (pyenv's): Debian's runs it
        pytest.skip(f"{sys.executable} cannot be run by another user here")
    run = shared_tmp / "run"
    run.mkdir(mode=0o755)
    nobody = pwd.getpwnam("nobody").pw_uid
    folder = run / "exoctl"
    folder.mkdir(mode=0o755)
    shutil.chown(folder, nobody, nobody)  # systemd's RuntimeDirectory=exoctl with User=exoctl
    os.chmod(folder, 0o755)
    sealed = _as_user("nobody", SIGN_AS_DAEMON, str(folder))
    key_file = folder / "leg1.pub"
    assert key_file.stat().st_uid == nobody and oct(key_file.stat().st_mode & 0o777) == "0o644"
    assert _as_user("root", VERIFY_AS_CLIENT, str(folder), sealed, "nobody") == "confirmed"
    assert _as_user("daemon", VERIFY_AS_CLIENT, str(folder), sealed, "nobody") == "confirmed"
    refused = _as_user("daemon", VERIFY_AS_CLIENT, str(folder), sealed, "")
    assert refused.startswith("NOT confirmed") and "not trusted" in refused, refused
    # the daemon's user may not vouch for a folder of a fourth user's
    shutil.chown(folder, pwd.getpwnam("daemon").pw_uid)
    assert _as_user("root", VERIFY_AS_CLIENT, str(folder), sealed, "nobody").startswith("NOT confirmed")


# -- row 4: signed publications cannot be replayed ---------------------------------------------
def test_a_publication_is_taken_once_in_order_fresh_and_only_from_the_running_launch(tmp_path: Path) -> None:
    """Row 4: a replay of a signed status, an older one after a newer, one stamped 6 s off, one
    of a previous launch, and any once the key file is withdrawn are all dropped (counted)."""
    from exoctl.remote.identity import DaemonKey, TrustedKey

    run = tmp_path / "run"
    daemon = DaemonKey()
    daemon.publish(run, "leg1")
    client = TrustedKey(run, "leg1")
    first = daemon.seal("exo/leg1/status", b"1")
    second = daemon.seal("exo/leg1/status", b"2")
    assert client.present
    assert client.verify_published(second, "exo/leg1/status", b"2")
    assert not client.verify_published(second, "exo/leg1/status", b"2")  # the same sample again
    assert not client.verify_published(first, "exo/leg1/status", b"1")  # older than one taken
    assert client.verify_published(daemon.seal("exo/leg1/events", b"e"), "exo/leg1/events", b"e")  # per key
    late = daemon.seal("exo/leg1/status", b"3")
    assert not client.verify_published(late, "exo/leg1/status", b"3", now_ns=time.time_ns() + 6_000_000_000)
    assert client.stale == 3
    assert not client.verify_published(late[:-1], "exo/leg1/status", b"3")  # malformed: not even counted
    relaunch = DaemonKey()
    relaunch.publish(run, "leg1")
    assert not client.verify_published(daemon.seal("exo/leg1/status", b"4"), "exo/leg1/status", b"4")
    assert client.verify_published(relaunch.seal("exo/leg1/status", b"5"), "exo/leg1/status", b"5")
    daemon.withdraw()  # not its file any more: the successor's stays
    assert (run / "leg1.pub").exists()
    relaunch.withdraw()
    assert not (run / "leg1.pub").exists() and not client.present
    assert not client.verify_published(relaunch.seal("exo/leg1/status", b"6"), "exo/leg1/status", b"6")
    assert client.problem is not None and "no daemon key" in client.problem


@pytest.mark.every_python
def test_a_replay_older_than_the_signed_status_is_refused_even_as_the_first_sample() -> None:
    """Row 8, its order: the status says the latest cycle its session had published, so a
    replay of an older one (the daemon's own attachment copied) is refused even when it is the
    first sample a client sees on a feed; before, the first taken set the floor and a replay
    arriving first was kept (a forged `active` row in `exoctl record`, once in three runs)."""
    from exoctl.remote.provenance import Provenance

    zid = bytes(range(16))
    p = Provenance()
    p.learn({"source": zid[::-1].hex(), "source_seq": 500})  # printed least significant byte first
    assert p.source == zid[::-1]
    tag = lambda seq: source_tag(p.source, seq)  # noqa: E731 - three uses, one line each
    assert not p.take("telemetry", tag(120))  # a cycle out before the status: a replay
    assert not p.take("joint_states", tag(500))  # the status's own latest, per feed too
    assert p.take("telemetry", tag(501)) and p.take("telemetry", tag(502))
    assert not p.take("telemetry", tag(120)) and not p.take("telemetry", tag(502))
    assert p.take("joint_states", tag(510))
    assert p.duplicates == 4 and p.foreign == 0
    p.learn({"source": zid.hex(), "source_seq": None})  # a new launch, nothing published yet
    assert p.take("telemetry", source_tag(p.source, 3))
    p.learn({"source": zid.hex(), "source_seq": True})  # not a cycle: the floor unchanged
    assert p.take("telemetry", source_tag(p.source, 4))


def test_a_signed_reply_is_no_publication_and_a_publication_no_reply(tmp_path: Path) -> None:
    """A local user asks for the status with a "nonce" that reads as the seal of sequence
    2**63 stamped now, and publishes the daemon's signed answer as a status: had replies and
    publications shared one signed form, every client would take it and then drop each of the
    daemon's real statuses as older. Neither form passes for the other."""
    from exoctl.remote.identity import SEAL, DaemonKey, TrustedKey

    daemon = DaemonKey()
    daemon.publish(tmp_path / "run", "leg1")
    client = TrustedKey(tmp_path / "run", "leg1")
    status = b'{"mode": "idle"}'
    forged_seal = SEAL.pack(2**63, time.time_ns())
    answer = daemon.sign(forged_seal, "exo/leg1/status", b"", status)  # what the queryable answers
    assert client.verify(answer, forged_seal, "exo/leg1/status", b"", status)  # a good reply to that query
    assert not client.verify_published(answer + forged_seal, "exo/leg1/status", status)
    assert client.verify_published(daemon.seal("exo/leg1/status", status), "exo/leg1/status", status)
    sealed = daemon.seal("exo/leg1/status", status)
    assert not client.verify(sealed[:64], sealed[64:], "exo/leg1/status", b"", status)


# -- row 5: the fallback identity folder is never adopted --------------------------------------
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root: a folder planted by another user")
def test_a_planted_identity_folder_or_link_is_refused_in_one_line_and_nothing_is_written_through_it(
    tmp_path: Path,
) -> None:
    import pwd
    import shutil

    from exoctl.remote.identity import DaemonKey, IdentityError, writable_dir

    planted = tmp_path / "exoctl-0"
    planted.mkdir(mode=0o755)
    shutil.chown(planted, pwd.getpwnam("nobody").pw_uid)  # another local user was first
    with pytest.raises(IdentityError) as e:
        writable_dir(planted)
    assert "\n" not in str(e.value) and str(planted) in str(e.value)
    target = tmp_path / "elsewhere"
    target.mkdir(mode=0o755)
    link = tmp_path / "exoctl-link"
    link.symlink_to(target)
    with pytest.raises(IdentityError, match="not a folder"):
        DaemonKey().publish(link, "leg1")
    assert list(target.iterdir()) == []  # nothing written where the link points
    fresh = tmp_path / "new" / "exoctl"
    assert writable_dir(fresh) == fresh and oct(fresh.stat().st_mode & 0o777) == "0o755"


# -- row 6: no writes through links, no file names from the network ----------------------------
def test_every_file_written_for_a_user_replaces_a_planted_link_and_never_follows_it(tmp_path: Path) -> None:
    """Row 6: a link planted at an output's path (a figure, the progress page, an export) is
    replaced by the file, at 0600; the file it pointed at keeps its bytes and its mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from exoctl.app.plots import save_figure
    from exoctl.record.outputs import OutputError, write_file

    victim = tmp_path / "root-only"
    victim.write_bytes(b"secret")
    os.chmod(victim, 0o600)
    shared = tmp_path / "shared"
    shared.mkdir()
    for name in ("progress.html", "trend-steps.png", "P001.csv"):
        (shared / name).symlink_to(victim)
    (shared / "dangling.png").symlink_to(tmp_path / "created-by-the-link")
    write_file(shared / "progress.html", "<html></html>")
    write_file(shared / "P001.csv", "a,b\n")
    fig = plt.figure()
    save_figure(fig, shared / "trend-steps.png")
    save_figure(plt.figure(), shared / "dangling.png")
    assert victim.read_bytes() == b"secret" and oct(victim.stat().st_mode & 0o777) == "0o600"
    assert not (tmp_path / "created-by-the-link").exists()
    for name in ("progress.html", "trend-steps.png", "P001.csv", "dangling.png"):
        p = shared / name
        assert not p.is_symlink() and oct(p.stat().st_mode & 0o777) == "0o600", name
    assert (shared / "trend-steps.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in shared.iterdir()) == ["P001.csv", "dangling.png", "progress.html", "trend-steps.png"]
    with pytest.raises(OutputError) as e:
        write_file(tmp_path / "no-such-folder" / "x.csv", "x")
    assert "\n" not in str(e.value)


def test_the_clinics_record_names_no_file_from_a_hostile_key(tmp_path: Path) -> None:
    """Row 6: `exoctl record --out DIR` files a sample under its robot's folder only when the
    key's robot is a robot's name: exo/../telemetry and friends write nothing, anywhere."""
    from exoctl.app.clinic_record import ClinicRecorder

    class LocalClient:
        identity = None

        def subscribe(self, key, callback):  # noqa: ANN001
            return None

    out = tmp_path / "out"
    out.mkdir()
    rec = ClinicRecorder(LocalClient(), out, "exo/**", 512.0, 3600.0)  # type: ignore[arg-type]
    for key in ("exo/../telemetry", "exo/.hidden/telemetry", "exo/a b/telemetry", "exo/" + "x" * 60 + "/status"):
        rec.write(key, time.time_ns(), b'{"seq": 1}')
    assert rec.refused == 4 and list(out.iterdir()) == [] and not (tmp_path / "telemetry").exists()
    rec.write("exo/leg1/telemetry", time.time_ns(), b'{"seq": 1}')
    assert [p.name for p in out.iterdir()] == ["leg1"]
    for robot in list(rec.files):
        rec._finish(robot, "test")


# -- row 8: telemetry that is not the daemon's is contained -------------------------------------
def _forger(session: zenoh.Session, stop: threading.Event, captured: list[tuple[bytes, bytes]]) -> None:
    """A local peer's rows beside the daemon's: unattributed, under another session's id, and
    a real sample of the daemon's replayed (its seq taken again), each claiming `active`."""
    fake = {
        "v": 4,
        "seq": 10**9,
        "stamp_ns": time.time_ns(),
        "t_s": 1.0,
        "mode": "active",
        "joints": ["hip", "knee"],
        "timing": {"lateness_us": 0.0, "work_us": 1.0},
        **{k: [0.1, 0.2] for k in ("q_d_rad", "q_r_rad", "q_rad", "dq_radps", "tau_sent_nm", "tau_ext_hat_nm")},
    }
    n = 0
    while not stop.is_set():
        n += 1
        fake["seq"] += 1
        body = json.dumps(fake).encode()
        session.put("exo/leg1/telemetry", body)
        session.put("exo/leg1/telemetry", body, attachment=source_tag(os.urandom(16), fake["seq"]))
        if captured:
            att, payload = captured[0]
            session.put("exo/leg1/telemetry", payload.replace(b'"idle"', b'"active"'), attachment=att)
        time.sleep(0.002)


@pytest.mark.slow
def test_telemetry_not_the_daemons_is_neither_shown_recorded_nor_reported(rig, tmp_path: Path) -> None:
    """Row 8: with a local peer publishing rows that say `active` beside an idle daemon's,
    `exoctl monitor --json` shows only idle, `exoctl record` keeps each cycle of the daemon's
    once (the peer's refused, counted), and `exoctl report` of that file reads it as one idle
    record. Before: monitor printed the peer's `active` among the daemon's modes, the record
    held both, seq taken twice."""
    rig.start_motorsim("patient.scenario=none")
    rig.start_daemon()
    with rig.client() as c:
        wait_mode(c, "idle")
    peer = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=[rig.endpoint]))
    captured: list[tuple[bytes, bytes]] = []

    def keep(sample: zenoh.Sample) -> None:
        if not captured and sample.attachment is not None:
            captured.append((sample.attachment.to_bytes(), sample.payload.to_bytes()))

    sub = peer.declare_subscriber("exo/leg1/telemetry", keep)
    deadline = time.monotonic() + rig.patience_s(5.0)
    while not captured and time.monotonic() < deadline:
        time.sleep(0.05)
    assert captured, "the peer saw no telemetry of the daemon's"
    sub.undeclare()
    stop = threading.Event()
    forger = threading.Thread(target=_forger, args=(peer, stop, captured), daemon=True)
    forger.start()
    out = tmp_path / "peer.mcap"
    try:
        recorder = subprocess.Popen(
            rig.cli_args("record", "--out", str(out), "--duration", "4", "--json"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=rig.bus.child_env(),
        )
        mon = rig.cli("monitor", "--json", "--duration", "3", "--rate", "20")
        rec_out, rec_err = recorder.communicate(timeout=rig.patience_s(60.0))
    finally:
        stop.set()
        forger.join(5)
        peer.close()
    assert mon.returncode == 0, mon.stderr
    lines = [json.loads(line) for line in mon.stdout.splitlines() if line.strip()]
    assert len(lines) >= 10, mon.stdout[-500:]
    assert {m["telemetry"]["mode"] for m in lines} == {"idle"}, [m["telemetry"]["mode"] for m in lines]
    refused = lines[-1]["not_the_daemons"]
    assert refused["other_source"] > 100 and refused["duplicate_seq"] > 100, refused
    assert recorder.returncode == 0, rec_err
    summary = json.loads(rec_out)
    assert summary["not_the_daemons"]["other_source"] > 100 and summary["not_the_daemons"]["duplicate_seq"] > 100
    from exoctl.record.mcaplog import read_messages

    rows = [m for topic, _, m in read_messages(out) if topic.endswith("/telemetry")]
    seqs = [r["seq"] for r in rows]
    assert len(rows) > 100 and {r["mode"] for r in rows} == {"idle"}, {r["mode"] for r in rows}
    assert len(seqs) == len(set(seqs)) and max(seqs) < 10**9, (len(seqs), len(set(seqs)))
    rep = subprocess.run(
        [exe("exoctl"), "report", str(out), "--out", str(tmp_path / "rep"), "--json"],
        capture_output=True,
        text=True,
        timeout=rig.patience_s(120.0),
    )
    assert rep.returncode == 0, rep.stderr
    m = json.loads(rep.stdout)
    assert m["modes"] == ["idle"] and m["duplicate_rows"] == 0 and m["rejected_rows"] == 0, m


@pytest.mark.slow  # seconds: beyond the fast tier
@pytest.mark.every_python
def test_a_report_of_a_record_with_a_peers_rows_is_bounded_and_counts_what_it_refused(tmp_path: Path) -> None:
    """Row 8's report: 60 "walks" (the mode flipping active/fault every 20 cycles, as a peer's
    rows among the daemon's did), each cycle twice, and rows that are no cycle record (a wrong
    type, another joint count): the report finishes with at most 20 pages, every duplicate and
    rejected row counted, in one line each; before it drew a page per walk (1,454 pages, over
    6 minutes, for a 20 s file) and a wrong-typed row was a KeyError traceback."""
    from exoctl.app.report import MAX_SUMMARY_PAGES
    from exoctl.record.mcaplog import McapLogger
    from exoctl.record.records import row_layout
    from exoctl.runtime.interface import channels

    lay = row_layout(("hip", "knee"))
    rec = McapLogger(str(tmp_path), "rec", channels(lay), path=str(tmp_path / "rec.mcap"))
    t0 = T0_NS
    n = 1200
    for k in range(n):
        v = made_row(lay, k, "active" if (k // 20) % 2 == 0 else "fault", lambda k, _i: 0.01 * k)
        row = lay.cycle_json(v)
        for _ in range(2):  # the daemon's and the peer's copy
            rec.log("/exo/cycle", row, t0 + k * 1_000_000)
    bad = json.loads(lay.cycle_json(v))
    rec.log("/exo/cycle", json.dumps({**bad, "seq": "9999"}).encode(), t0 + n * 1_000_000)
    rec.log("/exo/cycle", json.dumps({**bad, "seq": 9998, "q_rad": [0.0]}).encode(), t0 + n * 1_000_000)
    rec.close()
    t = time.monotonic()
    r = subprocess.run(
        [exe("exoctl"), "report", str(tmp_path / "rec.mcap"), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    took_s = time.monotonic() - t
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["cycles"] == n and m["duplicate_rows"] == n and m["rejected_rows"] == 2, m
    assert len(m["sessions"]) >= 25 and len(m["summary_pages"]) == MAX_SUMMARY_PAGES, len(m["sessions"])
    assert m["summary_pages_left_out"] == len(m["sessions"]) - MAX_SUMMARY_PAGES
    assert len(list((tmp_path / "out").glob("summary*.html"))) == MAX_SUMMARY_PAGES
    assert f"not taken: {n} rows whose seq was already in the record, 2 messages" in r.stdout, r.stdout
    assert "Traceback" not in r.stderr, (r.stderr, took_s)


def _truth_flood(session: zenoh.Session, stop: threading.Event) -> None:
    """A peer's truth samples as fast as it can put them: good, hostile and huge."""
    bodies = [
        json.dumps({"stamp_ns": time.time_ns(), "tau_ext_nm": [1.0, 2.0]}).encode(),
        json.dumps({"stamp_ns": "x", "tau_ext_nm": [1.0] * 5000}).encode(),
        json.dumps({"stamp_ns": time.time_ns(), "tau_ext_nm": [1.0] * 5000}).encode(),
        b"[" * 4000,
        b"",
    ]
    while not stop.is_set():
        for b in bodies:
            session.put("exo/leg1/sim/truth", b)


@pytest.mark.slow
def test_the_console_opens_under_a_flood_and_closes_connections_that_never_ask(rig) -> None:
    """Rows 8 and 9 at the console: 40 pages open (each its hello) while a peer floods truth
    samples (before, 15 of 40 failed: "deque mutated during iteration" in Console.hello);
    100 connections that send nothing: those over the cap are closed at once, the others
    after the header timeout, and the page is served throughout (before: held open, 45 s+)."""
    import asyncio
    import socket

    import aiohttp
    from test_console import ConsoleProc

    from exoctl.app.console import HEADER_TIMEOUT_S, MAX_CONNECTIONS

    rig.start_motorsim("patient.scenario=none")
    rig.start_daemon()
    console = ConsoleProc(rig)
    port = int(console.url.split(":")[2].split("/")[0])
    token = console.url.split("token=")[1]
    own = f"http://127.0.0.1:{port}"
    with rig.client() as c:
        wait_mode(c, "idle")
    peer = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=[rig.endpoint]))
    stop = threading.Event()
    flood = threading.Thread(target=_truth_flood, args=(peer, stop), daemon=True)
    flood.start()

    async def pages(n: int) -> list[str]:
        async def one() -> str:
            async with (
                aiohttp.ClientSession() as s,
                s.ws_connect(f"ws://127.0.0.1:{port}/ws?token={token}", headers={"Origin": own}) as ws,
            ):
                msg = await ws.receive(timeout=20)
                return json.loads(msg.data)["type"] if msg.type == aiohttp.WSMsgType.TEXT else str(msg.type)

        return list(await asyncio.gather(*(one() for _ in range(n)), return_exceptions=False))

    try:
        time.sleep(1.0)
        assert asyncio.run(pages(40)) == ["hello"] * 40
    finally:
        stop.set()
        flood.join(5)
        peer.close()
    assert console.p.poll() is None

    idle = []
    for _ in range(100):
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        idle.append(s)
    time.sleep(0.5)
    closed_at_once = 0
    for s in idle:
        s.settimeout(0.05)
        try:
            closed_at_once += s.recv(1) == b""
        except (TimeoutError, ConnectionError):
            pass
    # the cap counts every connection the console holds (its own pages' are closed by now)
    assert 100 - MAX_CONNECTIONS - 2 <= closed_at_once <= 100 - MAX_CONNECTIONS + 2, closed_at_once
    t = time.monotonic()
    for s in idle:
        s.settimeout(HEADER_TIMEOUT_S + rig.patience_s(10.0))
        try:
            assert s.recv(1) == b""
        except ConnectionError:
            pass
        s.close()
    assert time.monotonic() - t < HEADER_TIMEOUT_S + rig.patience_s(10.0)
    page = socket.create_connection(("127.0.0.1", port), timeout=5)
    page.sendall(f"GET /?token={token} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n".encode())
    assert page.recv(64).startswith(b"HTTP/1.1 200"), "the page was not served after the idle connections"
    page.close()


def test_certificate_names_are_one_person_whatever_their_case(tmp_path: Path) -> None:
    """Row 9: anna and ANNA were two people; a name with a trailing newline passed the check;
    the length message said 1-63 where 41 is the limit. Each is refused in one line, nothing written."""
    from exoctl.remote import certs

    d = tmp_path / "certs"
    certs.init(d, robot="leg1")
    certs.issue(d, "anna", "operator")
    before = sorted(p.name for p in d.iterdir()), (d / "roles.toml").read_text()
    for name, says in (
        ("ANNA", "already has a certificate as 'anna'"),
        ("Anna", "already has a certificate as 'anna'"),
        ("LEG1", "is the robot's own name"),
        ("anna\n", "1-41 characters"),
        ("a" * 42, "1-41 characters"),
    ):
        with pytest.raises(certs.CertError) as err:
            certs.issue(d, name, "operator")
        assert says in str(err.value) and "\n" not in str(err.value), err.value
    assert (sorted(p.name for p in d.iterdir()), (d / "roles.toml").read_text()) == before
    (d / "roles.toml").write_text(before[1] + '\n[clients."ANNA"]\nrole = "viewer"\n')
    with pytest.raises(certs.CertError, match="are one name"):
        certs.read_roles(d)


@pytest.mark.slow
def test_with_the_daemon_gone_its_replayed_status_shows_no_live_robot(rig) -> None:
    """Row 4 on the real processes: a peer keeps the daemon's signed status and events while it
    walks; the daemon stops (its key file goes with it); the peer listens on the daemon's
    port and replays them. The console, still connected, says unreachable and shows none of
    the old events again; `exoctl status` says no daemon (before: the console showed
    ACTIVE, daemon live, and took the old events at any time)."""
    import asyncio

    import aiohttp
    from test_console import ConsoleProc

    rig.start_motorsim("patient.scenario=none")
    daemon = rig.start_daemon("--autostart")
    with rig.client() as c:
        wait_mode(c, "active")
    console = ConsoleProc(rig)
    port = int(console.url.split(":")[2].split("/")[0])
    token = console.url.split("token=")[1]
    own = f"http://127.0.0.1:{port}"
    kept: list[tuple[str, bytes, bytes]] = []
    peer = open_session(make_config(listen=["tcp/127.0.0.1:0"], connect=[rig.endpoint]))
    subs = [
        peer.declare_subscriber(
            f"exo/leg1/{feed}",
            lambda s: (
                kept.append((str(s.key_expr), s.payload.to_bytes(), s.attachment.to_bytes()))
                if s.attachment is not None
                else None
            ),
        )
        for feed in ("status", "events")
    ]
    time.sleep(1.5)
    with rig.client() as c:
        c.command("stop", {"by": "the test"})  # an event to replay
        wait_mode(c, "idle", 10.0)
    time.sleep(0.5)
    for s in subs:
        s.undeclare()
    peer.close()
    statuses = [k for k in kept if k[0].endswith("/status") and b'"active"' in k[1]]
    events = [k for k in kept if k[0].endswith("/events")]
    assert statuses and events, (len(statuses), len(events))
    daemon.signal(__import__("signal").SIGTERM)
    assert daemon.wait_exit(30) == 0
    assert not (rig.identity_dir / "leg1.pub").exists(), "the daemon left its key file"

    impostor = open_session(make_config(listen=[rig.endpoint]))  # the daemon's own port
    stop = threading.Event()

    def replay() -> None:
        while not stop.is_set():
            for key, payload, att in statuses[-4:] + events:
                impostor.put(key, payload, attachment=att)
            time.sleep(0.25)

    t = threading.Thread(target=replay, daemon=True)
    t.start()

    async def watch(seconds: float) -> list[dict]:
        got: list[dict] = []
        async with (
            aiohttp.ClientSession() as s,
            s.ws_connect(f"ws://127.0.0.1:{port}/ws?token={token}", headers={"Origin": own}) as ws,
        ):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    msg = await ws.receive(timeout=max(0.05, end - time.monotonic()))
                except TimeoutError:
                    break
                if msg.type == aiohttp.WSMsgType.TEXT:
                    got.append(json.loads(msg.data))
        return got

    try:
        time.sleep(3.0)  # the console's link finds the impostor, its replays flow
        pushed = asyncio.run(watch(4.0))
        status = rig.cli("status")
    finally:
        stop.set()
        t.join(5)
        impostor.close()
    hello, updates = pushed[0], pushed[1:]
    assert hello["type"] == "hello" and hello["reachable"] is False, hello.get("reachable")
    assert updates and not any(u.get("reachable") for u in updates), [u.get("reachable") for u in updates][:10]
    assert not any(u.get("events") for u in updates), [u["events"] for u in updates if u.get("events")][:2]
    assert status.returncode == 3 and "no daemon" in status.stderr, (status.returncode, status.stdout, status.stderr)
