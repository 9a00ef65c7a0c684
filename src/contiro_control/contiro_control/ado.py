"""Adaptive nonlinear disturbance observer (ADO), paper eq. (12)-(15), in a corrected form.

Plant (paper eq. (4)-(8), contract coordinates ``u``): the nominal model of
``contiro_model.dynamics.NominalDynamics`` plus a lumped disturbance ``d`` [N m]

    Q^(u) ddu + N^(u, du) = tau + d,     N^ = F^(u, du) du + E^(u) + psi_f^(u, du),

so ``d = Q^ ddu + N^ - tau`` collects model error (``-X`` of eq. (6)-(7)), external forces and
unmodelled dynamics. (Paper eq. (6) writes ``... = psi - X``; our ``d`` is ``-X``.)

Observer (momentum form of the Chen-type observer of eq. (12)). With the nominal generalized
momentum ``p = Q^ du`` and ``Q^dot = F^ + F^T`` (``Q^dot - 2F^`` is skew), the model gives

    dp/dt = tau + d - beta,    beta(u, du) = E^ + psi_f^ - F^T du.

The estimate and its internal state ``z`` are

    d^ = z + G p,      dz/dt = -G z + G (beta - tau - G p),                        (ADO-1)

which yields, for any ``u(t)``, exactly (no acceleration measurement, no approximation of
``Q^dot``)

    d(d^)/dt = G (d - d^),     so  d(e)/dt = -G e + d(d)/dt,   e = d - d^.            (ADO-2)

For a constant disturbance the error decays as ``exp(-G t)``; for a varying one it stays below
``sup|d(d)/dt| / G``. ``G`` [1/s] is a scalar (``G I``), default ``rig.ado_observer_gain``
(paper: 10). Departure from eq. (12): the printed observer ``E^ = gamma - G M^ g_dot`` with
``gamma_dot = -G E^ + G(eps - C^ g_dot - G^)`` is this observer only when ``M^`` is constant; for
the configuration-dependent ``Q^(u)`` of the continuum arm the term ``-G Q^dot du`` is missing,
which we restore through ``beta`` (the ``-F^T du`` term). Eq. (13) as printed mixes ``E^dot``
and ``E~`` in its middle lines; its correct content is (ADO-2) (with ``E~ = d^ - d`` it reads
``E~dot = -G E~ - d_dot``).

Discretisation. The observer is updated once per control period ``h`` after the new sample,
with the torque actually applied during the period (after tension saturation) and the
trapezoidal average of ``beta`` and ``p`` over the period, by the exact exponential (zero-order
hold) solution of ``dz/dt = -G (z - w)``: ``z+ = a z + (1 - a) w``, ``a = exp(-G h)``. This is
stable for every ``h`` and reproduces (ADO-2) with ``exp(-G h)`` per step.

Adaptive compensation (paper eq. (14)-(15), corrected). The observer leaves a residual
``e = d - d^`` whose size is unknown. The adaptive part is an adaptive switching gain
``phi^ >= 0`` [rad/s^2] acting along the sliding variable ``s`` of the RITSMC: the compensation
torque of eq. (14) becomes

    eps_do = -lambda_a d^ - psi(s) phi^,     psi(s) = kappa Q^ s / |s|   (outside the layer)

(``lambda_a`` in [0, 1] is the paper's compensation coefficient, default 1 = full
compensation, 0 = none: the ablation of issue 15; ``kappa <= 1`` is the discretisation factor
of the reaching law, see ``ritsmc``).
The printed law ``phi^dot = -delta |psi^T E~|`` decreases ``phi^`` for ever (it is not even
sign-definite in the Lyapunov derivative of eq. (17)); the correct gradient law that cancels the
cross term in the Lyapunov function ``V = s^T s / 2 + (phi^ - phi*)^2 / (2 delta)`` is

    phi^dot = delta kappa |s|    while |s| > Phi  (outside the boundary layer),
    phi^dot = -sigma phi^        inside the layer (leakage: phi^ relaxes when the job is done),

with projection onto ``[0, phi_max]``. Projection keeps ``phi^`` bounded whatever the noise and
does not break the Lyapunov inequality (``phi*`` lies inside the interval); the dead zone stops
noise-driven drift inside the layer. See docs/control.md for the stability argument.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model.dynamics import NominalDynamics

FloatArray = NDArray[np.float64]

__all__ = ['AdaptiveSwitchingGain', 'MomentumDisturbanceObserver', 'compensation_torque']


def _vec2(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be a finite (2,) vector, got {value!r}')
    return arr


def _positive_dt(dt_s: float) -> float:
    dt = float(dt_s)
    if not math.isfinite(dt) or dt <= 0.0:
        raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
    return dt


class MomentumDisturbanceObserver:
    """Nonlinear disturbance observer (ADO-1), paper eq. (12)-(13) corrected (module docstring).

    ``gain_per_s`` is the observer gain ``G`` [1/s] (``>= 0``; 0 switches the observer off,
    ``d^ = 0``), default ``rig.ado_observer_gain`` of the model's rig.
    """

    def __init__(self, dynamics: NominalDynamics, gain_per_s: float | None = None) -> None:
        g = dynamics.rig.ado_observer_gain if gain_per_s is None else float(gain_per_s)
        if not math.isfinite(g) or g < 0.0:
            raise ValueError(f'gain_per_s must be finite and >= 0, got {gain_per_s!r}')
        self._dyn = dynamics
        self._gain = g
        self._z = np.zeros(2)
        self._p = np.zeros(2)
        self._beta = np.zeros(2)
        self._estimate = np.zeros(2)
        self._initialised = False

    @property
    def gain_per_s(self) -> float:
        return self._gain

    def set_gain(self, gain_per_s: float) -> None:
        """Change ``G`` [1/s] keeping the current estimate ``d^`` (the auxiliary state is
        shifted so that ``d^ = z + G p`` is continuous: no step in the command)."""
        g = float(gain_per_s)
        if not math.isfinite(g) or g < 0.0:
            raise ValueError(f'gain_per_s must be finite and >= 0, got {gain_per_s!r}')
        self._gain = g
        if self._initialised:
            self._z = self._estimate - g * self._p

    @property
    def estimate(self) -> FloatArray:
        """Current disturbance estimate ``d^`` (2,) [N m] (zero before the first reset)."""
        return self._estimate.copy()

    @property
    def initialised(self) -> bool:
        return self._initialised

    def _momentum_and_beta(self, u: FloatArray, du: FloatArray) -> tuple[FloatArray, FloatArray]:
        q = self._dyn.mass_matrix(u)
        f = self._dyn.coriolis_matrix(u, du)
        p = q @ du
        beta = self._dyn.gravity_vector(u) + self._dyn.elastic_force(u, du) - f.T @ du
        return p, beta

    def reset(self, u: ArrayLike, du: ArrayLike, estimate: ArrayLike | None = None) -> None:
        """Start at the state ``u, du`` with the estimate ``d^`` (default zero) [N m]."""
        uu = _vec2(u, 'u')
        vv = _vec2(du, 'du')
        d0 = np.zeros(2) if estimate is None else _vec2(estimate, 'estimate')
        self._p, self._beta = self._momentum_and_beta(uu, vv)
        self._z = d0 - self._gain * self._p
        self._estimate = d0.copy()
        self._initialised = True

    def update(
        self, u: ArrayLike, du: ArrayLike, tau_applied: ArrayLike, dt_s: float
    ) -> FloatArray:
        """Advance over one period of length ``dt_s`` that ended at the new sample ``u, du``.

        ``tau_applied`` (2,) [N m] is the generalized torque that acted during that period.
        Returns the new estimate ``d^`` (2,). Resets itself at ``u, du`` if never reset.
        """
        uu = _vec2(u, 'u')
        vv = _vec2(du, 'du')
        tau = _vec2(tau_applied, 'tau_applied')
        h = _positive_dt(dt_s)
        if not self._initialised:
            self.reset(uu, vv)
            return self.estimate
        p, beta = self._momentum_and_beta(uu, vv)
        g = self._gain
        w = 0.5 * (self._beta + beta) - tau - g * 0.5 * (self._p + p)
        a = math.exp(-g * h)
        self._z = a * self._z + (1.0 - a) * w
        self._p = p
        self._beta = beta
        self._estimate = self._z + g * p
        return self.estimate


class AdaptiveSwitchingGain:
    """Adaptive switching gain ``phi^`` of paper eq. (14)-(15), corrected (module docstring).

    ``step_delta`` is the adaptation step ``delta`` [1/s^2: phi^ in rad/s^2 grows at
    ``delta kappa |s|`` with ``|s|`` in rad/s], ``leakage_per_s`` the relaxation rate ``sigma``
    [1/s] inside the boundary layer, ``phi_max`` the projection bound [rad/s^2],
    ``phi_initial`` the start value [rad/s^2].
    """

    def __init__(
        self,
        step_delta: float = 20.0,
        leakage_per_s: float = 0.5,
        phi_max: float = 200.0,
        phi_initial: float = 0.0,
    ) -> None:
        for name, value in (
            ('step_delta', step_delta),
            ('leakage_per_s', leakage_per_s),
            ('phi_max', phi_max),
            ('phi_initial', phi_initial),
        ):
            if not math.isfinite(float(value)) or float(value) < 0.0:
                raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
        if phi_initial > phi_max:
            raise ValueError('phi_initial must not exceed phi_max')
        self.step_delta = float(step_delta)
        self.leakage_per_s = float(leakage_per_s)
        self.phi_max = float(phi_max)
        self._phi0 = float(phi_initial)
        self._phi = self._phi0

    @property
    def value(self) -> float:
        """Current ``phi^`` [rad/s^2]."""
        return self._phi

    def retune(self, step_delta: float, leakage_per_s: float, phi_max: float) -> None:
        """New ``delta``, ``sigma`` and ``phi_max`` keeping ``phi^`` (projected on the new
        bound). ValueError for a negative or non-finite value (nothing changed then)."""
        for name, value in (
            ('step_delta', step_delta),
            ('leakage_per_s', leakage_per_s),
            ('phi_max', phi_max),
        ):
            if not math.isfinite(float(value)) or float(value) < 0.0:
                raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
        self.step_delta = float(step_delta)
        self.leakage_per_s = float(leakage_per_s)
        self.phi_max = float(phi_max)
        self._phi0 = min(self._phi0, self.phi_max)
        self._phi = min(self._phi, self.phi_max)

    def reset(self, phi: float | None = None) -> None:
        value = self._phi0 if phi is None else float(phi)
        if not math.isfinite(value) or not 0.0 <= value <= self.phi_max:
            raise ValueError(f'phi must be in [0, phi_max = {self.phi_max}], got {phi!r}')
        self._phi = value

    def update(self, s_norm: float, boundary: float, kappa: float, dt_s: float) -> float:
        """One period: grow by ``delta kappa |s| dt`` outside the layer, else leak; project."""
        h = _positive_dt(dt_s)
        s = float(s_norm)
        if not math.isfinite(s) or s < 0.0:
            raise ValueError(f's_norm must be finite and >= 0, got {s_norm!r}')
        if s > boundary:
            phi = self._phi + h * self.step_delta * kappa * s
        else:
            phi = self._phi * math.exp(-self.leakage_per_s * h)
        self._phi = min(max(phi, 0.0), self.phi_max)
        return self._phi


def compensation_torque(
    d_hat: ArrayLike, phi_hat: float, regressor: ArrayLike, lambda_a: float = 1.0
) -> FloatArray:
    """Compensation torque ``eps_do = -lambda_a d^ - regressor * phi^`` (2,) [N m], eq. (14).

    ``regressor`` is ``psi(s)`` of the module docstring (2,) [N m per rad/s^2].
    """
    d = _vec2(d_hat, 'd_hat')
    r = _vec2(regressor, 'regressor')
    out: FloatArray = -float(lambda_a) * d - r * float(phi_hat)
    return out
