"""Compiled (numba) kernels of the control step: ADO-RITSMC, FNTSMC, allocation, state filter.

The same formulas as the readable numpy code in ``ado``, ``ritsmc``, ``fntsmc``, ``allocation``
and ``controller`` (which stay the reference: ``test/contiro_control/test_kernels.py`` runs both
over multi-step sequences and compares them), written on plain floats so that one control step
is one call without temporaries. The nominal model terms come from ``contiro_model.kernels``
(``nominal_terms``: ``Q = a I + b u u^T``, ``F du``, ``E``, ``psi_f`` of paper eq. (4)); the
Coriolis matrix itself (the observer needs ``F^T du``) and the tip kinematics for the vibration
damper are written here as scalar kernels.

Array layouts (float64, 1-D, filled by the controller classes):

* model: ``fractions, masses_kg, params`` of ``NominalDynamics.kernel_model()``;
* ``alloc`` (12,): ``[r_hole, T_pre, T_max, r_pulley, b_00, b_01, ..., b_30, b_31]`` (cable
  directions ``b_i``, paper eq. (2)-(3));
* ``RG_*``, ``RS_*``, ``FG_*``: gains and state of ADO-RITSMC and gains of FNTSMC;
* ``out`` (``OUT_SIZE``,): torque (2) [N m], tensions (4) [N], servo torques (4) [N m],
  saturated, fault; ``debug`` (``DBG_SIZE``,) the values of the numpy path's debug dict.

The step kernels return 0, or ``1 + k`` when input ``k`` (``t, dt, u, du, u_ref, du_ref,
ddu_ref, tip_accel``) is not finite (or ``dt <= 0``): the caller raises ValueError then.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from contiro_model.jit import kernel
from contiro_model.kernels import PARAM_LENGTH, nominal_terms, shape_functions_at

FloatArray = NDArray[np.float64]

__all__ = [
    'allocate_into',
    'biquad_into',
    'coriolis_matrix_at',
    'fntsmc_step',
    'hold_command_into',
    'momentum_and_beta',
    'reference_sample_into',
    'ritsmc_reset',
    'ritsmc_step',
    'servo_positions_into',
    'tip_jacobian_at',
    'tip_rotation_at',
]

_HUGE = 1.0e150  # as_vector's cap on finite inputs

# alloc layout
AL_RADIUS, AL_T_PRE, AL_T_MAX, AL_PULLEY, AL_BASIS = 0, 1, 2, 3, 4
ALLOC_SIZE = 12

# out layout
OUT_TORQUE, OUT_TENSIONS, OUT_SERVO, OUT_SATURATED, OUT_FAULT = 0, 2, 6, 10, 11
OUT_SIZE = 12

# ADO-RITSMC gains
(
    RG_C1,
    RG_C2,
    RG_K1,
    RG_K2,
    RG_A1,
    RG_A2,
    RG_REACH_K1,
    RG_SLIDING,
    RG_OBSERVER,
    RG_DELTA,
    RG_SIGMA,
    RG_PHI_MAX,
    RG_LAMBDA,
    RG_HORIZON,  # < 0: two control periods
    RG_CV,
    RG_WH,
    RG_WL,
    RG_INTEGRAL_LIMIT,
    RG_MAX_BEND,
    RG_MAX_RATE,
    RG_MAX_ACCEL,
    RG_PHI0,
) = range(22)
RG_SIZE = 22

# ADO-RITSMC state
RS_Z, RS_P, RS_BETA, RS_EST = 0, 2, 4, 6
RS_OBS_INIT = 8
RS_PHI = 9
RS_EDOT0, RS_INTEGRAL = 10, 12
RS_SURFACE_RESET = 14
RS_LP, RS_VEL = 15, 17
RS_PRIMED = 19
RS_TAU_APPLIED = 20
RS_T_PREV, RS_HAS_T_PREV, RS_DT_PREV = 22, 23, 24
RS_SIZE = 25

# ADO-RITSMC debug
(
    DBG_SLIDING,
    _DBG_SLIDING_Y,
    DBG_SLIDING_NORM,
    DBG_BOUNDARY,
    DBG_OUTSIDE,
    DBG_D_HAT,
    _DBG_D_HAT_Y,
    DBG_PHI_HAT,
    DBG_KAPPA,
    DBG_ERROR,
    _DBG_ERROR_Y,
    DBG_VIB_VEL,
    _DBG_VIB_VEL_Y,
    DBG_VIB_ACC,
    _DBG_VIB_ACC_Y,
    DBG_REACH,
    _DBG_REACH_Y,
    DBG_TAU_REQ,
    _DBG_TAU_REQ_Y,
) = range(19)
DBG_SIZE = 19

# FNTSMC gains
FG_K1, FG_K2, FG_G1, FG_G2, FG_ETA1, FG_ETA2, FG_MAX_BEND, FG_MAX_RATE, FG_MAX_ACCEL = range(9)
FG_SIZE = 9


@kernel
def _cap(x: float) -> float:
    return min(max(x, -_HUGE), _HUGE)


@kernel
def _clip_norm(x0: float, x1: float, limit: float) -> tuple[float, float]:
    """``controller.clip_norm`` on a (2,) vector given as two floats."""
    n = math.sqrt(x0 * x0 + x1 * x1)
    if n <= limit:
        return x0, x1
    k = limit / n
    return x0 * k, x1 * k


@kernel
def _sig(x: float, a: float) -> float:
    """``sig^a(x) = |x|^a sign(x)`` (``controller.sig``; 0 at 0)."""
    if x == 0.0:
        return 0.0
    return math.copysign(abs(x) ** a, x)


@kernel
def _sign(x: float) -> float:
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@kernel
def tip_rotation_at(
    u0: float, u1: float
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Row-major tip rotation ``R = I + S K + C K^2``, ``K = [(-u_y, u_x, 0)]x`` (paper eq. (1),
    ``kinematics.tip_rotation``)."""
    c, _, _, s, _, _ = shape_functions_at(u0 * u0 + u1 * u1)
    q = u0 * u0 + u1 * u1
    return (
        1.0 - c * u0 * u0,
        -c * u0 * u1,
        s * u0,
        -c * u0 * u1,
        1.0 - c * u1 * u1,
        s * u1,
        -s * u0,
        -s * u1,
        1.0 - c * q,
    )


