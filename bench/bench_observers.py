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
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from contiro_model import metrics
from contiro_perception.obstacle_estimator import EstimatorKind, make_estimator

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
    out = np.zeros((tq.size, 3))
    j = 0
    for i, t in enumerate(tq):
        while j < stream.t_s.size and stream.t_s[j] <= t + 1e-12:
            est.update(float(stream.t_s[j]), stream.z_m[j])
            j += 1
        est.predict(float(t))
        out[i] = est.state.velocity_m_s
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


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or '').splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='3 seeds, 4 s runs, no sweep')
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--duration', type=float, default=6.0, help='run length [s]')
    ap.add_argument('--band', type=float, default=0.005, help='convergence band [m/s]')
    ap.add_argument('--window', type=float, default=1.0, help='steady-state window [s]')
    args = ap.parse_args()
    n_seeds = 3 if args.quick else args.seeds
    duration = 4.0 if args.quick else args.duration
    seeds = list(range(n_seeds))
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
        name, p_rmse, p_conv, p_ss = PAPER[kind]
        rmse_s = f'{r["rmse"]:.4f}+-{r["rmse_sd"]:.4f}'
        print(
            f'{kind:<18} {rmse_s:>15} {_fmt_conv(r, n_seeds):>20} {r["conv2"]:>7.2f} '
            f'{r["ss"]:>10.4f} '
            f'{r["rmse3"]:>7.4f} | {name:<8} {p_rmse:>6.4f} {p_conv:>5.2f} {p_ss:>6.4f}'
        )
    if args.quick:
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
            print(
                f'{kind:<18} {knob:<21} {value:>8.3g} {r["rmse"]:>7.4f} '
                f'{_fmt_conv(r, n_seeds):>20} {r["ss"]:>7.4f} | {rv["rmse"]:>8.4f} '
                f'{rv["peak"]:>8.4f} {rv["gated"]:>5.1f}'
            )


if __name__ == '__main__':
    main()
