"""The bridge's safety guarantees, in this process against the bus emulator on a pty (the real
dynamixel_sdk on the mock bus), for the 2.0 and the 1.0 firmware:

* /estop true: every servo's torque off within one bus cycle (10 ms at 100 Hz) of the message
  (the callback -> the torque-off Sync Write leaving; measured by the node, printed); /estop
  false does not re-arm; ``~/enable_torque`` does, and then only commands received after it act;
* an overload or overheating alarm in a status: torque off on every servo in the cycle of that
  status (the read request it answered -> the torque-off Sync Write <= one cycle), fault
  latched (ERROR), ``~/reset_fault`` refused while the servo is still hot, then clears it;
  commands from before the reset do not act;
* the bus lost mid-run: ERROR, no writes while gone, a reconnect when it is back, and motion only
  on a command received after the reconnect (the command timeout is raised live to 5 s, so the
  last command from before would still be "fresh" by age);
* command timeout: the servos keep the last goal for ``keep_last_goal_s`` (nothing written,
  torque on; commands resuming meanwhile are written at once), then the safe state (torque off /
  hold) within ``command_timeout_s`` + ``keep_last_goal_s`` + one cycle;
* /servo/output_active (received by a subscriber on the topic): ``false`` at start (latched),
  ``true`` only while goals are written with torque on; ``false`` at an /estop, still
  ``false`` after the release and after an enable without a fresh command, ``true`` again
  only with a command received after the enable; ``false`` in the hold safe state and while
  the bus is lost.

The node runs without an executor: the test calls its callbacks as the executor would. The bus
thread runs for real. Time bounds are the guarantees themselves; the other waits are liveness
bounds. On a loaded machine the figures are pessimistic.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from contiro_mock_hardware.dynamixel_bus import DynamixelBus, DynamixelBusEmulator
from contiro_mock_hardware.pty_device import PtyDevice
from contiro_ros_common.diagnostics import ERROR
from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'
CYCLE_RATE_HZ = 100.0
PERIOD_S = 1.0 / CYCLE_RATE_HZ
TIMEOUT_S = 0.1
BUSY_S = 0.004  # a bus transaction the e-stop arrives in (~2x a 4-servo read at 1 Mbps)
GOAL = [0.1, -0.1, 0.05, 0.0]
PROTOCOLS = [pytest.param(311, id='mx64-2.0'), pytest.param(310, id='mx64-1.0')]


@dataclass
class Rig:
    node: Any
    bus: DynamixelBus
    emulator: DynamixelBusEmulator
    streamer: Streamer

    def torque(self) -> list[bool]:
        return [c.torque_enabled for c in self.bus.commands()]

    def all_on(self) -> bool:
        return all(self.torque())

    def all_off(self) -> bool:
        return not any(self.torque())

    def cycles(self) -> int:
        return int(self.node.diag.counters['cycles'])

    def wait_cycles(self, n: int) -> None:
        start = self.cycles()
        assert wait_until(lambda: self.cycles() >= start + n, 10.0), 'bus thread stalled'

    def enable(self) -> Any:
        return self.node._on_enable_torque(SetBool.Request(data=True), SetBool.Response())

    def reset_fault(self) -> Any:
        return self.node._on_reset_fault(Trigger.Request(), Trigger.Response())

    def status(self) -> tuple[bytes, str]:
        self.node._update_status()
        return self.node.diag.level, self.node.diag.message


class Streamer:
    """/servo/command at 100 Hz from a thread, as the controller's timer would send it."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.on = False
        self.last_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        message = JointState(name=[f'servo_{k}' for k in range(4)], position=GOAL)
        while not self._stop.wait(0.01):
            if self.on:
                self.node._on_command(message)
                self.last_s = time.monotonic()

    def stop(self) -> float:
        """Stop streaming; returns when the last command was taken."""
        self.on = False
        time.sleep(0.03)  # a send in progress finishes
        return self.last_s

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