@kernel
def tip_jacobian_at(
    u0: float, u1: float, length_m: float
) -> tuple[float, float, float, float, float, float]:
    """Row-major tip Jacobian (3, 2) [m/rad]: ``L [C I + 2 C' u u^T ; 2 S' u^T]`` (derivative of
    paper eq. (1), ``kinematics.tip_jacobian``)."""
    c0, c1, _, _, s1, _ = shape_functions_at(u0 * u0 + u1 * u1)
    return (
        length_m * (c0 + 2.0 * c1 * u0 * u0),
        length_m * 2.0 * c1 * u0 * u1,
        length_m * 2.0 * c1 * u1 * u0,
        length_m * (c0 + 2.0 * c1 * u1 * u1),
        length_m * 2.0 * s1 * u0,
        length_m * 2.0 * s1 * u1,
    )


@kernel
def coriolis_matrix_at(
    u0: float,
    u1: float,
    du0: float,
    du1: float,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
) -> tuple[float, float, float, float]:
    """``F = sum_k m_k J_k^T Jdot_k`` (2, 2) row-major (paper eq. (4); ``coriolis_matrix``).

    ``J_k = L f^2 [C I + 2 f^2 C' u u^T ; 2 f S' u^T]`` and ``Jdot_k = d2p_k/du2 . du`` with the
    second derivatives of ``kinematics.backbone_point_derivatives``.
    """
    length = params[PARAM_LENGTH]
    q = u0 * u0 + u1 * u1
    w = u0 * du0 + u1 * du1
    f00 = 0.0
    f01 = 0.0
    f10 = 0.0
    f11 = 0.0
    for k in range(fractions.size):
        f = fractions[k]
        f2 = f * f
        c0, c1, c2, _, s1, s2 = shape_functions_at(f2 * q)
        lf2 = length * f2
        tc1 = 2.0 * f2 * c1
        # J rows x, y, z (columns a = 0, 1)
        j00 = lf2 * (c0 + tc1 * u0 * u0)
        j01 = lf2 * tc1 * u0 * u1
        j10 = j01
        j11 = lf2 * (c0 + tc1 * u1 * u1)
        jz = 2.0 * lf2 * f * s1
        j20 = jz * u0
        j21 = jz * u1
        # Jdot rows: L f^2 (2 f^2 C' (d_ia w + u_a du_i + du_a u_i) + 4 f^4 C'' u_i u_a w)
        h = 4.0 * f2 * f2 * c2 * w
        d00 = lf2 * (tc1 * (w + 2.0 * u0 * du0) + h * u0 * u0)
        d01 = lf2 * (tc1 * (u1 * du0 + du1 * u0) + h * u0 * u1)
        d10 = lf2 * (tc1 * (u0 * du1 + du0 * u1) + h * u1 * u0)
        d11 = lf2 * (tc1 * (w + 2.0 * u1 * du1) + h * u1 * u1)
        dz = 2.0 * lf2 * f
        d20 = dz * (s1 * du0 + 2.0 * f2 * s2 * u0 * w)
        d21 = dz * (s1 * du1 + 2.0 * f2 * s2 * u1 * w)
        m = masses_kg[k]
        f00 += m * (j00 * d00 + j10 * d10 + j20 * d20)
        f01 += m * (j00 * d01 + j10 * d11 + j20 * d21)
        f10 += m * (j01 * d00 + j11 * d10 + j21 * d20)
        f11 += m * (j01 * d01 + j11 * d11 + j21 * d21)
    return f00, f01, f10, f11


