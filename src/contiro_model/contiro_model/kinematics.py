"""Constant-curvature kinematics in bending-vector coordinates (paper eq. (1)).

The arm is one constant-curvature section of length ``L`` whose base sits at the world origin
with the straight backbone along +z. The paper describes a configuration by ``h = [theta,
alpha]`` (bending angle, bending-plane angle); internally we use the bending vector

    u = theta * [cos alpha, sin alpha]          (rad),

which has no singularity at the straight pose ``theta = 0``.

Paper eq. (1) gives the tip as ``(L/theta) * [cos a (1 - cos theta), sin a (1 - cos theta),
sin theta]`` (the paper prints ``d/dtheta`` where ``L/theta`` is meant). The point at arc length
``s = f L`` (``f`` in [0, 1]) is the tip of a section of length ``s`` bent by ``phi = f |u|``,
so with ``w = f u`` (``|w| = phi``)

    p_xy(s) = s * C(phi^2) * w = L f^2 C(f^2 |u|^2) u,
    p_z(s)  = s * S(phi^2)     = L f   S(f^2 |u|^2),

where ``C(x) = (1 - cos sqrt(x)) / x`` and ``S(x) = sin(sqrt(x)) / sqrt(x)`` are entire (even)
functions of ``phi``. Evaluating them and their derivatives with respect to ``x = phi^2`` by a
Taylor series for small ``x`` and in closed form elsewhere keeps positions, Jacobians and second
derivatives accurate to a few ulp and smooth through ``u = 0``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    'FloatArray',
    'backbone_point_derivatives',
    'backbone_points',
    'bending_vector_to_config',
    'config_to_bending_vector',
    'inverse_kinematics',
    'quaternion_xyzw_from_rotation',
    'shape_functions',
    'tip_jacobian',
    'tip_position',
    'tip_rotation',
    'validate_bending_vector',
]

# Below this x = phi^2 the Taylor series is used (closed forms lose digits to cancellation).
_SERIES_MAX_X = 4.0
_SERIES_TERMS = 12

# Bending angle at which the radial tip distance L (1 - cos theta) / theta peaks
# (theta = 2 tan(theta / 2)); the x-y projection is one-to-one only below it.
_RADIAL_PEAK_THETA = 2.3311223704144226

# Relative slack on the bending limit so that exact round trips at the limit pass.
_LIMIT_RTOL = 1e-12


def _series(sign_offset: int) -> FloatArray:
    """Taylor coefficients in x of C (offset 2) or S (offset 1): (-1)^n / (2n + offset)!."""
    return np.array(
        [(-1.0) ** n / math.factorial(2 * n + sign_offset) for n in range(_SERIES_TERMS + 2)],
        dtype=np.float64,
    )


def _derivative_coefficients(coefficients: FloatArray, order: int) -> FloatArray:
    out = coefficients.copy()
    for _ in range(order):
        out = out[1:] * np.arange(1, out.size, dtype=np.float64)
    return out[:_SERIES_TERMS]


_C_COEFFS = [_derivative_coefficients(_series(2), k) for k in range(3)]
_S_COEFFS = [_derivative_coefficients(_series(1), k) for k in range(3)]


def _coefficient_matrix(order: int) -> FloatArray:
    """Columns: Taylor coefficients in x of C, C', .., C^(order), S, S', .., S^(order)."""
    columns = [_C_COEFFS[k] for k in range(order + 1)] + [_S_COEFFS[k] for k in range(order + 1)]
    return np.stack(columns, axis=-1)


_COEFF_MATRICES = [_coefficient_matrix(k) for k in range(3)]


def shape_functions(x: ArrayLike, order: int = 2) -> tuple[list[FloatArray], list[FloatArray]]:
    """``C(x) = (1 - cos t)/x`` and ``S(x) = sin(t)/t`` (``t = sqrt(x)``) with derivatives.

    Returns ``([C, C', ..], [S, S', ..])`` up to the ``order``-th derivative (0..2) with respect
    to ``x = phi^2 >= 0``: the smooth even shape functions of paper eq. (1) in bending-vector
    form. A Taylor series (12 terms, one einsum over the powers of x) is used for ``x < 4`` and the
    closed forms above, so the values are accurate to a few ulp and smooth through ``x = 0``.
    """
    if order not in (0, 1, 2):
        raise ValueError(f'order must be 0, 1 or 2, got {order!r}')
    xa = np.asarray(x, dtype=np.float64)
    if np.any(xa < 0.0):
        raise ValueError('shape_functions: x = phi^2 must be >= 0')
    small = xa < _SERIES_MAX_X
    xs = np.minimum(xa, _SERIES_MAX_X)
    powers = np.empty((_SERIES_TERMS, xs.size), dtype=np.float64)
    powers[0] = 1.0
    flat = xs.reshape(-1)
    for n in range(1, _SERIES_TERMS):
        np.multiply(powers[n - 1], flat, out=powers[n])
    # einsum, not BLAS: a threaded gemm on this thin product stalls on a busy machine.
    series = np.einsum('nk,nm->km', _COEFF_MATRICES[order], powers).reshape(
        2 * order + 2, *xs.shape
    )
    values = [series[k] for k in range(2 * order + 2)]
    if not np.all(small):
        xl = np.where(small, _SERIES_MAX_X, xa)
        t = np.sqrt(xl)
        sin_t = np.sin(t)
        cos_t = np.cos(t)
        closed_c = [(1.0 - cos_t) / xl]
        closed_s = [sin_t / t]
        if order >= 1:
            closed_c.append((t * sin_t - 2.0 * (1.0 - cos_t)) / (2.0 * xl * xl))
            closed_s.append((t * cos_t - sin_t) / (2.0 * xl * t))
        if order >= 2:
            closed_c.append((xl * cos_t - 5.0 * t * sin_t + 8.0 * (1.0 - cos_t)) / (4.0 * xl**3))
            closed_s.append((3.0 * sin_t - 3.0 * t * cos_t - xl * sin_t) / (4.0 * xl * xl * t))
        closed = closed_c + closed_s
        values = [np.where(small, v, c) for v, c in zip(values, closed, strict=True)]
    return values[: order + 1], values[order + 1 :]


def _as_bending_vector(u: ArrayLike, name: str = 'u') -> FloatArray:
    arr = np.asarray(u, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f'{name} must have shape (..., 2), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def _check_length(length_m: float) -> float:
    length = float(length_m)
    if not math.isfinite(length) or length <= 0.0:
        raise ValueError(f'length_m must be finite and > 0, got {length_m!r}')
    return length


def _as_fractions(arc_fractions: ArrayLike) -> FloatArray:
    fractions = np.asarray(arc_fractions, dtype=np.float64)
    if fractions.ndim != 1 or fractions.size == 0:
        raise ValueError(f'arc_fractions must be a non-empty 1-D array, got {fractions.shape}')
    if not np.all(np.isfinite(fractions)) or np.any(fractions < 0.0) or np.any(fractions > 1.0):
        raise ValueError('arc_fractions must be finite and within [0, 1]')
    return fractions


def validate_bending_vector(u: ArrayLike, max_bending_rad: float) -> FloatArray:
    """Check a bending vector ``u`` (..., 2): finite and ``|u| <= max_bending_rad``.

    Returns ``u`` as a float array; raises ``ValueError`` naming the problem otherwise. The
    limit is the mechanical bending limit ``|theta|`` of the paper (Sec. 3.1, +-90 deg).
    """
    arr = _as_bending_vector(u)
    limit = float(max_bending_rad)
    if not math.isfinite(limit) or limit <= 0.0:
        raise ValueError(f'max_bending_rad must be finite and > 0, got {max_bending_rad!r}')
    theta = np.hypot(arr[..., 0], arr[..., 1])
    if np.any(theta > limit * (1.0 + _LIMIT_RTOL)):
        raise ValueError(
            f'bending |u| = {float(np.max(theta)):.6g} rad exceeds max_bending_rad = {limit:.6g}'
        )
    return arr


def config_to_bending_vector(h: ArrayLike) -> FloatArray:
    """Paper configuration ``h = [theta, alpha]`` (..., 2) -> bending vector ``u`` (..., 2).

    ``u = theta [cos alpha, sin alpha]``; ``theta`` must be >= 0 and everything finite.
    """
    arr = _as_bending_vector(h, 'h')
    theta = arr[..., 0]
    if np.any(theta < 0.0):
        raise ValueError('h[..., 0] (theta) must be >= 0')
    alpha = arr[..., 1]
    return np.stack([theta * np.cos(alpha), theta * np.sin(alpha)], axis=-1)


def bending_vector_to_config(u: ArrayLike) -> FloatArray:
    """Bending vector ``u`` (..., 2) -> ``h = [theta, alpha]`` with ``alpha = 0`` at ``theta = 0``.

    ``theta = |u|``, ``alpha = atan2(uy, ux)`` in (-pi, pi].
    """
    arr = _as_bending_vector(u)
    theta = np.hypot(arr[..., 0], arr[..., 1])
    alpha = np.where(theta > 0.0, np.arctan2(arr[..., 1], arr[..., 0]), 0.0)
    return np.stack([theta, alpha], axis=-1)


def backbone_points(u: ArrayLike, arc_fractions: ArrayLike, length_m: float) -> FloatArray:
    """Backbone points (..., M, 3) [m] at arc lengths ``s = f L`` (paper eq. (1) with L -> s).

    ``u`` (..., 2) is the bending vector [rad], ``arc_fractions`` (M,) the fractions ``f`` in
    [0, 1], ``length_m`` the backbone length ``L``.
    """
    arr = _as_bending_vector(u)
    fractions = _as_fractions(arc_fractions)
    length = _check_length(length_m)
    f = fractions
    q = np.sum(arr * arr, axis=-1)[..., None]  # (..., 1)
    x = f * f * q  # (..., M)
    (c,), (s,) = shape_functions(x, 0)
    scale_xy = length * f * f * c  # (..., M)
    xy = scale_xy[..., None] * arr[..., None, :]
    z = length * f * s
    return np.concatenate([xy, z[..., None]], axis=-1)


def backbone_point_derivatives(
    u: ArrayLike, arc_fractions: ArrayLike, length_m: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Backbone points and their analytic first and second derivatives w.r.t. ``u``.

    Returns ``p`` (..., M, 3), ``dp_du`` (..., M, 3, 2) with ``dp_du[..., i, a] = dp_i/du_a``
    and ``d2p_du2`` (..., M, 3, 2, 2) with ``d2p_du2[..., i, a, b] = d2p_i/du_a du_b``
    (paper eq. (1) in bending-vector coordinates, see the module docstring). With
    ``x = f^2 |u|^2``:

        dp_xy/du   = L f^2 (C I + 2 f^2 C' u u^T)
        dp_z/du    = 2 L f^3 S' u^T
        d2p_i/du_a du_b (i in x, y) = L f^2 (2 f^2 C' (d_ia u_b + d_ib u_a + d_ab u_i)
                                             + 4 f^4 C'' u_i u_a u_b)
        d2p_z/du_a du_b = 2 L f^3 (S' d_ab + 2 f^2 S'' u_a u_b)
    """
    arr = _as_bending_vector(u)
    f = _as_fractions(arc_fractions)
    length = _check_length(length_m)
    q = np.sum(arr * arr, axis=-1)[..., None]
    f2 = f * f
    x = f2 * q
    (c0, c1, c2), (s0, s1, s2) = shape_functions(x, 2)
    ue = arr[..., None, :]  # (..., 1, 2)
    eye = np.eye(2)

    p_xy = (length * f2 * c0)[..., None] * ue
    p_z = length * f * s0
    p = np.concatenate([p_xy, p_z[..., None]], axis=-1)

    uu = ue[..., :, None] * ue[..., None, :]  # (..., 1, 2, 2)
    j_xy = (length * f2)[..., None, None] * (
        c0[..., None, None] * eye + (2.0 * f2 * c1)[..., None, None] * uu
    )
    j_z = (2.0 * length * f2 * f * s1)[..., None] * ue  # (..., M, 2)
    jac = np.concatenate([j_xy, j_z[..., None, :]], axis=-2)

    # Second derivatives of the x-y rows: sym(delta_ia u_b) + delta_ab u_i terms.
    d_u = eye[:, :, None] * ue[..., None, None, :]  # delta_ia u_b  (..., 1, 2, 2, 2)
    sym = d_u + np.swapaxes(d_u, -1, -2) + eye[None, :, :] * ue[..., :, None, None]
    uuu = ue[..., :, None, None] * uu[..., None, :, :]  # u_i u_a u_b (..., 1, 2, 2, 2)
    h_xy = (length * f2)[..., None, None, None] * (
        (2.0 * f2 * c1)[..., None, None, None] * sym
        + (4.0 * f2 * f2 * c2)[..., None, None, None] * uuu
    )
    h_z = (2.0 * length * f2 * f)[..., None, None] * (
        s1[..., None, None] * eye + (2.0 * f2 * s2)[..., None, None] * uu
    )
    hess = np.concatenate([h_xy, h_z[..., None, :, :]], axis=-3)
    return p, jac, hess


