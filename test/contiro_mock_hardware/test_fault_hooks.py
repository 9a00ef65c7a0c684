"""Fault-injection hooks of the mock rig, ROS-free: fault events, the servo output watch (stamped
in the bus emulator's thread), and the noise / overheat / stall / camera faults, driven through
the emulated ports with the real dynamixel_sdk and pyserial as clients."""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import serial
from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite, PacketHandler, PortHandler

from contiro_mock_hardware.dynamixel_bus import DynamixelBus, OutputState
from contiro_mock_hardware.gy95t_emulator import HEADER, checksum8
from contiro_mock_hardware.line_noise import LineNoise
from contiro_mock_hardware.mock_rig import MockRig, Scenario
from contiro_mock_hardware.pty_device import PtyDevice
from contiro_model.rig import load_rig

TORQUE_ENABLE = {310: 24, 311: 64}


class StampClock:
    """Event clock that records which thread read it (time.time_ns underneath)."""

    def __init__(self) -> None:
        self.threads: list[str] = []

    def __call__(self) -> int:
        self.threads.append(threading.current_thread().name)
        return time.time_ns()


def make_rig(tmp_path: Path, model: int = 311, **kwargs: object) -> MockRig:
    return MockRig(
        load_rig(),
        Scenario(),
        serial=True,
        device_dir=tmp_path / 'dev',
        dynamixel_model=model,
        **kwargs,  # type: ignore[arg-type]
    )


@pytest.fixture(params=[310, 311])
def model(request: pytest.FixtureRequest) -> int:
    return int(request.param)


@pytest.fixture
def sdk_rig(tmp_path: Path, model: int) -> Iterator[tuple[MockRig, PortHandler, PacketHandler]]:
    clock = StampClock()
    rig = make_rig(tmp_path, model, event_clock_ns=clock)
    rig.event_clock = clock  # type: ignore[attr-defined]
    port = PortHandler(str(tmp_path / 'dev' / 'dynamixel'))
    assert port.openPort() and port.setBaudRate(1_000_000)
    packets = PacketHandler(1.0 if model == 310 else 2.0)
    yield rig, port, packets
    port.closePort()
    rig.close()


def valid_gy95t_frames(data: bytes) -> int:
    """Count complete, checksum-valid GY-95T data frames (A4 03 start n regs sum) in data."""
    count = 0
    for i in range(len(data) - 5):
        if data[i] != HEADER or data[i + 1] != 0x03:
            continue
        n = data[i + 3]
        end = i + 4 + n
        if 0 < n <= 64 and end < len(data) and checksum8(data[i:end]) == data[end]:
            count += 1
    return count


def run_and_read(rig: MockRig, port: serial.Serial, seconds: float) -> bytes:
    """Advance the rig with the wall clock for ``seconds`` while draining ``port``."""
    received = bytearray()
    start = time.monotonic()
    t0 = rig.plant.time_s
    while (elapsed := time.monotonic() - start) < seconds:
        rig.advance_to(t0 + elapsed)
        received += port.read(65536)
        time.sleep(0.005)
    received += port.read(65536)
    return bytes(received)


