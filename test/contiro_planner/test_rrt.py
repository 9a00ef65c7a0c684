"""RRT in the bending-vector plane (the STO-MPC initial feasible trajectory)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from contiro_planner.rrt import RrtConfig, path_length, rrt_plan


def _wall(points: np.ndarray) -> np.ndarray:
    """Free unless inside a wall x in [-0.1, 0.1] with |y| < 0.6 (a gap above y = 0.6)."""
    p = np.atleast_2d(points)
    blocked = (np.abs(p[:, 0]) < 0.1) & (p[:, 1] < 0.6)
    return ~blocked


def test_rrt_goes_around_a_wall() -> None:
    start, goal = np.array([-0.5, 0.0]), np.array([0.5, 0.0])
    path = rrt_plan(start, goal, _wall, 1.2, np.random.default_rng(0), RrtConfig())
    assert path is not None
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_allclose(path[-1], goal)
    dense = np.concatenate(
        [a + np.linspace(0, 1, 50)[:, None] * (b - a) for a, b in itertools.pairwise(path)]
    )
    assert np.all(_wall(dense))
    assert np.all(np.hypot(path[:, 0], path[:, 1]) <= 1.2 + 1e-12)
    assert path_length(path) > 1.0  # had to detour


def test_rrt_is_deterministic_and_fails_cleanly() -> None:
    a = rrt_plan(np.array([-0.5, 0.0]), np.array([0.5, 0.0]), _wall, 1.2, np.random.default_rng(4))
    b = rrt_plan(np.array([-0.5, 0.0]), np.array([0.5, 0.0]), _wall, 1.2, np.random.default_rng(4))
    assert a is not None and b is not None
    assert np.array_equal(a, b)
    # the gap is outside the disk: no path
    none = rrt_plan(
        np.array([-0.5, 0.0]),
        np.array([0.5, 0.0]),
        _wall,
        0.55,
        np.random.default_rng(0),
        RrtConfig(max_iterations=300),
    )
    assert none is None
    # start in collision
    assert rrt_plan(np.zeros(2), np.array([0.5, 0.0]), _wall, 1.2, np.random.default_rng(0)) is None


def test_rrt_config_validation() -> None:
    with pytest.raises(ValueError, match='step_rad'):
        RrtConfig(step_rad=0.0)
    with pytest.raises(ValueError, match='goal_bias'):
        RrtConfig(goal_bias=2.0)
