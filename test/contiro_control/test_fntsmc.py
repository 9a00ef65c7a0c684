"""Unit tests of the FNTSMC baseline (closed-loop comparison is in test_ritsmc.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_control.fntsmc import FntsmcController, FntsmcGains
from contiro_model.dynamics import NominalDynamics
from contiro_model.rig import load_rig

RIG = load_rig()
DYN = NominalDynamics(RIG)


def test_sliding_variable_formula() -> None:
    ctrl = FntsmcController(RIG, FntsmcGains(k1=2.0, k2=0.5, g1=2.0, g2=1.5))
    e = np.array([0.1, -0.2])
    edot = np.array([-0.4, 0.9])
    expected = e + 2.0 * np.sign(e) * np.abs(e) ** 2 + 0.5 * np.sign(edot) * np.abs(edot) ** 1.5
    np.testing.assert_allclose(ctrl.sliding_variable(e, edot), expected)


@pytest.mark.parametrize(
    'kwargs', [{'g2': 1.0}, {'g2': 2.0}, {'g1': 1.5, 'g2': 1.6}, {'k2': 0.0}, {'eta2': -1.0}]
)
def test_invalid_gains(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        FntsmcGains(**kwargs)


@settings(max_examples=50, deadline=None)
@given(e=st.floats(-1.0, 1.0), ex=st.floats(-1.0, 1.0))
def test_nonsingular_at_zero_error_rate(e: float, ex: float) -> None:
    ctrl = FntsmcController(RIG)
    u = np.array([0.3 + e, -0.2 + ex])
    out = ctrl.step(
        0.0, u, np.zeros(2), np.array([0.3, -0.2]), np.zeros(2), np.zeros(2), None, 0.01
    )
    assert np.all(np.isfinite(out.torque_nm))
    assert not np.any(out.debug['disturbance_estimate'])  # no observer


def test_converges_on_exact_model_without_disturbance() -> None:
    ctrl = FntsmcController(RIG)
    u_ref = np.array([0.2, 0.1])
    u = u_ref + np.array([0.05, -0.05])
    du = np.zeros(2)
    ctrl.reset(u, du)
    errs = []
    for k in range(100):
        out = ctrl.step(k * 0.01, u, du, u_ref, np.zeros(2), np.zeros(2), None, 0.01)
        for _ in range(5):
            u, du = DYN.rk4_step(u, du, out.torque_nm, 0.002)
        errs.append(np.linalg.norm(u - u_ref))
    # converges to the sign-switching chattering band (eta2 h^2 ~ 3 mrad at 100 Hz)
    assert errs[0] > 0.05
    assert max(errs[50:]) < 5e-3