@contextlib.contextmanager
def start_bridge(tmp_path: Path, model: int, **parameters: object) -> Iterator[Rig]:
    from rclpy.signals import SignalHandlerOptions

    from contiro_drivers.dynamixel_bridge_node import DynamixelBridgeNode

    baud_register = 3 if model == 311 else 1  # 1 Mbps in the 2.0 / 1.0 tables
    bus = DynamixelBus(
        model_number=model, ids=(1, 2, 3, 4), return_delay_time=0, baud_rate=baud_register
    )
    emulator = DynamixelBusEmulator(bus, PtyDevice('dynamixel', tmp_path)).start()
    args = ['test', '--ros-args']
    for name in ('rig.yaml', 'dynamixel_bridge.yaml'):
        args += ['--params-file', str(CONFIG / name)]
    values = {
        'port': str(emulator.link_path),
        'protocol': 2 if model == 311 else 1,
        'cycle_rate_hz': CYCLE_RATE_HZ,
        'command_timeout_s': TIMEOUT_S,
        **parameters,
    }
    for key, value in values.items():
        args += ['-p', f'dynamixel_bridge:{key}:={value}']
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    streamer = None
    try:
        node = DynamixelBridgeNode()
        streamer = Streamer(node)
        assert wait_until(lambda: node.diag.counters['cycles'] > 5, 20.0), node.diag.values
        yield Rig(node, bus, emulator, streamer)
    finally:
        if streamer is not None:
            streamer.close()
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
        emulator.close()


@pytest.fixture(params=PROTOCOLS)
def rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Rig]:
    with start_bridge(tmp_path, request.param) as running:
        yield running


def _streaming_with_torque_on(rig: Rig) -> None:
    rig.streamer.on = True
    assert wait_until(rig.all_on, 10.0), (rig.torque(), rig.node.diag.values)


# ------------------------------------------------------------------------------- e-stop
def test_estop_turns_every_servo_off_within_one_cycle_and_release_does_not_rearm(
    rig: Rig,
) -> None:
    node = rig.node
    latencies, confirmed = [], []
    busy_flags = []
    for trial in range(6):
        _streaming_with_torque_on(rig)
        time.sleep(0.0037 * trial)  # land at different phases of the bus cycle
        node._estop_received_s = None
        node.estop_latency_s = None
        busy = trial % 2 == 1
        busy_flags.append(busy)
        if busy:
            # a bus transaction in progress (half a cycle, longer than a 4-servo read at
            # 1 Mbps): the callback cannot write, the bus thread does right after
            holding = threading.Event()

            def transaction(held: threading.Event = holding) -> None:
                with node._lock:  # another thread, as the bus thread is
                    held.set()
                    time.sleep(BUSY_S)

            holder = threading.Thread(target=transaction)
            holder.start()
            assert holding.wait(2.0)
            node._on_estop(Bool(data=True))
            holder.join(2.0)
        else:
            node._on_estop(Bool(data=True))
        assert wait_until(lambda: node.estop_latency_s is not None, 2.0), node.diag.values
        assert wait_until(rig.all_off, 2.0), rig.torque()
        latencies.append(node.estop_latency_s)
        assert wait_until(lambda: node.estop_confirmed_s is not None, 2.0)
        confirmed.append(node.estop_confirmed_s)
        node.estop_confirmed_s = None
        assert node.diag.values['output'] == 'off (estop)'
        # engaged, commands streaming for 10 more cycles: off; an enable is refused
        rig.wait_cycles(10)
        assert rig.all_off()
        reply = rig.enable()
        assert not reply.success and 'e-stop' in reply.message
        # released: still off with commands streaming (no re-arm) ...
        node._on_estop(Bool(data=False))
        rig.wait_cycles(10)
        assert rig.all_off(), 'an /estop release re-armed the output'
        assert node.diag.values['output'] == 'off (disabled)'
        assert rig.status()[1].startswith('torque disabled')
        # ... until an explicit enable; then only commands received after it act
        last = rig.streamer.stop()
        reply = rig.enable()
        assert reply.success, reply.message
        assert node._command_time_s is not None and node._command_time_s <= last
        rig.wait_cycles(5)  # the newest command (from before the enable) is within the timeout
        assert rig.all_off(), 'a command from before the enable acted'
    idle = [v for v, b in zip(latencies, busy_flags, strict=True) if not b]
    busy = [v for v, b in zip(latencies, busy_flags, strict=True) if b]
    print(
        f'\n[estop, protocol {node.client.protocol}.0] /estop callback -> torque-off Sync Write '
        f'sent: bus idle {", ".join(f"{1e3 * v:.2f}" for v in idle)} ms; bus busy for '
        f'{1e3 * BUSY_S:.0f} ms {", ".join(f"{1e3 * v:.2f}" for v in busy)} ms; -> all 4 servos '
        f'confirmed off: max {1e3 * max(confirmed):.2f} ms (cycle {1e3 * PERIOD_S:.0f} ms)'
    )
    assert max(latencies) <= PERIOD_S, f'e-stop took {1e3 * max(latencies):.2f} ms'
    _streaming_with_torque_on(rig)  # an enable with fresh commands re-arms


