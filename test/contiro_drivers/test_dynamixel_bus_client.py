"""DynamixelBusClient against the emulated MX-64 bus on a pty in this process (models 310 and
311): set-up checks, one sync write + one sync/bulk read per cycle with exact values, signs,
hardware errors, failed reads, and the pure helpers."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_drivers import dynamixel_units as du
from contiro_drivers.dynamixel_bus_client import (
    BusSetupError,
    ControlMode,
    DynamixelBusClient,
    ErrorBudget,
    ServoMissingError,
    bus_client,
    describe_hardware_error,
    latency_timer_info,
    wire_bytes_per_cycle,
)
from contiro_mock_hardware.dynamixel_bus import DynamixelBus, DynamixelBusEmulator
from contiro_mock_hardware.pty_device import PtyDevice

IDS = (1, 2, 3, 4)
KT = du.TORQUE_CONSTANT_NM_PER_A
RAD = du.POSITION_RAD_PER_UNIT
P2_VEL = du.P2_VELOCITY_RPM_PER_UNIT * 2.0 * math.pi / 60.0
P1_VEL = du.P1_SPEED_RPM_PER_UNIT * 2.0 * math.pi / 60.0


class Rig:
    def __init__(self, model: int, link_dir: Path) -> None:
        self.model = model
        self.protocol = 2 if model == 311 else 1
        self.bus = DynamixelBus(model_number=model, ids=IDS, return_delay_time=0)
        self.emulator = DynamixelBusEmulator(self.bus, PtyDevice('dynamixel', link_dir)).start()
        self.path = str(self.emulator.link_path)

    def client(self, ids: tuple[int, ...] = IDS, protocol: int | None = None) -> DynamixelBusClient:
        # SDK packet timeout (16 ms latency assumption): the emulator shares this process
        return bus_client(self.path, 1_000_000, protocol or self.protocol, ids)


@pytest.fixture(params=[311, 310], ids=['mx64-2.0', 'mx64-1.0'])
def rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Rig]:
    r = Rig(request.param, tmp_path)
    yield r
    r.emulator.close()


@pytest.fixture
def client(rig: Rig) -> Iterator[DynamixelBusClient]:
    c = rig.client()
    c.connect()
    yield c
    c.close()


def test_ping_finds_all_servos_with_their_model(rig: Rig, client: DynamixelBusClient) -> None:
    assert client.ping_all() == {i: rig.model for i in IDS}
    assert client.read_return_delay_times() == {i: 0 for i in IDS}
    assert client.latency.value_ms is None
    assert client.latency.status.startswith('not applicable')


def test_a_missing_id_is_reported_by_name_as_a_connection_failure(rig: Rig) -> None:
    c = rig.client(ids=(1, 2, 7, 4))
    c.open()
    try:
        with pytest.raises(ServoMissingError, match=r'servo ID\(s\) 7 '):
            c.ping_all()
    finally:
        c.close()


def test_model_must_match_the_protocol(rig: Rig, client: DynamixelBusClient) -> None:
    other = 1 if rig.protocol == 2 else 2
    wrong = bus_client(rig.path, 1_000_000, other, IDS)
    with pytest.raises(BusSetupError, match='311' if other == 1 else 'expected MX-64 model 311'):
        wrong.check_models({i: rig.model for i in IDS})
    client.check_models({i: rig.model for i in IDS})  # the right pair passes


def test_read_present_is_exact_with_signs(rig: Rig, client: DynamixelBusClient) -> None:
    client.configure_mode(ControlMode.TORQUE)
    positions = np.array([-700, -1, 0, 1500])  # encoder units from the zero (raw 2048)
    velocities = np.array([-200, -1, 0, 350])
    loads = np.array([-900, -3, 0, 420])  # 2.0: current units; 1.0: load units (0.1 %)
    for k, servo in enumerate(rig.bus.servos):
        if rig.protocol == 2:
            servo.set_measured(
                position_rad=positions[k] * RAD,
                velocity_rad_s=velocities[k] * P2_VEL,
                current_a=loads[k] * du.P2_CURRENT_A_PER_UNIT,
            )
        else:
            servo.set_measured(
                position_rad=positions[k] * RAD,
                velocity_rad_s=velocities[k] * P1_VEL,
                load_ratio=loads[k] * 1e-3,
            )
    result = client.read_present()
    assert result.ok and result.error == '' and result.hardware_errors == {}
    reading = result.reading
    assert reading is not None
    np.testing.assert_allclose(reading.position_rad, positions * RAD, rtol=0, atol=1e-12)
    vel_unit = P2_VEL if rig.protocol == 2 else P1_VEL
    np.testing.assert_allclose(reading.velocity_rad_s, velocities * vel_unit, rtol=0, atol=1e-12)
    if rig.protocol == 2:
        effort = loads * du.P2_CURRENT_A_PER_UNIT * KT
    else:
        effort = loads / du.P1_FULL_SCALE_RAW * du.STALL_TORQUE_NM
    np.testing.assert_allclose(reading.effort_nm, effort, rtol=0, atol=1e-12)
    assert [r[0] for r in reading.raw] == list(positions + 2048)
    assert [r[1] for r in reading.raw] == list(velocities)
    assert [r[2] for r in reading.raw] == list(loads)
    assert reading.ids == IDS


def test_sync_write_of_torque_reaches_every_servo(rig: Rig, client: DynamixelBusClient) -> None:
    client.configure_mode(ControlMode.TORQUE)
    torques = np.array([1.0, -0.5, 0.0, -2.25])
    assert client.write_goal_torque(torques) == ''
    assert client.read_present().ok  # the reply comes after the emulator handled the write
    if rig.protocol == 2:
        unit = du.P2_CURRENT_A_PER_UNIT
        expected = np.rint(torques / KT / unit).astype(int)
        got = [s.register('goal_current') for s in rig.bus.servos]
        assert got == list(expected)
    else:
        unit = du.P1_GOAL_TORQUE_A_PER_UNIT
        expected = np.rint(torques / KT / unit).astype(int)
        got = [du.decode_bit10_signed(s.register('goal_torque')) for s in rig.bus.servos]
        assert got == list(expected)
        assert rig.bus.servo(1).register('goal_torque') & 0x400  # negative = CW = bit 10
    for servo, raw in zip(rig.bus.servos, expected, strict=True):
        assert servo.command().goal_current_a == pytest.approx(raw * unit, abs=1e-12)
    # torque on follows, and the emulated servos report current (torque) mode
    client.set_torque(True)
    assert client.read_torque_enabled() == {i: True for i in IDS}
    assert all(s.command().torque_enabled for s in rig.bus.servos)
    assert all(s.command().operating_mode == 0 for s in rig.bus.servos)
    assert client.torque_off_now() == ''  # ends with confirmed writes: handled on return
    assert not any(s.command().torque_enabled for s in rig.bus.servos)


def test_torque_commands_saturate_at_the_limit(rig: Rig) -> None:
    c = bus_client(rig.path, 1_000_000, rig.protocol, IDS, torque_limit_nm=2.0)
    raw = c.torque_to_raw([5.0, -5.0, 2.0, 0.0])
    if rig.protocol == 2:
        limit = round(2.0 / KT / du.P2_CURRENT_A_PER_UNIT)
        assert raw == [limit, -limit, limit, 0]
    else:
        limit = round(2.0 / KT / du.P1_GOAL_TORQUE_A_PER_UNIT)
        assert raw == [limit, 0x400 | limit, limit, 0]
    with pytest.raises(ValueError, match='finite'):
        c.torque_to_raw([math.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='need 4'):
        c.torque_to_raw([0.0, 0.0])


def test_position_mode_writes_goal_positions(rig: Rig, client: DynamixelBusClient) -> None:
    client.configure_mode(ControlMode.POSITION)
    goals = np.array([-1.0, 0.0, 0.5, 3.0])
    assert client.write_goal_position(goals) == ''
    assert client.read_present().ok
    expected = np.rint(goals / RAD).astype(int) + 2048
    assert [s.register('goal_position') for s in rig.bus.servos] == list(expected)
    for servo, raw in zip(rig.bus.servos, expected, strict=True):
        command = servo.command()
        assert command.operating_mode == 3
        assert command.goal_position_rad == pytest.approx((raw - 2048) * RAD, abs=1e-12)
    with pytest.raises(ValueError, match='out of range'):
        client.position_to_raw([0.0, 0.0, 0.0, 3.5])


def test_hardware_error_is_detected_and_recovered(rig: Rig, client: DynamixelBusClient) -> None:
    client.configure_mode(ControlMode.TORQUE)
    client.set_torque(True)
    rig.bus.inject_hardware_error(3, 'overload')
    result = client.read_present()
    assert result.ok, 'a servo in alarm still answers: its data is fresh'
    assert result.hardware_errors == {3: 0x20}
    assert describe_hardware_error(rig.protocol, 0x20) == ['overload']
    assert client.read_hardware_errors() == {1: 0, 2: 0, 3: 0x20, 4: 0}
    assert not rig.bus.servo_by_id(3).command().torque_enabled, 'the servo shut down'
    client.recover([3])
    client.restore_after_reboot()
    assert client.read_hardware_errors() == {i: 0 for i in IDS}
    assert client.read_present().hardware_errors == {}
    if rig.protocol == 2:
        assert rig.bus.servo_by_id(3).reboots == 1


def test_failed_read_is_never_returned_as_data(rig: Rig, client: DynamixelBusClient) -> None:
    assert client.read_present().ok
    rig.emulator.stop()  # the servos go silent
    result = client.read_present()
    assert result.reading is None and not result.ok
    assert 'no status packet' in result.error.lower() or 'incorrect' in result.error.lower()
    assert client.read_errors == 1
    rig.emulator.start()
    rig.emulator.unplug()  # the adapter goes away: pyserial raises, the client reports it
    result = client.read_present()
    assert result.reading is None and 'port error' in result.error
    assert client.write_goal_torque([0.0] * 4) != ''
    rig.emulator.replug()
    client.connect()
    assert client.read_present().ok


def test_latency_timer_read_from_sysfs(tmp_path: Path) -> None:
    sysfs = tmp_path / 'sys'
    node = sysfs / 'bus' / 'usb-serial' / 'devices' / 'ttyUSB3'
    node.mkdir(parents=True)
    (node / 'latency_timer').write_text('16\n')
    info = latency_timer_info(str(tmp_path / 'ttyUSB3'), sysfs)
    assert (info.value_ms, info.status) == (16, 'high: set it to 1 ms')
    (node / 'latency_timer').write_text('1\n')
    assert latency_timer_info(str(tmp_path / 'ttyUSB3'), sysfs).summary == '1 ms (ok)'
    missing = latency_timer_info(str(tmp_path / 'ttyUSB9'), sysfs)
    assert missing.value_ms is None and missing.status.startswith('unreadable')
    assert latency_timer_info('/dev/ttyACM0', sysfs).status.startswith('not applicable')


def test_error_budget_tolerates_then_gives_up() -> None:
    budget = ErrorBudget(0.2, clock=lambda: 0.0)
    assert not budget.exhausted(0.0)
    budget.failure(10.0)
    budget.failure(10.1)
    assert not budget.exhausted(10.19) and budget.consecutive_failures == 2
    assert budget.exhausted(10.25)
    budget.success()
    assert not budget.exhausted(11.0) and budget.failing_for_s(11.0) == 0.0
    with pytest.raises(ValueError, match='tolerance_s'):
        ErrorBudget(-1.0)


def test_wire_bytes_from_the_packet_formats() -> None:
    # 2.0: sync write 10+4+4*3, sync read 10+4+4, 4 statuses of 11+10 bytes
    assert wire_bytes_per_cycle(2, 4, ControlMode.TORQUE) == 26 + 18 + 84
    assert wire_bytes_per_cycle(2, 4, ControlMode.POSITION) == 34 + 18 + 84
    # 1.0: sync write 8+4*3, bulk read 7+4*3, 4 statuses of 6+6 bytes
    assert wire_bytes_per_cycle(1, 4, ControlMode.TORQUE) == 20 + 19 + 48


def test_constructor_validates() -> None:
    with pytest.raises(ValueError, match='protocol'):
        bus_client('/dev/null', 1_000_000, 3, IDS)
    with pytest.raises(ValueError, match='distinct'):
        bus_client('/dev/null', 1_000_000, 2, (1, 1))
    with pytest.raises(ValueError, match='0..252'):
        bus_client('/dev/null', 1_000_000, 2, (1, 253))


def test_the_protocol_picks_the_client_class_once() -> None:
    from contiro_drivers.dynamixel_bus_client import Protocol1BusClient, Protocol2BusClient

    one, two = (bus_client('/dev/null', 1_000_000, p, (1, 253 if p == 1 else 252)) for p in (1, 2))
    assert type(one) is Protocol1BusClient and type(two) is Protocol2BusClient
    assert (one.protocol, one.expected_model, one.table) == (1, 310, du.ControlTableP1)
    assert (two.protocol, two.expected_model, two.table) == (2, 311, du.ControlTableP2)
    assert one.packets.getProtocolVersion() == 1.0 and two.packets.getProtocolVersion() == 2.0
    with pytest.raises(TypeError, match='one protocol'):
        DynamixelBusClient('/dev/null', 1_000_000, IDS)


@settings(max_examples=200, deadline=None)
@given(
    protocol=st.sampled_from([1, 2]),
    torque=st.lists(st.floats(-6.0, 6.0, allow_nan=False), min_size=4, max_size=4),
)
def test_torque_raw_round_trip_within_half_a_unit(protocol: int, torque: list[float]) -> None:
    c = bus_client('/dev/null', 1_000_000, protocol, IDS)
    raw = c.torque_to_raw(torque)
    if protocol == 2:
        back = np.array(raw) * du.P2_CURRENT_A_PER_UNIT * KT
        half = 0.5 * du.P2_CURRENT_A_PER_UNIT * KT
    else:
        back = du.p1_goal_torque_raw_to_nm(raw)
        half = 0.5 * du.P1_GOAL_TORQUE_A_PER_UNIT * KT
    assert np.all(np.abs(back - np.array(torque)) <= half + 1e-12)
    assert all(
        np.sign(b) == np.sign(t) or abs(t) <= half for b, t in zip(back, torque, strict=True)
    )


def test_port_reads_block_briefly_instead_of_spinning(client: DynamixelBusClient) -> None:
    """The SDK polls readPort in a loop; with the port's short read timeout each empty poll
    sleeps in the kernel for about READ_BLOCK_S instead of returning at once."""
    import time

    from contiro_drivers.dynamixel_bus_client import TimedPortHandler

    port = client.port
    assert port.ser.timeout == TimedPortHandler.READ_BLOCK_S
    started_cpu, started = time.process_time(), time.monotonic()
    polls = 0
    while time.monotonic() - started < 0.05:
        assert port.readPort(4) == b''  # no request sent: nothing to read
        polls += 1
    # 50 ms of polling: about 50 blocking reads, not hundreds of thousands of empty ones
    assert polls < 200
    assert time.process_time() - started_cpu < 0.04


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(-(2**15), 2**15 - 1),
            st.integers(-(2**31), 2**31 - 1),
            st.integers(-(2**31), 2**31 - 1),
        ),
        min_size=4,
        max_size=4,
    ),
    st.floats(0.1, 10.0),
)
def test_the_per_cycle_2_0_decode_equals_the_unit_functions_bit_for_bit(
    values: list[tuple[int, int, int]], kt: float
) -> None:
    """The bridge's struct/float decode of the present blocks against dynamixel_units'
    numpy conversions (the oracle): equal to the last bit, extremes of each field included."""
    import struct

    client = bus_client('/dev/null', 1_000_000, 2, (1, 2, 3, 4), torque_constant_nm_per_a=kt)
    blocks = [struct.pack('<hii', c, v, p) for c, v, p in values]
    reading = client._decode(blocks, 1.5)
    arr = np.frombuffer(b''.join(blocks), dtype=np.uint8).reshape(4, -1)
    current, velocity, position = du.decode_present_blocks(arr)
    np.testing.assert_array_equal(
        reading.position_rad, du.p2_position_raw_to_rad(position, signed=True)
    )
    np.testing.assert_array_equal(
        reading.velocity_rad_s, du.p2_velocity_raw_to_rad_s(velocity, signed=True)
    )
    np.testing.assert_array_equal(
        reading.effort_nm, du.p2_current_raw_to_torque_nm(current, kt, signed=True)
    )
    assert reading.raw == tuple((p, v, c) for c, v, p in values)
    assert reading.stamp_s == 1.5
