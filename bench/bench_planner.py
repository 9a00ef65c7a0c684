"""Planner solve-time benchmark: STO-MPC vs GO-MPC vs APF-MPC (and the pytorch_mppi peer).

Every planner runs its own closed loop (nominal double integrator, perfect tracking of each
plan's first step) on the same scenario: the paper's O path (radius 0.2 m, 20 s, tabulated),
a static 50 mm obstacle on the path and a 50 mm slider obstacle crossing it at 0.3 m/s (paper
Sec. 3.1 rig). The solve time of every cycle after a short warm-up is recorded; the table gives
p50 / p99 / max, the feasible fraction and, for the sampling planners, the cost per
sample-step (solve time / (K N)). Targets (50 ms planning period): STO-MPC K = 1024, N = 20
p99 <= 2 ms and <= 60 ns CPU per sample-step on its compiled (numba) path, and >= 10x faster
than GO-MPC at p99. The numpy path of STO-MPC (``compiled=False``, the kernels' oracle) runs as
the ``sto_mpc_numpy`` rows, so one run shows the speed-up.

The pytorch_mppi peer (``pip install torch==2.13.0`` first, then ``pytorch-mppi==0.9.1``;
see requirements-bench.txt) solves the same dynamics and cost with the same K, N, lambda and
sigma; it is skipped with a message when torch is not installed.

    .venv/bin/python bench/bench_planner.py            # full run
    .venv/bin/python bench/bench_planner.py --quick    # short run (fewer cycles, fewer sizes)
    .venv/bin/python bench/bench_planner.py --quick --json out.json   # figures as JSON too
"""

from __future__ import annotations

import os

# single-threaded BLAS: the planners' GEMMs are tiny, and CPU time then equals solve time
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse
import json
import math
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from contiro_model import kinematics, references
from contiro_model.rig import RigParameters, load_rig
from contiro_planner.planner import make_planner
from contiro_planner.problem import (
    SIGMA_EQ11_M2,
    ObstaclePrediction,
    Planner,
    TabulatedReference,
    collision_fractions,
    covering_radius_m,
)
from contiro_planner.sto_mpc import StoMpcConfig

T_START_S = 3.0
WARMUP = 3


@dataclass
class Result:
    label: str
    planner: str
    samples: int
    steps: int
    times_ms: np.ndarray
    cpu_ms: np.ndarray
    feasible: float
    min_clearance_m: float
    ns_per_sample_step: float = math.nan

    def p(self, q: float) -> float:
        return float(np.percentile(self.times_ms, q))


def scenario(rig: RigParameters) -> tuple[TabulatedReference, Callable[[float], list]]:
    o_path = TabulatedReference(references.o_trajectory(rig=rig), 0.0, 20.0, 0.01)

    def point(t: float) -> np.ndarray:
        u, _, _ = o_path.sample(np.array(t))
        return kinematics.tip_position(u, rig.arm_length_m)

    static = ObstaclePrediction(
        point(4.5), np.zeros(3), 0.025, position_cov_m2=np.eye(3) * 2e-6, obstacle_id='static'
    )
    crossing = point(6.5)
    velocity = np.array([-0.3, 0.0, 0.0])

    def obstacles(t: float) -> list[ObstaclePrediction]:
        slider = ObstaclePrediction(
            crossing + (t - 6.5) * velocity,
            velocity,
            0.025,
            stamp_s=t,
            position_cov_m2=np.eye(3) * 2e-6,
            velocity_cov_m2_s2=np.eye(3) * 1e-4,
            obstacle_id='slider',
        )
        return [static, slider]

    return o_path, obstacles


def dense_clearance(u: np.ndarray, obstacles: Sequence[ObstaclePrediction], t: float) -> float:
    pts = kinematics.backbone_points(u, np.linspace(0, 1, 41), 0.6)
    out = math.inf
    for o in obstacles:
        c, _ = o.predict(np.array([t]))
        out = min(out, float(np.min(np.linalg.norm(pts - c[0], axis=-1))) - o.radius_m - 0.015)
    return out


def run_planner(
    planner: Planner, label: str, samples: int, cycles: int, rig: RigParameters
) -> Result:
    ref, obstacles = scenario(rig)
    t = T_START_S
    u, du, _ = ref.sample(np.array(t))
    dt = planner.step_s
    times, cpu, feasible, clearance = [], [], 0, math.inf
    for i in range(cycles + WARMUP):
        t = T_START_S + i * dt
        obs = obstacles(t)
        start = time.perf_counter()
        cpu0 = time.process_time()
        plan = planner.plan(t, u, du, ref, obs)
        cpu1 = time.process_time()
        elapsed = time.perf_counter() - start
        u, du = plan.u[1], plan.du[1]
        if i >= WARMUP:
            times.append(1e3 * elapsed)
            cpu.append(1e3 * (cpu1 - cpu0))
            feasible += int(plan.feasible)
            clearance = min(clearance, dense_clearance(u, obstacles(t + dt), t + dt))
    # CPU time per sample-step (less sensitive to other processes than the wall clock)
    ns = float(np.median(cpu)) * 1e6 / (samples * planner.horizon_steps) if samples else math.nan
    return Result(
        label,
        planner.name,
        samples,
        planner.horizon_steps,
        np.array(times),
        np.array(cpu),
        feasible / cycles,
        clearance,
        ns,
    )


