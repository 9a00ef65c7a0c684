"""Message <-> numpy conversions shared by the nodes (contiro_ros_common.conversions)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from contiro_ros_common.conversions import (
    WORLD_FRAME,
    obstacle_detection,
    obstacle_detection_from_point,
    rotation_to_quaternion,
    s_to_stamp,
    stamp_to_s,
)

SETTINGS = settings(derandomize=True, deadline=None, max_examples=100, database=None)
_coordinates = st.floats(-10.0, 10.0, allow_nan=False)


@SETTINGS
@given(st.tuples(_coordinates, _coordinates, _coordinates), st.floats(0.0, 2e9))
def test_an_obstacle_detection_is_the_obstacle_frame_in_world(
    xyz: tuple[float, float, float], t_s: float
) -> None:
    message = obstacle_detection(s_to_stamp(t_s), 'slider_0', xyz)
    assert message.header.frame_id == WORLD_FRAME == 'world'
    assert message.child_frame_id == 'slider_0'
    t = message.transform.translation
    assert (t.x, t.y, t.z) == xyz
    q = message.transform.rotation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)
    assert math.isclose(stamp_to_s(message.header.stamp), t_s, abs_tol=1e-6)


def test_a_legacy_camera_point_becomes_a_detection() -> None:
    from geometry_msgs.msg import PointStamped

    point = PointStamped()
    point.header.stamp = s_to_stamp(12.5)
    point.header.frame_id = 'static_0'
    point.point.x, point.point.y, point.point.z = 0.26, -0.01, 0.3
    message = obstacle_detection_from_point(point)
    assert message.header.stamp == point.header.stamp
    assert (message.header.frame_id, message.child_frame_id) == ('world', 'static_0')
    t = message.transform.translation
    assert (t.x, t.y, t.z) == (0.26, -0.01, 0.3)


@SETTINGS
@given(st.tuples(_coordinates, _coordinates, _coordinates))
def test_rotation_to_quaternion_is_scipys_canonical_one(vector: tuple[float, float, float]) -> None:
    rotation = Rotation.from_rotvec(vector)
    q = rotation_to_quaternion(rotation.as_matrix())
    got = np.array([q.x, q.y, q.z, q.w])
    assert q.w >= 0.0
    assert np.allclose(Rotation.from_quat(got).as_matrix(), rotation.as_matrix(), atol=1e-9)
