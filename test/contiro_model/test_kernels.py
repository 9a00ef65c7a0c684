"""The compiled model kernels against the readable numpy model (the oracle)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import kernels
from contiro_model.dynamics import NominalDynamics
from contiro_model.kinematics import shape_functions, tip_position
from contiro_model.rig import load_rig

RIG = load_rig()
MODEL = NominalDynamics(RIG)
FRACTIONS, MASSES, PARAMS = MODEL.kernel_model()
SETTINGS = settings(derandomize=True, deadline=None, max_examples=200, database=None)
# The kernels sum the same terms in another order (Horner, one mass point at a time).
RTOL = 1e-11
ATOL = 1e-12

_thetas = st.one_of(
    st.just(0.0),
    st.floats(0.0, 1e-7, allow_nan=False),
    st.floats(0.0, math.pi / 2, allow_nan=False),
    st.floats(1.9, 2.1, allow_nan=False),  # both sides of the series / closed-form switch
)
_angles = st.floats(-math.pi, math.pi, allow_nan=False)
_rates = st.floats(-5.0, 5.0, allow_nan=False)


@st.composite
def states(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    theta = draw(_thetas)
    alpha = draw(_angles)
    u = np.array([theta * math.cos(alpha), theta * math.sin(alpha)])
    return u, np.array([draw(_rates), draw(_rates)])


@SETTINGS
@given(st.one_of(st.just(0.0), st.floats(0.0, 40.0, allow_nan=False), st.just(4.0)))
def test_shape_functions_match_numpy(x: float) -> None:
    (c0, c1, c2), (s0, s1, s2) = shape_functions(np.array([x]), 2)
    expected = np.array([c0[0], c1[0], c2[0], s0[0], s1[0], s2[0]])
    got = np.array(kernels.shape_functions_at(x))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)


@SETTINGS
@given(states())
def test_tip_position_matches_numpy(state: tuple[np.ndarray, np.ndarray]) -> None:
    u, _ = state
    got = np.array(kernels.tip_position(u[0], u[1], RIG.arm_length_m))
    np.testing.assert_allclose(got, tip_position(u, RIG.arm_length_m), rtol=RTOL, atol=ATOL)


@SETTINGS
@given(states())
def test_nominal_terms_match_numpy(state: tuple[np.ndarray, np.ndarray]) -> None:
    u, du = state
    a, b, fdu0, fdu1, e0, e1, p0, p1 = kernels.nominal_terms(
        u[0], u[1], du[0], du[1], FRACTIONS, MASSES, PARAMS
    )
    q_kernel = a * np.eye(2) + b * np.outer(u, u)
    np.testing.assert_allclose(q_kernel, MODEL.mass_matrix(u), rtol=RTOL, atol=ATOL)
    f_du = MODEL.coriolis_matrix(u, du) @ du
    np.testing.assert_allclose([fdu0, fdu1], f_du, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose([e0, e1], MODEL.gravity_vector(u), rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose([p0, p1], MODEL.elastic_force(u, du), rtol=RTOL, atol=ATOL)


@SETTINGS
@given(states(), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
def test_forward_and_inverse_dynamics_match_numpy(
    state: tuple[np.ndarray, np.ndarray], tau0: float, tau1: float
) -> None:
    u, du = state
    tau = np.array([tau0, tau1])
    expected = MODEL.forward_dynamics(u, du, tau)
    got = np.array(
        kernels.forward_dynamics(u[0], u[1], du[0], du[1], tau0, tau1, FRACTIONS, MASSES, PARAMS)
    )
    scale = 1.0 + float(np.max(np.abs(expected)))
    np.testing.assert_allclose(got, expected, rtol=RTOL, atol=1e-11 * scale)
    back = kernels.inverse_dynamics(
        u[0], u[1], du[0], du[1], got[0], got[1], FRACTIONS, MASSES, PARAMS
    )
    np.testing.assert_allclose(back, tau, rtol=1e-9, atol=1e-10)


@SETTINGS
@given(states(), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.sampled_from([1e-4, 1e-3, 1e-2]))
def test_rk4_step_matches_numpy(
    state: tuple[np.ndarray, np.ndarray], tau0: float, tau1: float, dt_s: float
) -> None:
    u, du = state
    u_next, du_next = MODEL.rk4_step(u, du, [tau0, tau1], dt_s)
    got = kernels.rk4_step(u[0], u[1], du[0], du[1], tau0, tau1, dt_s, FRACTIONS, MASSES, PARAMS)
    np.testing.assert_allclose(got[:2], u_next, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(got[2:], du_next, rtol=1e-10, atol=1e-10)


def test_kernel_model_is_a_copy() -> None:
    _fractions, masses, params = MODEL.kernel_model()
    masses[0] = 99.0
    assert MODEL.point_masses_kg[0] != 99.0
    assert params[kernels.PARAM_LENGTH] == RIG.arm_length_m
    np.testing.assert_array_equal(params[kernels.PARAM_GRAVITY_X :], RIG.gravity_m_s2)