def tip_position(u: ArrayLike, length_m: float) -> FloatArray:
    """Tip position (..., 3) [m] of the constant-curvature backbone (paper eq. (1))."""
    return backbone_points(u, np.ones(1), length_m)[..., 0, :]


def tip_jacobian(u: ArrayLike, length_m: float) -> FloatArray:
    """Tip Jacobian ``d tip / d u`` (..., 3, 2) [m/rad] (derivative of paper eq. (1))."""
    return backbone_point_derivatives(u, np.ones(1), length_m)[1][..., 0, :, :]


def tip_rotation(u: ArrayLike, length_m: float) -> FloatArray:
    """Rotation (..., 3, 3) of the tip frame in the world (constant curvature, paper eq. (1)).

    The tip frame is the base frame rotated by ``theta`` about the bending axis, i.e. the
    rotation vector ``k = (-uy, ux, 0)`` (Rodrigues: ``R = I + S K + C K^2`` with ``K = [k]x``,
    ``S = sin(theta)/theta``, ``C = (1 - cos theta)/theta^2``). Its z axis is the backbone
    tangent at the tip. ``length_m`` is validated but the rotation does not depend on it.
    """
    arr = _as_bending_vector(u)
    _check_length(length_m)
    q = np.sum(arr * arr, axis=-1)
    (c,), (s,) = shape_functions(q, 0)
    ux = arr[..., 0]
    uy = arr[..., 1]
    zero = np.zeros_like(ux)
    # K = [k]x for k = (-uy, ux, 0).
    k_mat = np.stack(
        [
            np.stack([zero, zero, ux], axis=-1),
            np.stack([zero, zero, uy], axis=-1),
            np.stack([-ux, -uy, zero], axis=-1),
        ],
        axis=-2,
    )
    k2 = k_mat @ k_mat
    rot: FloatArray = np.eye(3) + s[..., None, None] * k_mat + c[..., None, None] * k2
    return rot


