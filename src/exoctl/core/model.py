"""Two-link leg dynamics M(q)q̈ + C(q, q̇)q̇ + G(q) = τ + τ_ext (paper eqs. 1, 29-30).

Angles: q1 = hip (thigh from the downward vertical), q2 = knee flexion; the shank's
absolute angle is q1 − q2. Point masses m1 at d1 on the thigh, m2 at d2 on the shank.

Departures from the paper, both checked by the energy and skew-symmetry tests:
- C: the paper's eq. 30 C is not the Christoffel matrix of its own M (it is off by
  [2h·q̇2², 0] in C·q̇ and a passive leg gains energy); we use C11 = −h·q̇2,
  C12 = h·(q̇2 − q̇1), C21 = h·q̇1, C22 = 0, h = m2·l1·d2·sin q2.
- G: the paper's G is that of an inverted leg; a hanging leg has
  G1 = (m1·d1 + m2·l1)·g·sin q1 + m2·g·d2·sin(q1 − q2), G2 = −m2·g·d2·sin(q1 − q2).

Hot paths take and return plain floats: 2×2 algebra in numpy is dominated by call
overhead and the simulator and the 1 kHz loop evaluate these ~10⁶ times per run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from exoctl.core.spec import spec

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class LinkParams:
    """Link masses (kg) and lengths (m) of the leg, with where they come from."""

    m1_kg: float = spec(gt=0.0, lt=200.0, doc="thigh mass")
    m2_kg: float = spec(gt=0.0, lt=200.0, doc="shank mass")
    l1_m: float = spec(gt=0.0, lt=2.0, doc="thigh length")
    d1_m: float = spec(gt=0.0, lt=2.0, doc="hip to thigh centre of mass")
    d2_m: float = spec(gt=0.0, lt=2.0, doc="knee to shank centre of mass")
    g_mps2: float = spec(GRAVITY_MPS2, gt=0.0, lt=30.0)
    source: str = spec("", doc="where the values come from")
    # Not in the paper's point-mass dynamics; the robot description (URDF) needs them.
    # Defaults: Winter, Biomechanics and Motor Control of Human Movement (4th ed.), Table 4.1,
    # for a 1.75 m subject: leg (knee to ankle) 0.246·H; radius of gyration about the centre
    # of mass 0.323 of the thigh, 0.416 of the leg and foot.
    l2_m: float = spec(0.4305, gt=0.0, lt=2.0, doc="shank length, knee to ankle (Winter: 0.246·H, H = 1.75 m)")
    rg1: float = spec(0.323, gt=0.0, lt=1.0, doc="thigh's radius of gyration about its CoM / l1 (Winter)")
    rg2: float = spec(0.416, gt=0.0, lt=1.0, doc="shank's radius of gyration about its CoM / l2 (Winter)")

    def __post_init__(self) -> None:
        for name in ("m1_kg", "m2_kg", "l1_m", "d1_m", "d2_m", "g_mps2", "l2_m", "rg1", "rg2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")

    def scaled(self, mass_factor: float = 1.0, length_factor: float = 1.0) -> LinkParams:
        """A mismatched copy (for plant-vs-model robustness runs)."""
        return replace(
            self,
            m1_kg=self.m1_kg * mass_factor,
            m2_kg=self.m2_kg * mass_factor,
            l1_m=self.l1_m * length_factor,
            d1_m=self.d1_m * length_factor,
            d2_m=self.d2_m * length_factor,
            l2_m=self.l2_m * length_factor,
            source=f"{self.source} (masses ×{mass_factor}, lengths ×{length_factor})",
        )

    def inertia_kgm2(self) -> tuple[float, float]:
        """Each link's moment of inertia about its centre of mass (for the URDF only: the
        paper's dynamics, and so the controller's, take the links as point masses)."""
        return self.m1_kg * (self.rg1 * self.l1_m) ** 2, self.m2_kg * (self.rg2 * self.l2_m) ** 2


# The two named sets; config/exo.toml carries the same values and may add others.
EXO_PARAMS = LinkParams(
    2.0,
    1.5,
    0.42875,
    0.18565,
    0.26088,
    GRAVITY_MPS2,
    "exoskeleton links only; reproduces the paper's SHESO column of Table 1",
)
WINTER_PARAMS = LinkParams(
    7.0,
    4.27,
    0.42875,
    0.18565,
    0.26088,
    GRAVITY_MPS2,
    "human + exoskeleton, Winter's anthropometric tables (70 kg, 1.75 m)",
)
NAMED_PARAMS: dict[str, LinkParams] = {"exo": EXO_PARAMS, "winter": WINTER_PARAMS}


class LegModel:
    """M, C, G and forward dynamics of the hanging two-link leg."""

    __slots__ = ("params", "_a", "_b", "_c", "_g1", "_g2")

    def __init__(self, params: LinkParams) -> None:
        self.params = params
        p = params
        self._a = p.m1_kg * p.d1_m**2 + p.m2_kg * p.l1_m**2 + p.m2_kg * p.d2_m**2
        self._b = p.m2_kg * p.l1_m * p.d2_m
        self._c = p.m2_kg * p.d2_m**2
        self._g1 = (p.m1_kg * p.d1_m + p.m2_kg * p.l1_m) * p.g_mps2
        self._g2 = p.m2_kg * p.g_mps2 * p.d2_m

    # -- matrices (for tests, plots and the controllers' equivalent control) --------
    def mass_matrix(self, q2_rad: float) -> tuple[float, float, float]:
        """(M11, M12 = M21, M22) in kg·m²; M depends on the knee angle only."""
        cos2 = math.cos(q2_rad)
        return self._a + 2.0 * self._b * cos2, -(self._b * cos2 + self._c), self._c

    def coriolis_matrix(self, q2_rad: float, dq1_radps: float, dq2_radps: float) -> tuple[float, float, float, float]:
        """(C11, C12, C21, C22) in kg·m²/s, the Christoffel form for M (not eq. 30's)."""
        h = self._b * math.sin(q2_rad)
        return -h * dq2_radps, h * (dq2_radps - dq1_radps), h * dq1_radps, 0.0

    def gravity(self, q1_rad: float, q2_rad: float) -> tuple[float, float]:
        """(G1, G2) in N·m for the hanging leg (not eq. 30's inverted one)."""
        shank = self._g2 * math.sin(q1_rad - q2_rad)
        return self._g1 * math.sin(q1_rad) + shank, -shank

    def mass_matrix_dot(self, q2_rad: float, dq2_radps: float) -> tuple[float, float, float]:
        """Time derivative of (M11, M12, M22)."""
        h = self._b * math.sin(q2_rad)
        return -2.0 * h * dq2_radps, h * dq2_radps, 0.0

    # -- energy (tests) -------------------------------------------------------------
    def energy_j(self, q1: float, q2: float, dq1: float, dq2: float) -> float:
        """Kinetic + potential energy in J (potential zero at the hip height)."""
        m11, m12, m22 = self.mass_matrix(q2)
        kinetic = 0.5 * (m11 * dq1 * dq1 + 2.0 * m12 * dq1 * dq2 + m22 * dq2 * dq2)
        potential = -self._g1 * math.cos(q1) - self._g2 * math.cos(q1 - q2)
        return kinetic + potential

    # -- hot path ---------------------------------------------------------------------
    def _mhg(self, q1: float, q2: float) -> tuple[float, float, float, float, float, float]:
        """(M11, M12, M22, h, G1, G2) at one pose: M, G, and h = b·sin q2, of which
        C(q, q̇) = h·[[−q̇2, q̇2 − q̇1], [q̇1, 0]] (the one expansion the hot path shares)."""
        cos2 = math.cos(q2)
        shank = self._g2 * math.sin(q1 - q2)
        return (
            self._a + 2.0 * self._b * cos2,
            -(self._b * cos2 + self._c),
            self._c,
            self._b * math.sin(q2),
            self._g1 * math.sin(q1) + shank,
            -shank,
        )

    def terms(
        self, q1: float, q2: float, dq1: float, dq2: float
    ) -> tuple[float, float, float, float, float, float, float]:
        """(M11, M12, M22, n1, n2, G1, G2): M, n = C(q, q̇)·q̇ and G at one state."""
        m11, m12, m22, h, g1, g2 = self._mhg(q1, q2)
        return m11, m12, m22, -h * dq2 * dq1 + h * (dq2 - dq1) * dq2, h * dq1 * dq1, g1, g2

    def observer_terms(
        self, q1: float, q2: float, dq1: float, dq2: float
    ) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float, float, float, float]:
        """(q1, q2, q̇1, q̇2, M⁻¹11, M⁻¹12, M⁻¹22, C11, C12, C21, G1, G2, M11, M12, M22)."""
        m11, m12, m22, h, g1, g2 = self._mhg(q1, q2)
        inv = 1.0 / (m11 * m22 - m12 * m12)
        return (
            q1,
            q2,
            dq1,
            dq2,
            m22 * inv,
            -m12 * inv,
            m11 * inv,
            -h * dq2,
            h * (dq2 - dq1),
            h * dq1,
            g1,
            g2,
            m11,
            m12,
            m22,
        )

    def reference_torque(
        self, q1: float, q2: float, dq1: float, dq2: float, v1: float, v2: float, a1: float, a2: float
    ) -> tuple[float, float]:
        """M(q)·a + C(q, q̇)·v + G(q) (N·m): the equivalent control of eq. 20 for v = q̇_r, a = q̈_r."""
        m11, m12, m22, h, g1, g2 = self._mhg(q1, q2)
        return (
            m11 * a1 + m12 * a2 - h * dq2 * v1 + h * (dq2 - dq1) * v2 + g1,
            m12 * a1 + m22 * a2 + h * dq1 * v1 + g2,
        )

    def accel(self, q1: float, q2: float, dq1: float, dq2: float, tau1: float, tau2: float) -> tuple[float, float]:
        """Joint accelerations (rad/s²) under total joint torques τ + τ_ext (N·m)."""
        m11, m12, m22, h, g1, g2 = self._mhg(q1, q2)
        r1 = tau1 + h * dq2 * dq1 - h * (dq2 - dq1) * dq2 - g1
        r2 = tau2 - h * dq1 * dq1 - g2
        inv_det = 1.0 / (m11 * m22 - m12 * m12)
        return (m22 * r1 - m12 * r2) * inv_det, (m11 * r2 - m12 * r1) * inv_det

    def rk4_step(
        self, q1: float, q2: float, dq1: float, dq2: float, tau1: float, tau2: float, h_s: float
    ) -> tuple[float, float, float, float]:
        """One classical RK4 step of the leg with joint torques held over the step."""
        f = self.accel
        hh = 0.5 * h_s
        a1, a2 = f(q1, q2, dq1, dq2, tau1, tau2)
        v1 = dq1 + hh * a1
        v2 = dq2 + hh * a2
        b1, b2 = f(q1 + hh * dq1, q2 + hh * dq2, v1, v2, tau1, tau2)
        u1 = dq1 + hh * b1
        u2 = dq2 + hh * b2
        c1, c2 = f(q1 + hh * v1, q2 + hh * v2, u1, u2, tau1, tau2)
        w1 = dq1 + h_s * c1
        w2 = dq2 + h_s * c2
        d1, d2 = f(q1 + h_s * u1, q2 + h_s * u2, w1, w2, tau1, tau2)
        k = h_s / 6.0
        return (
            q1 + k * (dq1 + 2.0 * (v1 + u1) + w1),
            q2 + k * (dq2 + 2.0 * (v2 + u2) + w2),
            dq1 + k * (a1 + 2.0 * (b1 + c1) + d1),
            dq2 + k * (a2 + 2.0 * (b2 + c2) + d2),
        )
