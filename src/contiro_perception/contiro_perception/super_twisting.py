"""Super-twisting observer (STO): Levant's first-order robust exact differentiator, discretised.

Paper Sec. 2.4: the STO is "a type of second-order sliding mode observer" used to estimate the
dynamic obstacle's position and velocity (and the arm's own state). For the obstacle the plant is
paper eq. (9), ``w' = V, V' = xi`` with unknown bounded ``|xi| <= L``; the super-twisting
observer of Davila, Fridman & Levant (IEEE TAC 2005) for ``x1' = x2, x2' = f + xi`` with the
nominal ``f = 0`` is then exactly Levant's (Automatica 1998) first-order differentiator
of the measured position ``f(t)`` (per axis, elementwise)::

    e   = z0 - f
    z0' = -lambda1 |e|^(1/2) sign(e) + z1
    z1' = -lambda2 sign(e)

``z0`` estimates ``f`` (position), ``z1`` its derivative (velocity). It converges in finite time
when ``|f''| <= L``.

Gain rule (``levant_gains``): ``lambda1 = 1.5 sqrt(L)``, ``lambda2 = 1.1 L`` -- Levant's
recommended first-order parameters (Levant, Automatica 1998 and Int. J. Control 2003; the
``n = 1`` row ``1.1, 1.5`` of the ``L``-normalised gain table), as coded in the Differentiation
Toolbox of Mojallizadeh, Brogliato & Acary (``E_STD.m``/``I_STD.m``:
``lambda1 = sqrt(L)*1.5; lambda2 = L*1.1``). ``L`` is the bound of the signal's second
derivative [m/s^2 for a position]. Accuracy with sampling step ``h`` and bounded noise ``eps``
scales as ``|z1 - f'| = O(L h) + O(sqrt(L eps))`` (Levant 2003), so ``L``
should be a *tight* bound: too large amplifies noise, too small breaks the convergence guarantee
(the observer then lags manoeuvres).

Discretisation (``discretisation='implicit'``, the default). Implicit (backward) Euler with the
set-valued sign (Mojallizadeh, Brogliato & Acary, IJRNC 2021; ``I_STD.m``). Over a step ``h``
from ``(z0, z1)`` to the new sample ``f``, with ``a = h lambda1`` and ``b = f - z0 - h z1`` (the
new sample minus the drift prediction), the implicit equations have the closed-form solution::

    |b| <= h^2 lambda2 :  z0+ = f,           z1+ = z1 + b / h           (sliding: e+ = 0)
    b  >  h^2 lambda2 :   s = root of s^2 + a s - (b - h^2 lambda2) = 0,
                          z0+ = f - s^2,     z1+ = z1 + h lambda2
    b  < -h^2 lambda2 :   s = root of s^2 + a s - (-b - h^2 lambda2) = 0,
                          z0+ = f + s^2,     z1+ = z1 - h lambda2

(``s = sqrt|e+| >= 0``; the root is evaluated as ``2c / (a + sqrt(a^2 + 4c))`` without
cancellation). It is stable for *every* ``h`` and reaches ``e+ = 0`` exactly instead of
switching the sign every step, so it has no numerical chattering even at the sonar's 60-100 ms
steps or after a dropout of a second. The explicit forward-Euler form (``'explicit'``, for
comparison) evaluates the injection at the drift prediction,
``z0+ = z0 + h z1 - h lambda1 |e|^(1/2) sign(e)``, ``z1+ = z1 - h lambda2 sign(e)`` with
``e = z0 + h z1 - f``; it chatters with amplitude ``~h lambda2`` in ``z1`` and overshoots
``e`` when ``sqrt|e| < h lambda1``.

Variable sampling: ``h`` is the actual interval since the last accepted sample (irregular, with
dropouts). Predict-only steps (coast) integrate ``z0' = z1, z1' = 0`` (eq. (9) with ``xi = 0``)
and leave ``z1`` unchanged.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from contiro_perception import kernels
from contiro_perception.obstacle_estimator import (
    BaseObstacleEstimator,
    FloatArray,
    ResidualCovariance,
    checked_positive,
    retune_residuals,
)

Discretisation = Literal['implicit', 'explicit']

__all__ = [
    'Discretisation',
    'SuperTwistingDifferentiator',
    'SuperTwistingObstacleEstimator',
    'levant_gains',
    'sto_step_explicit',
    'sto_step_implicit',
]


def levant_gains(lipschitz_bound: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Levant's first-order gains ``(lambda1, lambda2) = (1.5 sqrt(L), 1.1 L)``, elementwise.

    ``L`` (``lipschitz_bound``) bounds ``|f''|`` of the differentiated signal (for a position:
    the acceleration [m/s^2]); ``lambda1`` has units sqrt(m)/s, ``lambda2`` m/s^2. Raises
    ``ValueError`` unless every ``L`` is finite and > 0.
    """
    lb = np.asarray(lipschitz_bound, dtype=np.float64)
    if not np.all(np.isfinite(lb)) or np.any(lb <= 0.0):
        raise ValueError(f'lipschitz_bound must be finite and > 0, got {lipschitz_bound!r}')
    return 1.5 * np.sqrt(lb), 1.1 * lb


