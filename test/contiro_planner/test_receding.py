"""Receding-horizon bookkeeping: plan shifting, plan anchoring, posts as covering spheres."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_planner.problem import ObstaclePrediction, Plan, PlanStats
from contiro_planner.receding import cylinder_as_spheres, plan_start, shift_plan


def constant_accel_plan(t0: float = 10.0, steps: int = 10, dt: float = 0.05) -> Plan:
    times = t0 + dt * np.arange(steps + 1)
    a = np.array([0.4, -0.2])
    tau = (times - t0)[:, None]
    u = np.array([0.1, 0.2]) + np.array([0.3, 0.1]) * tau + 0.5 * a * tau**2
    du = np.array([0.3, 0.1]) + a * tau
    ddu = np.tile(a, (steps + 1, 1))
    return Plan(
        times,
        u,
        du,
        ddu,
        np.zeros((steps + 1, 3)),
        0.0,
        np.inf,
        np.inf,
        True,
        PlanStats(solve_time_s=0.0),
    )


@settings(max_examples=50, deadline=None)
@given(st.floats(10.0, 10.49))
def test_shift_plan_starts_at_now_on_the_planned_motion(now: float) -> None:
    plan = constant_accel_plan()
    times, u, du, ddu = shift_plan(plan, now)
    assert times[0] == now and np.all(np.diff(times) > 0)
    tau = now - 10.0
    np.testing.assert_allclose(
        u[0], [0.1 + 0.3 * tau + 0.2 * tau**2, 0.2 + 0.1 * tau - 0.1 * tau**2]
    )
    np.testing.assert_allclose(du[0], [0.3 + 0.4 * tau, 0.1 - 0.2 * tau])
    np.testing.assert_array_equal(u[1:], plan.u[plan.times_s > now])
    assert len(times) == len(u) == len(du) == len(ddu)


def test_shift_plan_runs_out() -> None:
    plan = constant_accel_plan()
    assert shift_plan(plan, 9.0) is None  # before the plan
    assert shift_plan(plan, 10.5) is None  # past its last step


def test_plan_start_keeps_the_plan_while_the_measurement_agrees() -> None:
    plan = constant_accel_plan()
    planned = shift_plan(plan, 10.1)
    near = planned[1][0] + np.array([0.01, 0.0])
    u0, du0, anchored = plan_start(plan, 10.1, near, np.zeros(2), 0.06)
    assert anchored
    np.testing.assert_array_equal(u0, planned[1][0])
    np.testing.assert_array_equal(du0, planned[2][0])
    far = planned[1][0] + np.array([0.1, 0.0])
    u0, du0, anchored = plan_start(plan, 10.1, far, np.ones(2), 0.06)
    assert not anchored
    np.testing.assert_array_equal(u0, far)
    np.testing.assert_array_equal(du0, np.ones(2))
    assert not plan_start(plan, 10.1, near, np.zeros(2), 0.0)[2], 'tolerance 0: always measured'
    assert not plan_start(None, 10.1, near, np.zeros(2), 0.06)[2]


@pytest.mark.parametrize(
    ('tip_z', 'expected_z'), [(0.55, (0.55, 0.51)), (0.9, (0.6, 0.6)), (0.02, (0.02, 0.0))]
)
def test_cylinder_as_spheres_cover_the_post_at_the_tips_height(tip_z, expected_z) -> None:
    post = ObstaclePrediction(
        np.array([0.26, 0.0, 0.0]),
        np.array([0.01, 0.0, 0.3]),
        0.025,
        stamp_s=1.0,
        obstacle_id='static_0',
    )
    spheres = cylinder_as_spheres(post, tip_z, 0.6)
    assert [s.obstacle_id for s in spheres] == ['static_0#0', 'static_0#1']
    assert tuple(s.position_m[2] for s in spheres) == pytest.approx(expected_z)
    for sphere in spheres:
        np.testing.assert_array_equal(sphere.position_m[:2], [0.26, 0.0])
        assert sphere.velocity_m_s[2] == 0.0  # a post does not move along its own axis
        assert sphere.radius_m == pytest.approx(np.hypot(0.025, 0.02))
        assert sphere.stamp_s == 1.0
    # the two spheres cover the cylinder between their centres: at the midpoint the union
    # still reaches the post's radius
    gap = abs(spheres[0].position_m[2] - spheres[1].position_m[2]) / 2
    assert np.sqrt(spheres[0].radius_m ** 2 - gap**2) >= post.radius_m - 1e-12