@kernel
def momentum_and_beta(
    u0: float,
    u1: float,
    du0: float,
    du1: float,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
) -> tuple[float, float, float, float]:
    """``p = Q du`` and ``beta = E + psi_f - F^T du`` of the ADO (``ado`` module docstring)."""
    a, b, _, _, e0, e1, psi0, psi1 = nominal_terms(u0, u1, du0, du1, fractions, masses_kg, params)
    f00, f01, f10, f11 = coriolis_matrix_at(u0, u1, du0, du1, fractions, masses_kg, params)
    bud = b * (u0 * du0 + u1 * du1)
    return (
        a * du0 + bud * u0,
        a * du1 + bud * u1,
        e0 + psi0 - (f00 * du0 + f10 * du1),
        e1 + psi1 - (f01 * du0 + f11 * du1),
    )


@kernel
def allocate_into(tau0: float, tau1: float, alloc: FloatArray, out: FloatArray) -> float:
    """Opposed-pair minimum-tension allocation (``TensionAllocator.allocate``, paper eq. (2)-(3)).

    Writes torque achieved (2), tensions (4) and servo torques (4) into ``out`` at the
    ``OUT_*`` offsets; returns the scale applied to the request (< 1: saturated).
    """
    radius = alloc[AL_RADIUS]
    t_pre = alloc[AL_T_PRE]
    t_max = alloc[AL_T_MAX]
    big = max(abs(tau0), abs(tau1))
    pre = 1.0e100 / big if big > 1.0e100 else 1.0
    ts0 = tau0 * pre
    ts1 = tau1 * pre
    b = AL_BASIS
    f0 = (ts0 * alloc[b] + ts1 * alloc[b + 1]) / radius
    f1 = (ts0 * alloc[b + 2] + ts1 * alloc[b + 3]) / radius
    need = max(abs(f0), abs(f1))
    limit = t_max - t_pre
    scale = limit / need if need > limit else 1.0
    f0 *= scale
    f1 *= scale
    tensions = (
        t_pre + max(f0, 0.0),
        t_pre + max(f1, 0.0),
        t_pre + max(-f0, 0.0),
        t_pre + max(-f1, 0.0),
    )
    ach0 = 0.0
    ach1 = 0.0
    for i in range(4):
        t = min(max(tensions[i], t_pre), t_max)
        out[OUT_TENSIONS + i] = t
        out[OUT_SERVO + i] = t * alloc[AL_PULLEY]
        # tau = -(T @ A), A = -r b (cables.generalized_force_from_tensions)
        ach0 -= t * (-radius * alloc[b + 2 * i])
        ach1 -= t * (-radius * alloc[b + 2 * i + 1])
    out[OUT_TORQUE] = ach0
    out[OUT_TORQUE + 1] = ach1
    return scale * pre


@kernel
def _finish(tau0: float, tau1: float, alloc: FloatArray, out: FloatArray) -> None:
    """``controller.finish_output``: non-finite request -> zero torque (fault), allocate."""
    fault = not (math.isfinite(tau0) and math.isfinite(tau1))
    if fault:
        tau0 = 0.0
        tau1 = 0.0
    scale = allocate_into(tau0, tau1, alloc, out)
    out[OUT_SATURATED] = 1.0 if scale < 1.0 else 0.0
    out[OUT_FAULT] = 1.0 if fault else 0.0


@kernel
def _check_inputs(
    t_s: float,
    dt_s: float,
    u: FloatArray,
    du: FloatArray,
    u_ref: FloatArray,
    du_ref: FloatArray,
    ddu_ref: FloatArray,
    tip_accel: FloatArray,
    has_imu: bool,
) -> int:
    if not math.isfinite(t_s):
        return 1
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        return 2
    for i in range(2):
        if not math.isfinite(u[i]):
            return 3
        if not math.isfinite(du[i]):
            return 4
        if not math.isfinite(u_ref[i]):
            return 5
        if not math.isfinite(du_ref[i]):
            return 6
        if not math.isfinite(ddu_ref[i]):
            return 7
    if has_imu:
        for i in range(3):
            if not math.isfinite(tip_accel[i]):
                return 8
    return 0


