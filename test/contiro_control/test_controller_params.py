"""controller_node as a process: bad params files refuse the start naming the parameter; a live
change changes what the running controller commands; a planner that goes quiet stops the
commands (and they come back when it returns).

The controller is fed by the test's probe: /arm/state at 100 Hz and /planner/reference at 20 Hz
from a thread (no mock, no observer).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG_YAML = CONFIG / 'rig.yaml'
CONTROLLER_YAML = CONFIG / 'controller.yaml'


def _params_file(tmp_path: Path, values: dict[str, Any]) -> Path:
    path = tmp_path / 'controller_test.yaml'
    path.write_text(yaml.safe_dump({'controller': {'ros__parameters': values}}))
    return path


@pytest.mark.ros
@pytest.mark.parametrize(
    ('values', 'with_defaults', 'named', 'why'),
    [
        # rcl keeps the first file's value when a later file changes a parameter's type: the
        # two wrong-type cases come without controller.yaml
        ({'controller': 'fntsmc', 'stale_timeout_s': 'soon'}, False, 'stale_timeout_s', 'type'),
        ({'controller': 'fntsmc', 'rate_hz': 100}, False, 'rate_hz', 'wrong type'),
        ({'rate_hz': 100.0}, False, 'controller', 'required'),  # no controller.yaml
        ({'blend_s': 20.0}, True, 'blend_s', 'blend_s'),
        ({'gains': {'fntsmc': {'g1': 1.2}}}, True, 'g1', 'exceed g2'),  # the law's own check
        ({'actuation': 'torque'}, True, 'actuation', 'unknown parameter'),  # now rig.yaml's
    ],
    ids=['wrong-type', 'int-for-float', 'missing-required', 'out-of-range', 'law', 'removed'],
)
def test_a_bad_params_file_exits_2_naming_the_parameter(
    launcher: Any, tmp_path: Path, values: dict[str, Any], with_defaults: bool, named: str, why: str
) -> None:
    files = [RIG_YAML] + ([CONTROLLER_YAML] if with_defaults else [])
    files.append(_params_file(tmp_path, values))
    process = launcher.start('controller', 'controller_node', tuple(files))
    assert wait_until(lambda: not process.is_running(), 60.0), 'the controller kept running'
    output = process.output()
    assert process.returncode == 2, output
    assert named in output and why in output, output
    assert 'Traceback' not in output, output


class Feeder:
    """/arm/state at 100 Hz (a fixed pose) and /planner/reference at 20 Hz, from a thread."""

    def __init__(self, probe: Any) -> None:
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        self.probe = probe
        self.state_pub = probe.publisher('/arm/state', JointState)
        self.reference_pub = probe.publisher('/planner/reference', JointTrajectory)
        self.pose = np.array([0.1, -0.05])
        self.send_state = True
        self.send_reference = True
        self.last_reference_s = math.nan
        self.last_state_s = math.nan
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _state(self) -> Any:
        from sensor_msgs.msg import JointState

        message = JointState()
        message.header.stamp = self.probe.node.get_clock().now().to_msg()
        message.name = ['bend_x', 'bend_y']
        message.position = [float(x) for x in self.pose]
        message.velocity = [0.0, 0.0]
        return message

    def _reference(self) -> Any:
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        message = JointTrajectory()
        message.header.stamp = self.probe.node.get_clock().now().to_msg()
        message.joint_names = ['bend_x', 'bend_y']
        for k in range(21):  # the replanner's 1 s plan (20 steps of 50 ms): here a constant
            point = JointTrajectoryPoint()
            point.positions = [float(x) for x in self.pose]
            point.velocities = [0.0, 0.0]
            point.time_from_start = Duration(sec=(k * 50) // 1000, nanosec=(k * 50 % 1000) * 10**6)
            message.points.append(point)
        return message

    def _run(self) -> None:
        k = 0
        next_s = time.monotonic()
        while not self._stop.is_set():
            if self.send_state:
                self.state_pub.publish(self._state())
                self.last_state_s = time.monotonic()
            if self.send_reference and k % 5 == 0:
                self.reference_pub.publish(self._reference())
                self.last_reference_s = time.monotonic()
            k += 1
            next_s += 0.01
            time.sleep(max(0.0, next_s - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


@pytest.fixture
def feeder(probe: Any) -> Iterator[Feeder]:
    feed = Feeder(probe)
    yield feed
    feed.close()


def _set(probe: Any, name: str, value: Any) -> Any:
    """set_parameters on the running controller through its parameter service."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(probe.node, 'controller')
    assert client.wait_for_services(timeout_sec=20.0), 'no parameter service'
    future = client.set_parameters([Parameter(name, value=value)])
    assert wait_until(future.done, 10.0), 'set_parameters got no answer'
    return future.result().results[0]


