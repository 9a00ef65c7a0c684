"""Constant-curvature kinematics (paper eq. (1)) in bending-vector coordinates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from contiro_model.kinematics import (
    backbone_point_derivatives,
    backbone_points,
    bending_vector_to_config,
    config_to_bending_vector,
    inverse_kinematics,
    quaternion_xyzw_from_rotation,
    shape_functions,
    tip_jacobian,
    tip_position,
    tip_rotation,
    validate_bending_vector,
)

LENGTH_M = 0.6
MAX_BEND = math.pi / 2
FRACTIONS = np.linspace(0.0, 1.0, 13)

SETTINGS = settings(derandomize=True, deadline=None, max_examples=150, database=None)

_angles = st.floats(-math.pi, math.pi, allow_nan=False)
# Bending angles: exactly straight, within 1e-6 of straight, and anywhere up to a limit.
_thetas = st.one_of(
    st.just(0.0),
    st.floats(0.0, 1e-6, allow_nan=False),
    st.floats(0.0, MAX_BEND, allow_nan=False),
)


@st.composite
def bending_vectors(draw: st.DrawFn, thetas: st.SearchStrategy[float] = _thetas) -> np.ndarray:
    theta = draw(thetas)
    alpha = draw(_angles)
    return np.array([theta * math.cos(alpha), theta * math.sin(alpha)])


def _paper_eq1(theta: float, alpha: float, s: float) -> np.ndarray:
    """Paper eq. (1) read with L/theta (here s/phi) in place of the misprinted d/dtheta."""
    phi = theta * s / LENGTH_M
    ratio = s / phi
    return np.array(
        [
            ratio * math.cos(alpha) * (1.0 - math.cos(phi)),
            ratio * math.sin(alpha) * (1.0 - math.cos(phi)),
            ratio * math.sin(phi),
        ]
    )


def test_straight_pose() -> None:
    u = np.zeros(2)
    np.testing.assert_allclose(tip_position(u, LENGTH_M), [0.0, 0.0, LENGTH_M], atol=0.0)
    expected_jac = np.array([[LENGTH_M / 2, 0.0], [0.0, LENGTH_M / 2], [0.0, 0.0]])
    np.testing.assert_allclose(tip_jacobian(u, LENGTH_M), expected_jac, atol=1e-15)
    np.testing.assert_allclose(tip_rotation(u, LENGTH_M), np.eye(3), atol=0.0)
    points = backbone_points(u, FRACTIONS, LENGTH_M)
    np.testing.assert_allclose(points[:, 2], FRACTIONS * LENGTH_M, atol=1e-15)
    np.testing.assert_allclose(points[:, :2], 0.0, atol=0.0)


@SETTINGS
@given(theta=st.floats(1e-2, math.pi, allow_nan=False), alpha=_angles)
def test_matches_paper_eq1(theta: float, alpha: float) -> None:
    # (The textbook form loses digits to 1 - cos(phi) at small phi, hence theta >= 0.01.)
    u = config_to_bending_vector([theta, alpha])
    points = backbone_points(u, FRACTIONS[1:], LENGTH_M)
    for fraction, point in zip(FRACTIONS[1:], points, strict=True):
        np.testing.assert_allclose(
            point, _paper_eq1(theta, alpha, fraction * LENGTH_M), rtol=0, atol=1e-13
        )


def test_quarter_bend_toward_x() -> None:
    tip = tip_position([math.pi / 2, 0.0], LENGTH_M)
    radius = LENGTH_M / (math.pi / 2)
    np.testing.assert_allclose(tip, [radius, 0.0, radius], atol=1e-15)


@SETTINGS
@given(u=bending_vectors())
def test_config_round_trip(u: np.ndarray) -> None:
    h = bending_vector_to_config(u)
    assert h[0] >= 0.0
    np.testing.assert_allclose(config_to_bending_vector(h), u, atol=1e-15)
    if h[0] == 0.0:
        assert h[1] == 0.0


def test_config_rejects_negative_theta_and_nan() -> None:
    with pytest.raises(ValueError, match='theta'):
        config_to_bending_vector([-0.1, 0.0])
    with pytest.raises(ValueError, match='NaN'):
        config_to_bending_vector([math.nan, 0.0])
    with pytest.raises(ValueError, match='shape'):
        bending_vector_to_config([1.0, 2.0, 3.0])


@SETTINGS
@given(u=bending_vectors())
def test_fk_ik_round_trip(u: np.ndarray) -> None:
    tip = tip_position(u, LENGTH_M)
    back = inverse_kinematics(tip, LENGTH_M, MAX_BEND)
    np.testing.assert_allclose(back, u, rtol=0, atol=1e-11)
    np.testing.assert_allclose(tip_position(back, LENGTH_M), tip, rtol=0, atol=1e-12)


def test_ik_beyond_radial_peak_uses_z() -> None:
    # Above theta ~ 2.33 the x-y projection folds back; z picks the right branch.
    rng = np.random.default_rng(7)
    theta = rng.uniform(0.0, math.pi, 200)
    alpha = rng.uniform(-math.pi, math.pi, 200)
    u = config_to_bending_vector(np.stack([theta, alpha], axis=-1))
    back = inverse_kinematics(tip_position(u, LENGTH_M), LENGTH_M, math.pi)
    np.testing.assert_allclose(back, u, rtol=0, atol=1e-9)


def test_ik_batched_and_axis() -> None:
    tips = np.zeros((4, 5, 3))
    tips[..., 2] = LENGTH_M
    assert inverse_kinematics(tips, LENGTH_M, MAX_BEND).shape == (4, 5, 2)
    np.testing.assert_array_equal(inverse_kinematics(tips, LENGTH_M, MAX_BEND), 0.0)


def test_ik_rejects_unreachable_and_bad_input() -> None:
    reach = LENGTH_M * (1.0 - math.cos(MAX_BEND)) / MAX_BEND
    inverse_kinematics([reach, 0.0, 0.3], LENGTH_M, MAX_BEND)  # exactly at the limit is fine
    with pytest.raises(ValueError, match='not reachable'):
        inverse_kinematics([reach * 1.001, 0.0, 0.3], LENGTH_M, MAX_BEND)
    with pytest.raises(ValueError, match='not reachable'):
        inverse_kinematics([[0.0, 0.0, 0.6], [0.0, 0.5, 0.1]], LENGTH_M, MAX_BEND)
    with pytest.raises(ValueError, match='NaN'):
        inverse_kinematics([math.nan, 0.0, 0.5], LENGTH_M, MAX_BEND)
    with pytest.raises(ValueError, match='shape'):
        inverse_kinematics([0.1, 0.0], LENGTH_M, MAX_BEND)
    with pytest.raises(ValueError, match='max_bending_rad'):
        inverse_kinematics([0.1, 0.0, 0.5], LENGTH_M, 4.0)
    with pytest.raises(ValueError, match='length_m'):
        inverse_kinematics([0.1, 0.0, 0.5], -1.0, MAX_BEND)


def _fd_jacobian(u: np.ndarray, step: float = 1e-6) -> np.ndarray:
    cols = []
    for axis in range(2):
        e = np.zeros(2)
        e[axis] = step
        plus = backbone_points(u + e, FRACTIONS, LENGTH_M)
        minus = backbone_points(u - e, FRACTIONS, LENGTH_M)
        cols.append((plus - minus) / (2 * step))
    return np.stack(cols, axis=-1)


def _fd_hessian(u: np.ndarray, step: float = 1e-6) -> np.ndarray:
    cols = []
    for axis in range(2):
        e = np.zeros(2)
        e[axis] = step
        plus = backbone_point_derivatives(u + e, FRACTIONS, LENGTH_M)[1]
        minus = backbone_point_derivatives(u - e, FRACTIONS, LENGTH_M)[1]
        cols.append((plus - minus) / (2 * step))
    return np.stack(cols, axis=-1)


@SETTINGS
@given(u=bending_vectors(st.one_of(_thetas, st.floats(0.0, math.pi, allow_nan=False))))
def test_first_and_second_derivatives_vs_finite_differences(u: np.ndarray) -> None:
    points, jac, hess = backbone_point_derivatives(u, FRACTIONS, LENGTH_M)
    np.testing.assert_allclose(points, backbone_points(u, FRACTIONS, LENGTH_M), atol=1e-15)
    np.testing.assert_allclose(jac, _fd_jacobian(u), rtol=0, atol=1e-8)
    np.testing.assert_allclose(hess, _fd_hessian(u), rtol=0, atol=1e-8)
    np.testing.assert_allclose(hess, np.swapaxes(hess, -1, -2), rtol=0, atol=1e-16)
    np.testing.assert_allclose(tip_jacobian(u, LENGTH_M), jac[-1], rtol=0, atol=1e-15)


def test_derivatives_continuous_through_zero() -> None:
    zero = backbone_point_derivatives(np.zeros(2), FRACTIONS, LENGTH_M)
    tiny = backbone_point_derivatives(np.array([3e-9, -4e-9]), FRACTIONS, LENGTH_M)
    for a, b in zip(zero, tiny, strict=True):
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)
    # The Hessian at u = 0 is not zero: the z rows carry -L f^3 / 6 ... 2 L f^3 S'(0) I.
    np.testing.assert_allclose(zero[2][-1, 2], 2 * LENGTH_M * (-1.0 / 6.0) * np.eye(2), atol=1e-15)


def test_shape_functions_series_meets_closed_form() -> None:
    x = np.array([4.0 - 1e-12, 4.0, 4.0 + 1e-12, 0.25, 9.0])
    c, s = shape_functions(x, 2)
    t = np.sqrt(x)
    np.testing.assert_allclose(c[0], (1 - np.cos(t)) / x, rtol=1e-13)
    np.testing.assert_allclose(s[0], np.sin(t) / t, rtol=1e-13)
    for values in (*c, *s):
        np.testing.assert_allclose(values[0], values[1], rtol=1e-11)
        np.testing.assert_allclose(values[2], values[1], rtol=1e-11)
    with pytest.raises(ValueError):
        shape_functions(np.array([-1.0]), 0)


@SETTINGS
@given(u=bending_vectors(st.one_of(_thetas, st.floats(0.0, math.pi, allow_nan=False))))
def test_tip_rotation_orthonormal_and_tangent(u: np.ndarray) -> None:
    rot = tip_rotation(u, LENGTH_M)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), rtol=0, atol=1e-14)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-13)
    theta, alpha = bending_vector_to_config(u)
    tangent = np.array(
        [math.sin(theta) * math.cos(alpha), math.sin(theta) * math.sin(alpha), math.cos(theta)]
    )
    np.testing.assert_allclose(rot[:, 2], tangent, rtol=0, atol=1e-14)
    # Tangent also by a finite difference along the arc.
    step = 1e-6
    pts = backbone_points(u, [1.0 - step, 1.0], LENGTH_M)
    fd_tangent = (pts[1] - pts[0]) / (step * LENGTH_M)
    np.testing.assert_allclose(rot[:, 2], fd_tangent, rtol=0, atol=1e-5)


@SETTINGS
@given(
    u=st.lists(bending_vectors(), min_size=6, max_size=6).map(
        lambda us: np.array(us).reshape(2, 3, 2)
    )
)
def test_batched_equals_single(u: np.ndarray) -> None:
    p, jac, hess = backbone_point_derivatives(u, FRACTIONS, LENGTH_M)
    rot = tip_rotation(u, LENGTH_M)
    assert p.shape == (2, 3, 13, 3)
    assert jac.shape == (2, 3, 13, 3, 2)
    assert hess.shape == (2, 3, 13, 3, 2, 2)
    assert rot.shape == (2, 3, 3, 3)
    for index in np.ndindex(2, 3):
        single = backbone_point_derivatives(u[index], FRACTIONS, LENGTH_M)
        for batched, one in zip((p, jac, hess), single, strict=True):
            np.testing.assert_allclose(batched[index], one, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(rot[index], tip_rotation(u[index], LENGTH_M), atol=1e-15)


def test_validate_bending_vector() -> None:
    ok = validate_bending_vector([[MAX_BEND, 0.0], [0.0, -MAX_BEND]], MAX_BEND)
    assert ok.shape == (2, 2)
    validate_bending_vector(np.zeros(2), MAX_BEND)
    with pytest.raises(ValueError, match='exceeds'):
        validate_bending_vector([MAX_BEND * 1.0001, 0.0], MAX_BEND)
    with pytest.raises(ValueError, match='exceeds'):
        validate_bending_vector([[0.0, 0.0], [1.2, 1.2]], MAX_BEND)
    for bad in ([math.nan, 0.0], [0.0, math.inf], [-math.inf, 0.0]):
        with pytest.raises(ValueError, match='NaN or inf'):
            validate_bending_vector(bad, MAX_BEND)
    with pytest.raises(ValueError, match='shape'):
        validate_bending_vector(np.zeros(3), MAX_BEND)
    with pytest.raises(ValueError, match='max_bending_rad'):
        validate_bending_vector(np.zeros(2), math.nan)


def test_backbone_points_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match='NaN'):
        backbone_points([math.nan, 0.0], FRACTIONS, LENGTH_M)
    with pytest.raises(ValueError, match='arc_fractions'):
        backbone_points([0.1, 0.0], [0.5, 1.5], LENGTH_M)
    with pytest.raises(ValueError, match='arc_fractions'):
        backbone_points([0.1, 0.0], [[0.5]], LENGTH_M)
    with pytest.raises(ValueError, match='length_m'):
        backbone_points([0.1, 0.0], FRACTIONS, 0.0)
    with pytest.raises(ValueError, match='NaN'):
        tip_rotation([0.0, math.nan], LENGTH_M)


# Rotation vectors of every size up to a half turn, so each of Shepperd's four branches is hit
# (near a half turn about x, y or z the diagonal term of that axis is the largest).
_rotation_vectors = st.tuples(
    st.floats(-1.0, 1.0, allow_nan=False),
    st.floats(-1.0, 1.0, allow_nan=False),
    st.floats(-1.0, 1.0, allow_nan=False),
    st.floats(0.0, math.pi, allow_nan=False),
).filter(lambda v: math.hypot(v[0], v[1], v[2]) > 1e-3)


@SETTINGS
@given(_rotation_vectors)
def test_quaternion_from_rotation_matches_scipy(vector: tuple[float, float, float, float]) -> None:
    axis = np.array(vector[:3]) / math.hypot(*vector[:3])
    rotation = Rotation.from_rotvec(axis * vector[3])
    q = quaternion_xyzw_from_rotation(rotation.as_matrix())
    expected = rotation.as_quat(canonical=True)
    # At w = 0 (a half turn) q and -q are the same rotation and either sign is canonical.
    assert q[3] >= 0.0
    assert np.allclose(q, expected, atol=1e-9) or np.allclose(q, -expected, atol=1e-9)
    assert np.allclose(Rotation.from_quat(q).as_matrix(), rotation.as_matrix(), atol=1e-9)


@pytest.mark.parametrize('axis', [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)])
def test_quaternion_from_rotation_at_a_half_turn(axis: tuple[float, float, float]) -> None:
    q = quaternion_xyzw_from_rotation(Rotation.from_rotvec(np.array(axis) * math.pi).as_matrix())
    assert np.allclose(q, (*axis, 0.0), atol=1e-12)


def test_quaternion_from_rotation_rejects_a_wrong_shape() -> None:
    with pytest.raises(ValueError, match='shape'):
        quaternion_xyzw_from_rotation(np.eye(4))