# --------------------------------------------------------------------------- pytorch_mppi peer
def run_pytorch_mppi(samples: int, steps: int, cycles: int, rig: RigParameters) -> Result | None:
    """Same double integrator and cost terms in torch, solved by pytorch_mppi.MPPI."""
    try:
        import torch
        from pytorch_mppi import MPPI
    except ImportError:
        return None
    torch.set_num_threads(1)
    cfg = StoMpcConfig(num_samples=samples, horizon_steps=steps)
    dt = rig.mpc_step_s
    length = rig.arm_length_m
    speed_limit = (
        cfg.speed_derating
        * rig.servo_max_speed_rad_s
        * rig.pulley_radius_m
        / (rig.cable_hole_radius_m)
    )
    half_f = torch.tensor(0.5 * collision_fractions(cfg.collision_points), dtype=torch.float32)
    sphere = covering_radius_m(0.5 * rig.disk_diameter_m, length, cfg.collision_points)
    z = 1.6448536269514722
    ref, obstacles = scenario(rig)
    state_t = {'t': T_START_S, 'ref': None, 'obs': None}

    def dynamics(x: Any, a: Any, k: Any = 0) -> Any:
        du = torch.clamp(x[:, 2:] + a * dt, -speed_limit, speed_limit)
        u = x[:, :2] + 0.5 * (x[:, 2:] + du) * dt
        return torch.cat([u, du], dim=1)

    def running_cost(x: Any, a: Any, k: Any = 0) -> Any:
        k = int(k) if not isinstance(k, int) else k
        u_ref, du_ref, tip_ref, obs, radii, sig = (
            state_t['ref'][0][k],
            state_t['ref'][1][k],
            (state_t['ref'][2][k]),
            state_t['obs'][0][k],
            state_t['obs'][1],
            state_t['obs'][2][k],
        )
        u = x[:, :2]
        du = x[:, 2:]
        cost = cfg.joint_weight_per_rad2 * ((u - u_ref) ** 2).sum(1)
        cost += cfg.joint_rate_weight_s2_per_rad2 * ((du - du_ref) ** 2).sum(1)
        cost += cfg.effort_weight_s4_per_rad2 * (a**2).sum(1)
        theta = torch.clamp(torch.sqrt((u**2).sum(1)), min=1e-9)
        half = theta[:, None] * half_f
        sh, ch = torch.sin(half), torch.cos(half)
        c_xy = 2 * length * sh * sh / (theta * theta)[:, None]
        c_z = 2 * length * sh * ch / theta[:, None]
        tip = torch.stack([c_xy[:, -1] * u[:, 0], c_xy[:, -1] * u[:, 1], c_z[:, -1]], 1)
        cost += cfg.tip_weight_per_m2 * ((tip - tip_ref) ** 2).sum(1)
        for j in range(obs.shape[0]):
            o = obs[j]
            a_j = 2 * length - 2 * (u[:, 0] * o[0] + u[:, 1] * o[1])
            d2 = (c_xy * a_j[:, None] - 2 * o[2] * c_z).min(1).values + (o**2).sum()
            clearance = torch.sqrt(torch.clamp(d2, min=1e-12)) - radii[j] - sphere
            slack = clearance - cfg.safety_distance_m - z * sig[j]
            viol = torch.clamp(-slack, min=0.0)
            cost += cfg.chance_weight_per_m2 * viol**2 + cfg.violation_cost * (viol > 0)
            dc = torch.clamp(clearance, min=0.0)
            eq11 = cfg.obstacle_weight / (dc**2 + SIGMA_EQ11_M2)
            cost += torch.where(clearance <= cfg.influence_distance_m, eq11, 0.0)
        return cost

    ctrl = MPPI(
        dynamics,
        running_cost,
        4,
        noise_sigma=torch.eye(2) * cfg.noise_std_rad_s2**2,
        num_samples=samples,
        horizon=steps,
        lambda_=cfg.temperature,
        u_min=torch.full((2,), -cfg.joint_accel_limit_rad_s2),
        u_max=torch.full((2,), cfg.joint_accel_limit_rad_s2),
        step_dependent_dynamics=True,
    )
    t = T_START_S
    u, du, _ = ref.sample(np.array(t))
    times, cpu, clearance = [], [], math.inf
    for i in range(cycles + WARMUP):
        t = T_START_S + i * dt
        start = time.perf_counter()
        cpu0 = time.process_time()
        knots = t + dt * np.arange(1, steps + 1)
        ur, dur, _ = ref.sample(knots)
        tip_ref = kinematics.tip_position(ur, length)
        obs = obstacles(t)
        centres = np.stack([o.predict(knots)[0] for o in obs], axis=1)  # (N, J, 3)
        sig = np.stack(
            [np.sqrt(np.linalg.eigvalsh(o.predict(knots)[1])[:, -1]) for o in obs], axis=1
        )
        f32 = torch.float32
        state_t['ref'] = (
            torch.tensor(ur, dtype=f32),
            torch.tensor(dur, dtype=f32),
            torch.tensor(tip_ref, dtype=f32),
        )
        state_t['obs'] = (
            torch.tensor(centres, dtype=f32),
            torch.tensor([o.radius_m for o in obs], dtype=f32),
            torch.tensor(sig, dtype=f32),
        )
        action = ctrl.command(torch.tensor(np.concatenate([u, du]), dtype=f32)).numpy()
        cpu1 = time.process_time()
        elapsed = time.perf_counter() - start
        du_next = np.clip(du + action * dt, -speed_limit, speed_limit)
        u = u + 0.5 * (du + du_next) * dt
        du = du_next
        if i >= WARMUP:
            times.append(1e3 * elapsed)
            cpu.append(1e3 * (cpu1 - cpu0))
            clearance = min(clearance, dense_clearance(u, obstacles(t + dt), t + dt))
    arr = np.array(times)
    return Result(
        'pytorch_mppi',
        'pytorch_mppi',
        samples,
        steps,
        arr,
        np.array(cpu),
        math.nan,
        clearance,
        float(np.median(cpu)) * 1e6 / (samples * steps),
    )


