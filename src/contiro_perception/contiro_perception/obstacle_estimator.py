"""Common interface and shared machinery of the obstacle-state estimators (paper Sec. 2.2, 2.4).

Every estimator tracks one obstacle centre ``w`` (3,) [m] and its velocity ``V`` (3,) [m/s] in
the world frame with the constant-velocity motion model of paper eq. (9)::

    w(k+1) = w(k) + T V(k),    V(k+1) = V(k) + T xi(k)

where the velocity variation ``xi`` is unknown (white acceleration for the covariance model,
bounded by ``L`` for the super-twisting observer). Three implementations share this module:

* :class:`contiro_perception.super_twisting.SuperTwistingObstacleEstimator` (STO, the paper's
  observer),
* :class:`contiro_perception.kalman.KalmanObstacleEstimator` (the "Gaussian observer" of GO-MPC),
* :class:`contiro_perception.finite_difference.FiniteDifferenceObstacleEstimator` (filtered
  finite difference, the naive baseline).

Time handling. The estimator keeps an *anchor* (state and 6x6 covariance at the time of the last
accepted measurement). ``predict(t_s)`` only moves the *query time*; ``state`` is the anchor
extrapolated to the query time with eq. (9) (``xi = 0``) and its covariance grown by the
white-acceleration model, so the result does not depend on how often ``predict`` is called and
the covariance keeps growing while measurements stop (coasting, up to ``max_coast_s``).
``update`` always propagates from the anchor over the full interval since the last accepted
measurement, which is what makes the discretisations aware of the (irregular) sampling interval.

Input hygiene (never produces non-finite output): ``update`` returns ``False`` and counts the
measurement in :class:`EstimatorStats` when the stamp or the data are non-finite, the variance is
not positive, the stamp is not newer than the last accepted one (stale/out of order), or the
measurement fails the Mahalanobis gate. After ``max_consecutive_rejections`` gate rejections in a
row the track is re-initialised (the obstacle manoeuvred or was lost; a gate that never re-opens
would lock the estimator out forever) on the least-squares line through the rejected run:
position at the newest one, velocity = the line's slope. The measurement that triggers this is
counted in ``rejected_gate`` and ``reinitialised`` and ``update`` returns ``True``. Wrong
*shapes* are programming errors and raise ``ValueError``.

Compiled steps. With ``compiled=True`` (the default) the prior, the gate, the correction and the
extrapolation of ``state`` run as numba kernels (:mod:`contiro_perception.kernels`) on
preallocated arrays; ``compiled=False`` runs the readable numpy code below, which is the
oracle the kernels are tested against (``test/contiro_perception/test_kernels.py``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_perception import kernels

FloatArray = NDArray[np.float64]

EstimatorKind = Literal['super_twisting', 'kalman', 'finite_difference']

CHI2_3DOF_99_99 = 21.107513
"""chi^2 quantile with 3 degrees of freedom at probability 0.9999 (default gate)."""

__all__ = [
    'CHI2_3DOF_99_99',
    'BaseObstacleEstimator',
    'EstimatorKind',
    'EstimatorState',
    'EstimatorStats',
    'ObstacleEstimator',
    'ResidualCovariance',
    'checked_positive',
    'constant_velocity_covariance',
    'constant_velocity_transition',
    'make_estimator',
    'retune_residuals',
    'velocities_at',
    'white_acceleration_noise',
]


class EstimatorState(NamedTuple):
    """Estimate at the query time: unpacks as ``position, velocity, position_cov, velocity_cov``.

    ``position_m`` (3,) [m], ``velocity_m_s`` (3,) [m/s], ``position_cov_m2`` (3, 3) [m^2],
    ``velocity_cov_m2_s2`` (3, 3) [m^2/s^2]. All finite; the covariances are symmetric positive
    semi-definite.
    """

    position_m: FloatArray
    velocity_m_s: FloatArray
    position_cov_m2: FloatArray
    velocity_cov_m2_s2: FloatArray


@dataclass
class EstimatorStats:
    """Counters of what happened to the measurements offered to ``update``."""

    accepted: int = 0
    rejected_nonfinite: int = 0
    rejected_stale: int = 0
    rejected_gate: int = 0
    reinitialised: int = 0

    @property
    def rejected(self) -> int:
        """Total number of rejected measurements."""
        return self.rejected_nonfinite + self.rejected_stale + self.rejected_gate


@runtime_checkable
class ObstacleEstimator(Protocol):
    """What the observer node and the planners use (all estimators implement it)."""

    stats: EstimatorStats

    def update(
        self, t_s: float, position_m: ArrayLike, variance_m2: ArrayLike | None = None
    ) -> bool:
        """Offer a measurement of the obstacle centre; ``True`` if it was used."""
        ...

    def predict(self, t_s: float) -> None:
        """Move the query time to ``t_s`` (coast; no measurement)."""
        ...

    @property
    def state(self) -> EstimatorState:
        """Estimate at the query time."""
        ...

    def predict_ahead(self, horizon_times_s: ArrayLike) -> FloatArray:
        """Positions (H, 3) at ``query time + horizon_times_s`` (paper eq. (9), xi = 0)."""
        ...

    def predict_ahead_covariance(self, horizon_times_s: ArrayLike) -> FloatArray:
        """Position covariances (H, 3, 3) matching ``predict_ahead``."""
        ...

    @property
    def t_s(self) -> float:
        """Query time [s] that ``state`` refers to."""
        ...

    @property
    def time_since_update_s(self) -> float:
        """Time [s] since the last accepted measurement, at the query time."""
        ...


def constant_velocity_transition(dt_s: float) -> FloatArray:
    """6x6 transition of paper eq. (9) with ``xi = 0``: ``[[I, dt I], [0, I]]``."""
    f = np.eye(6)
    f[0:3, 3:6] = dt_s * np.eye(3)
    return f


def white_acceleration_noise(dt_s: float, accel_psd_m2_s3: float) -> FloatArray:
    """6x6 process noise of eq. (9) with continuous white acceleration ``xi`` of PSD ``q``.

    ``Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]`` (exact discretisation, so propagating
    over ``a`` then ``b`` equals propagating over ``a + b``).
    """
    q = float(accel_psd_m2_s3)
    blk = q * np.array([[dt_s**3 / 3.0, dt_s**2 / 2.0], [dt_s**2 / 2.0, dt_s]])
    out: FloatArray = np.kron(blk, np.eye(3)).astype(np.float64)
    return out


def constant_velocity_covariance(
    cov6: FloatArray, dt_s: float, accel_psd_m2_s3: float
) -> FloatArray:
    """Propagate a 6x6 covariance over ``dt_s`` >= 0: ``F P F^T + Q`` (symmetrised)."""
    f = constant_velocity_transition(dt_s)
    p = f @ cov6 @ f.T + white_acceleration_noise(dt_s, accel_psd_m2_s3)
    out: FloatArray = 0.5 * (p + p.T)
    return out


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f'{name} must be finite and > 0, got {value!r}')
    return v


def _non_negative(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
    return v


def checked_positive(value: Any, name: str) -> float:
    """``value`` as a float, ``ValueError`` unless finite and > 0 (for the ``retune`` checks)."""
    return _positive(value, name)


def retune_residuals(residuals: ResidualCovariance, checked: dict[str, Any]) -> None:
    """Apply the checked ``residual_tau_s`` / ``velocity_std_floor_m_s`` /
    ``initial_velocity_std_m_s`` of a ``retune`` to an estimator's residual covariance."""
    if 'residual_tau_s' in checked:
        residuals.tau_s = checked['residual_tau_s']
    if 'velocity_std_floor_m_s' in checked:
        residuals.velocity_std_floor_m_s = checked['velocity_std_floor_m_s']
    if 'initial_velocity_std_m_s' in checked:
        residuals.initial_velocity_std_m_s = checked['initial_velocity_std_m_s']


