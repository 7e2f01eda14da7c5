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


@pytest.fixture(scope="session")
def config():
    from exoctl.config import load_config

    return load_config(CONFIG)


def has_vcan0() -> bool:
    return Path("/sys/class/net/vcan0").exists()


socketcan = pytest.mark.skipif(not has_vcan0(), reason="no SocketCAN vcan0 on this kernel "
                               "(tools/dev.py test runs these inside ../shared/tools/vcan-vm)")
os.environ.setdefault("MPLBACKEND", "Agg")
