"""Throughput of the nominal dynamics (paper eq. (4)): batched numpy vs a per-sample loop.

The sampling MPC rolls out K candidate trajectories through ``NominalDynamics`` every control
period, so what matters is samples x steps per second of ``forward_dynamics`` and
``rk4_step`` on a (K, 2) batch. The same work is also done one sample at a time in a Python
loop (the batched API called on (2,) arrays, and the per-point ``reference_*`` path), and the
batched result is checked against the loop result.

    .venv/bin/python bench/bench_model.py            # K = 1024, 50 RK4 steps
    .venv/bin/python bench/bench_model.py --quick    # K = 128, 10 RK4 steps
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from contiro_model.dynamics import NominalDynamics
from contiro_model.rig import load_rig

FloatArray = NDArray[np.float64]
T = TypeVar('T')


def _best_of(repeats: int, work: Callable[[], object]) -> float:
    """Fastest wall time [s] of ``repeats`` runs of ``work``."""
    best = float('inf')
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='K = 128, 10 steps, 1 repeat')
    parser.add_argument('--samples', type=int, default=None, help='batch size K (default 1024)')
    parser.add_argument('--steps', type=int, default=None, help='RK4 steps (default 50)')
    parser.add_argument('--dt', type=float, default=0.01, help='RK4 step [s] (default 0.01)')
    args = parser.parse_args()
    samples = args.samples or (128 if args.quick else 1024)
    steps = args.steps or (10 if args.quick else 50)
    repeats = 1 if args.quick else 5

    rig = load_rig()
    model = NominalDynamics(rig)
    rng = np.random.default_rng(0)
    theta = rng.uniform(0.0, rig.max_bending_rad, samples)
    alpha = rng.uniform(-np.pi, np.pi, samples)
    u0 = np.stack([theta * np.cos(alpha), theta * np.sin(alpha)], axis=-1)
    du0 = rng.normal(0.0, 0.5, (samples, 2))
    tau = rng.normal(0.0, 0.1, (samples, 2))

    def batched_fd() -> FloatArray:
        return model.forward_dynamics(u0, du0, tau)

    def loop_fd() -> FloatArray:
        return np.array([model.forward_dynamics(u0[k], du0[k], tau[k]) for k in range(samples)])

    def loop_ref_fd() -> FloatArray:
        return np.array(
            [model.reference_forward_dynamics(u0[k], du0[k], tau[k]) for k in range(samples)]
        )

    def batched_rk4() -> tuple[FloatArray, FloatArray]:
        u, du = u0, du0
        for _ in range(steps):
            u, du = model.rk4_step(u, du, tau, args.dt)
        return u, du

    def loop_rk4() -> tuple[FloatArray, FloatArray]:
        u_out = np.empty_like(u0)
        du_out = np.empty_like(du0)
        for k in range(samples):
            u, du = u0[k], du0[k]
            for _ in range(steps):
                u, du = model.rk4_step(u, du, tau[k], args.dt)
            u_out[k] = u
            du_out[k] = du
        return u_out, du_out

    def timed(work: Callable[[], T]) -> tuple[float, T]:
        start = time.perf_counter()
        result = work()
        return time.perf_counter() - start, result

    fd_repeats = max(1, 20000 // samples)

    def many_fd() -> None:
        for _ in range(fd_repeats):
            batched_fd()

    # The slow loops run once; their results double as the correctness check.
    t_loop_fd, fd_loop = timed(loop_fd)
    t_ref_fd, fd_ref = timed(loop_ref_fd)
    t_loop_rk4, rk4_loop = timed(loop_rk4)
    fd_batched = batched_fd()
    ub, dub = batched_rk4()
    ul, dul = rk4_loop
    fd_err = float(np.max(np.abs(fd_batched - fd_loop)))
    ref_err = float(np.max(np.abs(fd_batched - fd_ref)))
    rk4_err = float(max(np.max(np.abs(ub - ul)), np.max(np.abs(dub - dul))))

    rows: list[tuple[str, int, float]] = [
        ('forward_dynamics  batched', samples * fd_repeats, _best_of(repeats, many_fd)),
        ('forward_dynamics  loop', samples, t_loop_fd),
        ('reference_fwd_dyn loop', samples, t_ref_fd),
        ('rk4_step          batched', samples * steps, _best_of(repeats, batched_rk4)),
        ('rk4_step          loop', samples * steps, t_loop_rk4),
    ]

    print(f'NominalDynamics throughput: K = {samples} samples, {steps} RK4 steps, dt = {args.dt} s')
    print(f'{"path":<28}{"evaluations":>12}{"time [s]":>11}{"evals/s":>17}{"speed-up":>10}')
    base = {'forward_dynamics': rows[1][1] / rows[1][2], 'rk4_step': rows[4][1] / rows[4][2]}
    for name, work, seconds in rows:
        rate = work / seconds
        kind = name.split()[0]
        ref = base.get(kind, base['forward_dynamics'])
        print(f'{name:<28}{work:>12d}{seconds:>11.4f}{rate:>17.4g}{rate / ref:>9.1f}x')
    print(
        f'max |batched - loop|: forward_dynamics {fd_err:.2e} rad/s^2, '
        f'vs reference path {ref_err:.2e} rad/s^2, rk4 state {rk4_err:.2e}'
    )


if __name__ == '__main__':
    main()