# ---------------------------------------------------------------- servo output watch
def test_host_torque_writes_are_stamped_in_the_bus_thread(sdk_rig, model: int) -> None:
    rig, port, packets = sdk_rig
    woken = []
    rig.on_output_change = lambda: woken.append(threading.current_thread().name)
    initial = rig.servo_outputs()
    assert initial is not None and [s.torque_enable for s in initial.states] == [0, 0, 0, 0]
    address = TORQUE_ENABLE[model]
    rig.event_clock.threads.clear()
    before = time.time_ns()
    result, error = packets.write1ByteTxRx(port, 1, address, 1)
    after = time.time_ns()
    assert (result, error) == (COMM_SUCCESS, 0)
    changes = rig.take_output_changes()
    assert len(changes) == 1, changes
    change = changes[0]
    print(f'torque-on write: stamp {(change.stamp_ns - before) / 1e6:.3f} ms after the send')
    assert change.changed == 0
    assert change.states[0] == OutputState(1, True, 0)
    assert before <= change.stamp_ns <= after, 'stamped while the write was being applied'
    assert rig.event_clock.threads == ['dxl-emulator-dynamixel'], 'stamped in the bus thread'
    assert woken == ['dxl-emulator-dynamixel']

    # One sync write turns all four off: one change per servo, in bus order, each stamped.
    for dxl_id in (2, 3, 4):
        assert packets.write1ByteTxRx(port, dxl_id, address, 1)[0] == COMM_SUCCESS
    rig.take_output_changes()
    group = GroupSyncWrite(port, packets, address, 1)
    for dxl_id in (1, 2, 3, 4):
        assert group.addParam(dxl_id, [0])
    before = time.time_ns()
    assert group.txPacket() == COMM_SUCCESS
    deadline = time.monotonic() + 2.0
    changes = []
    while len(changes) < 4 and time.monotonic() < deadline:
        changes += rig.take_output_changes()
        time.sleep(0.002)
    assert [c.changed for c in changes] == [0, 1, 2, 3]
    assert [s.torque_enable for s in changes[-1].states] == [0, 0, 0, 0]
    stamps = [c.stamp_ns for c in changes]
    assert stamps == sorted(stamps) and stamps[0] >= before
    outputs = rig.servo_outputs()
    assert outputs is not None and outputs.stamp_ns == stamps[-1]


def test_watch_sees_alarms_reboots_and_nothing_on_register_syncs() -> None:
    bus = DynamixelBus(311)
    seen: list[tuple[int, OutputState]] = []
    states = bus.watch(lambda index, state: seen.append((index, state)))
    assert states == [OutputState(0, False, 0)] * 4
    for _ in range(50):  # the physics sync must not report anything
        bus.servo(2).set_measured(0.1, 0.0, 0.2)
    assert seen == []
    bus.servo(2).write(64, b'\x01')
    bus.inject_hardware_error(3, 'overheating')  # id 3 = index 2
    assert seen == [(2, OutputState(1, True, 0)), (2, OutputState(0, False, 0x04))]
    bus.servo(2).reboot()
    assert seen[-1] == (2, OutputState(0, False, 0))
    bus.watch(None)
    bus.servo(2).write(64, b'\x01')
    assert len(seen) == 3


def test_protocol1_temperature_alarm_is_watched() -> None:
    bus = DynamixelBus(310)
    seen: list[tuple[int, OutputState]] = []
    bus.watch(lambda index, state: seen.append((index, state)))
    bus.servo(0).write(24, b'\x01')
    bus.servo(0).set_measured(0.0, temperature_c=95.0)  # above the 80 degC limit
    assert seen[-1][0] == 0
    assert seen[-1][1].hardware_error & 0x04 and not seen[-1][1].output_on
    assert seen[-1][1].torque_enable == 1, '1.0 cuts Torque Limit, the register stays'


# ---------------------------------------------------------------- fault events
def test_fault_events_are_stamped_after_the_fault_took_effect(tmp_path: Path) -> None:
    rig = make_rig(tmp_path)
    try:
        before = time.time_ns()
        event = rig.apply_fault('unplug sonar')
        assert event.applied and event.command == 'unplug sonar'
        assert dict(event.values) == {'device': 'sonar', 'plugged': 'false'}
        assert before <= event.stamp_ns <= time.time_ns()
        refused = rig.apply_fault('explode now')
        assert not refused.applied and 'unknown fault command' in refused.detail
        assert dict(refused.values)['error'] == refused.detail
        assert refused.stamp_ns >= event.stamp_ns
        with pytest.raises(ValueError, match='unknown fault'):
            rig.inject('explode now')
    finally:
        rig.close()


