"""MockRig: the bus registers drive the plant and the plant feeds them back; every fault command
does what it says; bad commands are refused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from contiro_mock_hardware.dynamixel_tables import OperatingMode
from contiro_mock_hardware.mock_rig import (
    MockRig,
    Scenario,
    SliderObstacle,
    StaticObstacle,
    parse_scenario,
    scenario_from_params,
)
from contiro_model.rig import load_rig, read_ros_params_yaml

SCENARIO = Scenario(
    static=(StaticObstacle('static_0', 'cylinder', (0.26, 0.0, 0.0), 0.05),),
    sliders=(
        SliderObstacle(
            'slider_0',
            (0.1, 0.0, 0.55),
            (0.0, 1.0, 0.0),
            (-0.25, 0.25),
            0.1,
            'back_and_forth',
            -0.25,
        ),
    ),
)


@pytest.fixture
def mock(tmp_path: Path):
    rig = MockRig(load_rig(), SCENARIO, serial=True, device_dir=tmp_path / 'dev')
    yield rig
    rig.close()


def test_ports_appear_and_the_scenario_is_loaded(mock: MockRig, tmp_path: Path) -> None:
    for name in ('dynamixel', 'gy95t', 'sonar', 'encoders'):
        assert (tmp_path / 'dev' / name).is_symlink()
    ids = {s.obstacle_id for s in mock.plant.obstacle_field.snapshots(0.0)}
    assert ids == {'static_0', 'slider_0'}


def test_bus_torque_command_moves_the_plant_and_registers_follow(mock: MockRig) -> None:
    assert mock.emulators is not None
    servo = mock.emulators.bus.servo(0)
    # Current mode, torque on, goal current for ~1 N m on servo 0 (contract: bends toward +x).
    servo.write(11, bytes([int(OperatingMode.CURRENT)]))
    servo.write(64, b'\x01')
    goal_raw = round(1.0 / mock.plant.config.servo_torque_constant_nm_per_a / 3.36e-3)
    servo.write(102, int(goal_raw).to_bytes(2, 'little', signed=True))
    mock.advance_to(1.0)
    assert mock.plant.u[0] > 0.05
    present = int.from_bytes(servo.read(132, 4)[1], 'little', signed=True)
    measured_rad = (present - 2048) * 2 * math.pi / 4096
    assert measured_rad == pytest.approx(mock.plant.servo_state.angle_rad[0], abs=2e-3)
    # the encoders see the cable displacement of the true bending
    assert np.all(np.isfinite(mock.encoder_angles_rad()))


def test_plant_overload_trips_the_emulated_servo_and_reboot_clears_both(mock: MockRig) -> None:
    assert mock.emulators is not None
    servo = mock.emulators.bus.servo(1)
    mock.advance_to(0.01)
    mock.plant._servos[1].error = 0x20  # the plant's overload detector fired
    mock.advance_to(0.02)
    assert servo.hardware_error_status & 0x20
    servo.reboot()
    mock.advance_to(0.03)
    assert mock.plant.servo_state.error_flags[1] == 0


@pytest.mark.parametrize(
    ('command', 'check'),
    [
        ('freeze sonar on', lambda m: m.emulators.sonar_emulator._freeze),
        ('dropout encoders on', lambda m: m.emulators.encoder_emulator._dropout),
        ('badcrc sonar 3', lambda m: m.emulators.sonar_emulator._bad_crc_frames == 3),
        (
            'corrupt gy95t 0.5',
            lambda m: m.device('gy95t').fault_injector.config.corrupt_probability == 0.5,
        ),
        (
            'drop sonar 1.0',
            lambda m: m.device('sonar').fault_injector.config.drop_probability == 1.0,
        ),
        ('overload 3', lambda m: m.emulators.bus.servo_by_id(3).hardware_error_status & 0x20),
        ('unplug gy95t', lambda m: not m.device('gy95t').is_plugged),
    ],
)
def test_fault_commands(mock: MockRig, command: str, check) -> None:
    mock.inject(command)
    assert check(mock)


def test_unplug_and_replug_a_port(mock: MockRig, tmp_path: Path) -> None:
    mock.inject('unplug sonar')
    assert not (tmp_path / 'dev' / 'sonar').exists()
    mock.inject('replug sonar')
    assert (tmp_path / 'dev' / 'sonar').exists()


@pytest.mark.parametrize(
    'command',
    [
        '',
        'explode',
        'unplug toaster',
        'corrupt sonar 2.0',
        'freeze dynamixel on',
        'badcrc gy95t 1',
        'freeze sonar maybe',
    ],
)
def test_bad_fault_commands_are_refused(mock: MockRig, command: str) -> None:
    with pytest.raises(ValueError):
        mock.inject(command)


def test_topic_interface_has_no_ports(tmp_path: Path) -> None:
    rig = MockRig(load_rig(), SCENARIO, serial=False, device_dir=tmp_path / 'dev')
    rig.advance_to(0.1)
    assert not (tmp_path / 'dev').exists()
    with pytest.raises(ValueError, match='serial'):
        rig.inject('unplug sonar')


def test_parse_scenario_checks_array_sizes() -> None:
    scenario = parse_scenario(['a'], ['sphere'], [0.1, 0.2, 0.3], [0.05], [], [], [], [0.0, 0.0])
    assert scenario.static[0].position_m == (0.1, 0.2, 0.3)
    with pytest.raises(ValueError):
        parse_scenario(['a'], ['sphere'], [0.1, 0.2], [0.05], [], [], [], [0.0, 0.0])
    with pytest.raises(ValueError):
        parse_scenario([], [], [], [], ['s'], [0.0] * 10, ['constant'], [0.0, 0.0])


def test_the_scenario_of_the_mock_config_reads_as_the_node_reads_it() -> None:
    from contiro_ros_common.process import config_dir

    p = read_ros_params_yaml(config_dir() / 'mock_hardware.yaml')
    scenario = scenario_from_params(p)
    assert [o.obstacle_id for o in scenario.static] == list(p['scenario.static_ids'])
    assert [s.obstacle_id for s in scenario.sliders] == list(p['scenario.slider_ids'])
    assert scenario.initial_u == tuple(p['scenario.initial_u'])
    with pytest.raises(ValueError):
        scenario_from_params({**p, 'scenario.static_positions_m': [0.1, 0.2]})
