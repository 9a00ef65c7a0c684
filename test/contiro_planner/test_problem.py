"""The shared problem: factored kinematics, rollout, obstacle prediction, chance margin."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import kinematics
from contiro_model.rig import RigParameters
from contiro_planner.problem import (
    ObstaclePrediction,
    PlannerConfig,
    TabulatedReference,
    TrajectoryEvaluator,
    chance_quantile,
    collision_fractions,
    covering_radius_m,
    evaluate_controls,
    rollout,
    stopping_controls,
)

finite = st.floats(-1.5, 1.5, allow_nan=False)


@given(ux=finite, uy=finite)
@settings(max_examples=60, deadline=None)
def test_factored_points_match_contiro_model(rig: RigParameters, ux: float, uy: float) -> None:
    ev = TrajectoryEvaluator(PlannerConfig(), rig)
    u = np.array([ux, uy])
    c_xy, c_z = ev.coefficients(u)
    points = np.concatenate([c_xy[:, None] * u, c_z[:, None]], axis=1)
    expected = kinematics.backbone_points(u, ev.fractions, rig.arm_length_m)
    np.testing.assert_allclose(points, expected, atol=1e-12)
    # float32 hot path, (2, N, K) layout
    c32, z32 = ev.coefficients32(np.ascontiguousarray(u[:, None, None]))
    np.testing.assert_allclose(c32[:, 0, 0], c_xy, atol=1e-6)
    np.testing.assert_allclose(z32[:, 0, 0], c_z, atol=1e-6)


def test_straight_pose_is_exact(rig: RigParameters) -> None:
    ev = TrajectoryEvaluator(PlannerConfig(), rig)
    c_xy, c_z = ev.coefficients(np.zeros(2))
    np.testing.assert_allclose(c_z, rig.arm_length_m * ev.fractions, rtol=1e-15)
    np.testing.assert_allclose(c_xy, 0.5 * rig.arm_length_m * ev.fractions**2, rtol=1e-12)


@given(ux=finite, uy=finite)
@settings(max_examples=30, deadline=None)
def test_covering_spheres_contain_the_backbone(rig: RigParameters, ux: float, uy: float) -> None:
    m = 8
    centres = kinematics.backbone_points(np.array([ux, uy]), collision_fractions(m), 0.6)
    dense = kinematics.backbone_points(np.array([ux, uy]), np.linspace(0, 1, 401), 0.6)
    nearest = np.min(np.linalg.norm(dense[:, None] - centres[None], axis=-1), axis=1)
    # every backbone point lies within half a piece (arc >= chord) of a sphere centre, so the
    # sphere of radius hypot(r, L / 2M) contains the disk of radius r around it
    assert np.all(nearest <= 0.6 / (2 * m) + 1e-12)
    assert covering_radius_m(0.015, 0.6, m) == pytest.approx(math.hypot(0.015, 0.0375))


def test_rollout_is_the_double_integrator() -> None:
    rng = np.random.default_rng(0)
    n, k, dt = 12, 5, 0.05
    ddu = rng.normal(0.0, 2.0, (2, n, k))
    u0 = np.array([0.3, -0.2])
    du0 = np.array([0.1, 0.05])
    u, du, eff, speed_ex, bend_ex = rollout(u0, du0, ddu, dt, 100.0, 10.0)
    for sample in range(k):
        x, v = u0.copy(), du0.copy()
        for step in range(n):
            a = ddu[:, step, sample]
            x = x + v * dt + 0.5 * a * dt * dt
            v = v + a * dt
            np.testing.assert_allclose(u[:, step, sample], x, atol=1e-12)
            np.testing.assert_allclose(du[:, step, sample], v, atol=1e-12)
    np.testing.assert_allclose(eff, ddu, atol=1e-12)
    assert np.all(speed_ex == 0.0)
    assert np.all(bend_ex == 0.0)


def test_rollout_saturates_speed_and_bending() -> None:
    n, dt = 20, 0.05
    ddu = np.full((2, n, 1), 10.0)
    u, du, eff, speed_ex, bend_ex = rollout(np.zeros(2), np.zeros(2), ddu, dt, 1.0, 0.5)
    assert np.all(np.abs(du) <= 1.0 + 1e-12)
    assert np.all(np.hypot(u[0], u[1]) <= 0.5 + 1e-12)
    assert speed_ex[0] > 0.0
    assert bend_ex[0] > 0.0
    assert np.all(np.abs(eff) <= 10.0 + 1e-9)


def test_stopping_controls_come_to_rest() -> None:
    du0 = np.array([0.8, -0.6])
    controls = stopping_controls(du0, 10, 0.05, 4.0)
    speed = np.linalg.norm(du0 + np.cumsum(controls, axis=0) * 0.05, axis=1)
    assert np.all(np.diff(speed) <= 1e-12)
    assert speed[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.linalg.norm(controls, axis=1) <= 4.0 + 1e-12)


def test_obstacle_prediction_is_constant_velocity() -> None:
    """Paper eq. (9) with xi = 0; the covariance grows with the velocity covariance."""
    o = ObstaclePrediction(
        position_m=[0.1, 0.2, 0.3],
        velocity_m_s=[0.5, 0.0, -0.1],
        radius_m=0.02,
        stamp_s=1.0,
        position_cov_m2=np.eye(3) * 1e-4,
        velocity_cov_m2_s2=np.eye(3) * 1e-2,
    )
    centres, cov = o.predict(np.array([1.0, 1.5, 2.0]))
    np.testing.assert_allclose(centres[2], [0.6, 0.2, 0.2])
    np.testing.assert_allclose(cov[1], np.eye(3) * (1e-4 + 0.25 * 1e-2))
    with pytest.raises(ValueError, match='positive semi-definite'):
        ObstaclePrediction([0, 0, 0], [0, 0, 0], 0.02, position_cov_m2=-np.eye(3))
    with pytest.raises(ValueError, match='symmetric'):
        ObstaclePrediction([0, 0, 0], [0, 0, 0], 0.02, position_cov_m2=np.triu(np.ones((3, 3))))
    with pytest.raises(ValueError, match='radius_m'):
        ObstaclePrediction([0, 0, 0], [0, 0, 0], 0.0)


def test_chance_quantiles() -> None:
    assert chance_quantile(0.95) == pytest.approx(1.6449, abs=1e-4)
    assert chance_quantile(0.99) == pytest.approx(2.3263, abs=1e-4)


def test_anisotropic_margin_uses_the_line_of_sight(rig: RigParameters) -> None:
    """sigma_n = sqrt(n^T Sigma n): variance across the line of sight does not widen it."""
    config = PlannerConfig(horizon_steps=4)
    ev = TrajectoryEvaluator(config, rig)
    u = np.zeros(2)  # straight arm along +z; obstacle beside the tip along +x
    tip = kinematics.tip_position(u, rig.arm_length_m)
    centre = tip + np.array([0.2, 0.0, 0.0])

    class Hold:
        def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            z = np.zeros((*np.shape(t), 2))
            return z, z.copy(), z.copy()

    margins = []
    for cov in (np.diag([1e-4, 1e-12, 1e-12]), np.diag([1e-12, 1e-4, 1e-4])):
        o = ObstaclePrediction(centre, np.zeros(3), 0.02, position_cov_m2=cov)
        ctx = ev.context(0.0, u, np.zeros(2), np.zeros(2), Hold(), [o])
        _, _, _, result = evaluate_controls(ev, ctx, np.zeros((4, 2)))
        margins.append(result.min_margin_m[0])
    z = chance_quantile(0.95)
    assert margins[1] - margins[0] == pytest.approx(z * 0.01, abs=1e-4)


def test_tabulated_reference_matches(rig: RigParameters) -> None:
    from contiro_model import references

    ref = references.o_trajectory(rig=rig)
    tab = TabulatedReference(ref, 0.0, 20.0, 0.01)
    t = np.random.default_rng(1).uniform(0.0, 20.0, 50)
    for a, b in zip(ref.sample(t), tab.sample(t), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)


@given(ux=finite, uy=finite)
@settings(max_examples=40, deadline=None)
def test_backbone_jacobian_bound(ux: float, uy: float) -> None:
    """|dp(s)/du| <= s / 2: the bound behind the evaluator's broad phase."""
    f = np.linspace(0.05, 1.0, 12)
    _, jac, _ = kinematics.backbone_point_derivatives(np.array([ux, uy]), f, 0.6)
    norms = np.linalg.norm(jac, ord=2, axis=(-2, -1))
    assert np.all(norms <= 0.5 * 0.6 * f + 1e-12)


