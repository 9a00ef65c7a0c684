"""Tests for contiro_control.allocation (tension allocation, servo torques, position mode)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_control.allocation import (
    TensionAllocator,
    position_commands,
    servo_torques_from_tensions,
)
from contiro_model import cables
from contiro_model.rig import load_rig

RIG = load_rig()
ALLOC = TensionAllocator(RIG)
T_PRE = RIG.cable_pretension_n
T_MAX = RIG.cable_max_tension_n
TAU_AXIS = ALLOC.max_axis_torque_nm

any_float = st.floats(allow_nan=False, allow_infinity=False, width=64)
torque_in_limits = st.floats(min_value=-TAU_AXIS, max_value=TAU_AXIS, allow_nan=False)


def test_limits_follow_rig() -> None:
    assert pytest.approx(RIG.servo_torque_limit_nm / RIG.pulley_radius_m) == T_MAX
    assert pytest.approx(RIG.cable_hole_radius_m * (T_MAX - T_PRE)) == TAU_AXIS


@settings(max_examples=150, deadline=None)
@given(tx=torque_in_limits, ty=torque_in_limits)
def test_reproduces_torque_within_limits(tx: float, ty: float) -> None:
    res = ALLOC.allocate(np.array([tx, ty]))
    assert not res.saturated
    np.testing.assert_allclose(res.torque_nm, [tx, ty], atol=1e-12)
    np.testing.assert_allclose(
        cables.generalized_force_from_tensions(res.tensions_n, RIG), [tx, ty], atol=1e-12
    )
    # minimum tension: in each opposed pair one cable sits exactly at the pretension
    t = res.tensions_n
    assert min(t[0], t[2]) == pytest.approx(T_PRE)
    assert min(t[1], t[3]) == pytest.approx(T_PRE)


@settings(max_examples=200, deadline=None)
@given(tx=any_float, ty=any_float)
def test_tensions_always_within_limits(tx: float, ty: float) -> None:
    res = ALLOC.allocate(np.array([tx, ty]))
    assert np.all(res.tensions_n >= T_PRE)
    assert np.all(res.tensions_n <= T_MAX)
    assert np.all(np.isfinite(res.torque_nm))
    servo = servo_torques_from_tensions(res.tensions_n, RIG)
    assert np.all(servo <= RIG.servo_torque_limit_nm + 1e-12)
    assert np.all(servo > 0.0)


def test_saturation_keeps_direction_and_reports() -> None:
    req = np.array([30.0, -10.0])
    res = ALLOC.allocate(req)
    assert res.saturated
    assert float(res.scale) < 1.0
    # the largest pair is at the limit, direction preserved
    assert max(res.tensions_n) == pytest.approx(T_MAX)
    cross = req[0] * res.torque_nm[1] - req[1] * res.torque_nm[0]
    assert abs(cross) < 1e-9
    assert float(res.torque_nm @ req) > 0.0


def test_batched_allocation() -> None:
    taus = np.array([[0.1, 0.0], [0.0, -0.2], [100.0, 0.0]])
    res = ALLOC.allocate(taus)
    assert res.tensions_n.shape == (3, 4)
    assert res.saturated
    np.testing.assert_allclose(res.torque_nm[:2], taus[:2], atol=1e-12)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match='NaN'):
        ALLOC.allocate(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match='shape'):
        ALLOC.allocate(np.array([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError):
        servo_torques_from_tensions(np.array([-1.0, 0.0, 0.0, 0.0]), RIG)
    bad = dataclasses.replace(RIG, cable_angles_rad=(0.0, 1.0, math.pi, 4.0))
    with pytest.raises(ValueError, match='opposed pairs'):
        TensionAllocator(bad)


def test_rotated_cable_layout_works() -> None:
    off = 0.3
    rig = dataclasses.replace(RIG, cable_angles_rad=tuple(off + k * math.pi / 2 for k in range(4)))
    res = TensionAllocator(rig).allocate(np.array([0.05, 0.02]))
    np.testing.assert_allclose(res.torque_nm, [0.05, 0.02], atol=1e-12)


def test_position_commands() -> None:
    q0 = position_commands(np.zeros(2), RIG)
    expected = T_PRE / (RIG.cable_stiffness_n_per_m * RIG.pulley_radius_m)
    np.testing.assert_allclose(q0, expected)
    u = np.array([0.3, -0.1])
    q = position_commands(u, RIG)
    np.testing.assert_allclose(q - expected, cables.servo_angles_from_bending_vector(u, RIG))
    # bending toward cable 0 pulls cable 0 in (positive servo angle)
    assert position_commands(np.array([0.2, 0.0]), RIG)[0] > expected
    with pytest.raises(ValueError, match='max_bending'):
        position_commands(np.array([2.0, 0.0]), RIG)
    with pytest.raises(ValueError):
        position_commands(np.array([np.nan, 0.0]), RIG)
    q_t = position_commands(u, RIG, tensions_n=np.array([2.0, 4.0, 2.0, 2.0]))
    assert q_t[1] > q[1]
    # mock convention: cables pre-stretched to the pretension at the kinematic angle
    q_mock = position_commands(u, RIG, installed_tension_n=T_PRE)
    np.testing.assert_allclose(q_mock, cables.servo_angles_from_bending_vector(u, RIG))
    with pytest.raises(ValueError, match='installed_tension_n'):
        position_commands(u, RIG, installed_tension_n=-1.0)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-0.6, 0.6),
    st.floats(-0.6, 0.6),
    st.lists(st.floats(0.0, 30.0), min_size=4, max_size=4),
)
def test_measured_torque_inverts_the_position_commands(ux: float, uy: float, t: list[float]):
    """Servo shafts where position_commands puts them, cable encoders at the bending: the
    measured torque is the generalized force of the commanded tensions."""
    from contiro_control.allocation import measured_generalized_torque, position_commands
    from contiro_model.cables import (
        generalized_force_from_tensions,
        servo_angles_from_bending_vector,
    )

    rig = load_rig()
    u = np.array([ux, uy])
    tensions = np.array(t)
    q_servo = position_commands(u, rig, tensions, installed_tension_n=rig.cable_pretension_n)
    q_cable = servo_angles_from_bending_vector(u, rig)
    tau = measured_generalized_torque(
        q_servo, q_cable, rig, installed_tension_n=rig.cable_pretension_n
    )
    np.testing.assert_allclose(tau, generalized_force_from_tensions(tensions, rig), atol=1e-9)


def test_measured_torque_slack_cables_pull_nothing_and_bad_input_is_refused() -> None:
    from contiro_control.allocation import measured_generalized_torque

    rig = load_rig()
    slack = measured_generalized_torque(
        np.full(4, -1.0), np.zeros(4), rig, installed_tension_n=rig.cable_pretension_n
    )
    assert np.all(slack == 0.0)
    with pytest.raises(ValueError, match='finite'):
        measured_generalized_torque(np.full(4, np.nan), np.zeros(4), rig, installed_tension_n=1.0)
    with pytest.raises(ValueError, match='arrays'):
        measured_generalized_torque(np.zeros(3), np.zeros(4), rig, installed_tension_n=1.0)
