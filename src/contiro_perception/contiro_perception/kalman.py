"""Constant-velocity Kalman filter: the "Gaussian observer" of the GO-MPC baseline (paper Sec. 1).

State ``x = [w, V]`` (6,) with the transition of paper eq. (9) over the actual (variable)
interval ``T = dt`` and ``xi`` modelled as continuous white acceleration of PSD ``q``
(``accel_psd_m2_s3``), which gives the exact discrete process noise
``Q = q [[T^3/3 I, T^2/2 I], [T^2/2 I, T I]]`` (propagating over two sub-intervals equals
propagating over their sum, so coasting and irregular sampling are consistent). The measurement
is the obstacle centre, ``z = w + n``, ``n ~ N(0, diag(variance_m2))``.

Gating: the squared Mahalanobis distance ``nu^T S^-1 nu`` of the innovation ``nu = z - w_prior``
with ``S = P_pp + R`` is compared to ``gate_chi2`` (default chi^2_3(0.9999) = 21.1). The update
uses the Joseph form ``P = (I - K H) P (I - K H)^T + K R K^T``, which stays symmetric positive
definite in floating point. Coasting: the covariance grows as ``F P F^T + Q`` (base class).

Tuning rule: ``q ~ (expected |xi|)^2 * correlation time``. The filter's own steady-state
velocity variance is, in the continuous-time approximation with measurement-noise density
``r = R h`` (period ``h``), ``P_vv = sqrt(2) q^(3/4) r^(1/4)`` (``P_pp = sqrt(2) q^(1/4)
r^(3/4)``): for the defaults, ``q = 3e-5``, ``R = 3e-6 m^2``, ``h = 62.5 ms``, that is
sigma_v = 3.5 mm/s, which is what the filter reports. ``q`` trades the speed of following a
manoeuvre against steady-state jitter.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from contiro_perception import kernels
from contiro_perception.obstacle_estimator import BaseObstacleEstimator, FloatArray

__all__ = ['KalmanObstacleEstimator']


class KalmanObstacleEstimator(BaseObstacleEstimator):
    """Constant-velocity Kalman filter with white-acceleration process noise (GO-MPC observer).

    Keyword arguments: see :class:`~contiro_perception.obstacle_estimator.BaseObstacleEstimator`
    (``accel_psd_m2_s3`` is the filter's process noise ``q``; ``initial_velocity_std_m_s`` its
    initial velocity standard deviation). The initial position variance is the first
    measurement's variance.
    """

    def __init__(self, **base: Any) -> None:
        base.setdefault('accel_psd_m2_s3', 3e-5)
        base.setdefault('initial_velocity_std_m_s', 0.05)
        super().__init__(**base)

    def _initialise(
        self, t_s: float, position_m: FloatArray, velocity_m_s: FloatArray, variance_m2: FloatArray
    ) -> None:
        del t_s
        self._x = np.concatenate([position_m, velocity_m_s])
        self._cov = np.diag(
            np.concatenate([variance_m2, np.full(3, self.initial_velocity_std_m_s**2)])
        )

    def _correct(
        self,
        dt_s: float,
        position_m: FloatArray,
        variance_m2: FloatArray,
        x_prior: FloatArray,
        cov_prior: FloatArray,
    ) -> None:
        del dt_s
        r = np.diag(variance_m2)
        h = np.zeros((3, 6))
        h[:, 0:3] = np.eye(3)
        s = cov_prior[0:3, 0:3] + r
        # K = P H^T S^-1 (S symmetric positive definite).
        k = np.linalg.solve(s, cov_prior[0:3, :]).T
        nu = position_m - x_prior[0:3]
        self._x = x_prior + k @ nu
        a = np.eye(6) - k @ h
        p = a @ cov_prior @ a.T + k @ r @ k.T
        self._cov = 0.5 * (p + p.T)

    def _update_compiled(
        self, dt_s: float, dt_prior_s: float, position_m: FloatArray, variance_m2: FloatArray
    ) -> int:
        del dt_s
        code, _d2 = kernels.kalman_update(
            self._x,
            self._cov,
            position_m,
            variance_m2,
            dt_prior_s,
            self.accel_psd_m2_s3,
            self.gate_chi2,
            self._scratch_x,
            self._scratch_cov,
            self._work,
        )
        return int(code)
