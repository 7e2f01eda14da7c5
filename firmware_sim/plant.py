"""The emulator's leg: its own RK4 integration, joint friction, end stops, the patient's torque.

End stops: beyond each joint's mechanical range a stiff spring-damper pushes back
(never pulls), so a leg the drivers let go stops where a real one would, instead of
spinning to the encoder's limits. Like friction, it is decided at the start of each
step and held over it (the step, 0.1 ms, is short against the stop's ~25 ms period).

Friction per joint: viscous b·q̇ plus Coulomb F_c·sgn(q̇), with stiction (Karnopp):
a joint slower than `stick_velocity` stays stuck while the torque needed to hold it
is within its breakaway torque, and breaks away otherwise. Friction is decided once
per step and held over it (RK4 across a discontinuity would be meaningless).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from exoctl.core.model import LegModel, LinkParams
from exoctl.core.patient import PatientTorque, no_torque
from exoctl.core.vocabulary import Pair

MotorTorque = Callable[[float, float, float, float], Pair]  # (q1, q2, dq1, dq2) → joint torques


@dataclass(frozen=True)
class EndStops:
    """Mechanical range per joint (rad) and the stop's stiffness and damping."""

    low_rad: Pair = (-math.inf, -math.inf)
    high_rad: Pair = (math.inf, math.inf)
    stiffness_nm_per_rad: float = 2000.0
    damping_nms_per_rad: float = 20.0

    def torque(self, q: Pair, dq: Pair) -> tuple[Pair, tuple[bool, bool]]:
        """The stops' torque on each joint, and which joints are against a stop."""
        out = [0.0, 0.0]
        hit = [False, False]
        k, b = self.stiffness_nm_per_rad, self.damping_nms_per_rad
        for j in (0, 1):
            if q[j] > self.high_rad[j]:
                out[j] = min(0.0, -k * (q[j] - self.high_rad[j]) - b * dq[j])
                hit[j] = True
            elif q[j] < self.low_rad[j]:
                out[j] = max(0.0, -k * (q[j] - self.low_rad[j]) - b * dq[j])
                hit[j] = True
        return (out[0], out[1]), (hit[0], hit[1])


@dataclass(frozen=True)
class Friction:
    """The plant's joint friction: viscous, Coulomb and stiction (what the daemon does not know)."""

    viscous_nms_per_rad: Pair = (0.0, 0.0)
    coulomb_nm: Pair = (0.0, 0.0)
    stiction_nm: Pair = (0.0, 0.0)
    stick_velocity_radps: float = 1e-3

    @property
    def any(self) -> bool:
        return any(self.viscous_nms_per_rad) or any(self.coulomb_nm) or any(self.stiction_nm)


