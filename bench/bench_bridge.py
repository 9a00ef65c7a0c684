"""One dynamixel_bridge bus cycle (sync write + read of 4 servos) against its wire time.

    .venv/bin/python bench/bench_bridge.py [--quick] [--cycles 2000]

A cycle is exactly what the bridge does every period through
:class:`contiro_drivers.dynamixel_bus_client.DynamixelBusClient`: one Sync Write of the goals
and one read of all present values (2.0: Sync Read of 126..135; 1.0: Bulk Read of 36..41), with
the values decoded to SI. The bus is the emulator (``DynamixelBusEmulator(...,
simulate_wire_time=True)``, servos at 1 Mbps, Return Delay Time 0) on a pty in this process, so
the status packets take their 10 bit/byte wire time; the instruction packets go at pty speed.

The wire time of a cycle is every byte of the cycle's packets (facts §1.4/§1.5 formats, see
``wire_bytes_per_cycle``) at 10 bits per byte and 1 Mbps. The ratio cycle/wire says how much
host, SDK and pty overhead sits on top of the physics of the bus; on a real adapter the USB
latency timer (1 ms at best, 16 ms FTDI default) comes on top of this.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from contiro_drivers.dynamixel_bus_client import (
    ControlMode,
    DynamixelBusClient,
    wire_bytes_per_cycle,
)
from contiro_mock_hardware.dynamixel_bus import DynamixelBus, DynamixelBusEmulator
from contiro_mock_hardware.pty_device import PtyDevice

IDS = (1, 2, 3, 4)
BAUD = 1_000_000
BAUD_REGISTER = {310: 1, 311: 3}  # 1 Mbps in the 1.0 / 2.0 Baud Rate register encodings


def run(model: int, mode: ControlMode, cycles: int) -> dict[str, float]:
    protocol = 2 if model == 311 else 1
    with tempfile.TemporaryDirectory() as directory:
        bus = DynamixelBus(
            model_number=model, ids=IDS, return_delay_time=0, baud_rate=BAUD_REGISTER[model]
        )
        emulator = DynamixelBusEmulator(
            bus, PtyDevice('dynamixel', directory), simulate_wire_time=True
        ).start()
        client = DynamixelBusClient(str(emulator.link_path), BAUD, protocol, IDS)
        try:
            client.connect()
            client.configure_mode(mode)
            for k, servo in enumerate(bus.servos):
                servo.set_measured(position_rad=0.1 * k, velocity_rad_s=-0.2 * k, current_a=0.1)
            goal = np.array([0.2, 0.1, -0.1, 0.0])
            times = np.empty(cycles)
            failures = 0
            for i in range(cycles + 50):
                t0 = time.perf_counter()
                if mode is ControlMode.TORQUE:
                    error = client.write_goal_torque(goal)
                else:
                    error = client.write_goal_position(goal)
                result = client.read_present()
                dt = time.perf_counter() - t0
                if error or not result.ok:
                    failures += 1
                if i >= 50:  # warm-up
                    times[i - 50] = dt
        finally:
            client.close()
            emulator.close()
    wire_bytes = wire_bytes_per_cycle(protocol, len(IDS), mode)
    wire_s = wire_bytes * 10.0 / BAUD
    p50, p99 = np.percentile(times, [50.0, 99.0])
    return {
        'wire_bytes': wire_bytes,
        'wire_us': wire_s * 1e6,
        'p50_us': p50 * 1e6,
        'p99_us': p99 * 1e6,
        'max_us': float(times.max()) * 1e6,
        'ratio_p50': p50 / wire_s,
        'ratio_p99': p99 / wire_s,
        'failures': failures,
        'max_rate_hz': 1.0 / p99,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='200 cycles per case')
    parser.add_argument('--cycles', type=int, default=2000)
    args = parser.parse_args()
    cycles = 200 if args.quick else args.cycles
    print(f'bridge cycle = sync write + read of {len(IDS)} servos at {BAUD} baud, {cycles} cycles')
    header = (
        f'{"firmware":<10} {"mode":<9} {"bytes":>5} {"wire us":>8} {"p50 us":>8} '
        f'{"p99 us":>8} {"max us":>8} {"p50/wire":>8} {"p99/wire":>8} {"fail":>4} '
        f'{"1/p99 Hz":>8}'
    )
    print(header)
    print('-' * len(header))
    for model, name in ((311, 'MX-64 2.0'), (310, 'MX-64 1.0')):
        for mode in (ControlMode.TORQUE, ControlMode.POSITION):
            r = run(model, mode, cycles)
            print(
                f'{name:<10} {mode.value:<9} {r["wire_bytes"]:>5.0f} {r["wire_us"]:>8.0f} '
                f'{r["p50_us"]:>8.0f} {r["p99_us"]:>8.0f} {r["max_us"]:>8.0f} '
                f'{r["ratio_p50"]:>8.2f} {r["ratio_p99"]:>8.2f} {r["failures"]:>4.0f} '
                f'{r["max_rate_hz"]:>8.0f}'
            )


if __name__ == '__main__':
    main()