def test_batched_float32_evaluation_matches_single(rig: RigParameters) -> None:
    """Batch (float32, broad phase, buffers) and one-at-a-time float64 agree."""
    n, k = 10, 24
    ev = TrajectoryEvaluator(PlannerConfig(horizon_steps=n), rig)
    u0 = np.array([0.6, 0.1])
    du0 = np.array([0.0, 0.2])
    tip_near = kinematics.tip_position(u0 + np.array([0.0, 0.08]), rig.arm_length_m)
    obstacles = [
        ObstaclePrediction(tip_near, [0.0, 0.0, 0.0], 0.02, position_cov_m2=np.eye(3) * 1e-5),
        ObstaclePrediction(
            tip_near + np.array([0.05, 0.0, 0.0]),
            [-0.1, 0.0, 0.0],
            0.02,
            position_cov_m2=np.diag([1e-5, 4e-5, 1e-6]),
        ),
        ObstaclePrediction([2.0, 2.0, 2.0], [0.0, 0.0, 0.0], 0.02),  # far away: skipped
    ]

    class Hold:
        def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            z = np.zeros((*np.shape(t), 2))
            return z + u0, z.copy(), z.copy()

    ctx = ev.context(0.0, u0, du0, np.zeros(2), Hold(), obstacles)
    rng = np.random.default_rng(5)
    controls = rng.normal(0.0, 3.0, (2, n, k))
    controls[:, :, 0] = 0.0  # sample 0 is the broad phase's reference
    ws = ev.workspace(n, k, np.float32)
    u, du, eff, sx, bx = rollout(
        u0,
        du0,
        controls.astype(np.float32),
        ev.step_s,
        ev.speed_limit_rad_s,
        ev.max_bending_rad,
        ws,
    )
    batch = ev.evaluate(ctx, u, du, eff, sx, bx, ws=ws)
    for i in range(k):
        _, _, _, single = evaluate_controls(ev, ctx, controls[:, :, i].T)
        # float32 distances: ~1e-6 m error where the arm is deep inside a margin
        assert batch.cost[i] == pytest.approx(single.cost[0], rel=1e-3, abs=1e-4)
        assert batch.violations[i] == single.violations[0]
    assert np.any(batch.violations > 0)  # the case exercises the chance constraint
