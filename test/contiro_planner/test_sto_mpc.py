"""STO-MPC closed-loop behaviour on the nominal double integrator (paper Sec. 2.2, 3.2)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from contiro_model import references
from contiro_model.rig import RigParameters
from contiro_planner.problem import ObstaclePrediction, TabulatedReference
from contiro_planner.sto_mpc import StoMpc, StoMpcConfig, noise_filter_matrix

K_TEST = 128


def _static(position: np.ndarray, sigma_m: float = 0.001) -> ObstaclePrediction:
    return ObstaclePrediction(
        position_m=position,
        velocity_m_s=np.zeros(3),
        radius_m=0.025,
        position_cov_m2=np.eye(3) * sigma_m**2,
        obstacle_id='static',
    )


def _assert_safe_and_back(log: list, rig: RigParameters, theta_max: float) -> None:
    for step in log:
        assert step.plan.feasible, step.plan.stats
        assert step.true_slack_m >= 0.0, (step.t_s, step.true_slack_m)
        assert step.plan.min_margin_m >= 0.0
        theta = np.hypot(step.plan.u[1:, 0], step.plan.u[1:, 1])
        assert np.all(theta <= theta_max + 1e-12)
        assert step.plan.u.shape == (11, 2)
        assert step.plan.tip_m.shape == (11, 3)
    # back on the reference after the obstacle
    assert log[-1].tip_error_m < 2e-3
    assert max(s.tip_error_m for s in log) > 0.03  # it did have to deviate


def test_static_obstacle_on_o_path(
    sim: Any, rig: RigParameters, o_path: TabulatedReference
) -> None:
    obstacle = _static(sim.path_point(o_path, 5.0, rig))
    planner = StoMpc(StoMpcConfig(num_samples=K_TEST, seed=1), rig)
    log = sim.closed_loop(planner, o_path, lambda t: [obstacle], 9.0, rig)
    _assert_safe_and_back(log, rig, rig.max_bending_rad)
    assert all(s.plan.stats.ns_per_sample_step > 0.0 for s in log)


def test_dynamic_obstacle_crossing(
    sim: Any, rig: RigParameters, o_path: TabulatedReference
) -> None:
    crossing = sim.path_point(o_path, 5.0, rig)
    velocity = np.array([0.3, 0.0, 0.0])  # slider speed, crosses the path at t = 5 s

    def obstacles(t: float) -> list[ObstaclePrediction]:
        return [
            ObstaclePrediction(
                position_m=crossing + (t - 5.0) * velocity,
                velocity_m_s=velocity,
                radius_m=0.025,
                stamp_s=t,
                position_cov_m2=np.eye(3) * 1e-6,
                velocity_cov_m2_s2=np.eye(3) * 1e-4,
            )
        ]

    planner = StoMpc(StoMpcConfig(num_samples=K_TEST, seed=2), rig)
    log = sim.closed_loop(planner, o_path, obstacles, 8.0, rig)
    _assert_safe_and_back(log, rig, rig.max_bending_rad)


def test_curvature_limit_is_never_exceeded(sim: Any, rig: RigParameters) -> None:
    tight = dataclasses.replace(rig, max_bending_rad=0.8)
    o_path = TabulatedReference(references.o_trajectory(rig=tight), 0.0, 20.0, 0.01)
    point = sim.path_point(o_path, 5.0, tight)
    point[:2] *= 0.9  # slightly inside the circle: the detour goes outward, to the limit
    planner = StoMpc(StoMpcConfig(num_samples=K_TEST), tight)
    log = sim.closed_loop(planner, o_path, lambda t: [_static(point)], 8.0, tight)
    _assert_safe_and_back(log, tight, 0.8)
    assert max(np.hypot(*s.plan.u[1:].T).max() for s in log) > 0.79  # the limit was active


def test_noisy_obstacle_gets_a_wider_berth(
    sim: Any, rig: RigParameters, o_path: TabulatedReference
) -> None:
    point = sim.path_point(o_path, 4.0, rig)
    clearances = []
    for sigma in (0.001, 0.02):
        planner = StoMpc(StoMpcConfig(num_samples=K_TEST), rig)
        log = sim.closed_loop(planner, o_path, lambda t, s=sigma: [_static(point, s)], 7.0, rig)
        assert all(step.true_slack_m >= 0.0 for step in log)
        clearances.append(min(step.true_clearance_m for step in log))
    assert clearances[1] > clearances[0] + 0.02  # z * (0.02 - 0.001) = 0.031 m


def test_same_seed_same_plan_bitwise(
    sim: Any, rig: RigParameters, o_path: TabulatedReference
) -> None:
    obstacle = _static(sim.path_point(o_path, 1.0, rig))
    plans = []
    for seed in (7, 7, 8):
        planner = StoMpc(StoMpcConfig(num_samples=64, seed=seed), rig)
        u, du, _ = o_path.sample(np.array(0.0))
        seq = []
        for i in range(6):
            plan = planner.plan(0.05 * i, u, du, o_path, [obstacle])
            u, du = plan.u[1], plan.du[1]
            seq.append(plan)
        plans.append(seq)
    for a, b in zip(plans[0], plans[1], strict=True):
        for name in ('times_s', 'u', 'du', 'ddu', 'tip_m'):
            assert np.array_equal(getattr(a, name), getattr(b, name))
        assert a.cost == b.cost
    assert any(not np.array_equal(a.ddu, c.ddu) for a, c in zip(plans[0], plans[2], strict=True))
    # reset() restores the seed
    planner = StoMpc(StoMpcConfig(num_samples=64, seed=7), rig)
    u, du, _ = o_path.sample(np.array(0.0))
    first = planner.plan(0.0, u, du, o_path, [obstacle])
    planner.reset()
    assert np.array_equal(planner.plan(0.0, u, du, o_path, [obstacle]).ddu, first.ddu)


@pytest.mark.parametrize(
    ('t', 'u', 'du'),
    [
        (math.nan, [0.1, 0.0], [0.0, 0.0]),
        (0.0, [math.nan, 0.0], [0.0, 0.0]),
        (0.0, [0.1, 0.0], [math.inf, 0.0]),
        (0.0, [0.1, 0.0, 0.0], [0.0, 0.0]),
        (0.0, [3.0, 0.0], [0.0, 0.0]),  # far beyond the bending limit
    ],
)
def test_bad_state_raises(
    rig: RigParameters, o_path: TabulatedReference, t: float, u: list[float], du: list[float]
) -> None:
    planner = StoMpc(StoMpcConfig(num_samples=16), rig)
    with pytest.raises(ValueError):
        planner.plan(t, u, du, o_path, [])


def test_bad_obstacle_raises(rig: RigParameters, o_path: TabulatedReference) -> None:
    with pytest.raises(ValueError, match='position_m'):
        ObstaclePrediction(position_m=[math.nan, 0, 0], velocity_m_s=[0, 0, 0], radius_m=0.02)
    with pytest.raises(ValueError, match='velocity_m_s'):
        ObstaclePrediction(position_m=[0, 0, 0], velocity_m_s=[0, math.inf, 0], radius_m=0.02)
    with pytest.raises(ValueError, match='position_cov_m2'):
        ObstaclePrediction(
            position_m=[0, 0, 0],
            velocity_m_s=[0, 0, 0],
            radius_m=0.02,
            position_cov_m2=np.full((3, 3), math.nan),
        )
    planner = StoMpc(StoMpcConfig(num_samples=16), rig)
    with pytest.raises(ValueError, match='ObstaclePrediction'):
        planner.plan(0.0, [0.7, 0.0], [0.0, 0.0], o_path, [object()])  # type: ignore[list-item]


def test_no_feasible_plan_brakes_to_rest(
    sim: Any, rig: RigParameters, o_path: TabulatedReference
) -> None:
    u, du, _ = o_path.sample(np.array(0.0))
    tip = sim.path_point(o_path, 0.0, rig)
    # an obstacle flying at the tip at 3 m/s from 0.45 m away: unavoidable within the horizon
    velocity = np.array([-3.0, 0.0, 0.0])
    fast = ObstaclePrediction(
        position_m=tip + np.array([0.45, 0.0, 0.0]), velocity_m_s=velocity, radius_m=0.025
    )
    planner = StoMpc(StoMpcConfig(num_samples=64), rig)
    plan = planner.plan(0.0, u, du, o_path, [fast])
    assert not plan.feasible
    assert plan.stats.status.startswith('stop')
    assert plan.stats.num_violating_samples >= 64 - 1
    speed = np.hypot(plan.du[:, 0], plan.du[:, 1])
    assert np.all(np.diff(speed) <= 1e-12)  # decelerates monotonically
    assert speed[-1] == pytest.approx(0.0, abs=1e-12)  # and comes to rest
    accel = np.hypot(plan.ddu[:-1, 0], plan.ddu[:-1, 1])
    assert np.all(accel <= planner.config.joint_accel_limit_rad_s2 + 1e-9)


def test_rrt_seed_when_the_reference_is_blocked(sim: Any, rig: RigParameters) -> None:
    ua = np.array([0.6, -0.3])
    ub = np.array([0.6, 0.3])
    hold = references.hold_reference(ub, rig)
    middle = sim.path_point(
        TabulatedReference(references.hold_reference(np.array([0.6, 0.0]), rig), 0, 1, 0.5),
        0.0,
        rig,
    )
    obstacle = _static(middle, 0.0005)
    # tiny sampling noise: only the straight line is explored, so it is blocked
    planner = StoMpc(
        StoMpcConfig(num_samples=32, noise_std_rad_s2=0.05, horizon_steps=20, seed=3), rig
    )
    plan = planner.plan(0.0, ua, np.zeros(2), hold, [obstacle])
    assert plan.stats.used_fallback
    assert plan.feasible
    assert plan.min_margin_m >= 0.0


def test_noise_filters_have_unit_variance() -> None:
    for kind in ('none', 'lowpass', 'savgol'):
        f = noise_filter_matrix(kind, 12, 0.7, 5, 2)
        assert f.shape == (12, 12)
        np.testing.assert_allclose(np.sum(f * f, axis=1), 1.0, rtol=1e-12)
    lowpass = noise_filter_matrix('lowpass', 12, 0.7, 5, 2)
    xi = np.random.default_rng(0).standard_normal((12, 20000))
    y = lowpass @ xi
    corr = np.mean(y[5] * y[6])
    assert corr == pytest.approx(0.7, abs=0.03)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match='num_samples'):
        StoMpcConfig(num_samples=2)
    with pytest.raises(ValueError, match='confidence'):
        StoMpcConfig(confidence=1.0)
    with pytest.raises(ValueError, match='noise_smoothing'):
        StoMpcConfig(noise_smoothing='gauss')
    with pytest.raises(ValueError, match='exceeds'):
        StoMpc(StoMpcConfig(horizon_steps=200, step_s=0.05))
