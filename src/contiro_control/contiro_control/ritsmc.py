"""ADO-RITSMC: rapid integral terminal sliding mode control with disturbance observer.

Paper Sec. 2.3, eq. (12)-(19); the observer and the adaptive gain are in ``ado``. Notation:
tracking error ``e = u - u_ref``, ``e_dot = du - du_ref`` (rad, rad/s), nominal model
``Q^ ddu + N^ = tau + d`` (see ``ado``), ``sig^a(x) = |x|^a sign(x)`` elementwise.

Sliding surface (integral, non-singular, terminal; our precise form of the paper's RITSMC)::

    s = e_dot - e_dot(t0) + int_{t0}^{t} [ nu(e, e_dot) - a_v ] dt,
    nu = c1 e + c2 e_dot + k1 sig^{a1}(e) + k2 sig^{a2}(e_dot).                       (R-1)

* *Integral*: ``s(t0) = 0`` at the (re)start, so there is no reaching phase.
* *Non-singular*: the fractional powers appear only inside the integral with positive
  exponents, no negative power of ``e`` or ``e_dot`` is ever evaluated.
* *Terminal*: on ``s = 0`` the error obeys ``e_ddot = -nu(e, e_dot) + a_v``. With
  ``a1 in (0, 1)`` and ``a2 = 2 a1 / (1 + a1)`` the fractional part is a homogeneous
  finite-time-stable system (Bhat-Bernstein), the linear part ``c1, c2`` makes the convergence
  fast ("rapid") far from zero. The exponents are set from the terminal ratio ``p/q`` in
  (1, 2) of the paper's non-singular terminal sliding mode: ``a2 = q/p`` in (1/2, 1) (the NTSM
  ``e + sig^{p/q}(e_dot)/beta = 0`` is ``e_dot = -sig^{q/p}(beta e)``), ``a1 = a2 / (2 - a2)``.
  Default ``p/q = 5/3``: ``a2 = 0.6``, ``a1 = 3/7``.
* ``a_v`` is the vibration-stabilisation acceleration (below); including it in the integral
  makes it part of the nominal closed loop, so the sliding controller does not fight it.

Reaching law with chattering suppression: boundary-layer saturation obtained as the implicit
(backward-Euler) discretisation of ``s_dot = -K1 s - K s/|s|`` over the horizon ``T_r``
(default two control periods), ``K = K2 + phi^``, ``K2 = rig.ritsmc_sliding_gain``::

    s+ = prox(s) = (s - T_r K sat(s / (T_r K))) / (1 + T_r K1),  s_dot_cmd = (s+ - s) / T_r,

``sat`` being the vector saturation ``x / max(1, |x|)``. Outside the boundary layer
``|s| > Phi = T_r K`` this is ``s_dot_cmd = -kappa (K1 s + K s/|s|)`` with
``kappa = 1 / (1 + T_r K1)``: the unit-vector (first-order sliding) law with a finite-time
reaching of the layer; inside it is the continuous ``-s / T_r``. No sign function is ever
evaluated on ``s`` inside the layer, so the command does not chatter.

Control (computed-torque equivalent control through the nominal model + ADO compensation)::

    tau = Q^(u) [ddu_ref - nu + a_v + s_dot_cmd] + N^(u, du) - lambda_a d^,           (R-2)

so that ``s_dot = s_dot_cmd + Q^-1 (d - lambda_a d^)``: the observer removes most of ``d`` and
the switching gain ``K2 + phi^`` only has to cover the residual (``phi^`` from
``ado.AdaptiveSwitchingGain``). With ``lambda_a = 1`` the term ``-Q^ kappa phi^ s/|s|``
together with ``-d^`` is the compensation ``eps_do`` of paper eq. (14).

Vibration stabilisation: the tip IMU's lateral specific force ``f_xy`` (tip-frame x and y,
``sensor_msgs/Imu`` convention, gravity included) is band-pass filtered into a lateral
vibration velocity ``v = s / ((s + w_h)(s + w_l)) f_xy`` (high-pass at ``w_h`` removes gravity
and the slow rigid motion, the leaky integrator at ``w_l`` turns acceleration into velocity
around the first flexible mode), rotated to the world (``R_tip(u)``) and fed back as a virtual
tip damper ``tau_v = -c_v J_tip(u)^T R_tip v``, i.e. ``a_v = Q^-1 tau_v``. ``c_v`` [N s/m]
defaults to 0.5 (tune on the rig). With ``tip_accel_m_s2 = None`` the filter coasts (decays) and
``a_v`` fades out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_control import kernels as k
from contiro_control.ado import AdaptiveSwitchingGain, MomentumDisturbanceObserver
from contiro_control.allocation import TensionAllocator
from contiro_control.controller import (
    ControlOutput,
    Envelope,
    allocation_array,
    as_vector,
    check_dt,
    check_time,
    clip_norm,
    finish_output,
    kernel_step_inputs,
    output_from_arrays,
    raise_input_error,
    sig,
)
from contiro_model.dynamics import NominalDynamics
from contiro_model.kinematics import tip_jacobian, tip_rotation
from contiro_model.rig import RigParameters

FloatArray = NDArray[np.float64]

__all__ = [
    'AdoRitsmcController',
    'IntegralTerminalSurface',
    'RitsmcGains',
    'VibrationDamper',
    'implicit_reaching',
    'lyapunov_value',
    'terminal_exponents',
]


def terminal_exponents(terminal_ratio: float) -> tuple[float, float]:
    """``(a1, a2)`` of (R-1) from the terminal ratio ``p/q`` in (1, 2): ``a2 = q/p``,
    ``a1 = a2 / (2 - a2)`` (so ``a2 = 2 a1 / (1 + a1)``, homogeneity of degree < 0)."""
    r = float(terminal_ratio)
    if not math.isfinite(r) or not 1.0 < r < 2.0:
        raise ValueError(f'terminal_ratio p/q must be in (1, 2), got {terminal_ratio!r}')
    a2 = 1.0 / r
    return a2 / (2.0 - a2), a2


@dataclass(frozen=True)
class RitsmcGains:
    """Gains of ADO-RITSMC. Units: ``c1`` 1/s^2, ``c2`` 1/s, ``k1`` rad^(1-a1)/s^2,
    ``k2`` (rad/s)^(1-a2)/s, ``reaching_linear_gain`` K1 1/s, ``sliding_gain`` K2 rad/s^2
    (None = ``rig.ritsmc_sliding_gain``), ``observer_gain`` G 1/s (None =
    ``rig.ado_observer_gain``), ``adapt_step`` delta 1/s^2, ``adapt_leakage_per_s`` sigma,
    ``phi_max`` rad/s^2, ``lambda_a`` [0, 1] (0: ADO off), ``reaching_horizon_s`` T_r
    (None = 2 dt_s), ``vibration_damping_n_s_per_m`` c_v, ``vibration_highpass_hz`` /
    ``vibration_integrator_hz`` the band-pass corners, ``integral_limit_rad_s`` bound on the
    surface's integral state."""

    c1: float = 400.0
    c2: float = 40.0
    k1: float = 20.0
    k2: float = 10.0
    terminal_ratio: float = 5.0 / 3.0
    reaching_linear_gain: float = 10.0
    sliding_gain: float | None = None
    observer_gain: float | None = None
    adapt_step: float = 20.0
    adapt_leakage_per_s: float = 0.5
    phi_max: float = 200.0
    lambda_a: float = 1.0
    reaching_horizon_s: float | None = None
    vibration_damping_n_s_per_m: float = 0.5
    vibration_highpass_hz: float = 1.0
    vibration_integrator_hz: float = 1.0
    integral_limit_rad_s: float = 100.0

    @classmethod
    def conservative(cls) -> RitsmcGains:
        """Low-bandwidth preset for plants with actuator dynamics (see docs/control.md Sec. 11).

        ``c1 = 225, c2 = 30, k1 = 11.25, k2 = 3.75, T_r = 0.3 s``: about a third of the default
        closed-loop stiffness. On the nominal model it converges in ~0.7 s (not 0.1-0.5 s); on
        the mock plant in servo torque mode (servo inertia, gear friction, cable compliance,
        flexible mode) it stays stable where the defaults limit-cycle.
        """
        return cls(c1=225.0, c2=30.0, k1=11.25, k2=3.75, reaching_horizon_s=0.3)

    def __post_init__(self) -> None:
        for name in (
            'c1',
            'c2',
            'k1',
            'k2',
            'reaching_linear_gain',
            'adapt_step',
            'adapt_leakage_per_s',
            'phi_max',
            'vibration_damping_n_s_per_m',
        ):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f'RitsmcGains.{name} must be finite and >= 0, got {v!r}')
        for name in ('vibration_highpass_hz', 'vibration_integrator_hz', 'integral_limit_rad_s'):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0.0:
                raise ValueError(f'RitsmcGains.{name} must be finite and > 0, got {v!r}')
        for name in ('sliding_gain', 'observer_gain', 'reaching_horizon_s'):
            opt = getattr(self, name)
            if opt is not None and (not math.isfinite(float(opt)) or float(opt) < 0.0):
                raise ValueError(f'RitsmcGains.{name} must be None or finite >= 0')
        if self.reaching_horizon_s is not None and self.reaching_horizon_s <= 0.0:
            raise ValueError('RitsmcGains.reaching_horizon_s must be > 0')
        # 0 switches the ADO's compensation off (the ablation; the estimate is still computed)
        if not 0.0 <= self.lambda_a <= 1.0:
            raise ValueError(f'RitsmcGains.lambda_a must be in [0, 1], got {self.lambda_a!r}')
        terminal_exponents(self.terminal_ratio)