def _controller_status(diagnostics: Any) -> tuple[int, str]:
    for message in reversed(diagnostics.snapshot()[0]):
        for status in message.status:
            if status.name == '/controller':
                return status.level[0] if isinstance(status.level, bytes) else status.level, (
                    status.message
                )
    return -1, ''


@pytest.mark.ros
def test_live_change_and_planner_loss_on_a_running_controller(
    launcher: Any, probe: Any, feeder: Feeder
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from contiro_ros_common.qos import LATCHED_QOS

    commands = probe.record('/servo/command', JointState)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    estop = probe.publisher('/estop', Bool, LATCHED_QOS)
    process = launcher.start('controller', 'controller_node', (RIG_YAML, CONTROLLER_YAML))
    assert wait_until(lambda: commands.count() > 20, 60.0), process.output()
    assert len(commands.last().position) == 4
    # no bridge here: a restart of the output (after the silent e-stop) must not wait for
    # /servo/joint_states (servo_state_wait_s, live)
    result = _set(probe, 'servo_state_wait_s', 0.0)
    assert result.successful, result.reason

    # a live change: /estop with estop_action zero_effort (position actuation, config/rig.yaml:
    # no command at all, the bridge switches the torque off), then hold while still latched
    estop.publish(Bool(data=True))
    stopped = (2, 'emergency stop (latched until /estop false)')
    assert wait_until(lambda: _controller_status(diagnostics) == stopped, 5.0)
    time.sleep(0.2)  # what was published before the e-stop took effect has arrived
    count = commands.count()
    refused = _set(probe, 'rate_hz', 50.0)
    assert not refused.successful and 'read-only' in refused.reason, refused.reason
    refused = _set(probe, 'estop_action', 'brake')
    assert not refused.successful and 'not one of' in refused.reason, refused.reason
    time.sleep(0.3)
    assert commands.count() == count, 'zero_effort (position actuation) sends no command'
    result = _set(probe, 'estop_action', 'hold')
    assert result.successful, result.reason
    assert wait_until(lambda: commands.count() > count + 5, 2.0), 'estop_action hold not applied'
    assert len(commands.last().position) == 4 and not len(commands.last().effort)
    estop.publish(Bool(data=False))
    assert wait_until(lambda: _controller_status(diagnostics) == (0, 'active'), 5.0)

    # the planner dies: stale_reference hold after 0.5 s, commands stop 0.5 s later
    feeder.send_reference = False
    quiet_from = feeder.last_reference_s
    lost = (2, 'inputs lost: commands stopped (/planner/reference)')
    assert wait_until(lambda: _controller_status(diagnostics) == lost, 5.0), _controller_status(
        diagnostics
    )
    _, times = commands.snapshot()
    gap = times[-1] - quiet_from
    print(f'last /planner/reference -> last /servo/command: {gap:.3f} s (0.5 + 0.5 s expected)')
    # the guarantee is 1.0 s (reference_timeout_s + input_loss_stop_s); the bound allows the
    # transport and a loaded machine's scheduling, and still fails for a controller that holds on
    assert 0.9 <= gap <= 1.5, gap
    count = commands.count()
    time.sleep(1.0)
    assert commands.count() == count, 'commands must stay stopped while the planner is gone'

    # the planner is back: commands resume (the state never stopped)
    feeder.send_reference = True
    back_from = time.monotonic()
    assert wait_until(lambda: commands.count() > count + 10, 5.0)
    first_back = commands.snapshot()[1][count]
    print(f'planner back -> first /servo/command: {first_back - back_from:.3f} s')
    assert wait_until(lambda: _controller_status(diagnostics)[0] == 0, 5.0)
