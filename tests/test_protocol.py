"""MIT-mode codec: golden bytes, round trips within one LSB, the DBC held to the codec."""

from __future__ import annotations

import math

import cantools
import pytest
from conftest import ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from exoctl.config.settings import load_config, load_motor_models
from exoctl.wire.dbc import generate_dbc
from exoctl.wire.protocol import (
    AK80_9,
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    ZERO_POSITION,
    Command,
    ProtocolError,
    decode_command,
    decode_command_f32,
    decode_reply,
    encode_command,
    encode_reply,
    encode_torque,
    float_to_uint,
    float_to_uint_f32,
    lsb,
    special_kind,
    uint_to_float,
)

MODELS = load_motor_models(ROOT / "config" / "motor_models.toml")


def test_golden_command_bytes() -> None:
    assert encode_command(Command(), AK80_9).hex(" ") == "7f ff 7f f0 00 00 07 ff"
    assert encode_command(Command(12.5, -50.0, 500.0, 0.0, -18.0), AK80_9).hex(" ") == "ff ff 00 0f ff 00 00 00"
    assert encode_command(Command(-12.5, 50.0, 0.0, 5.0, 18.0), AK80_9).hex(" ") == "00 00 ff f0 00 ff ff ff"
    # pure torque: kp = kd = 0; 5 N·m → int(23·4095/36) = 2616 = 0xA38
    assert encode_torque(5.0, AK80_9).hex(" ") == "7f ff 7f f0 00 00 0a 38"


def test_golden_reply_bytes_and_decode() -> None:
    frame = encode_reply(1, 0.0, 0.0, 0.0, AK80_9, temperature_c=30, error=0)
    assert frame.hex(" ") == "01 7f ff 7f f7 ff 1e 00"
    r = decode_reply(frame, AK80_9)
    assert r.motor_id == 1 and r.temperature_c == 30 and r.error == 0
    # 0 is not representable: truncation lands half an LSB below
    assert r.position_rad == pytest.approx(-lsb(-12.5, 12.5, 16) / 2, abs=1e-12)
    assert r.torque_nm == pytest.approx(-lsb(-18, 18, 12) / 2, abs=1e-12)
    six = encode_reply(2, 1.0, -2.0, 3.0, AK80_9)
    assert len(six) == 6
    r6 = decode_reply(six, AK80_9)
    assert r6.temperature_c is None and r6.error is None and r6.motor_id == 2


def test_special_frames() -> None:
    assert ENTER_MOTOR_MODE.hex() == "fffffffffffffffc"
    assert special_kind(ENTER_MOTOR_MODE) == "enter"
    assert special_kind(EXIT_MOTOR_MODE) == "exit"
    assert special_kind(ZERO_POSITION) == "zero"
    assert special_kind(encode_torque(1.0, AK80_9)) is None


def test_values_are_clamped_before_encoding() -> None:
    assert float_to_uint(99.0, -18.0, 18.0, 12) == 4095
    assert float_to_uint(-99.0, -18.0, 18.0, 12) == 0
    with pytest.raises(ProtocolError, match="non-finite"):
        encode_torque(float("nan"), AK80_9)


@pytest.mark.parametrize("length", [0, 5, 7, 9])
def test_bad_lengths_are_refused(length: int) -> None:
    with pytest.raises(ProtocolError, match="bytes"):
        decode_reply(bytes(length), AK80_9)
    if length != 8:
        with pytest.raises(ProtocolError, match="8 bytes"):
            decode_command(bytes(length), AK80_9)


@pytest.mark.slow
@pytest.mark.parametrize("model", sorted(MODELS))
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_command_round_trip_within_one_lsb(model: str, data) -> None:
    lim = MODELS[model]
    cmd = Command(
        data.draw(st.floats(lim.p_min_rad, lim.p_max_rad)),
        data.draw(st.floats(lim.v_min_radps, lim.v_max_radps)),
        data.draw(st.floats(lim.kp_min, lim.kp_max)),
        data.draw(st.floats(lim.kd_min, lim.kd_max)),
        data.draw(st.floats(lim.t_min_nm, lim.t_max_nm)),
    )
    frame = encode_command(cmd, lim)
    for decoded, f32 in ((decode_command(frame, lim), False), (decode_command_f32(frame, lim), True)):
        for field, (lo, hi, bits) in {
            "p_des_rad": (lim.p_min_rad, lim.p_max_rad, 16),
            "v_des_radps": (lim.v_min_radps, lim.v_max_radps, 12),
            "kp": (lim.kp_min, lim.kp_max, 12),
            "kd": (lim.kd_min, lim.kd_max, 12),
            "t_ff_nm": (lim.t_min_nm, lim.t_max_nm, 12),
        }.items():
            sent, got = getattr(cmd, field), getattr(decoded, field)
            step = lsb(lo, hi, bits)
            # the firmware's float32 decode adds its own rounding (a few ulps of the range)
            eps = 1e-6 + (2e-6 * max(abs(lo), abs(hi)) if f32 else 0.0)
            assert got <= sent + 1e-5 * step + eps  # truncation never rounds up
            assert sent - got <= step * (1 + 1e-5) + eps


