"""Coasting and live tuning at core level (ROS-free, injected time).

While no measurement arrives an estimate extrapolates with eq. (9) and its covariance grows
strictly with the time since the last measurement, for every estimator kind, until max_coast_s;
the next measurement resets it. ``retune`` changes what the running estimators use without
resetting their state. The input supervision (silent sources, arm stream fallback) is checked
with an injected clock.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from contiro_model.rig import load_rig
from contiro_perception.arm_state import ArmStateEstimator
from contiro_perception.obstacle_estimator import make_estimator
from contiro_perception.sources import FEED, OUT_OF_ORDER, STANDBY, ArmSourceSelector, SourceWatch

KINDS = ('super_twisting', 'kalman', 'finite_difference')


def _track(kind: str, **params: float):  # type: ignore[no-untyped-def]
    """An estimator fed 2 s of a 0.1 m/s slider at 30 Hz (the last sample at t = 2.0 s)."""
    est = make_estimator(kind, max_coast_s=1.0, accel_psd_m2_s3=1e-4, **params)  # type: ignore[arg-type]
    rng = np.random.default_rng(3)
    for k in range(61):
        t = k / 30.0
        z = np.array([0.1, 0.1 * t, 0.55]) + rng.normal(0.0, 0.002, 3)
        assert est.update(t, z, np.full(3, 0.002**2))
    return est


def _covariances(est, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    x, cov = np.zeros(6), np.zeros((6, 6))
    pos, vel = [], []
    for t in times:
        est.predict(float(t))
        est.state_into(x, cov)
        pos.append(np.diag(cov)[0:3].copy())
        vel.append(np.diag(cov)[3:6].copy())
    return np.array(pos), np.array(vel)


@pytest.mark.parametrize('kind', KINDS)
def test_covariance_grows_strictly_while_coasting_and_resets(kind: str) -> None:
    est = _track(kind)
    last = est.last_update_s
    times = last + np.linspace(0.01, 0.99, 50)  # coasting, inside max_coast_s = 1 s
    pos, vel = _covariances(est, times)
    assert np.all(np.diff(pos, axis=0) > 0.0), 'position variance must grow while coasting'
    assert np.all(np.diff(vel, axis=0) > 0.0), 'velocity variance must grow while coasting'
    # the estimate extrapolates with its velocity (eq. (9)), it does not hold
    x0, x, cov = np.zeros(6), np.zeros(6), np.zeros((6, 6))
    est.predict(last)
    est.state_into(x0, cov)
    est.predict(last + 0.5)
    est.state_into(x, cov)
    assert np.allclose(x[0:3], x0[0:3] + 0.5 * x0[3:6]) and np.allclose(x[3:6], x0[3:6])
    assert abs(x0[4]) > 0.01, 'the slider moves: extrapolation is not holding'
    # past max_coast_s: held (finite, no further growth)
    held, _ = _covariances(est, last + np.array([1.0, 5.0, 500.0]))
    assert np.all(np.isfinite(held)) and np.allclose(held[0], held[-1])
    print(f'\n{kind}: pos var {pos[0, 1]:.3e} -> {pos[-1, 1]:.3e} m^2 over 1 s of coasting')
    # next measurement (where the track predicts it): the covariance drops back
    est.predict(last + 1.0)
    est.state_into(x, cov)
    assert est.update(last + 1.0, x[0:3].copy(), np.full(3, 0.002**2))
    after, after_v = _covariances(est, np.array([last + 1.0]))
    assert np.all(after[0] < pos[-1]) and np.all(after_v[0] < vel[-1])
    assert est.time_since_update_s == 0.0


@pytest.mark.parametrize('kind', KINDS)
def test_retune_changes_what_the_running_estimator_uses(kind: str) -> None:
    est = _track(kind)
    x0, cov0 = np.zeros(6), np.zeros((6, 6))
    est.state_into(x0, cov0)
    accepted = est.stats.accepted
    # a 5 cm jump: inside a loose gate ...
    jump = np.array([0.1, 0.25, 0.55])
    loose = _track(kind)
    loose.retune(gate_chi2=1.0e6)
    assert loose.update(2.01, jump, np.full(3, 0.002**2))
    # ... rejected by a tight one, retuned on the running estimator
    est.retune(gate_chi2=0.5, max_consecutive_rejections=100)
    assert est.gate_chi2 == 0.5
    x, cov = np.zeros(6), np.zeros((6, 6))
    est.state_into(x, cov)
    assert np.array_equal(x, x0) and np.array_equal(cov, cov0), 'retune keeps the state'
    assert est.stats.accepted == accepted
    assert not est.update(2.01, jump, np.full(3, 0.002**2))
    # coasting growth follows a new acceleration PSD
    slow, fast = _track(kind), _track(kind)
    fast.retune(accel_psd_m2_s3=1e-2, max_coast_s=5.0)
    t = slow.last_update_s + 2.0
    p_slow, _ = _covariances(slow, np.array([t]))
    p_fast, _ = _covariances(fast, np.array([t]))
    assert np.all(p_fast > p_slow)


def test_retune_refuses_bad_values_and_leaves_the_estimator_as_it_was() -> None:
    est = _track('super_twisting')
    lambda2 = est.differentiator.lambda2.copy()
    with pytest.raises(ValueError, match='lipschitz'):
        est.retune(gate_chi2=50.0, lipschitz_bound_m_s2=-1.0)
    assert est.gate_chi2 != 50.0 and np.array_equal(est.differentiator.lambda2, lambda2)
    with pytest.raises(TypeError, match='cutoff_hz'):
        est.retune(cutoff_hz=1.0)
    buffer = est.differentiator.lambda2
    est.retune(lipschitz_bound_m_s2=2.0)
    assert est.differentiator.lambda2 is buffer, 'refilled in place (the kernel reads it)'
    assert np.allclose(buffer, 2.2)
    fd = _track('finite_difference')
    fd.retune(cutoff_hz=3.0, residual_tau_s=0.1)
    assert fd.cutoff_hz == 3.0
    with pytest.raises(ValueError):
        make_estimator('kalman').retune(max_consecutive_rejections=0)


def test_arm_retune_in_place_and_checked() -> None:
    rig = load_rig()
    arm = ArmStateEstimator(rig, lipschitz_bound_rad_s2=20.0, encoder_weight=1.0)
    offsets = arm.encoder_offsets_rad
    arm.retune(encoder_offsets_rad=[0.1, 0.0, -0.1, 0.0], lipschitz_bound_rad_s2=5.0)
    assert arm.encoder_offsets_rad is offsets and offsets[0] == 0.1
    assert np.allclose(arm.lipschitz_gains[1], 5.5)
    arm.retune(encoder_pulley_radius_m=2.0 * rig.pulley_radius_m, max_coast_s=0.2)
    assert arm.encoder_scale == pytest.approx(2.0) and arm.max_coast_s == 0.2
    with pytest.raises(ValueError, match='imu_weight'):
        arm.retune(imu_weight=1.5, max_coast_s=0.9)
    assert arm.max_coast_s == 0.2
    with pytest.raises(TypeError):
        arm.retune(tip_from_imu=np.eye(3))


def test_source_watch_reports_silence_and_return() -> None:
    watch = SourceWatch(('camera', 'sonar', 'imu'), timeout_s=0.25)
    assert not watch.check(0.0) and watch.silent == ()
    for k in range(10):
        watch.seen('camera', 0.03 * k)
        watch.seen('sonar', 0.03 * k)
        assert not watch.check(0.03 * k)
    # the camera stops at 0.27 s; the sonar goes on; the IMU was never seen
    now = 0.27
    while not watch.check(now):
        now += 0.01
        watch.seen('sonar', now)
    assert watch.silent == ('camera',)
    assert now == pytest.approx(0.27 + 0.25, abs=0.011)
    assert watch.silent_for_s('camera', now) > 0.25
    assert not watch.check(now + 0.01)  # no change: no report
    watch.seen('camera', now + 0.02)
    assert watch.check(now + 0.02) and watch.silent == ()
    with pytest.raises(KeyError):
        watch.seen('lidar', 1.0)
    with pytest.raises(ValueError):
        SourceWatch(('a',), timeout_s=0.0)


def test_arm_selector_falls_back_to_the_servo_stream_and_back() -> None:
    sel = ArmSourceSelector('encoders', fallback_timeout_s=0.3)
    assert sel.offer('encoders', 0.00) == FEED and sel.feeding == 'encoders'
    assert sel.offer('servo', 0.005) == STANDBY
    assert sel.offer('encoders', 0.00) == OUT_OF_ORDER
    # encoders silent after t = 0: the servo stream is fed once they are 0.3 s old
    t = 0.01
    while sel.offer('servo', t) == STANDBY:
        t += 0.01
    assert t == pytest.approx(0.31, abs=0.011)
    assert sel.feeding == 'servo' and sel.switches == 1
    assert sel.offer('encoders', t + 0.01) == FEED and sel.feeding == 'encoders'
    assert sel.switches == 2
    assert sel.offer('servo', t + 0.02) == STANDBY
    blend = ArmSourceSelector('blend', 0.3)
    assert blend.offer('servo', 1.0) == FEED and blend.offer('encoders', 1.0) == FEED
    assert blend.feeding == 'blend' and blend.switches == 0
    with pytest.raises(ValueError):
        ArmSourceSelector('imu', 0.3)
    assert math.isinf(SourceWatch(('x',), 1.0).silent_for_s('x', 0.0))
