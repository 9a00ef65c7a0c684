"""Cable map (paper eq. (2)-(3)) with the project's sign conventions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from contiro_model.cables import (
    bending_vector_from_cable_changes,
    bending_vector_from_servo_angles,
    cable_length_changes,
    cable_matrix,
    generalized_force_from_tensions,
    servo_angles_from_bending_vector,
)
from contiro_model.rig import RigParameters, load_rig

RIG = load_rig()
SETTINGS = settings(derandomize=True, deadline=None, max_examples=150, database=None)

_bend = st.floats(-math.pi / 2, math.pi / 2, allow_nan=False)
_bending_batches = arrays(np.float64, st.sampled_from([(2,), (3, 2), (2, 4, 2)]), elements=_bend)


@pytest.fixture(scope='module')
def rig() -> RigParameters:
    return RIG


def test_cable_matrix_rows(rig: RigParameters) -> None:
    a = cable_matrix(rig)
    assert a.shape == (4, 2)
    r = rig.cable_hole_radius_m
    for i, beta in enumerate(rig.cable_angles_rad):
        np.testing.assert_allclose(a[i], [-r * math.cos(beta), -r * math.sin(beta)], atol=1e-18)


def test_signs_bending_toward_cable_zero(rig: RigParameters) -> None:
    # Cable 0 sits at beta = 0; bending toward +x shortens it and lengthens cable 2.
    theta = 0.5
    dl = cable_length_changes([theta, 0.0], rig)
    r = rig.cable_hole_radius_m
    np.testing.assert_allclose(dl, [-r * theta, 0.0, r * theta, 0.0], atol=1e-15)
    q = servo_angles_from_bending_vector([theta, 0.0], rig)
    assert q[0] > 0.0 > q[2]  # servo 0 pulls its cable in
    np.testing.assert_allclose(q, -dl / rig.pulley_radius_m, atol=1e-15)


def test_paper_eq3_magnitude(rig: RigParameters) -> None:
    # |dl_i| = r theta |cos(alpha - beta_i)| (paper eq. (3)).
    theta, alpha = 1.1, 0.7
    u = theta * np.array([math.cos(alpha), math.sin(alpha)])
    beta = np.asarray(rig.cable_angles_rad)
    expected = -rig.cable_hole_radius_m * theta * np.cos(alpha - beta)
    np.testing.assert_allclose(cable_length_changes(u, rig), expected, atol=1e-15)


@SETTINGS
@given(u=_bending_batches)
def test_cable_and_servo_round_trips(u: np.ndarray) -> None:
    dl = cable_length_changes(u, RIG)
    assert dl.shape == (*u.shape[:-1], 4)
    np.testing.assert_allclose(bending_vector_from_cable_changes(dl, RIG), u, atol=1e-14)
    q = servo_angles_from_bending_vector(u, RIG)
    assert q.shape == (*u.shape[:-1], 4)
    np.testing.assert_allclose(bending_vector_from_servo_angles(q, RIG), u, atol=1e-14)
    # Opposite cables change by equal and opposite amounts (antagonistic pairs).
    np.testing.assert_allclose(dl[..., 0], -dl[..., 2], atol=1e-16)
    np.testing.assert_allclose(dl[..., 1], -dl[..., 3], atol=1e-16)


def test_least_squares_projects_inconsistent_changes(rig: RigParameters) -> None:
    u = np.array([0.3, -0.2])
    stretch = np.full(4, 1e-4)  # equal stretch of all cables carries no bending
    back = bending_vector_from_cable_changes(cable_length_changes(u, rig) + stretch, rig)
    np.testing.assert_allclose(back, u, atol=1e-13)


@SETTINGS
@given(
    tensions=arrays(np.float64, (3, 4), elements=st.floats(0.0, 500.0, allow_nan=False)),
    du=arrays(np.float64, (3, 2), elements=st.floats(-5.0, 5.0, allow_nan=False)),
)
def test_generalized_force_by_virtual_work(tensions: np.ndarray, du: np.ndarray) -> None:
    tau = generalized_force_from_tensions(tensions, RIG)
    assert tau.shape == (3, 2)
    # Power delivered to the arm = sum T_i * (cable pull-in rate) = -T . (A du).
    power_cables = -np.sum(tensions * cable_length_changes(du, RIG), axis=-1)
    np.testing.assert_allclose(np.sum(tau * du, axis=-1), power_cables, rtol=1e-12, atol=1e-12)


def test_generalized_force_direction(rig: RigParameters) -> None:
    tau = generalized_force_from_tensions([10.0, 0.0, 0.0, 0.0], rig)
    np.testing.assert_allclose(tau, [10.0 * rig.cable_hole_radius_m, 0.0], atol=1e-15)
    balanced = generalized_force_from_tensions([5.0, 5.0, 5.0, 5.0], rig)
    np.testing.assert_allclose(balanced, 0.0, atol=1e-15)


def test_bad_input_raises(rig: RigParameters) -> None:
    with pytest.raises(ValueError, match='>= 0'):
        generalized_force_from_tensions([1.0, -0.1, 0.0, 0.0], rig)
    with pytest.raises(ValueError, match='NaN'):
        generalized_force_from_tensions([1.0, math.nan, 0.0, 0.0], rig)
    with pytest.raises(ValueError, match='NaN'):
        cable_length_changes([math.nan, 0.0], rig)
    with pytest.raises(ValueError, match='shape'):
        cable_length_changes([0.1, 0.2, 0.3], rig)
    with pytest.raises(ValueError, match='shape'):
        bending_vector_from_cable_changes([0.1, 0.2], rig)
    with pytest.raises(ValueError, match='inf'):
        bending_vector_from_servo_angles([math.inf, 0.0, 0.0, 0.0], rig)
