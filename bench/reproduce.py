"""The paper's Tables 1-2 in closed loop with the planners' compute time charged, an estimator
extension of Table 3, and Table 4's disturbance suppression with the ADO on and off (issue 15).

    .venv/bin/python bench/reproduce.py                    # 10 seeds, O and V, both plants,
                                                           # both charges (~1.5 h here)
    .venv/bin/python bench/reproduce.py --quick            # 2 seeds, 8 s, O, both plants
    .venv/bin/python bench/reproduce.py --seeds 3 --tasks o --physics cc --charges iterations

Each cell is one planning pipeline (STO-MPC, GO-MPC or APF-MPC with config/replanner.yaml's
settings), through the same ADO-RITSMC controller, on one of the mock's plants (``cc``: the
constant-curvature model, ``mujoco``: the disk chain), on the O or V task with the post and
the slider of config/mock_hardware.yaml (``contiro_bringup.pipeline``: a plan takes effect only
after its solve time; an overrun keeps the previous plan). ``--charges``: ``measured`` charges
each solve's wall time on this machine, ``iterations`` the solve's iteration count times a
fixed cost per iteration of the planner (``pipeline.ITERATION_COST_S``), which makes a run
repeat to the digit for a seed.

Table 3, extension (``--tables 3x``; ``contiro_bringup.estimation``): not a paper table. The
obstacle estimators (super-twisting in both discretisations, Kalman, finite difference) on a
Monte-Carlo set of slider manoeuvres, camera and sonar-like streams, every estimator's prior
from one acceleration bound and tuned on held-out seeds, with and without the gate.

Table 4 (``--tables 4``; ``contiro_bringup.disturbance``): the arm held at a bent pose under a
sinusoidal tip force of each ``--frequencies`` and a step, ADO-RITSMC with each observer gain of
``--gains`` and with the ADO's compensation off, on each plant (position actuation; on the CC
plant torque actuation too): the estimate's and the closed loop's suppression, beside the
first-order bound of the observer and the paper's "> 90 %".

Writes ``OUT/reproduction.md`` (each table beside the paper's, mean and 95 % interval over the
seeds), ``OUT/results.json``, ``OUT/table4.json`` and ``OUT/table3x.json`` (every run's
figures), ``OUT/manifest.json`` (arguments, git revision, machine, package versions),
``OUT/tip_paths_<task>_<physics>.png`` and ``errors_*.png`` (seed 0) and
``OUT/estimators_<sensor>.png`` (3x); ``OUT`` defaults to ``runs/reproduce-<UTC time>``.
Progress goes to stderr.
"""

from __future__ import annotations

import os

# single-threaded BLAS: the planners' GEMMs are tiny, and solve times then do not depend on
# how many cores the machine has
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse
import datetime
import importlib.metadata
import json
import math
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from contiro_bringup.disturbance import (
    APPLIED_TORQUES,
    DisturbanceConfig,
    DisturbanceRun,
    closed_loop_suppression,
    estimate_suppression,
    first_order_estimate_suppression,
    run_disturbance,
)
from contiro_bringup.pipeline import (
    CHARGES,
    ITERATION_COST_S,
    PHYSICS,
    PIPELINES,
    PipelineConfig,
    PipelineResult,
    run_pipeline,
)
from contiro_model.rig import load_rig

REPO = Path(__file__).resolve().parents[1]
LABELS = {
    'sto_mpc': 'STO-MPC',
    'go_mpc': 'GO-MPC',
    'apf_mpc': 'APF-MPC',
    'go_mpc_rti': 'GO-MPC, SQP-RTI',
    'apf_mpc_rti': 'APF-MPC, SQP-RTI',
}
#: The paper's Table 2 (tip tracking RMSE / MAE / MaxAE [mm]) and Table 1 (peak computation
#: time [s]), on its rig.
PAPER_TABLE2_MM = {
    'sto_mpc': (2.35, 1.87, 5.62),
    'go_mpc': (2.89, 2.31, 6.45),
    'apf_mpc': (3.72, 2.98, 8.13),
}
PAPER_TABLE1_PEAK_S = {'sto_mpc': 0.13, 'go_mpc': 0.14, 'apf_mpc': 0.17}
#: The paper's Table 3 (velocity estimation RMSE [m/s], convergence time [s], steady-state
#: error [m/s]); Table 1 repeats the last two (0.50 s for STO-MPC).
PAPER_TABLE3 = {
    'sto_mpc': (0.0032, 0.48, 0.0015),
    'go_mpc': (0.0045, 0.62, 0.0021),
    'apf_mpc': (0.0068, 0.95, 0.0034),
}
PACKAGES = ('numpy', 'scipy', 'numba', 'casadi', 'mujoco')


