"""Obstacles of the mock rig: static spheres and vertical cylinders, a slider-borne dynamic one.

The paper's rig (Sec. 3.1) has static obstacles of 50 mm diameter and a dynamic obstacle on a
linear slider (<= 0.5 m/s, +-0.1 mm). Everything here is ROS-free ground truth for the mock:

* signed distances of points to every obstacle (``signed_distance``), used for the clearance of
  the backbone (sampled points, disk radius subtracted) and the contact flag;
* the HC-SR04 beam: the nearest obstacle surface inside a cone of full angle ``fov`` around the
  tip sensor axis (``cone_range``); spheres are solved in closed form, cylinders by casting a
  fan of rays over the cone (centre ray, rings at 1/2 and 1 of the half angle).

Slider motion is a closed-form function of time (no state), so the planner's ground truth and
the plant agree exactly: ``constant`` (constant speed from the start position, stops at the
limit), ``back_and_forth`` (triangle wave between the limits) and ``stop_and_go`` (the
triangle wave, advancing only during ``go_s`` out of every ``go_s + stop_s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    'CylinderShape',
    'Obstacle',
    'ObstacleField',
    'ObstacleSnapshot',
    'SliderMotion',
    'SphereShape',
    'cone_ray_directions',
]

SliderProfile = Literal['constant', 'back_and_forth', 'stop_and_go']
_PROFILES = ('constant', 'back_and_forth', 'stop_and_go')


def _vec3(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f'{name} must have shape (3,), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def _positive(value: float, name: str) -> float:
    out = float(value)
    if not math.isfinite(out) or out <= 0.0:
        raise ValueError(f'{name} must be finite and > 0, got {value!r}')
    return out


@dataclass(frozen=True)
class SphereShape:
    """A sphere of ``radius_m`` centred on the obstacle position."""

    radius_m: float

    def __post_init__(self) -> None:
        _positive(self.radius_m, 'radius_m')


@dataclass(frozen=True)
class CylinderShape:
    """A vertical (world z) capped cylinder: ``radius_m``, from ``z_min_m`` to ``z_max_m``.

    The heights are relative to the obstacle position's z (the position is the axis point at
    height 0 of the cylinder frame; a post standing on the table at the base height has
    ``z_min_m = 0``).
    """

    radius_m: float
    z_min_m: float = 0.0
    z_max_m: float = 0.6

    def __post_init__(self) -> None:
        _positive(self.radius_m, 'radius_m')
        if not (math.isfinite(self.z_min_m) and math.isfinite(self.z_max_m)):
            raise ValueError('cylinder z_min_m / z_max_m must be finite')
        if self.z_max_m <= self.z_min_m:
            raise ValueError(f'cylinder z_max_m ({self.z_max_m}) must exceed z_min_m')


Shape = SphereShape | CylinderShape


@dataclass(frozen=True)
class SliderMotion:
    """Linear slider: position ``origin + axis * s(t)`` with ``s`` in ``[s_min_m, s_max_m]``.

    ``speed_m_s`` is the travel speed (validated by the caller against the rig's slider limit),
    ``s0_m`` the start position, ``direction`` +1/-1 the initial direction, ``t0_s`` the time
    the motion starts (position ``s0_m`` before). ``go_s``/``stop_s`` only for ``stop_and_go``.
    """

    origin_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    s_min_m: float
    s_max_m: float
    speed_m_s: float
    profile: SliderProfile = 'back_and_forth'
    s0_m: float | None = None
    direction: int = 1
    t0_s: float = 0.0
    go_s: float = 1.0
    stop_s: float = 1.0

    def __post_init__(self) -> None:
        axis = _vec3(self.axis, 'slider axis')
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:
            raise ValueError('slider axis must be non-zero')
        _vec3(self.origin_m, 'slider origin_m')
        if not (math.isfinite(self.s_min_m) and math.isfinite(self.s_max_m)):
            raise ValueError('slider limits must be finite')
        if self.s_max_m <= self.s_min_m:
            raise ValueError(f'slider s_max_m ({self.s_max_m}) must exceed s_min_m')
        if not math.isfinite(self.speed_m_s) or self.speed_m_s < 0.0:
            raise ValueError(f'slider speed_m_s must be finite and >= 0, got {self.speed_m_s}')
        if self.profile not in _PROFILES:
            raise ValueError(f'slider profile must be one of {_PROFILES}, got {self.profile!r}')
        start = self.start_m
        if not self.s_min_m <= start <= self.s_max_m:
            raise ValueError(f'slider s0_m = {start} outside [{self.s_min_m}, {self.s_max_m}]')
        if self.direction not in (-1, 1):
            raise ValueError(f'slider direction must be +1 or -1, got {self.direction!r}')
        if self.profile == 'stop_and_go':
            _positive(self.go_s, 'slider go_s')
            if not math.isfinite(self.stop_s) or self.stop_s < 0.0:
                raise ValueError(f'slider stop_s must be finite and >= 0, got {self.stop_s}')

    @property
    def start_m(self) -> float:
        """Start position along the axis [m] (default: the middle of the travel)."""
        return 0.5 * (self.s_min_m + self.s_max_m) if self.s0_m is None else float(self.s0_m)

    @property
    def unit_axis(self) -> FloatArray:
        """The slider axis as a unit vector (3,)."""
        axis = np.asarray(self.axis, dtype=np.float64)
        out: FloatArray = axis / np.linalg.norm(axis)
        return out

    def _motion_time(self, t_s: float) -> tuple[float, bool]:
        """Time spent moving since ``t0_s`` and whether the slider is moving at ``t_s``."""
        t = t_s - self.t0_s
        if t <= 0.0:
            return 0.0, False
        if self.profile != 'stop_and_go':
            return t, True
        period = self.go_s + self.stop_s
        cycles = math.floor(t / period)
        phase = t - cycles * period
        return cycles * self.go_s + min(phase, self.go_s), phase < self.go_s

    def position_along(self, t_s: float) -> tuple[float, float]:
        """Slider coordinate ``s`` [m] and its rate [m/s] at ``t_s`` (closed form)."""
        tau, moving = self._motion_time(float(t_s))
        v = self.speed_m_s
        lo, hi = self.s_min_m, self.s_max_m
        start = self.start_m
        if self.profile == 'constant':
            s = start + self.direction * v * tau
            if s >= hi:
                return hi, 0.0
            if s <= lo:
                return lo, 0.0
            return s, (self.direction * v if moving else 0.0)
        span = hi - lo
        if span <= 0.0 or v == 0.0:
            return start, 0.0
        # Unfold the triangle wave on a circle of circumference 2 span.
        x0 = (start - lo) if self.direction > 0 else (2.0 * span - (start - lo))
        x = (x0 + v * tau) % (2.0 * span)
        if x <= span:
            return lo + x, (v if moving else 0.0)
        return lo + 2.0 * span - x, (-v if moving else 0.0)

    def position(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """World position (3,) [m] and velocity (3,) [m/s] of the slider carriage at ``t_s``."""
        s, ds = self.position_along(t_s)
        axis = self.unit_axis
        origin = np.asarray(self.origin_m, dtype=np.float64)
        return origin + s * axis, ds * axis


@dataclass(frozen=True)
class Obstacle:
    """One obstacle: ``shape`` at ``position_m`` (static) or carried by ``slider`` (dynamic)."""

    obstacle_id: str
    shape: Shape
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    slider: SliderMotion | None = None

    def __post_init__(self) -> None:
        if not self.obstacle_id:
            raise ValueError('obstacle_id must be a non-empty string')
        _vec3(self.position_m, 'obstacle position_m')

    def state(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Position (3,) and velocity (3,) of the obstacle's reference point at ``t_s``."""
        if self.slider is None:
            return np.asarray(self.position_m, dtype=np.float64), np.zeros(3)
        return self.slider.position(t_s)


@dataclass(frozen=True)
class ObstacleSnapshot:
    """Ground truth of one obstacle at one time (for /obstacles/odom and /mock/...)."""

    obstacle_id: str
    kind: str  # 'sphere' | 'cylinder'
    dynamic: bool
    position_m: FloatArray
    velocity_m_s: FloatArray
    radius_m: float
    z_min_m: float  # cylinder extent (absolute world z); sphere: centre -/+ radius
    z_max_m: float


def _sdf_sphere(points: FloatArray, centre: FloatArray, radius: float) -> FloatArray:
    out: FloatArray = np.linalg.norm(points - centre, axis=-1) - radius
    return out


def _sdf_cylinder(points: FloatArray, base: FloatArray, shape: CylinderShape) -> FloatArray:
    rel = points - base
    radial = np.hypot(rel[..., 0], rel[..., 1]) - shape.radius_m
    mid = 0.5 * (shape.z_min_m + shape.z_max_m)
    half = 0.5 * (shape.z_max_m - shape.z_min_m)
    axial = np.abs(rel[..., 2] - mid) - half
    outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
    inside = np.minimum(np.maximum(radial, axial), 0.0)
    out: FloatArray = outside + inside
    return out


def cone_ray_directions(axis: FloatArray, half_angle_rad: float, azimuths: int = 8) -> FloatArray:
    """Unit ray directions (K, 3) spanning a cone around ``axis``: centre + two rings."""
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    phis = np.arange(azimuths) * (2.0 * math.pi / azimuths)
    rays = [a[None, :]]
    for frac in (0.5, 1.0):
        ang = frac * half_angle_rad
        ring = math.cos(ang) * a[None, :] + math.sin(ang) * (
            np.cos(phis)[:, None] * e1 + np.sin(phis)[:, None] * e2
        )
        rays.append(ring)
    return np.concatenate(rays, axis=0)


def _sphere_cone_range(
    origin: FloatArray, axis: FloatArray, half: float, centre: FloatArray, radius: float
) -> float:
    """Nearest distance from ``origin`` to the sphere surface inside the cone (inf if none)."""
    d = centre - origin
    dist = float(np.linalg.norm(d))
    if dist <= radius:
        return 0.0
    cos_g = float(np.dot(d, axis)) / dist
    gamma = math.acos(max(-1.0, min(1.0, cos_g)))
    if gamma <= half:
        return dist - radius
    off = gamma - half  # angle between the centre direction and the nearest cone generator
    if off >= 0.5 * math.pi:
        return math.inf
    h = dist * math.sin(off)
    if h >= radius:
        return math.inf
    return dist * math.cos(off) - math.sqrt(radius * radius - h * h)


def _cylinder_ray_range(
    origin: FloatArray, rays: FloatArray, base: FloatArray, shape: CylinderShape
) -> float:
    """Nearest hit of the rays (K, 3) with the capped vertical cylinder (inf if none)."""
    o = origin - base
    zlo, zhi, r = shape.z_min_m, shape.z_max_m, shape.radius_m
    if math.hypot(o[0], o[1]) <= r and zlo <= o[2] <= zhi:
        return 0.0
    dx, dy, dz = rays[:, 0], rays[:, 1], rays[:, 2]
    best = math.inf
    # Lateral surface: |o_xy + t d_xy| = r.
    a = dx * dx + dy * dy
    b = 2.0 * (o[0] * dx + o[1] * dy)
    c = o[0] * o[0] + o[1] * o[1] - r * r
    disc = b * b - 4.0 * a * c
    ok = (a > 1e-12) & (disc >= 0.0)
    if np.any(ok):
        sq = np.sqrt(np.where(ok, disc, 0.0))
        a_safe = np.where(ok, a, 1.0)
        for t in ((-b - sq) / (2.0 * a_safe), (-b + sq) / (2.0 * a_safe)):
            z = o[2] + t * dz
            hit = ok & (t > 0.0) & (z >= zlo) & (z <= zhi)
            if np.any(hit):
                best = min(best, float(np.min(t[hit])))
    # Caps: z = zlo and z = zhi.
    vertical = np.abs(dz) > 1e-12
    if np.any(vertical):
        dz_safe = np.where(vertical, dz, 1.0)
        for zc in (zlo, zhi):
            t = (zc - o[2]) / dz_safe
            x = o[0] + t * dx
            y = o[1] + t * dy
            hit = vertical & (t > 0.0) & (x * x + y * y <= r * r)
            if np.any(hit):
                best = min(best, float(np.min(t[hit])))
    return best


@dataclass
class ObstacleField:
    """The set of obstacles of the mock rig (ids unique), queried at a time ``t_s``."""

    obstacles: list[Obstacle] = field(default_factory=list)

    def add(self, obstacle: Obstacle) -> None:
        """Add an obstacle (``ValueError`` if its id is taken)."""
        if any(o.obstacle_id == obstacle.obstacle_id for o in self.obstacles):
            raise ValueError(f'obstacle id {obstacle.obstacle_id!r} already exists')
        self.obstacles.append(obstacle)

    def remove(self, obstacle_id: str) -> None:
        """Remove an obstacle by id (``ValueError`` if unknown)."""
        for index, obstacle in enumerate(self.obstacles):
            if obstacle.obstacle_id == obstacle_id:
                del self.obstacles[index]
                return
        raise ValueError(f'no obstacle with id {obstacle_id!r}')

    def snapshots(self, t_s: float) -> tuple[ObstacleSnapshot, ...]:
        """Ground-truth state of every obstacle at ``t_s``."""
        out = []
        for obstacle in self.obstacles:
            pos, vel = obstacle.state(t_s)
            shape = obstacle.shape
            if isinstance(shape, SphereShape):
                kind, zlo, zhi = 'sphere', pos[2] - shape.radius_m, pos[2] + shape.radius_m
            else:
                kind, zlo, zhi = 'cylinder', pos[2] + shape.z_min_m, pos[2] + shape.z_max_m
            out.append(
                ObstacleSnapshot(
                    obstacle_id=obstacle.obstacle_id,
                    kind=kind,
                    dynamic=obstacle.slider is not None,
                    position_m=pos,
                    velocity_m_s=vel,
                    radius_m=shape.radius_m,
                    z_min_m=float(zlo),
                    z_max_m=float(zhi),
                )
            )
        return tuple(out)

    def signed_distances(self, points: ArrayLike, t_s: float) -> FloatArray:
        """Signed distances (n_obstacles, M) [m] of ``points`` (M, 3) to each obstacle surface.

        Negative inside an obstacle.
        """
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[-1] != 3:
            raise ValueError(f'points must have shape (M, 3), got {pts.shape}')
        rows = []
        for obstacle in self.obstacles:
            pos, _ = obstacle.state(t_s)
            shape = obstacle.shape
            if isinstance(shape, SphereShape):
                rows.append(_sdf_sphere(pts, pos, shape.radius_m))
            else:
                rows.append(_sdf_cylinder(pts, pos, shape))
        if not rows:
            return np.zeros((0, pts.shape[0]))
        return np.stack(rows, axis=0)

    def clearances(self, points: ArrayLike, radius_m: float, t_s: float) -> dict[str, float]:
        """Clearance [m] of a tube of ``radius_m`` through ``points`` to every obstacle."""
        dist = self.signed_distances(points, t_s)
        return {
            obstacle.obstacle_id: float(np.min(dist[k])) - radius_m
            for k, obstacle in enumerate(self.obstacles)
        }

    def cone_range(
        self,
        origin: ArrayLike,
        axis: ArrayLike,
        field_of_view_rad: float,
        t_s: float,
        max_range_m: float = math.inf,
    ) -> float | None:
        """Distance [m] to the nearest obstacle surface inside the sensor cone, or ``None``.

        The cone has its apex at ``origin`` (3,), axis ``axis`` (3,) and full angle
        ``field_of_view_rad`` (HC-SR04 beam). ``None`` when nothing is within ``max_range_m``.
        """
        o = _vec3(origin, 'origin')
        a = _vec3(axis, 'axis')
        norm = float(np.linalg.norm(a))
        if norm < 1e-12:
            raise ValueError('axis must be non-zero')
        a = a / norm
        half = 0.5 * float(field_of_view_rad)
        if not 0.0 <= half < 0.5 * math.pi:
            raise ValueError(f'field_of_view_rad must be in [0, pi), got {field_of_view_rad!r}')
        best = math.inf
        rays: FloatArray | None = None
        for obstacle in self.obstacles:
            pos, _ = obstacle.state(t_s)
            shape = obstacle.shape
            if isinstance(shape, SphereShape):
                rng = _sphere_cone_range(o, a, half, pos, shape.radius_m)
            else:
                if rays is None:
                    rays = cone_ray_directions(a, half)
                rng = _cylinder_ray_range(o, rays, pos, shape)
            best = min(best, rng)
        if math.isinf(best) or best > max_range_m:
            return None
        return best