@kernel
def ritsmc_reset(
    u0: float,
    u1: float,
    du0: float,
    du1: float,
    gains: FloatArray,
    state: FloatArray,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
) -> None:
    """``AdoRitsmcController.reset`` at the enveloped state (observer, gain, surface, damper)."""
    p0, p1, b0, b1 = momentum_and_beta(u0, u1, du0, du1, fractions, masses_kg, params)
    g = gains[RG_OBSERVER]
    state[RS_P] = p0
    state[RS_P + 1] = p1
    state[RS_BETA] = b0
    state[RS_BETA + 1] = b1
    state[RS_Z] = 0.0 - g * p0
    state[RS_Z + 1] = 0.0 - g * p1
    state[RS_EST] = 0.0
    state[RS_EST + 1] = 0.0
    state[RS_OBS_INIT] = 1.0
    state[RS_PHI] = gains[RG_PHI0]
    for i in range(RS_LP, RS_PRIMED + 1):
        state[i] = 0.0
    state[RS_SURFACE_RESET] = 1.0
    state[RS_TAU_APPLIED] = 0.0
    state[RS_TAU_APPLIED + 1] = 0.0
    state[RS_HAS_T_PREV] = 0.0


@kernel
def ritsmc_step(
    t_s: float,
    dt_s: float,
    u: FloatArray,
    du: FloatArray,
    u_ref: FloatArray,
    du_ref: FloatArray,
    ddu_ref: FloatArray,
    tip_accel: FloatArray,
    has_imu: bool,
    gains: FloatArray,
    state: FloatArray,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
    alloc: FloatArray,
    out: FloatArray,
    debug: FloatArray,
) -> int:
    """One ADO-RITSMC period: observer (ADO-1), surface (R-1), vibration damper, reaching law,
    control (R-2), allocation, then the adaptive gain (eq. (14)-(15) corrected) and the surface
    integral; the numpy reference is ``AdoRitsmcController.step_numpy``."""
    bad = _check_inputs(t_s, dt_s, u, du, u_ref, du_ref, ddu_ref, tip_accel, has_imu)
    if bad:
        return bad
    max_bend = gains[RG_MAX_BEND]
    max_rate = gains[RG_MAX_RATE]
    max_acc = gains[RG_MAX_ACCEL]
    u0, u1 = _clip_norm(_cap(u[0]), _cap(u[1]), max_bend)
    v0, v1 = _clip_norm(_cap(du[0]), _cap(du[1]), max_rate)
    r0, r1 = _clip_norm(_cap(u_ref[0]), _cap(u_ref[1]), max_bend)
    vr0, vr1 = _clip_norm(_cap(du_ref[0]), _cap(du_ref[1]), max_rate)
    ar0, ar1 = _clip_norm(_cap(ddu_ref[0]), _cap(ddu_ref[1]), max_acc)

    # --- observer over the period that just ended (ado.MomentumDisturbanceObserver)
    g_obs = gains[RG_OBSERVER]
    if state[RS_OBS_INIT] == 0.0:
        p0, p1, b0, b1 = momentum_and_beta(u0, u1, v0, v1, fractions, masses_kg, params)
        state[RS_P] = p0
        state[RS_P + 1] = p1
        state[RS_BETA] = b0
        state[RS_BETA + 1] = b1
        state[RS_Z] = 0.0 - g_obs * p0
        state[RS_Z + 1] = 0.0 - g_obs * p1
        state[RS_EST] = 0.0
        state[RS_EST + 1] = 0.0
        state[RS_OBS_INIT] = 1.0
    elif state[RS_HAS_T_PREV] != 0.0:
        h = t_s - state[RS_T_PREV]
        if not (0.0 < h <= 10.0 * state[RS_DT_PREV]):
            h = state[RS_DT_PREV]
        p0, p1, b0, b1 = momentum_and_beta(u0, u1, v0, v1, fractions, masses_kg, params)
        w0 = 0.5 * (state[RS_BETA] + b0) - state[RS_TAU_APPLIED] - g_obs * 0.5 * (state[RS_P] + p0)
        w1 = (
            0.5 * (state[RS_BETA + 1] + b1)
            - state[RS_TAU_APPLIED + 1]
            - g_obs * 0.5 * (state[RS_P + 1] + p1)
        )
        decay = math.exp(-g_obs * h)
        state[RS_Z] = decay * state[RS_Z] + (1.0 - decay) * w0
        state[RS_Z + 1] = decay * state[RS_Z + 1] + (1.0 - decay) * w1
        state[RS_P] = p0
        state[RS_P + 1] = p1
        state[RS_BETA] = b0
        state[RS_BETA + 1] = b1
        state[RS_EST] = state[RS_Z] + g_obs * p0
        state[RS_EST + 1] = state[RS_Z + 1] + g_obs * p1
    dh0 = state[RS_EST]
    dh1 = state[RS_EST + 1]

    # --- tracking error and the sliding variable
    e0 = u0 - r0
    e1 = u1 - r1
    ed0 = v0 - vr0
    ed1 = v1 - vr1
    if state[RS_SURFACE_RESET] != 0.0:
        state[RS_EDOT0] = ed0
        state[RS_EDOT0 + 1] = ed1
        state[RS_INTEGRAL] = 0.0
        state[RS_INTEGRAL + 1] = 0.0
        state[RS_SURFACE_RESET] = 0.0
    s0 = ed0 - state[RS_EDOT0] + state[RS_INTEGRAL]
    s1 = ed1 - state[RS_EDOT0 + 1] + state[RS_INTEGRAL + 1]
    a1 = gains[RG_A1]
    a2 = gains[RG_A2]
    nu0 = gains[RG_C1] * e0 + gains[RG_C2] * ed0 + gains[RG_K1] * _sig(e0, a1)
    nu0 += gains[RG_K2] * _sig(ed0, a2)
    nu1 = gains[RG_C1] * e1 + gains[RG_C2] * ed1 + gains[RG_K1] * _sig(e1, a1)
    nu1 += gains[RG_K2] * _sig(ed1, a2)

    # --- vibration stabilisation (ritsmc.VibrationDamper + the virtual tip damper)
    wl = gains[RG_WL]
    al = math.exp(-wl * dt_s)
    if not has_imu:
        state[RS_VEL] *= al
        state[RS_VEL + 1] *= al
    else:
        la0 = min(max(_cap(tip_accel[0]), -1.0e3), 1.0e3)
        la1 = min(max(_cap(tip_accel[1]), -1.0e3), 1.0e3)
        if state[RS_PRIMED] == 0.0:
            state[RS_LP] = la0
            state[RS_LP + 1] = la1
            state[RS_PRIMED] = 1.0
        ah = math.exp(-gains[RG_WH] * dt_s)
        state[RS_LP] = ah * state[RS_LP] + (1.0 - ah) * la0
        state[RS_LP + 1] = ah * state[RS_LP + 1] + (1.0 - ah) * la1
        k_int = (1.0 - al) / wl
        state[RS_VEL] = al * state[RS_VEL] + k_int * (la0 - state[RS_LP])
        state[RS_VEL + 1] = al * state[RS_VEL + 1] + k_int * (la1 - state[RS_LP + 1])
    vl0 = state[RS_VEL]
    vl1 = state[RS_VEL + 1]
    qa, qb, _, _, eg0, eg1, psi0, psi1 = nominal_terms(u0, u1, v0, v1, fractions, masses_kg, params)
    av0 = 0.0
    av1 = 0.0
    cv = gains[RG_CV]
    if cv > 0.0 and (vl0 != 0.0 or vl1 != 0.0):
        rot = tip_rotation_at(u0, u1)
        jac = tip_jacobian_at(u0, u1, params[PARAM_LENGTH])
        vw0 = rot[0] * vl0 + rot[1] * vl1
        vw1 = rot[3] * vl0 + rot[4] * vl1
        vw2 = rot[6] * vl0 + rot[7] * vl1
        tv0 = -cv * (jac[0] * vw0 + jac[2] * vw1 + jac[4] * vw2)
        tv1 = -cv * (jac[1] * vw0 + jac[3] * vw1 + jac[5] * vw2)
        # Q^-1 tau_v (Sherman-Morrison for Q = a I + b u u^T)
        k_sm = qb * (u0 * tv0 + u1 * tv1) / (qa + qb * (u0 * u0 + u1 * u1))
        av0, av1 = _clip_norm((tv0 - k_sm * u0) / qa, (tv1 - k_sm * u1) / qa, max_acc)

    # --- reaching law with boundary layer (ritsmc.implicit_reaching)
    horizon = gains[RG_HORIZON]
    if horizon <= 0.0:
        horizon = 2.0 * dt_s
    k_lin = gains[RG_REACH_K1]
    k_switch = max(gains[RG_SLIDING] + state[RS_PHI], 0.0)
    boundary = horizon * k_switch
    s_norm = math.sqrt(s0 * s0 + s1 * s1)
    if s_norm <= boundary:
        sh0 = 0.0
        sh1 = 0.0
    else:
        sh0 = s0 * (1.0 - boundary / s_norm)
        sh1 = s1 * (1.0 - boundary / s_norm)
    sd0 = (sh0 / (1.0 + horizon * k_lin) - s0) / horizon
    sd1 = (sh1 / (1.0 + horizon * k_lin) - s1) / horizon
    kappa = 1.0 / (1.0 + horizon * k_lin)

    # --- equivalent control through the nominal model + ADO compensation
    dd0, dd1 = _clip_norm(ar0 - nu0 + av0 + sd0, ar1 - nu1 + av1 + sd1, max_acc)
    f00, f01, f10, f11 = coriolis_matrix_at(u0, u1, v0, v1, fractions, masses_kg, params)
    bud = qb * (u0 * dd0 + u1 * dd1)
    lam = gains[RG_LAMBDA]
    tq0 = qa * dd0 + bud * u0 + (f00 * v0 + f01 * v1) + eg0 + psi0 - lam * dh0
    tq1 = qa * dd1 + bud * u1 + (f10 * v0 + f11 * v1) + eg1 + psi1 - lam * dh1

    debug[DBG_SLIDING] = s0
    debug[DBG_SLIDING + 1] = s1
    debug[DBG_SLIDING_NORM] = s_norm
    debug[DBG_BOUNDARY] = boundary
    debug[DBG_OUTSIDE] = 1.0 if s_norm > boundary else 0.0
    debug[DBG_D_HAT] = dh0
    debug[DBG_D_HAT + 1] = dh1
    debug[DBG_PHI_HAT] = state[RS_PHI]
    debug[DBG_KAPPA] = kappa
    debug[DBG_ERROR] = e0
    debug[DBG_ERROR + 1] = e1
    debug[DBG_VIB_VEL] = vl0
    debug[DBG_VIB_VEL + 1] = vl1
    debug[DBG_VIB_ACC] = av0
    debug[DBG_VIB_ACC + 1] = av1
    debug[DBG_REACH] = sd0
    debug[DBG_REACH + 1] = sd1
    fault = not (math.isfinite(tq0) and math.isfinite(tq1))
    debug[DBG_TAU_REQ] = 0.0 if fault else tq0
    debug[DBG_TAU_REQ + 1] = 0.0 if fault else tq1
    _finish(tq0, tq1, alloc, out)

    # --- bookkeeping for the next period
    state[RS_TAU_APPLIED] = out[OUT_TORQUE]
    state[RS_TAU_APPLIED + 1] = out[OUT_TORQUE + 1]
    if s_norm > boundary:
        phi = state[RS_PHI] + dt_s * gains[RG_DELTA] * kappa * s_norm
    else:
        phi = state[RS_PHI] * math.exp(-gains[RG_SIGMA] * dt_s)
    state[RS_PHI] = min(max(phi, 0.0), gains[RG_PHI_MAX])
    i0, i1 = _clip_norm(
        state[RS_INTEGRAL] + dt_s * (nu0 - av0),
        state[RS_INTEGRAL + 1] + dt_s * (nu1 - av1),
        gains[RG_INTEGRAL_LIMIT],
    )
    state[RS_INTEGRAL] = i0
    state[RS_INTEGRAL + 1] = i1
    state[RS_T_PREV] = t_s
    state[RS_HAS_T_PREV] = 1.0
    state[RS_DT_PREV] = dt_s
    return 0