def test_the_stamp_is_read_after_the_change() -> None:
    """The event clock is read once the fault is in place: a clock that looks at the rig
    sees the port already unplugged."""
    seen: list[bool] = []
    holder: dict[str, MockRig] = {}

    def clock() -> int:
        rig = holder.get('rig')
        if rig is not None and rig.emulators is not None:
            seen.append(rig.device('gy95t').is_plugged)
        return time.time_ns()

    import tempfile

    with tempfile.TemporaryDirectory() as directory:
        rig = make_rig(Path(directory), event_clock_ns=clock)
        holder['rig'] = rig
        try:
            seen.clear()
            assert rig.apply_fault('unplug gy95t').applied
            assert seen == [False]
        finally:
            rig.close()


@pytest.mark.parametrize(
    'command',
    [
        'noise toaster on',
        'noise sonar maybe',
        'noise all',
        'stall sonar -1',
        'stall sonar nan',
        'stall sonar 1e6',
        'stall toaster 1',
        'overheat 9',
        'overload x',
        'camera maybe',
        'badcrc sonar lots',
    ],
)
def test_bad_new_fault_commands_are_refused(tmp_path: Path, command: str) -> None:
    rig = make_rig(tmp_path)
    try:
        event = rig.apply_fault(command)
        assert not event.applied, event
        assert event.detail
    finally:
        rig.close()


# ---------------------------------------------------------------- servo alarms
@pytest.mark.parametrize('verb, bit', [('overload', 0x20), ('overheat', 0x04)])
def test_servo_alarm_cuts_torque_on_both_protocols(sdk_rig, model: int, verb: str, bit: int):
    rig, port, packets = sdk_rig
    assert packets.write1ByteTxRx(port, 2, TORQUE_ENABLE[model], 1)[0] == COMM_SUCCESS
    rig.take_output_changes()
    event = rig.apply_fault(f'{verb} 2')
    assert event.applied, event
    values = dict(event.values)
    assert int(values['hardware_error']) & bit and values['output_on'] == 'false'
    change = rig.take_output_changes()[-1]
    assert change.changed == 1 and change.states[1].hardware_error & bit
    assert not change.states[1].output_on
    assert rig.emulators is not None
    assert not rig.emulators.bus.servo(1).command().torque_enabled
    # the host sees the alarm in the status of every instruction
    _number, result, error = packets.ping(port, 2)
    assert result == COMM_SUCCESS
    assert error & (bit if model == 310 else 0x80), f'status error byte {error:#x}'
    # the other servos are untouched
    assert all(state.hardware_error == 0 for state in change.states[0:1] + change.states[2:])


# ---------------------------------------------------------------- noise
def test_line_noise_paces_by_baud_and_is_seeded() -> None:
    class Sink:
        def __init__(self) -> None:
            self.muted = False
            self.data = bytearray()

        def write_noise(self, data: bytes) -> int:
            self.data += data
            return len(data)

    now = [0.0]
    streams = []
    for _ in range(2):
        now[0] = 0.0
        noise = LineNoise(clock=lambda: now[0], period_s=0.005, max_backlog_s=0.05)
        noise._sleep = lambda _s: None  # the test pumps by hand; the thread ends at once
        sink = Sink()
        noise.start('sonar', sink, 115200, random.Random('0:sonar'))
        assert sink.muted
        for step in range(1, 201):  # 1 s in 5 ms steps
            now[0] = step * 0.005
            noise.pump()
        assert len(sink.data) == 11520, 'baud / 10 bytes per second'
        now[0] += 1.0  # a pump one second late owes at most the backlog cap
        noise.pump()
        assert len(sink.data) == 11520 + 576
        noise.stop('sonar')
        assert not sink.muted and noise.active() == ()
        streams.append(bytes(sink.data))
    assert streams[0] == streams[1], 'same seed, same noise'
    assert len(set(streams[0])) > 200, 'the bytes are random'


