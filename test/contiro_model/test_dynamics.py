"""Nominal Lagrangian dynamics (paper eq. (4)-(8)) with lumped disk and payload masses."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model.dynamics import NominalDynamics
from contiro_model.kinematics import backbone_points, tip_position
from contiro_model.rig import load_rig

RIG = load_rig()
MODEL = NominalDynamics(RIG)
SETTINGS = settings(derandomize=True, deadline=None, max_examples=100, database=None)

_angles = st.floats(-math.pi, math.pi, allow_nan=False)
_thetas = st.one_of(
    st.just(0.0),
    st.floats(0.0, 1e-6, allow_nan=False),
    st.floats(0.0, math.pi / 2, allow_nan=False),
)
_rates = st.floats(-4.0, 4.0, allow_nan=False)


@st.composite
def states(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    theta = draw(_thetas)
    alpha = draw(_angles)
    u = np.array([theta * math.cos(alpha), theta * math.sin(alpha)])
    du = np.array([draw(_rates), draw(_rates)])
    return u, du


def test_lumped_masses() -> None:
    n = RIG.disk_count
    assert MODEL.point_fractions.shape == (n,)
    np.testing.assert_allclose(MODEL.point_fractions, np.arange(1, n + 1) / n)
    expected = RIG.total_disk_mass_kg + RIG.payload_kg
    assert MODEL.total_mass_kg == pytest.approx(expected, rel=1e-14)
    heavy = MODEL.with_payload(2.0)
    assert heavy.point_masses_kg[-1] - MODEL.point_masses_kg[-1] == pytest.approx(
        2.0 - RIG.payload_kg
    )
    np.testing.assert_array_equal(heavy.point_masses_kg[:-1], MODEL.point_masses_kg[:-1])
    assert heavy.rig.payload_kg == 2.0
    with pytest.raises(ValueError, match='payload'):
        MODEL.with_payload(RIG.payload_max_kg + 1.0)


def test_straight_pose_values() -> None:
    # At u = 0 every point moves like L f^2 / 2 * du sideways: Q = sum m (L f^2 / 2)^2 I.
    f = MODEL.point_fractions
    expected = np.sum(MODEL.point_masses_kg * (RIG.arm_length_m * f * f / 2) ** 2)
    np.testing.assert_allclose(MODEL.mass_matrix(np.zeros(2)), expected * np.eye(2), rtol=1e-14)
    np.testing.assert_allclose(MODEL.gravity_vector(np.zeros(2)), 0.0, atol=1e-16)
    np.testing.assert_allclose(MODEL.forward_dynamics(np.zeros(2), np.zeros(2), np.zeros(2)), 0.0)


@SETTINGS
@given(state=states())
def test_terms_match_per_point_reference(state: tuple[np.ndarray, np.ndarray]) -> None:
    u, du = state
    q_ref, f_ref, e_ref, psi_ref = MODEL.reference_terms(u, du)
    q = MODEL.mass_matrix(u)
    np.testing.assert_allclose(q, q_ref, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(MODEL.coriolis_matrix(u, du), f_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(MODEL.gravity_vector(u), e_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(MODEL.elastic_force(u, du), psi_ref, rtol=1e-15, atol=0)
    tau = np.array([0.3, -0.1])
    np.testing.assert_allclose(
        MODEL.forward_dynamics(u, du, tau),
        MODEL.reference_forward_dynamics(u, du, tau),
        rtol=1e-10,
        atol=1e-10,
    )


@SETTINGS
@given(state=states())
def test_mass_matrix_symmetric_positive_definite(state: tuple[np.ndarray, np.ndarray]) -> None:
    u, _ = state
    q = MODEL.mass_matrix(u)
    np.testing.assert_allclose(q, q.T, rtol=0, atol=1e-18)
    eigenvalues = np.linalg.eigvalsh(q)
    assert eigenvalues.min() > 0.0
    # Kinetic energy equals sum m |v|^2 / 2 with v = J du (by definition of Q).


@SETTINGS
@given(state=states())
def test_qdot_minus_2f_is_skew(state: tuple[np.ndarray, np.ndarray]) -> None:
    u, du = state
    step = 1e-6
    q_dot = (MODEL.mass_matrix(u + step * du) - MODEL.mass_matrix(u - step * du)) / (2 * step)
    n = q_dot - 2.0 * MODEL.coriolis_matrix(u, du)
    np.testing.assert_allclose(n + n.T, 0.0, rtol=0, atol=1e-9)
    # And F du is the Coriolis vector used by forward dynamics (no double counting).
    f_du = MODEL.coriolis_matrix(u, du) @ du
    rhs = -f_du - MODEL.gravity_vector(u) - MODEL.elastic_force(u, du)
    np.testing.assert_allclose(
        MODEL.forward_dynamics(u, du, np.zeros(2)),
        np.linalg.solve(MODEL.mass_matrix(u), rhs),
        rtol=1e-9,
        atol=1e-9,
    )


@SETTINGS
@given(state=states())
def test_gravity_is_gradient_of_potential(state: tuple[np.ndarray, np.ndarray]) -> None:
    u, _ = state
    zero = np.zeros(2)
    stiffness = RIG.bending_stiffness_nm_per_rad

    def potential(x: np.ndarray) -> float:
        return float(MODEL.energy(x, zero)) - 0.5 * stiffness * float(x @ x)

    step = 1e-6
    grad = np.array(
        [(potential(u + step * e) - potential(u - step * e)) / (2 * step) for e in np.eye(2)]
    )
    np.testing.assert_allclose(MODEL.gravity_vector(u), grad, rtol=0, atol=1e-8)
    # Direct check of V = -sum m g . p_k.
    points = backbone_points(u, MODEL.point_fractions, RIG.arm_length_m)
    gravity = np.asarray(RIG.gravity_m_s2)
    v_direct = -float(np.sum(MODEL.point_masses_kg * (points @ gravity)))
    assert potential(u) == pytest.approx(v_direct, rel=1e-12, abs=1e-15)


@SETTINGS
@given(state=states(), tau=st.tuples(_rates, _rates))
def test_power_balance_and_inverse_dynamics(
    state: tuple[np.ndarray, np.ndarray], tau: tuple[float, float]
) -> None:
    u, du = state
    force = np.asarray(tau)
    ddu = MODEL.forward_dynamics(u, du, force)
    np.testing.assert_allclose(MODEL.inverse_dynamics(u, du, ddu), force, rtol=1e-10, atol=1e-10)
    # dE/dt along the motion = tau . du - D |du|^2 (eq. (4) is consistent with its energy).
    step = 1e-6
    e_plus = MODEL.energy(u + step * du, du + step * ddu)
    e_minus = MODEL.energy(u - step * du, du - step * ddu)
    power = (e_plus - e_minus) / (2 * step)
    expected = force @ du - RIG.bending_damping_nms_per_rad * du @ du
    assert power == pytest.approx(expected, rel=1e-6, abs=1e-7)


@SETTINGS
@given(st.lists(states(), min_size=6, max_size=6))
def test_batched_equals_single(batch: list[tuple[np.ndarray, np.ndarray]]) -> None:
    u = np.array([s[0] for s in batch]).reshape(2, 3, 2)
    du = np.array([s[1] for s in batch]).reshape(2, 3, 2)
    tau = np.linspace(-1.0, 1.0, 12).reshape(2, 3, 2)
    out = {
        'mass_matrix': MODEL.mass_matrix(u),
        'coriolis_matrix': MODEL.coriolis_matrix(u, du),
        'gravity_vector': MODEL.gravity_vector(u),
        'forward_dynamics': MODEL.forward_dynamics(u, du, tau),
        'inverse_dynamics': MODEL.inverse_dynamics(u, du, tau),
        'energy': MODEL.energy(u, du),
    }
    u_next, du_next = MODEL.rk4_step(u, du, tau, 1e-3)
    assert out['mass_matrix'].shape == (2, 3, 2, 2)
    assert out['energy'].shape == (2, 3)
    assert u_next.shape == du_next.shape == (2, 3, 2)
    for index in np.ndindex(2, 3):
        single = {
            'mass_matrix': MODEL.mass_matrix(u[index]),
            'coriolis_matrix': MODEL.coriolis_matrix(u[index], du[index]),
            'gravity_vector': MODEL.gravity_vector(u[index]),
            'forward_dynamics': MODEL.forward_dynamics(u[index], du[index], tau[index]),
            'inverse_dynamics': MODEL.inverse_dynamics(u[index], du[index], tau[index]),
            'energy': MODEL.energy(u[index], du[index]),
        }
        for name, value in single.items():
            np.testing.assert_allclose(
                out[name][index], value, rtol=1e-12, atol=1e-12, err_msg=name
            )
        u1, du1 = MODEL.rk4_step(u[index], du[index], tau[index], 1e-3)
        np.testing.assert_allclose(u_next[index], u1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(du_next[index], du1, rtol=1e-12, atol=1e-12)


def test_broadcasting_of_inputs() -> None:
    u = np.array([[0.1, 0.2], [0.3, -0.4], [0.0, 0.0]])
    ddu = MODEL.forward_dynamics(u, np.zeros(2), np.zeros(2))
    assert ddu.shape == (3, 2)
    np.testing.assert_allclose(ddu[1], MODEL.forward_dynamics(u[1], [0.0, 0.0], [0.0, 0.0]))


def test_free_undamped_motion_conserves_energy() -> None:
    rig = dataclasses.replace(RIG, bending_damping_nms_per_rad=0.0)
    model = NominalDynamics(rig)
    rng = np.random.default_rng(1234)
    theta = np.array([0.0, 1e-7, 0.6, 1.2])
    alpha = rng.uniform(-math.pi, math.pi, theta.size)
    u = np.stack([theta * np.cos(alpha), theta * np.sin(alpha)], axis=-1)
    du = rng.uniform(-2.0, 2.0, u.shape)
    tau = np.zeros_like(u)
    dt = 5e-4
    e0 = model.energy(u, du)
    worst = 0.0
    moved = np.zeros(theta.size)
    for step in range(round(5.0 / dt)):
        u, du = model.rk4_step(u, du, tau, dt)
        if step % 500 == 499:
            worst = max(worst, float(np.max(np.abs(model.energy(u, du) - e0) / np.abs(e0))))
            moved = np.maximum(moved, np.hypot(u[:, 0], u[:, 1]))
    assert worst < 1e-6
    assert np.all(moved > 0.05)  # it really oscillated (not a trivially resting state)


def test_damping_dissipates_energy() -> None:
    u = np.array([0.8, -0.3])
    du = np.array([1.0, 0.5])
    e0 = float(MODEL.energy(u, du))
    for _ in range(400):
        u, du = MODEL.rk4_step(u, du, np.zeros(2), 2e-3)
    assert float(MODEL.energy(u, du)) < e0


def test_payload_increases_inertia_and_gravity() -> None:
    u = np.array([0.5, 0.2])
    heavy = MODEL.with_payload(1.0)
    assert np.all(np.linalg.eigvalsh(heavy.mass_matrix(u) - MODEL.mass_matrix(u)) > 0.0)
    # Extra gravity term from a tip mass m: -m J_tip^T g.
    from contiro_model.kinematics import tip_jacobian

    extra = (
        -(1.0 - RIG.payload_kg) * tip_jacobian(u, RIG.arm_length_m).T @ np.asarray(RIG.gravity_m_s2)
    )
    np.testing.assert_allclose(
        heavy.gravity_vector(u) - MODEL.gravity_vector(u), extra, rtol=1e-12, atol=1e-14
    )
    assert tip_position(u, RIG.arm_length_m)[2] > 0.0


def test_bad_input_raises() -> None:
    ok = np.zeros(2)
    with pytest.raises(ValueError, match='u contains NaN'):
        MODEL.forward_dynamics([math.nan, 0.0], ok, ok)
    with pytest.raises(ValueError, match='du contains NaN'):
        MODEL.rk4_step(ok, [0.0, math.inf], ok, 1e-3)
    with pytest.raises(ValueError, match='tau'):
        MODEL.forward_dynamics(ok, ok, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='dt_s'):
        MODEL.rk4_step(ok, ok, ok, 0.0)
    with pytest.raises(ValueError, match='dt_s'):
        MODEL.rk4_step(ok, ok, ok, math.nan)
    with pytest.raises(ValueError, match='broadcast'):
        MODEL.forward_dynamics(np.zeros((3, 2)), np.zeros((4, 2)), ok)
    with pytest.raises(ValueError, match='NaN'):
        MODEL.mass_matrix([0.0, math.nan])
    with pytest.raises(ValueError, match='single samples'):
        MODEL.reference_terms(np.zeros((2, 2)), np.zeros((2, 2)))


def test_the_single_pose_cache_returns_what_the_batched_path_computes() -> None:
    """Q(u) and E(u) at one pose come from a one-entry cache; results equal the batched
    (uncached) computation for a run of poses with repeats, and a caller that writes into a
    returned array does not change the next answer."""
    from contiro_model.dynamics import NominalDynamics
    from contiro_model.rig import load_rig

    dynamics = NominalDynamics(load_rig())
    poses = np.array([[0.1, -0.2], [0.1, -0.2], [0.0, 0.0], [0.3, 0.05], [0.3, 0.05], [0.1, -0.2]])
    batched_q = dynamics.mass_matrix(poses)
    batched_e = dynamics.gravity_vector(poses)
    for k, u in enumerate(poses):
        gravity = dynamics.gravity_vector(u)
        np.testing.assert_allclose(gravity, batched_e[k], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(dynamics.mass_matrix(u), batched_q[k], rtol=1e-12, atol=1e-15)
        gravity += 1.0e3  # must not leak into the cache
        np.testing.assert_allclose(dynamics.gravity_vector(u), batched_e[k], rtol=1e-12)