@kernel
def fntsmc_step(
    t_s: float,
    dt_s: float,
    u: FloatArray,
    du: FloatArray,
    u_ref: FloatArray,
    du_ref: FloatArray,
    ddu_ref: FloatArray,
    tip_accel: FloatArray,
    has_imu: bool,
    gains: FloatArray,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
    alloc: FloatArray,
    out: FloatArray,
    debug: FloatArray,
) -> int:
    """One FNTSMC period (``fntsmc`` module docstring; reference ``FntsmcController.step_numpy``).

    ``debug`` uses the ``DBG_*`` offsets of ADO-RITSMC: sliding, its norm, tracking error and
    torque requested are written, the rest (no observer, no adaptive gain) is left as it is.
    """
    bad = _check_inputs(t_s, dt_s, u, du, u_ref, du_ref, ddu_ref, tip_accel, has_imu)
    if bad:
        return bad
    max_bend = gains[FG_MAX_BEND]
    max_rate = gains[FG_MAX_RATE]
    max_acc = gains[FG_MAX_ACCEL]
    u0, u1 = _clip_norm(_cap(u[0]), _cap(u[1]), max_bend)
    v0, v1 = _clip_norm(_cap(du[0]), _cap(du[1]), max_rate)
    r0, r1 = _clip_norm(_cap(u_ref[0]), _cap(u_ref[1]), max_bend)
    vr0, vr1 = _clip_norm(_cap(du_ref[0]), _cap(du_ref[1]), max_rate)
    ar0, ar1 = _clip_norm(_cap(ddu_ref[0]), _cap(ddu_ref[1]), max_acc)
    k1 = gains[FG_K1]
    k2 = gains[FG_K2]
    g1 = gains[FG_G1]
    g2 = gains[FG_G2]
    e0 = u0 - r0
    e1 = u1 - r1
    ed0 = v0 - vr0
    ed1 = v1 - vr1
    s0 = e0 + k1 * _sig(e0, g1) + k2 * _sig(ed0, g2)
    s1 = e1 + k1 * _sig(e1, g1) + k2 * _sig(ed1, g2)
    c = -(1.0 / (k2 * g2))
    eq0 = c * _sig(ed0, 2.0 - g2) * (1.0 + k1 * g1 * abs(e0) ** (g1 - 1.0))
    eq1 = c * _sig(ed1, 2.0 - g2) * (1.0 + k1 * g1 * abs(e1) ** (g1 - 1.0))
    rc0 = -gains[FG_ETA1] * s0 - gains[FG_ETA2] * _sign(s0)
    rc1 = -gains[FG_ETA1] * s1 - gains[FG_ETA2] * _sign(s1)
    dd0, dd1 = _clip_norm(ar0 + eq0 + rc0, ar1 + eq1 + rc1, max_acc)
    qa, qb, _, _, eg0, eg1, psi0, psi1 = nominal_terms(u0, u1, v0, v1, fractions, masses_kg, params)
    f00, f01, f10, f11 = coriolis_matrix_at(u0, u1, v0, v1, fractions, masses_kg, params)
    bud = qb * (u0 * dd0 + u1 * dd1)
    tq0 = qa * dd0 + bud * u0 + (f00 * v0 + f01 * v1) + eg0 + psi0
    tq1 = qa * dd1 + bud * u1 + (f10 * v0 + f11 * v1) + eg1 + psi1
    fault = not (math.isfinite(tq0) and math.isfinite(tq1))
    debug[DBG_SLIDING] = s0
    debug[DBG_SLIDING + 1] = s1
    debug[DBG_SLIDING_NORM] = math.sqrt(s0 * s0 + s1 * s1)
    debug[DBG_ERROR] = e0
    debug[DBG_ERROR + 1] = e1
    debug[DBG_TAU_REQ] = 0.0 if fault else tq0
    debug[DBG_TAU_REQ + 1] = 0.0 if fault else tq1
    _finish(tq0, tq1, alloc, out)
    return 0


