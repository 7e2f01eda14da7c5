"""SIGHUP in the interface process: the parameter thread (runtime/setter.py) re-reads the
config files, applies what is live and names every section that changed but needs a
restart, derived from the config's own field markers (settings.py), so none is missed."""

from __future__ import annotations

import shutil
import threading
from dataclasses import fields
from pathlib import Path
from typing import Any

from exoctl.config.params import LiveParams
from exoctl.config.settings import ExoConfig, load_config
from exoctl.runtime.setter import RESTART_NEEDED, ParamSetter, Reply

ROOT = Path(__file__).resolve().parents[1]


class Interface:
    """What the setter asks of the interface process; the loop answers every set at once."""

    def __init__(self, cfg: ExoConfig) -> None:
        self.params = LiveParams.from_config(cfg)
        self.counters = type("Counters", (), {"iface_refused": 0})()
        self.events: list[tuple[str, str]] = []
        self.applied: list[LiveParams] = []
        self.done = threading.Event()

    def forward(self, kind: str, payload: Any, by: str, on_answer: Reply) -> str | None:
        self.applied.append(payload)
        on_answer({"ok": True, "changed": {}, "params": payload.as_dict()})
        return None

    def event(self, level: str, message: str, stamp_ns: int | None = None) -> None:
        self.events.append((level, message))
        if message.startswith(("parameters reloaded", "reload refused")):
            self.done.set()

    def record_params(self, record: dict[str, Any]) -> None:
        pass

    def reload_roles(self) -> None:
        pass


def _reload(tmp_path: Path, overlay: str) -> Interface:
    for name in ("exo.toml", "motor_models.toml", "zenoh.json5"):
        shutil.copy(ROOT / "config" / name, tmp_path / name)
    site = tmp_path / "site.toml"
    site.write_text("")
    cfg = load_config([tmp_path / "exo.toml", site])
    iface = Interface(cfg)
    setter = ParamSetter(cfg, iface)
    site.write_text(overlay)
    setter.reload("SIGHUP")
    assert iface.done.wait(10.0), iface.events
    return iface


def test_a_reload_that_changes_legs_and_fleet_says_they_need_a_restart(tmp_path: Path) -> None:
    legs = (ROOT / "config" / "bilateral.toml").read_text().replace('base = "exo.toml"', "")
    iface = _reload(tmp_path, legs + '\n[fleet]\ncerts_dir = "clinic-certs"\n[admittance]\nkd = [90.0, 90.0]\n')
    warnings = [m for level, m in iface.events if level == "warning"]
    assert len(warnings) == 1 and "legs" in warnings[0] and "fleet" in warnings[0], iface.events
    assert "need a restart" in warnings[0] and "admittance" not in warnings[0]
    assert iface.applied and iface.applied[-1].admittance.kd == (90.0, 90.0)  # the live part applied


def test_a_reload_of_live_sections_only_asks_for_no_restart(tmp_path: Path) -> None:
    iface = _reload(tmp_path, "[admittance]\nkd = [85.0, 85.0]\n")
    assert not [m for level, m in iface.events if level == "warning"], iface.events
    assert iface.applied[-1].admittance.kd == (85.0, 85.0)


def test_every_section_of_the_daemons_config_is_live_unread_or_needs_a_restart() -> None:
    marks = {f.name: f.metadata["spec"].on_reload for f in fields(ExoConfig)}
    assert {"legs", "fleet", "remote", "bus", "motors", "motor_limits"} <= set(RESTART_NEEDED)
    assert {name for name, mark in marks.items() if mark == "live"} == {"gait", "admittance", "asmc", "safety"}
    assert set(RESTART_NEEDED) == {name for name, mark in marks.items() if mark == "restart"}


def test_a_reload_that_changes_the_gaits_kind_or_shape_says_so_and_applies_its_speed(tmp_path: Path) -> None:
    """Of [gait], a reload applies the speeds and the amplitude; its kind, the body height and
    the blends shape the walk the loop was built with: named as needing a restart."""
    iface = _reload(tmp_path, '[gait]\nkind = "normal"\nbody_height_m = 1.6\nstart_s = 2.0\namplitude = 0.9\n')
    (warning,) = [m for level, m in iface.events if level == "warning"]
    named = set(warning.removeprefix("reload: ").split(" changed;")[0].split(", "))
    assert {"gait.kind", "gait.body_height_m", "gait.start_s"} <= named, warning
    assert "gait.amplitude" not in warning and "need a restart" in warning
    assert iface.applied[-1].gait.amplitude == 0.9


def test_a_reload_to_a_walk_the_motors_cannot_carry_is_refused_and_changes_nothing(tmp_path: Path) -> None:
    iface = _reload(tmp_path, '[model]\nparams = "winter"\n[gait]\nkind = "normal"\nspeed_kmh = 4.0\n')
    (error,) = [m for level, m in iface.events if level == "error"]
    assert error.startswith("reload refused, parameters unchanged: torque budget: the hip needs 24.4"), error
    assert iface.applied == []