def quaternion_xyzw_from_rotation(rotation: ArrayLike) -> FloatArray:
    """Unit quaternion ``[x, y, z, w]`` (ROS order, ``w >= 0``) of a rotation matrix (3, 3).

    Shepperd's method: the largest of ``w, x, y, z`` is taken from the diagonal, the others from
    off-diagonal sums, so no branch divides by a small number. Written out rather than taken
    from ``scipy.spatial.transform.Rotation.from_matrix`` (the tests' reference), which first
    projects the matrix onto SO(3) and takes 42 us a call against 3 us; the mock and the nodes
    call this for every IMU frame and pose they publish.
    """
    m = np.asarray(rotation, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f'rotation must have shape (3, 3), got {m.shape}')
    trace = float(m[0, 0] + m[1, 1] + m[2, 2])
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], 0.25 * s * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s * s, m[0, 1] + m[1, 0], m[0, 2] + m[2, 0], m[2, 1] - m[1, 2])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = (m[0, 1] + m[1, 0], 0.25 * s * s, m[1, 2] + m[2, 1], m[0, 2] - m[2, 0])
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = (m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 0.25 * s * s, m[1, 0] - m[0, 1])
    # Every component above is the quaternion times s; normalising removes that factor.
    out = np.array(q, dtype=np.float64)
    out /= np.linalg.norm(out)
    if out[3] < 0.0:
        out = -out
    return out