# --------------------------------------------------------------------------- main
P99_TARGET_MS = 2.0  # STO-MPC K = 1024, N = 20, compiled path
NS_TARGET = 60.0  # CPU ns per sample-step, same
GO_RATIO_TARGET = 10.0


def row(r: Result) -> dict[str, Any]:
    """One result as plain numbers (the JSON rows)."""
    return {
        'planner': r.label,
        'samples': r.samples,
        'steps': r.steps,
        'p50_ms': r.p(50),
        'p99_ms': r.p(99),
        'max_ms': float(r.times_ms.max()),
        'cpu_p50_ms': float(np.percentile(r.cpu_ms, 50)),
        'cpu_p99_ms': float(np.percentile(r.cpu_ms, 99)),
        'cpu_ns_per_sample_step': None
        if math.isnan(r.ns_per_sample_step)
        else r.ns_per_sample_step,
        'feasible_fraction': None if math.isnan(r.feasible) else r.feasible,
        'min_clearance_m': r.min_clearance_m,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='short run')
    parser.add_argument('--cycles', type=int, default=0, help='cycles per planner (0: default)')
    parser.add_argument('--json', metavar='PATH', help='also write the figures as JSON to PATH')
    args = parser.parse_args()
    rig = load_rig()
    cycles = args.cycles or (30 if args.quick else 120)
    sizes = (256, 1024) if args.quick else (256, 1024, 4096)
    horizons = (10, 20)
    load_start = os.getloadavg()[0]
    print('times are per plan() call: wall clock (p50 / p99 / max) and process CPU time')
    print(
        f'bench_planner: {cycles} cycles per planner after {WARMUP} warm-up, '
        f'python {platform.python_version()}, numpy {np.__version__}, '
        f'{os.cpu_count()} CPUs, load {load_start:.2f}'
    )
    results: list[Result] = []
    for steps in horizons:
        for label, compiled in (('sto_mpc', True), ('sto_mpc_numpy', False)):
            for samples in sizes:
                planner = make_planner(
                    'sto_mpc', rig, num_samples=samples, horizon_steps=steps, compiled=compiled
                )
                results.append(run_planner(planner, label, samples, cycles, rig))
        for kind in ('go_mpc', 'apf_mpc'):
            planner = make_planner(kind, rig, horizon_steps=steps)
            results.append(run_planner(planner, kind, 0, cycles, rig))
        peer = run_pytorch_mppi(1024, steps, min(cycles, 40 if args.quick else cycles), rig)
        if peer is None:
            print(
                'pytorch_mppi peer skipped: torch / pytorch-mppi not installed '
                '(pip install torch==2.13.0 && pip install pytorch-mppi==0.9.1)'
            )
        else:
            results.append(peer)
    print()
    header = (
        f'{"planner":14s} {"K":>5s} {"N":>3s} {"p50 ms":>8s} {"p99 ms":>8s} {"max ms":>8s} '
        f'{"cpu p50":>8s} {"cpu p99":>8s} '
        f'{"cpu ns/s-s":>11s} {"feasible":>8s} {"min clr mm":>10s} {"p99 vs STO-1024":>15s}'
    )
    print(header)
    print('-' * len(header))

    def find(label: str, steps: int, samples: int = 1024) -> Result:
        return next(
            r for r in results if r.label == label and r.samples == samples and r.steps == steps
        )

    for steps in horizons:
        ref = find('sto_mpc', steps)
        for r in (r for r in results if r.steps == steps):
            ratio = r.p(99) / ref.p(99)
            feas = '-' if math.isnan(r.feasible) else f'{100 * r.feasible:.0f} %'
            ns = '-' if math.isnan(r.ns_per_sample_step) else f'{r.ns_per_sample_step:.0f}'
            print(
                f'{r.label:14s} {r.samples or "-":>5} {r.steps:>3d} {r.p(50):8.2f} {r.p(99):8.2f} '
                f'{r.times_ms.max():8.2f} {np.percentile(r.cpu_ms, 50):8.2f} '
                f'{np.percentile(r.cpu_ms, 99):8.2f} {ns:>11s} {feas:>8s} '
                f'{1e3 * r.min_clearance_m:10.1f} '
                f'{ratio:14.1f}x'
            )
        print()
    target = find('sto_mpc', 20)
    numpy_row = find('sto_mpc_numpy', 20)
    go = next(r for r in results if r.planner == 'go_mpc' and r.steps == 20)
    load_end = os.getloadavg()[0]

    def verdict(ok: bool) -> str:
        return 'met' if ok else 'NOT met'

    summary = {
        'sto_mpc_compiled_p50_ms': target.p(50),
        'sto_mpc_compiled_p99_ms': target.p(99),
        'sto_mpc_compiled_p99_target_ms': P99_TARGET_MS,
        'sto_mpc_compiled_cpu_ns_per_sample_step': target.ns_per_sample_step,
        'sto_mpc_compiled_cpu_ns_target': NS_TARGET,
        'sto_mpc_numpy_p50_ms': numpy_row.p(50),
        'sto_mpc_numpy_p99_ms': numpy_row.p(99),
        'sto_mpc_numpy_cpu_ns_per_sample_step': numpy_row.ns_per_sample_step,
        'speedup_p99': numpy_row.p(99) / target.p(99),
        'speedup_cpu_ns': numpy_row.ns_per_sample_step / target.ns_per_sample_step,
        'go_mpc_over_sto_mpc_p99': go.p(99) / target.p(99),
        'go_mpc_ratio_target': GO_RATIO_TARGET,
    }
    print(
        f'load average at the start {load_start:.2f}, at the end {load_end:.2f}. '
        f'STO-MPC K=1024 N=20, compiled: p50 {target.p(50):.2f} ms, p99 {target.p(99):.2f} ms '
        f'(target <= {P99_TARGET_MS:.0f} ms: {verdict(target.p(99) <= P99_TARGET_MS)}), '
        f'{target.ns_per_sample_step:.0f} ns CPU (p50) per sample-step (target <= '
        f'{NS_TARGET:.0f} ns: {verdict(target.ns_per_sample_step <= NS_TARGET)}); numpy path: '
        f'p50 {numpy_row.p(50):.2f} ms, p99 {numpy_row.p(99):.2f} ms, '
        f'{numpy_row.ns_per_sample_step:.0f} ns; speed-up {summary["speedup_p99"]:.1f}x (p99), '
        f'{summary["speedup_cpu_ns"]:.1f}x (CPU per sample-step); GO-MPC/STO-MPC p99 ratio '
        f'{summary["go_mpc_over_sto_mpc_p99"]:.1f}x (target >= {GO_RATIO_TARGET:.0f}x: '
        f'{verdict(go.p(99) >= GO_RATIO_TARGET * target.p(99))}) '
        '(nav2 C++ MPPI ~33 ns per sample-step on an i9-13900K, for scale)'
    )
    if args.json:
        document = {
            'command': 'bench/bench_planner.py' + (' --quick' if args.quick else ''),
            'cycles': cycles,
            'python': platform.python_version(),
            'numpy': np.__version__,
            'cpus': os.cpu_count(),
            'load_average_start': load_start,
            'load_average_end': load_end,
            'summary': summary,
            'rows': [row(r) for r in results],
        }
        with open(args.json, 'w', encoding='utf-8') as handle:
            json.dump(document, handle, indent=2)
            handle.write('\n')
        print(f'figures written to {args.json}')


if __name__ == '__main__':
    main()
