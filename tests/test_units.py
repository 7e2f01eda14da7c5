"""In-process tests of the modules between the maths and the processes: config files,
live parameters, the cycle row, shared counters and histograms, sd_notify, MCAP files."""

from __future__ import annotations

import json
import os
import socket
from array import array
from pathlib import Path

import pytest

from exoctl.config import files
from exoctl.config.params import LiveParams, ParamError, apply_changes, parse_assignments
from exoctl.config.settings import load_config
from exoctl.core.errors import EXIT_USAGE, ExoError
from exoctl.core.spec import ConfigError
from exoctl.record.mcaplog import ChannelSpec, McapFile, is_complete, read_messages
from exoctl.record.records import (
    MODE_CODE,
    ONE_LEG,
    PHASES,
    SequenceGaps,
    joint_states,
)
from exoctl.record.schemas import cycle_schema
from exoctl.runtime.ipc import Region
from exoctl.runtime.loop import Counters, Histogram
from exoctl.runtime.sdnotify import Notifier, watchdog_interval_s
from exoctl.runtime.shared import COUNTERS, HISTOGRAMS, shared_layout

SHIPPED = files.shipped_dir()


# -- config files ---------------------------------------------------------------------------
def test_layers_override_key_by_key_and_reserved_keys_are_refused(tmp_path: Path) -> None:
    a = tmp_path / "a.toml"
    b = tmp_path / "b.toml"
    a.write_text("[safety]\nfeedback_timeout_ms = 10.0\ntorque_max_nm = [15.0, 15.0]\n[loop]\nrate_hz = 1000\n")
    b.write_text("[safety]\nfeedback_timeout_ms = 500.0\n")
    t = files.layer_files([a, b])
    assert t["safety"] == {"feedback_timeout_ms": 500.0, "torque_max_nm": [15.0, 15.0]}
    assert t["loop"]["rate_hz"] == 1000
    b.write_text('path = "x"\n')
    with pytest.raises(ConfigError, match="path: unknown key"):
        files.layer_files([a, b], reserved=("path",))


