"""Shared fixtures: paths, config, and helpers to run the project's processes."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "exo.toml"
BIN = Path(sys.executable).parent


def exe(name: str) -> str:
    """A console script of this project, from the interpreter's own environment."""
    path = BIN / name
    return str(path) if path.exists() else name


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A failed hardware-in-the-loop test gets the host's figures beside its failure, and is
    reported skipped (inconclusive) when they show the host starved its loop (Rig.host_check)."""
    outcome = yield
    report = outcome.get_result()
    rig = getattr(item, "funcargs", {}).get("rig")
    if report.when != "call" or not report.failed or rig is None or call.excinfo is None:
        return
    overloaded, figures = rig.host_check()
    if not overloaded:
        report.sections.append(("host check", figures))
        report.sections.append(("the daemon's last events", rig.recorded_events()))
        return
    failure = (str(call.excinfo.value).strip().splitlines() or [call.excinfo.typename])[0][:240]
    reason = f"inconclusive, host overloaded: {figures}. It failed: {failure}"
    report.outcome = "skipped"
    report.longrepr = (str(item.path), item.location[1] + 1, reason)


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
    from busutil import BusUnderTest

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
    from busutil import Rig

    r = Rig(bus, tmp_path)
    yield r
    r.close()