class Plant:
    """State (q, q̇) of the emulated leg, advanced in RK4 steps of at most `dt_s`."""

    def __init__(
        self,
        link: LinkParams,
        friction: Friction = Friction(),
        dt_s: float = 1e-4,
        q0: Pair = (0.0, 0.0),
        dq0: Pair = (0.0, 0.0),
        stops: EndStops = EndStops(),
    ) -> None:
        if not 0.0 < dt_s <= 1e-3 + 1e-12:
            raise ValueError("plant step must be in (0, 1 ms]")
        self.model = LegModel(link)
        self.friction = friction
        self.dt_s = dt_s
        self.t_s = 0.0
        self.x = (q0[0], q0[1], dq0[0], dq0[1])
        self.tau_ext_nm: Pair = (0.0, 0.0)
        self.tau_motor_nm: Pair = (0.0, 0.0)
        self.tau_stop_nm: Pair = (0.0, 0.0)
        self.stuck = [False, False]
        self.stops = stops
        self.at_stop = (False, False)
        self.stop_hits = 0

    def _friction(self, x: tuple[float, float, float, float], tau: Pair) -> tuple[Pair, list[bool]]:
        """Friction torques held over the next step, and which joints stick.

        Joints slower than `stick_velocity` may stick or slip either way: every mode
        combination is tried, most sticking first, and the first consistent one wins
        (stuck: the holding torque within breakaway; slipping: moving the way assumed).
        """
        fr = self.friction
        q1, q2, dq1, dq2 = x
        dq = (dq1, dq2)
        m11, m12, m22, n1, n2, g1, g2 = self.model.terms(q1, q2, dq1, dq2)
        m = ((m11, m12), (m12, m22))
        base = (tau[0] - n1 - g1 - fr.viscous_nms_per_rad[0] * dq1, tau[1] - n2 - g2 - fr.viscous_nms_per_rad[1] * dq2)
        fc = fr.coulomb_nm
        fs = (max(fr.stiction_nm[0], fc[0]), max(fr.stiction_nm[1], fc[1]))
        modes: list[tuple[str, ...]] = []
        for j in (0, 1):
            if abs(dq[j]) >= fr.stick_velocity_radps:
                modes.append(("fast",))
            elif fs[j] > 0.0:
                modes.append(("stick", "slip+", "slip-"))
            else:
                modes.append(("slip+", "slip-"))  # frictionless at rest: either way, none applies
        for m0 in modes[0]:
            for m1 in modes[1]:
                mode = (m0, m1)
                f = [0.0, 0.0]
                for j in (0, 1):
                    if mode[j] == "fast":
                        f[j] = -fc[j] * math.copysign(1.0, dq[j])
                    elif mode[j] == "slip+":
                        f[j] = -fc[j]
                    elif mode[j] == "slip-":
                        f[j] = fc[j]
                stuck = [mode[0] == "stick", mode[1] == "stick"]
                if stuck[0] and stuck[1]:
                    f = [-base[0], -base[1]]
                    acc = (0.0, 0.0)
                elif stuck[0] or stuck[1]:
                    j = 0 if stuck[0] else 1
                    i = 1 - j
                    a_i = (base[i] + f[i]) / m[i][i]
                    f[j] = m[j][i] * a_i - base[j]
                    acc = (0.0, a_i) if j == 0 else (a_i, 0.0)
                else:
                    r1, r2 = base[0] + f[0], base[1] + f[1]
                    det = m11 * m22 - m12 * m12
                    acc = ((m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)
                ok = True
                for j in (0, 1):
                    if mode[j] == "stick":
                        ok = ok and abs(f[j]) <= fs[j]
                    elif mode[j] == "slip+":
                        ok = ok and acc[j] > 0.0
                    elif mode[j] == "slip-":
                        ok = ok and acc[j] < 0.0
                if ok:
                    return (f[0], f[1]), stuck
        # No consistent mode (a degenerate balance): slip against the torque.
        return (
            (-fc[0] * math.copysign(1.0, dq1 or base[0]), -fc[1] * math.copysign(1.0, dq2 or base[1])),
            [False, False],
        )

    def advance(
        self,
        t_target_s: float,
        motor: MotorTorque,
        patient: PatientTorque = no_torque,
        patient_t0_s: float | None = None,
        on_step: Callable[[Plant], None] | None = None,
    ) -> None:
        """Integrate to t_target_s; motor torques are re-evaluated at every step.

        patient_t0_s: the session's time origin (the patient acts only after it).
        """
        model = self.model
        while self.t_s < t_target_s - 1e-12:
            h = min(self.dt_s, t_target_s - self.t_s)
            x = self.x
            tm = motor(*x)
            if patient_t0_s is None:
                te = (0.0, 0.0)
            else:
                te = patient(self.t_s + 0.5 * h - patient_t0_s, (x[0], x[1]), (x[2], x[3]))
            ts, hit = self.stops.torque((x[0], x[1]), (x[2], x[3]))
            if hit != self.at_stop:
                self.stop_hits += hit[0] > self.at_stop[0] or hit[1] > self.at_stop[1]
                self.at_stop = hit
            self.tau_stop_nm = ts
            tau = (tm[0] + te[0] + ts[0], tm[1] + te[1] + ts[1])
            fr = self.friction
            if fr.any:
                f, stuck = self._friction(x, tau)
                b = fr.viscous_nms_per_rad
                x = self._step_with_friction(x, tau, f, stuck, b, h)
                self.stuck = stuck
            else:
                x = model.rk4_step(x[0], x[1], x[2], x[3], tau[0], tau[1], h)
            self.x = x
            self.t_s += h
            self.tau_ext_nm = te
            self.tau_motor_nm = tm
            if on_step is not None:
                on_step(self)
        if not all(map(math.isfinite, self.x)):
            raise FloatingPointError("the emulated leg diverged")

    def _step_with_friction(self, x, tau: Pair, f: Pair, stuck: list[bool], b: Pair, h: float):
        model = self.model

        def accel(q1: float, q2: float, dq1: float, dq2: float) -> Pair:
            t1 = tau[0] + f[0] - b[0] * dq1
            t2 = tau[1] + f[1] - b[1] * dq2
            if stuck[0] and stuck[1]:
                return 0.0, 0.0
            if stuck[0] or stuck[1]:
                m11, m12, m22, n1, n2, g1, g2 = model.terms(q1, q2, dq1, dq2)
                if stuck[0]:
                    return 0.0, (t2 - n2 - g2) / m22
                return (t1 - n1 - g1) / m11, 0.0
            return model.accel(q1, q2, dq1, dq2, t1, t2)

        q1, q2, dq1, dq2 = x
        if stuck[0]:
            dq1 = 0.0
        if stuck[1]:
            dq2 = 0.0
        hh = 0.5 * h
        a1, a2 = accel(q1, q2, dq1, dq2)
        v1, v2 = dq1 + hh * a1, dq2 + hh * a2
        b1, b2 = accel(q1 + hh * dq1, q2 + hh * dq2, v1, v2)
        u1, u2 = dq1 + hh * b1, dq2 + hh * b2
        c1, c2 = accel(q1 + hh * v1, q2 + hh * v2, u1, u2)
        w1, w2 = dq1 + h * c1, dq2 + h * c2
        d1, d2 = accel(q1 + h * u1, q2 + h * u2, w1, w2)
        k = h / 6.0
        return (
            q1 + k * (dq1 + 2 * (v1 + u1) + w1),
            q2 + k * (dq2 + 2 * (v2 + u2) + w2),
            dq1 + k * (a1 + 2 * (b1 + c1) + d1),
            dq2 + k * (a2 + 2 * (b2 + c2) + d2),
        )
