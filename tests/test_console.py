"""The therapist's console in a real browser (Debian's chromium, driven by Playwright)
against the real daemon and emulator on this host's bus."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, exe

from exoctl.record.mcaplog import read_messages


class ConsoleProc:
    def __init__(self, rig) -> None:
        self.p = subprocess.Popen(
            [exe("exoctl"), "--config", str(CONFIG), "--config", str(rig.daemon_overlay), "console"]
            + ["--connect", rig.endpoint, "--port", "0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=rig.bus.child_env(),
        )
        rig.extra_procs.append(self.p)
        line = self.p.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/\?token=[A-Za-z0-9_-]+", line)
        assert m, (line, self.p.stderr.read() if self.p.poll() is not None else "")
        self.url = m.group(0)


def wait_for(page, selector: str, timeout_ms: int) -> None:
    """Wait for a selector; on timeout, fail with what the page showed (reply, fault, events)."""
    try:
        page.wait_for_selector(selector, timeout=timeout_ms)
    except Exception as e:  # playwright's TimeoutError
        shown = page.evaluate(
            "() => ({mode: document.getElementById('mode').dataset.mode,"
            " link: document.getElementById('link').dataset.state,"
            " reply: document.getElementById('reply').textContent,"
            " fault: document.getElementById('fault').textContent,"
            " events: [...document.querySelectorAll('#events li')].slice(0, 8).map((li) => li.textContent)})"
        )
        raise AssertionError(f"{selector} not shown in {timeout_ms} ms; the page showed {shown}") from e


def rig_time_s(status: dict) -> float:
    """The emulator's clock, about: the daemon's uptime (both start within a second)."""
    return float(status.get("uptime_s", 0.0))


def series(page, name: str) -> list:
    return page.evaluate(f"() => data.{name}.map((s) => s.slice())")


@pytest.mark.slow
def test_the_console_walks_stops_refuses_and_survives_the_daemon(rig, page, tmp_path: Path) -> None:
    rig.require_steady_loop()
    # The console and its page first, the daemon after them: the page's first load (a fresh
    # machine's first chromium, first imports) costs no time of the patient's clock below.
    console = ConsoleProc(rig)
    page.goto(console.url)
    wait_for(page, '#link[data-state="unreachable"]', 30000)
    # The patient pushes from 8 s of the session on (motor mode at the handshake): earlier, an
    # idle (damped) leg could be pushed onto its end stop before the page and its click.
    rig.start_motorsim("patient.scenario=paper-eq33", 'patient.options={"start_s": 8.0}')
    daemon = rig.start_daemon()
    wait_for(page, '#link[data-state="live"]', 6000)
    wait_for(page, '#mode[data-mode="idle"]', 2000)

    page.click("#start-active")
    wait_for(page, '#mode[data-mode="active"]', 15000)
    assert page.inner_text("#mode").strip().lower() == "active"
    time.sleep(4.0)  # into the gait
    hip0, knee0, t0 = series(page, "hip"), series(page, "knee"), page.evaluate("() => data.t.slice()")
    time.sleep(2.0)
    hip1, knee1, t1 = series(page, "hip"), series(page, "knee"), page.evaluate("() => data.t.slice()")
    # ~60 points a second (10 s kept): a slowed host's interface sheds some (CI: 285 in 6.4 s)
    assert t1[-1] - t0[-1] > 1.5 and t1[-1] - t1[0] > 3.0 and len(t1) > 25 * (t1[-1] - t1[0]), (len(t1), t1[0], t1[-1])
    # The measured trace follows the gait, whatever the start blend's phase: over the page's
    # whole window q moves as q_r does and stays near it (a fixed step in q once missed a slow blend).
    for name, after in (("hip", hip1), ("knee", knee1)):
        q_r, q = np.array(after[1], float), np.array(after[2], float)
        ok = np.isfinite(q_r) & np.isfinite(q)
        q_r, q = q_r[ok], q[ok]
        span = float(np.ptp(q_r))
        err = float(np.sqrt(np.mean((q - q_r) ** 2)))
        assert span > 0.05, (name, span)  # seconds of gait, blend or not
        assert float(np.ptp(q)) > 0.5 * span and err < 0.25 * span, (name, span, float(np.ptp(q)), err)
    assert hip0 != hip1 and knee0 != knee1  # and the page kept drawing new points

    with rig.client() as c:
        before = c.params()["params"]
        page.fill('tr[data-key="admittance.kd"] input[data-j="0"]', "-5")
        page.click("#apply")
        page.wait_for_function("() => document.getElementById('param-error').textContent.length > 0", timeout=5000)
        err = page.inner_text("#param-error")
        assert err.startswith("refused, nothing changed") and "admittance.kd" in err, err
        assert page.get_attribute('tr[data-key="admittance.kd"]', "class") == "refused"
        assert c.params()["params"] == before
        page.fill('tr[data-key="admittance.kd"] input[data-j="0"]', "90")
        page.click("#apply")
        page.wait_for_function("() => document.getElementById('reply').textContent.includes('applied')", timeout=5000)
        assert c.params()["params"]["admittance.kd"][0] == 90.0
        page.wait_for_function(
            "() => document.querySelector('tr[data-key=\"admittance.kd\"] input[data-j=\"0\"]').value === '90'",
            timeout=5000,
        )
        time.sleep(2.0)
        shot = tmp_path / "console-walking.png"
        page.screenshot(path=str(shot), full_page=True)
        assert shot.stat().st_size > 20_000
        if os.environ.get("EXOCTL_SCREENSHOT_DIR"):  # docs/stop_figures.py's way: refresh the docs' copy
            shutil.copy(shot, Path(os.environ["EXOCTL_SCREENSHOT_DIR"]) / "console.png")

        page.click("#estop")
        wait_for(page, '#mode[data-mode="estop"]', 3000)
        pressed_ns = int(page.evaluate("() => window.estopPressedMs") * 1e6)
        assert c.status()["mode"] == "estop"
        assert "E-STOP" in page.inner_text("#fault")

    daemon.signal(signal.SIGTERM)
    assert daemon.wait_exit(30) == 0
    wait_for(page, '#link[data-state="unreachable"]', 5000)
    assert "UNREACHABLE" in page.inner_text("#link")
    events = [m for _, _, m in read_messages(rig.mcap, {"/exo/events"})]
    stopped = next(e for e in events if "→ estop" in e["message"])
    took_ms = (stopped["timestamp"]["sec"] * 10**9 + stopped["timestamp"]["nsec"] - pressed_ns) * 1e-6
    assert 0 < took_ms < 200, f"e-stop {took_ms:.0f} ms after the press"  # press → the loop's transition
    rows = [m for _, _, m in read_messages(rig.mcap, {"/exo/cycle"})]
    est = [r for r in rows if r["mode"] == "estop"]
    # torque off from the first e-stop cycle: t_ff is the zero code, which the drivers decode as
    # -0.0044 N·m (12 bits over ±18 N·m have no exact zero)
    assert est and max(abs(x) for r in est for x in r["tau_sent_nm"]) < 0.005, [r["tau_sent_nm"] for r in est[:3]]

    rig.mcap = tmp_path / "second.mcap"
    rig.start_daemon(notify=False)  # the first one's notify socket is still the rig's
    wait_for(page, '#link[data-state="live"]', 20000)
    wait_for(page, '#mode[data-mode="idle"]', 10000)
    console.p.send_signal(signal.SIGTERM)
    assert console.p.wait(10) == 0


@pytest.mark.slow
def test_the_console_starts_a_patients_session_and_shows_participation_per_stride(rig, page, tmp_path) -> None:
    """A patient ID typed on the console goes into the session (a name is refused there, one line,
    nothing starts); while walking the page shows each stride's work as the daemon measured it."""
    rig.require_steady_loop()
    # the normal gait at 3 km/h: a stride in 1.59 s (the paper's takes 28.9 s)
    fast = rig.overlay("fast-gait.toml", '[gait]\nkind = "normal"\nspeed_kmh = 3.0\n')
    console = ConsoleProc(rig)
    page.goto(console.url)
    # The patient pushes through most of the first stride, and has stopped by the time the test
    # stops the walk; not from motor mode on (the handshake): pushed while idle, the damped leg's
    # knee reached -0.60 rad before the click and the start was refused (seen in CI).
    rig.start_motorsim("patient.scenario=paper-eq33", 'patient.options={"start_s": 6.0, "end_s": 10.0}')
    daemon = rig.start_daemon(overlays=(fast,))
    wait_for(page, '#mode[data-mode="idle"]', 15000)
    page.fill("#patient", "Anna Smith")
    page.click("#start-active")
    page.wait_for_function("() => document.getElementById('reply').textContent.includes('refused')", timeout=5000)
    assert "pseudonymous" in page.inner_text("#reply")
    time.sleep(1.0)
    assert page.get_attribute("#mode", "data-mode") == "idle"
    page.fill("#patient", "P042")
    page.click("#start-active")
    wait_for(page, '#mode[data-mode="active"]', 15000)
    page.wait_for_function("() => document.getElementById('stride-now').textContent.includes('P042')", timeout=5000)
    wait_for(page, "#stride-bars .stride", 30000)  # the first whole stride, shown as it ends
    page.wait_for_function(  # a stride the patient pushed through, shown as it ends
        "() => [...document.querySelectorAll('#stride-bars .stride .bar')]"
        ".some((b) => Math.abs(Number(b.dataset.work)) > 0.05)",
        timeout=20000,
    )
    shown = page.evaluate(
        "() => Object.fromEntries([...document.querySelectorAll('#stride-bars .stride')].map((g) => "
        "[g.dataset.stride, [...g.querySelectorAll('.bar')].map((b) => Number(b.dataset.work))]))"
    )
    with rig.client() as c:
        st = c.status()
    measured = {f"{s['leg']}-{s['index']}": s["work_j"] for s in st["session"]["strides"]}
    assert shown and set(shown) <= set(measured)  # each stride the page shows, as the daemon measured it
    for stride, work in shown.items():
        assert work == pytest.approx(measured[stride], abs=1e-9), stride
    assert st["session"]["patient"] == "P042" and page.inner_text("#steps").strip() == str(st["session"]["steps"])
    # the speed the therapist sets is the walking speed of the gait the daemon walks, in km/h
    assert page.is_visible('#params tr[data-key="gait.speed_kmh"]')
    assert not page.is_visible('#params tr[data-key="gait.speed"]')
    assert page.input_value('#params tr[data-key="gait.speed_kmh"] input') == "3"
    page.fill('#params tr[data-key="gait.speed_kmh"] input', "2.5")
    page.click("#apply")
    page.wait_for_function("() => document.getElementById('reply').textContent.includes('gait.speed_kmh')")
    with rig.client() as c:
        assert c.params("gait.speed_kmh")["params"]["gait.speed_kmh"] == 2.5  # as the daemon has it
    shot = tmp_path / "console-strides.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 20_000
    if os.environ.get("EXOCTL_SCREENSHOT_DIR"):
        shutil.copy(shot, Path(os.environ["EXOCTL_SCREENSHOT_DIR"]) / "console-strides.png")
    while rig_time_s(st) < 11.0:  # the patient has let go
        time.sleep(0.2)
        with rig.client() as c:
            st = c.status()
    page.click("#stop")
    wait_for(page, '#mode[data-mode="idle"]', 30000)
    page.wait_for_function("() => document.getElementById('stride-now').textContent.includes('last session')")
    daemon.signal(signal.SIGTERM)
    assert daemon.wait_exit(30) == 0
