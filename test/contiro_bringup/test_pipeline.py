"""The ROS-free planning pipeline of the Tables 1-2 reproduction (contiro_bringup.pipeline) and
its report (bench/reproduce.py): compute time is charged, an overrun keeps the previous plan, a
run with the iteration charge repeats exactly, bad settings are refused."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from contiro_bringup.pipeline import (
    ITERATION_COST_S,
    PIPELINES,
    PipelineConfig,
    _errors,
    run_pipeline,
)
from contiro_perception.obstacle_estimator import estimator_tuning, make_estimator

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ('field', 'value'),
    [
        ('planner', 'rrt'),
        ('controller', 'pid'),
        ('physics', 'ode'),
        ('charge', 'free'),
        ('task', 's'),
        ('duration_s', 0.0),
        ('duration_s', math.nan),
        ('control_rate_hz', -100.0),
        ('start_s', -1.0),
    ],
)
def test_invalid_settings_are_refused(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        PipelineConfig(**{field: value})  # type: ignore[arg-type]


def test_iteration_charge_needs_a_cost_for_the_planner() -> None:
    with pytest.raises(ValueError, match='iteration_cost_s'):
        PipelineConfig(planner='go_mpc', charge='iterations', iteration_cost_s={'sto_mpc': 1e-3})
    with pytest.raises(ValueError, match='iteration_cost_s'):
        PipelineConfig(charge='iterations', iteration_cost_s={'sto_mpc': math.inf})


def test_errors_are_the_rmse_mae_and_max_of_the_distance() -> None:
    a = np.zeros((4, 3))
    b = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    rmse, mae, worst = _errors(a, b)
    assert rmse == pytest.approx(math.sqrt((25 + 0 + 1 + 4) / 4))
    assert mae == pytest.approx((5 + 0 + 1 + 2) / 4)
    assert worst == 5.0


def _sto(seconds: float, seed: int = 0, cost_s: float | None = None) -> PipelineConfig:
    costs = dict(ITERATION_COST_S) if cost_s is None else {'sto_mpc': cost_s}
    return PipelineConfig(
        planner='sto_mpc',
        physics='cc',
        charge='iterations',
        seed=seed,
        duration_s=seconds,
        iteration_cost_s=costs,
    )


def test_an_iteration_charged_run_repeats_exactly() -> None:
    first = run_pipeline(_sto(3.0, seed=3))
    second = run_pipeline(_sto(3.0, seed=3))
    assert first.figures() == second.figures()
    assert np.array_equal(first.tip_m, second.tip_m)
    assert np.array_equal(first.plan_tip_m, second.plan_tip_m)
    other = run_pipeline(_sto(3.0, seed=4))  # the seed reaches the camera noise and sampling
    assert not np.array_equal(first.tip_m, other.tip_m)


def test_a_solve_longer_than_the_period_costs_the_ticks_it_overlaps() -> None:
    # 120 ms per plan at a 50 ms period: each plan covers its tick and the next two
    slow = run_pipeline(_sto(3.0, cost_s=0.12))
    assert np.all(slow.charged_s == 0.12)
    ticks = slow.plans + slow.overruns
    assert abs(slow.overruns - 2 * slow.plans) <= 2, (slow.plans, slow.overruns)
    fast = run_pipeline(_sto(3.0, cost_s=0.0005))
    assert fast.overruns == 0
    assert fast.plans == ticks


def test_the_obstacle_velocity_estimate_converges() -> None:
    result = run_pipeline(_sto(4.0))
    error = result.obstacle_velocity_error_m_s
    assert error.shape == result.time_s.shape
    assert error[0] > 0.05  # the estimate starts at rest, the slider moves at 0.1 m/s
    rmse, convergence_s, steady_m_s = result.velocity_figures()
    assert 0.0 < rmse < 0.1
    assert 0.0 < convergence_s < 2.0  # 0.76 s measured
    assert steady_m_s < 0.015  # 0.0098 m/s measured
    # a band nothing reaches: no convergence time rather than a made-up one
    assert math.isnan(result.velocity_figures(band_m_s=1e-6)[1])


def test_a_plan_that_never_finishes_never_reaches_the_controller() -> None:
    never = run_pipeline(_sto(2.0, cost_s=100.0))
    assert never.plans == 1  # every later tick is an overrun
    assert never.overruns > 0
    # the controller's reference stayed the start pose the whole run
    assert np.ptp(never.plan_tip_m, axis=0).max() == 0.0
    served = run_pipeline(_sto(2.0))
    assert np.ptp(served.plan_tip_m, axis=0).max() > 0.01  # the task moved the reference


def test_estimator_tuning_picks_the_static_or_dynamic_values() -> None:
    from contiro_model.rig import read_ros_params_yaml

    p = read_ros_params_yaml(REPO / 'config' / 'observer.yaml')
    static = estimator_tuning('kalman', p, static=True)
    dynamic = estimator_tuning('kalman', p, static=False)
    assert static['accel_psd_m2_s3'] == p['kalman.static_accel_psd_m2_s3']
    assert dynamic['accel_psd_m2_s3'] == p['kalman.accel_psd_m2_s3']
    sto = estimator_tuning('super_twisting', p, static=False)
    assert sto['lipschitz_bound_m_s2'] == p['super_twisting.lipschitz_bound_m_s2']
    assert sto['default_variance_m2'] == pytest.approx(p['camera.noise_m'] ** 2)
    fd = estimator_tuning('finite_difference', p, static=True)
    assert fd['cutoff_hz'] == p['finite_difference.static_cutoff_hz']
    for kind, tuning in (('kalman', static), ('super_twisting', sto), ('finite_difference', fd)):
        make_estimator(kind, **tuning)  # type: ignore[arg-type]  # every key is accepted


@pytest.mark.slow
def test_the_reproduction_report_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = importlib.util.spec_from_file_location('reproduce', REPO / 'bench' / 'reproduce.py')
    assert spec is not None and spec.loader is not None
    reproduce = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reproduce)
    code = reproduce.main(
        [
            '--seeds', '2', '--seconds', '3', '--tasks', 'o', '--physics', 'cc',
            '--charges', 'iterations', '--frequencies', '1', '--gains', '10',
            '--tables', '2,4', '--out', str(tmp_path),
        ]
    )  # fmt: skip
    assert code == 0
    text = (tmp_path / 'reproduction.md').read_text()
    for label in ('STO-MPC', 'GO-MPC', 'APF-MPC', 'GO-MPC, SQP-RTI', 'APF-MPC, SQP-RTI'):
        assert f'| {label} |' in text
    assert '2.35 / 1.87 / 5.62' in text  # the paper's column
    results = json.loads((tmp_path / 'results.json').read_text())
    assert len(results) == 2 * len(PIPELINES)
    assert {r['planner'] for r in results} == set(PIPELINES)
    assert all(math.isfinite(r['plan_rmse_mm']) for r in results)
    # every pipeline has the same obstacle observer on the same camera frames
    for seed in (0, 1):
        velocity = {r['velocity_rmse_m_s'] for r in results if r['seed'] == seed}
        assert len(velocity) == 1 and 0.0 < velocity.pop() < 0.1
    info = json.loads((tmp_path / 'manifest.json').read_text())
    assert info['git_revision'] and info['packages']['numpy'] != 'not installed'
    assert (tmp_path / 'tip_paths_o_cc.png').stat().st_size > 1000
    assert (tmp_path / 'errors_o_cc.png').stat().st_size > 1000
    # the reported interval is over the two seeds
    assert ' ± ' in text
    # Table 4: one sine and the step, for position and torque actuation on the CC plant
    cells = json.loads((tmp_path / 'table4.json').read_text())
    assert {(c['actuation'], c['kind']) for c in cells} == {
        ('position', 'sine'),
        ('position', 'step'),
        ('torque', 'sine'),
        ('torque', 'step'),
    }
    assert all(math.isfinite(c['closed_loop_suppression']) for c in cells)
    assert '## Table 4' in text and '| 0.3 N sine, 1 Hz |' in text
    # the compact tables again from the saved figures, without rerunning anything
    capsys.readouterr()
    assert reproduce.main(['--summarize', str(tmp_path / 'results.json')]) == 0
    compact = capsys.readouterr().out
    assert '**O path, cc plant** (2 seeds, charge: iterations)' in compact
    assert compact.count('| STO-MPC |') == 1 and '(2.35)' in compact


def test_a_refused_state_is_counted_and_the_previous_plan_kept(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from contiro_planner.sto_mpc import StoMpc

    original = StoMpc.plan
    calls = {'n': 0}

    def sometimes_refuse(self: StoMpc, *args: object, **kwargs: object) -> object:
        calls['n'] += 1
        if calls['n'] > 5 and calls['n'] % 2 == 0:  # as for a state past the bending limit
            raise ValueError('state |u| = 1.64 rad exceeds the bending limit 1.5708 rad')
        return original(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(StoMpc, 'plan', sometimes_refuse)
    result = run_pipeline(_sto(2.0))
    assert len(result.plan_errors) > 5
    assert 'bending limit' in result.plan_errors[0]
    assert result.figures()['plan_errors'] == len(result.plan_errors)
    assert result.plans == len(result.solve_s)  # refused solves still took their time
    assert result.plan_rmse_m < 0.02  # the controller kept following the plans it had


@pytest.mark.slow
def test_the_estimator_extension_is_written(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location('reproduce', REPO / 'bench' / 'reproduce.py')
    assert spec is not None and spec.loader is not None
    reproduce = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reproduce)
    code = reproduce.main(
        [
            '--tables', '3x', '--estimator-seeds', '2', '--estimator-seconds', '2',
            '--out', str(tmp_path),
        ]
    )  # fmt: skip
    assert code == 0
    text = (tmp_path / 'reproduction.md').read_text()
    assert '## Table 3, extension' in text
    for name in ('super_twisting', 'super_twisting_explicit', 'kalman', 'finite_difference'):
        assert f'| {name} | tuned, no gate |' in text
    saved = json.loads((tmp_path / 'table3x.json').read_text())
    assert len(saved['cells']) == 2 * 4 * 3 * 4  # sensors x estimators x settings x motions
    from contiro_bringup.estimation import ESTIMATORS

    assert set(saved['tuning']) == {f'{e}/{s}' for e in ESTIMATORS for s in ('camera', 'sonar')}
    for sensor in ('camera', 'sonar'):
        assert (tmp_path / f'estimators_{sensor}.png').stat().st_size > 1000
