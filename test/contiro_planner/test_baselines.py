"""GO-MPC and APF-MPC baselines (CasADi / IPOPT) and the planner factory."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from contiro_model.rig import RigParameters
from contiro_planner.apf_mpc import ApfMpc, ApfMpcConfig
from contiro_planner.go_mpc import GoMpc, GoMpcConfig
from contiro_planner.planner import PLANNER_KINDS, make_planner
from contiro_planner.problem import ObstaclePrediction, Planner, TabulatedReference


@pytest.fixture(scope='module')
def go(rig: RigParameters) -> GoMpc:
    return GoMpc(GoMpcConfig(), rig)


@pytest.fixture(scope='module')
def apf(rig: RigParameters) -> ApfMpc:
    return ApfMpc(ApfMpcConfig(), rig)


@pytest.fixture(scope='module')
def go_rti(rig: RigParameters) -> GoMpc:
    return GoMpc(GoMpcConfig(solver='sqp_rti'), rig)


@pytest.fixture(scope='module')
def apf_rti(rig: RigParameters) -> ApfMpc:
    return ApfMpc(ApfMpcConfig(solver='sqp_rti'), rig)


def _static(point: np.ndarray) -> ObstaclePrediction:
    return ObstaclePrediction(point, np.zeros(3), 0.025, position_cov_m2=np.eye(3) * 1e-6)


@pytest.mark.parametrize('name', ['go', 'apf', 'go_rti', 'apf_rti'])
def test_baseline_avoids_static_obstacle(
    sim: Any, rig: RigParameters, o_path: TabulatedReference, name: str, request: Any
) -> None:
    planner = request.getfixturevalue(name)
    planner.reset()
    obstacle = _static(sim.path_point(o_path, 1.6, rig))
    log = sim.closed_loop(planner, o_path, lambda t: [obstacle], 3.8, rig)
    for step in log:
        assert step.plan.feasible, step.plan.stats
        theta = np.hypot(step.plan.u[1:, 0], step.plan.u[1:, 1])
        assert np.all(theta <= rig.max_bending_rad + 1e-6)
        assert step.true_clearance_m >= 0.01 - 1e-4  # d_safe
        if name.startswith('go'):
            assert step.true_slack_m >= -1e-4  # the Gaussian margin is a hard constraint
            assert step.plan.min_margin_m >= -1e-4
    assert max(s.tip_error_m for s in log) > 0.03
    # the real-time iteration takes one QP per cycle, so it closes the gap back to the path over
    # more cycles (6.3 mm left at the end where IPOPT's plans leave < 3 mm)
    assert log[-1].tip_error_m < (1e-2 if name.endswith('_rti') else 3e-3)
    assert all(s.plan.stats.solve_time_s > 0 for s in log)
    if name.endswith('_rti'):  # one QP per cycle
        assert all(s.plan.stats.iterations == 1 for s in log)


def test_nlp_solver_settings_are_checked() -> None:
    with pytest.raises(ValueError, match='solver'):
        GoMpcConfig(solver='snopt')
    with pytest.raises(ValueError, match='sqp_iterations'):
        GoMpcConfig(solver='sqp_rti', sqp_iterations=0)


def test_go_mpc_stops_when_infeasible(
    sim: Any, rig: RigParameters, o_path: TabulatedReference, go: GoMpc
) -> None:
    go.reset()
    u, du, _ = o_path.sample(np.array(0.0))
    # obstacle on the tip: the hard constraint cannot hold at any knot
    plan = go.plan(0.0, u, du, o_path, [_static(sim.path_point(o_path, 0.0, rig))])
    assert not plan.feasible
    assert plan.stats.status.startswith('stop')
    with pytest.raises(ValueError):
        go.plan(math.nan, u, du, o_path, [])


def test_factory_and_protocol(rig: RigParameters) -> None:
    for kind in PLANNER_KINDS:
        planner = make_planner(kind, rig, horizon_steps=5)
        assert isinstance(planner, Planner)
        assert planner.name == kind
        assert planner.horizon_steps == 5
        assert planner.step_s == rig.mpc_step_s
    with pytest.raises(ValueError, match='unknown planner kind'):
        make_planner('rrt_star', rig)
    with pytest.raises(ValueError, match='num_sample'):
        make_planner('go_mpc', rig, num_samples=10)
    with pytest.raises(ValueError, match='too many|max_obstacles'):
        planner = make_planner('go_mpc', rig, max_obstacles=1, horizon_steps=5)
        obstacles = [_static(np.array([1.0, 1.0, 1.0]))] * 2
        planner.plan(0.0, [0.0, 0.0], [0.0, 0.0], _Hold(), obstacles)


class _Hold:
    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z = np.zeros((*np.shape(t), 2))
        return z, z.copy(), z.copy()


def test_planner_parameters_from_replanner_yaml(rig: RigParameters) -> None:
    from pathlib import Path

    from contiro_model.rig import read_ros_params_yaml
    from contiro_planner.planner import planner_parameters

    yaml = Path(__file__).resolve().parents[2] / 'config' / 'replanner.yaml'
    p = read_ros_params_yaml(yaml)
    sto = planner_parameters('sto_mpc', p)
    assert sto['num_samples'] == p['samples'] and sto['seed'] == p['seed']
    assert sto['safety_distance_m'] == p['safety_distance_m']
    go = planner_parameters('go_mpc', p)
    assert 'num_samples' not in go and 'seed' not in go
    assert go['solver'] == p['nlp_solver']
    assert planner_parameters('apf_mpc', {**p, 'nlp_solver': 'sqp_rti'})['solver'] == 'sqp_rti'
    # 0 means "the default": not passed on
    defaults = planner_parameters('go_mpc', {**p, 'horizon_steps': 0, 'step_s': 0.0})
    assert 'horizon_steps' not in defaults and 'step_s' not in defaults
    for kind in PLANNER_KINDS:  # every keyword is one make_planner accepts
        make_planner(kind, rig, **{**planner_parameters(kind, p), 'horizon_steps': 5})
