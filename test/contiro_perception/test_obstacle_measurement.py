"""Range reading -> obstacle-centre measurement, covariance, rail projection, association."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import kinematics
from contiro_perception.obstacle_measurement import (
    RailLine,
    SonarMount,
    associate,
    centre_from_range,
    measurement_covariance,
    obstacle_measurement_from_range,
    project_covariance_onto_line,
    project_onto_line,
    range_is_valid,
    sensor_ray,
    sensor_ray_from_tip_pose,
)

L_ARM = 0.6


def test_range_validity_rep117() -> None:
    assert range_is_valid(0.5, 0.02, 4.0)
    for bad in (math.inf, -math.inf, math.nan, 0.01, 4.5):
        assert not range_is_valid(bad, 0.02, 4.0)


def test_straight_arm_looks_up_the_backbone() -> None:
    mount = SonarMount(offset_m=(0.0, 0.01, 0.02))
    origin, direction = sensor_ray([0.0, 0.0], L_ARM, mount)
    np.testing.assert_allclose(origin, [0.0, 0.01, L_ARM + 0.02], atol=1e-12)
    np.testing.assert_allclose(direction, [0.0, 0.0, 1.0], atol=1e-12)
    c = centre_from_range(origin, direction, 0.3, 0.025)
    np.testing.assert_allclose(c, [0.0, 0.01, L_ARM + 0.02 + 0.325], atol=1e-12)


def test_bent_arm_ray_follows_the_tip_tangent() -> None:
    """Bending by theta about y: the beam (tip z axis) is (sin th, 0, cos th) (paper eq. (1))."""
    th = 0.4
    origin, direction = sensor_ray([th, 0.0], L_ARM, SonarMount())
    np.testing.assert_allclose(origin, kinematics.tip_position([th, 0.0], L_ARM))
    np.testing.assert_allclose(direction, [math.sin(th), 0.0, math.cos(th)], atol=1e-12)
    # batched
    o2, d2 = sensor_ray(np.array([[th, 0.0], [0.0, th]]), L_ARM, SonarMount())
    assert o2.shape == (2, 3) and d2.shape == (2, 3)
    np.testing.assert_allclose(d2[1], [0.0, math.sin(th), math.cos(th)], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    ux=st.floats(-1.2, 1.2),
    uy=st.floats(-1.2, 1.2),
    rng_m=st.floats(0.02, 4.0),
    rho=st.floats(0.0, 0.1),
)
def test_centre_lies_on_the_ray_at_range_plus_radius(
    ux: float, uy: float, rng_m: float, rho: float
) -> None:
    mount = SonarMount(offset_m=(0.01, 0.0, 0.0), axis=(0.0, 0.1, 1.0))
    o, d = sensor_ray_from_tip_pose(
        kinematics.tip_position([ux, uy], L_ARM), kinematics.tip_rotation([ux, uy], L_ARM), mount
    )
    c = centre_from_range(o, d, rng_m, rho)
    assert np.linalg.norm(c - o) == pytest.approx(rng_m + rho, rel=1e-9)
    assert float(np.linalg.norm(d)) == pytest.approx(1.0)


def test_centre_rejects_bad_range() -> None:
    for bad in (math.inf, math.nan, -0.1):
        with pytest.raises(ValueError):
            centre_from_range([0, 0, 0], [0, 0, 1], bad, 0.02)
    with pytest.raises(ValueError):
        centre_from_range([0, 0, 0], [0, 0, 0], 0.2, 0.02)


def test_measurement_covariance_shape_and_values() -> None:
    d = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    fov = math.radians(15.0)
    c = measurement_covariance(d, 0.5, 0.025, 0.003, fov)
    np.testing.assert_allclose(c, c.T)
    w = np.linalg.eigvalsh(c)
    var_a = 0.003**2 / 3.0
    var_l = ((0.525 * math.tan(fov / 2.0)) ** 2) / 4.0
    np.testing.assert_allclose(sorted(w), sorted([var_a, var_l, var_l]), rtol=1e-9)
    assert float(d @ c @ d) == pytest.approx(var_a)
    # lateral uncertainty grows with range
    c2 = measurement_covariance(d, 1.5, 0.025, 0.003, fov)
    assert np.trace(c2) > np.trace(c)


def test_rail_projection() -> None:
    p0 = np.array([0.0, 0.3, 0.4])
    dr = np.array([2.0, 0.0, 0.0])
    q = project_onto_line([0.12, 0.33, 0.38], p0, dr)
    np.testing.assert_allclose(q, [0.12, 0.3, 0.4])
    np.testing.assert_allclose(project_onto_line(q, p0, dr), q)  # idempotent
    c = measurement_covariance(np.array([0.0, 1.0, 0.0]), 0.4, 0.025, 0.003, 0.26)
    cp = project_covariance_onto_line(c, dr, 1e-8)
    assert cp[0, 0] == pytest.approx(c[0, 0] + 1e-8)
    assert cp[1, 1] == pytest.approx(1e-8)
    assert np.all(np.linalg.eigvalsh(cp) > 0.0)


def test_association_picks_nearest_inside_gate() -> None:
    pred = np.array([[0.0, 0.0, 0.5], [0.3, 0.0, 0.5], [0.0, 0.3, 0.5]])
    assert associate(np.array([0.28, 0.01, 0.5]), pred, gate=0.05**2) == 1
    assert associate(np.array([1.0, 1.0, 1.0]), pred, gate=0.05**2) is None
    assert associate(np.array([0.0, 0.0, 0.5]), np.zeros((0, 3))) is None
    covs = np.stack([np.eye(3) * 1e-4, np.eye(3) * 1e-6, np.eye(3) * 1e-6])
    # Equidistant in metres, but obstacle 0 is far less certain -> smaller Mahalanobis distance.
    z = np.array([0.15, 0.0, 0.5])
    assert associate(z, pred, covs, measurement_cov_m2=np.eye(3) * 1e-6, gate=1e6) == 0
    assert associate(z, pred, covs, measurement_cov_m2=np.eye(3) * 1e-6) is None


def test_full_pipeline_with_rail_projection() -> None:
    """Bent arm looking at a slider obstacle: centre on the rail, covariance PD, REP 117."""
    u = np.array([0.5, 0.2])
    tip = kinematics.tip_position(u, L_ARM)
    rot = kinematics.tip_rotation(u, L_ARM)
    mount = SonarMount(offset_m=(0.0, 0.0, 0.01))
    kw: dict[str, Any] = {
        'mount': mount,
        'obstacle_radius_m': 0.025,
        'accuracy_m': 0.003,
        'field_of_view_rad': math.radians(15.0),
        'min_range_m': 0.02,
        'max_range_m': 4.0,
    }
    o, d = sensor_ray_from_tip_pose(tip, rot, mount)
    true_centre = o + 0.325 * d
    rail = RailLine(
        point_m=tuple(true_centre - 0.2 * np.array([0.0, 1.0, 0.0])), direction=(0, 1, 0)
    )
    out = obstacle_measurement_from_range(0.3, tip, rot, rail=rail, **kw)
    assert out is not None
    centre, cov = out
    np.testing.assert_allclose(centre, true_centre, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(cov) > 0.0)
    free = obstacle_measurement_from_range(0.3, tip, rot, **kw)
    assert free is not None
    np.testing.assert_allclose(free[0], true_centre, atol=1e-12)
    for bad in (math.inf, -math.inf, math.nan, 5.0, 0.001):
        assert obstacle_measurement_from_range(bad, tip, rot, **kw) is None
