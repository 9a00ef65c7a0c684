"""Message <-> numpy conversions used by several nodes (one place for names, order and checks)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PointStamped, Pose, Quaternion, TransformStamped
from numpy.typing import NDArray
from sensor_msgs.msg import JointState

from contiro_model.frames import FrameTransform
from contiro_model.kinematics import quaternion_xyzw_from_rotation

ARM_JOINTS = ('bend_x', 'bend_y')
SERVO_JOINTS = ('servo_0', 'servo_1', 'servo_2', 'servo_3')
ENCODER_JOINTS = ('enc_0', 'enc_1', 'enc_2', 'enc_3')
#: The fixed frame of the rig (REP 105's ``world``/``map`` role): base at the origin, z up.
WORLD_FRAME = 'world'


class MessageError(ValueError):
    """A message that cannot be used: wrong names, sizes or non-finite values."""


def stamp_to_s(stamp: TimeMsg) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def s_to_stamp(t_s: float) -> TimeMsg:
    sec = math.floor(t_s)
    return TimeMsg(sec=sec, nanosec=round((t_s - sec) * 1e9) % 1_000_000_000)


def joint_state(
    names: Sequence[str],
    stamp: TimeMsg,
    position: Sequence[float] | NDArray[np.float64] | None = None,
    velocity: Sequence[float] | NDArray[np.float64] | None = None,
    effort: Sequence[float] | NDArray[np.float64] | None = None,
) -> JointState:
    message = JointState()
    message.header.stamp = stamp
    message.name = list(names)
    if position is not None:
        message.position = [float(x) for x in position]
    if velocity is not None:
        message.velocity = [float(x) for x in velocity]
    if effort is not None:
        message.effort = [float(x) for x in effort]
    return message


def _field(message: JointState, field: str, order: list[int]) -> NDArray[np.float64] | None:
    values = getattr(message, field)
    if len(values) == 0:
        return None
    if len(values) != len(message.name):
        raise MessageError(f'{field} has {len(values)} entries for {len(message.name)} names')
    array = np.asarray(values, dtype=np.float64)[order]
    if not np.all(np.isfinite(array)):
        raise MessageError(f'non-finite {field}: {array.tolist()}')
    return array


def read_joint_state(
    message: JointState, names: Sequence[str]
) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """(position, velocity, effort) reordered to ``names``; fields that are empty are None.

    Raises MessageError for unknown or missing joints, size mismatches and non-finite values.
    """
    index = {name: i for i, name in enumerate(message.name)}
    unknown = [n for n in message.name if n not in names]
    if unknown:
        raise MessageError('unknown joint(s): ' + ', '.join(unknown))
    missing = [n for n in names if n not in index]
    if missing:
        raise MessageError('missing joint(s): ' + ', '.join(missing))
    order = [index[n] for n in names]
    return (
        _field(message, 'position', order),
        _field(message, 'velocity', order),
        _field(message, 'effort', order),
    )


def rotation_to_quaternion(rotation: NDArray[np.float64]) -> Quaternion:
    """3x3 rotation matrix -> geometry_msgs/Quaternion (w >= 0)."""
    x, y, z, w = (float(v) for v in quaternion_xyzw_from_rotation(rotation))
    return Quaternion(x=x, y=y, z=z, w=w)


def pose(position: NDArray[np.float64], rotation: NDArray[np.float64]) -> Pose:
    message = Pose()
    message.position.x, message.position.y, message.position.z = (float(v) for v in position)
    message.orientation = rotation_to_quaternion(rotation)
    return message


def obstacle_detection(
    stamp: TimeMsg, obstacle_id: str, position_m: Sequence[float]
) -> TransformStamped:
    """One camera detection on /camera/obstacles: the obstacle's frame in ``world``.

    ``header.frame_id`` is the frame the position is given in (``world``) and
    ``child_frame_id`` the obstacle's id, as a pose of a tracked body is written on /tf
    (REP 105); the rotation is the identity (the camera measures a centre only).
    """
    message = TransformStamped()
    message.header.stamp = stamp
    message.header.frame_id = WORLD_FRAME
    message.child_frame_id = obstacle_id
    t = message.transform.translation
    t.x, t.y, t.z = (float(v) for v in position_m)
    message.transform.rotation.w = 1.0
    return message


def obstacle_detection_from_point(message: PointStamped) -> TransformStamped:
    """A detection in the format bags recorded before 2026-12 carry: a PointStamped in world
    with the obstacle id in ``header.frame_id``."""
    p = message.point
    return obstacle_detection(message.header.stamp, message.header.frame_id, (p.x, p.y, p.z))


def transform_stamped(stamp: TimeMsg, transform: FrameTransform) -> TransformStamped:
    """A frame transform of contiro_model.frames as the /tf entry ``parent -> child``."""
    message = TransformStamped()
    write_transform(message, stamp, transform)
    return message


def write_transform(message: TransformStamped, stamp: TimeMsg, transform: FrameTransform) -> None:
    """Fill ``message`` in place (a publisher that reuses its message allocates nothing)."""
    message.header.stamp = stamp
    message.header.frame_id = transform.parent
    message.child_frame_id = transform.child
    t, q = message.transform.translation, message.transform.rotation
    t.x, t.y, t.z = transform.translation_m
    q.x, q.y, q.z, q.w = transform.quaternion_xyzw