def interval(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % Student-t interval (nan for one value)."""
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    mean = float(np.mean(x))
    if x.size < 2:
        return mean, math.nan
    half = float(stats.t.ppf(0.975, x.size - 1) * np.std(x, ddof=1) / math.sqrt(x.size))
    return mean, half


def fmt(values: Sequence[float], digits: int = 1) -> str:
    mean, half = interval(values)
    if math.isnan(half):
        return f'{mean:.{digits}f}'
    return f'{mean:.{digits}f} ± {half:.{digits}f}'


def manifest(args: argparse.Namespace) -> dict[str, Any]:
    def git(*command: str) -> str:
        try:
            return subprocess.run(
                ['git', *command], cwd=REPO, capture_output=True, text=True, check=True
            ).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return 'unknown'

    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = 'not installed'
    return {
        'command': [sys.executable, *sys.argv],
        'arguments': vars(args),
        'git_revision': git('rev-parse', 'HEAD'),
        'git_dirty': bool(git('status', '--porcelain', '--untracked-files=no')),
        'machine': {
            'platform': platform.platform(),
            'processor': platform.processor() or platform.machine(),
            'cpus': os.cpu_count(),
            'python': platform.python_version(),
        },
        'packages': versions,
        'iteration_cost_s': dict(ITERATION_COST_S),
        'started_utc': datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds'),
    }


def table(results: list[PipelineResult], physics: str, task: str, charge: str) -> list[str]:
    """One markdown table: the planners of a (physics, task, charge) cell set."""
    lines = [
        f'### {task.upper()} path, {physics} plant, compute charged: {charge}',
        '',
        '| pipeline | tip vs plan RMSE / MAE / MaxAE [mm] | paper (Table 2) | tip vs task '
        'RMSE [mm] | min clearance [mm] | contact steps | solve p50 / p99 / peak [ms] | '
        'paper peak (Table 1) | plans / overruns / infeasible / refused | slider velocity '
        'estimate: RMSE [mm/s] / convergence [s] / steady [mm/s] | paper (Table 3) |',
        '|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for kind in PIPELINES:
        rows = [
            r.figures()
            for r in results
            if (r.config.planner, r.config.physics, r.config.task, r.config.charge)
            == (kind, physics, task, charge)
        ]
        if not rows:
            continue

        def col(name: str, digits: int = 1, rows: list[dict[str, float]] = rows) -> str:
            return fmt([r[name] for r in rows], digits)

        base = PIPELINES[kind][0]
        paper = PAPER_TABLE2_MM[base]
        lines.append(
            f'| {LABELS[kind]} | {col("plan_rmse_mm")} / {col("plan_mae_mm")} / '
            f'{col("plan_max_mm")} | {paper[0]} / {paper[1]} / {paper[2]} | '
            f'{col("task_rmse_mm")} | {col("min_clearance_mm")} | {col("contact_steps", 0)} | '
            f'{col("solve_p50_ms", 2)} / {col("solve_p99_ms", 1)} / {col("solve_max_ms", 1)} | '
            f'{1e3 * PAPER_TABLE1_PEAK_S[base]:.0f} ms | {col("plans", 0)} / '
            f'{col("overruns", 0)} / {col("infeasible_plans", 0)} / {col("plan_errors", 0)} | '
            f'{fmt([1e3 * r["velocity_rmse_m_s"] for r in rows])} / '
            f'{col("velocity_convergence_s", 2)} / '
            f'{fmt([1e3 * r["velocity_steady_m_s"] for r in rows])} | '
            f'{1e3 * PAPER_TABLE3[base][0]:g} / {PAPER_TABLE3[base][1]:g} / '
            f'{1e3 * PAPER_TABLE3[base][2]:g} |'
        )
    return [*lines, '']


def summary(rows: list[dict[str, Any]]) -> list[str]:
    """The compact tables of docs/reproduction.md from ``results.json`` rows: per plant and
    task, each pipeline's tracking, clearance, contact and compute figures."""
    lines: list[str] = []
    for physics, task, charge in dict.fromkeys(
        (r['physics'], r['task'], r['charge']) for r in rows
    ):
        sub = [r for r in rows if (r['physics'], r['task'], r['charge']) == (physics, task, charge)]
        seeds = len({r['seed'] for r in sub})
        lines += [
            f'**{task.upper()} path, {physics} plant** ({seeds} seeds, charge: {charge})',
            '',
            '| pipeline | tip vs plan RMSE [mm] (paper) | MaxAE [mm] | tip vs task RMSE [mm] | '
            'min clearance [mm] | runs with contact | solve p99 / peak [ms] | overruns of '
            'the ticks |',
            '|---|---|---|---|---|---|---|---|',
        ]
        for kind in PIPELINES:
            runs = [r for r in sub if r['planner'] == kind]
            if not runs:
                continue

            def col(name: str, digits: int = 1, runs: list[dict[str, Any]] = runs) -> str:
                return fmt([r[name] for r in runs], digits)

            contact = sum(1 for r in runs if r['contact_steps'] > 0)
            ticks = runs[0]['plans'] + runs[0]['overruns']
            lines.append(
                f'| {LABELS[kind]} | {col("plan_rmse_mm")} '
                f'({PAPER_TABLE2_MM[PIPELINES[kind][0]][0]}) | {col("plan_max_mm")} | '
                f'{col("task_rmse_mm")} | {col("min_clearance_mm")} | {contact} of {len(runs)} | '
                f'{col("solve_p99_ms")} / {col("solve_max_ms", 0)} | '
                f'{col("overruns", 0)} of {ticks:.0f} |'
            )
        lines.append('')
    return lines


def _row(r: PipelineResult) -> dict[str, Any]:
    """One run's line of results.json."""
    c = r.config
    return {
        'planner': c.planner,
        'physics': c.physics,
        'task': c.task,
        'charge': c.charge,
        'seed': c.seed,
        **r.figures(),
    }


def plot_paths(results: list[PipelineResult], physics: str, task: str, out: Path) -> Path | None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    chosen = [
        r
        for r in results
        if (r.config.physics, r.config.task, r.config.seed) == (physics, task, 0)
        and r.config.charge == results[0].config.charge
    ]
    if not chosen:
        return None
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    ax.plot(*chosen[0].task_tip_m[:, :2].T, 'k--', lw=1, label='task')
    for r in chosen:
        ax.plot(*r.tip_m[:, :2].T, lw=1.2, label=f'{LABELS[r.config.planner]} tip')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_aspect('equal')
    ax.set_title(f'{task.upper()} path, {physics} plant, seed 0 ({chosen[0].config.charge})')
    ax.legend(fontsize=8)
    path = out / f'tip_paths_{task}_{physics}.png'
    fig.savefig(path, dpi=110, bbox_inches='tight')
    plt.close(fig)
    # the paper's Figs. 10-11 kind: tracking error and the slider velocity estimate's error
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True)
    for r in chosen:
        error_mm = 1e3 * np.linalg.norm(r.tip_m - r.plan_tip_m, axis=1)
        top.plot(r.time_s, error_mm, lw=0.8, label=LABELS[r.config.planner])
    bottom.plot(chosen[0].time_s, 1e3 * chosen[0].obstacle_velocity_error_m_s, 'k', lw=0.8)
    top.set_ylabel('tip vs plan [mm]')
    top.legend(fontsize=7, ncol=2)
    bottom.set_ylabel('slider velocity\nestimate error [mm/s]')
    bottom.set_xlabel('time [s]')
    top.set_title(f'{task.upper()} path, {physics} plant, seed 0 ({chosen[0].config.charge})')
    errors = out / f'errors_{task}_{physics}.png'
    fig.savefig(errors, dpi=110, bbox_inches='tight')
    plt.close(fig)
    return path