class OutputListener:
    """/servo/output_active as a subscriber sees it: (receipt time [s, monotonic], value)."""

    def __init__(self) -> None:
        from rclpy.executors import SingleThreadedExecutor

        from contiro_ros_common.qos import qos_for_topic

        self.values: list[tuple[float, bool]] = []
        self.node = rclpy.create_node('output_active_listener')
        self.node.create_subscription(
            Bool, '/servo/output_active', self._on, qos_for_topic('/servo/output_active')
        )
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def _on(self, message: Bool) -> None:
        self.values.append((time.monotonic(), bool(message.data)))

    def last(self) -> bool | None:
        return self.values[-1][1] if self.values else None

    def wait_for(self, value: bool, since: int = 0, timeout_s: float = 5.0) -> float:
        """Receipt time of the first ``value`` at index >= ``since``."""
        found: list[float] = []

        def seen() -> bool:
            found[:] = [t for t, v in self.values[since:] if v is value][:1]
            return bool(found)

        assert wait_until(seen, timeout_s), (value, self.values[since:])
        return found[0]

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self._thread.join(2.0)
        self.node.destroy_node()


@contextlib.contextmanager
def listening() -> Iterator[OutputListener]:
    listener = OutputListener()
    try:
        yield listener
    finally:
        listener.close()


def test_output_active_follows_estop_release_enable_and_fresh_commands(rig: Rig) -> None:
    node = rig.node
    with listening() as out:
        # a late joiner gets the latched start value: nothing written yet
        assert wait_until(lambda: out.last() is not None, 5.0), 'no latched /servo/output_active'
        assert out.values[0][1] is False
        assert len(out.values) == 1
        _streaming_with_torque_on(rig)
        out.wait_for(True)
        assert rig.all_on()
        n = len(out.values)
        estop_s = time.monotonic()
        node._on_estop(Bool(data=True))
        off_s = out.wait_for(False, n) - estop_s
        assert rig.all_off()
        rig.wait_cycles(10)  # engaged, commands streaming
        node._on_estop(Bool(data=False))
        rig.wait_cycles(20)  # released, commands streaming: no re-arm
        assert out.values[n:] and all(v is False for _, v in out.values[n:]), out.values[n:]
        last = rig.streamer.stop()
        assert rig.enable().success
        rig.wait_cycles(10)  # enabled, the newest command from before the enable: still off
        assert all(v is False for _, v in out.values[n:]), out.values[n:]
        assert rig.all_off() and node._command_time_s is not None and node._command_time_s <= last
        m = len(out.values)
        stream_s = time.monotonic()
        rig.streamer.on = True  # fresh commands (the first within one 10 ms stream period)
        on_s = out.wait_for(True, m)
        assert node._command_time_s is not None and node._command_time_s > last
        assert rig.all_on()
        on_latency_s = on_s - stream_s
        # exactly one change each way: the topic carries changes, not a stream
        assert [v for _, v in out.values[n:]] == [False, True], out.values[n:]
    print(
        f'\n[output_active, protocol {node.client.protocol}.0] /estop callback -> false '
        f'received {1e3 * off_s:.1f} ms; after the enable, commands streamed again -> true '
        f'received {1e3 * on_latency_s:.1f} ms (stream period and bus cycle {1e3 * PERIOD_S:.0f} '
        'ms each)'
    )
    # generous liveness bounds (a cycle each plus DDS delivery on a loaded machine); the
    # ordering above is the guarantee
    assert off_s < 0.5 and on_latency_s < 0.5


