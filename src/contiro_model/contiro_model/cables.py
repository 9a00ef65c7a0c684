"""Cable map of the four-cable section (paper eq. (2)-(3)) in bending-vector coordinates.

Cable ``i`` runs through holes at radius ``r`` and angle ``beta_i`` around the backbone,
``b_i = [cos beta_i, sin beta_i]``. Under constant curvature the cable's path is offset from
the backbone's neutral line by ``r cos(alpha - beta_i)`` inside the bending plane (paper
eq. (2)), so its length changes by (paper eq. (3), sign per the project contract)

    dl_i = -r theta cos(alpha - beta_i) = -r (u . b_i),    i.e. dl = A u,  A = -r [b_i^T],

bending toward cable ``i`` shortens it. Servo ``i`` winds cable ``i`` on a pulley of radius
``r_p``: ``q_i = -dl_i / r_p`` (positive = cable pulled in). By virtual work the generalized
force of tensions ``T_i >= 0`` is ``tau = -A^T T = r sum_i T_i b_i``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model.rig import RigParameters

FloatArray = NDArray[np.float64]

__all__ = [
    'bending_vector_from_cable_changes',
    'bending_vector_from_servo_angles',
    'cable_length_changes',
    'cable_matrix',
    'generalized_force_from_tensions',
    'servo_angles_from_bending_vector',
]


def _as_last(value: ArrayLike, size: int, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise ValueError(f'{name} must have shape (..., {size}), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def cable_matrix(rig: RigParameters) -> FloatArray:
    """Cable matrix ``A`` (4, 2) with rows ``-r b_i^T`` so that ``dl = A u`` (paper eq. (3))."""
    beta = np.asarray(rig.cable_angles_rad, dtype=np.float64)
    basis = np.stack([np.cos(beta), np.sin(beta)], axis=-1)
    return -rig.cable_hole_radius_m * basis


def _pseudo_inverse(rig: RigParameters) -> FloatArray:
    a = cable_matrix(rig)
    if np.linalg.matrix_rank(a) < 2:
        raise ValueError('rig.cable_angles_rad do not span the bending plane (A has rank < 2)')
    pinv: FloatArray = np.asarray(np.linalg.pinv(a), dtype=np.float64)
    return pinv


def cable_length_changes(u: ArrayLike, rig: RigParameters) -> FloatArray:
    """Cable length changes ``dl`` (..., 4) [m] for bending vectors ``u`` (..., 2) (eq. (3))."""
    arr = _as_last(u, 2, 'u')
    out: FloatArray = arr @ cable_matrix(rig).T
    return out


def bending_vector_from_cable_changes(dl: ArrayLike, rig: RigParameters) -> FloatArray:
    """Least-squares bending vector (..., 2) from cable length changes ``dl`` (..., 4) (eq. (3)).

    ``u = A^+ dl`` with the Moore-Penrose pseudo-inverse of the cable matrix; inconsistent
    ``dl`` (e.g. cable stretch) is projected onto the two-dimensional image of ``A``.
    """
    arr = _as_last(dl, 4, 'dl')
    out: FloatArray = arr @ _pseudo_inverse(rig).T
    return out


def servo_angles_from_bending_vector(u: ArrayLike, rig: RigParameters) -> FloatArray:
    """Servo shaft angles ``q`` (..., 4) [rad], ``q_i = -dl_i / r_p`` (eq. (3) + pulley)."""
    out: FloatArray = -cable_length_changes(u, rig) / rig.pulley_radius_m
    return out


def bending_vector_from_servo_angles(q: ArrayLike, rig: RigParameters) -> FloatArray:
    """Least-squares bending vector (..., 2) from servo angles ``q`` (..., 4) [rad] (eq. (3))."""
    arr = _as_last(q, 4, 'q')
    return bending_vector_from_cable_changes(-arr * rig.pulley_radius_m, rig)


def generalized_force_from_tensions(tensions_n: ArrayLike, rig: RigParameters) -> FloatArray:
    """Generalized force ``tau = r sum_i T_i b_i`` (..., 2) [N m] from tensions (..., 4) [N].

    This is ``-A^T T`` (virtual work of eq. (3)), the ``psi`` of paper eq. (4). Cables can only
    pull: a negative tension raises ``ValueError``.
    """
    arr = _as_last(tensions_n, 4, 'tensions_n')
    if np.any(arr < 0.0):
        raise ValueError(f'cable tensions must be >= 0 N, got min {float(np.min(arr)):.6g} N')
    out: FloatArray = -(arr @ cable_matrix(rig))
    return out
