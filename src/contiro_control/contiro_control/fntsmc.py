"""FNTSMC baseline: fast non-singular terminal sliding mode control, no disturbance observer.

The comparison controller of the paper (Sec. 1 ref. [8], Sec. 3.3, Fig. 11-12, Table 4),
in the standard form of Yang & Yang (2011) / Feng, Yu & Han (2013), per axis of the bending
vector (``e = u - u_ref``, ``e_dot = du - du_ref``, ``sig^a(x) = |x|^a sign(x)``)::

    s = e + k1 sig^{g1}(e) + k2 sig^{g2}(e_dot),     1 < g2 < 2,  g1 > g2,  k1, k2 > 0.

Differentiating, ``s_dot = (1 + k1 g1 |e|^{g1-1}) e_dot + k2 g2 |e_dot|^{g2-1} e_ddot``; the
equivalent control that cancels the first term,

    e_ddot_eq = -(1 / (k2 g2)) sig^{2-g2}(e_dot) (1 + k1 g1 |e|^{g1-1}),

contains only the positive power ``2 - g2`` of ``e_dot``: no singularity at ``e_dot = 0``.
Adding the *sign-function* reaching law ``-eta1 s - eta2 sign(s)`` gives
``s_dot = k2 g2 |e_dot|^{g2-1} (-eta1 s - eta2 sign(s) + Q^-1 d)``, which reaches ``s = 0`` in
finite time when ``eta2 > |Q^-1 d|`` per axis; on ``s = 0`` the error converges in finite time
(``e_dot = -sig^{1/g2}((e + k1 sig^{g1}(e)) / k2)``). The torque is computed through the nominal
model, ``tau = Q^ (ddu_ref + e_ddot_eq - eta1 s - eta2 sign(s)) + N^``. There is no observer,
so ``eta2`` must cover the whole lumped disturbance; the discontinuous ``sign`` at the sampling
rate is what makes this baseline chatter (compare ``metrics.total_variation`` of the torques).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_control import kernels as k
from contiro_control.allocation import TensionAllocator
from contiro_control.controller import (
    ControlOutput,
    Envelope,
    allocation_array,
    as_vector,
    check_dt,
    check_time,
    finish_output,
    kernel_step_inputs,
    output_from_arrays,
    raise_input_error,
    sig,
)
from contiro_model.dynamics import NominalDynamics
from contiro_model.rig import RigParameters

FloatArray = NDArray[np.float64]

__all__ = ['FntsmcController', 'FntsmcGains']


@dataclass(frozen=True)
class FntsmcGains:
    """FNTSMC gains: surface coefficients ``k1`` [rad^(1-g1)] and ``k2`` [rad/(rad/s)^g2],
    exponents ``g1 > g2``, ``1 < g2 < 2``, linear reaching gain ``eta1`` [rad/s^2 per rad of s]
    and sign-switching gain ``eta2`` [rad/s^2] (must exceed ``|Q^-1 d|``: no observer)."""

    k1: float = 1.0
    k2: float = 0.05
    g1: float = 2.0
    g2: float = 5.0 / 3.0
    eta1: float = 20.0
    eta2: float = 30.0

    def __post_init__(self) -> None:
        for name in ('k1', 'k2', 'g1', 'g2', 'eta1', 'eta2'):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f'FntsmcGains.{name} must be finite and >= 0, got {v!r}')
        if self.k2 <= 0.0:
            raise ValueError('FntsmcGains.k2 must be > 0')
        if not 1.0 < self.g2 < 2.0:
            raise ValueError(f'FntsmcGains.g2 must be in (1, 2), got {self.g2!r}')
        if not self.g1 > self.g2:
            raise ValueError('FntsmcGains.g1 must exceed g2')


class FntsmcController:
    """FNTSMC baseline (module docstring); implements ``Controller``.

    ``compiled`` (default True): :meth:`step` runs ``kernels.fntsmc_step``; False: the numpy
    reference :meth:`step_numpy`. :meth:`step_into` is the lean compiled path (``kernels.OUT_*``
    into a given array, debug values into :attr:`debug_array`, ``kernels.DBG_*`` offsets).
    """

    def __init__(
        self,
        rig: RigParameters,
        gains: FntsmcGains | None = None,
        dynamics: NominalDynamics | None = None,
        envelope: Envelope | None = None,
        compiled: bool = True,
    ) -> None:
        self._rig = rig
        self.gains = FntsmcGains() if gains is None else gains
        self._dyn = NominalDynamics(rig) if dynamics is None else dynamics
        self._env = Envelope(rig.max_bending_rad) if envelope is None else envelope
        self._alloc = TensionAllocator(rig)
        self.compiled = bool(compiled)
        self._model = self._dyn.kernel_model()
        self._alloc_k = allocation_array(rig)
        self._gains_k = np.zeros(k.FG_SIZE)
        self.set_gains(self.gains)
        self._out_k = np.zeros(k.OUT_SIZE)
        self.debug_array = np.zeros(k.DBG_SIZE)  # observer and adaptive entries stay 0
        self._no_imu = np.zeros(3)

    def set_gains(self, gains: FntsmcGains) -> None:
        """Use ``gains`` from the next step on (the law has no state to carry); the kernel's
        gain array is rewritten in place."""
        g = gains
        gk = self._gains_k
        gk[k.FG_K1], gk[k.FG_K2], gk[k.FG_G1], gk[k.FG_G2] = g.k1, g.k2, g.g1, g.g2
        gk[k.FG_ETA1], gk[k.FG_ETA2] = g.eta1, g.eta2
        gk[k.FG_MAX_BEND] = self._env.max_bending_rad
        gk[k.FG_MAX_RATE] = self._env.max_rate_rad_s
        gk[k.FG_MAX_ACCEL] = self._env.max_accel_rad_s2
        self.gains = g

    @property
    def rig(self) -> RigParameters:
        return self._rig

    def reset(self, u: ArrayLike, du: ArrayLike) -> None:
        """Stateless apart from validation: checks ``u, du``."""
        as_vector(u, 'u')
        as_vector(du, 'du')

    def sliding_variable(self, e: FloatArray, edot: FloatArray) -> FloatArray:
        g = self.gains
        out: FloatArray = e + g.k1 * sig(e, g.g1) + g.k2 * sig(edot, g.g2)
        return out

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
        """One control period, compiled or numpy (class docstring)."""
        if not self.compiled:
            return self.step_numpy(t_s, u, du, u_ref, du_ref, ddu_ref, tip_accel_m_s2, dt_s)
        out = self._out_k
        self.step_into(out, t_s, u, du, u_ref, du_ref, ddu_ref, tip_accel_m_s2, dt_s)
        d = self.debug_array
        debug: dict[str, Any] = {
            'sliding': d[k.DBG_SLIDING : k.DBG_SLIDING + 2].copy(),
            'sliding_norm': float(d[k.DBG_SLIDING_NORM]),
            'disturbance_estimate': np.zeros(2),
            'phi_hat': 0.0,
            'tracking_error': d[k.DBG_ERROR : k.DBG_ERROR + 2].copy(),
            'torque_requested_nm': d[k.DBG_TAU_REQ : k.DBG_TAU_REQ + 2].copy(),
        }
        return output_from_arrays(out, debug)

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
        """The compiled step into ``out`` (``kernels.OUT_SIZE``,); input policy of ``step``."""
        inputs = kernel_step_inputs(u, du, u_ref, du_ref, ddu_ref, tip_accel_m_s2, self._no_imu)
        fr, ms, par = self._model
        t = float(t_s)
        dt = float(dt_s)
        code = k.fntsmc_step(
            t,
            dt,
            *inputs,
            self._gains_k,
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
        """Load (or compile) the kernel now, on scratch outputs (see ``AdoRitsmcController``)."""
        fr, ms, par = self._model
        z = np.zeros(2)
        k.fntsmc_step(
            0.0, 0.01, z, z, z, z, z, self._no_imu, False, self._gains_k, fr, ms, par,
            self._alloc_k, np.zeros(k.OUT_SIZE), np.zeros(k.DBG_SIZE),
        )  # fmt: skip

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
        """One control period in numpy (the reference); ``tip_accel_m_s2`` is validated but
        unused (no vibration term)."""
        check_time(t_s)
        check_dt(dt_s)
        env = self._env
        uu = env.bend(as_vector(u, 'u'))
        vv = env.rate(as_vector(du, 'du'))
        ur = env.bend(as_vector(u_ref, 'u_ref'))
        vr = env.rate(as_vector(du_ref, 'du_ref'))
        ar = env.accel(as_vector(ddu_ref, 'ddu_ref'))
        if tip_accel_m_s2 is not None:
            as_vector(tip_accel_m_s2, 'tip_accel', 3)
        g = self.gains
        e = uu - ur
        edot = vv - vr
        s = self.sliding_variable(e, edot)
        eq = (
            -(1.0 / (g.k2 * g.g2))
            * sig(edot, 2.0 - g.g2)
            * (1.0 + g.k1 * g.g1 * np.abs(e) ** (g.g1 - 1.0))
        )
        reach = -g.eta1 * s - g.eta2 * np.sign(s)
        ddu_cmd = env.accel(ar + eq + reach)
        n_hat = (
            self._dyn.coriolis_matrix(uu, vv) @ vv
            + self._dyn.gravity_vector(uu)
            + self._dyn.elastic_force(uu, vv)
        )
        tau_req = self._dyn.mass_matrix(uu) @ ddu_cmd + n_hat
        debug: dict[str, Any] = {
            'sliding': s,
            'sliding_norm': float(np.linalg.norm(s)),
            'disturbance_estimate': np.zeros(2),
            'phi_hat': 0.0,
            'tracking_error': e,
        }
        return finish_output(tau_req, self._alloc, self._rig, debug)