def test_output_active_is_false_in_hold_and_while_the_bus_is_lost(tmp_path: Path) -> None:
    with start_bridge(tmp_path, 311, safe_state='hold') as rig, listening() as out:
        node = rig.node
        _streaming_with_torque_on(rig)
        out.wait_for(True)
        n = len(out.values)
        rig.streamer.stop()  # command timeout -> hold (torque stays on, not the commands)
        out.wait_for(False, n)
        assert rig.all_on() and node.diag.values['output'] == 'hold (timeout)'
        rig.streamer.on = True
        out.wait_for(True, n + 1)
        m = len(out.values)
        rig.emulator.unplug()
        out.wait_for(False, m)
        assert wait_until(lambda: not node.output.connected, 5.0)
        rig.emulator.replug()
        assert wait_until(lambda: node.output.connected, 5.0), node.diag.values
        out.wait_for(True, m + 1)  # the stream is fresh: active again after the reconnect
        assert [v for _, v in out.values[m:]] == [False, True], out.values[m:]


# ------------------------------------------------------------------------------- alarms
def _overheat(rig: Rig, dxl_id: int, temperature_c: float) -> None:
    """The servo's thermometer reads ``temperature_c`` (the emulator's limit check trips the
    overheating alarm above the Temperature Limit, 80 degC by default)."""
    servo = rig.bus.servo_by_id(dxl_id)
    servo.set_measured(position_rad=0.0, temperature_c=temperature_c)


@pytest.mark.parametrize('kind', ['overload', 'overheating'])
def test_an_alarm_turns_every_servo_off_in_its_cycle_and_latches(rig: Rig, kind: str) -> None:
    node = rig.node
    _streaming_with_torque_on(rig)
    injected = time.monotonic()
    if kind == 'overload':
        rig.bus.inject_hardware_error(2, 'overload')
    else:
        _overheat(rig, 2, 90.0)
    assert wait_until(rig.all_off, 2.0, poll_s=0.0005), rig.torque()
    all_off_s = time.monotonic() - injected
    assert wait_until(lambda: node.fault_latency_s is not None, 2.0), node.diag.values
    print(
        f'\n[alarm {kind}, protocol {node.client.protocol}.0] read request answered with the '
        f'alarm -> torque-off Sync Write: {1e3 * node.fault_latency_s:.2f} ms; injection -> all 4 '
        f'servos off (seen by polling): {1e3 * all_off_s:.1f} ms (cycle {1e3 * PERIOD_S:.0f} ms)'
    )
    assert node.fault_latency_s <= PERIOD_S
    level, message = rig.status()
    assert level == ERROR and 'fault latched' in message
    assert node.diag.values['fault_latched'] == 'true'
    assert kind in node.diag.last_error or 'overheat' in node.diag.last_error
    rig.wait_cycles(10)  # commands keep streaming: latched
    assert rig.all_off()
    assert not rig.enable().success
    if kind == 'overheating':
        reply = rig.reset_fault()
        assert not reply.success and 'overheating persists' in reply.message, reply.message
        assert node.diag.values['fault_latched'] == 'true'
        rig.wait_cycles(5)
        assert rig.all_off()
        _overheat(rig, 2, 40.0)  # cooled down
    last = rig.streamer.stop()
    reply = rig.reset_fault()
    assert reply.success, reply.message
    assert node.diag.values['fault_latched'] == 'false'
    assert node._command_time_s is not None and node._command_time_s <= last
    rig.wait_cycles(5)
    assert rig.all_off(), 'a command from before the reset acted'
    _streaming_with_torque_on(rig)
    assert rig.status()[0] != ERROR


# ------------------------------------------------------------------------------- bus loss
def test_bus_loss_stops_writes_and_only_a_fresh_command_resumes(tmp_path: Path) -> None:
    with start_bridge(tmp_path, 311) as rig:
        node = rig.node
        # a long timeout (live): by age alone the last command from before the loss would
        # still count after the reconnect
        result = node.set_parameters([Parameter('command_timeout_s', value=5.0)])[0]
        assert result.successful, result.reason
        assert node.output.command_timeout_s == 5.0
        _streaming_with_torque_on(rig)
        writes_while_gone: list[str] = []
        for name in ('write_goal_position', 'write_goal_torque', 'set_torque', 'torque_off_now'):
            _spy(node.client, name, lambda n=name: node.output.connected, writes_while_gone)
        rig.streamer.stop()
        unplugged = time.monotonic()
        rig.emulator.unplug()
        assert wait_until(lambda: not node.output.connected, 5.0), node.diag.values
        lost_s = time.monotonic() - unplugged
        level, message = rig.status()
        assert level == ERROR and 'disconnected' in message, message
        time.sleep(0.5)  # reconnect attempts meanwhile (every reconnect_period_s)
        assert writes_while_gone == [], writes_while_gone
        replugged = time.monotonic()
        rig.emulator.replug()
        assert wait_until(lambda: node.output.connected, 5.0), node.diag.values
        back_s = time.monotonic() - replugged
        rig.wait_cycles(10)
        assert rig.all_off(), 'the last command from before the loss acted after the reconnect'
        assert node.diag.values['output'] == 'off (safe (no command))'
        rig.streamer.on = True
        assert wait_until(rig.all_on, 5.0), 'a fresh command after the reconnect moves again'
        print(
            f'\n[bus loss] unplug -> disconnected (ERROR): {lost_s:.3f} s '
            f'(bus_error_tolerance_s {node.budget.tolerance_s} s); replug -> reconnected: '
            f'{back_s:.3f} s (reconnect_period_s {node.reconnect_period_s} s)'
        )


