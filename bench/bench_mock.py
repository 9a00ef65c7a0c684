"""Mock-rig cost: CPU share of a real-time run, and the real-time factor reached flat out.

    .venv/bin/python bench/bench_mock.py [--quick] [--seconds 60]

Paced run: the plant advances with the wall clock (1 kHz steps) with every emulator streaming
into its pty and a reader draining each port like a driver would; the CPU time of this process
over the wall time is the share of one core the mock needs (target < 50 %). Flat-out runs:
simulated seconds per wall second, emulators on (serial) and off (plant only).
"""

from __future__ import annotations

import argparse
import os
import select
import tempfile
import threading
import time

from contiro_mock_hardware.mock_rig import MockRig, Scenario, SliderObstacle, StaticObstacle
from contiro_model.rig import load_rig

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


def paced(seconds: float) -> tuple[float, float, dict[str, int]]:
    rig = load_rig()
    with tempfile.TemporaryDirectory() as directory:
        mock = MockRig(rig, SCENARIO, serial=True, device_dir=directory)
        paths = [str(d.link_path) for n, d in mock.emulators.devices.items() if n != 'dynamixel']
        counts = dict.fromkeys(paths, 0)
        stop = threading.Event()
        reader = threading.Thread(target=drain, args=(paths, stop, counts), daemon=True)
        reader.start()
        cpu0, wall0 = time.process_time(), time.monotonic()
        while (now := time.monotonic() - wall0) < seconds:
            mock.advance_to(now)
            time.sleep(0.0005)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        stop.set()
        reader.join()
        mock.close()
    return cpu / wall, mock.plant.time_s / wall, counts


def flat_out(seconds: float, serial: bool) -> float:
    rig = load_rig()
    with tempfile.TemporaryDirectory() as directory:
        mock = MockRig(rig, SCENARIO, serial=serial, device_dir=directory)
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
    args = parser.parse_args()
    seconds = 10.0 if args.quick else args.seconds
    share, rtf, counts = paced(seconds)
    on = flat_out(2.0 if args.quick else 10.0, serial=True)
    off = flat_out(2.0 if args.quick else 10.0, serial=False)
    print(f'mock rig, {seconds:.0f} s paced at 1 kHz with all emulators streaming')
    print(f'  CPU share of one core   {100 * share:6.1f} %   (target < 50 %)')
    print(f'  real-time factor kept   {rtf:6.3f}')
    for path, n in counts.items():
        print(f'  {os.path.basename(path):10s} {n / seconds:8.0f} B/s read by the drain')
    print('flat out (no pacing)')
    print(f'  emulators on            RTF {on:6.2f}')
    print(f'  emulators off (plant)   RTF {off:6.2f}')


if __name__ == '__main__':
    main()
