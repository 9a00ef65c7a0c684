"""The bridge's topic callbacks never wait for the bus: they run to the end while another
thread holds the bus lock (as the bus thread does for a whole cycle), and an /estop still
turns the torque off, through the bus thread, as soon as the bus is free; its release does not
re-arm (only ~/enable_torque does).

The node runs in this process (its own rclpy context, no executor: the callbacks are called
directly) against the bus emulator on a pty. "Runs to the end while the lock is held" is
checked with a worker thread that must finish before the lock is released; the only
timeouts are generous liveness bounds (a callback that waits for the lock never finishes
while it is held).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from contiro_mock_hardware.dynamixel_bus import DynamixelBus, DynamixelBusEmulator
from contiro_mock_hardware.pty_device import PtyDevice
from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'


@pytest.fixture
def bridge(tmp_path: Path) -> Iterator[tuple[Any, DynamixelBus]]:
    from rclpy.signals import SignalHandlerOptions

    from contiro_drivers.dynamixel_bridge_node import DynamixelBridgeNode

    bus = DynamixelBus(model_number=311, ids=(1, 2, 3, 4), return_delay_time=0, baud_rate=3)
    emulator = DynamixelBusEmulator(bus, PtyDevice('dynamixel', tmp_path)).start()
    args = ['test', '--ros-args']
    for name in ('rig.yaml', 'dynamixel_bridge.yaml'):
        args += ['--params-file', str(CONFIG / name)]
    args += ['-p', f'dynamixel_bridge:port:={emulator.link_path}']
    # The default context (the node knows no other), without rclpy's signal handlers.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = DynamixelBridgeNode()
        yield node, bus
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
        emulator.close()


def _finishes_while_bus_locked(node: Any, callback: Callable[[], object]) -> bool:
    """Hold the bus lock in this thread; True if ``callback`` completes in a worker meanwhile."""
    done = threading.Event()
    worker = threading.Thread(target=lambda: (callback(), done.set()), daemon=True)
    with node._lock:
        worker.start()
        finished = done.wait(timeout=10.0)
    worker.join(timeout=10.0)
    return finished


def _command(position: list[float]) -> JointState:
    message = JointState(name=[f'servo_{k}' for k in range(4)])
    message.position = position
    return message


def test_a_command_is_taken_while_the_bus_is_busy(bridge: tuple[Any, DynamixelBus]) -> None:
    node, _bus = bridge
    before = node.diag.counters['commands']
    assert _finishes_while_bus_locked(node, lambda: node._on_command(_command([0.1, 0, 0, 0])))
    assert node.diag.counters['commands'] == before + 1
    assert node._command is not None and float(node._command[0]) == pytest.approx(0.1)


def test_estop_returns_at_once_and_the_bus_thread_turns_torque_off(
    bridge: tuple[Any, DynamixelBus],
) -> None:
    node, bus = bridge

    def stream_until(predicate: Callable[[], bool]) -> bool:
        def step() -> bool:
            node._on_command(_command([0.1, -0.1, 0.05, 0.0]))
            return predicate()

        return wait_until(step, timeout_s=20.0, poll_s=0.01)

    def torque_on() -> bool:
        return all(c.torque_enabled for c in bus.commands())

    def torque_off() -> bool:
        return not any(c.torque_enabled for c in bus.commands())

    assert stream_until(torque_on), node.diag.values
    assert _finishes_while_bus_locked(node, lambda: node._on_estop(Bool(data=True)))
    assert node.output.estop and not node.output.enabled
    # the flag is all the callback did: the bus thread turns the torque off once it may
    assert wait_until(torque_off, timeout_s=10.0)
    assert node.diag.values['output'] == 'off (estop)'
    # commands keep arriving over 20 more bus cycles: the torque stays off until the release
    cycles = node.diag.counters['cycles']
    assert stream_until(lambda: node.diag.counters['cycles'] >= cycles + 20)
    assert torque_off()
    # the release does not re-arm: 20 more cycles of commands, torque still off
    node._on_estop(Bool(data=False))
    cycles = node.diag.counters['cycles']
    assert stream_until(lambda: node.diag.counters['cycles'] >= cycles + 20)
    assert torque_off()
    assert node.diag.values['output'] == 'off (disabled)'
    reply = node._on_enable_torque(SetBool.Request(data=True), SetBool.Response())
    assert reply.success, reply.message
    assert stream_until(torque_on), node.diag.values


def test_a_command_not_newer_than_the_one_held_is_dropped(
    bridge: tuple[Any, DynamixelBus],
) -> None:
    """A late copy of an older /servo/command (the flood case) neither replaces the held goal
    nor refreshes the command timeout; unstamped commands are all taken."""
    node, _bus = bridge

    def stamped(position: list[float], t_s: float) -> JointState:
        message = _command(position)
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(
            round(t_s * 1e9), 1_000_000_000
        )
        return message

    node._on_command(stamped([0.2, 0.0, 0.0, 0.0], 100.0))
    taken_at = node._command_time_s
    node._on_command(stamped([0.1, 0.0, 0.0, 0.0], 99.99))  # overtaken in delivery
    node._on_command(stamped([0.1, 0.0, 0.0, 0.0], 100.0))  # a duplicate
    assert node._command[0] == pytest.approx(0.2)
    assert node._command_time_s == taken_at
    assert node.diag.counters['commands_not_newer'] == 2
    node._on_command(_command([0.05, 0.0, 0.0, 0.0]))
    assert node._command[0] == pytest.approx(0.05)