def test_a_broken_file_is_one_line_naming_it(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[safety\n")
    with pytest.raises(ConfigError) as exc:
        files.read_toml(bad)
    assert str(bad) in str(exc.value) and "not valid TOML" in str(exc.value)
    assert exc.value.code == EXIT_USAGE and isinstance(exc.value, ExoError)
    with pytest.raises(ConfigError, match="no such config file"):
        files.read_toml(tmp_path / "missing.toml")


def test_assignments_parse_numbers_lists_json_and_words() -> None:
    got = files.parse_assignments(["admittance.kd=80,60", "gait.speed=1.2", 'patient.options={"start_s": 1}', "x.y=on"])
    assert got == {"admittance.kd": [80.0, 60.0], "gait.speed": 1.2, "patient.options": {"start_s": 1}, "x.y": "on"}
    for bad in (["kd"], ["=3"], ["a.b=1,x"], ["a.b=NaN"]):
        with pytest.raises(ConfigError):
            files.parse_assignments(bad)
    with pytest.raises(ParamError):  # the CLI's form of the same parser
        parse_assignments(["a.b=1,x"])
    table: dict = {"patient": {"scenario": "none"}}
    files.set_dotted(table, {"patient.scenario": "step", "faults.drop": 0.1})
    assert table == {"patient": {"scenario": "step"}, "faults": {"drop": 0.1}}


def test_shipped_configs_load_and_copy_out(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config(SHIPPED / "exo.toml")
    assert cfg.loop.period_us == 1000 and cfg.safety.feedback_timeout_ms == 10.0
    written = files.init_dir(tmp_path / "site")
    assert {p.name for p in written} == set(files.SHIPPED_FILES)
    copied = load_config(tmp_path / "site" / "exo.toml")
    assert copied.motor_limits == cfg.motor_limits
    with pytest.raises(ConfigError, match="already has"):
        files.init_dir(tmp_path / "site")
    monkeypatch.chdir(tmp_path)  # no ./config here: the shipped file
    monkeypatch.delenv("EXOCTL_CONFIG", raising=False)
    assert files.find_config("exo.toml", "EXOCTL_CONFIG") == SHIPPED / "exo.toml"
    monkeypatch.setenv("EXOCTL_CONFIG", str(tmp_path / "site" / "exo.toml"))
    assert files.find_config("exo.toml", "EXOCTL_CONFIG") == tmp_path / "site" / "exo.toml"


# -- live parameters ------------------------------------------------------------------------
def test_a_refused_set_changes_nothing_and_names_the_key() -> None:
    cfg = load_config(SHIPPED / "exo.toml")
    live = LiveParams.from_config(cfg)
    new = apply_changes(live, {"admittance.kd": [80.0, 60.0]}, cfg.safety)
    assert list(new.get("admittance.kd")) == [80.0, 60.0] and list(live.get("admittance.kd")) != [80.0, 60.0]
    for changes, needle in (
        ({"admittance.kd": [-1.0, 60.0]}, "admittance.kd"),
        ({"safety.torque_max_nm": [99.0, 15.0]}, "torque_max_nm"),
        ({"no.such": 1}, "no.such"),
        ({"admittance.kd": [80.0, 60.0], "asmc.phi": [0.0, 0.4]}, "asmc.phi"),
    ):
        with pytest.raises(ParamError, match=needle.replace(".", r"\.")):
            apply_changes(live, changes, cfg.safety)
    assert live.as_dict() == LiveParams.from_config(cfg).as_dict()


# -- the cycle row --------------------------------------------------------------------------
def _row_values() -> dict:
    vals: dict = {}
    for i, f in enumerate(ONE_LEG.fields):
        base = {"d": 0.25 * i, "f": 1.5 * i, "q": 1000 + i, "h": i, "B": 1, "?": True}[f.code]
        vals[f.name] = base if f.count == 1 else [base] * f.count
    vals["mode"], vals["stop_phase"] = MODE_CODE["passive"], 0
    return vals


def test_a_packed_row_decodes_to_the_values_sent_under_their_names() -> None:
    vals = _row_values()
    buf = bytearray(ONE_LEG.size)
    ONE_LEG.pack_row(buf, 0, **vals)
    d = ONE_LEG.to_dict(ONE_LEG.struct.unpack(bytes(buf)))
    assert d["seq"] == vals["seq"] and d["t_s"] == vals["t_s"] and d["q_rad"] == vals["q_rad"]
    assert d["mode"] == "passive" and d["stop_phase"] is None
    assert d["timing"]["phase_us"] == dict(zip(PHASES, vals["phase_us"]))
    assert set(cycle_schema(ONE_LEG)["required"]) <= set(d)
    with pytest.raises(TypeError):
        ONE_LEG.pack_row(buf, 0, **{k: v for k, v in vals.items() if k != "q_rad"})  # every field, by name


@pytest.mark.slow
def test_the_fast_payload_encoders_give_strict_json_of_any_row_non_finite_as_null() -> None:
    import math
    import random

    from exoctl.record.strict_json import dumps, loads

    rng = random.Random(7)
    odd = [0.0, -0.0, 1e-300, 1e22, -123456.789, float("nan"), float("inf"), -float("inf")]
    pick = {
        "d": lambda: rng.choice(odd) if rng.random() < 0.02 else rng.choice([rng.uniform(-20, 20), rng.gauss(0, 1e-6)]),
        "f": lambda: float("nan") if rng.random() < 0.002 else rng.choice([rng.uniform(0, 5000), 0.0]),
        "q": lambda: rng.randrange(-(2**62), 2**62),
        "h": lambda: rng.randrange(-32768, 32768),
        "B": lambda: rng.randrange(256),
        "?": lambda: rng.random() < 0.5,
    }
    non_finite_rows = 0
    for _ in range(3000):
        vals = []
        for f in ONE_LEG.fields:
            if f.name == "mode":
                vals.append(rng.randrange(len(MODE_CODE)))
            elif f.name == "stop_phase":
                vals.append(rng.randrange(4))
            else:
                vals += [pick[f.code]() for _ in range(f.count)]
        raw = ONE_LEG.struct.pack(*vals)
        v = ONE_LEG.struct.unpack(raw)
        d = ONE_LEG.to_dict(ONE_LEG.struct.unpack(raw))
        fast, js = ONE_LEG.cycle_json(v), ONE_LEG.joint_states_json(v)
        assert loads(fast) == loads(dumps(d))  # strict JSON: loads refuses NaN / Infinity
        assert loads(js) == loads(dumps(joint_states(d)))
        got = loads(fast)
        assert got["seq"] == vals[0]
        assert got["stamp"]["sec"] * 1_000_000_000 + got["stamp"]["nsec"] == got["stamp_ns"]
        bad = [x for x in v if isinstance(x, float) and not math.isfinite(x)]
        non_finite_rows += bool(bad)
        if bad:  # each non-finite number went out as null (beside a null stop phase, temperature)
            nulls = len(bad) + (d["stop_phase"] is None) + d["temperature_c"].count(None)
            assert fast.count(b"null") == nulls, (bad, fast)
    assert 300 < non_finite_rows < 2700  # both paths were taken


def test_sequence_gaps_count_the_missing_cycles() -> None:
    g = SequenceGaps()
    for n in (1, 2, 3, 7, 8, 10):
        g.add(n)
    assert g.gaps == 2


# -- shared counters and histograms ---------------------------------------------------------
def test_counters_and_histograms_live_in_the_shared_region_both_sides_see() -> None:
    cfg = load_config(SHIPPED / "exo.toml")
    region = Region.create(shared_layout(cfg))
    try:
        other = Region.attach(region.fd)  # as the interface process maps it
        mine, theirs = Counters(COUNTERS, region.counters()), Counters(COUNTERS, other.counters())
        mine.cycles += 3
        mine.overruns = 7
        assert theirs.cycles == 3 and theirs.overruns == 7
        h = Histogram(*region.histogram_buffers(HISTOGRAMS.index("work_us")))
        seen = Histogram(*other.histogram_buffers(HISTOGRAMS.index("work_us")))
        for v in [100.0] * 98 + [400.0, 5e6]:
            h.add(v)
        s = seen.summary()
        assert s["n"] == 100 and s["p50"] == 100 and s["max"] == 5e6  # clamped bucket, exact peak
        other.close()
    finally:
        region.close()


def test_a_private_histogram_reports_percentiles() -> None:
    h = Histogram(buckets=1000)
    for v in range(1, 101):
        h.add(float(v))
    assert abs(h.percentile(50) - 50) <= 1 and abs(h.percentile(99) - 99) <= 1 and h.n == 100
    c = Counters(("a", "b"), memoryview(array("q", [0, 0])))
    c.a += 2
    assert c.as_dict() == {"a": 2, "b": 0}
    with pytest.raises(AttributeError):
        _ = c.nope


# -- sd_notify ------------------------------------------------------------------------------
def test_notifier_sends_datagrams_and_never_blocks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = str(tmp_path / "n.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    n = Notifier(path)
    assert n.enabled and n.notify("READY=1", "STATUS=idle")
    assert srv.recv(100) == b"READY=1\nSTATUS=idle"
    assert not Notifier("").enabled and not Notifier(str(tmp_path / "none")).enabled
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_interval_s() == pytest.approx(1.0)
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert watchdog_interval_s() is None
    n.close()
    srv.close()


# -- MCAP -----------------------------------------------------------------------------------
def test_an_mcap_file_gains_channels_as_it_goes_and_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    f = McapFile(path, {"/a": ChannelSpec("/a", "A", {"type": "object"})}, chunk_kib=1)
    f.write("/a", 1, json.dumps({"n": 1}).encode())
    f.add_channel(ChannelSpec("/b", "A", {"type": "object"}))
    for i in range(200):
        f.write("/b", 2 + i, json.dumps({"n": i}).encode())
    f.flush()
    cut = path.read_bytes()
    f.close()
    assert is_complete(path) and sorted(f.topics) == ["/a", "/b"]
    got = list(read_messages(path))
    assert got[0] == ("/a", 1, {"n": 1}) and [m["n"] for t, _, m in got if t == "/b"] == list(range(200))
    part = tmp_path / "cut.mcap"  # a killed writer: what reached the disk still reads
    part.write_bytes(cut[: len(cut) - 10])
    assert not is_complete(part) and 0 < len(list(read_messages(part))) <= 201


# -- friction feed-forward in the daemon's pipeline -----------------------------------------
def test_the_pipeline_feeds_the_configured_friction_forward_and_out_of_the_estimate() -> None:
    from dataclasses import replace

    from exoctl.core.friction import Friction
    from exoctl.engine.pipeline import make_pipeline

    cfg = load_config(SHIPPED / "exo.toml")
    fric = Friction(viscous_nms_per_rad=(0.2, 0.1), coulomb_nm=(0.5, 0.3))
    plain, fed = make_pipeline(cfg, 1e-3), make_pipeline(replace(cfg, friction=fric), 1e-3)
    dq = (0.8, -0.4)
    outs = []
    for p in (plain, fed):
        p.start(0.0, (0.0, 0.0), "passive")
        r = None
        for k in range(50):  # the same measurements and the same applied torque for both
            r = p.step(k * 1e-3, (0.0, 0.0), dq, [(k * 1e-3, (0.0, 0.0), dq, (1.0, 1.0))])
        outs.append(r)
    f = fric.torque(dq)
    d_tau = [outs[1].tau_nm[j] - outs[0].tau_nm[j] for j in (0, 1)]
    d_est = [outs[1].tau_ext_nm[j] - outs[0].tau_ext_nm[j] for j in (0, 1)]
    for j in (0, 1):
        # the command carries +f; the observer, told the applied torque minus f, reads f more
        # of "patient" torque that the controller's −τ̂ term takes back: together, exactly f
        assert d_tau[j] + d_est[j] == pytest.approx(f[j], abs=1e-6)
        assert d_est[j] * f[j] > 0  # the friction the motors overcame is no longer read as a push against


def test_a_demo_reads_every_file_a_restarted_interface_continued_its_record_in(tmp_path) -> None:
    from exoctl.record.mcaplog import record_files

    for name in ("exoctld.mcap", "exoctld-r2.mcap", "exoctld-r10.mcap", "exoctld-r1.mcap", "exoctld-rx.mcap"):
        (tmp_path / name).write_bytes(b"")
    names = [f.name for f in record_files(tmp_path / "exoctld.mcap")]
    assert names == ["exoctld.mcap", "exoctld-r1.mcap", "exoctld-r2.mcap", "exoctld-r10.mcap"]


def test_the_mcap_logger_takes_a_batch_up_to_its_room_and_counts_the_rest(tmp_path: Path) -> None:
    from exoctl.record.mcaplog import McapLogger

    spec = ChannelSpec("/t", "T", {"type": "object"})
    logger = McapLogger(tmp_path, "t", {"/t": spec}, queue_len=10, path=tmp_path / "t.mcap")
    taken = logger.log_many([("/t", 1_000 + k, {"k": k}) for k in range(25)])
    assert taken == 10 and logger.dropped == 15  # nothing was queued before: room was exactly 10
    logger.close()
    got = [m["k"] for _, _, m in read_messages(tmp_path / "t.mcap")]
    assert got == list(range(10)) and logger.queued == 0 and logger.written == 10
    assert is_complete(tmp_path / "t.mcap")


def test_the_patient_s_work_is_the_sum_of_torque_times_velocity_over_valid_cycles_only() -> None:
    import numpy as np

    from exoctl.record.score import patient_work_j

    t = np.arange(2000) * 1e-3  # 2 s at 1 kHz
    dq = np.column_stack([np.full(2000, 0.5), np.full(2000, -0.5)])
    tau = np.column_stack([np.full(2000, 2.0), np.full(2000, 2.0)])  # drives the hip, resists the knee
    first_second = t < 1.0 - 1e-9
    work = patient_work_j(tau, dq, t, first_second)
    assert work == pytest.approx([1.0, -1.0], abs=2e-3)  # 2 N·m · 0.5 rad/s · 1 s
    assert patient_work_j(tau, dq, t, np.zeros(2000, dtype=bool)) == [0.0, 0.0]
    paused = np.concatenate([t[:1000], t[1000:] + 3.0])  # a 3 s pause: at most 5 periods of it count
    assert patient_work_j(tau, dq, paused, np.ones(2000, dtype=bool)) == pytest.approx([2.0, -2.0], abs=1e-2)