def test_noise_replaces_sensor_frames_at_line_rate_then_frames_resume(tmp_path: Path) -> None:
    rig = make_rig(tmp_path, line_baud={'gy95t': 9600})
    port = serial.Serial(str(tmp_path / 'dev' / 'gy95t'), 115200, timeout=0)
    try:
        normal = run_and_read(rig, port, 0.5)
        assert valid_gy95t_frames(normal) > 20, 'the IMU streams frames at 100 Hz'
        event = rig.apply_fault('noise gy95t on')
        assert event.applied and dict(event.values)['gy95t'] == '960 B/s (9600 baud)'
        run_and_read(rig, port, 0.1)  # frames already in the tty buffer
        device = rig.device('gy95t')
        suppressed = device.bytes_suppressed
        noisy = run_and_read(rig, port, 1.0)
        rate = len(noisy) / 1.0
        print(f'noise at 9600 baud: {rate:.0f} B/s read (line rate 960 B/s)')
        assert 0.6 * 960 <= rate <= 1.1 * 960
        assert valid_gy95t_frames(noisy) == 0, 'no frame gets through the noise'
        assert device.bytes_suppressed > suppressed + 2000, 'the emulator kept producing'
        assert rig.apply_fault('noise gy95t off').applied
        run_and_read(rig, port, 0.05)
        after = run_and_read(rig, port, 0.5)
        assert valid_gy95t_frames(after) > 20, 'frames resume after noise off'
        assert rig.line_noise.active() == ()
    finally:
        port.close()
        rig.close()


def test_noise_all_covers_every_line_and_the_bus_still_executes(sdk_rig, model: int) -> None:
    rig, port, packets = sdk_rig
    assert rig.apply_fault('noise all on').applied
    assert set(rig.line_noise.active()) == {'gy95t', 'sonar', 'encoders'}
    assert rig.emulators is not None and rig.emulators.bus_server.noise_on
    _number, result, _error = packets.ping(port, 1)
    assert result != COMM_SUCCESS, 'random bytes instead of the status packet'
    packets.write1ByteTxRx(port, 3, TORQUE_ENABLE[model], 1)
    assert rig.emulators.bus.servo(2).register('torque_enable') == 1, 'the write was executed'
    assert rig.emulators.bus_server.noise_replies >= 2
    assert rig.apply_fault('noise all off').applied
    assert rig.line_noise.active() == () and not rig.emulators.bus_server.noise_on
    port.clearPort()
    assert packets.ping(port, 1)[1] == COMM_SUCCESS


# ---------------------------------------------------------------- stall, camera
def test_pty_stall_kills_the_line_for_its_duration(tmp_path: Path) -> None:
    now = [0.0]
    with PtyDevice('line', tmp_path, clock=lambda: now[0]) as device:
        client = serial.Serial(str(device.link_path), 115200, timeout=0)
        try:
            device.stall(1.0)
            assert device.stalled
            assert device.write(b'frame') == 0 and device.write_noise(b'xx') == 0
            client.write(b'lost')
            time.sleep(0.05)
            assert device.read(0.05) == b'', 'host bytes are lost while stalled'
            now[0] = 1.01
            assert not device.stalled
            assert device.write(b'frame') == 5
            time.sleep(0.05)
            assert client.read(100) == b'frame'
        finally:
            client.close()
        with pytest.raises(ValueError):
            device.stall(-1.0)


def test_stall_fault_silences_the_bus_then_it_answers(sdk_rig) -> None:
    rig, port, packets = sdk_rig
    event = rig.apply_fault('stall dynamixel 0.3')
    assert event.applied and dict(event.values)['duration_s'] == '0.3'
    assert packets.ping(port, 1)[1] != COMM_SUCCESS
    time.sleep(0.35)
    port.clearPort()
    assert packets.ping(port, 1)[1] == COMM_SUCCESS


def test_camera_fault_toggles_the_camera(tmp_path: Path) -> None:
    rig = MockRig(load_rig(), Scenario(), serial=False)  # works without ports too
    assert rig.camera_enabled
    assert rig.apply_fault('camera off').applied and not rig.camera_enabled
    assert rig.apply_fault('camera on').applied and rig.camera_enabled
