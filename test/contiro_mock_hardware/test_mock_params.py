"""mock_hardware_node parameters (issue 13, case 7).

In-process (one node in a private rclpy context, topic interface, nothing spinning): each live
parameter set to a new value changes what the node does (its timers' periods, the camera
points it publishes), read from the running node, not from the parameter store; every other
parameter is refused with a reason, and so are invalid live values. Process level: a params
YAML with a wrong type, an out-of-range value or without the required ``device_dir`` makes the
node exit 2 with a line naming the parameter.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG = CONFIG / 'rig.yaml'
MOCK = CONFIG / 'mock_hardware.yaml'

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def node(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    import rclpy
    from rclpy.parameter import Parameter

    from contiro_mock_hardware.mock_hardware_node import MockHardwareNode

    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    made = MockHardwareNode(
        context=context,
        cli_args=['--ros-args', '--params-file', str(RIG), '--params-file', str(MOCK)],
        parameter_overrides=[
            Parameter('interface', value='topics'),
            Parameter('device_dir', value=str(tmp_path_factory.mktemp('dev'))),
        ],
    )
    yield made
    made.shutdown()
    made.destroy_node()
    rclpy.try_shutdown(context=context)


def _set(node: Any, name: str, value: object) -> Any:
    from rclpy.parameter import Parameter

    return node.set_parameters([Parameter(name, value=value)])[0]


class Capture:
    def __init__(self) -> None:
        self.messages: list[Any] = []

    def publish(self, message: Any) -> None:
        self.messages.append(message)


def _camera_points(node: Any) -> np.ndarray:
    """What one camera publish sends, minus the true obstacle positions [m]."""
    capture = Capture()
    real, node.pub_camera = node.pub_camera, capture
    try:
        # truth and publish under the rig's (re-entrant) lock: else the physics thread may step
        # between the two and move the slider (0.3 mm seen once)
        with node.mock.lock:
            truth = {
                o.obstacle_id: o.position_m
                for o in node.mock.plant.obstacle_field.snapshots(node.mock.plant.time_s)
            }
            node._publish_camera()
    finally:
        node.pub_camera = real
    return np.array(
        [
            np.array(
                [m.transform.translation.x, m.transform.translation.y, m.transform.translation.z]
            )
            - truth[m.child_frame_id]
            for m in capture.messages
            if m.header.frame_id == 'world'
        ]
    )


def test_the_live_parameters_are_exactly_these() -> None:
    from contiro_mock_hardware.mock_hardware_node import PARAMS

    assert {spec.name for spec in PARAMS if spec.live} == {
        'truth_rate_hz',
        'camera_rate_hz',
        'camera_noise_m',
    }


def test_truth_rate_changes_the_running_timer(node: Any) -> None:
    assert _set(node, 'truth_rate_hz', 125.0).successful
    assert node._truth_timer.timer_period_ns == 8_000_000
    assert _set(node, 'truth_rate_hz', 50.0).successful
    assert node._truth_timer.timer_period_ns == 20_000_000


def test_camera_rate_changes_and_stops_the_camera(node: Any) -> None:
    assert _set(node, 'camera_rate_hz', 10.0).successful
    assert node._camera_timer.timer_period_ns == 100_000_000
    assert _set(node, 'camera_rate_hz', 0.0).successful
    assert node._camera_timer is None, '0 Hz: no camera timer'
    assert _set(node, 'camera_rate_hz', 30.0).successful
    assert node._camera_timer is not None


def test_camera_noise_changes_the_published_points(node: Any) -> None:
    assert _set(node, 'camera_noise_m', 0.0).successful
    assert np.abs(_camera_points(node)).max() == 0.0
    assert _set(node, 'camera_noise_m', 0.05).successful
    errors = np.concatenate([_camera_points(node) for _ in range(50)])
    print(f'camera noise 0.05 m: measured sigma {errors.std():.4f} m')
    assert 0.035 < errors.std() < 0.065


def test_camera_fault_stops_the_points(node: Any) -> None:
    node.mock.apply_fault('camera off')
    try:
        assert len(_camera_points(node)) == 0
    finally:
        node.mock.apply_fault('camera on')
    assert len(_camera_points(node)) == 2


@pytest.mark.parametrize(
    'name, value',
    [
        ('truth_rate_hz', 0.5),
        ('truth_rate_hz', 1000.0),
        ('camera_rate_hz', -1.0),
        ('camera_noise_m', float('nan')),
    ],
)
def test_invalid_live_values_are_refused(node: Any, name: str, value: float) -> None:
    before = node.get_parameter(name).value
    result = _set(node, name, value)
    assert not result.successful and name in result.reason
    assert node.get_parameter(name).value == before


def test_every_other_parameter_is_read_only(node: Any) -> None:
    from contiro_mock_hardware.mock_hardware_node import PARAMS

    for spec in PARAMS:
        if spec.live:
            continue
        result = _set(node, spec.name, spec.default)
        assert not result.successful, spec.name
        assert 'read-only' in result.reason or 'read only' in result.reason, result.reason


# ---------------------------------------------------------------- process level
def _yaml_with(tmp_path: Path, change: dict[str, object], drop: str | None = None) -> Path:
    doc = yaml.safe_load(MOCK.read_text())
    section = doc['mock_hardware']['ros__parameters']
    section.update(change)
    if drop is not None:
        del section[drop]
    path = tmp_path / 'mock_hardware.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize(
    'change, drop, named',
    [
        ({'truth_rate_hz': 'fast'}, None, 'truth_rate_hz'),  # wrong type
        ({'dynamixel_model': 312}, None, 'dynamixel_model'),  # out of range
        ({'physics_step_s': 0.01}, None, 'physics_step_s'),  # out of range
        ({}, 'device_dir', 'device_dir'),  # the required value missing
        ({'line_baud': {'sonar': 0}}, None, 'line_baud.sonar'),  # out of range
        ({'truth_rate': 50.0}, None, 'truth_rate'),  # a typo: no such parameter
    ],
)
def test_bad_params_files_refuse_to_start(
    launcher, tmp_path: Path, change: dict[str, object], drop: str | None, named: str
) -> None:
    path = _yaml_with(tmp_path, change, drop)
    process = launcher.start('mock_hardware', 'mock_hardware_node', (RIG, path))
    assert process.wait(timeout_s=30.0) == 2, process.output()
    refusal = [line for line in process.output().splitlines() if '[contiro]' in line]
    assert refusal and named in refusal[0], process.output()
    assert not (tmp_path / 'dev').exists()


def test_the_shipped_config_needs_nothing_else(launcher, tmp_path: Path) -> None:
    """config/mock_hardware.yaml alone (as the graphs use it) starts the node."""
    from contiro_ros_common.process import wait_until

    path = _yaml_with(tmp_path, {'device_dir': str(tmp_path / 'dev')})
    process = launcher.start('mock_hardware', 'mock_hardware_node', (RIG, path))
    assert wait_until((tmp_path / 'dev' / 'dynamixel').exists, 30.0), process.output()
    assert process.is_running()


def test_lockstep_without_the_clock_refuses_to_start(launcher, tmp_path: Path) -> None:
    """lockstep steps the /clock it publishes: without publish_clock it would step nothing."""
    device_dir = tmp_path / 'dev'
    path = _yaml_with(tmp_path, {'device_dir': str(device_dir), 'lockstep': True})
    process = launcher.start('mock_hardware', 'mock_hardware_node', (RIG, path))
    assert process.wait(timeout_s=30.0) == 2, process.output()
    refusal = [line for line in process.output().splitlines() if '[contiro]' in line]
    assert refusal and 'lockstep' in refusal[0] and 'publish_clock' in refusal[0], refusal
    assert not device_dir.exists()