@kernel
def biquad_into(
    x: FloatArray, coeffs: FloatArray, z1: FloatArray, z2: FloatArray, primed: bool, y: FloatArray
) -> int:
    """``controller.Biquad.apply`` (direct form II transposed) in place on ``z1, z2``.

    ``coeffs = [b0, b1, b2, a1, a2]``; an unprimed filter starts in steady state at ``x``.
    Returns 0, or 1 if ``x`` is not finite (nothing changed then).
    """
    n = x.size
    for i in range(n):
        if not math.isfinite(x[i]):
            return 1
    b0 = coeffs[0]
    b1 = coeffs[1]
    b2 = coeffs[2]
    a1 = coeffs[3]
    a2 = coeffs[4]
    for i in range(n):
        xi = _cap(x[i])
        if not primed:
            z2[i] = (b2 - a2) * xi
            z1[i] = (b1 - a1) * xi + z2[i]
        yi = b0 * xi + z1[i]
        z1[i] = b1 * xi - a1 * yi + z2[i]
        z2[i] = b2 * xi - a2 * yi
        y[i] = yi
    return 0


@kernel
def servo_positions_into(
    u0: float,
    u1: float,
    tensions: FloatArray,
    alloc: FloatArray,
    max_bend: float,
    stiffness_n_per_m: float,
    installed_n: float,
    out: FloatArray,
) -> None:
    """``allocation.servo_commands('position', ...)``: ``q_i = -dl_i / r_p + (T_i - T_0) /
    (k r_p)`` with ``dl = A u``, ``A = -r b_i^T`` (paper eq. (3)), at ``u`` clipped to
    ``max_bend``."""
    theta = math.sqrt(u0 * u0 + u1 * u1)
    if theta > max_bend:
        u0 *= max_bend / theta
        u1 *= max_bend / theta
    radius = alloc[AL_RADIUS]
    pulley = alloc[AL_PULLEY]
    for i in range(4):
        a0 = -radius * alloc[AL_BASIS + 2 * i]
        a1 = -radius * alloc[AL_BASIS + 2 * i + 1]
        out[i] = -(u0 * a0 + u1 * a1) / pulley + (tensions[i] - installed_n) / (
            stiffness_n_per_m * pulley
        )


