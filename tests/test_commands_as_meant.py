"""Commands only as meant (issue 29): an e-stop that reaches the loop on every Python, no
command from a wildcard read or an empty body, nothing stale or replayed believed. Real
processes on a real bus wherever the row involves them; each test says the row it holds."""

from __future__ import annotations

import json
import time

import pytest
import zenoh
from support.rig import wait_mode

from exoctl.remote.zenoh_link import make_config, open_session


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
def test_an_estop_reaches_the_loop_and_no_wildcard_or_empty_body_commands_anything(rig) -> None:
    """Rows 1 and 2. `exoctl estop` puts a walking daemon in estop on the Python running this
    test (CI runs it on each supported one: 3.11.2 pickled Enum members through
    builtins.getattr, which the loop refused). Then a read of `exo/leg1/**` with an empty
    body, `cmd/*` with a body naming reset, an empty body and a body naming another command
    on the exact keys each leave it in estop; each command queryable refuses in one line."""
    rig.start_motorsim("patient.scenario=none")
    rig.start_daemon("--autostart")
    with rig.client() as c:
        wait_mode(c, "active")
        r = rig.cli("estop")
        assert r.returncode == 0 and r.stdout.strip().startswith("estop: ok, mode estop"), (r.stdout, r.stderr)
        assert wait_mode(c, "estop", 5.0)["mode"] == "estop"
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
        r = c.command("reset", {"by": "the therapist"})  # the command as meant still works
        assert r["ok"] and r["mode"] == "idle", r