def ado_grid(
    physics_list: Sequence[str], frequencies: Sequence[float], gains: Sequence[float]
) -> list[dict[str, Any]]:
    """Table 4's cells: per plant, actuation, disturbance and gain the two suppressions."""
    rig = load_rig()
    cells: list[dict[str, Any]] = []
    # position actuation with the ADO fed the commanded torque and the measured one (the servo
    # loop modelled); torque actuation (CC plant only: it limit-cycles) with the commanded one
    setups = [(p, 'position', a) for p in physics_list for a in APPLIED_TORQUES]
    setups += [(p, 'torque', 'commanded') for p in physics_list if p == 'cc']
    for physics, actuation, applied in setups:

        def run(
            setup: tuple[str, str, str] = (physics, actuation, applied), **kw: Any
        ) -> DisturbanceRun:
            config = DisturbanceConfig(
                physics=setup[0], actuation=setup[1], applied_torque=setup[2], **kw
            )
            return run_disturbance(config, rig)

        quiet_off = run(kind='none', lambda_a=0.0)
        quiet_on = {g: run(kind='none', observer_gain_per_s=g) for g in gains}
        disturbances = [('sine', f) for f in frequencies] + [('step', 0.0)]
        for kind, f in disturbances:
            extra = {'frequency_hz': f} if kind == 'sine' else {}
            off = run(kind=kind, lambda_a=0.0, **extra)
            for g in gains:
                on = run(kind=kind, observer_gain_per_s=g, **extra)
                closed, d_on, d_off = closed_loop_suppression(on, quiet_on[g], off, quiet_off)
                cells.append(
                    {
                        'physics': physics,
                        'actuation': actuation,
                        'applied_torque': applied,
                        'kind': kind,
                        'frequency_hz': f,
                        'gain_per_s': g,
                        'estimate_suppression': estimate_suppression(on, quiet_on[g]),
                        'first_order_bound': (
                            first_order_estimate_suppression(f, g) if kind == 'sine' else 1.0
                        ),
                        'closed_loop_suppression': closed,
                        'deviation_on_mm': 1e3 * d_on,
                        'deviation_off_mm': 1e3 * d_off,
                    }
                )
            print(
                f'[table 4] {physics} {actuation} ({applied} torque) {kind} {f:g} Hz done',
                file=sys.stderr,
                flush=True,
            )
    return cells


