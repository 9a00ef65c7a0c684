"""The run report: tracking table and plots, computed from a bag of a graph run.

Everything is measured from the recorded topics (nothing is taken from parameters except the
task path the tip was asked to follow):
- tip tracking of the plan: /mock/tip_pose (ground truth) against the tip of each
  /planner/reference one knot ahead (the state the controller is asked to reach next; the
  first knot is the measured state itself), through the CC kinematics; RMSE / MAE / MaxAE;
- tip tracking of the task: the true tip against /planner/task_tip (the O or V trajectory at
  that time; includes the planned detours around obstacles, as the paper's Table 2 does);
- deviation from the task path: distance of the true tip to the O or V path (time-free);
- clearance: /mock/min_clearance (backbone tube to the nearest obstacle), contacts;
- planner solve times: /planner/stats data[0];
- obstacle velocity estimate: /obstacles/odom against /mock/obstacles for each dynamic obstacle;
- vibration: lateral specific force at the tip, /mock/tip_specific_force (x, y in the tip frame).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from contiro_bringup.bag import read_messages
from contiro_model import kinematics, metrics
from contiro_model.references import Reference
from contiro_model.rig import RigParameters
from contiro_ros_common.conversions import stamp_to_s

G0 = 9.80665


@dataclass
class RunSeries:
    """Time series pulled out of a bag (times in s of the recording clock)."""

    tip_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tip_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ref_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ref_u: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    truth_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    truth_u: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    task_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    task_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    clearance_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    clearance_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_samples: int = 0
    solve_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    solve_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    accel_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    accel_lateral: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    obstacle_truth: dict[str, list[tuple[float, np.ndarray, np.ndarray]]] = field(
        default_factory=dict
    )
    obstacle_estimate: dict[str, list[tuple[float, np.ndarray, np.ndarray]]] = field(
        default_factory=dict
    )
    topic_counts: dict[str, int] = field(default_factory=dict)


def load_series(bag: str | Path) -> RunSeries:
    """Pull the report's time series out of a bag (header stamps; node clock)."""
    series = RunSeries()
    tips: list[tuple[float, list[float]]] = []
    refs: list[tuple[float, list[float]]] = []
    tasks: list[tuple[float, list[float]]] = []
    clear: list[tuple[float, float]] = []
    solves: list[tuple[float, float]] = []
    accels: list[tuple[float, list[float]]] = []
    bending: list[tuple[float, list[float]]] = []
    truth: dict[str, list[tuple[float, np.ndarray, np.ndarray]]] = defaultdict(list)
    estimate: dict[str, list[tuple[float, np.ndarray, np.ndarray]]] = defaultdict(list)
    counts: dict[str, int] = defaultdict(int)
    for topic, stamp_ns, message in read_messages(bag):
        counts[topic] += 1
        receive_s = stamp_ns * 1e-9
        if topic == '/mock/tip_pose':
            p = message.pose.position
            tips.append((stamp_to_s(message.header.stamp), [p.x, p.y, p.z]))
        elif topic == '/planner/reference' and len(message.points) >= 2:
            ahead = message.points[1]
            offset = ahead.time_from_start.sec + 1e-9 * ahead.time_from_start.nanosec
            refs.append((stamp_to_s(message.header.stamp) + offset, list(ahead.positions)[:2]))
        elif topic == '/mock/arm_state':
            bending.append((stamp_to_s(message.header.stamp), list(message.position)[:2]))
        elif topic == '/planner/task_tip':
            q = message.point
            tasks.append((stamp_to_s(message.header.stamp), [q.x, q.y, q.z]))
        elif topic == '/mock/min_clearance':
            clear.append((receive_s, float(message.data)))
        elif topic == '/mock/contact' and message.data:
            series.contact_samples += 1
        elif topic == '/planner/stats' and len(message.data) > 0:
            solves.append((receive_s, float(message.data[0])))
        elif topic == '/mock/tip_specific_force':
            v = message.vector
            accels.append((stamp_to_s(message.header.stamp), [v.x, v.y]))
        elif topic in ('/mock/obstacles', '/obstacles/odom'):
            target = truth if topic == '/mock/obstacles' else estimate
            p, v = message.pose.pose.position, message.twist.twist.linear
            target[message.child_frame_id].append(
                (
                    stamp_to_s(message.header.stamp),
                    np.array([p.x, p.y, p.z]),
                    np.array([v.x, v.y, v.z]),
                )
            )
    for samples, times_field, values_field in (
        (tips, 'tip_t', 'tip_xyz'),
        (refs, 'ref_t', 'ref_u'),
        (tasks, 'task_t', 'task_xyz'),
        (clear, 'clearance_t', 'clearance_m'),
        (solves, 'solve_t', 'solve_s'),
        (accels, 'accel_t', 'accel_lateral'),
        (bending, 'truth_t', 'truth_u'),
    ):
        if samples:  # otherwise the empty defaults stay
            setattr(series, times_field, np.array([s[0] for s in samples]))
            setattr(series, values_field, np.array([s[1] for s in samples]))
    series.obstacle_truth = dict(truth)
    series.obstacle_estimate = dict(estimate)
    series.topic_counts = dict(counts)
    return series