@kernel
def reference_sample_into(
    t_s: float,
    times_s: FloatArray,
    u: FloatArray,
    du: FloatArray,
    ddu: FloatArray,
    has_du: bool,
    has_ddu: bool,
    out: FloatArray,
) -> None:
    """``controller.SampledReference.sample`` into ``out`` = ``[u (2), du (2), ddu (2)]``.

    Cubic Hermite in each interval with velocities (``has_du``), else linear; accelerations
    interpolated linearly when given (``has_ddu``), else the Hermite's second derivative; the
    first / last point held (rates 0) outside ``[times_s[0], times_s[-1]]``.
    """
    n = times_s.size
    if t_s < times_s[0] or n == 1 or t_s > times_s[n - 1]:
        j = 0 if (t_s < times_s[0] or n == 1) else n - 1
        for i in range(2):
            out[i] = u[j, i]
            out[2 + i] = 0.0
            out[4 + i] = 0.0
        return
    # k = searchsorted(times, t, 'right') - 1, at most n - 2
    lo = 0
    hi = n
    while lo < hi:
        mid = (lo + hi) // 2
        if times_s[mid] <= t_s:
            lo = mid + 1
        else:
            hi = mid
    k = min(lo - 1, n - 2)
    h = times_s[k + 1] - times_s[k]
    x = (t_s - times_s[k]) / h
    x2 = x * x
    x3 = x2 * x
    for i in range(2):
        p0 = u[k, i]
        p1 = u[k + 1, i]
        if not has_du:
            out[i] = p0 + x * (p1 - p0)
            out[2 + i] = (p1 - p0) / h
            out[4 + i] = 0.0
        else:
            m0 = du[k, i] * h
            m1 = du[k + 1, i] * h
            out[i] = (
                (2 * x3 - 3 * x2 + 1) * p0
                + (x3 - 2 * x2 + x) * m0
                + (-2 * x3 + 3 * x2) * p1
                + (x3 - x2) * m1
            )
            out[2 + i] = (
                (6 * x2 - 6 * x) * p0
                + (3 * x2 - 4 * x + 1) * m0
                + (-6 * x2 + 6 * x) * p1
                + (3 * x2 - 2 * x) * m1
            ) / h
            out[4 + i] = (
                (12 * x - 6) * p0 + (6 * x - 4) * m0 + (-12 * x + 6) * p1 + (6 * x - 2) * m1
            ) / (h * h)
        if has_ddu:
            out[4 + i] = ddu[k, i] + x * (ddu[k + 1, i] - ddu[k, i])