def _vector3(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f'{name} must have shape (3,), got {arr.shape}')
    return arr


class BaseObstacleEstimator(ABC):
    """Shared gating, input hygiene, coasting and eq. (9) prediction (see the module docstring).

    Parameters (all SI):

    * ``accel_psd_m2_s3`` -- PSD ``q`` of the white acceleration used to grow the covariance while
      coasting (and, for the Kalman filter, as its process noise).
    * ``default_variance_m2`` -- per-axis measurement variance used when ``update`` gets
      ``variance_m2=None``. Default ``(0.003 m)^2 / 3``: the HC-SR04's +-3 mm read as a uniform
      error (paper Sec. 3.1).
    * ``initial_velocity_m_s`` -- velocity assumed at the first measurement (default 0).
    * ``initial_velocity_std_m_s`` -- its standard deviation (covariance at initialisation).
    * ``gate_chi2`` -- squared Mahalanobis distance above which a measurement is rejected.
    * ``max_consecutive_rejections`` -- re-initialise after this many gate rejections in a row.
    * ``max_coast_s`` -- extrapolation (state and covariance growth) stops after this long
      without a measurement, so the output stays finite for any clock value; a planner should
      drop the obstacle long before (see ``time_since_update_s``).
    * ``compiled`` -- run the numba kernels (default) instead of the numpy oracle.

    Before the first measurement ``state`` is zero with unit covariance (check ``initialised``).
    """

    def __init__(
        self,
        *,
        accel_psd_m2_s3: float = 1e-4,
        default_variance_m2: float = 0.003**2 / 3.0,
        initial_velocity_m_s: ArrayLike | None = None,
        initial_velocity_std_m_s: float = 0.1,
        gate_chi2: float = CHI2_3DOF_99_99,
        max_consecutive_rejections: int = 8,
        max_coast_s: float = 3600.0,
        compiled: bool = True,
    ) -> None:
        self.compiled = bool(compiled)
        self.max_coast_s = _positive(max_coast_s, 'max_coast_s')
        self.accel_psd_m2_s3 = _non_negative(accel_psd_m2_s3, 'accel_psd_m2_s3')
        self.default_variance_m2 = _positive(default_variance_m2, 'default_variance_m2')
        v0 = np.zeros(3) if initial_velocity_m_s is None else initial_velocity_m_s
        self.initial_velocity_m_s = _vector3(v0, 'initial_velocity_m_s')
        if not np.all(np.isfinite(self.initial_velocity_m_s)):
            raise ValueError('initial_velocity_m_s must be finite')
        self.initial_velocity_std_m_s = _positive(
            initial_velocity_std_m_s, 'initial_velocity_std_m_s'
        )
        self.gate_chi2 = _positive(gate_chi2, 'gate_chi2')
        if int(max_consecutive_rejections) < 1:
            raise ValueError(
                f'max_consecutive_rejections must be >= 1, got {max_consecutive_rejections!r}'
            )
        self.max_consecutive_rejections = int(max_consecutive_rejections)
        self.stats = EstimatorStats()
        self._initialised = False
        self._t_anchor_s = 0.0
        self._t_query_s = 0.0
        self._x = np.zeros(6)
        self._cov = np.eye(6)
        self._consecutive_rejections = 0
        self._rejected_run: list[tuple[float, FloatArray]] = []
        # Scratch of the compiled steps (prior and new state, the 3x3 solve), reused each call.
        self._scratch_x = np.zeros((2, 6))
        self._scratch_cov = np.zeros((2, 6, 6))
        self._work = np.zeros((3, 10))
        self._default_variance = np.full(3, self.default_variance_m2)

    # ------------------------------------------------------------------ live tuning
    def tunable(self) -> tuple[str, ...]:
        """Names :meth:`retune` accepts (the keyword arguments that are tuning, not structure)."""
        return (
            'gate_chi2',
            'max_consecutive_rejections',
            'initial_velocity_std_m_s',
            'max_coast_s',
            'accel_psd_m2_s3',
            'default_variance_m2',
        )

    def retune(self, **params: Any) -> None:
        """Change tuning while the estimator runs; the state, its covariance and the counters
        are kept, and the next ``update`` / ``state_into`` use the new values.

        All values are checked before any is applied (``ValueError`` for a bad value,
        ``TypeError`` for a name not in :meth:`tunable`), so a refused change leaves the
        estimator as it was. Arrays the compiled steps read are refilled in place.
        """
        unknown = sorted(set(params) - set(self.tunable()))
        if unknown:
            raise TypeError(f'{type(self).__name__} cannot retune {", ".join(unknown)}')
        self._apply_tuning(self._check_tuning(params))

    def _check_tuning(self, params: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, value in params.items():
            if name == 'max_consecutive_rejections':
                if isinstance(value, bool) or int(value) != value or int(value) < 1:
                    raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
                out[name] = int(value)
            elif name == 'accel_psd_m2_s3':
                out[name] = _non_negative(value, name)
            elif name in (
                'gate_chi2',
                'initial_velocity_std_m_s',
                'max_coast_s',
                'default_variance_m2',
            ):
                out[name] = _positive(value, name)
        return out

    def _apply_tuning(self, checked: dict[str, Any]) -> None:
        for name, value in checked.items():
            if name == 'default_variance_m2':
                self.default_variance_m2 = value
                self._default_variance[:] = value
            elif name in BaseObstacleEstimator.tunable(self):
                setattr(self, name, value)

    # ------------------------------------------------------------------ public API
    @property
    def initialised(self) -> bool:
        """``True`` once a first measurement has been accepted."""
        return self._initialised

    @property
    def t_s(self) -> float:
        """Query time [s] the ``state`` refers to."""
        return self._t_query_s

    @property
    def last_update_s(self) -> float:
        """Stamp [s] of the last accepted measurement (the anchor)."""
        return self._t_anchor_s

    @property
    def time_since_update_s(self) -> float:
        """How long the estimator has been coasting at the query time [s]."""
        return self._t_query_s - self._t_anchor_s

    def reset(
        self,
        t_s: float,
        position_m: ArrayLike,
        velocity_m_s: ArrayLike | None = None,
        variance_m2: ArrayLike | None = None,
    ) -> None:
        """(Re-)initialise on a measurement; ``velocity_m_s`` defaults to the initial velocity.

        Raises ``ValueError`` for non-finite or wrongly shaped input (the caller asked for it
        explicitly, so there is nothing to reject quietly).
        """
        t = float(t_s)
        p = _vector3(position_m, 'position_m')
        v = (
            self.initial_velocity_m_s.copy()
            if velocity_m_s is None
            else _vector3(velocity_m_s, 'velocity_m_s')
        )
        r = self._variance(variance_m2)
        if not (math.isfinite(t) and np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            raise ValueError('reset needs finite t_s, position_m and velocity_m_s')
        if r is None:
            raise ValueError('variance_m2 must be finite and > 0')
        self._initialise(t, p, v, r)
        self._t_anchor_s = t
        self._t_query_s = t
        self._initialised = True
        self._consecutive_rejections = 0
        self._rejected_run = []

    def update(
        self, t_s: float, position_m: ArrayLike, variance_m2: ArrayLike | None = None
    ) -> bool:
        """Offer a measurement ``position_m`` (3,) [m] stamped ``t_s`` [s].

        ``variance_m2`` (3,) is the per-axis measurement variance [m^2] (``None``: the default).
        Returns ``True`` when the measurement was accepted (used or re-initialised on),
        ``False`` when rejected (see the module docstring; every rejection is counted).
        """
        p = _vector3(position_m, 'position_m')
        t = float(t_s)
        r = self._variance(variance_m2)
        finite = kernels.all_finite(p) if self.compiled else np.all(np.isfinite(p))
        if not math.isfinite(t) or not finite or r is None:
            self.stats.rejected_nonfinite += 1
            return False
        if not self._initialised:
            self.reset(t, p, None, r)
            self.stats.accepted += 1
            return True
        if t <= self._t_anchor_s:
            self.stats.rejected_stale += 1
            return False
        dt = t - self._t_anchor_s
        if self.compiled:
            code = self._update_compiled(dt, min(dt, self.max_coast_s), p, r)
            if code == kernels.REJECTED_GATE:
                return self._gate_rejected(t, p, r)
            if code == kernels.REJECTED_NONFINITE:
                self.stats.rejected_nonfinite += 1
                return False
            return self._accepted(t)
        x_prior, cov_prior = self._prior(dt)
        innovation = p - x_prior[0:3]
        s = cov_prior[0:3, 0:3] + np.diag(r)
        try:
            d2 = float(innovation @ np.linalg.solve(s, innovation))
        except np.linalg.LinAlgError:
            d2 = math.inf
        if not math.isfinite(d2) or d2 > self.gate_chi2:
            return self._gate_rejected(t, p, r)
        saved = (self._x.copy(), self._cov.copy(), self._save_extra())
        with np.errstate(over='ignore', invalid='ignore'):  # overflow -> caught just below
            self._correct(dt, p, r, x_prior, cov_prior)
        if not (np.all(np.isfinite(self._x)) and np.all(np.isfinite(self._cov))):
            self._x, self._cov = saved[0], saved[1]
            self._restore_extra(saved[2])
            self.stats.rejected_nonfinite += 1
            return False
        return self._accepted(t)

    def _accepted(self, t: float) -> bool:
        self._t_anchor_s = t
        self._t_query_s = max(self._t_query_s, t)
        self._consecutive_rejections = 0
        if self._rejected_run:
            self._rejected_run = []
        self.stats.accepted += 1
        return True

    def _gate_rejected(self, t: float, p: FloatArray, r: FloatArray) -> bool:
        self.stats.rejected_gate += 1
        self._consecutive_rejections += 1
        self._rejected_run.append((t, p.copy()))
        if self._consecutive_rejections >= self.max_consecutive_rejections:
            # Track lost (manoeuvre or a new object): restart on the run of rejected
            # measurements, which agree with each other: least-squares line through them.
            ts = np.array([tk for tk, _ in self._rejected_run])
            zs = np.stack([zk for _, zk in self._rejected_run])
            tc = ts - ts[-1]
            a = np.stack([np.ones_like(tc), tc], axis=1)
            coef, *_ = np.linalg.lstsq(a, zs, rcond=None)
            pos, vel = coef[0], coef[1]
            if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
                pos, vel = p, self.initial_velocity_m_s.copy()
            self.reset(t, pos, vel, r)
            self.stats.reinitialised += 1
            return True
        return False

    def predict(self, t_s: float) -> None:
        """Coast: move the query time to ``t_s`` [s] (no measurement).

        Times before the last accepted measurement evaluate the estimate at that measurement
        (the estimator never runs backwards). Raises ``ValueError`` for a non-finite ``t_s``.
        """
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f't_s must be finite, got {t_s!r}')
        self._t_query_s = max(t, self._t_anchor_s)

    @property
    def state(self) -> EstimatorState:
        """Estimate at the query time (anchor extrapolated with eq. (9), covariance grown)."""
        x, cov = self._extrapolate(self.time_since_update_s)
        return EstimatorState(
            position_m=x[0:3].copy(),
            velocity_m_s=x[3:6].copy(),
            position_cov_m2=cov[0:3, 0:3].copy(),
            velocity_cov_m2_s2=cov[3:6, 3:6].copy(),
        )

    def state_into(self, x_out: FloatArray, cov_out: FloatArray) -> None:
        """Write ``[position, velocity]`` (6,) and its 6x6 covariance at the query time into
        the caller's arrays (``state`` without allocating; for the observer node's timer)."""
        dt = min(max(0.0, self.time_since_update_s), self.max_coast_s)
        if dt == 0.0 or not self._initialised:
            x_out[:] = self._x
            cov_out[:] = self._cov
        elif self.compiled:
            kernels.cv_extrapolate(self._x, self._cov, dt, self.accel_psd_m2_s3, x_out, cov_out)
        else:
            x, cov = self._extrapolate(dt)
            x_out[:] = x
            cov_out[:] = cov

    @property
    def covariance(self) -> FloatArray:
        """Joint 6x6 covariance of ``[position, velocity]`` at the query time."""
        return self._extrapolate(self.time_since_update_s)[1]

    def predict_ahead(self, horizon_times_s: ArrayLike) -> FloatArray:
        """Positions (H, 3) [m] at ``t_s + horizon_times_s`` (offsets >= 0 [s], paper eq. (9)).

        With ``xi = 0`` eq. (9) iterated ``k`` times with step ``T`` gives
        ``w(k) = w(0) + k T V(0)``, i.e. ``w(tau) = w + tau V`` for any offset ``tau``.
        """
        tau = self._horizon(horizon_times_s)
        st = self.state
        out: FloatArray = st.position_m[None, :] + tau[:, None] * st.velocity_m_s[None, :]
        return out

    def predict_ahead_covariance(self, horizon_times_s: ArrayLike) -> FloatArray:
        """Position covariances (H, 3, 3) [m^2] matching :meth:`predict_ahead`.

        ``Sigma(tau) = P_pp + tau (P_pv + P_vp) + tau^2 P_vv + q tau^3 / 3`` (the position block
        of the white-acceleration propagation), for the chance constraints of the planner.
        """
        tau = self._horizon(horizon_times_s)[:, None, None]
        cov = self.covariance
        p_pp, p_pv, p_vv = cov[0:3, 0:3], cov[0:3, 3:6], cov[3:6, 3:6]
        out: FloatArray = (
            p_pp[None]
            + tau * (p_pv + p_pv.T)[None]
            + tau**2 * p_vv[None]
            + (self.accel_psd_m2_s3 * tau**3 / 3.0) * np.eye(3)[None]
        )
        return out

    # ------------------------------------------------------------------ helpers
    def _horizon(self, horizon_times_s: ArrayLike) -> FloatArray:
        tau = np.asarray(horizon_times_s, dtype=np.float64)
        if tau.ndim != 1:
            raise ValueError(f'horizon_times_s must be 1-D (H,), got shape {tau.shape}')
        if not np.all(np.isfinite(tau)) or np.any(tau < 0.0) or np.any(tau > self.max_coast_s):
            raise ValueError(f'horizon_times_s must be finite and in [0, {self.max_coast_s}]')
        return tau

    def _variance(self, variance_m2: ArrayLike | None) -> FloatArray | None:
        """Per-axis variance (3,), or ``None`` when it is non-finite or not positive."""
        if variance_m2 is None:
            return self._default_variance
        r = np.asarray(variance_m2, dtype=np.float64)
        if r.shape == ():
            r = np.full(3, float(r))
        if r.shape != (3,):
            raise ValueError(f'variance_m2 must have shape (3,), got {r.shape}')
        if self.compiled:
            return r if kernels.all_positive_finite(r) else None
        if not np.all(np.isfinite(r)) or np.any(r <= 0.0):
            return None
        return r

    def _extrapolate(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Anchor state and covariance extrapolated by ``dt_s`` >= 0 (eq. (9), xi = 0)."""
        dt = min(max(0.0, dt_s), self.max_coast_s)
        if dt == 0.0 or not self._initialised:
            return self._x.copy(), self._cov.copy()
        if self.compiled:
            x_out, cov_out = np.empty(6), np.empty((6, 6))
            kernels.cv_extrapolate(self._x, self._cov, dt, self.accel_psd_m2_s3, x_out, cov_out)
            return x_out, cov_out
        x = constant_velocity_transition(dt) @ self._x
        return x, constant_velocity_covariance(self._cov, dt, self.accel_psd_m2_s3)

    def _prior(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Prior at the next measurement (used for gating); subclasses may override."""
        return self._extrapolate(dt_s)

    def _save_extra(self) -> Any:
        """Subclass state to restore when a correction produced non-finite numbers."""
        return None

    def _update_compiled(
        self, dt_s: float, dt_prior_s: float, position_m: FloatArray, variance_m2: FloatArray
    ) -> int:
        """Prior, gate and correction by a kernel, in place on ``_x``, ``_cov`` (and subclass
        state) when accepted; returns a ``kernels`` code (``ACCEPTED``, ``REJECTED_GATE``,
        ``REJECTED_NONFINITE``). ``dt_prior_s`` is ``dt_s`` capped at ``max_coast_s``."""
        raise NotImplementedError

    def _restore_extra(self, saved: Any) -> None:
        del saved

    @abstractmethod
    def _initialise(
        self, t_s: float, position_m: FloatArray, velocity_m_s: FloatArray, variance_m2: FloatArray
    ) -> None:
        """Set ``self._x`` and ``self._cov`` (and subclass state) from a first measurement."""

    @abstractmethod
    def _correct(
        self,
        dt_s: float,
        position_m: FloatArray,
        variance_m2: FloatArray,
        x_prior: FloatArray,
        cov_prior: FloatArray,
    ) -> None:
        """Fold in a gated measurement taken ``dt_s`` after the anchor; set ``_x``, ``_cov``."""


class ResidualCovariance:
    """Covariance model for estimators that have none of their own (STO, finite difference).

    Per axis, with exponential forgetting of time constant ``tau_s`` (weight
    ``1 - exp(-dt / tau_s)`` per measurement):

    * innovation second moment ``E[nu^2]`` with ``nu = z - w_prior`` (prior residual). Since
      ``E[nu^2] = P_prior + R``, the position variance is taken as ``max(E[nu^2] - R, R)``: the
      prior error variance, but never below the measurement variance (conservative: the
      posterior of a tracking observer is not better than one measurement's noise in general);
    * the spread of the velocity estimate around its own slow mean,
      ``E[(v - mean v)^2]``, started at ``initial_velocity_std^2`` so it is large during the
      transient and settles to the estimate's jitter; floored at ``velocity_std_floor^2``.

    Between measurements the base class grows this (diagonal) covariance with the
    white-acceleration model (coasting). Limitations: a constant velocity *bias* is not visible in
    these statistics, and the covariance is diagonal (no position/velocity correlation).
    """

    def __init__(
        self,
        *,
        tau_s: float = 0.5,
        initial_velocity_std_m_s: float = 0.1,
        velocity_std_floor_m_s: float = 1e-4,
    ) -> None:
        self.tau_s = _positive(tau_s, 'tau_s')
        self.initial_velocity_std_m_s = _positive(
            initial_velocity_std_m_s, 'initial_velocity_std_m_s'
        )
        self.velocity_std_floor_m_s = _positive(velocity_std_floor_m_s, 'velocity_std_floor_m_s')
        # Rows nu2, v_mean, v_var, r in one array: the compiled steps update it in place.
        self.packed = np.zeros((4, 3))

    @property
    def nu2(self) -> FloatArray:
        """Forgetting mean of the squared prior residual (3,) [m^2]."""
        row: FloatArray = self.packed[0]
        return row

    @nu2.setter
    def nu2(self, value: FloatArray) -> None:
        self.packed[0] = value

    @property
    def v_mean(self) -> FloatArray:
        """Slow mean of the velocity estimate (3,) [m/s]."""
        row: FloatArray = self.packed[1]
        return row

    @v_mean.setter
    def v_mean(self, value: FloatArray) -> None:
        self.packed[1] = value

    @property
    def v_var(self) -> FloatArray:
        """Spread of the velocity estimate around ``v_mean`` (3,) [m^2/s^2]."""
        row: FloatArray = self.packed[2]
        return row

    @v_var.setter
    def v_var(self, value: FloatArray) -> None:
        self.packed[2] = value

    @property
    def r(self) -> FloatArray:
        """Latest measurement variance (3,) [m^2]."""
        row: FloatArray = self.packed[3]
        return row

    @r.setter
    def r(self, value: FloatArray) -> None:
        self.packed[3] = value

    def reset(self, velocity_m_s: FloatArray, variance_m2: FloatArray) -> None:
        self.r = variance_m2.copy()
        self.nu2 = 2.0 * variance_m2.copy()
        self.v_mean = velocity_m_s.copy()
        self.v_var = np.full(3, self.initial_velocity_std_m_s**2)

    def update(
        self,
        dt_s: float,
        innovation_m: FloatArray,
        velocity_m_s: FloatArray,
        variance_m2: FloatArray,
    ) -> None:
        w = 1.0 - math.exp(-dt_s / self.tau_s)
        self.r = variance_m2.copy()
        self.nu2 = (1.0 - w) * self.nu2 + w * innovation_m**2
        dv = velocity_m_s - self.v_mean  # a new array: v_mean's row is overwritten next
        self.v_mean = self.v_mean + w * dv
        self.v_var = (1.0 - w) * (self.v_var + w * dv**2)

    def covariance(self) -> FloatArray:
        """Diagonal 6x6 covariance of ``[position, velocity]`` at the anchor."""
        pos = np.maximum(self.nu2 - self.r, self.r)
        vel = np.maximum(self.v_var, self.velocity_std_floor_m_s**2)
        return np.diag(np.concatenate([pos, vel]))

    def copy_state(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        return self.nu2.copy(), self.v_mean.copy(), self.v_var.copy(), self.r.copy()

    def restore_state(self, s: tuple[FloatArray, FloatArray, FloatArray, FloatArray]) -> None:
        self.nu2, self.v_mean, self.v_var, self.r = (a.copy() for a in s)


def make_estimator(kind: EstimatorKind, **params: Any) -> BaseObstacleEstimator:
    """Build an obstacle estimator by name: ``'super_twisting'``, ``'kalman'`` or
    ``'finite_difference'``; ``params`` are the keyword arguments of that class.

    Raises ``ValueError`` for an unknown kind (and ``TypeError`` for unknown parameters).
    """
    if kind == 'super_twisting':
        from contiro_perception.super_twisting import SuperTwistingObstacleEstimator

        return SuperTwistingObstacleEstimator(**params)
    if kind == 'kalman':
        from contiro_perception.kalman import KalmanObstacleEstimator

        return KalmanObstacleEstimator(**params)
    if kind == 'finite_difference':
        from contiro_perception.finite_difference import FiniteDifferenceObstacleEstimator

        return FiniteDifferenceObstacleEstimator(**params)
    raise ValueError(
        f"unknown estimator kind {kind!r}; expected 'super_twisting', 'kalman' or "
        "'finite_difference'"
    )


def velocities_at(
    estimator: ObstacleEstimator,
    sample_times_s: FloatArray,
    positions_m: FloatArray,
    query_times_s: FloatArray,
) -> FloatArray:
    """Feed a recorded stream (sample times (N,) [s], positions (N, 3) [m]) to ``estimator``
    and read its velocity (Q, 3) [m/s] at each query time (Q,), as a consumer polling at its own
    rate does: every sample up to a query time is applied before that query."""
    out = np.empty((query_times_s.size, 3))
    j = 0
    for i, t in enumerate(query_times_s):
        while j < sample_times_s.size and sample_times_s[j] <= t + 1e-12:
            estimator.update(float(sample_times_s[j]), positions_m[j])
            j += 1
        estimator.predict(float(t))
        out[i] = estimator.state.velocity_m_s
    return out


def estimator_tuning(kind: EstimatorKind, p: Mapping[str, Any], static: bool) -> dict[str, Any]:
    """Keyword arguments of ``make_estimator(kind, ...)`` for a static or dynamic obstacle,
    from observer parameters ``p`` (config/observer.yaml's names, flattened: ``gate_chi2``,
    ``super_twisting.lipschitz_bound_m_s2``, ``camera.noise_m``, ...). The tuning part, which
    ``retune`` accepts too; the observer node and the ROS-free pipeline both build from it."""
    common: dict[str, Any] = {
        'gate_chi2': p['gate_chi2'],
        'max_consecutive_rejections': p['max_consecutive_rejections'],
        'initial_velocity_std_m_s': p['initial_velocity_std_m_s'],
        'max_coast_s': p['max_coast_s'],
        'default_variance_m2': float(p['camera.noise_m']) ** 2,
    }
    prefix = 'static_' if static else ''
    if kind == 'kalman':
        common['accel_psd_m2_s3'] = p[f'kalman.{prefix}accel_psd_m2_s3']
    else:
        common['accel_psd_m2_s3'] = p['coast_accel_psd_m2_s3']
        common['residual_tau_s'] = p['residual_tau_s']
        common['velocity_std_floor_m_s'] = p['velocity_std_floor_m_s']
        if kind == 'super_twisting':
            common['lipschitz_bound_m_s2'] = p[f'super_twisting.{prefix}lipschitz_bound_m_s2']
        else:
            common['cutoff_hz'] = p[f'finite_difference.{prefix}cutoff_hz']
    return common