def _interpolate_tip(times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(at, times, values[:, k]) for k in range(3)], axis=1)


def plan_tracking_error(series: RunSeries, rig: RigParameters) -> tuple[np.ndarray, np.ndarray]:
    """Times and error vectors (T, 3) of the true tip against each plan's next knot [m]."""
    if series.ref_t.size == 0 or series.tip_t.size < 2:
        return np.zeros(0), np.zeros((0, 3))
    inside = (series.ref_t >= series.tip_t[0]) & (series.ref_t <= series.tip_t[-1])
    times = series.ref_t[inside]
    desired = kinematics.tip_position(series.ref_u[inside], rig.arm_length_m)
    return times, _interpolate_tip(series.tip_t, series.tip_xyz, times) - desired


def bending_tracking_error(series: RunSeries, rig: RigParameters) -> tuple[np.ndarray, np.ndarray]:
    """Times and error vectors (T, 3) [m] of the constant-curvature tip of the true bending
    (/mock/arm_state through paper eq. (1)) against each plan's next knot: the part of
    :func:`plan_tracking_error` the bending control makes. The rest, the true tip's offset from
    that arc, is the arm's flexible deflection (gravity sag and vibration of a multibody arm),
    which a controller that closes its loop on the bending cannot see."""
    if series.ref_t.size == 0 or series.truth_t.size < 2:
        return np.zeros(0), np.zeros((0, 3))
    inside = (series.ref_t >= series.truth_t[0]) & (series.ref_t <= series.truth_t[-1])
    times = series.ref_t[inside]
    bending = np.stack(
        [np.interp(times, series.truth_t, series.truth_u[:, k]) for k in range(2)], axis=1
    )
    length = rig.arm_length_m
    error = kinematics.tip_position(bending, length) - kinematics.tip_position(
        series.ref_u[inside], length
    )
    return times, error


def task_tracking_error(series: RunSeries) -> tuple[np.ndarray, np.ndarray]:
    """Times and error vectors (T, 3) of the true tip against the task trajectory [m]."""
    if series.task_t.size == 0 or series.tip_t.size < 2:
        return np.zeros(0), np.zeros((0, 3))
    inside = (series.task_t >= series.tip_t[0]) & (series.task_t <= series.tip_t[-1])
    times = series.task_t[inside]
    actual = _interpolate_tip(series.tip_t, series.tip_xyz, times)
    return times, actual - series.task_xyz[inside]


def path_deviation_m(tip_xyz: np.ndarray, task: Reference, samples: int = 4000) -> np.ndarray:
    """Distance of each tip sample to the task path, sampled densely over its duration [m]."""
    curve = task.tip(np.linspace(0.0, task.duration_s, samples))
    distances = np.empty(len(tip_xyz))
    for start in range(0, len(tip_xyz), 256):
        block = tip_xyz[start : start + 256]
        d = np.linalg.norm(block[:, None, :] - curve[None, :, :], axis=-1)
        distances[start : start + 256] = d.min(axis=1)
    return distances