def _radial_ratio(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """g(theta) = (1 - cos theta)/theta = theta C(theta^2) and its derivative."""
    (c0, c1), _ = shape_functions(theta * theta, 1)
    return theta * c0, c0 + 2.0 * theta * theta * c1


def inverse_kinematics(tip_xyz: ArrayLike, length_m: float, max_bending_rad: float) -> FloatArray:
    """Bending vector ``u`` (..., 2) that puts the tip above ``tip_xyz[..., :2]`` (eq. (1)).

    Uses the x-y projection: the radial distance ``rho = L (1 - cos theta)/theta`` is strictly
    increasing for ``theta`` in [0, 2.3311] (it peaks there), so ``theta`` is found by a
    safeguarded bisection/Newton solve and ``u = xy / (L C(theta^2))`` (singularity-free at the
    axis). If ``max_bending_rad`` exceeds the peak, the two candidate angles are told apart by
    the tip z coordinate. ``tip_xyz[..., 2]`` is otherwise ignored. Raises ``ValueError`` when
    the point is not reachable within ``max_bending_rad`` or the input is not finite.
    """
    tip = np.asarray(tip_xyz, dtype=np.float64)
    if tip.ndim == 0 or tip.shape[-1] != 3:
        raise ValueError(f'tip_xyz must have shape (..., 3), got {tip.shape}')
    if not np.all(np.isfinite(tip)):
        raise ValueError('tip_xyz contains NaN or inf')
    length = _check_length(length_m)
    limit = float(max_bending_rad)
    if not math.isfinite(limit) or limit <= 0.0 or limit > math.pi:
        raise ValueError(f'max_bending_rad must be in (0, pi], got {max_bending_rad!r}')
    xy = tip[..., :2]
    rho = np.hypot(xy[..., 0], xy[..., 1]) / length
    low_limit = min(limit, _RADIAL_PEAK_THETA)
    rho_reach = float(_radial_ratio(np.array(low_limit))[0])
    if np.any(rho > rho_reach * (1.0 + _LIMIT_RTOL)):
        raise ValueError(
            f'tip radial distance {float(np.max(rho)) * length:.6g} m is not reachable '
            f'(max {rho_reach * length:.6g} m for L = {length} m, '
            f'max_bending_rad = {limit:.6g})'
        )
    rho = np.minimum(rho, rho_reach)
    theta = _solve_radial(rho, 0.0, low_limit)
    if limit > _RADIAL_PEAK_THETA:
        upper = rho >= float(_radial_ratio(np.array(limit))[0])
        if np.any(upper):
            theta_hi = _solve_radial(rho, _RADIAL_PEAK_THETA, limit, decreasing=True)
            z_lo = np.sin(theta) / np.where(theta > 0, theta, 1.0)
            z_lo = np.where(theta > 0, z_lo, 1.0)
            z_hi = np.sin(theta_hi) / theta_hi
            target = tip[..., 2] / length
            pick_hi = upper & (np.abs(z_hi - target) < np.abs(z_lo - target))
            theta = np.where(pick_hi, theta_hi, theta)
    (c,), _ = shape_functions(theta * theta, 0)
    out: FloatArray = xy / (length * c)[..., None]
    return out


def _solve_radial(rho: FloatArray, lo: float, hi: float, *, decreasing: bool = False) -> FloatArray:
    """theta in [lo, hi] with g(theta) = rho, g monotonic there (bisection, then Newton)."""
    a = np.full_like(rho, lo)
    b = np.full_like(rho, hi)
    for _ in range(60):
        mid = 0.5 * (a + b)
        g_mid, _ = _radial_ratio(mid)
        below = (g_mid > rho) if decreasing else (g_mid < rho)
        a = np.where(below, mid, a)
        b = np.where(below, b, mid)
    theta = 0.5 * (a + b)
    for _ in range(2):
        g, dg = _radial_ratio(theta)
        safe = np.abs(dg) > 1e-3
        step = np.where(safe, (g - rho) / np.where(safe, dg, 1.0), 0.0)
        theta = np.clip(theta - step, lo, hi)
    return theta