def table4(cells: list[dict[str, Any]]) -> list[str]:
    lines = [
        '## Table 4: disturbance suppression, ADO on and off',
        '',
        'Each cell: estimate suppression / closed-loop suppression [%] (first-order bound of the '
        "estimate's in brackets); the paper reports > 90 % for ADO-RITSMC and < 75 % for FNTSMC "
        '(its definition is not given). Tip deviation caused by the disturbance without the ADO '
        'in the last column.',
        '',
    ]

    def setup(c: dict[str, Any]) -> tuple[str, str, str]:
        return c['physics'], c['actuation'], c.get('applied_torque', 'commanded')

    for physics, actuation, applied in dict.fromkeys(setup(c) for c in cells):
        sub = [c for c in cells if setup(c) == (physics, actuation, applied)]
        gains = list(dict.fromkeys(c['gain_per_s'] for c in sub))
        lines += [
            f'### {physics} plant, {actuation} actuation, ADO on the {applied} torque',
            '',
            '| disturbance | '
            + ' | '.join(f'G = {g:g} 1/s' for g in gains)
            + ' | D without ADO [mm] |',
            '|---|' + '---|' * len(gains) + '---|',
        ]
        for kind, f in dict.fromkeys((c['kind'], c['frequency_hz']) for c in sub):
            row = [c for c in sub if (c['kind'], c['frequency_hz']) == (kind, f)]
            name = f'0.3 N sine, {f:g} Hz' if kind == 'sine' else '0.3 N step'
            cols = []
            for c in row:
                bound = f' ({100 * c["first_order_bound"]:.0f})' if kind == 'sine' else ''
                cols.append(
                    f'{100 * c["estimate_suppression"]:.0f}{bound} / '
                    f'{100 * c["closed_loop_suppression"]:.0f}'
                )
            lines.append(
                f'| {name} | ' + ' | '.join(cols) + f' | {row[0]["deviation_off_mm"]:.2f} |'
            )
        lines.append('')
    return lines