def _spy(client: Any, name: str, connected: Callable[[], bool], calls: list[str]) -> None:
    original = getattr(client, name)

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        if not connected():
            calls.append(name)
        return original(*args, **kwargs)

    setattr(client, name, wrapped)


# ------------------------------------------------------------------------------- timeout
KEEP_S = 0.3


def _count_goal_writes(node: Any) -> list[int]:
    """Count the node's goal-position writes (the counter is the list's one element)."""
    count = [0]
    original = node.client.write_goal_position

    def counted(*args: Any, **kwargs: Any) -> Any:
        count[0] += 1
        return original(*args, **kwargs)

    node.client.write_goal_position = counted
    return count


@pytest.mark.parametrize(
    ('safe_state', 'keep_s'),
    [('torque_off', 0.0), ('hold', 0.0), ('torque_off', KEEP_S), ('hold', KEEP_S)],
)
def test_command_timeout_reaches_the_safe_state_within_timeout_plus_one_cycle(
    tmp_path: Path, safe_state: str, keep_s: float
) -> None:
    """No command for command_timeout_s: with keep_last_goal_s the servos first keep the last
    goal that long (nothing written, torque on, /servo/output_active still true), then the
    safe state, within command_timeout_s + keep_last_goal_s + one cycle."""
    with start_bridge(tmp_path, 311, safe_state=safe_state, keep_last_goal_s=keep_s) as rig:
        node = rig.node
        writes = _count_goal_writes(node)
        figures = []
        for _ in range(3):
            _streaming_with_torque_on(rig)
            rig.wait_cycles(5)
            node.timeout_latency_s = None
            last_s = rig.streamer.stop()
            if keep_s:
                time.sleep(max(last_s + TIMEOUT_S + 0.3 * keep_s - time.monotonic(), 0.0))
                before = writes[0]
                time.sleep(0.4 * keep_s)
                assert writes[0] == before, 'a goal was written in the keep stage'
                assert rig.all_on() and node._active, node.diag.values
                assert node.diag.values['output'].startswith('keeping the last goal')
            assert wait_until(lambda: node.timeout_latency_s is not None, 2.0), node.diag.values
            figures.append(node.timeout_latency_s)
            if safe_state == 'torque_off':
                assert wait_until(rig.all_off, 2.0)
                assert node.diag.values['output'] == 'off (safe (timeout))'
            else:
                assert rig.all_on(), 'hold keeps the torque on'
                assert node.diag.values['output'] == 'hold (timeout)'
                goals = [c.goal_position_rad for c in rig.bus.commands()]
                assert all(abs(g) < 0.2 for g in goals)  # the present angle, not a jump
        print(
            f'\n[timeout {safe_state}, keep {keep_s} s] newest command -> safe-state write: '
            f'{", ".join(f"{1e3 * v:.1f}" for v in figures)} ms (command_timeout_s '
            f'{1e3 * TIMEOUT_S:.0f} ms + keep {1e3 * keep_s:.0f} ms + one cycle '
            f'{1e3 * PERIOD_S:.0f} ms)'
        )
        assert max(figures) <= TIMEOUT_S + keep_s + PERIOD_S
        assert min(figures) > TIMEOUT_S + keep_s
        if keep_s:
            assert node.diag.counters['command_gaps_kept'] == 3


