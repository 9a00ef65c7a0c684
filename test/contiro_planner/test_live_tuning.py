"""Live tuning at core level: StoMpc.retune and AnytimeBudget.reconfigure (ROS-free).

A planner retuned while running must plan exactly as one built with the new values (nothing
derived from a tuned value is left stale), keep its preallocated buffers, and refuse a value it
cannot use without changing anything.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from contiro_model.rig import RigParameters
from contiro_planner.anytime import AnytimeBudget, AnytimeConfig
from contiro_planner.problem import ObstaclePrediction, TabulatedReference
from contiro_planner.sto_mpc import StoMpc, StoMpcConfig

CHANGES: list[dict[str, Any]] = [
    {'confidence': 0.99},
    {'safety_distance_m': 0.03},
    {'tip_accel_limit_m_s2': 0.5},
    {'joint_speed_limit_rad_s': 0.3},
    {'noise_std_rad_s2': 0.5},
    {'confidence': 0.9, 'noise_std_rad_s2': 2.0, 'safety_distance_m': 0.0},
]


def _plans(planner: StoMpc, o_path: TabulatedReference, obstacle: ObstaclePrediction) -> list:  # type: ignore[type-arg]
    u, du, _ = o_path.sample(np.array(0.0))
    out = []
    for i in range(4):
        plan = planner.plan(0.05 * i, u, du, o_path, [obstacle])
        u, du = plan.u[1], plan.du[1]
        out.append(plan)
    return out


@pytest.mark.parametrize('changes', CHANGES, ids=','.join)
def test_a_retuned_planner_plans_as_one_built_with_the_new_values(
    rig: RigParameters, o_path: TabulatedReference, changes: dict[str, Any]
) -> None:
    tip = np.array([0.2 * np.cos(0.3), 0.2 * np.sin(0.3), 0.55])
    obstacle = ObstaclePrediction(tip, np.zeros(3), 0.025, position_cov_m2=4e-6 * np.eye(3))
    base = StoMpcConfig(num_samples=64, seed=4, joint_speed_limit_rad_s=0.8)
    running = StoMpc(base, rig)
    old = _plans(running, o_path, obstacle)
    buffers = (running._kparams, running._filter32, running._filter64, running._xi_flat)
    running.retune(**changes)
    assert all(
        a is b
        for a, b in zip(
            buffers,
            (running._kparams, running._filter32, running._filter64, running._xi_flat),
            strict=True,
        )
    ), 'retune keeps the preallocated buffers'
    running.reset()  # same seed, no warm start: comparable with a fresh planner
    fresh = StoMpc(replace(base, **changes), rig)
    assert np.array_equal(running._kparams, fresh._kparams)
    new = _plans(running, o_path, obstacle)
    expected = _plans(fresh, o_path, obstacle)
    for a, b in zip(new, expected, strict=True):
        assert np.array_equal(a.ddu, b.ddu) and a.cost == b.cost
    assert any(not np.array_equal(a.ddu, b.ddu) for a, b in zip(old, new, strict=True)) or any(
        a.cost != b.cost for a, b in zip(old, new, strict=True)
    ), 'the change must matter'


def test_retune_refuses_and_changes_nothing(rig: RigParameters) -> None:
    planner = StoMpc(StoMpcConfig(num_samples=32), rig)
    config, kparams = planner.config, planner._kparams.copy()
    with pytest.raises(ValueError):
        planner.retune(confidence=0.95, noise_std_rad_s2=-1.0)
    with pytest.raises(TypeError, match='num_samples'):
        planner.retune(num_samples=16)
    assert planner.config is config and np.array_equal(planner._kparams, kparams)


def test_budget_reconfigure_clamps_into_the_new_limits() -> None:
    config = AnytimeConfig(period_s=0.05, nominal_samples=1024, min_samples=128)
    budget = AnytimeBudget(config)
    budget.record(0.2)  # a slow solve: shrinks towards the floor
    assert budget.samples < 512
    budget.reconfigure(replace(config, min_samples=1024))
    assert budget.samples == 1024 and budget.min_samples == 1024
    budget.record(0.2)
    assert budget.samples == 1024, 'never below the new floor'
    budget.reconfigure(replace(config, period_s=0.1, target_fraction=0.3, grow_fraction=0.18))
    budget.record(0.04)  # above 30 % of 100 ms: shrinks
    assert budget.shrinks == 3 and budget.samples < 1024
