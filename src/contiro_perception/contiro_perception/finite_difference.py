"""Filtered finite difference: the naive obstacle-velocity baseline (paper Table 3 comparison).

Velocity from the difference of consecutive accepted measurements, passed through a first-order
low-pass filter of cut-off ``cutoff_hz``::

    v_raw = (z_k - z_{k-1}) / (t_k - t_{k-1})
    v_k   = v_{k-1} + a (v_raw - v_{k-1}),     a = 1 - exp(-2 pi f_c (t_k - t_{k-1}))

The filter coefficient is the exact (zero-order-hold) discretisation of ``v' = 2 pi f_c (v_raw -
v)`` over the actual interval, so irregular sampling and dropouts are handled consistently (a
long gap gives ``a -> 1``: the new difference, taken over the whole gap, is trusted). The position
estimate is the latest measurement; between measurements it is extrapolated with eq. (9).

The paper does not say how the APF-MPC baseline estimates the obstacle velocity; this estimator
stands in for "no observer" in the comparison. Covariance: residual statistics
(:class:`~contiro_perception.obstacle_estimator.ResidualCovariance`) plus white-acceleration
growth while coasting.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from contiro_perception import kernels
from contiro_perception.obstacle_estimator import (
    BaseObstacleEstimator,
    FloatArray,
    ResidualCovariance,
    checked_positive,
    retune_residuals,
)

__all__ = ['FiniteDifferenceObstacleEstimator', 'low_pass_coefficient']


def low_pass_coefficient(cutoff_hz: float, dt_s: float) -> float:
    """``1 - exp(-2 pi f_c dt)``: first-order low-pass gain for a step ``dt_s`` >= 0."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


class FiniteDifferenceObstacleEstimator(BaseObstacleEstimator):
    """Low-pass filtered finite difference of the measured obstacle position.

    ``cutoff_hz`` (> 0) is the low-pass cut-off; ``residual_tau_s`` and
    ``velocity_std_floor_m_s`` configure the residual covariance. Other keyword arguments: see
    :class:`~contiro_perception.obstacle_estimator.BaseObstacleEstimator`.
    """

    def __init__(
        self,
        *,
        cutoff_hz: float = 0.3,
        residual_tau_s: float = 0.5,
        velocity_std_floor_m_s: float = 1e-4,
        **base: Any,
    ) -> None:
        super().__init__(**base)
        fc = float(cutoff_hz)
        if not math.isfinite(fc) or fc <= 0.0:
            raise ValueError(f'cutoff_hz must be finite and > 0, got {cutoff_hz!r}')
        self.cutoff_hz = fc
        self._residuals = ResidualCovariance(
            tau_s=residual_tau_s,
            initial_velocity_std_m_s=self.initial_velocity_std_m_s,
            velocity_std_floor_m_s=velocity_std_floor_m_s,
        )
        self._res_new = np.zeros((4, 3))

    def tunable(self) -> tuple[str, ...]:
        return (*super().tunable(), 'cutoff_hz', 'residual_tau_s', 'velocity_std_floor_m_s')

    def _check_tuning(self, params: dict[str, Any]) -> dict[str, Any]:
        out = super()._check_tuning(params)
        for name in ('cutoff_hz', 'residual_tau_s', 'velocity_std_floor_m_s'):
            if name in params:
                out[name] = checked_positive(params[name], name)
        return out

    def _apply_tuning(self, checked: dict[str, Any]) -> None:
        super()._apply_tuning(checked)
        if 'cutoff_hz' in checked:
            self.cutoff_hz = checked['cutoff_hz']
        retune_residuals(self._residuals, checked)

    def _initialise(
        self, t_s: float, position_m: FloatArray, velocity_m_s: FloatArray, variance_m2: FloatArray
    ) -> None:
        del t_s
        self._x = np.concatenate([position_m, velocity_m_s])
        self._residuals.reset(velocity_m_s, variance_m2)
        self._cov = self._residuals.covariance()

    def _correct(
        self,
        dt_s: float,
        position_m: FloatArray,
        variance_m2: FloatArray,
        x_prior: FloatArray,
        cov_prior: FloatArray,
    ) -> None:
        del cov_prior
        v_raw = (position_m - self._x[0:3]) / dt_s
        a = low_pass_coefficient(self.cutoff_hz, dt_s)
        v = self._x[3:6] + a * (v_raw - self._x[3:6])
        self._residuals.update(dt_s, position_m - x_prior[0:3], v, variance_m2)
        self._x = np.concatenate([position_m, v])
        self._cov = self._residuals.covariance()

    def _update_compiled(
        self, dt_s: float, dt_prior_s: float, position_m: FloatArray, variance_m2: FloatArray
    ) -> int:
        res = self._residuals
        code, _d2 = kernels.fd_obstacle_update(
            self._x,
            self._cov,
            position_m,
            variance_m2,
            dt_s,
            dt_prior_s,
            self.accel_psd_m2_s3,
            self.gate_chi2,
            self.cutoff_hz,
            res.packed,
            res.tau_s,
            res.velocity_std_floor_m_s,
            self._scratch_x,
            self._scratch_cov,
            self._work,
            self._res_new,
        )
        return int(code)

    def _save_extra(self) -> Any:
        return self._residuals.copy_state()

    def _restore_extra(self, saved: Any) -> None:
        self._residuals.restore_state(saved)