def test_commands_resuming_in_the_keep_stage_are_written_with_the_torque_never_off(
    tmp_path: Path,
) -> None:
    """A stall shorter than command_timeout_s + keep_last_goal_s: the servos keep the goal and
    the resumed commands are written at once, torque on throughout (sampled every 2 ms)."""
    with start_bridge(tmp_path, 311, keep_last_goal_s=KEEP_S) as rig:
        node = rig.node
        writes = _count_goal_writes(node)
        _streaming_with_torque_on(rig)
        rig.wait_cycles(5)
        off_seen = []
        watching = threading.Event()

        def watch() -> None:
            while not watching.is_set():
                if not rig.all_on():
                    off_seen.append(time.monotonic())
                time.sleep(0.002)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            last_s = rig.streamer.stop()
            time.sleep(max(last_s + TIMEOUT_S + 0.5 * KEEP_S - time.monotonic(), 0.0))
            assert node.diag.values['output'].startswith('keeping the last goal')
            before = writes[0]
            rig.streamer.on = True
            assert wait_until(lambda: writes[0] >= before + 5, 2.0), node.diag.values
            assert node.diag.values['output'] == 'active'
        finally:
            watching.set()
            watcher.join(1.0)
        assert not off_seen, f'torque went off {len(off_seen)} times'
        assert node.timeout_latency_s is None, 'the safe state was entered'
        assert node.diag.counters['command_gaps_kept'] == 1


# ------------------------------------------------------------------------------- garbage
GARBAGE_S = 3.0
BUS_RATE_B_S = 1_000_000 // 10  # 1 Mbps, 10 bits a byte


@pytest.mark.parametrize('model', PROTOCOLS)
def test_a_bus_answering_garbage_is_survived_and_left_cleanly(tmp_path: Path, model: int) -> None:
    """The servos stop answering and the wire carries random bytes at 1 Mbps (answers to every
    request included) for a few seconds: the bus thread keeps running, nothing non-finite is
    published, the bus is reported lost; once the servos answer again the bridge reconnects
    and moves again only on a fresh command."""
    with start_bridge(tmp_path, model) as rig:
        node = rig.node
        published: list[list[float]] = []
        original = node.pub_states.publish

        def record(message: JointState) -> None:
            published.append([*message.position, *message.velocity, *message.effort])
            original(message)

        node.pub_states.publish = record
        crashes: list[str] = []
        report = node.diag.error

        def watch(message: str) -> None:
            if message.startswith('cycle:'):
                crashes.append(message)
            report(message)

        node.diag.error = watch
        _streaming_with_torque_on(rig)
        rig.emulator.stop()  # the servos fall silent; the pty stays plugged
        device = rig.emulator.device
        rng = np.random.default_rng(21)
        before = len(published)
        t0 = time.monotonic()
        sent = 0
        while (elapsed := time.monotonic() - t0) < GARBAGE_S:
            device.read(0.0)  # requests are answered with noise only
            due = int(elapsed * BUS_RATE_B_S) - sent
            if due > 0:
                sent += device.write(rng.integers(0, 256, due, dtype=np.uint8).tobytes())
            time.sleep(0.002)
        rate = sent / (time.monotonic() - t0)
        during = len(published) - before
        assert node._thread.is_alive(), 'the bus thread died'
        assert crashes == [], crashes
        lost = not node.output.connected or node.diag.counters['disconnects'] > 0
        assert lost, node.diag.values
        rig.streamer.stop()
        rig.emulator.start()
        assert wait_until(lambda: node.output.connected, 10.0), node.diag.values
        if node._fault:  # a random 1.0 status (8-bit checksum) may carry alarm bits
            assert rig.reset_fault().success
        rig.wait_cycles(10)
        assert rig.all_off(), 'a command from before the garbage acted after the reconnect'
        _streaming_with_torque_on(rig)
        finite = all(math.isfinite(v) for row in published for v in row)
        print(
            f'\n[garbage bus, protocol {node.client.protocol}.0] {sent} random bytes in '
            f'{GARBAGE_S:.0f} s ({rate / 1e3:.0f} kB/s): bus thread alive, '
            f'{node.diag.counters["disconnects"]} disconnect(s), '
            f'{node.diag.counters["reconnects"]} reconnect(s), {during} joint states '
            f'published during the garbage, {len(published)} in all, all finite: {finite}'
        )
        assert finite
        assert rate > 0.5 * BUS_RATE_B_S