def obstacle_velocity_errors(series: RunSeries) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per obstacle: estimate times and |v_est - v_true| (truth interpolated) [m/s]."""
    out = {}
    for obstacle_id, estimates in series.obstacle_estimate.items():
        truth = series.obstacle_truth.get(obstacle_id)
        if not truth or not estimates:
            continue
        t_true = np.array([t for t, _, _ in truth])
        v_true = np.array([v for _, _, v in truth])
        t_est = np.array([t for t, _, _ in estimates])
        v_est = np.array([v for _, _, v in estimates])
        inside = (t_est >= t_true[0]) & (t_est <= t_true[-1])
        if not inside.any():
            continue
        t_est, v_est = t_est[inside], v_est[inside]
        v_interp = np.stack([np.interp(t_est, t_true, v_true[:, k]) for k in range(3)], axis=1)
        out[obstacle_id] = (t_est, np.linalg.norm(v_est - v_interp, axis=1))
    return out


def summarize(series: RunSeries, rig: RigParameters, task: Reference | None) -> dict[str, Any]:
    """The numbers of the report's table (SI units; NaN where a series is missing)."""
    nan = float('nan')
    summary: dict[str, Any] = {'topic_counts': series.topic_counts}
    for prefix, (_, error) in (
        ('tracking', plan_tracking_error(series, rig)),
        ('bending', bending_tracking_error(series, rig)),
        ('task', task_tracking_error(series)),
    ):
        if len(error):
            summary[f'{prefix}_rmse_m'] = metrics.rmse(error)
            summary[f'{prefix}_mae_m'] = metrics.mae(error)
            summary[f'{prefix}_max_ae_m'] = metrics.max_ae(error)
            summary[f'{prefix}_samples'] = len(error)
        else:
            for key in ('rmse_m', 'mae_m', 'max_ae_m'):
                summary[f'{prefix}_{key}'] = nan
            summary[f'{prefix}_samples'] = 0
    if task is not None and series.tip_xyz.size:
        deviation = path_deviation_m(series.tip_xyz, task)
        summary.update(path_rmse_m=metrics.rmse(deviation), path_max_m=float(deviation.max()))
    summary['min_clearance_m'] = float(series.clearance_m.min()) if series.clearance_m.size else nan
    summary['contact_samples'] = series.contact_samples
    if series.solve_s.size:
        summary.update(
            solve_p50_s=float(np.percentile(series.solve_s, 50)),
            solve_p99_s=float(np.percentile(series.solve_s, 99)),
            solve_max_s=float(series.solve_s.max()),
            solve_count=int(series.solve_s.size),
        )
    if series.accel_lateral.size:
        summary['peak_vibration_g'] = metrics.peak_vibration_g(series.accel_lateral)
    velocity = obstacle_velocity_errors(series)
    summary['obstacle_velocity_rmse_m_s'] = {k: metrics.rmse(e) for k, (_, e) in velocity.items()}
    return summary


def _fmt(value: float, scale: float = 1.0, digits: int = 2) -> str:
    return 'n/a' if value is None or not math.isfinite(value) else f'{value * scale:.{digits}f}'


