"""A DBC description of the MIT-mode frames, for cantools, SavvyCAN, `candump | cantools decode`.

Generated from the motors and motor models of a config, so that the file in config/
and the codec cannot drift apart unnoticed (a test regenerates and compares). The
replies of all motors share ID 0: byte 0 (the motor id) is the DBC multiplexer.
DBC scaling rounds where the firmware truncates: decoded values agree within one LSB.
"""

from __future__ import annotations

from collections.abc import Iterable

from exoctl.wire.protocol import DriverError, MotorConfig, MotorLimits


def _scale(lo: float, hi: float, bits: int) -> str:
    return f"({(hi - lo) / ((1 << bits) - 1):.12g},{lo:.12g}) [{lo:.12g}|{hi:.12g}]"


def generate_dbc(motors: Iterable[MotorConfig], limits: dict[str, MotorLimits]) -> str:
    motors = sorted(motors, key=lambda m: m.id)
    nodes = ["Host"] + [m.joint.capitalize() for m in motors]
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: " + " ".join(nodes), ""]
    comments = []
    for m in motors:
        lim = limits[m.joint]
        node = m.joint.capitalize()
        name = f"{m.joint}_command"
        lines += [
            f"BO_ {m.id} {name}: 8 Host",
            f' SG_ {m.joint}_p_des : 7|16@0+ {_scale(lim.p_min_rad, lim.p_max_rad, 16)} "rad" {node}',
            f' SG_ {m.joint}_v_des : 23|12@0+ {_scale(lim.v_min_radps, lim.v_max_radps, 12)} "rad/s" {node}',
            f' SG_ {m.joint}_kp : 27|12@0+ {_scale(lim.kp_min, lim.kp_max, 12)} "Nm/rad" {node}',
            f' SG_ {m.joint}_kd : 47|12@0+ {_scale(lim.kd_min, lim.kd_max, 12)} "Nm.s/rad" {node}',
            f' SG_ {m.joint}_t_ff : 51|12@0+ {_scale(lim.t_min_nm, lim.t_max_nm, 12)} "Nm" {node}',
            "",
        ]
        comments.append(
            f'CM_ BO_ {m.id} "MIT-mode command to the {m.joint} driver ({m.model}); exoctld sends '
            f"kp = kd = 0, t_ff = torque. FF FF FF FF FF FF FF FC/FD/FE: enter / exit motor mode, "
            f'zero position.";'
        )
    lines += ["BO_ 0 reply: 8 Vector__XXX", ' SG_ motor_id M : 7|8@0+ (1,0) [0|255] "" Host']
    for m in motors:
        lim = limits[m.joint]
        j = m.joint
        lines += [
            f' SG_ {j}_position m{m.id} : 15|16@0+ {_scale(lim.p_min_rad, lim.p_max_rad, 16)} "rad" Host',
            f' SG_ {j}_velocity m{m.id} : 31|12@0+ {_scale(lim.v_min_radps, lim.v_max_radps, 12)} "rad/s" Host',
            f' SG_ {j}_torque m{m.id} : 35|12@0+ {_scale(lim.t_min_nm, lim.t_max_nm, 12)} "Nm" Host',
            f' SG_ {j}_temperature m{m.id} : 55|8@0+ (1,0) [0|255] "degC" Host',
            f' SG_ {j}_error m{m.id} : 63|8@0+ (1,0) [0|255] "" Host',
        ]
    lines.append("")
    comments.append(
        'CM_ BO_ 0 "Reply of every driver to every frame (ID 0 = host); byte 0 is the motor id. '
        '6-byte replies (MIT reference firmware) carry no temperature or error.";'
    )
    lines += comments
    errors = " ".join(f'{int(e)} "{DriverError.describe(int(e))}"' for e in DriverError)
    for m in motors:
        lines.append(f"VAL_ 0 {m.joint}_error {errors} ;")
    return "\n".join(lines) + "\n"
