"""What the live view shows, as Foxglove messages (ROS-free: numpy, scipy, foxglove-sdk).

``viewer_node`` feeds a :class:`LiveScene` from the graph's topics and logs what it builds to a
Foxglove WebSocket server (foxglove-sdk): a 3-D scene (``foxglove.SceneUpdate``) of the arm's
estimated backbone and its disks (constant curvature, paper eq. (1)), the obstacles as
estimated, each with its uncertainty ellipsoid, the planned tip path and the task's tip path
so far, all in ``world``; the frame tree of contiro_model.frames (``world``, ``base_link``,
``tip``, ``tip_imu``, ``tip_sonar``) as ``foxglove.FrameTransforms``, so Foxglove shows the tip
frames without tf2; and the key signals as one JSON message for Foxglove's Plot panel.
Lengths in m, times in ns, angles in rad.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)
from scipy.spatial.transform import Rotation

from contiro_model import frames, kinematics
from contiro_model.rig import RigParameters

FRAME = 'world'
#: Backbone polyline resolution: points along the arc.
BACKBONE_POINTS = 41
#: Disk thickness drawn [m] (the disks' real thickness is not a rig parameter).
DISK_THICKNESS_M = 0.004
#: Task tip positions kept for its trail (20 Hz x 30 s).
TASK_TRAIL = 600

_ARM = Color(r=0.85, g=0.85, b=0.9, a=1.0)
_DISK = Color(r=0.3, g=0.55, b=0.95, a=0.9)
_OBSTACLE = Color(r=0.95, g=0.35, b=0.2, a=0.9)
_UNCERTAINTY = Color(r=0.95, g=0.35, b=0.2, a=0.25)
_PLAN = Color(r=0.2, g=0.9, b=0.4, a=1.0)
_TASK = Color(r=0.95, g=0.85, b=0.2, a=0.8)


@dataclass(frozen=True)
class ObstacleView:
    """One obstacle estimate: position [m], radius [m], position covariance (3, 3) [m^2]."""

    obstacle_id: str
    position_m: np.ndarray
    radius_m: float
    covariance_m2: np.ndarray


def _timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


def _point(xyz: np.ndarray) -> Point3:
    return Point3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _pose(xyz: np.ndarray, quaternion_xyzw: np.ndarray | None = None) -> Pose:
    q = quaternion_xyzw if quaternion_xyzw is not None else np.array([0.0, 0.0, 0.0, 1.0])
    return Pose(
        position=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def _line(points: np.ndarray, color: Color, thickness_m: float) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineStrip,
        thickness=thickness_m,
        points=[_point(p) for p in points],
        color=color,
    )


def disk_quaternions(u: np.ndarray, arc_fractions: np.ndarray) -> np.ndarray:
    """(M, 4) quaternions (x, y, z, w) of the backbone frames at ``arc_fractions``: the base
    frame turned by ``f theta`` about the bending axis, rotation vector ``f (-u_y, u_x, 0)``
    (the frame of :func:`contiro_model.kinematics.tip_rotation` at ``f = 1``), so each disk's
    z axis is the backbone tangent there."""
    rotation_vectors = np.outer(arc_fractions, np.array([-u[1], u[0], 0.0]))
    return np.asarray(Rotation.from_rotvec(rotation_vectors).as_quat(), dtype=np.float64)


def uncertainty_ellipsoid(
    covariance_m2: np.ndarray, radius_m: float, sigmas: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(size_m (3,), quaternion_xyzw (4,))`` of the ellipsoid that bounds the obstacle's
    surface at ``sigmas`` standard deviations of its position: diameters ``2 (r + k sigma_i)``
    along the covariance's principal axes."""
    values, vectors = np.linalg.eigh(0.5 * (covariance_m2 + covariance_m2.T))
    if np.linalg.det(vectors) < 0.0:
        vectors[:, 0] = -vectors[:, 0]  # a right-handed basis: a rotation
    size = 2.0 * (radius_m + sigmas * np.sqrt(np.maximum(values, 0.0)))
    return size, np.asarray(Rotation.from_matrix(vectors).as_quat(), dtype=np.float64)