def implicit_reaching(
    s: FloatArray, linear_gain: float, switching_gain: float, horizon_s: float
) -> tuple[FloatArray, float]:
    """Reaching law of the module docstring: returns ``(s_dot_cmd (2,), boundary Phi)``.

    Backward-Euler solution of ``s_dot = -K1 s - K s/|s|`` over ``horizon_s``; boundary layer
    ``Phi = horizon_s * K``.
    """
    t_r = float(horizon_s)
    k = max(float(switching_gain), 0.0)
    phi = t_r * k
    n = float(np.linalg.norm(s))
    shrunk = np.zeros(2) if n <= phi else s * (1.0 - phi / n)
    s_next = shrunk / (1.0 + t_r * float(linear_gain))
    out: FloatArray = (s_next - s) / t_r
    return out, phi


def lyapunov_value(s: ArrayLike, phi_hat: float, phi_star: float, step_delta: float) -> float:
    """Restated Lyapunov function ``V = |s|^2 / 2 + (phi^ - phi*)^2 / (2 delta)``.

    ``phi*`` is any bound with ``kappa phi* >= sup |Q^-1 (d - d^)|``; see docs/control.md.
    """
    sv = np.asarray(s, dtype=np.float64)
    v = 0.5 * float(sv @ sv)
    if step_delta > 0.0:
        v += (float(phi_hat) - float(phi_star)) ** 2 / (2.0 * float(step_delta))
    return v


