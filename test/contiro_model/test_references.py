"""Tests for contiro_model.references (O- and V-shaped tip paths in bending-vector space)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import kinematics, references, rig

RIG = rig.load_rig()
O_REF = references.o_trajectory(rig=RIG)
O_OFFSET = references.o_trajectory(0.15, 12.0, centre_xy_m=(0.05, -0.03), rig=RIG)
V_REF = references.v_trajectory(rig=RIG)
H = 1e-5


def test_references_satisfy_protocol() -> None:
    assert isinstance(O_REF, references.Reference)
    assert isinstance(V_REF, references.Reference)
    assert isinstance(references.hold_reference((0.1, 0.0), RIG), references.Reference)
    assert O_REF.duration_s == pytest.approx(20.0)
    assert V_REF.duration_s == pytest.approx(10.0)


@pytest.mark.parametrize(
    ('ref', 'centre', 'radius'), [(O_REF, (0.0, 0.0), 0.2), (O_OFFSET, (0.05, -0.03), 0.15)]
)
def test_o_tip_on_circle(
    ref: references.TipPathReference, centre: tuple[float, float], radius: float
) -> None:
    t = np.linspace(0.0, ref.duration_s, 997)
    tip = ref.tip(t)
    dist = np.hypot(tip[:, 0] - centre[0], tip[:, 1] - centre[1])
    assert np.max(np.abs(dist - radius)) < 1e-9
    # tip is the forward kinematics of the sampled u (consistency with kinematics)
    u, _, _ = ref.sample(t)
    np.testing.assert_allclose(tip, kinematics.tip_position(u, RIG.arm_length_m), atol=1e-12)


def test_centred_o_has_constant_height_and_bending() -> None:
    t = np.linspace(0.0, 20.0, 101)
    tip = O_REF.tip(t)
    u, _, _ = O_REF.sample(t)
    assert np.ptp(tip[:, 2]) < 1e-9
    assert np.ptp(np.linalg.norm(u, axis=1)) < 1e-9
    # starts at angle 0 and advances counter-clockwise
    assert tip[0, 0] == pytest.approx(0.2)
    assert tip[25, 1] == pytest.approx(0.2, abs=1e-9)  # t = 5 s = quarter period


def test_clockwise_reverses_direction() -> None:
    cw = references.o_trajectory(clockwise=True, rig=RIG)
    assert cw.tip(np.array(5.0))[1] == pytest.approx(-0.2, abs=1e-9)


def test_v_vertex_at_rest_and_endpoints() -> None:
    t_vertex = 5.0
    _, du, ddu = V_REF.sample(np.array([0.0, t_vertex, 10.0]))
    np.testing.assert_allclose(du, 0.0, atol=1e-12)
    np.testing.assert_allclose(ddu, 0.0, atol=1e-12)
    tip = V_REF.tip(np.array([0.0, t_vertex, 10.0]))
    np.testing.assert_allclose(tip[:, :2], [[-0.15, 0.15], [0.0, -0.1], [0.15, 0.15]], atol=1e-9)
    # the speed near the vertex goes to zero continuously
    _, c_dot, _ = V_REF.path_xy(np.array([t_vertex - 1e-3, t_vertex + 1e-3]))
    assert np.all(np.linalg.norm(c_dot, axis=1) < 1e-6)


def test_v_legs_are_straight_and_turn_is_sharp() -> None:
    t1 = np.linspace(0.0, 5.0, 200)
    xy = V_REF.tip(t1)[:, :2]
    d = np.array([0.15, -0.25])
    cross = (xy[:, 0] + 0.15) * d[1] - (xy[:, 1] - 0.15) * d[0]
    assert np.max(np.abs(cross)) < 1e-9
    legs = np.array([[0.15, -0.25], [0.15, 0.25]])
    cosang = float(-legs[0] @ legs[1] / np.prod(np.linalg.norm(legs, axis=1)))
    assert math.degrees(math.acos(cosang)) < 90.0  # interior angle: a sharp turn


def test_v_with_dwell_holds_vertex() -> None:
    v = references.v_trajectory(leg_duration_s=(4.0, 6.0), vertex_dwell_s=1.0, rig=RIG)
    assert v.duration_s == pytest.approx(11.0)
    u, du, _ = v.sample(np.linspace(4.0, 5.0, 11))
    assert np.ptp(u, axis=0).max() < 1e-12
    np.testing.assert_allclose(du, 0.0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    which=st.sampled_from(['o', 'offset', 'v']),
    frac=st.floats(min_value=0.001, max_value=0.999),
)
def test_derivatives_match_central_differences(which: str, frac: float) -> None:
    ref = {'o': O_REF, 'offset': O_OFFSET, 'v': V_REF}[which]
    t = np.array(frac * ref.duration_s)
    _, du, ddu = ref.sample(t)
    up, dup, _ = ref.sample(t + H)
    um, dum, _ = ref.sample(t - H)
    np.testing.assert_allclose(du, (up - um) / (2 * H), atol=1e-7)
    # O(H) truncation error where the jerk jumps (V vertex): 60 |leg| H / T^3 ~ 1e-6
    np.testing.assert_allclose(ddu, (dup - dum) / (2 * H), atol=1e-5)


def test_batched_sampling_shapes_and_hold_outside_range() -> None:
    t = np.linspace(-1.0, 21.0, 12).reshape(3, 4)
    u, du, ddu = O_REF.sample(t)
    assert u.shape == du.shape == ddu.shape == (3, 4, 2)
    assert O_REF.tip(t).shape == (3, 4, 3)
    u0, du0, _ = O_REF.sample(np.array([-1.0, 0.0]))
    np.testing.assert_allclose(u0[0], u0[1])
    np.testing.assert_allclose(du0[0], 0.0)
    assert np.linalg.norm(du0[1]) > 0.1  # the circle starts at speed
    ue, due, _ = V_REF.sample(np.array([10.0, 50.0]))
    np.testing.assert_allclose(ue[0], ue[1])
    np.testing.assert_allclose(due, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match='NaN'):
        O_REF.sample(np.array([np.nan]))


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'radius_m': 0.3}, 'workspace'),
        ({'radius_m': 0.45}, 'reachable'),
        ({'radius_m': 0.2, 'centre_xy_m': (0.1, 0.0)}, 'workspace'),
        ({'radius_m': 0.2, 'period_s': 0.1}, 'speed'),
        ({'radius_m': 0.0}, 'radius_m'),
        ({'radius_m': float('nan')}, 'radius_m'),
        ({'period_s': -1.0}, 'period_s'),
        ({'centre_xy_m': (0.0, 0.0, 0.0)}, 'centre_xy_m'),
        ({'revolutions': 0.0}, 'revolutions'),
    ],
)
def test_invalid_o_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        references.o_trajectory(rig=RIG, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'vertex_xy_m': (0.0, -0.3)}, 'workspace'),
        ({'vertex_xy_m': (-0.15, 0.15)}, 'leg'),
        ({'leg_duration_s': 0.05}, 'speed'),
        ({'leg_duration_s': 0.0}, 'leg_duration_s'),
        ({'vertex_dwell_s': -1.0}, 'vertex_dwell_s'),
        ({'end_xy_m': (np.inf, 0.0)}, 'end_xy_m'),
    ],
)
def test_invalid_v_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        references.v_trajectory(rig=RIG, **kwargs)  # type: ignore[arg-type]


def test_hold_reference() -> None:
    ref = references.hold_reference((0.2, -0.1), RIG)
    u, du, ddu = ref.sample(np.linspace(0, 100, 7))
    np.testing.assert_allclose(u, np.tile([0.2, -0.1], (7, 1)))
    assert not np.any(du) and not np.any(ddu)
    assert math.isinf(ref.duration_s)
    with pytest.raises(ValueError):
        references.hold_reference((2.0, 0.0), RIG)
    with pytest.raises(ValueError):
        references.hold_reference((np.nan, 0.0), RIG)


def test_blend_from_starts_at_rest_and_joins_reference() -> None:
    u_start = np.array([0.05, -0.1])
    ref = references.blend_from(u_start, O_REF, 2.0, RIG)
    u, du, ddu = ref.sample(np.array(0.0))
    np.testing.assert_allclose(u, u_start)
    np.testing.assert_allclose(du, 0.0, atol=1e-15)
    np.testing.assert_allclose(ddu, 0.0, atol=1e-15)
    t = np.array([2.0, 3.0, 15.0])
    for a, b in zip(ref.sample(t), O_REF.sample(t), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    for tc in (0.3, 1.0, 1.7):
        tt = np.array(tc)
        _, d, dd = ref.sample(tt)
        np.testing.assert_allclose(
            d, (ref.sample(tt + H)[0] - ref.sample(tt - H)[0]) / (2 * H), atol=1e-7
        )
        np.testing.assert_allclose(
            dd, (ref.sample(tt + H)[1] - ref.sample(tt - H)[1]) / (2 * H), atol=1e-6
        )
    with pytest.raises(ValueError, match='blend_s'):
        references.blend_from(u_start, O_REF, 0.0, RIG)
    with pytest.raises(ValueError):
        references.blend_from((3.0, 0.0), O_REF, 1.0, RIG)


def test_blend_too_fast_is_refused() -> None:
    with pytest.raises(ValueError, match='speed'):
        references.blend_from((-0.6, 0.0), O_REF, 0.05, RIG)
