"""Obstacle-velocity estimation benchmark in simulation: the shape of paper Table 3.

Scenario (paper Sec. 3.2, Fig. 10): the dynamic obstacle rides the linear slider at a constant
0.3 m/s; the tip sonar delivers its centre at ~16 Hz (period 62.5 ms +- 5 ms jitter) with
HC-SR04-like noise (uniform +-3 mm per axis, paper Sec. 3.1), 5 % isolated dropouts and one
0.4 s blackout per run. Every estimator starts from the first measurement with a velocity
error of -0.02 m/s along the rail (as in Fig. 10) and sees the SAME recorded measurement
streams (one per seed). The estimate is queried at the 100 Hz control rate (``predict``).

Metrics (contiro_model.metrics) on the along-rail velocity error ``e(t) = v_hat . d - 0.3``:

* RMSE over the whole run,
* convergence time: first time after which ``|e|`` stays inside ``--band`` (default 5 mm/s, a
  quarter of the initial error) for the rest of the run,
* steady-state error: mean ``|e|`` over the last ``--window`` seconds (default 1 s).

The 3-D velocity-error RMSE (Euclidean norm, including the off-rail axes) is printed as well.
Paper column: Table 3 (STO-MPC, GO-MPC, APF-MPC). The paper's APF-MPC estimator is not
specified; the filtered finite difference stands in for it.

    .venv/bin/python bench/bench_observers.py            # 10 seeds, 6 s runs
    .venv/bin/python bench/bench_observers.py --quick    # 3 seeds, 4 s runs
    .venv/bin/python bench/bench_observers.py --step-only --json out.json

Step timing (issue 12): one observer step is what observer_node does per
/encoders/joint_states sample (arm state: encoder angles -> bending vector by the cable map, one
super-twisting step, the state at the sample time) plus one obstacle-estimator update per range
sample. It is timed with ``time.perf_counter`` around each step, numpy oracle
(``compiled=False``) and numba kernels in the same run, ``--steps`` steps after 500 of warm-up;
target p99 <= 100 us. The first-call compile time (empty numba cache) and the start with a
warm cache are measured in fresh subprocesses. ``--node`` also times observer_node's callbacks
in this process (the node built from config/rig.yaml + config/observer.yaml, its callbacks
called directly with prepared messages: encoders 100 Hz, camera for both obstacles, the odom
timer, a sonar reading every third cycle; publishing to no subscriber). ``--json PATH``
writes every figure as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from contiro_model import cables, metrics
from contiro_model.rig import load_rig
from contiro_perception.arm_state import ArmStateEstimator
from contiro_perception.obstacle_estimator import EstimatorKind, make_estimator, velocities_at

FloatArray = NDArray[np.float64]

SPEED_M_S = 0.3
RAIL_DIR = np.array([1.0, 0.0, 0.0])
START_M = np.array([-0.15, 0.25, 0.3])
NOISE_HALF_WIDTH_M = 0.003
PERIOD_S = 1.0 / 16.0
JITTER_S = 0.005
DROPOUT_P = 0.05
BLACKOUT_S = 0.4
INITIAL_VELOCITY_ERROR_M_S = -0.02
QUERY_RATE_HZ = 100.0

PAPER = {
    'super_twisting': ('STO-MPC', 0.0032, 0.48, 0.0015),
    'kalman': ('GO-MPC', 0.0045, 0.62, 0.0021),
    'finite_difference': ('APF-MPC', 0.0068, 0.95, 0.0034),
}
KINDS: tuple[EstimatorKind, ...] = ('super_twisting', 'kalman', 'finite_difference')


@dataclass(frozen=True)
class Stream:
    t_s: FloatArray
    z_m: FloatArray  # (N, 3)


REVERSAL_T_S = 3.0
REVERSAL_ACCEL_M_S2 = 1.5


def rail_motion(t_s: FloatArray, scenario: str) -> tuple[FloatArray, FloatArray]:
    """Along-rail position [m] and velocity [m/s] of the slider.

    ``'constant'``: 0.3 m/s throughout. ``'reversal'``: 0.3 m/s, then from ``REVERSAL_T_S`` a
    constant deceleration of 1.5 m/s^2 to -0.3 m/s (0.4 s), then -0.3 m/s.
    """
    if scenario == 'constant':
        return SPEED_M_S * t_s, np.full_like(t_s, SPEED_M_S)
    t1 = REVERSAL_T_S
    t2 = t1 + 2.0 * SPEED_M_S / REVERSAL_ACCEL_M_S2
    tau = np.clip(t_s - t1, 0.0, t2 - t1)
    v = np.where(t_s < t1, SPEED_M_S, SPEED_M_S - REVERSAL_ACCEL_M_S2 * tau)
    s_pos = (
        SPEED_M_S * np.minimum(t_s, t1)
        + SPEED_M_S * tau
        - 0.5 * REVERSAL_ACCEL_M_S2 * tau**2
        - SPEED_M_S * np.maximum(t_s - t2, 0.0)
    )
    return s_pos, v


def true_position(t_s: FloatArray, scenario: str = 'constant') -> FloatArray:
    s_pos, _ = rail_motion(t_s, scenario)
    out: FloatArray = START_M[None, :] + s_pos[:, None] * RAIL_DIR[None, :]
    return out


def make_stream(seed: int, duration_s: float, scenario: str = 'constant') -> Stream:
    """Irregular ~16 Hz sonar stream with uniform +-3 mm noise, dropouts and one blackout."""
    rng = np.random.default_rng(seed)
    n = int(duration_s / PERIOD_S) + 2
    t = np.arange(n) * PERIOD_S + rng.uniform(-JITTER_S, JITTER_S, n)
    t[0] = 0.0
    keep = rng.uniform(size=n) > DROPOUT_P
    keep[0] = True
    b0 = rng.uniform(1.0, duration_s - 1.5)
    keep &= ~((t > b0) & (t < b0 + BLACKOUT_S))
    keep &= t <= duration_s
    t = t[keep]
    z = true_position(t, scenario) + rng.uniform(
        -NOISE_HALF_WIDTH_M, NOISE_HALF_WIDTH_M, (t.size, 3)
    )
    return Stream(t_s=t, z_m=z)


def run(
    kind: EstimatorKind, stream: Stream, duration_s: float, params: dict[str, float] | None = None
) -> tuple[FloatArray, FloatArray, int]:
    """Velocity estimates (Q, 3) at the 100 Hz query grid (Q,) and the gate-rejection count."""
    v0 = SPEED_M_S * RAIL_DIR + INITIAL_VELOCITY_ERROR_M_S * RAIL_DIR
    est = make_estimator(kind, initial_velocity_m_s=v0, **(params or {}))
    tq = np.arange(0.0, duration_s + 1e-9, 1.0 / QUERY_RATE_HZ)
    out = velocities_at(est, stream.t_s, stream.z_m, tq)
    return tq, out, est.stats.rejected_gate


def evaluate(
    kind: EstimatorKind,
    seeds: list[int],
    duration_s: float,
    band: float,
    window: float,
    scenario: str = 'constant',
    params: dict[str, float] | None = None,
) -> dict[str, float]:
    """Mean metrics over the seeds (each seed = one recorded stream shared by all estimators)."""
    rm, ct, ct2, ss, rm3, pk, gated = [], [], [], [], [], [], []
    for seed in seeds:
        stream = make_stream(seed, duration_s, scenario)
        tq, v, n_gate = run(kind, stream, duration_s, params)
        _, v_true = rail_motion(tq, scenario)
        e = v @ RAIL_DIR - v_true
        e3 = v - v_true[:, None] * RAIL_DIR[None, :]
        rm.append(metrics.rmse(e))
        ct.append(metrics.convergence_time(tq, e, band))
        ct2.append(metrics.convergence_time(tq, e, 2.0 * band))
        ss.append(metrics.steady_state_error(tq, e, window))
        rm3.append(metrics.rmse(e3))
        pk.append(metrics.max_ae(e[tq >= REVERSAL_T_S]) if scenario == 'reversal' else 0.0)
        gated.append(n_gate)
    ct_arr = np.array(ct)
    finite = ct_arr[np.isfinite(ct_arr)]
    return {
        'rmse': float(np.mean(rm)),
        'rmse_sd': float(np.std(rm)),
        'conv': float(np.median(ct_arr)),
        'conv_max': float(np.max(ct_arr)),
        'conv2': float(np.median(ct2)),
        'n_conv': float(finite.size),
        'ss': float(np.mean(ss)),
        'rmse3': float(np.mean(rm3)),
        'peak': float(np.mean(pk)),
        'gated': float(np.mean(gated)),
    }


KNOBS: dict[EstimatorKind, tuple[str, tuple[float, ...]]] = {
    'super_twisting': ('lipschitz_bound_m_s2', (0.005, 0.01, 0.02, 0.05, 0.2, 1.0, 5.0)),
    'kalman': ('accel_psd_m2_s3', (3e-6, 1e-5, 3e-5, 1e-4, 1e-3, 1e-2, 1e-1)),
    'finite_difference': ('cutoff_hz', (0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 4.0)),
}


def _fmt_conv(r: dict[str, float], n: int) -> str:
    med = 'inf' if math.isinf(r['conv']) else f'{r["conv"]:.2f}'
    mx = 'inf' if math.isinf(r['conv_max']) else f'{r["conv_max"]:.2f}'
    return f'{med}/{mx} ({int(r["n_conv"])}/{n})'


STEP_TARGET_P99_US = 100.0
ARM_PERIOD_S = 0.01  # /encoders/joint_states at 100 Hz
RANGE_EVERY = 6  # a range sample every 6th arm sample (~16 Hz)


def _percentiles_us(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e6
    return {
        'p50_us': float(np.percentile(a, 50)),
        'p99_us': float(np.percentile(a, 99)),
        'max_us': float(np.max(a)),
    }


def time_steps(
    kind: EstimatorKind, compiled: bool, steps: int, warmup: int = 500
) -> dict[str, Any]:
    """p50/p99 [us] of the arm step alone, the obstacle update alone and the observer step."""
    rig = load_rig()
    arm = ArmStateEstimator(rig, encoder_weight=1.0, compiled=compiled)
    est = make_estimator(kind, compiled=compiled, initial_velocity_m_s=SPEED_M_S * RAIL_DIR)
    rng = np.random.default_rng(3)
    u_out, du_out = np.zeros(2), np.zeros(2)
    arm_s: list[float] = []
    obs_s: list[float] = []
    both_s: list[float] = []
    clock = time.perf_counter
    j = 0
    for k in range(warmup + steps * RANGE_EVERY):
        t = k * ARM_PERIOD_S
        u = np.array([0.3 * math.sin(0.5 * t), 0.2 * math.cos(0.4 * t)])
        angles = cables.servo_angles_from_bending_vector(u, rig) + rng.normal(0.0, 1e-3, 4)
        range_sample = k % RANGE_EVERY == 0
        if range_sample:
            z = START_M + SPEED_M_S * t * RAIL_DIR + rng.uniform(-0.003, 0.003, 3)
        t0 = clock()
        arm.update_encoder_angles(t, angles)
        arm.predict(t)
        arm.state_into(u_out, du_out)
        t1 = clock()
        if range_sample:
            est.update(t, z)
            t2 = clock()
        if k < warmup:
            continue
        arm_s.append(t1 - t0)
        if range_sample and j < steps:
            obs_s.append(t2 - t1)
            both_s.append(t2 - t0)
            j += 1
    assert arm.rejected == 0 and est.stats.rejected == 0, 'the timed steps must all be accepted'
    return {
        'arm': _percentiles_us(arm_s),
        'obstacle_update': _percentiles_us(obs_s),
        'observer_step': _percentiles_us(both_s),
        'steps': len(both_s),
    }


_START_PROBE = """
import time
t0 = time.perf_counter()
import numpy as np
from contiro_model.rig import load_rig
from contiro_perception.arm_state import ArmStateEstimator
from contiro_perception.obstacle_estimator import make_estimator
t1 = time.perf_counter()
arm = ArmStateEstimator(load_rig())
arm.update_encoder_angles(0.0, np.zeros(4))
arm.update_encoder_angles(0.01, np.full(4, 1e-3))
arm.state_into(np.zeros(2), np.zeros(2))
for kind in ('super_twisting', 'kalman', 'finite_difference'):
    est = make_estimator(kind)
    est.update(0.0, [0.1, 0.2, 0.3])
    est.update(0.1, [0.1, 0.2, 0.3])
    est.state_into(np.zeros(6), np.zeros((6, 6)))
    est.predict(0.2)
    est.state
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def start_times() -> dict[str, float]:
    """Import and first-use times [s] in fresh interpreters: empty numba cache, then warm."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, 'NUMBA_CACHE_DIR': cache}
        for label in ('compile', 'cached'):
            res = subprocess.run(
                [sys.executable, '-c', _START_PROBE],
                env=env,
                check=True,
                capture_output=True,
                text=True,
            )
            t_import, t_first = (float(v) for v in res.stdout.split())
            out[f'{label}_import_s'] = t_import
            out[f'{label}_first_steps_s'] = t_first
    return out


def step_section(steps: int, with_start: bool) -> dict[str, Any]:
    """Print and return the step timing (numpy vs compiled) and the start-up times."""
    print(
        f'# Observer step timing: arm state update per /encoders sample + one obstacle update '
        f'per range sample; {steps} steps after 500 warm-up; target p99 <= '
        f'{STEP_TARGET_P99_US:.0f} us'
    )
    hdr = (
        f'{"estimator":<18} {"path":<9} {"arm p50/p99 us":>15} {"obstacle p50/p99":>17} '
        f'{"step p50/p99 us":>16} {"target":>7} {"met":>4}'
    )
    print(hdr)
    print('-' * len(hdr))
    result: dict[str, Any] = {'target_p99_us': STEP_TARGET_P99_US, 'steps': steps, 'kinds': {}}
    for kind in KINDS:
        per: dict[str, Any] = {}
        for label, compiled in (('numpy', False), ('compiled', True)):
            r = time_steps(kind, compiled, steps)
            per[label] = r
            a, o, s = r['arm'], r['obstacle_update'], r['observer_step']
            met = 'yes' if s['p99_us'] <= STEP_TARGET_P99_US else 'no'
            print(
                f'{kind:<18} {label:<9} {a["p50_us"]:>7.1f}/{a["p99_us"]:<7.1f} '
                f'{o["p50_us"]:>8.1f}/{o["p99_us"]:<8.1f} {s["p50_us"]:>7.1f}/{s["p99_us"]:<8.1f} '
                f'{STEP_TARGET_P99_US:>7.0f} {met:>4}'
            )
        per['speedup_p50'] = (
            per['numpy']['observer_step']['p50_us'] / per['compiled']['observer_step']['p50_us']
        )
        result['kinds'][kind] = per
    if with_start:
        st = start_times()
        result['start'] = st
        print(
            f'# start-up in a fresh interpreter: import {st["compile_import_s"]:.2f} s, first '
            f'steps of every kernel with an empty numba cache {st["compile_first_steps_s"]:.2f} s '
            f'(compilation); with the cache: import {st["cached_import_s"]:.2f} s, first steps '
            f'{st["cached_first_steps_s"]:.3f} s'
        )
    print()
    return result


def node_section(steps: int) -> dict[str, Any]:
    """p50/p99 [us] of observer_node's callbacks, called in-process (module docstring)."""
    from contiro_ros_common.process import reserve_domain_id

    reservation = reserve_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(reservation.domain_id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from sensor_msgs.msg import JointState, Range

    from contiro_perception.observer_node import ObserverNode
    from contiro_ros_common.conversions import obstacle_detection, s_to_stamp

    config = Path(__file__).resolve().parents[1] / 'config'
    rclpy.init(
        args=[
            '--ros-args',
            '--params-file',
            str(config / 'rig.yaml'),
            '--params-file',
            str(config / 'observer.yaml'),
            # the slider's rail above the straight arm, so that the sonar sees it
            '-p',
            'obstacles.rail_values:=[0.0, 0.0, 0.9, 0.0, 1.0, 0.0]',
        ]
    )
    node = ObserverNode()
    try:
        enc = JointState(name=['enc_0', 'enc_1', 'enc_2', 'enc_3'], position=[0.0] * 4)
        cams = [
            obstacle_detection(s_to_stamp(0.0), i, (0.0, 0.0, 0.0))
            for i in ('slider_0', 'static_0')
        ]
        sonar = Range(
            radiation_type=Range.ULTRASOUND,
            field_of_view=0.2618,
            min_range=0.02,
            max_range=4.0,
            variance=9e-6,
        )
        rng = np.random.default_rng(5)
        times: dict[str, list[float]] = {'encoders': [], 'camera': [], 'timer': [], 'range': []}
        clock = time.perf_counter
        warmup = 500
        for k in range(warmup + steps):
            t = node.get_clock().now().nanoseconds * 1e-9
            stamp = s_to_stamp(t)
            enc.header.stamp = stamp
            enc.position = [1e-3 * math.sin(0.01 * k + i) for i in range(4)]
            cams[0].header.stamp = cams[1].header.stamp = stamp
            slider, static = cams[0].transform.translation, cams[1].transform.translation
            slider.x, slider.y, slider.z = 0.0, float(rng.normal(0, 1e-3)), 0.9
            static.x, static.y, static.z = 0.26, 0.0, 0.0
            t0 = clock()
            node._on_encoders(enc)
            t1 = clock()
            node._on_camera(cams[0])
            node._on_camera(cams[1])
            t2 = clock()
            node._on_timer()
            t3 = clock()
            keep = k >= warmup
            if k % 3 == 0:
                # a millisecond after the camera: estimators take strictly newer samples only
                sonar.header.stamp = s_to_stamp(t + 0.001)
                sonar.range = 0.275 + 1e-3 * float(rng.normal())
                t4 = clock()
                node._on_range(sonar)
                if keep:
                    times['range'].append(clock() - t4)
            if keep:
                times['encoders'].append(t1 - t0)
                times['camera'].append(0.5 * (t2 - t1))
                times['timer'].append(t3 - t2)
            time.sleep(0.002)  # next cycle strictly later than this sonar stamp
        counters = dict(node.diagnostics.counters)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        reservation.release()
    result: dict[str, Any] = {k: _percentiles_us(v) for k, v in times.items()}
    result['counters'] = counters
    print(f'# observer_node callbacks in-process, {steps} cycles after {warmup} warm-up')
    print(f'{"callback":<10} {"p50 us":>8} {"p99 us":>8}')
    for k in times:
        print(f'{k:<10} {result[k]["p50_us"]:>8.1f} {result[k]["p99_us"]:>8.1f}')
    print(f'# counters: {counters}')
    print()
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or '').splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='3 seeds, 4 s runs, no sweep')
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--duration', type=float, default=6.0, help='run length [s]')
    ap.add_argument('--band', type=float, default=0.005, help='convergence band [m/s]')
    ap.add_argument('--window', type=float, default=1.0, help='steady-state window [s]')
    ap.add_argument('--steps', type=int, default=3000, help='timed observer steps per path')
    ap.add_argument('--step-only', action='store_true', help='only the step timing')
    ap.add_argument('--no-start', action='store_true', help='skip the start-up subprocesses')
    ap.add_argument('--json', type=Path, default=None, help='write the figures as JSON here')
    ap.add_argument('--node', action='store_true', help="also time observer_node's callbacks")
    args = ap.parse_args()
    n_seeds = 3 if args.quick else args.seeds
    duration = 4.0 if args.quick else args.duration
    seeds = list(range(n_seeds))
    figures: dict[str, Any] = {'step': step_section(args.steps, not args.no_start)}
    if args.node:
        figures['node'] = node_section(args.steps)
    if args.step_only:
        _write_json(args.json, figures)
        return
    print(
        f'# Table 3 shape: {n_seeds} seeds x {duration:.1f} s, ~16 Hz, +-3 mm uniform noise, '
        f'{DROPOUT_P:.0%} dropouts + {BLACKOUT_S:.1f} s blackout, v = {SPEED_M_S} m/s, '
        f'initial error {INITIAL_VELOCITY_ERROR_M_S} m/s; conv. band {args.band} m/s '
        f'(median/max over seeds, converged/seeds; conv2: median for twice the band), '
        f'steady state = mean |e| over the last '
        f'{args.window} s; default parameters'
    )
    hdr = (
        f'{"estimator":<18} {"RMSE m/s":>15} {"conv. s":>20} {"conv2 s":>7} {"ss err m/s":>10} '
        f'{"RMSE3D":>7} | {"paper":<8} {"RMSE":>6} {"conv.":>5} {"ss":>6}'
    )
    print(hdr)
    print('-' * len(hdr))
    for kind in KINDS:
        r = evaluate(kind, seeds, duration, args.band, args.window)
        figures.setdefault('table3', {})[kind] = r
        name, p_rmse, p_conv, p_ss = PAPER[kind]
        rmse_s = f'{r["rmse"]:.4f}+-{r["rmse_sd"]:.4f}'
        print(
            f'{kind:<18} {rmse_s:>15} {_fmt_conv(r, n_seeds):>20} {r["conv2"]:>7.2f} '
            f'{r["ss"]:>10.4f} '
            f'{r["rmse3"]:>7.4f} | {name:<8} {p_rmse:>6.4f} {p_conv:>5.2f} {p_ss:>6.4f}'
        )
    if args.quick:
        _write_json(args.json, figures)
        return
    dur_rev = max(duration, REVERSAL_T_S + 2.0)
    print()
    print(
        f'# Manoeuvre: same streams but the slider reverses at t = {REVERSAL_T_S} s '
        f'(-{REVERSAL_ACCEL_M_S2} m/s^2 for 0.4 s, 0.3 -> -0.3 m/s); peak |e| after the '
        f'reversal starts, gate rejections per run; default parameters'
    )
    print(f'{"estimator":<18} {"RMSE m/s":>9} {"peak |e| m/s":>13} {"gated":>6}')
    for kind in KINDS:
        r = evaluate(kind, seeds, dur_rev, args.band, args.window, 'reversal')
        figures.setdefault('reversal', {})[kind] = r
        print(f'{kind:<18} {r["rmse"]:>9.4f} {r["peak"]:>13.4f} {r["gated"]:>6.1f}')
    print()
    print(
        '# Sensitivity to the one tuning knob of each estimator (constant speed: RMSE, '
        'conv., ss; reversal: RMSE, peak)'
    )
    print(
        f'{"estimator":<18} {"knob":<21} {"value":>8} {"RMSE":>7} {"conv. s":>20} '
        f'{"ss":>7} | {"rev RMSE":>8} {"rev peak":>8} {"gated":>5}'
    )
    for kind in KINDS:
        knob, values = KNOBS[kind]
        for value in values:
            params = {knob: value}
            r = evaluate(kind, seeds, duration, args.band, args.window, params=params)
            rv = evaluate(kind, seeds, dur_rev, args.band, args.window, 'reversal', params)
            figures.setdefault('sweep', []).append(
                {'kind': kind, 'knob': knob, 'value': value, 'constant': r, 'reversal': rv}
            )
            print(
                f'{kind:<18} {knob:<21} {value:>8.3g} {r["rmse"]:>7.4f} '
                f'{_fmt_conv(r, n_seeds):>20} {r["ss"]:>7.4f} | {rv["rmse"]:>8.4f} '
                f'{rv["peak"]:>8.4f} {rv["gated"]:>5.1f}'
            )

    _write_json(args.json, figures)


def _write_json(path: Path | None, figures: dict[str, Any]) -> None:
    if path is None:
        return
    # inf (a run that never converged) is not JSON: written as null.
    text = json.dumps(figures, indent=2, default=float)
    text = text.replace('Infinity', 'null').replace('NaN', 'null')
    path.write_text(text + '\n', encoding='utf-8')
    print(f'# figures written to {path}')


if __name__ == '__main__':
    main()