class IntegralTerminalSurface:
    """The integral non-singular terminal sliding surface (R-1)."""

    def __init__(self, gains: RitsmcGains) -> None:
        self._g = gains
        self._a1, self._a2 = terminal_exponents(gains.terminal_ratio)
        self._edot0 = np.zeros(2)
        self._integral = np.zeros(2)

    @property
    def exponents(self) -> tuple[float, float]:
        return self._a1, self._a2

    def set_gains(self, gains: RitsmcGains) -> None:
        """New coefficients and exponents; ``e_dot(t0)`` and the integral carry on."""
        self._a1, self._a2 = terminal_exponents(gains.terminal_ratio)
        self._g = gains

    @property
    def integral(self) -> FloatArray:
        return self._integral.copy()

    def reset(self, edot0: FloatArray) -> None:
        """Start the surface at zero for the current error rate ``edot0``."""
        self._edot0 = np.asarray(edot0, dtype=np.float64).copy()
        self._integral = np.zeros(2)

    def nu(self, e: FloatArray, edot: FloatArray) -> FloatArray:
        """``nu(e, e_dot)`` of (R-1) [rad/s^2]."""
        g = self._g
        out: FloatArray = (
            g.c1 * e + g.c2 * edot + g.k1 * sig(e, self._a1) + g.k2 * sig(edot, self._a2)
        )
        return out

    def value(self, edot: FloatArray) -> FloatArray:
        """``s`` (2,) [rad/s] for the current error rate."""
        out: FloatArray = edot - self._edot0 + self._integral
        return out

    def advance(self, integrand: FloatArray, dt_s: float) -> None:
        """Integrate ``nu - a_v`` over one period (explicit Euler), bounded by the limit."""
        self._integral = clip_norm(self._integral + dt_s * integrand, self._g.integral_limit_rad_s)


