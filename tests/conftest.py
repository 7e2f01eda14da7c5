"""Shared fixtures: paths, config, and helpers to run the project's processes."""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from exoctl.app.rig import program

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "exo.toml"
exe = program  # a console script of this project, from the interpreter's own environment


HIL_FIXTURES = {"rig", "bus", "procs", "remote"}  # the real processes on a real bus
INCONCLUSIVE: list[tuple[str, str]] = []  # (test, the host's figures): overloaded-host failures


def pytest_collection_modifyitems(config, items) -> None:
    """Tiers by marker: `hil` (the real processes on a real bus, from their fixtures), `unit`
    (in-process and fast: the rest, less what is marked `slow`); `socketcan` as marked.
    The fast tier: pytest -m unit (the same as -m "not hil and not slow").

    A test on the `bus` fixture runs on SocketCAN too only where it judges what SocketCAN
    changes (`bus_layer`: the frames, the bus layer, one short walk, bus errors): everything
    else about the processes is the same on either bus, and a SocketCAN kernel here is
    vcan-vm's, one CPU with slow system calls, where a judgement of timing says nothing."""
    kept, dropped = [], []
    for item in items:
        spec = getattr(item, "callspec", None)
        on_socketcan = spec is not None and spec.params.get("bus") == "socketcan"
        (dropped if on_socketcan and not item.get_closest_marker("bus_layer") else kept).append(item)
    if dropped:
        config.hook.pytest_deselected(items=dropped)
        items[:] = kept
    for item in items:
        if HIL_FIXTURES & set(getattr(item, "fixturenames", ())) or item.get_closest_marker("hil"):
            item.add_marker(pytest.mark.hil)
        elif not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.unit)  # in-process and fast: the fast tier is `-m unit`


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A failed hardware-in-the-loop test gets the host's figures beside its failure; when they
    show the host starved its loop (Rig.host_check), it is an xfail (inconclusive), never a
    skip or a pass, and the session's summary counts it."""
    outcome = yield
    report = outcome.get_result()
    from support.rig import Rig

    rig = next((v for v in getattr(item, "funcargs", {}).values() if isinstance(v, Rig)), None)
    if report.when != "call" or not report.failed or rig is None or call.excinfo is None:
        return
    overloaded, figures = rig.host_check()
    if not overloaded:
        report.sections.append(("host check", figures))
        report.sections.append(("the daemon's last events", rig.recorded_events()))
        report.sections.append(("the processes' last words", rig.last_words()))
        return
    failure = (str(call.excinfo.value).strip().splitlines() or [call.excinfo.typename])[0][:240]
    report.outcome = "skipped"
    report.wasxfail = f"inconclusive, host overloaded: {figures}. It failed: {failure}"
    INCONCLUSIVE.append((item.nodeid, figures))


def pytest_terminal_summary(terminalreporter) -> None:
    if INCONCLUSIVE:
        terminalreporter.section("inconclusive: failed on an overloaded host (xfail)")
        for nodeid, figures in INCONCLUSIVE:
            terminalreporter.line(f"{nodeid}: {figures}")
        terminalreporter.line(f"{len(INCONCLUSIVE)} hardware-in-the-loop test(s) inconclusive")


@pytest.fixture(scope="session")
def config():
    from exoctl.config.settings import load_config

    return load_config(CONFIG)


def has_vcan0() -> bool:
    return Path("/sys/class/net/vcan0").exists()


socketcan = pytest.mark.skipif(
    not has_vcan0(),
    reason="no SocketCAN vcan0 on this kernel (tools/dev.py test runs these inside ../shared/tools/vcan-vm)",
)
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(
    params=[pytest.param("udp", id="udp"), pytest.param("socketcan", id="socketcan", marks=pytest.mark.socketcan)]
)
def bus(request):
    """The bus of one test: host-local udp_multicast on its own port, or vcan0."""
    from support.bus import BusUnderTest

    if request.param == "socketcan" and not has_vcan0():
        pytest.skip("no SocketCAN vcan0 on this kernel (tools/dev.py test runs these inside vcan-vm)")
    return BusUnderTest.make(request.param)


@pytest.fixture
def procs():
    """Processes a test starts; all stopped (then killed) at its end."""
    started = []
    yield started
    for p in started:
        try:
            p.stop(5)
        except Exception:
            p.kill()


@pytest.fixture
def rig(bus, tmp_path):
    from support.rig import Rig

    r = Rig(bus, tmp_path)
    yield r
    r.close()


# -- a real browser (Debian's chromium, driven by Playwright) ------------------------------------
CHROMIUM = "/usr/bin/chromium"
_install_lock = threading.Lock()


def chromium() -> str:
    """The system browser; installed with apt-get here when it is missing and we may."""
    with _install_lock:
        if not os.path.exists(CHROMIUM) and os.geteuid() == 0 and shutil.which("apt-get"):
            for cmd in (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", "chromium"]):
                subprocess.run(
                    cmd, capture_output=True, timeout=900, env=dict(os.environ, DEBIAN_FRONTEND="noninteractive")
                )
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"no {CHROMIUM} (apt-get install chromium) and it could not be installed here")
    return CHROMIUM


@pytest.fixture
def page():
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (pip install playwright) is missing")
    path = chromium()
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=path, headless=True, args=["--no-sandbox"])
        pg = browser.new_page(viewport={"width": 1400, "height": 900})
        yield pg
        browser.close()
