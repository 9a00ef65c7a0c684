"""Time-parameterised reference paths: the paper's O- and V-shaped tip paths in joint space.

The paper (Sec. 3, Figs. 6-12) evaluates planning and control on an "O-shaped" continuous path
and a "V-shaped" high-curvature path of the tip. Neither is dimensioned in the paper; the shapes
here are our definitions (defaults in the function signatures):

* O: a circle of the tip's x-y projection, radius 0.2 m, period 20 s, centred on the base axis
  (or on an offset centre), traversed at constant angular speed. With a centred circle the tip
  radius rho is constant, hence so are the bending angle theta and the tip height on the
  constant-curvature (CC) surface z = L sin(theta) / theta.
* V: two straight legs of the x-y projection, start -> vertex -> end, meeting at a sharp turn.
  Each leg is timed by the minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, so the
  tip velocity and acceleration are zero at both ends of each leg, in particular at the vertex:
  the direction change happens at rest and is feasible for the arm.

In both cases the tip height is not free: for a single CC section the x-y projection fixes the
configuration, so the 3-D tip lies on the CC reachable surface (paper eq. (1)).

Joint-space reference. ``u(t)`` is obtained from the tip's x-y projection with
:func:`contiro_model.kinematics.inverse_kinematics`. The derivatives are analytic, obtained by
differentiating ``p_xy(u(t)) = c(t)`` (``c`` = the path's x-y point) twice:

    J(u) du = c',        J(u) ddu = c'' - H(u)[du, du],

where ``J = d p_xy / d u`` is the x-y block of :func:`contiro_model.kinematics.tip_jacobian` and
``H`` the x-y block of the second derivative from
:func:`contiro_model.kinematics.backbone_point_derivatives` at arc fraction 1. ``J`` is
invertible for 0 <= theta < ~2.3 rad, i.e. on the whole rig range (|theta| <= pi/2), including the
straight pose. ``c'`` and ``c''`` are analytic for both paths.

Outside ``[0, duration_s]`` every reference holds its end point: ``t < 0`` gives the start pose,
``t > duration_s`` the final pose, both with zero velocity and acceleration.

Every reference is validated when it is built: on a dense time grid (>= 100 samples per second,
at least 2001) the tip must lie inside the rig's workspace box ``[workspace_min_m,
workspace_max_m]``, the bending vector inside ``|u| <= max_bending_rad``, and the servo speeds
``|dq_i/dt| = (r / pulley_radius) |b_i . du|`` (contract cable map) below
``servo_max_speed_rad_s``; otherwise ``ValueError`` says what and when.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model import kinematics
from contiro_model.rig import RigParameters, load_rig

FloatArray = NDArray[np.float64]
PathFn = Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]]
"""Maps clipped times (...,) to the path's x-y point, velocity and acceleration, each (..., 2)."""

_WORKSPACE_TOL_M = 1e-9

__all__ = [
    'BlendedReference',
    'HoldReference',
    'Reference',
    'TipPathReference',
    'blend_from',
    'hold_reference',
    'min_jerk',
    'o_trajectory',
    'v_trajectory',
]


@runtime_checkable
class Reference(Protocol):
    """A joint-space reference u(t) with derivatives, in bending-vector coordinates (rad)."""

    @property
    def duration_s(self) -> float:
        """Length of the reference [s]; it holds its end point afterwards (may be ``inf``)."""
        ...

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(u, du, ddu)`` at times ``t_s`` (...,), each (..., 2) in rad, rad/s, rad/s^2."""
        ...

    def tip(self, t_s: ArrayLike) -> FloatArray:
        """Tip position in the world frame at times ``t_s`` (...,), shape (..., 3) [m]."""
        ...


def min_jerk(tau: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Minimum-jerk profile ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` and its derivatives d/dtau.

    ``tau`` is clipped to [0, 1]; returns ``(s, ds/dtau, d2s/dtau2)`` (zero slope and curvature at
    both ends).
    """
    x = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    x2 = x * x
    s = x2 * x * (10.0 + x * (-15.0 + 6.0 * x))
    ds = 30.0 * x2 * (1.0 - x) ** 2
    dds = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)
    return s, ds, dds


