"""One dynamixel_bridge bus cycle (sync write + read of 4 servos) against its wire time, and
how long the bridge's callbacks hold the executor while its bus thread cycles.

    .venv/bin/python bench/bench_bridge.py [--quick] [--cycles 2000] [--json PATH]

A cycle is exactly what the bridge does every period through
:class:`contiro_drivers.dynamixel_bus_client.DynamixelBusClient`: one Sync Write of the goals
and one read of all present values (2.0: Sync Read of 126..135; 1.0: Bulk Read of 36..41), with
the values decoded to SI. The bus is the emulator (``DynamixelBusEmulator(...,
simulate_wire_time=True)``, servos at 1 Mbps, Return Delay Time 0) on a pty in this process, so
the status packets take their 10 bit/byte wire time; the instruction packets go at pty speed.

Executor hold: the bridge node itself runs in this process (2.0 firmware, position mode, the
same emulator with wire time), its bus thread cycling at 200 Hz; this thread calls the executor
callbacks directly, at random phases of the cycle, and times each call: /servo/command and
/estop (release, i.e. nothing engaged) are what the graph sends, ~/enable_torque(true) stands
for the services (which wait for the bus lock, i.e. for a running cycle to end, and then do
their own bus transaction). That time is what a callback keeps the executor from everything
else.

The wire time of a cycle is every byte of the cycle's packets (facts §1.4/§1.5 formats, see
``wire_bytes_per_cycle``) at 10 bits per byte and 1 Mbps. The ratio cycle/wire says how much
host, SDK and pty overhead sits on top of the physics of the bus; on a real adapter the USB
latency timer (1 ms at best, 16 ms FTDI default) comes on top of this.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from contiro_drivers.dynamixel_bus_client import (
    ControlMode,
    bus_client,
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
        client = bus_client(str(emulator.link_path), BAUD, protocol, IDS)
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


def executor_hold(calls: int) -> dict[str, dict[str, float]]:
    """p50 / p99 / max [us] of each callback's duration while the bus thread cycles."""
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool
    from std_srvs.srv import SetBool

    from contiro_drivers.dynamixel_bridge_node import DynamixelBridgeNode

    config = Path(__file__).resolve().parents[1] / 'config'
    rng = np.random.default_rng(7)
    with tempfile.TemporaryDirectory() as directory:
        bus = DynamixelBus(
            model_number=311, ids=IDS, return_delay_time=0, baud_rate=BAUD_REGISTER[311]
        )
        emulator = DynamixelBusEmulator(
            bus, PtyDevice('dynamixel', directory), simulate_wire_time=True
        ).start()
        args = ['bench_bridge', '--ros-args']
        for name in ('rig.yaml', 'dynamixel_bridge.yaml'):
            args += ['--params-file', str(config / name)]
        args += ['-p', f'dynamixel_bridge:port:={emulator.link_path}']
        rclpy.init(args=args)
        node = DynamixelBridgeNode()
        try:
            command = JointState(name=[f'servo_{k}' for k in range(4)])
            command.position = [0.1, -0.1, 0.05, 0.0]
            release = Bool(data=False)
            callbacks = {
                'servo_command': lambda: node._on_command(command),
                'estop_release': lambda: node._on_estop(release),
                'enable_torque_service': lambda: node._on_enable_torque(
                    SetBool.Request(data=True), SetBool.Response()
                ),
            }
            times: dict[str, list[float]] = {key: [] for key in callbacks}
            for _ in range(calls):
                for key, callback in callbacks.items():
                    time.sleep(float(rng.uniform(0.0, 0.005)))  # a random phase of the cycle
                    t0 = time.perf_counter()
                    callback()
                    times[key].append(time.perf_counter() - t0)
            cycles = node.diag.counters['cycles']
        finally:
            node.shutdown()
            node.destroy_node()
            rclpy.try_shutdown()
            emulator.close()
    assert cycles > 0, 'the bridge never completed a bus cycle'
    out = {}
    for key, values in times.items():
        a = np.asarray(values) * 1e6
        p50, p99 = np.percentile(a, [50.0, 99.0])
        out[key] = {'p50_us': float(p50), 'p99_us': float(p99), 'max_us': float(a.max())}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='200 cycles per case')
    parser.add_argument('--cycles', type=int, default=2000)
    parser.add_argument('--json', type=Path, help='also write the figures to this JSON file')
    args = parser.parse_args()
    cycles = 200 if args.quick else args.cycles
    figures: dict[str, object] = {'cycles': cycles, 'baud': BAUD, 'servos': len(IDS)}
    results: list[dict[str, object]] = []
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
            results.append({'firmware': name, 'model': model, 'mode': mode.value, **r})
            print(
                f'{name:<10} {mode.value:<9} {r["wire_bytes"]:>5.0f} {r["wire_us"]:>8.0f} '
                f'{r["p50_us"]:>8.0f} {r["p99_us"]:>8.0f} {r["max_us"]:>8.0f} '
                f'{r["ratio_p50"]:>8.2f} {r["ratio_p99"]:>8.2f} {r["failures"]:>4.0f} '
                f'{r["max_rate_hz"]:>8.0f}'
            )
    calls = 100 if args.quick else 400
    hold = executor_hold(calls)
    print(f'\nexecutor hold by the bridge callbacks while the bus thread cycles ({calls} calls):')
    print(f'{"callback":<24} {"p50 us":>8} {"p99 us":>8} {"max us":>8}')
    for key, h in hold.items():
        print(f'{key:<24} {h["p50_us"]:>8.0f} {h["p99_us"]:>8.0f} {h["max_us"]:>8.0f}')
    figures['cycle'] = results
    figures['executor_hold'] = hold
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + '\n')


if __name__ == '__main__':
    main()
