"""CPU per message of the three sensor drivers and per cycle of the Dynamixel bridge.

    .venv/bin/python bench/bench_drivers.py [--frames 3000] [--json PATH] [--profile DIR]

Each node runs in this process exactly as in the graph, minus the executor: the sensor drivers'
per-frame path is the one their port-watcher thread runs (``_on_read_timer``: port read, parse,
decode, publish, diagnostics counters, status), fed one valid frame per call from a stand-in
port on ``/dev/null`` (so the link's device-path checks pass); the bridge's is its bus thread's
``_cycle`` + ``_update_status`` (sync write of a command, read of 4 servos, publish) against the
in-process bus emulator without wire time. The figure is the CPU time of the calling thread
(``time.thread_time``) per frame / cycle, so the emulator's thread does not count; the median
of ``--repeats`` blocks of ``--frames`` is reported. Nobody subscribes, so publishing costs the
serialisation and the DDS write, not a delivery.

To compare two versions in one run, run this file with ``PYTHONPATH`` pointing at the other
version's ``src/contiro_*`` directories (they come before the editable installs on sys.path).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import statistics
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.node import Node

CONFIG = Path(__file__).resolve().parents[1] / 'config'


class FakePort:
    """The part of a pyserial port the serial link uses; ``read`` hands out queued bytes."""

    def __init__(self) -> None:
        self._fd = os.open('/dev/null', os.O_RDONLY)
        self.queue: list[bytes] = []
        self.written = bytearray()

    def read(self, size: int = 1) -> bytes:
        return self.queue.pop(0) if self.queue else b''

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def fileno(self) -> int:
        return self._fd

    def close(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        pass


def _connect_fake(node: Any) -> FakePort:
    port = FakePort()
    link = node._link
    if node._watcher is not None:  # no second reader: this bench calls the read path itself
        node._watcher.stop()
        node._watcher = None
    link._factory = lambda _path, _baud: port
    link.path = '/dev/null'
    assert link.open(), link.stats.last_error
    return port


def encoder_frames(count: int) -> list[bytes]:
    from contiro_drivers.board_protocol import TYPE_ENCODERS, encode_frame

    frames = []
    for k in range(count):
        counts = [(100 + 3 * k) % 4096, (2000 - 5 * k) % 4096, (4000 + k) % 4096, (7 * k) % 4096]
        payload = struct.pack('<I4H', 10_000 * k, *counts)
        frames.append(encode_frame(TYPE_ENCODERS, k & 0xFF, payload))
    return frames


def sonar_frames(count: int) -> list[bytes]:
    from contiro_drivers.board_protocol import TYPE_RANGE, encode_frame

    return [
        encode_frame(TYPE_RANGE, k & 0xFF, struct.pack('<IIh', 60_000 * k, 4000 + k % 500, 2012))
        for k in range(count)
    ]


def imu_frames(count: int) -> list[bytes]:
    from contiro_mock_hardware.gy95t_emulator import Gy95tRawSample

    frames = []
    for k in range(count):
        sample = Gy95tRawSample(
            accel=(400 + k % 7, -800, 7900),
            gyro=(120, -240 - k % 5, 60),
            euler=(100, -200, 300),
            mag_cal_level=3,
            temperature=2512,
            mag=(10, 20, 30),
            quaternion=(9000, 1000, -3000, 2000 + k % 3),
        )
        frames.append(sample.frame(40))
    return frames


def measure(step: Callable[[], None], n: int, repeats: int) -> float:
    """Median CPU time of this thread per call of ``step`` [us] over ``repeats`` blocks of n."""
    for _ in range(min(n, 200)):  # warm-up
        step()
    blocks = []
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(n):
            step()
        blocks.append((time.thread_time() - t0) / n * 1e6)
    return statistics.median(blocks)


def bench_driver(
    factory: Callable[[], Node],
    frames: list[bytes],
    n: int,
    repeats: int,
    prepare: Callable[[Any], None] | None = None,
) -> tuple[float, Any, Callable[[], None]]:
    node: Any = factory()
    port = _connect_fake(node)
    if prepare is not None:
        prepare(node)
    stream = iter(frames * (1 + (n * (repeats + 1) + 200) // len(frames)))

    def step() -> None:
        port.queue.append(next(stream))
        node._on_read_timer()

    published = node._diag.counters['published']
    us = measure(step, n, repeats)
    assert node._diag.counters['published'] > published, 'the driver published nothing'
    return us, node, step


def start_bus_emulator() -> Any:
    """The 4 MX-64 (2.0 firmware) on a pty, answering from a thread, without wire time."""
    from contiro_mock_hardware.dynamixel_bus import DynamixelBus, DynamixelBusEmulator
    from contiro_mock_hardware.pty_device import PtyDevice

    directory = tempfile.mkdtemp(prefix='bench-drivers-')
    bus = DynamixelBus(model_number=311, ids=(1, 2, 3, 4), return_delay_time=0, baud_rate=3)
    return DynamixelBusEmulator(bus, PtyDevice('dynamixel', directory)).start()


def bench_bridge(n: int, repeats: int) -> tuple[float, Any, Callable[[], None]]:
    from contiro_drivers.dynamixel_bridge_node import DynamixelBridgeNode

    node: Any = DynamixelBridgeNode()
    node._stop.set()  # this bench runs the cycle itself, on its own thread
    node._thread.join()
    command = np.array([0.1, -0.1, 0.2, 0.0])

    def step() -> None:
        with node._lock:
            node._command = command
            node._command_time_s = time.monotonic()
            node._cycle()
        node._update_status()

    cycles = node.diag.counters['cycles']
    us = measure(step, n, repeats)
    assert node.diag.counters['cycles'] > cycles, 'the bridge cycle read nothing'
    return us, node, step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--frames', type=int, default=3000, help='frames (cycles) per block')
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--json', type=Path, help='also write the figures to this JSON file')
    parser.add_argument('--profile', type=Path, help='write a cProfile of each node here')
    args = parser.parse_args()
    n, repeats = args.frames, args.repeats

    params = ['rig.yaml', 'encoder.yaml', 'hcsr04.yaml', 'gy95t.yaml', 'dynamixel_bridge.yaml']
    ros_args = ['--ros-args']
    for name in params:
        ros_args += ['--params-file', str(CONFIG / name)]
    for node_name in ('encoder', 'hcsr04', 'gy95t'):
        ros_args += ['-p', f'{node_name}:port:=/dev/null', '-p', f'{node_name}:read_on_data:=false']
    emulator = start_bus_emulator()
    ros_args += ['-p', f'dynamixel_bridge:port:={emulator.link_path}']
    rclpy.init(args=['bench', *ros_args])

    from contiro_drivers.encoder_node import EncoderNode
    from contiro_drivers.gy95t_node import Gy95tNode
    from contiro_drivers.hcsr04_node import Hcsr04Node

    def configured(node: Any) -> None:
        node._configured = True  # as after the module's echo of the range command
        node._pending = []

    results: dict[str, float] = {}
    steps: dict[str, Callable[[], None]] = {}
    nodes: list[Any] = []
    for name, factory, frames, prepare in (
        ('encoder', EncoderNode, encoder_frames(1000), None),
        ('hcsr04', Hcsr04Node, sonar_frames(1000), None),
        ('gy95t', Gy95tNode, imu_frames(1000), configured),
    ):
        us, node, step = bench_driver(factory, frames, n, repeats, prepare)
        results[f'{name}_us_per_frame'] = us
        steps[name] = step
        nodes.append(node)
    us, bridge, step = bench_bridge(max(n // 3, 200), repeats)
    results['dynamixel_bridge_us_per_cycle'] = us
    steps['dynamixel_bridge'] = step
    nodes.append(bridge)

    if args.profile is not None:
        args.profile.mkdir(parents=True, exist_ok=True)
        for name, step in steps.items():
            profiler = cProfile.Profile(time.thread_time)
            profiler.enable()
            for _ in range(n):
                step()
            profiler.disable()
            profiler.dump_stats(str(args.profile / f'{name}.prof'))

    print(f'CPU of the calling thread per message, median of {repeats} blocks of {n}:')
    for key, value in results.items():
        print(f'  {key:<32} {value:8.1f} us')
    rates = {'encoder': 100.0, 'hcsr04': 1 / 0.06, 'gy95t': 100.0, 'dynamixel_bridge': 200.0}
    for name, rate in rates.items():
        key = next(k for k in results if k.startswith(name))
        share = results[key] * 1e-6 * rate * 100.0
        results[f'{name}_percent_of_core_at_{rate:.0f}_hz'] = share
        print(f'  {name:<16} at {rate:5.0f} Hz: {share:5.2f} % of a core (this path only)')
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + '\n')
    for node in nodes:
        node.shutdown()
        node.destroy_node()
    emulator.close()
    rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
