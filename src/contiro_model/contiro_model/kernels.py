"""Compiled scalar kernels of the nominal model (paper eq. (1) and (4)), for the hot paths.

These are the same formulas as ``kinematics.shape_functions`` and ``NominalDynamics._terms``,
written one mass point at a time on plain floats so that numba compiles them to loops without
temporaries. The readable numpy code stays the reference: ``test/contiro_model/test_kernels.py``
checks these against it (random poses, ``theta -> 0`` and the closed-form branch).

A model is passed as three arrays (see :meth:`NominalDynamics.kernel_model`):
``fractions`` (M,) arc fractions of the mass points, ``masses_kg`` (M,) and ``params`` (6,) =
``[L_m, K_nm_per_rad, D_nms_per_rad, g_x, g_y, g_z]``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from contiro_model import kinematics
from contiro_model.jit import kernel

FloatArray = NDArray[np.float64]

__all__ = [
    'PARAM_DAMPING',
    'PARAM_GRAVITY_X',
    'PARAM_LENGTH',
    'PARAM_STIFFNESS',
    'forward_dynamics',
    'inverse_dynamics',
    'nominal_terms',
    'rk4_step',
    'shape_functions_at',
    'tip_position',
]

PARAM_LENGTH = 0
PARAM_STIFFNESS = 1
PARAM_DAMPING = 2
PARAM_GRAVITY_X = 3  # then y, z

_SERIES_MAX_X = kinematics._SERIES_MAX_X
# Taylor coefficients in x of C, C', C'' and S, S', S'' (the ones kinematics uses).
_C0, _C1, _C2 = (np.ascontiguousarray(c) for c in kinematics._C_COEFFS)
_S0, _S1, _S2 = (np.ascontiguousarray(c) for c in kinematics._S_COEFFS)


@kernel
def _horner(coefficients: FloatArray, x: float) -> float:
    acc = 0.0
    for i in range(coefficients.size - 1, -1, -1):
        acc = acc * x + coefficients[i]
    return acc


@kernel
def shape_functions_at(x: float) -> tuple[float, float, float, float, float, float]:
    """``(C, C', C'', S, S', S'')`` at ``x = phi^2 >= 0`` (see ``kinematics.shape_functions``)."""
    if x < _SERIES_MAX_X:
        return (
            _horner(_C0, x),
            _horner(_C1, x),
            _horner(_C2, x),
            _horner(_S0, x),
            _horner(_S1, x),
            _horner(_S2, x),
        )
    t = math.sqrt(x)
    sin_t = math.sin(t)
    cos_t = math.cos(t)
    one_minus_cos = 1.0 - cos_t
    return (
        one_minus_cos / x,
        (t * sin_t - 2.0 * one_minus_cos) / (2.0 * x * x),
        (x * cos_t - 5.0 * t * sin_t + 8.0 * one_minus_cos) / (4.0 * x * x * x),
        sin_t / t,
        (t * cos_t - sin_t) / (2.0 * x * t),
        (3.0 * sin_t - 3.0 * t * cos_t - x * sin_t) / (4.0 * x * x * t),
    )


@kernel
def tip_position(u0: float, u1: float, length_m: float) -> tuple[float, float, float]:
    """Tip ``(x, y, z)`` [m] of paper eq. (1) for the bending vector ``(u0, u1)`` [rad]."""
    c0, _, _, s0, _, _ = shape_functions_at(u0 * u0 + u1 * u1)
    return length_m * c0 * u0, length_m * c0 * u1, length_m * s0


@kernel
def nominal_terms(
    u0: float,
    u1: float,
    du0: float,
    du1: float,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
) -> tuple[float, float, float, float, float, float, float, float]:
    """Terms of paper eq. (4) at one state: ``(a, b, (F du)_0, (F du)_1, E_0, E_1, psi_0, psi_1)``.

    ``Q = a I + b u u^T`` [kg m^2], ``F du`` and ``E`` [N m] as in ``NominalDynamics._terms``,
    ``psi_f = K u + D du`` [N m].
    """
    length = params[PARAM_LENGTH]
    gx = params[PARAM_GRAVITY_X]
    gy = params[PARAM_GRAVITY_X + 1]
    gz = params[PARAM_GRAVITY_X + 2]
    q = u0 * u0 + u1 * u1
    w = u0 * du0 + u1 * du1
    v = du0 * du0 + du1 * du1
    ug = u0 * gx + u1 * gy
    a = 0.0
    b = 0.0
    coef_du = 0.0
    coef_u = 0.0
    e_xy = 0.0
    e_u = 0.0
    for k in range(fractions.size):
        f = fractions[k]
        f2 = f * f
        mf2 = masses_kg[k] * f2
        mf4 = mf2 * f2
        c0, c1, c2, _, s1, s2 = shape_functions_at(f2 * q)
        a += c0 * c0 * mf4
        b += (c0 * c1 + f2 * c1 * c1 * q + s1 * s1) * mf4 * f2
        alpha = 4.0 * f2 * c1 * w
        beta = 2.0 * f2 * c1 * v + 4.0 * f2 * f2 * c2 * w * w
        gamma = 2.0 * f * (s1 * v + 2.0 * f2 * s2 * w * w)
        coef_du += c0 * alpha * mf4
        coef_u += (c0 * beta + 2.0 * f2 * c1 * (alpha * w + beta * q) + 2.0 * f * s1 * gamma) * mf4
        e_xy += c0 * mf2
        e_u += (2.0 * f2 * c1 * ug + 2.0 * f * s1 * gz) * mf2
    l2 = length * length
    a *= l2
    b *= 4.0 * l2
    coef_du *= l2
    coef_u *= l2
    e_xy *= length
    e_u *= length
    stiffness = params[PARAM_STIFFNESS]
    damping = params[PARAM_DAMPING]
    return (
        a,
        b,
        coef_du * du0 + coef_u * u0,
        coef_du * du1 + coef_u * u1,
        -e_xy * gx - e_u * u0,
        -e_xy * gy - e_u * u1,
        stiffness * u0 + damping * du0,
        stiffness * u1 + damping * du1,
    )


@kernel
def forward_dynamics(
    u0: float,
    u1: float,
    du0: float,
    du1: float,
    tau0: float,
    tau1: float,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
) -> tuple[float, float]:
    """``ddu = Q^-1 (tau - F du - E - psi_f)`` [rad/s^2] (paper eq. (4); Sherman-Morrison)."""
    a, b, fdu0, fdu1, e0, e1, p0, p1 = nominal_terms(u0, u1, du0, du1, fractions, masses_kg, params)
    r0 = tau0 - fdu0 - e0 - p0
    r1 = tau1 - fdu1 - e1 - p1
    scale = b * (u0 * r0 + u1 * r1) / (a + b * (u0 * u0 + u1 * u1))
    return (r0 - scale * u0) / a, (r1 - scale * u1) / a


@kernel
def inverse_dynamics(
    u0: float,
    u1: float,
    du0: float,
    du1: float,
    ddu0: float,
    ddu1: float,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
) -> tuple[float, float]:
    """``tau = Q ddu + F du + E + psi_f`` [N m] (paper eq. (4))."""
    a, b, fdu0, fdu1, e0, e1, p0, p1 = nominal_terms(u0, u1, du0, du1, fractions, masses_kg, params)
    bu_acc = b * (u0 * ddu0 + u1 * ddu1)
    return (
        a * ddu0 + bu_acc * u0 + fdu0 + e0 + p0,
        a * ddu1 + bu_acc * u1 + fdu1 + e1 + p1,
    )


@kernel
def rk4_step(
    u0: float,
    u1: float,
    du0: float,
    du1: float,
    tau0: float,
    tau1: float,
    dt_s: float,
    fractions: FloatArray,
    masses_kg: FloatArray,
    params: FloatArray,
) -> tuple[float, float, float, float]:
    """One classical Runge-Kutta step of eq. (4), ``tau`` held over ``dt_s`` [s]."""
    half = 0.5 * dt_s
    a10, a11 = forward_dynamics(u0, u1, du0, du1, tau0, tau1, fractions, masses_kg, params)
    u20 = u0 + half * du0
    u21 = u1 + half * du1
    v20 = du0 + half * a10
    v21 = du1 + half * a11
    a20, a21 = forward_dynamics(u20, u21, v20, v21, tau0, tau1, fractions, masses_kg, params)
    u30 = u0 + half * v20
    u31 = u1 + half * v21
    v30 = du0 + half * a20
    v31 = du1 + half * a21
    a30, a31 = forward_dynamics(u30, u31, v30, v31, tau0, tau1, fractions, masses_kg, params)
    u40 = u0 + dt_s * v30
    u41 = u1 + dt_s * v31
    v40 = du0 + dt_s * a30
    v41 = du1 + dt_s * a31
    a40, a41 = forward_dynamics(u40, u41, v40, v41, tau0, tau1, fractions, masses_kg, params)
    sixth = dt_s / 6.0
    return (
        u0 + sixth * (du0 + 2.0 * v20 + 2.0 * v30 + v40),
        u1 + sixth * (du1 + 2.0 * v21 + 2.0 * v31 + v41),
        du0 + sixth * (a10 + 2.0 * a20 + 2.0 * a30 + a40),
        du1 + sixth * (a11 + 2.0 * a21 + 2.0 * a31 + a41),
    )
