"""Constant-velocity Kalman filter (GO-MPC's Gaussian observer)."""

from __future__ import annotations

import numpy as np
import pytest

from contiro_perception.kalman import KalmanObstacleEstimator


def test_first_update_matches_closed_form() -> None:
    """One step from P0 = diag(R, s_v^2): the textbook gain K = P H^T (H P H^T + R)^-1."""
    r, sv, q, dt = 1e-6, 0.05, 1e-3, 0.1
    kf = KalmanObstacleEstimator(
        accel_psd_m2_s3=q, initial_velocity_std_m_s=sv, default_variance_m2=r
    )
    kf.update(0.0, [0.0, 0.0, 0.0])
    z = 0.004
    kf.update(dt, [z, 0.0, 0.0])
    p = np.array(
        [
            [r + dt**2 * sv**2 + q * dt**3 / 3, dt * sv**2 + q * dt**2 / 2],
            [dt * sv**2 + q * dt**2 / 2, sv**2 + q * dt],
        ]
    )
    k = p[:, 0] / (p[0, 0] + r)
    s = kf.state
    assert s.position_m[0] == pytest.approx(k[0] * z, rel=1e-12)
    assert s.velocity_m_s[0] == pytest.approx(k[1] * z, rel=1e-12)
    p_post = p - np.outer(k, p[0, :])
    assert s.position_cov_m2[0, 0] == pytest.approx(p_post[0, 0], rel=1e-9)
    assert s.velocity_cov_m2_s2[0, 0] == pytest.approx(p_post[1, 1], rel=1e-9)
    cov = kf.covariance
    np.testing.assert_allclose(cov, cov.T, atol=0)
    assert np.all(np.linalg.eigvalsh(cov) > 0.0)


def test_variance_argument_weights_the_update() -> None:
    """A noisier measurement (larger variance) moves the estimate less."""
    a = KalmanObstacleEstimator()
    b = KalmanObstacleEstimator()
    for kf in (a, b):
        kf.update(0.0, [0.0, 0.0, 0.0])
    a.update(0.06, [0.003, 0.0, 0.0], [1e-6, 1e-6, 1e-6])
    b.update(0.06, [0.003, 0.0, 0.0], [1e-4, 1e-6, 1e-6])
    assert 0.0 < b.state.position_m[0] < a.state.position_m[0]


def test_gate_uses_full_covariance() -> None:
    kf = KalmanObstacleEstimator(default_variance_m2=1e-6, gate_chi2=9.0)
    for k in range(30):
        kf.update(0.05 * k, [0.0, 0.0, 0.0])
    s = kf.state.position_cov_m2[0, 0] + 1e-6
    kf.predict(1.45)
    assert kf.update(1.5, [2.9 * np.sqrt(s), 0.0, 0.0])  # 2.9 sigma < 3 sigma gate
    assert not kf.update(1.55, [20.0 * np.sqrt(s), 0.0, 0.0])
    assert kf.stats.rejected_gate == 1
