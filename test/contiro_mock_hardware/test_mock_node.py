"""mock_hardware_node as a real process: ground truth and driver topics, commands, the emulated
ports (opened by the unmodified dynamixel_sdk) and fault commands."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'
PARAMS = (CONFIG / 'rig.yaml', CONFIG / 'mock_hardware.yaml')


def rate_hz(times: list[float]) -> float:
    return (len(times) - 1) / (times[-1] - times[0])


@pytest.mark.ros
def test_topic_interface_publishes_and_obeys_commands(launcher, probe, tmp_path: Path) -> None:
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import Imu, JointState, Range
    from std_msgs.msg import Float64

    imu = probe.record('/tip/imu', Imu)
    servo = probe.record('/servo/joint_states', JointState)
    tip = probe.record('/mock/tip_pose', PoseStamped)
    rng = probe.record('/tip/range', Range)
    clearance = probe.record('/mock/min_clearance', Float64)
    arm = probe.record('/mock/arm_state', JointState)
    launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        PARAMS,
        {'interface': 'topics', 'device_dir': str(tmp_path / 'dev')},
    )
    assert wait_until(lambda: imu.count() > 150 and tip.count() > 150, timeout_s=30.0)
    _, imu_times = imu.snapshot()
    assert 70.0 < rate_hz(imu_times[-100:]) < 130.0, 'IMU should stream at ~100 Hz'
    gravity = imu.last().linear_acceleration
    assert gravity.z == pytest.approx(9.80665, abs=0.05), 'specific force of a still arm = +g'
    assert rng.count() > 5 and all(
        math.isinf(m.range) or m.min_range <= m.range <= m.max_range for m in rng.snapshot()[0]
    )
    assert clearance.last().data > 0.0
    assert not (tmp_path / 'dev').exists(), 'the topic interface opens no ports'

    # Pull cable 0 with 1 N m: the arm bends toward cable 0 (+x), per the contract's signs.
    command = probe.publisher('/servo/command', JointState)
    message = JointState(
        name=['servo_0', 'servo_1', 'servo_2', 'servo_3'], effort=[1.0, 0.2, 0.2, 0.2]
    )
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and arm.last().position[0] < 0.05:
        command.publish(message)
        time.sleep(0.05)
    assert arm.last().position[0] > 0.05, 'torque on servo 0 must bend the arm toward +x'
    assert servo.last().effort[0] > 0.5

    # A non-finite command is refused: the arm keeps its last (finite) command.
    command.publish(JointState(name=message.name, effort=[math.nan, 0.0, 0.0, 0.0]))
    time.sleep(0.3)
    assert all(math.isfinite(v) for v in arm.last().position)


@pytest.mark.ros
@pytest.mark.parametrize('model', [310, 311])
def test_serial_interface_serves_the_unmodified_sdk(
    launcher, probe, tmp_path: Path, model: int
) -> None:
    import dynamixel_sdk as sdk
    from std_msgs.msg import String

    device_dir = tmp_path / 'dev'
    process = launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        PARAMS,
        {'interface': 'serial', 'device_dir': str(device_dir), 'dynamixel_model': model},
    )
    links = [device_dir / n for n in ('dynamixel', 'gy95t', 'sonar', 'encoders')]
    assert wait_until(lambda: all(p.exists() for p in links), timeout_s=30.0), process.output()
    port = sdk.PortHandler(str(device_dir / 'dynamixel'))
    assert port.openPort() and port.setBaudRate(1_000_000)
    protocol = 1.0 if model == 310 else 2.0
    packets = sdk.PacketHandler(protocol)
    try:
        for dxl_id in (1, 2, 3, 4):
            number, result, error = packets.ping(port, dxl_id)
            assert (number, result, error) == (model, sdk.COMM_SUCCESS, 0)
        address = 36 if model == 310 else 132
        read = packets.read2ByteTxRx if model == 310 else packets.read4ByteTxRx
        position, result, _ = read(port, 1, address)
        assert result == sdk.COMM_SUCCESS
        assert abs(position - 2048) < 200, 'a resting arm keeps the shafts near their zero'

        # Fault command: unplugging the bus removes its port; replugging brings it back.
        faults = probe.publisher('/mock/fault', String)
        assert wait_until(lambda: probe.node.count_subscribers('/mock/fault') > 0, 10.0)
        faults.publish(String(data='unplug dynamixel'))
        assert wait_until(lambda: not (device_dir / 'dynamixel').exists(), timeout_s=5.0)
        faults.publish(String(data='replug dynamixel'))
        assert wait_until((device_dir / 'dynamixel').exists, timeout_s=5.0)
    finally:
        port.closePort()
    port = sdk.PortHandler(str(device_dir / 'dynamixel'))
    assert port.openPort() and port.setBaudRate(1_000_000)
    try:
        assert packets.ping(port, 2)[1] == sdk.COMM_SUCCESS
    finally:
        port.closePort()
    assert process.is_running()


@pytest.mark.ros
def test_sim_time_clock_runs_at_the_real_time_factor(launcher, probe, tmp_path: Path) -> None:
    from rosgraph_msgs.msg import Clock

    from contiro_ros_common.conversions import stamp_to_s

    clock = probe.record('/clock', Clock)
    launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        PARAMS,
        {
            'interface': 'topics',
            'device_dir': str(tmp_path / 'dev'),
            'publish_clock': True,
            'real_time_factor': 0.5,
        },
    )
    assert wait_until(lambda: clock.count() > 50, timeout_s=30.0)
    first = stamp_to_s(clock.last().clock)
    started = time.monotonic()
    time.sleep(2.0)
    advanced = stamp_to_s(clock.last().clock) - first
    wall = time.monotonic() - started
    assert advanced == pytest.approx(0.5 * wall, rel=0.15)


def _latched(depth: int):  # type: ignore[no-untyped-def]
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


@pytest.mark.ros
def test_fault_events_and_servo_outputs_topics(launcher, probe, tmp_path: Path) -> None:
    import dynamixel_sdk as sdk
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from contiro_ros_common.conversions import stamp_to_s

    device_dir = tmp_path / 'dev'
    outputs = probe.record('/mock/servo_torque_enable', JointState, _latched(50))
    process = launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        PARAMS,
        {'interface': 'serial', 'device_dir': str(device_dir), 'camera_rate_hz': 0.0},
    )
    assert wait_until(lambda: outputs.count() >= 3, timeout_s=30.0), process.output()
    first = outputs.last()
    assert list(first.name) == ['servo_0', 'servo_1', 'servo_2', 'servo_3']
    assert list(first.position) == [0.0] * 4 and list(first.effort) == [0.0] * 4
    # the rate from live messages only: a late match receives the latched history in one burst
    # (a run saw 29 messages within 0.7 ms), so skip the first 0.5 s after the first arrival
    first_s = outputs.snapshot()[1][0]

    def live() -> list[float]:
        return [t for t in outputs.snapshot()[1] if t > first_s + 0.5]

    assert wait_until(lambda: len(live()) >= 10, timeout_s=30.0)
    times = live()
    assert 5.0 < (len(times) - 1) / (times[-1] - times[0]) < 20.0, 'the 10 Hz state'

    port = sdk.PortHandler(str(device_dir / 'dynamixel'))
    assert port.openPort() and port.setBaudRate(1_000_000)
    packets = sdk.PacketHandler(2.0)
    faults = probe.publisher('/mock/fault', String)
    try:
        before = time.time()
        assert packets.write1ByteTxRx(port, 1, 64, 1)[0] == sdk.COMM_SUCCESS
        after = time.time()

        def torque_on():  # type: ignore[no-untyped-def]
            return [m for m in outputs.snapshot()[0] if m.header.frame_id == 'servo_0']

        assert wait_until(torque_on, timeout_s=5.0)
        change = torque_on()[0]
        stamp = stamp_to_s(change.header.stamp)
        print(f'torque-on stamp {1e3 * (stamp - before):.2f} ms after the write was sent')
        assert before <= stamp <= after, 'stamped when the servo applied the write'
        assert list(change.position) == [1.0, 0.0, 0.0, 0.0] and change.velocity[0] == 1.0

        assert wait_until(lambda: probe.node.count_subscribers('/mock/fault') > 0, 10.0)
        faults.publish(String(data='overload 2'))
        faults.publish(String(data='explode'))
        faults.publish(String(data='noise all on'))
        faults.publish(String(data='noise all off'))

        def alarm():  # type: ignore[no-untyped-def]
            return [m for m in outputs.snapshot()[0] if m.effort[1] == 32.0]

        assert wait_until(alarm, timeout_s=5.0)
    finally:
        port.closePort()

    # a subscriber that joins late still gets every fault event (transient local)
    events = probe.record('/mock/fault_events', DiagnosticArray, _latched(100))
    assert wait_until(lambda: events.count() >= 4, timeout_s=10.0)
    applied, refused, noise_on, noise_off = (m.status[0] for m in events.snapshot()[0][:4])
    noise = {v.key: v.value for v in noise_on.values}
    assert noise['sonar'] == '11520 B/s (115200 baud)', 'line_baud.sonar from the YAML'
    assert noise['dynamixel'] == 'status packets replaced'
    assert (noise_off.message, noise_off.level) == ('noise all off', DiagnosticStatus.OK)
    assert (applied.name, applied.message, applied.level) == (
        'mock_fault',
        'overload 2',
        DiagnosticStatus.OK,
    )
    assert {v.key: v.value for v in applied.values}['hardware_error'] == '32'
    assert (refused.message, refused.level) == ('explode', DiagnosticStatus.ERROR)
    event_stamp = stamp_to_s(events.snapshot()[0][0].header.stamp)
    alarm_stamp = stamp_to_s(alarm()[0].header.stamp)
    assert abs(event_stamp - alarm_stamp) < 0.05, 'both stamped on the same clock, same moment'
    assert process.is_running()