def table3x(cells: list[Any], tuning: dict[str, Any], seeds: int, seconds: float) -> list[str]:
    """The estimator comparison (contiro_bringup.estimation), one table per sensor."""
    from contiro_bringup import estimation

    lines = [
        '## Table 3, extension: the obstacle estimators on manoeuvres (not a paper table)',
        '',
        f'Seeds 0-{seeds - 1}, {seconds:g} s per run; knobs tuned on seeds '
        f'{estimation.TUNING_SEED_OFFSET}+ (never reported), each from the prior set by the one '
        f'acceleration bound {estimation.A_MAX_M_S2:g} m/s^2. Each motion cell: along-rail '
        'velocity RMSE [mm/s], mean ± 95 % interval, and in brackets the peak of its '
        f'{estimation.SETTLING_WINDOW_S:g} s windowed RMS after the first second. Settling: '
        f'the windowed RMS inside {1e3 * estimation.SETTLING_BAND_M_S:g} mm/s for good, '
        'constant motion (runs settled / runs, mean time of those).',
        '',
    ]
    for sensor in dict.fromkeys(c.sensor for c in cells):
        lines += [
            f'### {sensor}',
            '',
            '| estimator | setting | knob | '
            + ' | '.join(estimation.MOTIONS)
            + ' | settling (constant) | gate rejections |',
            '|---|---|---|' + '---|' * len(estimation.MOTIONS) + '---|---|',
        ]
        rows = [c for c in cells if c.sensor == sensor]
        for estimator, setting in dict.fromkeys((c.estimator, c.setting) for c in rows):
            group = {c.motion: c for c in rows if (c.estimator, c.setting) == (estimator, setting)}
            cols = []
            for motion in estimation.MOTIONS:
                runs = group[motion].runs
                peak = float(np.mean([r['peak_window_rms_mm_s'] for r in runs]))
                cols.append(f'{fmt([r["rmse_mm_s"] for r in runs])} ({peak:.0f})')
            constant = group['constant'].runs
            settled = [r['settling_s'] for r in constant if math.isfinite(r['settling_s'])]
            settling = f'{len(settled)}/{len(constant)}' + (
                f', {np.mean(settled):.2f} s' if settled else ''
            )
            rejected = np.mean([r['rejected'] for c in group.values() for r in c.runs])
            knob = group['constant'].knob
            lines.append(
                f'| {estimator} | {setting} | {knob:.3g} | '
                + ' | '.join(cols)
                + f' | {settling} | {rejected:.1f} |'
            )
        lines.append('')
    lines += [
        'Knobs: super-twisting L [m/s^2], Kalman q [m^2/s^3], finite difference cut-off [Hz]. '
        'Tuning scores (mean RMSE relative to the prior, per factor on the prior):',
        '',
    ]
    for name, record in tuning.items():
        scores = ', '.join(f'{f:g}: {v:.2f}' for f, v in record['scores'].items())
        lines.append(
            f'- {name}: prior {record["prior"]:.3g}, tuned {record["tuned"]:.3g} ({scores})'
        )
    lines.append('')
    return lines


