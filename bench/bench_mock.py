"""Mock-rig cost: plant step cost, CPU share of a real-time run, real-time factor flat out.

    .venv/bin/python bench/bench_mock.py [--quick] [--seconds 60] [--plants numpy,compiled,mujoco]
                                         [--json PATH]
    taskset -c 0 .venv/bin/python bench/bench_mock.py --quick    # every thread on one core

Plant step: the mock's plant (the bench scenario, no emulators) stepped in the 2-step blocks
the mock runs between two servo syncs; wall time per 1 ms step (p50, p99 of the blocks) and
CPU time per step (mean), with the servos off (as the paced run leaves them: it has no bus
host) and holding position. Paced run: the plant advances on the node's pacing (``SimPacer``:
wall clock x 1, at most ``max_catch_up_s`` per pass, sleeping until the next device I/O point is
due) with every emulator streaming into its pty and a reader draining each port like a driver
would; the CPU time of this process over the wall time is the share of one core the mock needs
(the drain thread is included), beside the real-time factor the pacer measured and each
sensor's frame rate. Flat-out runs: simulated seconds per wall second, emulators on (serial)
and off (plant only). Every figure for each plant: the CC plant's numpy oracle (``numpy``),
the compiled CC plant (``compiled``) and the MuJoCo chain (``mujoco``, the node's default
since stop 24). The CPU share includes the drain thread (the drivers' reading, which in the graph
is in the driver processes). The CPU affinity and the load average at the start are printed
with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from contiro_mock_hardware.mock_rig import MockRig, Scenario, SliderObstacle, StaticObstacle
from contiro_mock_hardware.pacing import SimPacer
from contiro_model.rig import load_rig

# share of one core, paced with all emulators: the MuJoCo figure is the target, the CC
# plants keep the bench's original bound
CPU_TARGETS = {'numpy': 0.5, 'compiled': 0.5, 'mujoco': 0.15}
# name: (MockRig physics, compiled_plant)
PLANTS = {'numpy': ('cc', False), 'compiled': ('cc', True), 'mujoco': ('mujoco', True)}
BLOCK_STEPS = 2  # the mock steps the plant between servo syncs, every 2 physics steps

SCENARIO = Scenario(
    static=(StaticObstacle('static_0', 'cylinder', (0.26, 0.0, 0.0), 0.05),),
    sliders=(
        SliderObstacle(
            'slider_0',
            (0.0, 0.0, 0.55),
            (0.0, 1.0, 0.0),
            (-0.25, 0.25),
            0.1,
            'back_and_forth',
            -0.25,
        ),
    ),
)


def drain(paths: list[str], stop: threading.Event, counts: dict[str, int]) -> None:
    """Read every port like a driver: the bytes are counted and dropped."""
    fds = {os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY): p for p in paths}
    try:
        while not stop.is_set():
            ready, _, _ = select.select(list(fds), [], [], 0.01)
            for fd in ready:
                try:
                    counts[fds[fd]] += len(os.read(fd, 65536))
                except BlockingIOError:
                    pass
    finally:
        for fd in fds:
            os.close(fd)


def make_mock(plant: str, serial: bool, directory: str) -> MockRig:
    physics, compiled = PLANTS[plant]
    return MockRig(
        load_rig(),
        SCENARIO,
        serial=serial,
        device_dir=directory,
        compiled_plant=compiled,
        physics=physics,
    )


def step_cost(seconds: float, plant: str, hold: bool) -> dict[str, float]:
    """Wall time per step of ``BLOCK_STEPS``-step blocks (p50, p99) and mean CPU time per step
    [us]; ``hold``: the servos in position mode at 0 rad (the straight pose), else off."""
    with tempfile.TemporaryDirectory() as directory:
        mock = make_mock(plant, serial=False, directory=directory)
        model = mock.plant
        if hold:
            for i in range(4):
                model.set_servo_command(i, 'position', 0.0)
        model.steps(200)  # warm-up: compiled kernels, caches, the servos settled
        blocks = max(1, round(seconds / (BLOCK_STEPS * model.config.dt_s)))
        times = np.empty(blocks)
        cpu0 = time.process_time()
        for k in range(blocks):
            start = time.perf_counter()
            model.steps(BLOCK_STEPS)
            times[k] = time.perf_counter() - start
        cpu = time.process_time() - cpu0
        mock.close()
    per_step_us = 1e6 * times / BLOCK_STEPS
    return {
        'p50_us': float(np.percentile(per_step_us, 50)),
        'p99_us': float(np.percentile(per_step_us, 99)),
        'cpu_mean_us': 1e6 * cpu / (blocks * BLOCK_STEPS),
    }


def paced(seconds: float, plant: str) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as directory:
        mock = make_mock(plant, serial=True, directory=directory)
        assert mock.emulators is not None
        paths = [str(d.link_path) for n, d in mock.emulators.devices.items() if n != 'dynamixel']
        counts = dict.fromkeys(paths, 0)
        stop = threading.Event()
        reader = threading.Thread(target=drain, args=(paths, stop, counts), daemon=True)
        reader.start()
        pacer = SimPacer(time.monotonic, max_step_s=0.05)  # the node's default
        imu0 = mock.emulators.imu_emulator.frames_sent
        cpu0, wall0 = time.process_time(), time.monotonic()
        while time.monotonic() - wall0 < seconds:
            mock.advance_to(pacer.target())
            # as the node: sleep until the next device I/O point on the sim clock
            time.sleep(min(0.02, max(2e-4, pacer.wall_until(mock.next_due_s()))))
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        stop.set()
        reader.join()
        sim = mock.plant.time_s
        out = {
            'cpu_share': cpu / wall,
            'real_time_factor': sim / wall,
            'pacer_dropped_s': pacer.dropped_s,
            'imu_frames_per_sim_s': (mock.emulators.imu_emulator.frames_sent - imu0) / sim,
            'encoder_frames_per_sim_s': mock.emulators.encoder_emulator.frames_sent / sim,
            'sonar_frames_per_sim_s': mock.emulators.sonar_emulator.frames_sent / sim,
        }
        for path, n in counts.items():
            out[f'{os.path.basename(path)}_bytes_per_s'] = n / wall
        mock.close()
    return out


def flat_out(seconds: float, serial: bool, plant: str) -> float:
    with tempfile.TemporaryDirectory() as directory:
        mock = make_mock(plant, serial=serial, directory=directory)
        wall0 = time.monotonic()
        step = 0.002  # serve the emulators every 2 ms of simulated time
        t = 0.0
        while t < seconds:
            t += step
            mock.advance_to(t)
        wall = time.monotonic() - wall0
        mock.close()
    return seconds / wall


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument('--quick', action='store_true', help='10 s paced, 2 s flat out')
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument(
        '--plants', default=','.join(PLANTS), help=f'comma-separated subset of {list(PLANTS)}'
    )
    parser.add_argument('--json', type=Path, help='also write the figures to this JSON file')
    args = parser.parse_args()
    plants = [name.strip() for name in args.plants.split(',') if name.strip()]
    unknown = [name for name in plants if name not in PLANTS]
    if unknown:
        parser.error(f'unknown plants {unknown}; choose from {list(PLANTS)}')
    seconds = 10.0 if args.quick else args.seconds
    flat = 2.0 if args.quick else 10.0
    affinity = sorted(os.sched_getaffinity(0))
    load = os.getloadavg()
    figures: dict[str, object] = {
        'paced_seconds': seconds,
        'step_seconds': flat,
        'cpu_affinity': affinity,
        'load_average_1_5_15_min': list(load),
    }
    print(f'mock rig, {seconds:.0f} s paced at 1 kHz with all emulators streaming')
    print(
        f'CPU affinity {affinity} of {os.cpu_count()} cores, load average '
        f'{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}'
    )
    for name in plants:
        target = CPU_TARGETS[name]
        run: dict[str, float] = {'cpu_share_target': target}
        for hold in (False, True):
            cost = step_cost(flat, name, hold)
            state = 'hold' if hold else 'off'
            for key, value in cost.items():
                run[f'step_servos_{state}_{key}'] = value
        run.update(paced(seconds, name))
        run['flat_out_rtf_emulators_on'] = flat_out(flat, serial=True, plant=name)
        run['flat_out_rtf_plant_only'] = flat_out(flat, serial=False, plant=name)
        figures[name] = run
        print(f'{name} plant')
        for state in ('off', 'hold'):
            print(
                f'  plant step, servos {state:4s} p50 {run[f"step_servos_{state}_p50_us"]:6.1f}'
                f' / p99 {run[f"step_servos_{state}_p99_us"]:6.1f} us wall, CPU mean '
                f'{run[f"step_servos_{state}_cpu_mean_us"]:6.1f} us per 1 ms step '
                f'({BLOCK_STEPS}-step blocks)'
            )
        print(
            f'  CPU share of one core   {100 * run["cpu_share"]:6.1f} %   '
            f'(target < {100 * target:.0f} %)'
        )
        print(
            f'  real-time factor kept   {run["real_time_factor"]:6.3f}   '
            f'(sim time dropped by the pacer {run["pacer_dropped_s"]:.3f} s)'
        )
        print(
            f'  frames per sim second   IMU {run["imu_frames_per_sim_s"]:.1f}, encoders '
            f'{run["encoder_frames_per_sim_s"]:.1f}, sonar {run["sonar_frames_per_sim_s"]:.1f}'
        )
        for key, value in run.items():
            if key.endswith('_bytes_per_s'):
                port = key.removesuffix('_bytes_per_s')
                print(f'  {port:10s} {value:8.0f} B/s read by the drain')
        print(f'  flat out, emulators on  RTF {run["flat_out_rtf_emulators_on"]:6.2f}')
        print(f'  flat out, plant only    RTF {run["flat_out_rtf_plant_only"]:6.2f}')
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + '\n')
        print(f'figures written to {args.json}')


if __name__ == '__main__':
    main()
