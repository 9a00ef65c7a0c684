"""dynamixel_bridge against mock_hardware_node (serial interface), both as real processes, for
the 2.0 (311) and 1.0 (310) firmware: joint states vs the mock's truth, torque commands moving
the simulated arm, rejected commands, command timeout, /estop (its release does not re-arm:
~/enable_torque does), a latched overload cleared by ~/reset_fault, unplug/replug without a
restart, and torque off on SIGINT (read back from the emulated servos with the SDK after the
bridge exited).

Everything waits on conditions with timeouts. The only time bounds are the driver contract's
(fault on /diagnostics within 0.5 s of the unplug, data again within 1 s of the replug) and a
loose check that /servo/joint_states comes at the cycle rate (never faster, not far slower).
"""

from __future__ import annotations

import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import SetBool, Trigger

from contiro_drivers.dynamixel_bus_client import bus_client
from contiro_mock_hardware.plant import PlantConfig
from contiro_model import cables
from contiro_model.rig import load_rig
from contiro_ros_common.process import wait_until

pytestmark = pytest.mark.ros

CONFIG = Path(__file__).resolve().parents[2] / 'config'
MOCK_PARAMS = (CONFIG / 'rig.yaml', CONFIG / 'mock_hardware.yaml')
BRIDGE_PARAMS = (CONFIG / 'rig.yaml', CONFIG / 'dynamixel_bridge.yaml')
RIG = load_rig()
PLANT = PlantConfig.from_rig(RIG)
JOINTS = ['servo_0', 'servo_1', 'servo_2', 'servo_3']
CYCLE_RATE_HZ = 200.0
BEND = [1.0, 0.2, 0.2, 0.2]  # pull cable 0: the arm bends toward +x (contract signs)
BALANCED = [0.3, 0.3, 0.3, 0.3]
COMMAND_TIMEOUT_S = 0.25