class VibrationDamper:
    """Band-pass lateral-vibration velocity estimate from the tip IMU (module docstring)."""

    def __init__(self, highpass_hz: float, integrator_hz: float) -> None:
        self._wh = 2.0 * math.pi * float(highpass_hz)
        self._wl = 2.0 * math.pi * float(integrator_hz)
        self._lp = np.zeros(2)
        self._vel = np.zeros(2)
        self._primed = False

    def set_corners(self, highpass_hz: float, integrator_hz: float) -> None:
        """New band-pass corners; the filter states carry on."""
        self._wh = 2.0 * math.pi * float(highpass_hz)
        self._wl = 2.0 * math.pi * float(integrator_hz)

    @property
    def velocity_m_s(self) -> FloatArray:
        """Current lateral vibration velocity estimate (2,) in the tip frame [m/s]."""
        return self._vel.copy()

    def reset(self) -> None:
        self._lp = np.zeros(2)
        self._vel = np.zeros(2)
        self._primed = False

    def update(self, lateral_m_s2: FloatArray | None, dt_s: float) -> FloatArray:
        """Filter one sample (None: no measurement, the estimate decays). Returns velocity."""
        al = math.exp(-self._wl * dt_s)
        if lateral_m_s2 is None:
            self._vel = self._vel * al
            return self.velocity_m_s
        a = np.asarray(lateral_m_s2, dtype=np.float64)
        if not self._primed:
            # start the high-pass at the first sample: no step transient from gravity
            self._lp = a.copy()
            self._primed = True
        ah = math.exp(-self._wh * dt_s)
        self._lp = ah * self._lp + (1.0 - ah) * a
        high = a - self._lp
        self._vel = al * self._vel + ((1.0 - al) / self._wl) * high
        return self.velocity_m_s