def write_report(
    run_dir: Path,
    bag: Path,
    rig: RigParameters,
    task: Reference | None,
    title: str,
    notes: list[str] | None = None,
) -> Path:
    """Write run_dir/report.md and its PNG plots; returns the report path."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    series = load_series(bag)
    summary = summarize(series, rig, task)
    t0 = series.tip_t[0] if series.tip_t.size else 0.0
    plots: list[tuple[str, str]] = []

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection='3d')
    if task is not None:
        curve = task.tip(np.linspace(0.0, task.duration_s, 600))
        ax.plot(*curve.T, 'k--', lw=1, label='task path')
    if series.tip_xyz.size:
        ax.plot(*series.tip_xyz.T, 'b', lw=1.2, label='tip (truth)')
    for obstacle_id, truth in series.obstacle_truth.items():
        p = np.array([x for _, x, _ in truth])
        ax.plot(*p.T, 'r.', ms=2, label=f'{obstacle_id}')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_zlabel('z [m]')
    ax.legend(fontsize=7)
    plots.append(('tip_path.png', '3-D tip path with obstacles'))
    fig.savefig(run_dir / plots[-1][0], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3))
    for label, (times, error) in (
        ('vs plan (next knot)', plan_tracking_error(series, rig)),
        ('vs task trajectory', task_tracking_error(series)),
    ):
        if len(error):
            ax.plot(times - t0, 1e3 * np.linalg.norm(error, axis=1), lw=0.8, label=label)
    if task is not None and series.tip_xyz.size:
        ax.plot(
            series.tip_t - t0,
            1e3 * path_deviation_m(series.tip_xyz, task),
            lw=0.8,
            label='vs task path',
        )
    ax.set_xlabel('t [s]')
    ax.set_ylabel('tip error [mm]')
    ax.legend(fontsize=7)
    plots.append(('tracking_error.png', 'tip tracking error'))
    fig.tight_layout()
    fig.savefig(run_dir / plots[-1][0], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3))
    for obstacle_id, (t_est, err) in obstacle_velocity_errors(series).items():
        ax.plot(t_est - t0, err, lw=0.8, label=f'{obstacle_id} |v_est - v_true|')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('velocity error [m/s]')
    ax.legend(fontsize=7)
    plots.append(('obstacle_velocity.png', 'obstacle velocity estimate error'))
    fig.tight_layout()
    fig.savefig(run_dir / plots[-1][0], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3))
    if series.solve_s.size:
        ax.plot(series.solve_t - t0, 1e3 * series.solve_s, '.', ms=2)
    ax.set_xlabel('t [s]')
    ax.set_ylabel('planner solve time [ms]')
    plots.append(('solve_time.png', 'planner computation time per cycle'))
    fig.tight_layout()
    fig.savefig(run_dir / plots[-1][0], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3))
    if series.accel_lateral.size:
        ax.plot(series.accel_t - t0, series.accel_lateral / G0, lw=0.6)
        ax.legend(['tip x', 'tip y'], fontsize=7)
    ax.set_xlabel('t [s]')
    ax.set_ylabel('lateral acceleration [g]')
    plots.append(('vibration.png', 'tip vibration acceleration (lateral, tip frame)'))
    fig.tight_layout()
    fig.savefig(run_dir / plots[-1][0], dpi=110)
    plt.close(fig)

    velocity = summary['obstacle_velocity_rmse_m_s']
    lines = [
        f'# {title}',
        '',
        f'Bag: `{bag.name}` (rosbag2, MCAP). All figures below are computed from it by '
        '`contiro_bringup.report`.',
        '',
        '| quantity | value |',
        '|---|---|',
        f'| tip vs task trajectory: RMSE / MAE / MaxAE | {_fmt(summary["task_rmse_m"], 1e3)} / '
        f'{_fmt(summary["task_mae_m"], 1e3)} / {_fmt(summary["task_max_ae_m"], 1e3)} mm |',
        f'| tip vs plan (next knot): RMSE / MAE / MaxAE | {_fmt(summary["tracking_rmse_m"], 1e3)}'
        f' / {_fmt(summary["tracking_mae_m"], 1e3)} / {_fmt(summary["tracking_max_ae_m"], 1e3)}'
        ' mm |',
        f"| CC tip of the true bending vs plan (the bending control's part): RMSE / MaxAE | "
        f'{_fmt(summary["bending_rmse_m"], 1e3)} / {_fmt(summary["bending_max_ae_m"], 1e3)} mm |',
        f'| deviation from task path, RMS / max | {_fmt(summary.get("path_rmse_m", math.nan), 1e3)}'
        f' / {_fmt(summary.get("path_max_m", math.nan), 1e3)} mm |',
        f'| minimum clearance (backbone to obstacles) | '
        f'{_fmt(summary["min_clearance_m"], 1e3)} mm |',
        f'| samples in contact | {summary["contact_samples"]} |',
        f'| planner solve time p50 / p99 / max | {_fmt(summary.get("solve_p50_s", math.nan), 1e3)}'
        f' / {_fmt(summary.get("solve_p99_s", math.nan), 1e3)} / '
        f'{_fmt(summary.get("solve_max_s", math.nan), 1e3)} ms |',
        f'| peak lateral vibration acceleration | '
        f'{_fmt(summary.get("peak_vibration_g", math.nan), 1.0, 3)} g |',
    ]
    for obstacle_id, value in velocity.items():
        lines.append(f'| {obstacle_id} velocity estimate RMSE | {_fmt(value, 1.0, 4)} m/s |')
    lines += [
        '',
        'Paper, for reference (Table 2, STO-MPC on the rig): RMSE 2.35 mm, MAE 1.87 mm, '
        'MaxAE 5.62 mm; Table 1 peak computation time 0.13 s.',
        '',
    ]
    for name, caption in plots:
        lines += [f'![{caption}]({name})', '']
    lines += ['## Messages recorded', '', '| topic | messages |', '|---|---|']
    lines += [f'| {t} | {n} |' for t, n in sorted(series.topic_counts.items())]
    if notes:
        lines += ['', '## Notes', ''] + [f'- {n}' for n in notes]
    path = run_dir / 'report.md'
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path
