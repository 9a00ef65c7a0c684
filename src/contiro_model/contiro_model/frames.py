"""The rig's coordinate frames (REP 103 axes, REP 105 names) and the transforms between them.

::

    world                 fixed; z up, the arm's base at the origin (docs/model.md)
    └── base_link         the arm's base plate: identity to world (the base does not move)
        └── tip           the last disk: position and rotation of constant curvature, paper
            │             eq. (1), from the bending vector u; its z axis is the backbone tangent
            ├── tip_imu   the GY-95T: the tip frame itself (the IMU is mounted on the tip disk
            │             with its axes along the disk's; no offset is known, so none is assumed)
            └── tip_sonar the HC-SR04: origin at ``sonar_offset_m`` in the tip frame, x axis
                          along ``sonar_axis`` (sensor_msgs/Range measures along a sensor's x)

ROS-free; the observer publishes the tree on /tf and /tf_static where tf2_msgs is installed,
and the live view sends it to Foxglove. A transform ``parent -> child`` maps child coordinates
into the parent: ``p_parent = R p_child + t``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model.kinematics import quaternion_xyzw_from_rotation, tip_position, tip_rotation

FloatArray = NDArray[np.float64]

WORLD = 'world'
BASE_LINK = 'base_link'
TIP = 'tip'
TIP_IMU = 'tip_imu'
TIP_SONAR = 'tip_sonar'

__all__ = [
    'BASE_LINK',
    'TIP',
    'TIP_IMU',
    'TIP_SONAR',
    'WORLD',
    'FrameTransform',
    'rotation_x_onto',
    'static_transforms',
    'tip_transform',
]


@dataclass(frozen=True)
class FrameTransform:
    """``parent -> child``: translation [m] and unit quaternion ``(x, y, z, w)``."""

    parent: str
    child: str
    translation_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]


def _unit(vector: ArrayLike, name: str) -> FloatArray:
    v = np.asarray(vector, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f'{name} must be 3 finite numbers, got {v!r}')
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise ValueError(f'{name} must not be zero')
    out: FloatArray = v / n
    return out


def rotation_x_onto(axis: ArrayLike) -> FloatArray:
    """The smallest rotation (3, 3) that turns the x axis onto ``axis`` (normalised here).

    Rodrigues about ``x cross a``; for ``a = -x`` (no unique smallest rotation) a half turn
    about z.
    """
    a = _unit(axis, 'axis')
    c = float(a[0])  # cos of the angle between x and a
    k = np.array([0.0, -a[2], a[1]])  # x cross a, of length sin(angle)
    s = float(np.linalg.norm(k))
    if s < 1e-12:
        if c > 0.0:
            return np.eye(3)
        return np.diag([-1.0, -1.0, 1.0])
    k /= s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    out: FloatArray = np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)
    return out


def _transform(parent: str, child: str, t: ArrayLike, rotation: ArrayLike) -> FrameTransform:
    x, y, z = (float(v) for v in np.asarray(t, dtype=np.float64))
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw_from_rotation(rotation))
    return FrameTransform(parent, child, (x, y, z), (qx, qy, qz, qw))


def static_transforms(
    sonar_offset_m: ArrayLike = (0.0, 0.0, 0.0), sonar_axis: ArrayLike = (0.0, 0.0, 1.0)
) -> list[FrameTransform]:
    """The transforms that never change: world -> base_link, tip -> tip_imu, tip -> tip_sonar.

    ``sonar_offset_m`` and ``sonar_axis`` are the observer's ``sonar.mount_offset_m`` and
    ``sonar.mount_axis`` (in the tip frame).
    """
    offset = np.asarray(sonar_offset_m, dtype=np.float64)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f'sonar_offset_m must be 3 finite numbers, got {offset!r}')
    return [
        _transform(WORLD, BASE_LINK, np.zeros(3), np.eye(3)),
        _transform(TIP, TIP_IMU, np.zeros(3), np.eye(3)),
        _transform(TIP, TIP_SONAR, offset, rotation_x_onto(sonar_axis)),
    ]


def tip_transform(u: ArrayLike, length_m: float) -> FrameTransform:
    """base_link -> tip for the bending vector ``u`` [rad] (paper eq. (1))."""
    bend = np.asarray(u, dtype=np.float64)
    if bend.shape != (2,) or not np.all(np.isfinite(bend)):
        raise ValueError(f'u must be 2 finite numbers, got {bend!r}')
    if not (math.isfinite(length_m) and length_m > 0.0):
        raise ValueError(f'length_m must be positive, got {length_m}')
    return _transform(BASE_LINK, TIP, tip_position(bend, length_m), tip_rotation(bend, length_m))
