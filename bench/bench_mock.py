"""Mock-rig cost: CPU share of a real-time run, and the real-time factor reached flat out.

    .venv/bin/python bench/bench_mock.py [--quick] [--seconds 60] [--json PATH]

Paced run: the plant advances on the node's pacing (``SimPacer``: wall clock x 1, at most
``max_catch_up_s`` per pass, sleeping until the next device I/O point is due) with every emulator
streaming into its pty and a reader draining each port like a driver would; the CPU time of this
process over the wall time is the share of one core the mock needs (target < 50 %; the drain
thread is included), beside the real-time factor the pacer measured and each sensor's frame
rate. Flat-out runs: simulated seconds per wall second, emulators on (serial) and off (plant
only). Every figure for the numpy plant (``compiled_plant=False``) and the compiled one.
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

from contiro_mock_hardware.mock_rig import MockRig, Scenario, SliderObstacle, StaticObstacle
from contiro_mock_hardware.pacing import SimPacer
from contiro_model.rig import load_rig

CPU_TARGET = 0.5  # share of one core, paced with all emulators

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


def paced(seconds: float, compiled: bool) -> dict[str, float]:
    rig = load_rig()
    with tempfile.TemporaryDirectory() as directory:
        mock = MockRig(rig, SCENARIO, serial=True, device_dir=directory, compiled_plant=compiled)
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


def flat_out(seconds: float, serial: bool, compiled: bool) -> float:
    rig = load_rig()
    with tempfile.TemporaryDirectory() as directory:
        mock = MockRig(rig, SCENARIO, serial=serial, device_dir=directory, compiled_plant=compiled)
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
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true', help='10 s paced, 2 s flat out')
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--json', type=Path, help='also write the figures to this JSON file')
    args = parser.parse_args()
    seconds = 10.0 if args.quick else args.seconds
    flat = 2.0 if args.quick else 10.0
    figures: dict[str, object] = {'cpu_share_target': CPU_TARGET, 'paced_seconds': seconds}
    print(f'mock rig, {seconds:.0f} s paced at 1 kHz with all emulators streaming')
    for compiled in (False, True):
        name = 'compiled' if compiled else 'numpy'
        run = paced(seconds, compiled)
        run['flat_out_rtf_emulators_on'] = flat_out(flat, serial=True, compiled=compiled)
        run['flat_out_rtf_plant_only'] = flat_out(flat, serial=False, compiled=compiled)
        figures[name] = run
        print(f'{name} plant')
        print(
            f'  CPU share of one core   {100 * run["cpu_share"]:6.1f} %   '
            f'(target < {100 * CPU_TARGET:.0f} %)'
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