@kernel
def hold_command_into(
    u0: float,
    u1: float,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
    alloc: FloatArray,
    max_bend: float,
    stiffness_n_per_m: float,
    installed_n: float,
    out: FloatArray,
    angles: FloatArray,
    efforts: FloatArray,
) -> None:
    """The safe-hold command at ``u`` (clipped to ``max_bend``): the tensions that balance the
    static nominal load ``E(u) + K u`` (paper eq. (4) at rest), allocated (eq. (2)-(3)), as
    servo ``angles`` [rad] (position mode) and servo torques ``efforts`` [N m]; ``out`` is
    scratch (``OUT_SIZE``)."""
    theta = math.sqrt(u0 * u0 + u1 * u1)
    if theta > max_bend:
        u0 *= max_bend / theta
        u1 *= max_bend / theta
    _, _, _, _, e0, e1, psi0, psi1 = nominal_terms(u0, u1, 0.0, 0.0, fractions, masses_kg, params)
    allocate_into(e0 + psi0, e1 + psi1, alloc, out)
    tensions = out[OUT_TENSIONS : OUT_TENSIONS + 4]
    servo_positions_into(u0, u1, tensions, alloc, max_bend, stiffness_n_per_m, installed_n, angles)
    for i in range(4):
        efforts[i] = out[OUT_SERVO + i]
