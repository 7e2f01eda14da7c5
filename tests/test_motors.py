"""`exoctl motors scan` and `motors zero` against the emulated drivers on the real bus
(issue 31): who answers and what, a zero set through the firmware's silence after it and
confirmed by a reply, and both refused while a host drives the bus."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
from conftest import CONFIG, ROOT, exe

pytestmark = pytest.mark.slow

KNEE_ENCODER_AT_STRAIGHT_RAD = 0.7  # the knee motor mounted with its encoder there when the knee is straight


def mounted(tmp_path: Path) -> Path:
    """The emulator's drivers as mounted on a real leg: the knee's encoder not at 0."""
    p = tmp_path / "mounted.toml"
    p.write_text(
        '[[motors]]\njoint = "hip"\nid = 1\nmodel = "AK80-9"\ndirection = 1\nzero_offset_rad = 0.0\n\n'
        f'[[motors]]\njoint = "knee"\nid = 2\nmodel = "AK80-9"\ndirection = 1\n'
        f"zero_offset_rad = {KNEE_ENCODER_AT_STRAIGHT_RAD}\n"
    )
    return p


def motors(rig, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [exe("exoctl"), "--config", str(CONFIG), "--config", str(rig.daemon_overlay), "motors", *args],
        capture_output=True,
        text=True,
        timeout=rig.patience_s(60.0),
        env=rig.bus.child_env(),
    )


@pytest.mark.parametrize("profile", ["exact", "real-drivers"])
def test_scan_lists_the_drivers_and_zero_waits_out_the_silence_and_confirms_the_new_zero(
    rig, tmp_path, profile: str
) -> None:
    """The emulator's drivers with a 1 s silence after set-zero (TMotorCANControl: "about a
    second") and the knee's encoder at 0.7 rad, exact or as real drivers (which also answer
    nothing out of motor mode but the enter frame): scan finds ids 1 and 2 (8-byte replies,
    30 °C, no error; nothing at 3, 4); zero of the knee answers again after that silence at
    0 rad, a scan after reads it there, and the hip is untouched."""
    profiles = (ROOT / "config" / "motorsim-real-drivers.toml",) if profile == "real-drivers" else ()
    rig.start_motorsim("patient.scenario=none", "driver.zero_silence_s=1.0", configs=(*profiles, mounted(tmp_path)))
    r = motors(rig, "scan", "--ids", "1-4", "--json")
    assert r.returncode == 0, r.stderr
    scan = json.loads(r.stdout)
    found = {f["id"]: f for f in scan["found"]}
    assert sorted(found) == [1, 2] and scan["missing"] == [], scan
    assert found[2]["joint"] == "knee" and found[2]["reply_bytes"] == 8 and found[2]["error"] == 0, found[2]
    assert found[2]["temperature_c"] == 30 and "CubeMars" in found[2]["firmware"], found[2]
    assert found[2]["position_rad"] == pytest.approx(KNEE_ENCODER_AT_STRAIGHT_RAD, abs=0.01), found[2]
    t0 = time.monotonic()
    z = motors(rig, "zero", "--joint", "knee", "--json")
    assert z.returncode == 0, z.stderr
    zeroed = json.loads(z.stdout)
    assert zeroed["before_rad"] == pytest.approx(KNEE_ENCODER_AT_STRAIGHT_RAD, abs=0.01), zeroed
    assert abs(zeroed["after_rad"]) < 0.01 and 1.0 <= zeroed["silent_s"] < 2.0, zeroed
    assert time.monotonic() - t0 >= 1.0
    after = {f["id"]: f for f in json.loads(motors(rig, "scan", "--ids", "1-2", "--json").stdout)["found"]}
    assert abs(after[2]["position_rad"]) < 0.01 and abs(after[1]["position_rad"]) < 0.01, after
    stats = json.loads(rig.stats.read_text()) if rig.stats.exists() else None
    assert stats is None or not stats["drivers"]["knee"]["enabled"]


def test_scan_and_zero_refuse_a_bus_a_daemon_drives_and_a_joint_that_is_not_there(rig) -> None:
    rig.start_motorsim("patient.scenario=none")
    bad = motors(rig, "zero", "--joint", "ankle")
    assert bad.returncode == 2 and "no such joint (have: hip, knee)" in bad.stderr, bad.stderr
    ids = motors(rig, "scan", "--ids", "0-300")
    assert ids.returncode == 2 and "CAN ids are 1..127" in ids.stderr, ids.stderr
    d = rig.start_daemon()  # idle: it sends its damping frames every cycle
    with rig.client() as c:
        from support.rig import wait_mode

        wait_mode(c, "idle")
    for args in (("scan",), ("zero", "--joint", "knee")):
        r = motors(rig, *args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 1 and len(lines) == 1, (args, r.stderr)
        assert "the bus carries another host's commands" in lines[0] and "stop exoctld" in lines[0], lines
    with rig.client() as c:
        st = c.status()
        assert st is not None and st["mode"] == "idle" and all(m["motor_mode"] for m in st["motors"].values()), st
    d.stop()