class Graph:
    """Probe-side view of the mock + bridge graph."""

    def __init__(self, probe: Any) -> None:
        self.probe = probe
        self.states = probe.record('/servo/joint_states', JointState)
        self.arm = probe.record('/mock/arm_state', JointState)
        self.tensions = probe.record('/mock/cable_tensions', JointState)
        self.diagnostics = probe.record('/diagnostics', DiagnosticArray)
        self.output_active = probe.record('/servo/output_active', Bool)  # latched
        self.command = probe.publisher('/servo/command', JointState)
        self.estop = probe.publisher('/estop', Bool)
        self.fault = probe.publisher('/mock/fault', String)
        self._streaming: list[float] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._stream, daemon=True)
        self._thread.start()

    # commands at 50 Hz from a thread, like a controller
    def _stream(self) -> None:
        while not self._stop.wait(0.02):
            effort = self._streaming
            if effort is not None:
                self.command.publish(JointState(name=JOINTS, effort=effort))

    def stream(self, effort: list[float] | None) -> None:
        self._streaming = effort

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def bridge_status(self) -> tuple[int, str, dict[str, str], float] | None:
        messages, times = self.diagnostics.snapshot()
        for message, t in zip(reversed(messages), reversed(times), strict=True):
            for status in message.status:
                if 'dynamixel_bridge' in status.name:
                    values = {kv.key: kv.value for kv in status.values}
                    return status.level[0], status.message, values, t
        return None

    def value(self, key: str) -> str:
        status = self.bridge_status()
        return '' if status is None else status[2].get(key, '')

    def counter(self, key: str) -> int:
        text = self.value(key)
        return int(text) if text else -1

    def bend_x(self) -> float:
        last = self.arm.last()
        return math.nan if last is None else float(last.position[0])

    def bend(self) -> float:
        last = self.arm.last()
        return math.nan if last is None else float(np.hypot(*last.position[:2]))

    def settled(self) -> bool:
        last = self.arm.last()
        return last is not None and float(np.hypot(*last.velocity[:2])) < 0.005

    def truth_servo_angles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(measured servo angles, the mock's true angles, which cables are taut).

        The mock's cable model: tension T = k_c (r_p q + dl(u) + e0) while taut, so at rest
        q = (T / k_c - e0 - dl(u)) / r_p from the true bending and tensions (/mock/...)."""
        u = np.asarray(self.arm.last().position[:2])
        tension = np.asarray(self.tensions.last().effort)
        dl = cables.cable_length_changes(u, RIG)
        truth = (tension / RIG.cable_stiffness_n_per_m - PLANT.zero_stretch_m - dl) / (
            RIG.pulley_radius_m
        )
        return np.asarray(self.states.last().position), truth, tension > 1.0

    def call(self, service_type: Any, name: str, request: Any) -> Any:
        client = self.probe.node.create_client(service_type, name)
        assert client.wait_for_service(timeout_sec=10.0), f'{name} not offered'
        future = client.call_async(request)
        assert wait_until(future.done, 15.0), f'{name} did not answer'
        return future.result()


def start(
    launcher: Any, tmp_path: Path, model: int, **bridge_parameters: object
) -> tuple[Any, Any, Path]:
    device_dir = tmp_path / 'dev'
    mock = launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        MOCK_PARAMS,
        {
            'interface': 'serial',
            'device_dir': str(device_dir),
            'dynamixel_model': model,
            'camera_rate_hz': 0.0,
            'physics': 'cc',  # a rigid CC arm: the servo path alone is under test
            'flex_mode': False,
        },
    )
    port = device_dir / 'dynamixel'
    assert wait_until(port.exists, 30.0), mock.output()
    bridge = launcher.start(
        'dynamixel_bridge',
        'dynamixel_bridge',
        BRIDGE_PARAMS,
        {
            'port': str(port),
            'protocol': 2 if model == 311 else 1,
            # this scenario commands efforts (rig.yaml: position); the one value the
            # controller reads too, so the bridge has no mode of its own
            'rig.servo_actuation': 'torque',
            'cycle_rate_hz': CYCLE_RATE_HZ,
            # the probe streams at 50 Hz from a loaded test machine: some slack over 0.1 s
            'command_timeout_s': COMMAND_TIMEOUT_S,
        }
        | bridge_parameters,
    )
    return mock, bridge, port


def test_the_bridge_is_a_managed_node(launcher: Any, probe: Any, tmp_path: Path) -> None:
    """``autostart: false``: unconfigured the bus stays closed and enabling is refused;
    configured the servos are read (joint states) but commands do not drive them; activated
    they do; deactivated the torque goes off; cleaned up the bus closes."""
    from contiro_ros_common.lifecycle import change_state, get_state

    graph = Graph(probe)
    try:
        _mock, bridge, _port = start(launcher, tmp_path, 311, autostart=False)
        assert wait_until(lambda: graph.value('lifecycle') == 'unconfigured', 30.0), bridge.output()
        assert get_state(probe.node, 'dynamixel_bridge') == 'unconfigured'
        assert graph.value('connection') == 'closed (unconfigured)'
        refused = graph.call(SetBool, '/dynamixel_bridge/enable_torque', SetBool.Request(data=True))
        assert not refused.success and 'activate' in refused.message, refused.message
        time.sleep(0.5)
        assert graph.states.count() == 0, 'unconfigured: the bus is not read'

        assert change_state(probe.node, 'dynamixel_bridge', 'configure')
        assert wait_until(lambda: graph.states.count() > 50, 10.0), 'configured: servos read'
        assert graph.value('connection') == 'connected'
        graph.stream(BEND)
        time.sleep(1.0)
        assert graph.bend() < 0.02, f'inactive, a command moved the arm ({graph.bend():.3f})'
        assert graph.value('torque') == 'off'
        assert graph.output_active.last().data is False

        assert change_state(probe.node, 'dynamixel_bridge', 'activate')
        assert wait_until(lambda: graph.bend_x() > 0.05, 20.0), 'active, commands drive it'
        assert wait_until(lambda: graph.output_active.last().data is True, 5.0)

        assert change_state(probe.node, 'dynamixel_bridge', 'deactivate')
        assert wait_until(lambda: graph.value('torque') == 'off', 5.0), graph.bridge_status()
        assert wait_until(lambda: graph.output_active.last().data is False, 5.0)
        assert wait_until(lambda: graph.bend() < 0.02, 20.0), 'torque off: the arm goes limp'
        assert graph.value('lifecycle') == 'inactive'

        assert change_state(probe.node, 'dynamixel_bridge', 'cleanup')
        t_clean = time.monotonic()
        assert get_state(probe.node, 'dynamixel_bridge') == 'unconfigured'
        time.sleep(0.5)
        _, times = graph.states.snapshot()
        assert not [t for t in times if t > t_clean + 0.1], 'cleaned up: the bus is closed'
        graph.stream(None)
        assert bridge.stop() == 0
    finally:
        graph.close()


@pytest.mark.parametrize('model', [311, 310], ids=['mx64-2.0', 'mx64-1.0'])
def test_bridge_against_the_mock(launcher: Any, probe: Any, tmp_path: Path, model: int) -> None:
    graph = Graph(probe)
    try:
        _scenario(graph, launcher, tmp_path, model)
    finally:
        graph.close()


def _scenario(graph: Graph, launcher: Any, tmp_path: Path, model: int) -> None:
    mock, bridge, port = start(launcher, tmp_path, model)
    protocol = 2 if model == 311 else 1

    # --- joint states at the cycle rate, matching the mock's truth ---------------------------
    assert wait_until(lambda: graph.states.count() > 300 and graph.arm.count() > 10, 40.0), (
        bridge.output()
    )
    assert wait_until(lambda: graph.value('connection') == 'connected', 10.0)
    assert graph.value('models') == ', '.join(f'{i}:{model}' for i in RIG.servo_ids)
    assert graph.value('latency_timer').startswith('not applicable')
    assert graph.value('return_delay_time') == '1:0, 2:0, 3:0, 4:0'
    _, times = graph.states.snapshot()
    rate = (len(times[-200:]) - 1) / (times[-1] - times[-200])
    # never faster than the cycle; the lower bound only catches a stalled loop (the mock's
    # emulator shares a loaded machine with other test processes)
    assert 0.2 * CYCLE_RATE_HZ < rate < 1.1 * CYCLE_RATE_HZ, f'rate {rate:.1f} Hz'
    cycles_before = graph.counter('cycles')
    assert wait_until(lambda: graph.counter('cycles') > cycles_before, 5.0)
    assert graph.counter('joint_states') == graph.counter('cycles'), 'one message per good read'
    message = graph.states.last()
    assert list(message.name) == JOINTS
    assert len(message.position) == len(message.velocity) == len(message.effort) == 4
    assert wait_until(graph.settled, 10.0)
    position, truth, taut = graph.truth_servo_angles()
    assert np.all(np.abs(position - truth) < 0.02), f'servo {position} vs truth {truth}'
    assert all(abs(e) < 0.05 for e in message.effort), 'no command yet: torque off'
    # the latched output state: false, nothing written yet
    assert wait_until(lambda: graph.output_active.count() > 0, 10.0), 'no /servo/output_active'
    assert [m.data for m in graph.output_active.snapshot()[0]] == [False]

    # --- invalid commands are rejected and never reach the bus -------------------------------
    graph.stream(BALANCED)  # valid and balanced: the arm stays straight
    assert wait_until(lambda: graph.value('output') == 'active', 10.0)
    assert wait_until(lambda: graph.output_active.last().data is True, 5.0)
    rejected0 = graph.counter('commands_rejected')
    bend0 = graph.bend()
    invalid = [
        JointState(name=JOINTS, effort=[math.nan, 0.0, 0.0, 0.0]),
        JointState(name=JOINTS, effort=[3.0 * RIG.servo_torque_limit_nm, 0.0, 0.0, 0.0]),
        JointState(name=[*JOINTS[:3], 'servo_9'], effort=[5.0, 0.0, 0.0, 0.0]),
        JointState(name=JOINTS, position=[0.5, 0.0, 0.0, 0.0]),  # torque mode needs effort
    ]
    for bad in invalid * 3:  # /servo/command keeps only the newest: one at a time
        target = graph.counter('commands_rejected') + 1
        assert wait_until(
            lambda bad=bad, target=target: _publish_until(graph, bad, 'commands_rejected', target),
            10.0,
        ), f'not rejected: {bad}'
    assert graph.counter('commands_rejected') >= rejected0 + 12
    time.sleep(0.3)  # (had one got through, the arm would be bending now)
    # A leaked 5 N m or clamped 18 N m command drives the arm to its 90 deg stop; the balanced
    # stream itself lets it drift a few hundredths of a radian on a loaded machine.
    change = abs(graph.bend() - bend0)
    assert change < 0.1, f'a rejected command reached the bus: bend changed {change:.3f} rad'
    assert wait_until(lambda: _close(graph.states.last().effort, BALANCED, 0.02), 5.0), (
        graph.states.last().effort
    )
    assert 'rejected' in graph.value('last_error') or graph.counter('commands_rejected') > 0

    # --- a torque command moves the arm -------------------------------------------------------
    graph.stream(BEND)
    assert wait_until(lambda: graph.bend_x() > 0.05, 20.0), f'bend_x {graph.bend_x():.3f}'
    assert wait_until(lambda: _close(graph.states.last().effort, BEND, 0.02), 5.0), (
        graph.states.last().effort
    )
    assert wait_until(lambda: graph.bend_x() > 0.2 and graph.settled(), 20.0)
    position, truth, taut = graph.truth_servo_angles()
    assert position[0] > 0.0 and position[2] < 0.0, 'cable 0 pulled in, cable 2 paid out'
    assert taut[0], 'the pulled cable is taut'
    error = np.abs(position - truth)[taut]
    assert np.all(error < 0.02), f'servo {position} vs truth {truth} (taut {taut})'

    # --- command timeout -> safe state (torque off: the arm goes limp) -----------------------
    graph.stream(None)
    assert wait_until(lambda: graph.value('output') == 'off (safe (timeout))', 5.0)
    assert wait_until(lambda: graph.value('torque') == 'off', 5.0)
    assert wait_until(lambda: graph.bend() < 0.02, 20.0), 'a limp arm straightens'

    # --- /estop -> torque off at once, even with commands streaming ---------------------------
    graph.stream(BEND)
    assert wait_until(lambda: graph.bend_x() > 0.05, 20.0)
    graph.estop.publish(Bool(data=True))
    assert wait_until(lambda: graph.value('output') == 'off (estop)', 5.0)
    assert wait_until(lambda: graph.value('torque') == 'off', 5.0), graph.bridge_status()
    assert wait_until(lambda: graph.output_active.last().data is False, 5.0)
    estop_index = graph.output_active.count()
    assert graph.value('estop') == 'true'
    assert wait_until(lambda: graph.bend() < 0.02, 20.0), 'e-stop: the arm goes limp'
    graph.estop.publish(Bool(data=False))
    # the release does not re-arm: commands keep streaming, the output stays off
    assert wait_until(lambda: graph.value('estop') == 'false', 5.0)
    time.sleep(0.3)
    assert graph.value('output') == 'off (disabled)', graph.bridge_status()
    assert graph.value('torque') == 'off'
    assert graph.bend() < 0.05, 'no command acted after the release'
    assert graph.output_active.count() == estop_index, 'output_active changed after the release'
    reply = graph.call(SetBool, '/dynamixel_bridge/enable_torque', SetBool.Request(data=True))
    assert reply.success, reply.message
    assert wait_until(lambda: graph.bend_x() > 0.05, 20.0), 'enabled: commands act again'
    assert graph.output_active.last().data is True

    # --- overload on servo 1 -> torque off, latched fault until ~/reset_fault ----------------
    assert wait_until(lambda: probe_subscribed(graph, '/mock/fault'), 10.0)
    graph.fault.publish(String(data='overload 1'))
    assert wait_until(lambda: graph.value('fault_latched') == 'true', 5.0), bridge.output()
    status = graph.bridge_status()
    assert status is not None and status[0] == 2 and 'fault' in status[1]
    assert graph.value('hardware_error_1') == '0x20'
    assert 'overload' in graph.value('last_error') or graph.counter('hardware_faults') >= 1
    assert wait_until(lambda: graph.value('torque') == 'off', 5.0), graph.bridge_status()
    assert wait_until(lambda: graph.bend() < 0.02, 20.0), 'fault: the arm goes limp'
    time.sleep(0.3)
    assert graph.value('fault_latched') == 'true', 'the fault stays latched with commands on'
    reply = graph.call(Trigger, '/dynamixel_bridge/reset_fault', Trigger.Request())
    assert reply.success, reply.message
    assert wait_until(lambda: graph.value('fault_latched') == 'false', 5.0)
    assert graph.value('hardware_error_1') == '0x00'
    assert wait_until(lambda: graph.bend_x() > 0.05, 20.0), 'after the reset commands act again'
    reply = graph.call(Trigger, '/dynamixel_bridge/reboot', Trigger.Request())
    assert reply.success, reply.message
    assert ('rebooted' if protocol == 2 else 'no reboot') in reply.message
    reply = graph.call(SetBool, '/dynamixel_bridge/enable_torque', SetBool.Request(data=False))
    assert reply.success, reply.message
    assert wait_until(lambda: graph.value('output') == 'off (disabled)', 5.0)
    assert graph.value('enabled') == 'false'
    assert wait_until(lambda: graph.value('torque') == 'off', 5.0)
    reply = graph.call(SetBool, '/dynamixel_bridge/enable_torque', SetBool.Request(data=True))
    assert reply.success, reply.message
    assert wait_until(lambda: graph.value('output') == 'active', 5.0)

    # --- unplug: fault within 0.5 s; replug: data within 1 s, same process --------------------
    # (deadlines from the moment the device disappears / reappears, as a driver sees it)
    pid = bridge.pid
    reconnects = graph.counter('reconnects')
    graph.fault.publish(String(data='unplug dynamixel'))
    unplugged_at = _wait_for_path(port, exists=False, timeout_s=5.0)
    assert wait_until(lambda: _error_since(graph, unplugged_at) is not None, 5.0), bridge.output()
    seen = _error_since(graph, unplugged_at)
    assert seen is not None
    assert seen - unplugged_at < 0.5, f'fault reported after {seen - unplugged_at:.2f} s'
    count = graph.states.count()
    time.sleep(0.3)
    assert graph.states.count() - count <= 1, 'nothing is published while unplugged'
    graph.fault.publish(String(data='replug dynamixel'))
    replugged_at = _wait_for_path(port, exists=True, timeout_s=5.0)
    assert wait_until(lambda: _published_since(graph, replugged_at), 5.0), bridge.output()
    _, times = graph.states.snapshot()
    first = next(t for t in times if t > replugged_at)
    assert first - replugged_at < 1.0, f'publishing again after {first - replugged_at:.2f} s'
    assert bridge.is_running() and bridge.pid == pid
    assert wait_until(lambda: graph.counter('reconnects') > reconnects, 5.0)
    assert wait_until(lambda: graph.value('torque') == 'on', 5.0), 'torque on after reconnect'
    assert wait_until(lambda: graph.bend_x() > 0.05, 20.0), 'commands act after the reconnect'

    # --- SIGINT -> torque off through the SDK, checked on the emulated servos ----------------
    bridge.signal(signal.SIGINT)
    assert bridge.wait(15.0) == 0, bridge.output()
    graph.stream(None)
    client = bus_client(str(port), 1_000_000, protocol, RIG.servo_ids)
    client.connect()
    try:
        assert client.read_torque_enabled() == {i: False for i in RIG.servo_ids}
    finally:
        client.close()
    assert wait_until(lambda: graph.bend() < 0.02, 20.0), 'the arm goes limp after the exit'
    assert mock.is_running()


def _close(values: Any, expected: list[float], atol: float) -> bool:
    return len(values) == len(expected) and bool(
        np.all(np.abs(np.asarray(values) - expected) <= atol)
    )


def _wait_for_path(path: Path, *, exists: bool, timeout_s: float) -> float:
    """Poll tightly until ``path`` (dis)appears; return that moment (time.monotonic)."""
    deadline = time.monotonic() + timeout_s
    while path.exists() != exists:
        assert time.monotonic() < deadline, f'{path} did not {"appear" if exists else "vanish"}'
        time.sleep(0.002)
    return time.monotonic()


def _publish_until(graph: Graph, message: JointState, counter: str, target: int) -> bool:
    graph.command.publish(message)
    return wait_until(lambda: graph.counter(counter) >= target, 0.3)


def probe_subscribed(graph: Graph, topic: str) -> bool:
    return int(graph.probe.node.count_subscribers(topic)) > 0


def _error_since(graph: Graph, t0: float) -> float | None:
    """Receive time of the first 'disconnected' ERROR from the bridge after ``t0``."""
    messages, times = graph.diagnostics.snapshot()
    for message, t in zip(messages, times, strict=True):
        if t <= t0:
            continue
        for status in message.status:
            if (
                'dynamixel_bridge' in status.name
                and status.level[0] == 2
                and 'disconnected' in status.message
            ):
                return t
    return None


def _published_since(graph: Graph, t0: float) -> bool:
    _, times = graph.states.snapshot()
    return bool(times) and times[-1] > t0


def test_hold_safe_state_keeps_the_pose(launcher: Any, probe: Any, tmp_path: Path) -> None:
    """safe_state=hold in torque mode: on a command timeout the servos switch to position
    control at the present angle (the arm keeps its bend), and back to torque when commands
    resume; on SIGINT they are left holding (torque on)."""
    graph = Graph(probe)
    try:
        device_dir = tmp_path / 'dev'
        launcher.start(
            'mock_hardware',
            'mock_hardware_node',
            MOCK_PARAMS,
            {
                'interface': 'serial',
                'device_dir': str(device_dir),
                'camera_rate_hz': 0.0,
                # a rigid CC arm, as above: the bridge's hold is under test, and the chain's
                # lightly damped bending kept one CI run from ever reading "settled" in 30 s
                'physics': 'cc',
                'flex_mode': False,
            },
        )
        port = device_dir / 'dynamixel'
        assert wait_until(port.exists, 30.0)
        bridge = launcher.start(
            'dynamixel_bridge',
            'dynamixel_bridge',
            BRIDGE_PARAMS,
            {
                'port': str(port),
                'rig.servo_actuation': 'torque',
                'safe_state': 'hold',
                'command_timeout_s': COMMAND_TIMEOUT_S,
                # a VM stall of the mock's bus thread (0.24 s in one CI run) must not drop the
                # bus here: the hold on a command timeout is under test, not the bus loss
                'bus_error_tolerance_s': 2.0,
            },
        )
        assert wait_until(lambda: graph.states.count() > 20, 40.0), bridge.output()
        graph.stream(BEND)
        assert wait_until(lambda: graph.bend_x() > 0.2 and graph.settled(), 30.0), (
            f'bend_x {graph.bend_x():.3f}, settled {graph.settled()}'
        )
        bent = graph.bend_x()
        graph.stream(None)
        assert wait_until(lambda: graph.value('output') == 'hold (timeout)', 5.0)
        assert wait_until(lambda: graph.value('torque') == 'on', 5.0)
        time.sleep(1.0)
        assert graph.bend_x() > 0.5 * bent, f'held: bend {graph.bend_x():.3f} of {bent:.3f}'
        graph.stream(BEND)
        assert wait_until(lambda: graph.value('output') == 'active', 5.0)
        assert wait_until(lambda: graph.bend_x() > 0.2, 20.0)
        graph.stream(None)
        assert wait_until(lambda: graph.value('output') == 'hold (timeout)', 5.0)
        bridge.signal(signal.SIGINT)
        assert bridge.wait(15.0) == 0, bridge.output()
        client = bus_client(str(port), 1_000_000, 2, RIG.servo_ids)
        client.connect()
        try:
            assert client.read_torque_enabled() == {i: True for i in RIG.servo_ids}
            assert client.read_register(1, 11, 1)[0] == 3, 'left in position mode, holding'
        finally:
            client.close()
    finally:
        graph.close()


def test_a_servo_that_does_not_answer_is_reported_and_retried_not_fatal(
    launcher: Any, probe: Any, tmp_path: Path
) -> None:
    """A servo that misses its ping (powered off, or a reply lost on a loaded host) is a
    connection failure: the bridge stays up, reports ERROR naming the ID, publishes nothing and
    keeps trying; it does not exit as for a wrong configuration."""
    graph = Graph(probe)
    try:
        device_dir = tmp_path / 'dev'
        launcher.start(
            'mock_hardware',
            'mock_hardware_node',
            MOCK_PARAMS,
            {'interface': 'serial', 'device_dir': str(device_dir), 'camera_rate_hz': 0.0},
        )
        port = device_dir / 'dynamixel'
        assert wait_until(port.exists, 30.0)
        bridge = launcher.start(
            'dynamixel_bridge',
            'dynamixel_bridge',
            BRIDGE_PARAMS,
            {'port': str(port), 'rig.servo_ids': [1, 2, 3, 7], 'reconnect_period_s': 0.1},
        )
        assert wait_until(lambda: 'did not answer' in graph.value('last_error'), 30.0), (
            bridge.output()
        )
        status = graph.bridge_status()
        assert status is not None and status[0] == 2, status  # ERROR
        assert '7' in graph.value('last_error')
        time.sleep(1.0)
        assert bridge.is_running(), bridge.output()
        assert graph.states.count() == 0
        assert graph.value('connection') == 'disconnected'
    finally:
        graph.close()
