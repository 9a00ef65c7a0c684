"""The compiled hot paths, one call at a time: p50 / p99 against the targets of issue 12.

    .venv/bin/python bench/bench_kernels.py [--quick] [--json PATH]

Each record times what the running graph calls, through the public API, after a warm-up (the
kernels loaded from numba's on-disk cache or compiled first):
- ``controller_ado_ritsmc_step`` / ``controller_fntsmc_step``: the lean ``step_into`` the
  controller node calls at 100 Hz (law, observer, allocation), on the V path; target p99 100 us;
- ``observer_step``: what observer_node does per encoder sample (cable map, super-twisting arm
  state, state read-out) plus one super-twisting obstacle update; target p99 100 us;
- ``sto_mpc_plan_k1024_n20``: one STO-MPC plan, K = 1024 samples, N = 20 steps, on
  bench_planner's O-path scenario with the static post and the slider; target p99 2 ms, and
  its process CPU time per sample-step (target 60 ns) as ``ns_per_sample_step``;
- ``plant_step_1khz``: one 1 ms step of the mock plant in position mode on a moving command;
  target p99 20 us.
``--json PATH`` writes the list of records ``{name, p50_us, p99_us, target_us, met, ...}``.
``--quick`` (under 30 s) takes fewer samples. Times are wall clock (``perf_counter``): on a
busy or virtual machine the p99 shows preemption as well as the work.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

Call = Callable[[], None]


def controller_workload(kind: str) -> Call:
    from contiro_control.fntsmc import FntsmcController
    from contiro_control.kernels import OUT_SIZE
    from contiro_control.ritsmc import AdoRitsmcController
    from contiro_model import references
    from contiro_model.rig import load_rig

    rig = load_rig()
    controller = AdoRitsmcController(rig) if kind == 'ado' else FntsmcController(rig)
    dt = rig.control_period_s
    t = np.arange(2000) * dt
    u_ref, du_ref, ddu_ref = references.v_trajectory(rig=rig).sample(t)
    rng = np.random.default_rng(0)
    u = u_ref + 1e-3 * rng.standard_normal(u_ref.shape)
    du = du_ref + 1e-2 * rng.standard_normal(du_ref.shape)
    accel = np.zeros(3)
    out = np.zeros(OUT_SIZE)
    controller.reset(u[0], du[0])
    k = [0]

    def call() -> None:
        i = k[0] % len(t)
        if i == 0:
            controller.reset(u[0], du[0])
        controller.step_into(out, t[i], u[i], du[i], u_ref[i], du_ref[i], ddu_ref[i], accel, dt)
        k[0] += 1

    return call


def observer_workload() -> Call:
    from contiro_model import cables
    from contiro_model.rig import load_rig
    from contiro_perception.arm_state import ArmStateEstimator
    from contiro_perception.obstacle_estimator import make_estimator

    rig = load_rig()
    arm = ArmStateEstimator(rig, encoder_weight=1.0)
    velocity = np.array([0.3, 0.0, 0.0])
    obstacle = make_estimator('super_twisting', initial_velocity_m_s=velocity)
    rng = np.random.default_rng(3)
    period = rig.control_period_s
    n = 4000
    times = np.arange(n) * period
    u = np.stack([0.3 * np.sin(0.5 * times), 0.2 * np.cos(0.4 * times)], axis=-1)
    angles = cables.servo_angles_from_bending_vector(u, rig) + rng.normal(0.0, 1e-3, (n, 4))
    ranges = np.array([-0.15, 0.25, 0.3]) + times[:, None] * velocity
    ranges += rng.uniform(-0.003, 0.003, (n, 3))
    u_out, du_out = np.zeros(2), np.zeros(2)
    k = [0]

    def call() -> None:
        i = k[0]
        if i >= n:  # start the stream again, with fresh estimators (times must increase)
            raise StopIteration
        arm.update_encoder_angles(times[i], angles[i])
        arm.predict(times[i])
        arm.state_into(u_out, du_out)
        obstacle.update(times[i], ranges[i])
        k[0] += 1

    return call


def planner_workload() -> tuple[Call, int]:
    from bench_planner import T_START_S, scenario

    from contiro_model.rig import load_rig
    from contiro_planner.planner import make_planner

    rig = load_rig()
    planner = make_planner('sto_mpc', rig, num_samples=1024, horizon_steps=20)
    ref, obstacles = scenario(rig)
    start_u, start_du, _ = ref.sample(np.array(T_START_S))
    state = {'i': 0, 'u': start_u, 'du': start_du}
    cycles = 150  # stay on the part of the path the scenario's obstacles are set up for
    times = T_START_S + np.arange(cycles) * planner.step_s
    predictions = [obstacles(t) for t in times]  # built outside the timed call, as bench_planner

    def call() -> None:
        i = state['i']
        if i >= cycles:
            state.update(i=0, u=start_u, du=start_du)
            i = 0
        plan = planner.plan(times[i], state['u'], state['du'], ref, predictions[i])
        state.update(i=i + 1, u=plan.u[1], du=plan.du[1])

    return call, 1024 * 20


def plant_workload() -> Call:
    from contiro_mock_hardware.plant import Plant, PlantConfig
    from contiro_model.cables import servo_angles_from_bending_vector
    from contiro_model.rig import load_rig

    rig = load_rig()
    plant = Plant(PlantConfig(rig), seed=0)
    times = np.arange(20000) * plant.config.dt_s
    u = 0.5 * np.stack(
        [np.cos(2 * math.pi * 0.2 * times), np.sin(2 * math.pi * 0.2 * times)], axis=-1
    )
    q = servo_angles_from_bending_vector(u, rig)
    k = [0]

    def call() -> None:
        i = k[0] % len(times)
        if i % 10 == 0:  # the bridge writes goal positions at 100 Hz
            for s in range(4):
                plant.set_servo_command(s, 'position', float(q[i, s]))
        plant.step()
        k[0] += 1

    return call


def time_calls(make: Callable[[], Call], calls: int, warmup: int) -> tuple[np.ndarray, float]:
    """Wall times [s] of ``calls`` calls after ``warmup``, and the process CPU time [s] they
    took. A workload that runs out (StopIteration) is rebuilt and its first calls discarded."""
    call = make()
    for _ in range(warmup):
        call()
    times = np.empty(calls)
    cpu = 0.0
    i = 0
    while i < calls:
        c0 = time.process_time()
        t0 = time.perf_counter()
        try:
            call()
        except StopIteration:
            call = make()
            for _ in range(warmup):
                call()
            continue
        times[i] = time.perf_counter() - t0
        cpu += time.process_time() - c0
        i += 1
    return times, cpu


def record(name: str, times_s: np.ndarray, target_us: float, **extra: Any) -> dict[str, Any]:
    p50, p99 = (float(v) for v in 1e6 * np.percentile(times_s, [50, 99]))
    return {
        'name': name,
        'p50_us': p50,
        'p99_us': p99,
        'max_us': float(1e6 * times_s.max()),
        'calls': int(times_s.size),
        'target_us': target_us,
        'met': p99 <= target_us and all(extra.pop('_met', [True])),
        **extra,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true', help='fewer samples (under 30 s)')
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args()
    n_fast, n_plan = (3000, 150) if args.quick else (20000, 1000)
    records = []
    for name, kind in (('controller_ado_ritsmc_step', 'ado'), ('controller_fntsmc_step', 'fnt')):
        times, _ = time_calls(lambda kind=kind: controller_workload(kind), n_fast, 200)
        records.append(record(name, times, 100.0))
    times, _ = time_calls(observer_workload, n_fast, 200)
    records.append(record('observer_step', times, 100.0))
    sample_steps = [0]

    def make_planner_call() -> Call:
        call, sample_steps[0] = planner_workload()
        return call

    times, cpu = time_calls(make_planner_call, n_plan, 5)
    ns = 1e9 * cpu / (n_plan * sample_steps[0])
    records.append(
        record(
            'sto_mpc_plan_k1024_n20',
            times,
            2000.0,
            ns_per_sample_step=ns,
            target_ns_per_sample_step=60.0,
            _met=[ns <= 60.0],
        )
    )
    times, _ = time_calls(plant_workload, 5 * n_fast, 500)
    records.append(record('plant_step_1khz', times, 20.0))

    print(f'{"kernel path":30s} {"p50 us":>9s} {"p99 us":>9s} {"max us":>9s} {"target":>9s}  met')
    for r in records:
        print(
            f'{r["name"]:30s} {r["p50_us"]:9.1f} {r["p99_us"]:9.1f} {r["max_us"]:9.1f} '
            f'{r["target_us"]:9.0f}  {"yes" if r["met"] else "NO"}'
        )
        if 'ns_per_sample_step' in r:
            print(
                f'{"":30s} CPU per sample-step {r["ns_per_sample_step"]:.1f} ns '
                f'(target {r["target_ns_per_sample_step"]:.0f})'
            )
    if args.json is not None:
        args.json.write_text(json.dumps(records, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
