"""Cost of the mock plant: time per 1 kHz step and the real-time factor of a long run.

Scenarios (all at the default ``dt = 1 ms``):
  idle      servos in position mode holding the straight pose
  o-track   servos in position mode following the contract map of a 0.5 rad circle at 0.2 Hz
            (u moves every step, so the table lookup runs through fresh cells)
  torque    servos in torque mode with a 2 Hz sinusoidal differential torque, slider obstacle
            and a sinusoidal tip disturbance active
plus the cost of one ``state`` snapshot (the full sensor ground truth, taken at sensor rates).
The real-time factor is simulated time / wall time of the o-track run, with ``state`` read at
100 Hz as the mock node does. Every figure for the numpy plant (the oracle, ``compiled=False``)
and the compiled one (numba kernel, the default) in the same run; then the kernel's first-call
compile time (a fresh numba cache) and the start with the cache filled, each in a new process.

    .venv/bin/python bench/bench_plant.py            # 60 s simulated
    .venv/bin/python bench/bench_plant.py --quick    # 5 s simulated
    .venv/bin/python bench/bench_plant.py --json out.json   # the same figures as JSON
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
from pathlib import Path

import numpy as np

from contiro_mock_hardware.disturbances import SinusoidalForce
from contiro_mock_hardware.obstacles import SliderMotion
from contiro_mock_hardware.plant import Plant, PlantConfig
from contiro_model.cables import servo_angles_from_bending_vector
from contiro_model.rig import load_rig


def _o_command(plant: Plant, t: float) -> None:
    rig = plant.config.rig
    u = 0.5 * np.array([math.cos(2 * math.pi * 0.2 * t), math.sin(2 * math.pi * 0.2 * t)])
    q = servo_angles_from_bending_vector(u, rig)
    for i in range(4):
        plant.set_servo_command(i, 'position', float(q[i]))


def _torque_command(plant: Plant, t: float) -> None:
    s = 0.15 * math.sin(2 * math.pi * 2.0 * t)
    for i, sign in enumerate((1.0, 0.0, -1.0, 0.0)):
        plant.set_servo_command(i, 'torque', 0.05 + max(0.0, sign * s))


STEP_TARGET_US = 20.0  # p99 of one 1 kHz step (issue 12)


def _run(
    scenario: str, seconds: float, state_every: int, compiled: bool
) -> tuple[np.ndarray, float, float]:
    """Per-step wall times [s], total wall time [s] and simulated time [s]."""
    rig = load_rig()
    plant = Plant(PlantConfig(rig), seed=0, compiled=compiled)
    if scenario == 'torque':
        plant.add_slider_obstacle(
            'slider', SliderMotion((0.2, -0.2, 0.4), (0.0, 1.0, 0.0), 0.0, 0.4, speed_m_s=0.5)
        )
        plant.add_static_sphere('ball', (0.15, 0.1, 0.5))
        plant.add_disturbance(SinusoidalForce(0.0, 1e9, (0.2, 0.1, 0.0), 7.0))
    for i in range(4):
        plant.set_servo_command(i, 'position', 0.0)
    steps = round(seconds / plant.config.dt_s)
    times = np.empty(steps)
    start = time.perf_counter()
    for k in range(steps):
        t = plant.time_s
        if k % 10 == 0:  # 100 Hz commands, as the controllers send them
            if scenario == 'o-track':
                _o_command(plant, t)
            elif scenario == 'torque':
                _torque_command(plant, t)
        t0 = time.perf_counter()
        plant.step()
        times[k] = time.perf_counter() - t0
        if state_every and k % state_every == 0:
            _ = plant.state
    wall = time.perf_counter() - start
    return times, wall, plant.time_s


def _start_time(cache_dir: str) -> float:
    """Wall time [s] of building a compiled Plant (kernel compiled or loaded) in a new process."""
    code = (
        'import time; from contiro_model.rig import load_rig; '
        'from contiro_mock_hardware.plant import Plant, PlantConfig; c = PlantConfig(load_rig()); '
        't = time.perf_counter(); Plant(c); print(time.perf_counter() - t)'
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, '-c', code], env=env, check=True, capture_output=True)
    return float(out.stdout.decode().strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='5 s simulated instead of 60 s')
    parser.add_argument('--json', type=Path, help='also write the figures to this JSON file')
    args = parser.parse_args()
    seconds = 5.0 if args.quick else 60.0
    short = 2.0 if args.quick else 10.0
    figures: dict[str, object] = {'step_target_p99_us': STEP_TARGET_US, 'quick': args.quick}

    print(f'1 kHz step (target p99 <= {STEP_TARGET_US:.0f} us for the compiled plant)')
    print(
        f'{"plant":<9} {"scenario":<10} {"steps":>7} {"mean us":>9} {"p50 us":>8} '
        f'{"p99 us":>8} {"max us":>8}'
    )
    steps: dict[str, dict[str, float]] = {}
    for compiled in (False, True):
        name = 'compiled' if compiled else 'numpy'
        for scenario in ('idle', 'o-track', 'torque'):
            times, _, _ = _run(scenario, short, 0, compiled)
            us = times * 1e6
            row = {
                'mean_us': float(np.mean(us)),
                'p50_us': float(np.percentile(us, 50)),
                'p99_us': float(np.percentile(us, 99)),
                'max_us': float(np.max(us)),
            }
            steps[f'{name}/{scenario}'] = row
            print(
                f'{name:<9} {scenario:<10} {times.size:>7d} {row["mean_us"]:>9.1f} '
                f'{row["p50_us"]:>8.1f} {row["p99_us"]:>8.1f} {row["max_us"]:>8.1f}'
            )
    figures['step'] = steps
    worst = max(steps[f'compiled/{s}']['p99_us'] for s in ('idle', 'o-track', 'torque'))
    figures['compiled_step_p99_us_worst'] = worst
    print(f'compiled p99, worst scenario: {worst:.1f} us (target {STEP_TARGET_US:.0f} us)')

    rig = load_rig()
    plant = Plant(PlantConfig(rig), seed=0)
    plant.add_static_sphere('ball', (0.15, 0.1, 0.5))
    plant.add_slider_obstacle(
        'slider', SliderMotion((0.2, -0.2, 0.4), (0.0, 1.0, 0.0), 0.0, 0.4, speed_m_s=0.5)
    )
    plant.step()
    reps = 50 if args.quick else 300
    t0 = time.perf_counter()
    for _ in range(reps):
        plant._state_cache = None  # force a rebuild (the cache holds until the next step)
        _ = plant.state
    snap_us = (time.perf_counter() - t0) / reps * 1e6
    figures['state_snapshot_us'] = snap_us
    print(f'\nstate snapshot (2 obstacles): {snap_us:.0f} us')

    rtf: dict[str, float] = {}
    for compiled in (False, True):
        name = 'compiled' if compiled else 'numpy'
        _, wall, sim = _run('o-track', seconds, 10, compiled)
        rtf[name] = sim / wall
        print(
            f'{name:<9} o-track {sim:.0f} s at 1 kHz with state at 100 Hz: wall {wall:.2f} s, '
            f'real-time factor {sim / wall:.1f}x'
        )
    figures['o_track_real_time_factor'] = rtf

    with tempfile.TemporaryDirectory() as cache_dir:
        first = _start_time(cache_dir)
        cached = _start_time(cache_dir)
    figures['kernel_first_call_compile_s'] = first
    figures['kernel_cached_start_s'] = cached
    print(f'\nPlant() in a new process (incl. its kinematic table): {first:.2f} s with a fresh')
    print(f'numba cache (the kernel compiles), {cached:.2f} s with the cache filled')
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + '\n')
        print(f'figures written to {args.json}')


if __name__ == '__main__':
    main()