class LiveScene:
    """The latest inputs of the live view and the messages built from them."""

    def __init__(self, rig: RigParameters, uncertainty_sigmas: float = 3.0) -> None:
        if not (math.isfinite(uncertainty_sigmas) and uncertainty_sigmas >= 0.0):
            raise ValueError(f'uncertainty_sigmas must be >= 0, got {uncertainty_sigmas!r}')
        self.rig = rig
        self.uncertainty_sigmas = float(uncertainty_sigmas)
        self.bending_rad: np.ndarray | None = None
        self.obstacles: dict[str, ObstacleView] = {}
        self.plan_tip_m: np.ndarray | None = None
        self.task_trail: deque[np.ndarray] = deque(maxlen=TASK_TRAIL)
        self.signals: dict[str, float] = {}
        self._fractions = np.linspace(0.0, 1.0, BACKBONE_POINTS)
        self._disk_fractions = np.arange(1, rig.disk_count + 1) / rig.disk_count

    def set_bending(self, u: np.ndarray) -> None:
        """The arm's estimated bending vector (2,) [rad]; a non-finite one is ignored."""
        if u.shape == (2,) and np.all(np.isfinite(u)):
            self.bending_rad = u.astype(np.float64, copy=True)

    def set_obstacle(self, view: ObstacleView) -> None:
        if np.all(np.isfinite(view.position_m)) and np.all(np.isfinite(view.covariance_m2)):
            self.obstacles[view.obstacle_id] = view

    def set_plan(self, tip_m: np.ndarray) -> None:
        """The planned tip path (N, 3) [m]."""
        if tip_m.ndim == 2 and tip_m.shape[1] == 3 and np.all(np.isfinite(tip_m)):
            self.plan_tip_m = tip_m.astype(np.float64, copy=True)

    def add_task_tip(self, xyz: np.ndarray) -> None:
        if xyz.shape == (3,) and np.all(np.isfinite(xyz)):
            self.task_trail.append(xyz.astype(np.float64, copy=True))

    def set_signal(self, name: str, value: float) -> None:
        """One plotted signal (SI units, the unit in the name); NaN/inf are not plotted."""
        if math.isfinite(value):
            self.signals[name] = float(value)

    def arm_entity(self, stamp_ns: int) -> SceneEntity | None:
        """The backbone polyline and the disks (None before the first state)."""
        u = self.bending_rad
        if u is None:
            return None
        length = self.rig.arm_length_m
        backbone = kinematics.backbone_points(u, self._fractions, length)
        centres = kinematics.backbone_points(u, self._disk_fractions, length)
        quaternions = disk_quaternions(u, self._disk_fractions)
        diameter = self.rig.disk_diameter_m
        disks = [
            CylinderPrimitive(
                pose=_pose(centre, q),
                size=Vector3(x=diameter, y=diameter, z=DISK_THICKNESS_M),
                bottom_scale=1.0,
                top_scale=1.0,
                color=_DISK,
            )
            for centre, q in zip(centres, quaternions, strict=True)
        ]
        return SceneEntity(
            timestamp=_timestamp(stamp_ns),
            frame_id=FRAME,
            id='arm',
            lines=[_line(backbone, _ARM, 0.004)],
            cylinders=disks,
        )

    def obstacle_entities(self, stamp_ns: int) -> list[SceneEntity]:
        entities = []
        for view in self.obstacles.values():
            size, q = uncertainty_ellipsoid(
                view.covariance_m2, view.radius_m, self.uncertainty_sigmas
            )
            diameter = 2.0 * view.radius_m
            entities.append(
                SceneEntity(
                    timestamp=_timestamp(stamp_ns),
                    frame_id=FRAME,
                    id=f'obstacle/{view.obstacle_id}',
                    spheres=[
                        SpherePrimitive(
                            pose=_pose(view.position_m),
                            size=Vector3(x=diameter, y=diameter, z=diameter),
                            color=_OBSTACLE,
                        ),
                        SpherePrimitive(
                            pose=_pose(view.position_m, q),
                            size=Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2])),
                            color=_UNCERTAINTY,
                        ),
                    ],
                )
            )
        return entities

    def path_entities(self, stamp_ns: int) -> list[SceneEntity]:
        entities = []
        if self.plan_tip_m is not None and len(self.plan_tip_m) >= 2:
            entities.append(
                SceneEntity(
                    timestamp=_timestamp(stamp_ns),
                    frame_id=FRAME,
                    id='plan',
                    lines=[_line(self.plan_tip_m, _PLAN, 0.003)],
                )
            )
        if len(self.task_trail) >= 2:
            entities.append(
                SceneEntity(
                    timestamp=_timestamp(stamp_ns),
                    frame_id=FRAME,
                    id='task',
                    lines=[_line(np.array(self.task_trail), _TASK, 0.002)],
                )
            )
        return entities

    def frame_transforms(self, stamp_ns: int) -> FrameTransforms:
        """The frame tree at ``stamp_ns``: the static transforms, and base_link -> tip once the
        arm's state is known (the sonar mount is the observer's default, along the tangent)."""
        tree = frames.static_transforms()
        if self.bending_rad is not None:
            tree.append(frames.tip_transform(self.bending_rad, self.rig.arm_length_m))
        stamp = _timestamp(stamp_ns)
        return FrameTransforms(
            transforms=[
                FrameTransform(
                    timestamp=stamp,
                    parent_frame_id=t.parent,
                    child_frame_id=t.child,
                    translation=Vector3(
                        x=t.translation_m[0], y=t.translation_m[1], z=t.translation_m[2]
                    ),
                    rotation=Quaternion(
                        x=t.quaternion_xyzw[0],
                        y=t.quaternion_xyzw[1],
                        z=t.quaternion_xyzw[2],
                        w=t.quaternion_xyzw[3],
                    ),
                )
                for t in tree
            ]
        )

    def scene(self, stamp_ns: int) -> SceneUpdate:
        """Everything known at ``stamp_ns`` (entities replace their earlier versions by id)."""
        arm = self.arm_entity(stamp_ns)
        entities = [arm] if arm is not None else []
        entities += self.obstacle_entities(stamp_ns)
        entities += self.path_entities(stamp_ns)
        return SceneUpdate(entities=entities)
