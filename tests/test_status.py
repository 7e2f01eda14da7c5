"""The status as the interface builds it is what its schema (record/schemas.py) says: every
field valid and declared, one leg and two, before any reply and while walking. The
schema is written beside the builder, so this is where they are held together, in the
fast tier (a field added to one and not the other failed only in the process tests)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from conftest import CONFIG
from support.schemas import undeclared, validator

from exoctl.config.files import shipped_dir
from exoctl.config.settings import load_config
from exoctl.core.modes import Request
from exoctl.record.schemas import status_schema
from exoctl.record.strict_json import dumps, loads
from exoctl.runtime.daemon import hello_of
from exoctl.runtime.interface import Interface, parse_args
from exoctl.runtime.ipc import Region
from exoctl.runtime.shared import shared_layout
from firmware_sim.inproc import InProcessRig


@pytest.mark.parametrize("config", [CONFIG, shipped_dir() / "bilateral.toml"], ids=["one-leg", "two-legs"])
def test_the_status_the_interface_builds_is_what_its_schema_says(config: Path, tmp_path: Path) -> None:
    cfg = load_config(config)
    rig = InProcessRig(cfg, ["patient.scenario=paper-eq33"])
    rig.handshake()
    region = Region.create(shared_layout(cfg))
    try:
        args = parse_args(["--fd", "0", "--parent", "1", "--config", str(config), "--no-zenoh", "--no-mcap"])
        iface = Interface(args, cfg, region)
        ports = [leg.motors for leg in rig.legs]
        iface.hello = hello_of(cfg, rig.robot, ports, "in-process", {"policy": "SCHED_OTHER"}, time.time_ns())
        legs = [leg.name for leg in cfg.robot_legs() if leg.name]
        schema = status_schema(cfg.joint_names, legs)
        check = validator(schema)
        for when in ("idle", "walking"):
            if when == "walking":
                rig.run(1.0, {0.0: [Request("start", None, "test", 1)]})
            iface.state = rig.robot.state()
            for final in (False, True):
                st = loads(dumps(iface.status(final=final)))  # as published: strict JSON
                errors = [f"{'/'.join(map(str, e.path))}: {e.message}" for e in check.iter_errors(st)]
                assert errors == [], (when, errors[:5])
                assert undeclared(st, schema) == [], when
                assert set(st["motors"]) == set(cfg.joint_names)
            assert st["mode"] == ("active" if when == "walking" else "idle")
        # a field the schema does not declare is seen (the check can fail)
        assert undeclared({**st, "not_in_the_schema": 1}, schema) == ["not_in_the_schema"]
    finally:
        region.close()
