"""The compiled observer steps (contiro_perception.kernels) against the numpy code (the oracle).

Tolerance: states to rtol 1e-9 / atol 1e-12 (m, m/s, rad, rad/s) and covariances to rtol 1e-9 /
atol 1e-15 (m^2 ...), after every step of multi-step sequences. The kernels sum the same terms
in another order (explicit loops instead of BLAS, their own 3x3 elimination instead of LAPACK),
a few ulp per step; the estimators contract, so that does not grow along a sequence. The
super-twisting step itself is the same operations in the same order: 1e-12 there.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import cables, kinematics
from contiro_model.rig import load_rig
from contiro_perception import kernels
from contiro_perception.arm_state import ArmStateEstimator
from contiro_perception.obstacle_estimator import (
    BaseObstacleEstimator,
    constant_velocity_covariance,
    constant_velocity_transition,
    make_estimator,
)
from contiro_perception.obstacle_measurement import (
    RailLine,
    SonarMount,
    obstacle_measurement_from_range,
    project_onto_line,
)
from contiro_perception.super_twisting import SuperTwistingDifferentiator, sto_step_implicit
from contiro_ros_common.conversions import rotation_to_quaternion

RIG = load_rig()
SETTINGS = settings(derandomize=True, deadline=None, max_examples=150, database=None)
RTOL = 1e-9
ATOL_STATE = 1e-12
ATOL_COV = 1e-15
KINDS = ('super_twisting', 'kalman', 'finite_difference')

_dts = st.one_of(st.floats(1e-6, 1e-3), st.floats(1e-3, 0.2), st.floats(0.2, 5.0), st.just(0.0625))


# ---------------------------------------------------------------------- super-twisting step
@SETTINGS
@given(
    st.floats(-10.0, 10.0),
    st.floats(-10.0, 10.0),
    st.one_of(st.floats(-10.0, 10.0), st.floats(-1e6, 1e6)),  # includes large jumps
    _dts,
    st.floats(1e-3, 1e3),
)
def test_sto_step_matches_numpy(z0: float, z1: float, f: float, h: float, lb: float) -> None:
    l1, l2 = 1.5 * math.sqrt(lb), 1.1 * lb
    expected = sto_step_implicit(z0, z1, f, h, l1, l2)
    got = kernels.sto_step(z0, z1, f, h, l1, l2)
    np.testing.assert_allclose(got, [float(e) for e in expected], rtol=1e-12, atol=1e-12)


def test_sto_step_sliding_and_nan() -> None:
    # Inside the sliding band the implicit step lands exactly on the sample.
    z0, z1 = kernels.sto_step(1.0, 0.0, 1.0 + 1e-9, 0.01, 1.5, 1.1)
    assert z0 == 1.0 + 1e-9
    assert z1 == pytest.approx(1e-7)
    # A NaN sample propagates (the callers check finiteness and keep their state).
    assert math.isnan(kernels.sto_step(0.0, 0.0, math.nan, 0.01, 1.5, 1.1)[1])
    assert not kernels.all_finite(np.array([0.0, math.nan]))
    assert not kernels.all_finite(np.array([math.inf, 0.0]))
    assert kernels.all_finite(np.array([0.0, -1e300]))


@SETTINGS
@given(
    st.lists(st.tuples(_dts, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), min_size=1, max_size=40)
)
def test_sto_step_into_matches_differentiator(samples: list[tuple[float, float, float]]) -> None:
    oracle = SuperTwistingDifferentiator(np.array([2.0, 30.0]), (2,))
    oracle.reset(np.zeros(2))
    z0, z1 = np.zeros(2), np.zeros(2)
    for h, a, b in samples:
        f = np.array([a, b])
        e0, e1 = oracle.step(f, h)
        kernels.sto_step_into(z0, z1, f, h, oracle.lambda1, oracle.lambda2, z0, z1)
        np.testing.assert_allclose(z0, e0, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(z1, e1, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------- obstacle estimators
@SETTINGS
@given(
    st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    st.lists(st.floats(-1.0, 1.0), min_size=21, max_size=21),
    st.one_of(st.just(0.0), _dts),
    st.floats(0.0, 1.0),
)
def test_cv_extrapolate_matches_numpy(
    x: list[float], entries: list[float], dt: float, q: float
) -> None:
    lower = np.zeros((6, 6))
    lower[np.tril_indices(6)] = entries
    cov = lower @ lower.T
    xa = np.array(x)
    x_out, cov_out = np.empty(6), np.empty((6, 6))
    kernels.cv_extrapolate(xa, cov, dt, q, x_out, cov_out)
    np.testing.assert_allclose(x_out, constant_velocity_transition(dt) @ xa, rtol=RTOL, atol=1e-14)
    expected = constant_velocity_covariance(cov, dt, q)
    np.testing.assert_allclose(cov_out, expected, rtol=RTOL, atol=1e-14)
    assert np.array_equal(cov_out, cov_out.T)


# One event of a measurement sequence: (kind, dt_s, position noise / jump [m], variance flag).
_events = st.tuples(
    st.sampled_from(['good'] * 6 + ['jump', 'nan', 'zero_dt', 'back', 'coast', 'huge_var']),
    _dts,
    st.lists(st.floats(-0.003, 0.003), min_size=3, max_size=3),
    st.booleans(),
)


def _assert_same(a: BaseObstacleEstimator, b: BaseObstacleEstimator, where: str) -> None:
    assert a.stats == b.stats, where
    assert a.initialised == b.initialised, where
    assert a.t_s == b.t_s and a.last_update_s == b.last_update_s, where
    sa, sb = a.state, b.state
    for name in ('position_m', 'velocity_m_s'):
        np.testing.assert_allclose(
            getattr(sa, name), getattr(sb, name), rtol=RTOL, atol=ATOL_STATE, err_msg=where
        )
    for name in ('position_cov_m2', 'velocity_cov_m2_s2'):
        np.testing.assert_allclose(
            getattr(sa, name), getattr(sb, name), rtol=RTOL, atol=ATOL_COV, err_msg=where
        )
    tau = np.array([0.0, 0.1, 0.25])
    np.testing.assert_allclose(
        a.predict_ahead_covariance(tau), b.predict_ahead_covariance(tau), rtol=RTOL, atol=ATOL_COV
    )


@SETTINGS
@given(
    st.sampled_from(KINDS),
    st.lists(_events, min_size=1, max_size=40),
    st.floats(-0.5, 0.5),
    st.integers(1, 4),
    st.sampled_from([3600.0, 0.3]),  # 0.3 s: the prior's extrapolation is capped
)
def test_obstacle_estimators_match_numpy(
    kind: str,
    events: list[tuple[str, float, list[float], bool]],
    speed: float,
    max_rej: int,
    max_coast_s: float,
) -> None:
    params = {
        'initial_velocity_m_s': (0.1, 0.0, 0.0),
        'max_consecutive_rejections': max_rej,
        'max_coast_s': max_coast_s,
    }
    if kind == 'super_twisting':
        params['lipschitz_bound_m_s2'] = 1.0
    fast = make_estimator(kind, compiled=True, **params)  # type: ignore[arg-type]
    slow = make_estimator(kind, compiled=False, **params)  # type: ignore[arg-type]
    t = 10.0
    start = np.array([0.1, 0.2, 0.3])
    for k, (event, dt, noise, with_var) in enumerate(events):
        var: np.ndarray | None = np.array([1e-6, 2e-6, 4e-6]) if with_var else None
        z = start + speed * (t - 10.0) * np.array([1.0, 0.0, 0.0]) + np.array(noise)
        if event == 'coast':
            t += dt
            fast.predict(t)
            slow.predict(t)
            _assert_same(fast, slow, f'step {k} coast')
            continue
        if event in {'good', 'jump', 'huge_var'}:
            t += dt
        elif event == 'back':
            t -= dt
        if event == 'jump':
            z = z + np.array([0.5, -0.3, 2.0])  # far outside the gate
        elif event == 'nan':
            z[1] = math.nan
        elif event == 'huge_var':
            var = np.full(3, 1e300)  # accepted, but the correction overflows or saturates
        got, expected = fast.update(t, z, var), slow.update(t, z, var)
        assert got == expected, f'step {k} {event}'
        _assert_same(fast, slow, f'step {k} {event}')


@pytest.mark.parametrize('kind', KINDS)
def test_zero_dt_nan_and_coasting_in_both_modes(kind: str) -> None:
    for compiled in (True, False):
        est = make_estimator(kind, compiled=compiled)  # type: ignore[arg-type]
        z = np.array([0.1, 0.2, 0.3])
        assert est.update(1.0, z)
        assert est.update(1.05, z)
        assert not est.update(1.05, z)  # zero dt: stale
        assert not est.update(1.1, [math.nan, 0.0, 0.0])
        assert not est.update(1.1, z, [math.inf, 1e-6, 1e-6])
        assert est.stats.rejected_stale == 1 and est.stats.rejected_nonfinite == 2
        before = est.state.position_cov_m2[0, 0]
        est.predict(3.0)
        assert est.state.position_cov_m2[0, 0] > before  # coasting grows the covariance
        assert np.all(np.isfinite(est.covariance))


def test_kalman_reinitialises_on_a_run_of_jumps_in_both_modes() -> None:
    results = []
    for compiled in (True, False):
        est = make_estimator('kalman', compiled=compiled, max_consecutive_rejections=3)
        for k in range(20):
            est.update(0.05 * k, [0.01 * k, 0.0, 0.0])
        for k in range(20, 23):
            est.update(0.05 * k, [1.0 + 0.01 * k, 0.0, 0.0])
        assert est.stats.reinitialised == 1 and est.stats.rejected_gate == 3
        results.append(est.state.position_m)
    np.testing.assert_allclose(results[0], results[1], rtol=RTOL, atol=ATOL_STATE)
    assert results[0][0] == pytest.approx(1.22)


# ---------------------------------------------------------------------- arm state
@SETTINGS
@given(
    st.lists(st.floats(-20.0, 20.0), min_size=4, max_size=4),
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
    st.floats(0.5, 2.0),
)
def test_cable_bending_vector_matches_numpy(
    angles: list[float], offsets: list[float], scale: float
) -> None:
    a, off = np.array(angles), np.array(offsets)
    pinv = np.ascontiguousarray(cables.bending_vector_from_cable_changes(np.eye(4), RIG).T)
    out = np.empty(2)
    kernels.cable_bending_vector(a, off, scale, pinv, RIG.pulley_radius_m, out)
    expected = cables.bending_vector_from_servo_angles((a - off) * scale, RIG)
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-14)


_arm_events = st.tuples(
    st.sampled_from(['encoder'] * 4 + ['servo'] * 2 + ['same_t', 'nan', 'jump', 'older', 'imu']),
    st.one_of(st.floats(1e-4, 0.05), st.just(0.01), st.floats(0.05, 2.0)),
    st.floats(-0.5, 0.5),
)


@SETTINGS
@given(
    st.lists(_arm_events, min_size=1, max_size=50),
    st.sampled_from([0.0, 0.5, 1.0]),
    st.sampled_from([0.0, 0.3]),
)
def test_arm_state_matches_numpy(
    events: list[tuple[str, float, float]], encoder_weight: float, imu_weight: float
) -> None:
    kw = {
        'encoder_weight': encoder_weight,
        'imu_weight': imu_weight,
        'encoder_offsets_rad': (0.01, -0.02, 0.0, 0.03),
        'encoder_pulley_radius_m': 1.2 * RIG.pulley_radius_m,
    }
    fast = ArmStateEstimator(RIG, compiled=True, **kw)  # type: ignore[arg-type]
    slow = ArmStateEstimator(RIG, compiled=False, **kw)  # type: ignore[arg-type]
    t = 5.0
    for k, (event, dt, bend) in enumerate(events):
        u = np.array([bend, -0.5 * bend])
        q = cables.servo_angles_from_bending_vector(u, RIG)
        if event == 'imu':
            rot = kinematics.tip_rotation(u, RIG.arm_length_m)
            assert fast.update_imu_orientation(t, rot) == slow.update_imu_orientation(t, rot)
            continue
        if event in ('encoder', 'servo', 'nan', 'jump'):
            t += dt
        elif event == 'older':
            t -= dt
        if event == 'nan':
            q = q.copy()
            q[2] = math.nan
        elif event == 'jump':
            q = q + 50.0  # a large step of all four spools
        if event == 'servo':
            got, expected = fast.update_servo_angles(t, q), slow.update_servo_angles(t, q)
        else:
            got, expected = fast.update_encoder_angles(t, q), slow.update_encoder_angles(t, q)
        where = f'step {k} {event}'
        assert got == expected, where
        assert (fast.accepted, fast.rejected) == (slow.accepted, slow.rejected), where
        fast.predict(t + 0.003)
        slow.predict(t + 0.003)
        for a, b in zip(fast.state, slow.state, strict=True):
            np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL_STATE, err_msg=where)


def test_arm_state_rejects_zero_dt_and_nan_in_both_modes() -> None:
    outcomes = []
    for compiled in (True, False):
        est = ArmStateEstimator(RIG, compiled=compiled, encoder_weight=1.0)
        q = cables.servo_angles_from_bending_vector(np.array([0.1, 0.0]), RIG)
        assert est.update_encoder_angles(1.0, q)
        assert est.update_encoder_angles(1.01, q)
        assert not est.update_encoder_angles(1.01, q)  # zero dt
        assert not est.update_encoder_angles(1.02, [math.nan, 0.0, 0.0, 0.0])
        assert not est.update_encoder_angles(math.nan, q)
        assert (est.accepted, est.rejected) == (2, 3)
        u, _du = est.state
        np.testing.assert_allclose(u, [0.1, 0.0], atol=1e-12)
        # Absurd but finite angles (one spool, so no cancellation between terms), then a swing
        # to the other extreme: the state stays finite and both modes agree.
        seen = [est.update_encoder_angles(1.03, [1e300, 0.0, 0.0, 0.0])]
        seen.append(est.update_encoder_angles(1.04, [-1e300, 0.0, 0.0, 0.0]))
        seen.append(est.update_encoder_angles(1.05, q))
        assert all(np.all(np.isfinite(v)) for v in est.state)
        outcomes.append((seen, est.accepted, est.rejected, est.state))
    assert outcomes[0][0:3] == outcomes[1][0:3]
    for a, b in zip(outcomes[0][3], outcomes[1][3], strict=True):
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL_STATE)


# ---------------------------------------------------------------------- tip pose
@SETTINGS
@given(
    st.one_of(st.just(0.0), st.floats(0.0, 1e-6), st.floats(0.0, 2.5), st.floats(9e-5, 1.1e-4)),
    st.floats(-math.pi, math.pi),
)
def test_tip_pose_matches_kinematics(theta: float, alpha: float) -> None:
    u = np.array([theta * math.cos(alpha), theta * math.sin(alpha)])
    got = np.array(kernels.tip_pose(u[0], u[1], RIG.arm_length_m))
    np.testing.assert_allclose(
        got[0:3], kinematics.tip_position(u, RIG.arm_length_m), rtol=1e-11, atol=1e-14
    )
    q = rotation_to_quaternion(kinematics.tip_rotation(u, RIG.arm_length_m))
    np.testing.assert_allclose(got[3:7], [q.x, q.y, q.z, q.w], rtol=1e-9, atol=1e-12)
    assert got[6] >= 0.0
    rot = np.empty((3, 3))
    kernels.tip_rotation_into(u[0], u[1], rot)
    np.testing.assert_allclose(
        rot, kinematics.tip_rotation(u, RIG.arm_length_m), rtol=1e-11, atol=1e-14
    )


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('compiled', [True, False])
def test_state_into_equals_state(kind: str, compiled: bool) -> None:
    est = make_estimator(kind, compiled=compiled)  # type: ignore[arg-type]
    x, cov = np.full(6, np.nan), np.full((6, 6), np.nan)
    est.state_into(x, cov)  # before the first measurement: zero state, unit covariance
    np.testing.assert_array_equal(cov, np.eye(6))
    for k in range(10):
        est.update(0.1 * k, [0.01 * k, 0.0, 0.2])
    for t in (0.9, 1.3, 4.0):
        est.predict(t)
        est.state_into(x, cov)
        st = est.state
        np.testing.assert_array_equal(x, np.concatenate([st.position_m, st.velocity_m_s]))
        np.testing.assert_array_equal(cov, est.covariance)


@pytest.mark.parametrize('compiled', [True, False])
def test_arm_state_into_equals_state(compiled: bool) -> None:
    est = ArmStateEstimator(RIG, compiled=compiled)
    u, du = np.full(2, np.nan), np.full(2, np.nan)
    est.state_into(u, du)
    np.testing.assert_array_equal(np.concatenate([u, du]), np.zeros(4))
    for k in range(5):
        q = cables.servo_angles_from_bending_vector(np.array([0.02 * k, -0.01 * k]), RIG)
        est.update_encoder_angles(0.01 * k, q)
    est.predict(0.07)
    est.state_into(u, du)
    np.testing.assert_array_equal(u, est.state[0])
    np.testing.assert_array_equal(du, est.state[1])


# ---------------------------------------------------------------------- sonar measurement
_unit_ish = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
    lambda v: float(np.linalg.norm(v)) > 0.1
)


@SETTINGS
@given(
    st.floats(0.02, 4.0),
    st.tuples(st.floats(0.0, 2.0), st.floats(-math.pi, math.pi)),
    st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
    _unit_ish,
    st.floats(0.0, 0.1),
    st.floats(1e-4, 0.01),
    st.floats(0.01, 3.0),
    st.one_of(st.none(), st.tuples(_unit_ish, st.floats(1e-10, 1e-4))),
)
def test_sonar_measurement_matches_numpy(
    range_m: float,
    bend: tuple[float, float],
    offset: list[float],
    axis: list[float],
    radius: float,
    accuracy: float,
    fov: float,
    rail_spec: tuple[list[float], float] | None,
) -> None:
    theta, alpha = bend
    u = np.array([theta * math.cos(alpha), theta * math.sin(alpha)])
    tip_p = kinematics.tip_position(u, RIG.arm_length_m)
    tip_r = kinematics.tip_rotation(u, RIG.arm_length_m)
    mount = SonarMount(tuple(offset), tuple(axis))  # type: ignore[arg-type]
    rail = None
    if rail_spec is not None:
        rail = RailLine((0.1, 0.2, 0.5), tuple(rail_spec[0]), rail_spec[1])  # type: ignore[arg-type]
    expected = obstacle_measurement_from_range(
        range_m,
        tip_p,
        tip_r,
        mount=mount,
        obstacle_radius_m=radius,
        accuracy_m=accuracy,
        field_of_view_rad=fov,
        min_range_m=0.02,
        max_range_m=4.0,
        rail=rail,
    )
    assert expected is not None
    centre, cov = np.empty(3), np.empty((3, 3))
    kernels.sonar_measurement(
        range_m,
        tip_p,
        tip_r,
        np.array(offset),
        np.array(axis),
        radius,
        accuracy,
        fov,
        rail is not None,
        np.array(rail.point_m if rail else (0.0, 0.0, 0.0)),
        np.array(rail.direction if rail else (1.0, 0.0, 0.0)),
        rail.floor_variance_m2 if rail else 1.0,
        centre,
        cov,
    )
    np.testing.assert_allclose(centre, expected[0], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(cov, expected[1], rtol=1e-9, atol=1e-15)


@SETTINGS
@given(
    st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3),
    st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    st.floats(1e-8, 1e-2),
)
def test_association_d2_matches_numpy(nu: list[float], entries: list[float], var: float) -> None:
    lower = np.zeros((3, 3))
    lower[np.tril_indices(3)] = entries
    p = 1e-3 * lower @ lower.T
    c = var * np.eye(3)
    centre, position = np.array(nu) + 0.5, np.full(3, 0.5)
    expected = float((centre - position) @ np.linalg.solve(p + c, centre - position))
    got = kernels.association_d2(centre, c, position, p, np.zeros((3, 10)))
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)
    # Singular sum (a cylinder's zeroed z with no track variance): inf, as numpy raises.
    flat = np.zeros((3, 3))
    assert kernels.association_d2(centre, flat, position, flat, np.zeros((3, 10))) == math.inf


@SETTINGS
@given(
    st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    _unit_ish,
)
def test_project_onto_line_matches_numpy(
    point: list[float], line_point: list[float], direction: list[float]
) -> None:
    out = np.array(point)  # in place, as the node does
    kernels.project_onto_line_into(out, np.array(line_point), np.array(direction), out)
    expected = project_onto_line(point, line_point, direction)
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-14)


def test_fill_odometry_covariances_and_positive_finite() -> None:
    rng = np.random.default_rng(4)
    cov = rng.normal(size=(6, 6))
    pose_cov, twist_cov = np.full(36, 7.0), np.full(36, 7.0)
    kernels.fill_odometry_covariances(cov, pose_cov, twist_cov)
    pose, twist = pose_cov.reshape(6, 6), twist_cov.reshape(6, 6)
    np.testing.assert_allclose(pose[0:3, 0:3], 0.5 * (cov[0:3, 0:3] + cov[0:3, 0:3].T))
    np.testing.assert_allclose(twist[0:3, 0:3], 0.5 * (cov[3:6, 3:6] + cov[3:6, 3:6].T))
    assert np.all(pose[3:6, :] == 7.0) and np.all(twist[:, 3:6] == 7.0)  # rotation blocks kept
    assert kernels.all_positive_finite(np.array([1e-9, 1.0, 3.0]))
    for bad in ([0.0, 1.0, 1.0], [1.0, -1e-9, 1.0], [1.0, 1.0, math.nan], [math.inf, 1.0, 1.0]):
        assert not kernels.all_positive_finite(np.array(bad))