class AdoRitsmcController:
    """ADO-RITSMC joint-space controller (paper Sec. 2.3), implements ``Controller``.

    ``dynamics`` is the nominal model used for the equivalent control and the observer
    (default ``NominalDynamics(rig)``). ``compiled`` (default True): :meth:`step` runs the numba
    kernel ``kernels.ritsmc_step``; False: the readable numpy code :meth:`step_numpy` (the
    reference the kernel is tested against). The two keep separate states: use one or the
    other on an instance. :meth:`step_into` is the lean compiled path (no dict, no new arrays):
    it writes the ``kernels.OUT_*`` layout into a given array and the debug values into
    :attr:`debug_array` (``kernels.DBG_*`` layout).
    """

    def __init__(
        self,
        rig: RigParameters,
        gains: RitsmcGains | None = None,
        dynamics: NominalDynamics | None = None,
        envelope: Envelope | None = None,
        compiled: bool = True,
    ) -> None:
        self._rig = rig
        self.gains = RitsmcGains() if gains is None else gains
        self._dyn = NominalDynamics(rig) if dynamics is None else dynamics
        self._env = Envelope(rig.max_bending_rad) if envelope is None else envelope
        self._alloc = TensionAllocator(rig)
        g = self.gains
        self._k2 = rig.ritsmc_sliding_gain if g.sliding_gain is None else float(g.sliding_gain)
        self.observer = MomentumDisturbanceObserver(self._dyn, g.observer_gain)
        self.adaptive = AdaptiveSwitchingGain(g.adapt_step, g.adapt_leakage_per_s, g.phi_max)
        self.surface = IntegralTerminalSurface(g)
        self.vibration = VibrationDamper(g.vibration_highpass_hz, g.vibration_integrator_hz)
        self._need_surface_reset = True
        self._tau_applied = np.zeros(2)
        self._t_prev: float | None = None
        self._dt_prev = rig.control_period_s
        # compiled path: model, gains, state and outputs as flat arrays (kernels.RG_*, RS_*)
        self.compiled = bool(compiled)
        self._model = self._dyn.kernel_model()
        self._alloc_k = allocation_array(rig)
        gk = np.zeros(k.RG_SIZE)
        self._fill_gains(gk)
        gk[k.RG_PHI0] = self.adaptive.value
        self._gains_k = gk
        self._state_k = np.zeros(k.RS_SIZE)
        self._state_k[k.RS_PHI] = self.adaptive.value
        self._state_k[k.RS_SURFACE_RESET] = 1.0
        self._state_k[k.RS_DT_PREV] = rig.control_period_s
        self._out_k = np.zeros(k.OUT_SIZE)
        self.debug_array = np.zeros(k.DBG_SIZE)
        self._no_imu = np.zeros(3)

    def _fill_gains(self, gk: FloatArray) -> None:
        """The kernel's gain array (``kernels.RG_*``, all but ``RG_PHI0``) from :attr:`gains`."""
        g = self.gains
        a1, a2 = terminal_exponents(g.terminal_ratio)
        gk[k.RG_C1], gk[k.RG_C2], gk[k.RG_K1], gk[k.RG_K2] = g.c1, g.c2, g.k1, g.k2
        gk[k.RG_A1], gk[k.RG_A2] = a1, a2
        gk[k.RG_REACH_K1] = g.reaching_linear_gain
        gk[k.RG_SLIDING] = self._k2
        gk[k.RG_OBSERVER] = self.observer.gain_per_s
        gk[k.RG_DELTA] = self.adaptive.step_delta
        gk[k.RG_SIGMA] = self.adaptive.leakage_per_s
        gk[k.RG_PHI_MAX] = self.adaptive.phi_max
        gk[k.RG_LAMBDA] = g.lambda_a
        gk[k.RG_HORIZON] = -1.0 if g.reaching_horizon_s is None else g.reaching_horizon_s
        gk[k.RG_CV] = g.vibration_damping_n_s_per_m
        gk[k.RG_WH] = 2.0 * math.pi * float(g.vibration_highpass_hz)
        gk[k.RG_WL] = 2.0 * math.pi * float(g.vibration_integrator_hz)
        gk[k.RG_INTEGRAL_LIMIT] = g.integral_limit_rad_s
        gk[k.RG_MAX_BEND] = self._env.max_bending_rad
        gk[k.RG_MAX_RATE] = self._env.max_rate_rad_s
        gk[k.RG_MAX_ACCEL] = self._env.max_accel_rad_s2

    def set_gains(self, gains: RitsmcGains) -> None:
        """Use ``gains`` from the next step on, keeping the controller's state (a live retune):
        the disturbance estimate ``d^`` stays continuous (the observer's auxiliary state is
        shifted for the new ``G``), ``phi^`` is projected on the new ``phi_max``, the surface
        integral and the vibration filter states carry on. Both paths (compiled and numpy)
        change; the kernel's gain array is rewritten in place (no new arrays per step)."""
        g = gains
        k2 = self._rig.ritsmc_sliding_gain if g.sliding_gain is None else float(g.sliding_gain)
        observer_gain = (
            self._rig.ado_observer_gain if g.observer_gain is None else float(g.observer_gain)
        )
        self.adaptive.retune(g.adapt_step, g.adapt_leakage_per_s, g.phi_max)
        self.observer.set_gain(observer_gain)
        self.surface.set_gains(g)
        self.vibration.set_corners(g.vibration_highpass_hz, g.vibration_integrator_hz)
        self.gains = g
        self._k2 = k2
        self._fill_gains(self._gains_k)
        self._gains_k[k.RG_PHI0] = min(self._gains_k[k.RG_PHI0], g.phi_max)
        st = self._state_k
        if st[k.RS_OBS_INIT] != 0.0:
            for i in range(2):
                st[k.RS_Z + i] = st[k.RS_EST + i] - observer_gain * st[k.RS_P + i]
        st[k.RS_PHI] = min(st[k.RS_PHI], g.phi_max)

    @property
    def rig(self) -> RigParameters:
        return self._rig

    @property
    def sliding_gain(self) -> float:
        return self._k2

    def reset(self, u: ArrayLike, du: ArrayLike) -> None:
        """Reset observer, adaptive gain, surface and filters at the state ``u, du``."""
        uu = self._env.bend(as_vector(u, 'u'))
        vv = self._env.rate(as_vector(du, 'du'))
        self.observer.reset(uu, vv)
        self.adaptive.reset()
        self.vibration.reset()
        self._need_surface_reset = True
        self._tau_applied = np.zeros(2)
        self._t_prev = None
        fr, ms, par = self._model
        k.ritsmc_reset(
            float(uu[0]), float(uu[1]), float(vv[0]), float(vv[1]),
            self._gains_k, self._state_k, fr, ms, par,
        )  # fmt: skip

    def set_applied_torque(self, torque_nm: ArrayLike) -> None:
        """The generalized torque (2,) [N m] actually applied over the period that just ended,
        where the rig measures it (cable tensions from the servo and the cable encoders, see
        ``allocation.measured_generalized_torque``): the ADO's next update (eq. ADO-2) uses it
        instead of the torque this law commanded, so the servo loop's lag and the cables'
        spring action between samples are not read as disturbance. Call it before
        :meth:`step`; the step then records its own command again. ValueError unless finite."""
        tau = as_vector(torque_nm, 'torque_nm')
        self._tau_applied = tau.copy()
        self._state_k[k.RS_TAU_APPLIED] = tau[0]
        self._state_k[k.RS_TAU_APPLIED + 1] = tau[1]

    def step(
        self,
        t_s: float,
        u: ArrayLike,
        du: ArrayLike,
        u_ref: ArrayLike,
        du_ref: ArrayLike,
        ddu_ref: ArrayLike,
        tip_accel_m_s2: ArrayLike | None,
        dt_s: float,
    ) -> ControlOutput:
        """One control period (eq. (R-2)); compiled or numpy (see the class docstring)."""
        if not self.compiled:
            return self.step_numpy(t_s, u, du, u_ref, du_ref, ddu_ref, tip_accel_m_s2, dt_s)
        out = self._out_k
        self.step_into(out, t_s, u, du, u_ref, du_ref, ddu_ref, tip_accel_m_s2, dt_s)
        return output_from_arrays(out, self.debug_dict())

    def step_into(
        self,
        out: FloatArray,
        t_s: float,
        u: ArrayLike,
        du: ArrayLike,
        u_ref: ArrayLike,
        du_ref: ArrayLike,
        ddu_ref: ArrayLike,
        tip_accel_m_s2: ArrayLike | None,
        dt_s: float,
    ) -> None:
        """The compiled step: ``out`` (``kernels.OUT_SIZE``,) gets torque, tensions, servo
        torques, saturated and fault flags; :attr:`debug_array` the debug values. Same input
        policy as :meth:`step_numpy` (ValueError for NaN/inf, finite values enveloped)."""
        inputs = kernel_step_inputs(u, du, u_ref, du_ref, ddu_ref, tip_accel_m_s2, self._no_imu)
        fr, ms, par = self._model
        t = float(t_s)
        dt = float(dt_s)
        code = k.ritsmc_step(
            t,
            dt,
            *inputs,
            self._gains_k,
            self._state_k,
            fr,
            ms,
            par,
            self._alloc_k,
            out,
            self.debug_array,
        )
        if code:
            raise_input_error(code, t, dt)

    def warm_up(self) -> None:
        """Load (or compile) the kernels now, on scratch state: the first control cycle then
        does not pay for it (0.5-1 s from the on-disk cache, seconds on a fresh machine)."""
        fr, ms, par = self._model
        state = self._state_k.copy()
        k.ritsmc_reset(0.0, 0.0, 0.0, 0.0, self._gains_k, state, fr, ms, par)
        z = np.zeros(2)
        for imu in (None, np.zeros(3)):
            k.ritsmc_step(
                0.0, 0.01, z, z, z, z, z, self._no_imu if imu is None else imu, imu is not None,
                self._gains_k, state, fr, ms, par, self._alloc_k,
                np.zeros(k.OUT_SIZE), np.zeros(k.DBG_SIZE),
            )  # fmt: skip

    def debug_dict(self) -> dict[str, Any]:
        """The numpy path's debug dict from :attr:`debug_array` (built on request only)."""
        d = self.debug_array
        s_norm = float(d[k.DBG_SLIDING_NORM])
        boundary = float(d[k.DBG_BOUNDARY])
        return {
            'sliding': d[k.DBG_SLIDING : k.DBG_SLIDING + 2].copy(),
            'sliding_norm': s_norm,
            'boundary_layer': boundary,
            'outside_boundary_layer': s_norm > boundary,
            'disturbance_estimate': d[k.DBG_D_HAT : k.DBG_D_HAT + 2].copy(),
            'phi_hat': float(d[k.DBG_PHI_HAT]),
            'kappa': float(d[k.DBG_KAPPA]),
            'tracking_error': d[k.DBG_ERROR : k.DBG_ERROR + 2].copy(),
            'vibration_velocity_m_s': d[k.DBG_VIB_VEL : k.DBG_VIB_VEL + 2].copy(),
            'vibration_accel_rad_s2': d[k.DBG_VIB_ACC : k.DBG_VIB_ACC + 2].copy(),
            'reaching_accel_rad_s2': d[k.DBG_REACH : k.DBG_REACH + 2].copy(),
            'torque_requested_nm': d[k.DBG_TAU_REQ : k.DBG_TAU_REQ + 2].copy(),
        }

    def step_numpy(
        self,
        t_s: float,
        u: ArrayLike,
        du: ArrayLike,
        u_ref: ArrayLike,
        du_ref: ArrayLike,
        ddu_ref: ArrayLike,
        tip_accel_m_s2: ArrayLike | None,
        dt_s: float,
    ) -> ControlOutput:
        """One control period (eq. (R-2)) in readable numpy: the reference implementation."""
        t = check_time(t_s)
        dt = check_dt(dt_s)
        env = self._env
        uu = env.bend(as_vector(u, 'u'))
        vv = env.rate(as_vector(du, 'du'))
        ur = env.bend(as_vector(u_ref, 'u_ref'))
        vr = env.rate(as_vector(du_ref, 'du_ref'))
        ar = env.accel(as_vector(ddu_ref, 'ddu_ref'))
        acc_imu = None if tip_accel_m_s2 is None else as_vector(tip_accel_m_s2, 'tip_accel', 3)
        g = self.gains

        # --- observer: the period that just ended, with the torque actually applied
        if not self.observer.initialised:
            self.observer.reset(uu, vv)
        elif self._t_prev is not None:
            h = t - self._t_prev
            if not 0.0 < h <= 10.0 * self._dt_prev:
                h = self._dt_prev
            self.observer.update(uu, vv, self._tau_applied, h)
        d_hat = self.observer.estimate

        # --- tracking error and sliding variable
        e = uu - ur
        edot = vv - vr
        if self._need_surface_reset:
            self.surface.reset(edot)
            self._need_surface_reset = False
        s = self.surface.value(edot)
        nu = self.surface.nu(e, edot)

        # --- vibration stabilisation (virtual tip damper from the IMU)
        lateral = None if acc_imu is None else np.clip(acc_imu[:2], -1.0e3, 1.0e3)
        v_lat = self.vibration.update(lateral, dt)
        q_hat = self._dyn.mass_matrix(uu)
        a_v = np.zeros(2)
        if g.vibration_damping_n_s_per_m > 0.0 and np.any(v_lat):
            rot = tip_rotation(uu, self._rig.arm_length_m)
            jac = tip_jacobian(uu, self._rig.arm_length_m)
            v_world = rot[:, :2] @ v_lat
            tau_v = -g.vibration_damping_n_s_per_m * (jac.T @ v_world)
            a_v = env.accel(np.asarray(np.linalg.solve(q_hat, tau_v), dtype=np.float64))

        # --- reaching law with boundary layer (implicit discretisation)
        horizon = 2.0 * dt if g.reaching_horizon_s is None else g.reaching_horizon_s
        k_switch = self._k2 + self.adaptive.value
        sdot_cmd, boundary = implicit_reaching(s, g.reaching_linear_gain, k_switch, horizon)
        kappa = 1.0 / (1.0 + horizon * g.reaching_linear_gain)

        # --- equivalent control through the nominal model + ADO compensation
        ddu_cmd = env.accel(ar - nu + a_v + sdot_cmd)
        n_hat = (
            self._dyn.coriolis_matrix(uu, vv) @ vv
            + self._dyn.gravity_vector(uu)
            + self._dyn.elastic_force(uu, vv)
        )
        tau_req = q_hat @ ddu_cmd + n_hat - g.lambda_a * d_hat

        s_norm = float(np.linalg.norm(s))
        debug: dict[str, Any] = {
            'sliding': s.copy(),
            'sliding_norm': s_norm,
            'boundary_layer': boundary,
            'outside_boundary_layer': s_norm > boundary,
            'disturbance_estimate': d_hat,
            'phi_hat': self.adaptive.value,
            'kappa': kappa,
            'tracking_error': e,
            'vibration_velocity_m_s': v_lat,
            'vibration_accel_rad_s2': a_v,
            'reaching_accel_rad_s2': sdot_cmd,
        }
        out = finish_output(tau_req, self._alloc, self._rig, debug)

        # --- bookkeeping for the next period
        self._tau_applied = out.torque_nm.copy()
        self.adaptive.update(s_norm, boundary, kappa, dt)
        self.surface.advance(nu - a_v, dt)
        self._t_prev = t
        self._dt_prev = dt
        return out
