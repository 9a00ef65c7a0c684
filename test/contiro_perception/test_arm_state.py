"""Arm state u, du from servo/encoder angles and the tip IMU."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import cables, kinematics
from contiro_model.rig import load_rig
from contiro_perception.arm_state import (
    ArmStateEstimator,
    bending_vector_from_tip_rotation,
    rotation_from_quaternion_xyzw,
)

RIG = load_rig()


def _u(t: float) -> np.ndarray:
    return np.array([0.3 * math.sin(2.0 * t), 0.2 * math.cos(1.5 * t)])


def test_bending_vector_from_tip_rotation_inverts_kinematics() -> None:
    rng = np.random.default_rng(1)
    u = rng.uniform(-1.0, 1.0, (50, 2))
    u = u[np.linalg.norm(u, axis=1) < 1.5]
    r = kinematics.tip_rotation(u, RIG.arm_length_m)
    np.testing.assert_allclose(bending_vector_from_tip_rotation(r), u, atol=1e-10)
    # torsion about the tip tangent does not matter
    c, s = math.cos(0.7), math.sin(0.7)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(bending_vector_from_tip_rotation(r @ rz), u, atol=1e-10)
    np.testing.assert_allclose(bending_vector_from_tip_rotation(np.eye(3)), [0.0, 0.0])


def test_quaternion_rotation() -> None:
    half = 0.5 * 0.4
    r = rotation_from_quaternion_xyzw([0.0, math.sin(half), 0.0, math.cos(half)])
    np.testing.assert_allclose(r[:, 2], [math.sin(0.4), 0.0, math.cos(0.4)], atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError):
        rotation_from_quaternion_xyzw([0.0, 0.0, 0.0, 0.0])


def test_servo_angles_give_u_and_du() -> None:
    """100 Hz servo feedback of a smooth bending motion: u exact, du within O(L h)."""
    est = ArmStateEstimator(RIG, lipschitz_bound_rad_s2=5.0)
    h = 0.01
    errs, u_errs = [], []
    for k in range(400):
        t = k * h
        assert est.update_servo_angles(t, cables.servo_angles_from_bending_vector(_u(t), RIG))
        u, du = est.state
        du_true = np.array([0.6 * math.cos(2.0 * t), -0.3 * math.sin(1.5 * t)])
        errs.append(np.linalg.norm(du - du_true))
        u_errs.append(np.linalg.norm(u - _u(t)))
    # Starts with du = 0 (error 0.6 rad/s). |u''| <= 1.2 rad/s^2 < L = 5, so the observer
    # reaches the sliding phase in finite time: then u equals the measurement and du carries
    # only the O(L h) sampling error (backward difference, |u''| h / 2 <= 0.006 rad/s).
    assert errs[0] > 0.5
    assert max(u_errs[200:]) < 1e-9
    assert max(errs[200:]) < 0.01
    est.predict(4.05)
    u_pred, _ = est.state
    np.testing.assert_allclose(u_pred, est._diff.z0 + (4.05 - 3.99) * est._diff.z1)
    assert est.t_s == pytest.approx(4.05)


def test_encoders_blend_and_imu_correction() -> None:
    est = ArmStateEstimator(RIG, encoder_weight=0.5, imu_weight=0.25)
    u_true = np.array([0.2, -0.1])
    q = cables.servo_angles_from_bending_vector(u_true, RIG)
    # IMU says the arm bends a bit more than the cables do (cable stretch).
    u_imu = np.array([0.24, -0.12])
    r_imu = kinematics.tip_rotation(u_imu, RIG.arm_length_m)
    assert est.update_imu_orientation(0.0, r_imu)
    assert est.update_servo_angles(0.001, q)
    u, _ = est.state
    np.testing.assert_allclose(u, 0.75 * u_true + 0.25 * u_imu, atol=1e-9)
    # encoders on a spool of twice the radius read half the angle; offsets subtracted
    est2 = ArmStateEstimator(
        RIG, encoder_pulley_radius_m=2 * RIG.pulley_radius_m, encoder_offsets_rad=[0.1] * 4
    )
    assert est2.update_encoder_angles(0.0, q / 2.0 + 0.1)
    np.testing.assert_allclose(est2.state[0], u_true, atol=1e-9)


def test_rejects_bad_input_and_stays_finite() -> None:
    est = ArmStateEstimator(RIG)
    np.testing.assert_array_equal(est.state[0], [0.0, 0.0])
    assert not est.update_servo_angles(0.0, [math.nan, 0.0, 0.0, 0.0])
    assert not est.update_encoder_angles(math.inf, [0.0, 0.0, 0.0, 0.0])
    assert not est.update_imu_orientation(0.0, [0.0, 0.0, 0.0, 0.0])
    assert not est.update_imu_orientation(0.0, [math.nan, 0.0, 0.0, 1.0])
    assert est.update_servo_angles(0.0, [0.0, 0.0, 0.0, 0.0])
    assert not est.update_servo_angles(0.0, [0.1, 0.0, 0.0, 0.0])  # stale
    assert not est.update_servo_angles(-1.0, [0.1, 0.0, 0.0, 0.0])  # out of order
    assert est.rejected == 6 and est.accepted == 1
    with pytest.raises(ValueError):
        est.update_servo_angles(1.0, [0.0, 0.0])
    with pytest.raises(ValueError):
        est.update_imu_orientation(1.0, [0.0, 0.0, 1.0])
    with pytest.raises(ValueError):
        ArmStateEstimator(RIG, imu_weight=1.5)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-0.01, 0.2),
            st.lists(
                st.one_of(st.floats(-1e3, 1e3), st.just(math.nan), st.just(math.inf)),
                min_size=4,
                max_size=4,
            ),
            st.booleans(),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_outputs_always_finite(events: list[tuple[float, list[float], bool]]) -> None:
    est = ArmStateEstimator(RIG, imu_weight=0.3)
    t = 0.0
    for dt, q, enc in events:
        t += dt
        if enc:
            est.update_encoder_angles(t, q)
        else:
            est.update_servo_angles(t, q)
        est.update_imu_orientation(t, q)
        est.predict(t + 0.01)
        u, du = est.state
        assert np.all(np.isfinite(u)) and np.all(np.isfinite(du))