@settings(max_examples=300, deadline=None)
@given(
    p=st.floats(-12.5, 12.5),
    v=st.floats(-50, 50),
    t=st.floats(-18, 18),
    temp=st.integers(0, 255),
    err=st.integers(0, 6),
)
def test_reply_round_trip_within_one_lsb(p: float, v: float, t: float, temp: int, err: int) -> None:
    for f32 in (True, False):
        r = decode_reply(encode_reply(1, p, v, t, AK80_9, temp, err, f32=f32), AK80_9)
        assert abs(r.position_rad - p) <= lsb(-12.5, 12.5, 16) * 1.001
        assert abs(r.velocity_radps - v) <= lsb(-50, 50, 12) * 1.001
        assert abs(r.torque_nm - t) <= lsb(-18, 18, 12) * 1.001
        assert (r.temperature_c, r.error) == (temp, err)


@settings(max_examples=500, deadline=None)
@given(x=st.floats(-18.0, 18.0))
def test_single_precision_encoder_matches_the_double_one_but_at_code_boundaries(x: float) -> None:
    a = float_to_uint(x, -18.0, 18.0, 12)
    b = float_to_uint_f32(x, -18.0, 18.0, 12)
    assert abs(a - b) <= 1
    assert uint_to_float(a, -18.0, 18.0, 12) == pytest.approx(
        decode_command_f32(encode_torque(x, AK80_9), AK80_9).t_ff_nm, abs=1e-5
    )


def test_committed_dbc_is_the_generated_one() -> None:
    cfg = load_config(ROOT / "config" / "exo.toml")
    assert (ROOT / "config" / "exo.dbc").read_text() == generate_dbc(cfg.motors, cfg.motor_limits), (
        "config/exo.dbc is stale: regenerate it with `exoctl dbc --out config/exo.dbc`"
    )


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(p=st.floats(-12.5, 12.5), v=st.floats(-50, 50), kp=st.floats(0, 500), kd=st.floats(0, 5), t=st.floats(-18, 18))
def test_dbc_decodes_commands_as_the_codec_does(p, v, kp, kd, t) -> None:
    db = cantools.database.load_file(str(ROOT / "config" / "exo.dbc"))
    frame = encode_command(Command(p, v, kp, kd, t), AK80_9)
    ours = decode_command(frame, AK80_9)
    for mid, joint in ((1, "hip"), (2, "knee")):
        theirs = db.decode_message(mid, frame)
        assert theirs[f"{joint}_p_des"] == pytest.approx(ours.p_des_rad, abs=lsb(-12.5, 12.5, 16))
        assert theirs[f"{joint}_v_des"] == pytest.approx(ours.v_des_radps, abs=lsb(-50, 50, 12))
        assert theirs[f"{joint}_kp"] == pytest.approx(ours.kp, abs=lsb(0, 500, 12))
        assert theirs[f"{joint}_kd"] == pytest.approx(ours.kd, abs=lsb(0, 5, 12))
        assert theirs[f"{joint}_t_ff"] == pytest.approx(ours.t_ff_nm, abs=lsb(-18, 18, 12))
    # and the DBC's encoding decodes (with our codec) to within one LSB of what was asked
    enc = db.encode_message(
        "knee_command", {"knee_p_des": p, "knee_v_des": v, "knee_kp": kp, "knee_kd": kd, "knee_t_ff": t}
    )
    back = decode_command(enc, AK80_9)
    assert back.t_ff_nm == pytest.approx(t, abs=lsb(-18, 18, 12) * 1.001)
    assert back.p_des_rad == pytest.approx(p, abs=lsb(-12.5, 12.5, 16) * 1.001)


@settings(max_examples=200, deadline=None)
@given(
    mid=st.sampled_from([1, 2]),
    p=st.floats(-12.5, 12.5),
    v=st.floats(-50, 50),
    t=st.floats(-18, 18),
    temp=st.integers(0, 255),
    err=st.integers(0, 6),
)
@pytest.mark.slow
def test_dbc_decodes_replies_by_motor_id(mid, p, v, t, temp, err) -> None:
    db = cantools.database.load_file(str(ROOT / "config" / "exo.dbc"))
    frame = encode_reply(mid, p, v, t, AK80_9, temp, err)
    ours = decode_reply(frame, AK80_9)
    theirs = db.decode_message(0, frame, decode_choices=False)
    joint = "hip" if mid == 1 else "knee"
    assert theirs["motor_id"] == mid
    assert theirs[f"{joint}_position"] == pytest.approx(ours.position_rad, abs=1e-9)
    assert theirs[f"{joint}_velocity"] == pytest.approx(ours.velocity_radps, abs=1e-9)
    assert theirs[f"{joint}_torque"] == pytest.approx(ours.torque_nm, abs=1e-9)
    assert (theirs[f"{joint}_temperature"], theirs[f"{joint}_error"]) == (temp, err)


def test_every_motor_model_has_sane_ranges() -> None:
    for name in ("AK80-9", "AK70-10", "AK10-9", "AK60-6", "AK80-64"):
        lim = MODELS[name]
        assert lim.t_min_nm == -lim.t_max_nm and lim.p_min_rad < 0 < lim.p_max_rad
    assert MODELS["AK10-9"].t_max_nm == 65.0 and MODELS["AK80-64"].v_max_radps == 8.0
    assert math.isclose(MODELS["AK70-10"].t_max_nm, 25.0)
