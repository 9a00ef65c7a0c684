"""Cable tension allocation: generalized torque -> four cable tensions -> servo commands.

Contract cable map (paper eq. (2)-(3)): cable ``i`` at angle ``beta_i``, radius ``r``,
``b_i = [cos beta_i, sin beta_i]``; tensions ``T_i >= 0`` produce the generalized force
``tau = r sum_i T_i b_i``. The rig's four cables form two opposed pairs, ``b_{i+2} = -b_i``,
with the pair directions ``b_0`` and ``b_1`` orthogonal. So ``tau`` splits into two independent
components ``f_0 = tau . b_0 / r`` and ``f_1 = tau . b_1 / r`` [N], and a pair realises ``f``
exactly with the minimum tensions

    T_pull = T_pre + |f|,   T_opposite = T_pre     (T_pre = rig.cable_pretension_n),

the pulling cable being ``i`` for ``f >= 0`` and ``i + 2`` otherwise. This is the
minimum-tension solution of ``tau = r sum T_i b_i`` subject to ``T_i >= T_pre``: each pair's
difference is fixed by ``tau`` and the smaller tension is held at the floor.

Saturation. The largest tension is ``T_max = rig.cable_max_tension_n`` (servo torque limit /
pulley radius), so ``|f_k| <= T_max - T_pre``. If a request exceeds that, the whole ``tau`` is
scaled by one factor ``<= 1`` (its direction is kept, which keeps the bending direction of the
arm rather than distorting it axis by axis), and the result reports ``saturated = True`` and the
torque actually produced.

Servo torques: ``torque_i = T_i * rig.pulley_radius_m`` (positive = pulling the cable in, as for
the contract's servo angle). Position mode: servo angles for a desired bending vector (contract
``q_i = -dl_i / r_p``) plus the extra winding ``(T_i - T_0) / (k_cable r_p)`` that stretches each
cable to its tension (``T_0``: tension already carried at the kinematic angle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model.cables import generalized_force_from_tensions, servo_angles_from_bending_vector
from contiro_model.rig import RigParameters

FloatArray = NDArray[np.float64]

__all__ = [
    'ACTUATION_MODES',
    'AllocationResult',
    'TensionAllocator',
    'position_commands',
    'servo_commands',
    'servo_torques_from_tensions',
]

ACTUATION_MODES = ('position', 'torque')
"""How the four servos are driven: ``position`` (MX-64 position loop, the cable tension is set
through the stretch, see :func:`servo_commands`) or ``torque`` (current-based goal torque)."""

_PAIR_TOL = 1e-9


@dataclass(frozen=True)
class AllocationResult:
    """Outcome of one allocation (shapes for a single request; batched gives leading dims).

    ``tensions_n`` (..., 4) [N], ``torque_nm`` (..., 2) the generalized force the tensions
    produce (equal to the request unless saturated), ``scale`` (...) the factor applied to the
    request (1 when within limits), ``saturated`` True if any request had to be scaled.
    """

    tensions_n: FloatArray
    torque_nm: FloatArray
    scale: FloatArray
    saturated: bool


class TensionAllocator:
    """Closed-form opposed-pair allocation for the four-cable rig (module docstring).

    Raises ValueError at construction if the cable angles are not two orthogonal opposed pairs
    (``b_2 = -b_0``, ``b_3 = -b_1``, ``b_0 . b_1 = 0``) or the tension range is empty.
    """

    def __init__(self, rig: RigParameters) -> None:
        beta = np.asarray(rig.cable_angles_rad, dtype=np.float64)
        if beta.shape != (4,):
            raise ValueError('TensionAllocator needs exactly four cables')
        b = np.stack([np.cos(beta), np.sin(beta)], axis=-1)
        if (
            np.max(np.abs(b[2] + b[0])) > _PAIR_TOL
            or np.max(np.abs(b[3] + b[1])) > _PAIR_TOL
            or abs(float(b[0] @ b[1])) > _PAIR_TOL
        ):
            raise ValueError(
                'rig.cable_angles_rad must form two orthogonal opposed pairs '
                '(beta_2 = beta_0 + pi, beta_3 = beta_1 + pi, beta_1 = beta_0 +- pi/2)'
            )
        self._rig = rig
        self._basis = b  # (4, 2)
        self._radius = rig.cable_hole_radius_m
        self._t_pre = rig.cable_pretension_n
        self._t_max = rig.cable_max_tension_n
        if self._t_max <= self._t_pre:
            raise ValueError(
                f'rig.cable_max_tension_n = {self._t_max} N must exceed '
                f'rig.cable_pretension_n = {self._t_pre} N'
            )

    @property
    def pretension_n(self) -> float:
        return self._t_pre

    @property
    def max_tension_n(self) -> float:
        return self._t_max

    @property
    def max_pair_force_n(self) -> float:
        """Largest pair tension difference ``T_max - T_pre`` [N]."""
        return self._t_max - self._t_pre

    @property
    def max_axis_torque_nm(self) -> float:
        """Largest generalized torque along a pair direction, ``r (T_max - T_pre)`` [N m]."""
        return self._radius * (self._t_max - self._t_pre)

    def allocate(self, torque_nm: ArrayLike) -> AllocationResult:
        """Tensions (..., 4) for generalized torques (..., 2) [N m]; ValueError if non-finite."""
        tau = np.asarray(torque_nm, dtype=np.float64)
        if tau.ndim == 0 or tau.shape[-1] != 2:
            raise ValueError(f'torque_nm must have shape (..., 2), got {tau.shape}')
        if not np.all(np.isfinite(tau)):
            raise ValueError('torque_nm contains NaN or inf')
        # Pre-scale absurdly large requests (direction kept) so nothing below overflows.
        big = np.max(np.abs(tau), axis=-1, keepdims=True)
        pre = np.where(big > 1.0e100, 1.0e100 / np.where(big > 1.0e100, big, 1.0), 1.0)
        tau_s = tau * pre
        b0 = self._basis[0]
        b1 = self._basis[1]
        f0 = (tau_s @ b0) / self._radius
        f1 = (tau_s @ b1) / self._radius
        need = np.maximum(np.abs(f0), np.abs(f1))
        limit = self._t_max - self._t_pre
        scale = np.where(need > limit, limit / np.where(need > limit, need, 1.0), 1.0)
        f0 = f0 * scale
        f1 = f1 * scale
        scale = scale * pre[..., 0]
        t0 = self._t_pre + np.maximum(f0, 0.0)
        t2 = self._t_pre + np.maximum(-f0, 0.0)
        t1 = self._t_pre + np.maximum(f1, 0.0)
        t3 = self._t_pre + np.maximum(-f1, 0.0)
        tensions = np.stack([t0, t1, t2, t3], axis=-1)
        # Guard against rounding pushing a tension past the limits by an ulp.
        tensions = np.clip(tensions, self._t_pre, self._t_max)
        achieved = generalized_force_from_tensions(tensions, self._rig)
        return AllocationResult(
            tensions_n=tensions,
            torque_nm=achieved,
            scale=np.asarray(scale, dtype=np.float64),
            saturated=bool(np.any(scale < 1.0)),
        )


def servo_torques_from_tensions(tensions_n: ArrayLike, rig: RigParameters) -> FloatArray:
    """Servo shaft torques (..., 4) [N m] = ``T_i * rig.pulley_radius_m`` (ValueError if T < 0)."""
    t = np.asarray(tensions_n, dtype=np.float64)
    if t.ndim == 0 or t.shape[-1] != 4:
        raise ValueError(f'tensions_n must have shape (..., 4), got {t.shape}')
    if not np.all(np.isfinite(t)):
        raise ValueError('tensions_n contains NaN or inf')
    if np.any(t < 0.0):
        raise ValueError('cable tensions must be >= 0 N')
    out: FloatArray = t * rig.pulley_radius_m
    return out


def position_commands(
    u_des: ArrayLike,
    rig: RigParameters,
    tensions_n: ArrayLike | None = None,
    *,
    installed_tension_n: float = 0.0,
) -> FloatArray:
    """Servo angle commands (..., 4) [rad] for a desired bending vector (position mode).

    ``q_i = -dl_i(u_des) / r_p + (T_i - T_0) / (k_cable r_p)``: the contract's kinematic servo
    angle (``contiro_model.cables.servo_angles_from_bending_vector``, paper eq. (3)) plus the
    winding that stretches cable ``i`` (stiffness ``rig.cable_stiffness_n_per_m``) to the
    tension ``T_i`` (default ``rig.cable_pretension_n`` on every cable). ``T_0 =
    installed_tension_n`` is the tension a cable already carries at the kinematic angle: 0 per
    the contract (unstretched), ``rig.cable_pretension_n`` for the mock plant, whose cables are
    installed pre-stretched. ``u_des`` must be finite and within ``rig.max_bending_rad``
    (ValueError).
    """
    u = np.asarray(u_des, dtype=np.float64)
    if u.ndim == 0 or u.shape[-1] != 2 or not np.all(np.isfinite(u)):
        raise ValueError(f'u_des must be a finite (..., 2) array, got shape {u.shape}')
    theta = np.linalg.norm(u, axis=-1)
    if np.any(theta > rig.max_bending_rad * (1.0 + 1e-12)):
        raise ValueError(
            f'u_des bending {float(np.max(theta)):.4f} rad exceeds rig.max_bending_rad '
            f'{rig.max_bending_rad:.4f} rad'
        )
    if tensions_n is None:
        t = np.full((*u.shape[:-1], 4), rig.cable_pretension_n)
    else:
        t = np.asarray(tensions_n, dtype=np.float64)
        if t.shape[-1:] != (4,) or not np.all(np.isfinite(t)) or np.any(t < 0.0):
            raise ValueError('tensions_n must be a finite (..., 4) array of tensions >= 0 N')
    t0 = float(installed_tension_n)
    if not math.isfinite(t0) or t0 < 0.0:
        raise ValueError(
            f'installed_tension_n must be finite and >= 0, got {installed_tension_n!r}'
        )
    q = servo_angles_from_bending_vector(u, rig)
    winding = (t - t0) / (rig.cable_stiffness_n_per_m * rig.pulley_radius_m)
    out: FloatArray = q + winding
    if not math.isfinite(float(np.max(np.abs(out)))):
        raise ValueError('position commands are not finite')
    return out


def servo_commands(
    actuation: str,
    u_meas: ArrayLike,
    tensions_n: ArrayLike,
    rig: RigParameters,
    *,
    installed_tension_n: float = 0.0,
) -> FloatArray:
    """The four servo goals (4,) realising the cable tensions ``tensions_n`` (4,) [N].

    ``actuation = 'torque'``: goal torques ``T_i r_p`` [N m] (:func:`servo_torques_from_tensions`).
    ``actuation = 'position'``: goal angles [rad] from :func:`position_commands` at the
    *measured* bending ``u_meas`` (clipped to ``rig.max_bending_rad``): with the shafts there,
    cable ``i`` has exactly the stretch ``T_i / k_cable``, so the tension (hence the generalized
    force, paper eq. (2)-(3)) equals the controller's at the sampling instant; between samples
    the cables act as springs of ``k_cable`` about that pose, and the servo's own position loop
    overcomes its gear friction (which in torque mode is of the order of the pretension torque).
    ``installed_tension_n`` as for :func:`position_commands`. ValueError for an unknown mode or
    bad input.
    """
    if actuation not in ACTUATION_MODES:
        raise ValueError(f'actuation must be one of {ACTUATION_MODES}, got {actuation!r}')
    t = np.asarray(tensions_n, dtype=np.float64)
    if actuation == 'torque':
        return servo_torques_from_tensions(t, rig)
    u = np.asarray(u_meas, dtype=np.float64)
    if u.shape != (2,) or not np.all(np.isfinite(u)):
        raise ValueError(f'u_meas must be a finite (2,) vector, got {u_meas!r}')
    theta = float(np.linalg.norm(u))
    if theta > rig.max_bending_rad:
        u = u * (rig.max_bending_rad / theta)
    return position_commands(u, rig, t, installed_tension_n=installed_tension_n)


def measured_generalized_torque(
    servo_angles_rad: ArrayLike,
    cable_angles_rad: ArrayLike,
    rig: RigParameters,
    *,
    installed_tension_n: float,
) -> FloatArray:
    """The generalized torque (2,) [N m] the cables apply, from what the rig measures: each
    cable's stretch is ``r_p (q_servo - q_cable)`` (the servo's present position against the
    cable encoder's reading of the same cable, both in servo-shaft angle), so its tension is
    ``T_i = max(0, T_0 + k_cable r_p (q_servo_i - q_cable_i))`` (the inverse of
    :func:`position_commands`), and ``tau = psi(T)`` (paper eq. (2)-(4)). ValueError for
    non-finite input."""
    q_servo = np.asarray(servo_angles_rad, dtype=np.float64)
    q_cable = np.asarray(cable_angles_rad, dtype=np.float64)
    if q_servo.shape != (4,) or q_cable.shape != (4,):
        raise ValueError('servo_angles_rad and cable_angles_rad must be (4,) arrays')
    if not (np.all(np.isfinite(q_servo)) and np.all(np.isfinite(q_cable))):
        raise ValueError('measured angles must be finite')
    stretch_m = rig.pulley_radius_m * (q_servo - q_cable)
    tensions = np.maximum(0.0, installed_tension_n + rig.cable_stiffness_n_per_m * stretch_m)
    return generalized_force_from_tensions(tensions, rig)