def _check_dt(dt_s: float) -> float:
    h = float(dt_s)
    if not math.isfinite(h) or h <= 0.0:
        raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
    return h


def _positive_root(a: FloatArray, c: FloatArray) -> FloatArray:
    """Non-negative root ``s`` of ``s^2 + a s - c = 0`` for ``a >= 0``, ``c >= 0``."""
    den = a + np.sqrt(a * a + 4.0 * c)
    safe = np.where(den > 0.0, den, 1.0)
    out: FloatArray = np.where(den > 0.0, 2.0 * c / safe, 0.0)
    return out


def sto_step_implicit(
    z0: ArrayLike,
    z1: ArrayLike,
    f: ArrayLike,
    dt_s: float,
    lambda1: ArrayLike,
    lambda2: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """One implicit-Euler step of the super-twisting differentiator (module docstring).

    All arrays broadcast elementwise (any shape); ``dt_s`` > 0 is the interval since the previous
    sample. Returns the new ``(z0, z1)``.
    """
    h = _check_dt(dt_s)
    z0a = np.asarray(z0, dtype=np.float64)
    z1a = np.asarray(z1, dtype=np.float64)
    fa = np.asarray(f, dtype=np.float64)
    l1 = np.asarray(lambda1, dtype=np.float64)
    l2 = np.asarray(lambda2, dtype=np.float64)
    a = h * l1
    b = fa - z0a - h * z1a
    thr = h * h * l2
    s_pos = _positive_root(a, np.maximum(b - thr, 0.0))
    s_neg = _positive_root(a, np.maximum(-b - thr, 0.0))
    above = b > thr
    below = b < -thr
    z0n = np.where(above, fa - s_pos * s_pos, np.where(below, fa + s_neg * s_neg, fa))
    z1n = np.where(above, z1a + h * l2, np.where(below, z1a - h * l2, z1a + b / h))
    return np.asarray(z0n, dtype=np.float64), np.asarray(z1n, dtype=np.float64)


def sto_step_explicit(
    z0: ArrayLike,
    z1: ArrayLike,
    f: ArrayLike,
    dt_s: float,
    lambda1: ArrayLike,
    lambda2: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """One explicit-Euler step (injection at the drift prediction), for comparison only."""
    h = _check_dt(dt_s)
    z0a = np.asarray(z0, dtype=np.float64)
    z1a = np.asarray(z1, dtype=np.float64)
    pred = z0a + h * z1a
    e = pred - np.asarray(f, dtype=np.float64)
    sg = np.sign(e)
    z0n = pred - h * np.asarray(lambda1) * np.sqrt(np.abs(e)) * sg
    z1n = z1a - h * np.asarray(lambda2) * sg
    return np.asarray(z0n, dtype=np.float64), np.asarray(z1n, dtype=np.float64)


class SuperTwistingDifferentiator:
    """Vectorised discrete super-twisting differentiator for a signal of any shape.

    ``lipschitz_bound`` (scalar or broadcastable to ``shape``) is ``L >= |f''|``; gains follow
    :func:`levant_gains`. Call :meth:`reset` once, then :meth:`step` with each new sample and the
    interval since the previous one, and :meth:`coast` for predict-only steps. Each element is an
    independent scalar differentiator (running it on an array equals running it per element).
    """

    def __init__(
        self,
        lipschitz_bound: ArrayLike,
        shape: tuple[int, ...] = (),
        *,
        discretisation: Discretisation = 'implicit',
    ) -> None:
        if discretisation not in ('implicit', 'explicit'):
            raise ValueError(
                f"discretisation must be 'implicit' or 'explicit', got {discretisation!r}"
            )
        self.shape = tuple(int(n) for n in shape)
        l1, l2 = levant_gains(lipschitz_bound)
        self.lambda1: FloatArray = np.broadcast_to(l1, self.shape).copy()
        self.lambda2: FloatArray = np.broadcast_to(l2, self.shape).copy()
        self.discretisation: Discretisation = discretisation
        self.z0: FloatArray = np.zeros(self.shape)
        self.z1: FloatArray = np.zeros(self.shape)

    def _as_shape(self, value: ArrayLike, name: str) -> FloatArray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != self.shape:
            raise ValueError(f'{name} must have shape {self.shape}, got {arr.shape}')
        if not np.all(np.isfinite(arr)):
            raise ValueError(f'{name} must be finite')
        return arr

    def reset(self, f0: ArrayLike, df0: ArrayLike | None = None) -> None:
        """Start at ``z0 = f0`` and ``z1 = df0`` (default 0)."""
        self.z0 = self._as_shape(f0, 'f0').copy()
        self.z1 = np.zeros(self.shape) if df0 is None else self._as_shape(df0, 'df0').copy()

    def step(self, f: ArrayLike, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Fold in the sample ``f`` taken ``dt_s`` > 0 after the previous one; return (z0, z1)."""
        fa = self._as_shape(f, 'f')
        stepper = sto_step_implicit if self.discretisation == 'implicit' else sto_step_explicit
        self.z0, self.z1 = stepper(self.z0, self.z1, fa, dt_s, self.lambda1, self.lambda2)
        return self.z0.copy(), self.z1.copy()

    def coast(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Predict-only step: ``z0 += dt z1`` (eq. (9) with xi = 0), ``z1`` unchanged."""
        h = float(dt_s)
        if not math.isfinite(h) or h < 0.0:
            raise ValueError(f'dt_s must be finite and >= 0, got {dt_s!r}')
        self.z0 = self.z0 + h * self.z1
        return self.z0.copy(), self.z1.copy()


class SuperTwistingObstacleEstimator(BaseObstacleEstimator):
    """Obstacle position/velocity by the super-twisting observer (paper Sec. 2.4), per axis.

    ``lipschitz_bound_m_s2`` is ``L`` (scalar or (3,)): the bound of the obstacle's acceleration
    that the observer is guaranteed to follow (gains by :func:`levant_gains`). The default 0.02
    m/s^2 suits the slider's constant-speed runs with the sonar's +-3 mm noise (noise-limited
    accuracy ``~sqrt(L eps)``; lowest velocity RMSE in the sweep of ``bench/bench_observers.py``);
    raise it (``~1 m/s^2``) when the obstacle manoeuvres, e.g. reverses. Covariance:
    :class:`~contiro_perception.obstacle_estimator.ResidualCovariance` (``residual_tau_s``,
    ``velocity_std_floor_m_s``) plus white-acceleration growth while coasting
    (``accel_psd_m2_s3``). Other keyword arguments: see
    :class:`~contiro_perception.obstacle_estimator.BaseObstacleEstimator`.
    """

    def __init__(
        self,
        *,
        lipschitz_bound_m_s2: ArrayLike = 0.02,
        discretisation: Discretisation = 'implicit',
        residual_tau_s: float = 0.5,
        velocity_std_floor_m_s: float = 1e-4,
        **base: Any,
    ) -> None:
        super().__init__(**base)
        lb = np.asarray(lipschitz_bound_m_s2, dtype=np.float64)
        if lb.shape not in ((), (3,)):
            raise ValueError(f'lipschitz_bound_m_s2 must be a scalar or (3,), got {lb.shape}')
        self._diff = SuperTwistingDifferentiator(lb, (3,), discretisation=discretisation)
        self._residuals = ResidualCovariance(
            tau_s=residual_tau_s,
            initial_velocity_std_m_s=self.initial_velocity_std_m_s,
            velocity_std_floor_m_s=velocity_std_floor_m_s,
        )
        self._res_new = np.zeros((4, 3))
        if discretisation != 'implicit':
            self.compiled = False  # only the implicit step has a kernel

    def tunable(self) -> tuple[str, ...]:
        return (
            *super().tunable(),
            'lipschitz_bound_m_s2',
            'residual_tau_s',
            'velocity_std_floor_m_s',
        )

    def _check_tuning(self, params: dict[str, Any]) -> dict[str, Any]:
        out = super()._check_tuning(params)
        if 'lipschitz_bound_m_s2' in params:
            lb = np.asarray(params['lipschitz_bound_m_s2'], dtype=np.float64)
            if lb.shape not in ((), (3,)):
                raise ValueError(f'lipschitz_bound_m_s2 must be a scalar or (3,), got {lb.shape}')
            out['lipschitz_bound_m_s2'] = levant_gains(lb)  # ValueError unless finite, > 0
        for name in ('residual_tau_s', 'velocity_std_floor_m_s'):
            if name in params:
                out[name] = checked_positive(params[name], name)
        return out

    def _apply_tuning(self, checked: dict[str, Any]) -> None:
        super()._apply_tuning(checked)
        if 'lipschitz_bound_m_s2' in checked:
            l1, l2 = checked['lipschitz_bound_m_s2']
            self._diff.lambda1[:] = l1  # in place: the compiled step reads these arrays
            self._diff.lambda2[:] = l2
        retune_residuals(self._residuals, checked)

    @property
    def differentiator(self) -> SuperTwistingDifferentiator:
        """The underlying per-axis differentiator (its gains ``lambda1``, ``lambda2``).

        Its ``z0``, ``z1`` follow the estimate only on the numpy path (``compiled=False``); the
        compiled step keeps the state in the estimator's own arrays (see ``state``).
        """
        return self._diff

    def _initialise(
        self, t_s: float, position_m: FloatArray, velocity_m_s: FloatArray, variance_m2: FloatArray
    ) -> None:
        del t_s
        self._diff.reset(position_m, velocity_m_s)
        self._residuals.reset(velocity_m_s, variance_m2)
        self._x = np.concatenate([position_m, velocity_m_s])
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
        self._diff.z0 = self._x[0:3].copy()
        self._diff.z1 = self._x[3:6].copy()
        z0, z1 = self._diff.step(position_m, dt_s)
        self._residuals.update(dt_s, position_m - x_prior[0:3], z1, variance_m2)
        self._x = np.concatenate([z0, z1])
        self._cov = self._residuals.covariance()

    def _update_compiled(
        self, dt_s: float, dt_prior_s: float, position_m: FloatArray, variance_m2: FloatArray
    ) -> int:
        if self._diff.discretisation != 'implicit':
            raise NotImplementedError('only the implicit step is compiled; use compiled=False')
        res = self._residuals
        code, _d2 = kernels.sto_obstacle_update(
            self._x,
            self._cov,
            position_m,
            variance_m2,
            dt_s,
            dt_prior_s,
            self.accel_psd_m2_s3,
            self.gate_chi2,
            self._diff.lambda1,
            self._diff.lambda2,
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