def _times(t_s: ArrayLike) -> FloatArray:
    t = np.asarray(t_s, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise ValueError('t_s contains NaN or inf')
    return t


def _finite_positive(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f'{name} must be finite and > 0, got {value!r}')
    return v


def _xy(value: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be a finite (x, y) pair in m, got {value!r}')
    return a


def _validation_grid(duration_s: float) -> FloatArray:
    n = max(2001, math.ceil(duration_s * 100.0) + 1)
    grid: FloatArray = np.linspace(0.0, duration_s, n)
    return grid


def _check_feasible(
    ref: Reference, rig: RigParameters, what: str, duration_s: float | None = None
) -> None:
    """Raise ValueError if ``ref`` leaves the workspace, bending limit or servo speed limit.

    Checked on a dense grid over ``[0, duration_s]`` (default ``ref.duration_s``).
    """
    duration = ref.duration_s if duration_s is None else duration_s
    if not math.isfinite(duration):
        duration = 1.0
    t = _validation_grid(duration)
    u, du, _ = ref.sample(t)
    theta = np.linalg.norm(u, axis=-1)
    k = int(np.argmax(theta))
    if theta[k] > rig.max_bending_rad + 1e-12:
        raise ValueError(
            f'{what}: bending |u| = {theta[k]:.4f} rad at t = {t[k]:.3f} s exceeds '
            f'rig.max_bending_rad = {rig.max_bending_rad:.4f} rad'
        )
    tip = ref.tip(t)
    lo = np.asarray(rig.workspace_min_m, dtype=np.float64)
    hi = np.asarray(rig.workspace_max_m, dtype=np.float64)
    for axis, name in enumerate('xyz'):
        below = tip[:, axis] < lo[axis] - _WORKSPACE_TOL_M
        above = tip[:, axis] > hi[axis] + _WORKSPACE_TOL_M
        bad = np.nonzero(below | above)[0]
        if bad.size:
            j = int(bad[0])
            raise ValueError(
                f'{what}: tip {name} = {tip[j, axis]:.4f} m at t = {t[j]:.3f} s is outside the '
                f'rig workspace [{lo[axis]:.3f}, {hi[axis]:.3f}] m'
            )
    beta = np.asarray(rig.cable_angles_rad, dtype=np.float64)
    b = np.stack([np.cos(beta), np.sin(beta)], axis=-1)  # (4, 2)
    servo_speed = np.abs(du @ b.T) * (rig.cable_hole_radius_m / rig.pulley_radius_m)
    flat = int(np.argmax(servo_speed))
    j, i = divmod(flat, servo_speed.shape[1])
    if servo_speed[j, i] > rig.servo_max_speed_rad_s:
        raise ValueError(
            f'{what}: servo {i} speed {servo_speed[j, i]:.3f} rad/s at t = {t[j]:.3f} s exceeds '
            f'rig.servo_max_speed_rad_s = {rig.servo_max_speed_rad_s:.3f} (path too fast)'
        )


class TipPathReference:
    """Joint-space reference tracking a time-parameterised x-y tip path (module docstring).

    ``path`` maps clipped times (...,) to ``(c, c', c'')``, each (..., 2), the path's x-y point
    [m], velocity [m/s] and acceleration [m/s^2]. Validated at construction.
    """

    def __init__(self, path: PathFn, duration_s: float, rig: RigParameters, name: str) -> None:
        self._path = path
        self._duration_s = _finite_positive(duration_s, 'duration_s')
        self._rig = rig
        self.name = name
        try:
            _check_feasible(self, rig, name)
        except ValueError as exc:
            raise ValueError(f'invalid {name} reference: {exc}') from exc

    @property
    def duration_s(self) -> float:
        return self._duration_s

    @property
    def rig(self) -> RigParameters:
        return self._rig

    def path_xy(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The x-y path ``(c, c', c'')`` at ``t_s`` (held, zero derivatives, outside the range)."""
        t = _times(t_s)
        inside = (t >= 0.0) & (t <= self._duration_s)
        c, dc, ddc = self._path(np.clip(t, 0.0, self._duration_s))
        mask = inside[..., None]
        dc_out: FloatArray = np.where(mask, dc, 0.0)
        ddc_out: FloatArray = np.where(mask, ddc, 0.0)
        return c, dc_out, ddc_out

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(u, du, ddu)`` at ``t_s``; analytic derivatives (module docstring)."""
        c, dc, ddc = self.path_xy(t_s)
        length = self._rig.arm_length_m
        tip_xyz = np.concatenate([c, np.zeros((*c.shape[:-1], 1))], axis=-1)
        u = np.asarray(
            kinematics.inverse_kinematics(tip_xyz, length, self._rig.max_bending_rad),
            dtype=np.float64,
        )
        jac = np.asarray(kinematics.tip_jacobian(u, length), dtype=np.float64)[..., :2, :]
        du = np.asarray(np.linalg.solve(jac, dc[..., None])[..., 0], dtype=np.float64)
        _, _, d2p = kinematics.backbone_point_derivatives(u, np.array([1.0]), length)
        hess = np.asarray(d2p, dtype=np.float64)[..., 0, :2, :, :]  # (..., 2, 2, 2)
        quad = np.einsum('...ijk,...j,...k->...i', hess, du, du)
        ddu = np.asarray(np.linalg.solve(jac, (ddc - quad)[..., None])[..., 0], dtype=np.float64)
        return u, du, ddu

    def tip(self, t_s: ArrayLike) -> FloatArray:
        """Tip position (..., 3) [m] on the CC surface above the path's x-y point."""
        u, _, _ = self.sample(t_s)
        out: FloatArray = np.asarray(
            kinematics.tip_position(u, self._rig.arm_length_m), dtype=np.float64
        )
        return out


def o_trajectory(
    radius_m: float = 0.2,
    period_s: float = 20.0,
    *,
    centre_xy_m: ArrayLike = (0.0, 0.0),
    start_angle_rad: float = 0.0,
    revolutions: float = 1.0,
    clockwise: bool = False,
    rig: RigParameters | None = None,
) -> TipPathReference:
    """The paper's O-shaped path: a circle of the tip's x-y projection at constant speed.

    ``c(t) = centre + R [cos phi(t), sin phi(t)]``, ``phi(t) = start_angle + s 2 pi t / period``
    with ``s = +1`` (counter-clockwise seen from +z) or ``-1`` (``clockwise``);
    ``c' = R phi' [-sin phi, cos phi]``, ``c'' = -R phi'^2 [cos phi, sin phi]``.
    ``duration_s = revolutions * period_s``. The path starts at full speed; use
    :func:`blend_from` for a smooth start from the current pose. Raises ValueError for bad
    arguments or a circle outside the rig workspace / bending limit / servo speed.
    """
    rig = load_rig() if rig is None else rig
    r = _finite_positive(radius_m, 'radius_m')
    period = _finite_positive(period_s, 'period_s')
    revs = _finite_positive(revolutions, 'revolutions')
    centre = _xy(centre_xy_m, 'centre_xy_m')
    phi0 = float(start_angle_rad)
    if not math.isfinite(phi0):
        raise ValueError('start_angle_rad must be finite')
    omega = (-1.0 if clockwise else 1.0) * 2.0 * math.pi / period

    def path(t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        phi = phi0 + omega * t
        cs = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        perp = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
        return centre + r * cs, (r * omega) * perp, (-r * omega * omega) * cs

    return TipPathReference(path, revs * period, rig, 'O-shaped')


def v_trajectory(
    start_xy_m: ArrayLike = (-0.15, 0.15),
    vertex_xy_m: ArrayLike = (0.0, -0.1),
    end_xy_m: ArrayLike = (0.15, 0.15),
    *,
    leg_duration_s: float | tuple[float, float] = 5.0,
    vertex_dwell_s: float = 0.0,
    rig: RigParameters | None = None,
) -> TipPathReference:
    """The paper's V-shaped path: start -> vertex -> end, two straight x-y legs, sharp turn.

    Leg k from ``P_a`` to ``P_b`` with duration ``T_k``:
    ``c = P_a + (P_b - P_a) s(tau)``, ``tau = (t - t_k) / T_k``, with the minimum-jerk ``s``
    (:func:`min_jerk`): velocity and acceleration are zero at the start, at the vertex and at the
    end, so the turn at the vertex is taken at rest (feasible despite the corner in the x-y path).
    The peak tip speed on a leg is ``1.875 |P_b - P_a| / T_k``. An optional ``vertex_dwell_s``
    holds the vertex between the legs. ``duration_s = T_1 + dwell + T_2``. Defaults: a V with a
    ~62 deg interior angle, 0.29 m legs, 5 s each. Raises ValueError for degenerate legs, bad
    durations, or a path outside the workspace / bending limit / servo speed.
    """
    rig = load_rig() if rig is None else rig
    p0 = _xy(start_xy_m, 'start_xy_m')
    p1 = _xy(vertex_xy_m, 'vertex_xy_m')
    p2 = _xy(end_xy_m, 'end_xy_m')
    if isinstance(leg_duration_s, tuple):
        if len(leg_duration_s) != 2:
            raise ValueError('leg_duration_s must be a float or a pair of floats')
        t1 = _finite_positive(leg_duration_s[0], 'leg_duration_s[0]')
        t2 = _finite_positive(leg_duration_s[1], 'leg_duration_s[1]')
    else:
        t1 = t2 = _finite_positive(leg_duration_s, 'leg_duration_s')
    dwell = float(vertex_dwell_s)
    if not math.isfinite(dwell) or dwell < 0.0:
        raise ValueError(f'vertex_dwell_s must be finite and >= 0, got {vertex_dwell_s!r}')
    d1 = p1 - p0
    d2 = p2 - p1
    if np.linalg.norm(d1) < 1e-6 or np.linalg.norm(d2) < 1e-6:
        raise ValueError('V-shaped reference: each leg must be longer than 1 um')
    t_second = t1 + dwell

    def path(t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        s1, ds1, dds1 = min_jerk(t / t1)
        s2, ds2, dds2 = min_jerk((t - t_second) / t2)
        first = (t <= t1)[..., None]
        second = (t >= t_second)[..., None]
        c = np.where(first, p0 + d1 * s1[..., None], p1 + d2 * s2[..., None])
        dc = np.where(first, d1 * (ds1 / t1)[..., None], 0.0) + np.where(
            second, d2 * (ds2 / t2)[..., None], 0.0
        )
        ddc = np.where(first, d1 * (dds1 / t1**2)[..., None], 0.0) + np.where(
            second, d2 * (dds2 / t2**2)[..., None], 0.0
        )
        return c, dc, ddc

    return TipPathReference(path, t_second + t2, rig, 'V-shaped')


class HoldReference:
    """Constant reference ``u(t) = u0`` with zero velocity and acceleration, forever."""

    def __init__(self, u0: ArrayLike, rig: RigParameters) -> None:
        u = np.asarray(u0, dtype=np.float64)
        if u.shape != (2,):
            raise ValueError(f'u0 must have shape (2,), got {u.shape}')
        kinematics.validate_bending_vector(u, rig.max_bending_rad)
        self._u0: FloatArray = u.copy()
        self._rig = rig
        try:
            _check_feasible(self, rig, 'hold', 0.0)
        except ValueError as exc:
            raise ValueError(f'invalid hold reference: {exc}') from exc

    @property
    def duration_s(self) -> float:
        return math.inf

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = _times(t_s)
        u = np.broadcast_to(self._u0, (*t.shape, 2)).copy()
        z = np.zeros((*t.shape, 2))
        return u, z, z.copy()

    def tip(self, t_s: ArrayLike) -> FloatArray:
        u, _, _ = self.sample(t_s)
        out: FloatArray = np.asarray(
            kinematics.tip_position(u, self._rig.arm_length_m), dtype=np.float64
        )
        return out


def hold_reference(u0: ArrayLike, rig: RigParameters | None = None) -> HoldReference:
    """Reference that holds the bending vector ``u0`` (rad) with zero velocity, forever.

    Raises ValueError if ``u0`` is not a finite (2,) vector within the bending limit, or its tip
    is outside the rig workspace box.
    """
    return HoldReference(u0, load_rig() if rig is None else rig)


class BlendedReference:
    """``u(t) = u_start + w(t) (u_ref(t) - u_start)``, ``w`` = min-jerk over ``blend_s``.

    ``w(t) = s(t / blend_s)`` (:func:`min_jerk`), ``w = 1`` afterwards, so
    ``du = w du_ref + w' (u_ref - u_start)``,
    ``ddu = w ddu_ref + 2 w' du_ref + w'' (u_ref - u_start)``: at ``t = 0`` the reference starts
    at ``u_start`` at rest (``du = ddu = 0``) whatever the velocity of ``reference`` there, and it
    equals ``reference`` from ``blend_s`` on. Times are the reference's own (no shift).
    """

    def __init__(
        self, u_start: ArrayLike, reference: Reference, blend_s: float, rig: RigParameters
    ) -> None:
        u = np.asarray(u_start, dtype=np.float64)
        if u.shape != (2,):
            raise ValueError(f'u_start must have shape (2,), got {u.shape}')
        kinematics.validate_bending_vector(u, rig.max_bending_rad)
        self._u_start: FloatArray = u.copy()
        self._ref = reference
        self._blend_s = _finite_positive(blend_s, 'blend_s')
        self._rig = rig
        try:
            _check_feasible(self, rig, 'blended', self._blend_s)
        except ValueError as exc:
            raise ValueError(f'invalid blended reference: {exc}') from exc

    @property
    def duration_s(self) -> float:
        return max(self._ref.duration_s, self._blend_s)

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = _times(t_s)
        ur, dur, ddur = self._ref.sample(t)
        s, ds, dds = min_jerk(t / self._blend_s)
        before = t < 0.0
        w = np.where(before, 0.0, s)[..., None]
        dw = np.where(before, 0.0, ds / self._blend_s)[..., None]
        ddw = np.where(before, 0.0, dds / self._blend_s**2)[..., None]
        gap = ur - self._u_start
        u = self._u_start + w * gap
        du = w * dur + dw * gap
        ddu = w * ddur + 2.0 * dw * dur + ddw * gap
        return u, du, ddu

    def tip(self, t_s: ArrayLike) -> FloatArray:
        u, _, _ = self.sample(t_s)
        out: FloatArray = np.asarray(
            kinematics.tip_position(u, self._rig.arm_length_m), dtype=np.float64
        )
        return out


def blend_from(
    u_start: ArrayLike,
    reference: Reference,
    blend_s: float,
    rig: RigParameters | None = None,
) -> BlendedReference:
    """Smooth start of ``reference`` from the current pose ``u_start`` (rad) at rest.

    See :class:`BlendedReference`. The blend is a convex combination in ``u``, so it stays within
    the bending limit; workspace and servo speed are re-validated over ``[0, blend_s]`` (from
    ``blend_s`` on it is ``reference`` itself, validated when that was built) (ValueError).
    """
    return BlendedReference(u_start, reference, blend_s, load_rig() if rig is None else rig)
