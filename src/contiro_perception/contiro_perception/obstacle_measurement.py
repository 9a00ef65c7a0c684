"""From a tip-sonar range reading to an obstacle-centre measurement (paper Sec. 3.1, eq. (11)).

The HC-SR04 at the end-effector measures ``d*`` (paper eq. (11)), the distance to the first
echoing surface along its beam. Geometry (world frame, SI):

1. Sensor pose from the arm: ``p_s = tip + R_tip @ mount_offset``,
   ``a = R_tip @ mount_axis`` (unit), with ``tip = kinematics.tip_position(u, L)`` and
   ``R_tip = kinematics.tip_rotation(u, L)`` (paper eq. (1)); ``mount_offset`` [m] and
   ``mount_axis`` (default the tip z axis, i.e. looking along the backbone tangent) are mounting
   parameters in the tip frame.
2. Surface point ``s = p_s + d a``.
3. Obstacle centre ``c = s + rho a`` for an obstacle of known radius ``rho`` (sphere, or a
   cylinder whose axis crosses the beam at right angles). Approximation: the echo is assumed to
   come from the point of the obstacle on the beam axis that faces the sensor, so the centre is
   put on the axis. For an obstacle that is off-axis by ``y`` inside the cone the first echo comes
   from the nearest surface point, at distance ``sqrt((d + rho)^2 + y^2) - rho``; placing the
   centre on the axis then errs laterally by ``y`` (at most ``(d + rho) tan(fov / 2)``) and
   along the axis by ``O(y^2 / (d + rho))``. Both are captured in :func:`measurement_covariance`.
4. Optional projection onto the slider's rail (a known line ``point + s * direction``) for the
   dynamic obstacle: removes the lateral error, leaves the along-rail component.

Measurement noise (:func:`measurement_covariance`): along the beam, the sonar's accuracy
``+-a`` (paper: 3 mm) read as a uniform error, variance ``a^2 / 3``; across the beam, the centre is
uniform over the beam's disc of radius ``rho_b = (d + rho) tan(fov / 2)`` (``fov`` = full cone,
``sensor_msgs/Range.field_of_view``), variance ``rho_b^2 / 4`` per lateral direction.

Association (:func:`associate`): a centre measurement goes to the predicted obstacle with the
smallest squared Mahalanobis distance, if it is inside the gate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    'RailLine',
    'SonarMount',
    'associate',
    'centre_from_range',
    'measurement_covariance',
    'obstacle_measurement_from_range',
    'project_covariance_onto_line',
    'project_onto_line',
    'range_is_valid',
    'sensor_ray',
    'sensor_ray_from_tip_pose',
]


def _unit(v: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape[-1:] != (3,):
        raise ValueError(f'{name} must have a last dimension of 3, got shape {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite')
    n = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError(f'{name} must be non-zero')
    out: FloatArray = arr / n
    return out


def _vec3(v: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape[-1:] != (3,):
        raise ValueError(f'{name} must have a last dimension of 3, got shape {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite')
    return arr


@dataclass(frozen=True)
class SonarMount:
    """Sonar mounting in the tip frame: origin offset [m] and (unit) beam axis."""

    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = field(default=(0.0, 0.0, 1.0))

    def __post_init__(self) -> None:
        _vec3(self.offset_m, 'offset_m')
        _unit(self.axis, 'axis')


@dataclass(frozen=True)
class RailLine:
    """The slider's rail: the line ``point_m + s * direction`` (world frame) and the variance
    [m^2] added in every direction after projecting (keeps the covariance positive definite)."""

    point_m: tuple[float, float, float]
    direction: tuple[float, float, float]
    floor_variance_m2: float = 1e-8

    def __post_init__(self) -> None:
        _vec3(self.point_m, 'point_m')
        _unit(self.direction, 'direction')
        fl = float(self.floor_variance_m2)
        if not math.isfinite(fl) or fl <= 0.0:
            raise ValueError(f'floor_variance_m2 must be finite and > 0, got {fl!r}')


def range_is_valid(range_m: float, min_range_m: float, max_range_m: float) -> bool:
    """REP 117 check: finite and inside ``[min, max]`` (+inf = no return, -inf = too close,
    NaN = invalid are all *not* obstacle measurements)."""
    r = float(range_m)
    return math.isfinite(r) and min_range_m <= r <= max_range_m


def sensor_ray_from_tip_pose(
    tip_position_m: ArrayLike, tip_rotation: ArrayLike, mount: SonarMount
) -> tuple[FloatArray, FloatArray]:
    """Sonar origin (..., 3) [m] and unit beam direction (..., 3) from the tip pose.

    ``tip_rotation`` (..., 3, 3) maps tip-frame vectors to the world.
    """
    p = _vec3(tip_position_m, 'tip_position_m')
    r = np.asarray(tip_rotation, dtype=np.float64)
    if r.shape[-2:] != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f'tip_rotation must be finite (..., 3, 3), got shape {r.shape}')
    off = np.asarray(mount.offset_m, dtype=np.float64)
    ax = _unit(mount.axis, 'mount.axis')
    origin: FloatArray = p + r @ off
    direction = _unit(r @ ax, 'beam direction')
    return origin, direction


def sensor_ray(u: ArrayLike, length_m: float, mount: SonarMount) -> tuple[FloatArray, FloatArray]:
    """Sonar origin and beam direction from the bending vector ``u`` (..., 2) [rad].

    Uses ``contiro_model.kinematics.tip_position`` / ``tip_rotation`` (paper eq. (1)).
    """
    from contiro_model import kinematics

    return sensor_ray_from_tip_pose(
        kinematics.tip_position(u, length_m), kinematics.tip_rotation(u, length_m), mount
    )


def centre_from_range(
    origin_m: ArrayLike, direction: ArrayLike, range_m: ArrayLike, obstacle_radius_m: float
) -> FloatArray:
    """Obstacle centre ``origin + (range + radius) * direction`` (..., 3) [m] (see module doc).

    Raises ``ValueError`` for a non-finite or negative range or radius (filter invalid REP 117
    readings with :func:`range_is_valid` first).
    """
    o = _vec3(origin_m, 'origin_m')
    d = _unit(direction, 'direction')
    r = np.asarray(range_m, dtype=np.float64)
    rho = float(obstacle_radius_m)
    if not np.all(np.isfinite(r)) or np.any(r < 0.0):
        raise ValueError('range_m must be finite and >= 0')
    if not math.isfinite(rho) or rho < 0.0:
        raise ValueError(f'obstacle_radius_m must be finite and >= 0, got {obstacle_radius_m!r}')
    out: FloatArray = o + (r[..., None] + rho) * d
    return out


def measurement_covariance(
    direction: ArrayLike,
    range_m: float,
    obstacle_radius_m: float,
    accuracy_m: float,
    field_of_view_rad: float,
) -> FloatArray:
    """Covariance (3, 3) [m^2] of the centre from :func:`centre_from_range` (module doc).

    ``sigma_a^2 d d^T + sigma_l^2 (I - d d^T)`` with ``sigma_a^2 = accuracy^2 / 3`` and
    ``sigma_l^2 = ((range + radius) tan(fov / 2))^2 / 4``.
    """
    d = _unit(direction, 'direction')
    if d.shape != (3,):
        raise ValueError(f'direction must have shape (3,), got {d.shape}')
    for name, value in (
        ('range_m', range_m),
        ('obstacle_radius_m', obstacle_radius_m),
        ('accuracy_m', accuracy_m),
    ):
        if not math.isfinite(float(value)) or float(value) < 0.0:
            raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
    fov = float(field_of_view_rad)
    if not math.isfinite(fov) or not 0.0 <= fov < math.pi:
        raise ValueError(f'field_of_view_rad must be in [0, pi), got {field_of_view_rad!r}')
    var_a = float(accuracy_m) ** 2 / 3.0
    radius_b = (float(range_m) + float(obstacle_radius_m)) * math.tan(0.5 * fov)
    var_l = radius_b**2 / 4.0
    dd = np.outer(d, d)
    out: FloatArray = var_a * dd + var_l * (np.eye(3) - dd)
    return out


def project_onto_line(
    point_m: ArrayLike, line_point_m: ArrayLike, line_direction: ArrayLike
) -> FloatArray:
    """Orthogonal projection (..., 3) of ``point_m`` onto the line ``p0 + s * dir``."""
    p = _vec3(point_m, 'point_m')
    p0 = _vec3(line_point_m, 'line_point_m')
    d = _unit(line_direction, 'line_direction')
    s = np.sum((p - p0) * d, axis=-1, keepdims=True)
    out: FloatArray = p0 + s * d
    return out


def project_covariance_onto_line(
    cov_m2: ArrayLike, line_direction: ArrayLike, floor_variance_m2: float
) -> FloatArray:
    """Covariance (3, 3) of the projected point: ``(d^T C d) d d^T + floor * I``.

    The projection is exact along the rail; ``floor_variance_m2`` (> 0, e.g. the slider's
    positioning accuracy squared plus the rail's mounting uncertainty) keeps it positive definite
    for a filter.
    """
    c = np.asarray(cov_m2, dtype=np.float64)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise ValueError(f'cov_m2 must be a finite (3, 3) matrix, got shape {c.shape}')
    d = _unit(line_direction, 'line_direction')
    fl = float(floor_variance_m2)
    if not math.isfinite(fl) or fl <= 0.0:
        raise ValueError(f'floor_variance_m2 must be finite and > 0, got {floor_variance_m2!r}')
    out: FloatArray = float(d @ c @ d) * np.outer(d, d) + fl * np.eye(3)
    return out


def associate(
    measurement_m: ArrayLike,
    predicted_m: ArrayLike,
    predicted_cov_m2: ArrayLike | None = None,
    *,
    measurement_cov_m2: ArrayLike | None = None,
    gate: float = 21.107513,
) -> int | None:
    """Index of the predicted obstacle (M, 3) nearest to the measurement (3,), or ``None``.

    Distance: squared Mahalanobis ``nu^T (P_j + R)^-1 nu`` when covariances are given
    (``predicted_cov_m2`` (M, 3, 3), ``measurement_cov_m2`` (3, 3)); otherwise the squared
    Euclidean distance [m^2]. The nearest one is returned only if its distance is ``<= gate``
    (default chi^2_3(0.9999) for Mahalanobis; pass a squared length for Euclidean).
    """
    z = _vec3(measurement_m, 'measurement_m')
    if z.shape != (3,):
        raise ValueError(f'measurement_m must have shape (3,), got {z.shape}')
    pred = np.asarray(predicted_m, dtype=np.float64)
    if pred.ndim != 2 or pred.shape[1] != 3:
        raise ValueError(f'predicted_m must have shape (M, 3), got {pred.shape}')
    if pred.shape[0] == 0:
        return None
    nu = z[None, :] - pred
    if predicted_cov_m2 is None and measurement_cov_m2 is None:
        d2 = np.sum(nu * nu, axis=1)
    else:
        p = (
            np.zeros((pred.shape[0], 3, 3))
            if predicted_cov_m2 is None
            else np.asarray(predicted_cov_m2, dtype=np.float64)
        )
        if p.shape != (pred.shape[0], 3, 3):
            raise ValueError(f'predicted_cov_m2 must have shape {(pred.shape[0], 3, 3)}')
        r = np.zeros((3, 3)) if measurement_cov_m2 is None else np.asarray(measurement_cov_m2)
        s = p + r[None, :, :]
        d2 = np.einsum('mi,mi->m', nu, np.linalg.solve(s, nu[..., None])[..., 0])
    d2 = np.where(np.isfinite(d2), d2, np.inf)
    j = int(np.argmin(d2))
    return j if float(d2[j]) <= float(gate) else None


def obstacle_measurement_from_range(
    range_m: float,
    tip_position_m: ArrayLike,
    tip_rotation: ArrayLike,
    *,
    mount: SonarMount,
    obstacle_radius_m: float,
    accuracy_m: float,
    field_of_view_rad: float,
    min_range_m: float,
    max_range_m: float,
    rail: RailLine | None = None,
) -> tuple[FloatArray, FloatArray] | None:
    """Centre (3,) [m] and covariance (3, 3) [m^2] from one range reading, or ``None``.

    ``None`` when the reading is not a measurement (REP 117: +-inf, NaN, outside
    ``[min_range_m, max_range_m]``). Steps 1-4 of the module docstring; with ``rail`` the
    centre and covariance are projected onto the slider's rail. Feed
    ``numpy.diag(cov)`` as ``variance_m2`` to an
    :class:`~contiro_perception.obstacle_estimator.ObstacleEstimator`.
    """
    if not range_is_valid(range_m, min_range_m, max_range_m):
        return None
    origin, direction = sensor_ray_from_tip_pose(tip_position_m, tip_rotation, mount)
    if origin.shape != (3,):
        raise ValueError(f'expected a single tip pose, got origin shape {origin.shape}')
    centre = centre_from_range(origin, direction, range_m, obstacle_radius_m)
    cov = measurement_covariance(
        direction, range_m, obstacle_radius_m, accuracy_m, field_of_view_rad
    )
    if rail is not None:
        centre = project_onto_line(centre, rail.point_m, rail.direction)
        cov = project_covariance_onto_line(cov, rail.direction, rail.floor_variance_m2)
    return centre, cov
