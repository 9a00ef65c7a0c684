"""The frame tree (contiro_model.frames) against the kinematics and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from contiro_model import frames
from contiro_model.kinematics import tip_position, tip_rotation

SETTINGS = settings(derandomize=True, deadline=None, max_examples=150, database=None)
_components = st.floats(-1.0, 1.0, allow_nan=False)
_axes = st.tuples(_components, _components, _components).filter(lambda v: math.hypot(*v) > 1e-3)


@SETTINGS
@given(_axes)
def test_rotation_x_onto_turns_x_onto_the_axis(axis: tuple[float, float, float]) -> None:
    rotation = frames.rotation_x_onto(axis)
    a = np.array(axis) / math.hypot(*axis)
    assert np.allclose(rotation @ [1.0, 0.0, 0.0], a, atol=1e-9)
    assert np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
    assert math.isclose(np.linalg.det(rotation), 1.0, abs_tol=1e-9)
    # the smallest such rotation: its angle is the angle between x and the axis
    angle = np.linalg.norm(Rotation.from_matrix(rotation).as_rotvec())
    assert math.isclose(angle, math.acos(np.clip(a[0], -1.0, 1.0)), abs_tol=1e-6)


def test_rotation_x_onto_minus_x_is_a_half_turn() -> None:
    rotation = frames.rotation_x_onto((-2.0, 0.0, 0.0))
    assert np.allclose(rotation @ [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    assert math.isclose(np.linalg.det(rotation), 1.0)


@pytest.mark.parametrize('axis', [(0.0, 0.0, 0.0), (math.nan, 0.0, 1.0), (1.0, 0.0)])
def test_rotation_x_onto_rejects_a_bad_axis(axis: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match='axis'):
        frames.rotation_x_onto(axis)


def _matrix(transform: frames.FrameTransform) -> np.ndarray:
    return Rotation.from_quat(transform.quaternion_xyzw).as_matrix()


@SETTINGS
@given(st.floats(-1.5, 1.5, allow_nan=False), st.floats(-1.5, 1.5, allow_nan=False))
def test_the_tip_transform_is_the_kinematics(ux: float, uy: float) -> None:
    transform = frames.tip_transform((ux, uy), 0.6)
    assert (transform.parent, transform.child) == ('base_link', 'tip')
    assert np.allclose(transform.translation_m, tip_position([ux, uy], 0.6), atol=1e-12)
    assert np.allclose(_matrix(transform), tip_rotation([ux, uy], 0.6), atol=1e-9)
    assert transform.quaternion_xyzw[3] >= 0.0


def test_the_static_tree_puts_the_sonar_beam_along_its_mount_axis() -> None:
    world_base, tip_imu, tip_sonar = frames.static_transforms((0.0, 0.01, 0.005), (0, 0, 1))
    assert (world_base.parent, world_base.child) == ('world', 'base_link')
    assert world_base.translation_m == (0.0, 0.0, 0.0)
    assert world_base.quaternion_xyzw == (0.0, 0.0, 0.0, 1.0)
    assert (tip_imu.parent, tip_imu.child, tip_imu.quaternion_xyzw) == (
        'tip',
        'tip_imu',
        (0.0, 0.0, 0.0, 1.0),
    )
    assert (tip_sonar.parent, tip_sonar.child) == ('tip', 'tip_sonar')
    assert tip_sonar.translation_m == (0.0, 0.01, 0.005)
    # Range measures along the sensor's x: that is the tip's z (the backbone tangent)
    assert np.allclose(_matrix(tip_sonar) @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], atol=1e-12)


def test_frames_reject_bad_input() -> None:
    with pytest.raises(ValueError, match='u must'):
        frames.tip_transform((math.nan, 0.0), 0.6)
    with pytest.raises(ValueError, match='length_m'):
        frames.tip_transform((0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match='sonar_offset_m'):
        frames.static_transforms((0.0, math.inf, 0.0))