def plot_estimators(tuning: dict[str, Any], seconds: float, out: Path) -> list[Path]:
    """The paper's Fig. 10 kind for the 3x extension: each estimator's velocity estimate (tuned
    knob, gate on) against the truth, seed 0, per sensor, on the reversals motion."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from contiro_bringup import estimation

    paths = []
    for sensor in estimation.SENSORS:
        truth, stream = estimation.case('reversals', sensor, 0, seconds)
        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.plot(truth.t_s, 1e3 * truth.v_m_s, 'k', lw=1.5, label='true')
        for name in estimation.ESTIMATORS:
            record = tuning.get(f'{name}/{sensor}')
            if record is None:
                continue
            estimator = estimation.make(name, record['tuned'], stream.told_variance_m2)
            run = estimation.run(estimator, truth, stream)
            true_v = np.interp(run.t_s, truth.t_s, truth.v_m_s)
            ax.plot(run.t_s, 1e3 * (true_v + run.error_m_s), lw=0.8, label=name)
        ax.set_xlabel('time [s]')
        ax.set_ylabel('slider velocity [mm/s]')
        ax.set_title(f'velocity estimates, reversals, {sensor}, seed 0 (tuned knobs)')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
        fig.tight_layout()
        path = out / f'estimators_{sensor}.png'
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths


def report(
    results: list[PipelineResult],
    cells: list[dict[str, Any]],
    args: argparse.Namespace,
    info: dict[str, Any],
    estimator_cells: list[Any] | None = None,
    tuning: dict[str, Any] | None = None,
) -> str:
    tuning = tuning or {}
    lines = [
        '# Tables 1-2 in closed loop, compute time charged',
        '',
        f'Command: `{" ".join(info["command"])}` at {info["git_revision"][:12]}'
        f'{" (uncommitted changes)" if info["git_dirty"] else ""}, {info["started_utc"]}, '
        f'{info["machine"]["cpus"]} CPUs ({info["machine"]["platform"]}).',
        f'Seeds 0-{args.seeds - 1} ({args.seeds}), {args.seconds:g} s per run. Each figure is '
        'the mean over the seeds ± the half-width of its 95 % interval (Student t). A plan takes '
        'effect only after its solve time; an overrun keeps the previous plan '
        '(`contiro_bringup.pipeline`). Charge per iteration (`iterations`): '
        + ', '.join(f'{LABELS[k]} {1e3 * v:g} ms' for k, v in ITERATION_COST_S.items())
        + '.',
        '',
    ]
    if results:
        lines += ['## Tables 1-2: planning pipelines in closed loop', '']
        lines += summary([_row(r) for r in results])
        lines += ['Every figure:', '']
    for physics in args.physics:
        for task in args.tasks:
            for charge in args.charges:
                if results:
                    lines += table(results, physics, task, charge)
    if cells:
        lines += table4(cells)
    if estimator_cells:
        lines += table3x(estimator_cells, tuning, args.estimator_seeds, args.estimator_seconds)
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true', help='2 seeds, 8 s, O path only')
    parser.add_argument('--seeds', type=int, default=None)
    parser.add_argument('--seconds', type=float, default=None, help='sim time per run [s]')
    parser.add_argument('--tasks', default=None, help="comma list of 'o', 'v'")
    parser.add_argument('--physics', default='cc,mujoco', help='comma list of cc, mujoco')
    parser.add_argument('--charges', default='measured,iterations', help='comma list')
    parser.add_argument('--planners', default=','.join(PIPELINES), help='pipelines')
    parser.add_argument(
        '--tables',
        default='2,3x,4',
        help='comma list: 2 (Tables 1-2), 3x (the estimator extension of Table 3), 4',
    )
    parser.add_argument('--estimator-seeds', type=int, default=None, help='3x: seeds')
    parser.add_argument('--estimator-seconds', type=float, default=None, help='3x: run [s]')
    parser.add_argument('--frequencies', default=None, help='Table 4 sine frequencies [Hz]')
    parser.add_argument('--gains', default=None, help='Table 4 observer gains G [1/s]')
    parser.add_argument('--out', type=Path, default=None)
    parser.add_argument(
        '--summarize', type=Path, default=None, help='print the compact tables of a results.json'
    )
    args = parser.parse_args(argv)
    if args.summarize is not None:
        print('\n'.join(summary(json.loads(args.summarize.read_text()))))
        return 0
    args.tables = args.tables.split(',')
    args.frequencies = [
        float(v)
        for v in (args.frequencies or ('0.5,2' if args.quick else '0.2,0.5,1,2,4')).split(',')
    ]
    args.gains = [
        float(v) for v in (args.gains or ('10' if args.quick else '5,10,20,40')).split(',')
    ]
    args.seeds = args.seeds if args.seeds is not None else (2 if args.quick else 10)
    args.seconds = args.seconds if args.seconds is not None else (8.0 if args.quick else 24.0)
    # the estimator extension: its own seed count and run length (cheap: no planner, no plant)
    if args.estimator_seeds is None:
        args.estimator_seeds = 3 if args.quick else 10
    if args.estimator_seconds is None:
        args.estimator_seconds = 4.0 if args.quick else 8.0
    args.tasks = (args.tasks or ('o' if args.quick else 'o,v')).split(',')
    args.physics = args.physics.split(',')
    args.charges = args.charges.split(',')
    args.planners = args.planners.split(',')
    for name, values, allowed in (
        ('--tasks', args.tasks, ('o', 'v')),
        ('--physics', args.physics, PHYSICS),
        ('--charges', args.charges, CHARGES),
        ('--planners', args.planners, tuple(PIPELINES)),
        ('--tables', args.tables, ('2', '3x', '4')),
    ):
        bad = [v for v in values if v not in allowed]
        if bad:
            parser.error(f'{name}: {bad} not in {allowed}')
    if args.seeds < 1 or not args.seconds > 0.0:
        parser.error('--seeds must be >= 1 and --seconds > 0')
    if args.estimator_seeds < 2 or not args.estimator_seconds >= 2.0:
        parser.error('--estimator-seeds must be >= 2 and --estimator-seconds >= 2')
    stamp = datetime.datetime.now(datetime.UTC).strftime('%Y%m%dT%H%M%SZ')
    out = args.out or REPO / 'runs' / f'reproduce-{stamp}'
    out.mkdir(parents=True, exist_ok=True)
    info = manifest(args)
    info['arguments']['out'] = str(out)

    configs = [
        PipelineConfig(
            planner=planner,
            physics=physics,
            task=task,
            charge=charge,
            seed=seed,
            duration_s=args.seconds,
        )
        for physics in args.physics
        for task in args.tasks
        for charge in args.charges
        for planner in args.planners
        for seed in range(args.seeds)
        if '2' in args.tables
    ]
    rig = load_rig()
    results: list[PipelineResult] = []
    began = time.monotonic()
    failures: list[str] = []
    for index, config in enumerate(configs, 1):
        try:
            result = run_pipeline(config, rig)
        except (ValueError, RuntimeError) as error:  # a run that fails is reported, not fatal
            failures.append(
                f'{config.planner} {config.physics} {config.task} {config.charge} seed '
                f'{config.seed}: {type(error).__name__}: {error}'
            )
            print(f'[{index}/{len(configs)}] FAILED {failures[-1]}', file=sys.stderr, flush=True)
            continue
        results.append(result)
        elapsed = time.monotonic() - began
        remaining = elapsed / index * (len(configs) - index)
        figures = result.figures()
        print(
            f'[{index}/{len(configs)}] {config.planner} {config.physics} {config.task} '
            f'{config.charge} seed {config.seed}: plan RMSE {figures["plan_rmse_mm"]:.2f} mm, '
            f'solve p99 {figures["solve_p99_ms"]:.1f} ms ({elapsed:.0f} s, ~{remaining:.0f} s '
            'left)',
            file=sys.stderr,
            flush=True,
        )
    cells = ado_grid(args.physics, args.frequencies, args.gains) if '4' in args.tables else []
    estimator_cells: list[Any] = []
    tuning: dict[str, Any] = {}
    if '3x' in args.tables:
        from contiro_bringup import estimation

        estimator_cells, tuning = estimation.study(
            seeds=args.estimator_seeds,
            duration_s=args.estimator_seconds,
            tuning_seeds=2 if args.quick else 5,
            factors=(0.25, 1.0, 4.0) if args.quick else estimation.TUNING_FACTORS,
            progress=lambda c: print(
                f'[3x] {c.sensor} {c.estimator} {c.setting} {c.motion}: RMSE '
                f'{np.mean([r["rmse_mm_s"] for r in c.runs]):.1f} mm/s',
                file=sys.stderr,
                flush=True,
            ),
        )
    text = report(results, cells, args, info, estimator_cells, tuning)
    figures_paths = [
        plot_paths([r for r in results if r.config.charge == charge], physics, task, out)
        for physics in args.physics
        for task in args.tasks
        for charge in args.charges[:1]
    ]
    text += '\n' + '\n'.join(
        f'![tip paths]({p.name})\n![errors]({p.name.replace("tip_paths", "errors")})'
        for p in figures_paths
        if p
    )
    if estimator_cells:
        text += '\n' + '\n'.join(
            f'![velocity estimates]({p.name})'
            for p in plot_estimators(tuning, args.estimator_seconds, out)
        )
    text += '\n'
    if failures:
        text += '\n## Runs that failed (left out of the tables)\n\n' + ''.join(
            f'- {f}\n' for f in failures
        )
    (out / 'reproduction.md').write_text(text, encoding='utf-8')
    (out / 'manifest.json').write_text(json.dumps(info, indent=2), encoding='utf-8')
    (out / 'table4.json').write_text(json.dumps(cells, indent=2), encoding='utf-8')
    if estimator_cells:
        from contiro_bringup.estimation import cell_means

        (out / 'table3x.json').write_text(
            json.dumps({'cells': cell_means(estimator_cells), 'tuning': tuning}, indent=2),
            encoding='utf-8',
        )
    (out / 'results.json').write_text(json.dumps([_row(r) for r in results], indent=2), 'utf-8')
    print(text)
    print(f'written: {out}', file=sys.stderr)
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
