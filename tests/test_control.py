"""Controllers: exact equivalent control, the adaptive law, switching functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exoctl.core.control import Asmc, AsmcParams, ComputedTorquePd, SmcParams, switch
from exoctl.core.model import EXO_PARAMS, LegModel
from exoctl.core.patient import PaperEq33
from exoctl.sim.offline import SimSettings, simulate


def test_switching_functions() -> None:
    assert switch("sign", 0.3, 0.2) == 1.0 and switch("sign", -1e-9, 0.2) == -1.0 and switch("sign", 0.0, 0.2) == 0.0
    assert switch("sat", 0.1, 0.2) == pytest.approx(0.5) and switch("sat", -5.0, 0.2) == -1.0
    assert switch("tanh", 0.2, 0.2) == pytest.approx(math.tanh(1.0))


def test_on_the_reference_with_a_perfect_estimate_asmc_applies_inverse_dynamics() -> None:
    model = LegModel(EXO_PARAMS)
    ctl = Asmc(model, AsmcParams(k0_nm=(3.0, 3.0)))
    ref = (0.2, 0.5, 0.1, -0.3, 1.0, -2.0)
    tau_ext = (1.5, -0.5)
    tau = ctl.torque(ref, (0.2, 0.5), (0.1, -0.3), tau_ext, 1e-3)
    expected = model.reference_torque(0.2, 0.5, 0.1, -0.3, 0.1, -0.3, 1.0, -2.0)
    assert tau == pytest.approx((expected[0] - 1.5, expected[1] + 0.5), abs=1e-12)
    # and the leg then accelerates exactly as the reference asks
    acc = model.accel(0.2, 0.5, 0.1, -0.3, tau[0] + tau_ext[0], tau[1] + tau_ext[1])
    assert acc == pytest.approx((1.0, -2.0), abs=1e-9)


def test_adaptive_gain_follows_the_sigma_modified_law_exactly() -> None:
    model = LegModel(EXO_PARAMS)
    p = AsmcParams(mu=(20.0, 10.0), sigma=(0.5, 0.5), k0_nm=(0.0, 4.0), kmax_nm=(50.0, 50.0))
    ctl = Asmc(model, p)
    ref = (0.1, 0.3, 0.0, 0.0, 0.0, 0.0)
    q, dq = (0.1, 0.3), (-0.05, 0.0)  # s2 = (0.05, 0) held
    for _ in range(2000):  # 2 s
        ctl.torque(ref, q, dq, (0.0, 0.0), 1e-3)
    s = 0.05
    k_inf = 20.0 * s / 0.5
    assert ctl.k_hat_nm[0] == pytest.approx(k_inf * (1 - math.exp(-0.5 * 2.0)), rel=1e-9)
    assert ctl.k_hat_nm[1] == pytest.approx(4.0 * math.exp(-0.5 * 2.0), rel=1e-9)  # decays with s2 = 0


def test_adaptive_gain_is_clamped() -> None:
    ctl = Asmc(LegModel(EXO_PARAMS), AsmcParams(mu=(1e3, 1e3), kmax_nm=(7.0, 7.0)))
    for _ in range(5000):
        ctl.torque((1.0, 1.0, 0.0, 0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 1e-3)
    assert ctl.k_hat_nm == [7.0, 7.0]


def test_computed_torque_pd_is_critically_damped() -> None:
    model = LegModel(EXO_PARAMS)
    pd = ComputedTorquePd(model, 400.0, 40.0)
    q, dq = (0.3, 0.1), (0.0, 0.0)
    tau = pd.torque((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), q, dq, (0.0, 0.0), 1e-3)
    acc = model.accel(*q, *dq, *tau)
    assert acc == pytest.approx((-400 * 0.3, -400 * 0.1), rel=1e-9)


def short_tracking(switching: str, controller: str = "asmc", seconds: float = 9.0):
    s = SimSettings(
        EXO_PARAMS, duration_s=seconds, asmc=AsmcParams(switching=switching), smc=SmcParams(switching=switching)
    )
    return simulate(s, PaperEq33(start_s=5.0), controller, ("sheso",), admittance_on=True)


@pytest.mark.slow
def test_sign_switching_makes_the_gain_drift_to_its_cap_and_a_boundary_layer_does_not() -> None:
    """The design note's trap: sgn(s2) at 1 kHz lets k̂ drift upward (here to kmax)."""
    sat = short_tracking("sat")
    sign = short_tracking("sign")
    n = len(sat.k_hat_nm)
    assert sat.k_hat_nm[-1].max() < 5.0
    assert sign.k_hat_nm[-1].max() > 5 * sat.k_hat_nm[-1].max()
    # Over the last 3 s the sign gain keeps climbing (×5 on the knee), the layer's settles.
    growth_sign = sign.k_hat_nm[-1] / np.maximum(sign.k_hat_nm[2 * n // 3], 1e-9)
    growth_sat = sat.k_hat_nm[-1] / np.maximum(sat.k_hat_nm[2 * n // 3], 1e-9)
    assert growth_sign.max() > 5.0 and growth_sat[1] < 1.5
    err_sat = np.sqrt(np.mean((sat.q_r - sat.q) ** 2, axis=0))
    err_sign = np.sqrt(np.mean((sign.q_r - sign.q) ** 2, axis=0))
    assert np.all(err_sat < err_sign)


@pytest.mark.parametrize(
    "bad", [dict(lam=(0.0, 1.0)), dict(phi=(-0.1, 0.2)), dict(switching="bang"), dict(sigma=(float("nan"), 0.05))]
)
def test_bad_asmc_parameters_are_refused(bad) -> None:
    with pytest.raises(ValueError):
        AsmcParams(**bad)
