"""Emulated MX-64 bus against the real, unmodified dynamixel_sdk client, plus codec vectors
from docs/hardware.md §1.4-1.5 and robustness properties."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    DXL_HIBYTE,
    DXL_HIWORD,
    DXL_LOBYTE,
    DXL_LOWORD,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from contiro_mock_hardware.dynamixel_bus import (
    DynamixelBus,
    DynamixelBusEmulator,
    ServoError,
)
from contiro_mock_hardware.dynamixel_codec import (
    Protocol1Parser,
    Protocol2Parser,
    add_stuffing,
    crc16,
    encode_p1,
    encode_p2_instruction,
    encode_p2_status,
    remove_stuffing,
)
from contiro_mock_hardware.dynamixel_tables import (
    RAD_PER_POSITION_UNIT,
    RAD_S_PER_P1_SPEED_UNIT,
    RAD_S_PER_P2_VELOCITY_UNIT,
    OperatingMode,
    decode_direction_bit10,
    encode_direction_bit10,
    to_signed,
    to_unsigned,
)

IDS = (1, 2, 3, 4)
# 2.0 table addresses (facts §1.3)
P2_TORQUE, P2_LED, P2_HW_ERR, P2_OPMODE = 64, 65, 70, 11
P2_GOAL_CUR, P2_GOAL_VEL, P2_GOAL_POS = 102, 104, 116
P2_PRES_CUR, P2_PRES_VEL, P2_PRES_POS = 126, 128, 132
# 1.0 table addresses (facts §1.2)
P1_TORQUE, P1_GOAL_POS, P1_TORQUE_LIMIT = 24, 30, 34
P1_PRES_POS, P1_PRES_SPEED, P1_PRES_LOAD = 36, 38, 40


@pytest.fixture(autouse=True)
def _patient_sdk(monkeypatch: pytest.MonkeyPatch) -> None:
    """The SDK waits tx_time + 2 * LATENCY_TIMER + 2 ms for a status packet (16 ms latency
    -> ~34 ms). On a loaded test machine (other test processes, the GIL) the emulator thread
    can miss that. A 100 ms latency (as a slow USB adapter would have) keeps the tests
    deterministic; the SDK code itself is untouched. Expected timeouts then take ~0.2 s."""
    import dynamixel_sdk.port_handler

    monkeypatch.setattr(dynamixel_sdk.port_handler, 'LATENCY_TIMER', 100)


class Rig:
    def __init__(self, emu: DynamixelBusEmulator, port: PortHandler, ph: Any) -> None:
        self.emu = emu
        self.bus = emu.bus
        self.port = port
        self.ph = ph  # Protocol1PacketHandler | Protocol2PacketHandler (untyped SDK)


def _open(tmp_path: Path, model: int, **bus_kwargs: object) -> Rig:
    bus = DynamixelBus(model, IDS, **bus_kwargs)  # type: ignore[arg-type]
    emu = DynamixelBusEmulator(bus, link_dir=tmp_path).start()
    port = PortHandler(str(emu.link_path))
    assert port.openPort()
    assert port.setBaudRate(1_000_000)
    return Rig(emu, port, PacketHandler(1.0 if bus.protocol == 1 else 2.0))


def _close(rig: Rig) -> None:
    if rig.port.is_open:
        rig.port.closePort()
    rig.emu.close()


@pytest.fixture
def p2(tmp_path: Path) -> Iterator[Rig]:
    rig = _open(tmp_path, 311, return_delay_time=0)
    yield rig
    _close(rig)


@pytest.fixture
def p1(tmp_path: Path) -> Iterator[Rig]:
    rig = _open(tmp_path, 310, return_delay_time=0)
    yield rig
    _close(rig)


def le32(v: int) -> list[int]:
    return [DXL_LOBYTE(DXL_LOWORD(v)), DXL_HIBYTE(DXL_LOWORD(v)), DXL_LOBYTE(DXL_HIWORD(v)),
            DXL_HIBYTE(DXL_HIWORD(v))]  # fmt: skip


# ================================================================ codec vectors (facts)
def test_p1_checksum_doc_example() -> None:
    # facts §1.4: FF FF 01 05 03 0C 64 AA has CHK DC
    assert encode_p1(0x01, 0x03, bytes([0x0C, 0x64, 0xAA])) == bytes.fromhex('FFFF0105030C64AADC')


def test_p2_crc_doc_examples() -> None:
    # facts §1.5: Ping FF FF FD 00 01 03 00 01 -> CRC 19 4E; Read example -> 1D 15
    assert encode_p2_instruction(1, 0x01) == bytes.fromhex('FFFFFD0001030001194E')
    read = encode_p2_instruction(1, 0x02, bytes([0x84, 0x00, 0x04, 0x00]))
    assert read == bytes.fromhex('FFFFFD000107000284000400' + '1D15')
    assert crc16(b'123456789') == 0xFEE8  # CRC-16/BUYPASS check value


def test_p2_crc_table_matches_sdk() -> None:
    sdk = Protocol2PacketHandler()
    data = bytes(range(256)) * 2
    assert crc16(data) == sdk.updateCRC(0, list(data), len(data))


def test_stuffing_vectors() -> None:
    assert add_stuffing(bytes.fromhex('03FFFFFD00')) == bytes.fromhex('03FFFFFDFD00')
    assert remove_stuffing(bytes.fromhex('03FFFFFDFD00')) == bytes.fromhex('03FFFFFD00')
    pkt = encode_p2_status(1, 0, bytes.fromhex('FFFFFD00'))
    assert pkt[5] | (pkt[6] << 8) == 1 + 1 + 5 + 2  # stuffed length is counted in LEN
    assert bytes.fromhex('FFFFFDFD') in pkt


@given(st.binary(max_size=60), st.integers(0, 252), st.integers(0, 255))
@settings(max_examples=200, deadline=None)
def test_p2_encoder_matches_sdk_tx(params: bytes, dxl_id: int, inst: int) -> None:
    """Our instruction encoder equals what the SDK puts on the wire (stuffing + CRC)."""
    sdk = Protocol2PacketHandler()
    pkt = [0] * (10 + len(params))
    pkt[4], pkt[5], pkt[6], pkt[7] = dxl_id, (len(params) + 3) & 0xFF, (len(params) + 3) >> 8, inst
    pkt[8 : 8 + len(params)] = list(params)
    pkt = sdk.addStuffing(pkt)
    total = (pkt[5] | (pkt[6] << 8)) + 7
    pkt[0:4] = [0xFF, 0xFF, 0xFD, 0x00]
    crc = sdk.updateCRC(0, pkt, total - 2)
    pkt[total - 2 : total] = [crc & 0xFF, crc >> 8]
    assert encode_p2_instruction(dxl_id, inst, params) == bytes(pkt[:total])


@given(st.binary(max_size=80))
def test_stuffing_round_trip(body: bytes) -> None:
    stuffed = add_stuffing(body)
    assert remove_stuffing(stuffed) == body
    # after stuffing, FF FF FD is always followed by FD (no false header)
    for i in range(len(stuffed) - 2):
        if stuffed[i : i + 3] == b'\xff\xff\xfd':
            assert i + 3 < len(stuffed) and stuffed[i + 3] == 0xFD


@given(st.integers(-2048, 2048), st.integers(-(2**31), 2**31 - 1))
def test_raw_encodings_round_trip(v10: int, v32: int) -> None:
    clipped = max(-1023, min(1023, v10))
    assert decode_direction_bit10(encode_direction_bit10(v10)) == clipped
    assert to_signed(to_unsigned(v32, 4), 4) == v32
    assert encode_direction_bit10(-5) == 1024 + 5


# ================================================================ SDK, Protocol 2.0
def test_p2_ping_all_and_missing(p2: Rig) -> None:
    for i in IDS:
        model, res, err = p2.ph.ping(p2.port, i)
        assert (model, res, err) == (311, COMM_SUCCESS, 0)
    _, res, _ = p2.ph.ping(p2.port, 9)
    assert res == COMM_RX_TIMEOUT


def test_p2_broadcast_ping(p2: Rig) -> None:
    found, res = p2.ph.broadcastPing(p2.port)
    assert res == COMM_SUCCESS
    assert sorted(found) == list(IDS)
    assert all(v[0] == 311 for v in found.values())


def test_p2_write_read_and_command(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    assert ph.write1ByteTxRx(port, 2, P2_TORQUE, 1) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 2, P2_GOAL_POS, 3072) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 2, P2_GOAL_POS) == (3072, COMM_SUCCESS, 0)
    cmd = p2.bus.servo(1).command()
    assert cmd.torque_enabled and cmd.operating_mode == OperatingMode.POSITION
    assert cmd.goal_position_rad == pytest.approx(1024 * RAD_PER_POSITION_UNIT)  # +90 deg
    assert not p2.bus.servo(0).command().torque_enabled


def test_p2_present_values_signed(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    p2.bus.servo(0).set_measured(-3.0, velocity_rad_s=-2.0, current_a=-0.5)
    pos, res, _ = ph.read4ByteTxRx(port, 1, P2_PRES_POS)
    vel, _, _ = ph.read4ByteTxRx(port, 1, P2_PRES_VEL)
    cur, _, _ = ph.read2ByteTxRx(port, 1, P2_PRES_CUR)
    assert res == COMM_SUCCESS
    assert to_signed(pos, 4) == 2048 + round(-3.0 / RAD_PER_POSITION_UNIT)
    assert to_signed(vel, 4) == round(-2.0 / RAD_S_PER_P2_VELOCITY_UNIT)
    assert to_signed(cur, 2) == round(-0.5 / 3.36e-3)  # MX-64(2.0): 3.36 mA/unit
    # more than one revolution: 2.0 position is not wrapped
    p2.bus.servo(0).set_measured(4 * math.pi)
    pos, _, _ = ph.read4ByteTxRx(port, 1, P2_PRES_POS)
    assert to_signed(pos, 4) == 2048 + 8192


def test_p2_sync_write_and_sync_read(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    gsw = GroupSyncWrite(port, ph, P2_GOAL_POS, 4)
    for k, i in enumerate(IDS):
        assert gsw.addParam(i, le32(1000 + 500 * k))
    assert gsw.txPacket() == COMM_SUCCESS
    for i in IDS:
        p2.bus.servo(i - 1).set_measured(0.1 * i)
    gsr = GroupSyncRead(port, ph, P2_PRES_POS, 4)
    for i in IDS:
        assert gsr.addParam(i)
    assert gsr.txRxPacket() == COMM_SUCCESS
    for k, i in enumerate(IDS):
        assert gsr.isAvailable(i, P2_PRES_POS, 4)
        assert gsr.getData(i, P2_PRES_POS, 4) == 2048 + round(0.1 * i / RAD_PER_POSITION_UNIT)
        assert ph.read4ByteTxRx(port, i, P2_GOAL_POS)[0] == 1000 + 500 * k


def test_p2_bulk_read_and_bulk_write(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    gbw = GroupBulkWrite(port, ph)
    assert gbw.addParam(1, P2_GOAL_POS, 4, le32(2500))
    assert gbw.addParam(2, P2_LED, 1, [1])
    assert gbw.txPacket() == COMM_SUCCESS
    p2.bus.servo(2).set_measured(0.0, temperature_c=41.0)
    gbr = GroupBulkRead(port, ph)
    assert gbr.addParam(1, P2_GOAL_POS, 4)
    assert gbr.addParam(2, P2_LED, 1)
    assert gbr.addParam(3, 146, 1)  # Present Temperature
    assert gbr.addParam(4, 0, 2)  # Model Number
    assert gbr.txRxPacket() == COMM_SUCCESS
    assert gbr.getData(1, P2_GOAL_POS, 4) == 2500
    assert gbr.getData(2, P2_LED, 1) == 1
    assert gbr.getData(3, 146, 1) == 41
    assert gbr.getData(4, 0, 2) == 311


def test_p2_overload_alert_and_reboot(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    assert ph.write1ByteTxRx(port, 3, P2_TORQUE, 1) == (COMM_SUCCESS, 0)
    p2.bus.inject_hardware_error(3, 'overload')
    hw, res, err = ph.read1ByteTxRx(port, 3, P2_HW_ERR)
    assert res == COMM_SUCCESS
    assert hw == 0x20 and err & 0x80
    assert ph.read1ByteTxRx(port, 3, P2_TORQUE)[0] == 0  # shutdown cleared Torque Enable
    assert not p2.bus.servo(2).command().torque_enabled
    # torque cannot come back before a reboot
    assert ph.write1ByteTxRx(port, 3, P2_TORQUE, 1)[1] & 0x80
    assert ph.read1ByteTxRx(port, 3, P2_TORQUE)[0] == 0
    assert ph.ping(port, 3)[2] & 0x80
    assert ph.ping(port, 2)[2] == 0  # the others are fine
    assert ph.reboot(port, 3) == (COMM_SUCCESS, 0x80)  # answered before rebooting
    hw, res, err = ph.read1ByteTxRx(port, 3, P2_HW_ERR)
    assert (hw, res, err) == (0, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 3, P2_TORQUE, 1) == (COMM_SUCCESS, 0)
    assert p2.bus.servo(2).reboots == 1


def test_p2_overheat_from_measurement(p2: Rig) -> None:
    p2.bus.servo(0).set_measured(0.0, temperature_c=85.0)  # limit 80
    hw, _, err = p2.ph.read1ByteTxRx(p2.port, 1, P2_HW_ERR)
    assert hw == 0x04 and err == 0x80


def test_p2_eeprom_locked_by_torque(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    assert ph.write1ByteTxRx(port, 1, P2_TORQUE, 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, P2_OPMODE, 0) == (COMM_SUCCESS, 7)  # access error
    assert ph.read1ByteTxRx(port, 1, P2_OPMODE)[0] == 3
    assert ph.write1ByteTxRx(port, 1, P2_TORQUE, 0) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, P2_OPMODE, 0) == (COMM_SUCCESS, 0)
    assert p2.bus.servo(0).command().operating_mode == OperatingMode.CURRENT


def test_p2_error_numbers(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    assert ph.write2ByteTxRx(port, 1, P2_PRES_CUR, 5)[1] == 7  # read-only -> access
    assert ph.write2ByteTxRx(port, 1, P2_GOAL_POS, 5)[1] == 5  # half an item -> data length
    assert ph.write4ByteTxRx(port, 1, P2_GOAL_POS, 5000)[1] == 6  # > Max Position Limit
    assert ph.write2ByteTxRx(port, 1, P2_GOAL_CUR, 2000)[1] == 6  # > Current Limit 1941
    assert ph.write4ByteTxRx(port, 1, P2_GOAL_VEL, to_unsigned(-500, 4))[1] == 6  # > 435
    assert ph.write1ByteTxRx(port, 1, P2_OPMODE, 2)[1] == 4  # no such mode -> data range
    assert ph.read1ByteTxRx(port, 1, 700)[1:] == (COMM_SUCCESS, 7)  # beyond the table
    assert ph.write4ByteTxRx(port, 1, P2_GOAL_POS, 4000) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, P2_GOAL_VEL, to_unsigned(-400, 4)) == (COMM_SUCCESS, 0)
    assert p2.bus.servo(0).command().goal_velocity_rad_s == pytest.approx(
        -400 * RAD_S_PER_P2_VELOCITY_UNIT
    )


def test_p2_stuffing_both_directions(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    # Read params FF FF FD 00 get stuffed by the SDK; un-stuffed we see addr 0xFFFF -> access
    # error (7). Without un-stuffing it would be a malformed packet (result fail, 1).
    assert ph.readTxRx(port, 1, 0xFFFF, 0x00FD)[1:] == (COMM_SUCCESS, 7)
    # a status whose data is FF FF FD 00 is stuffed by the emulator, un-stuffed by the SDK
    raw = 0x00FDFFFF
    p2.bus.servo(0).set_measured((raw - 2048) * RAD_PER_POSITION_UNIT)
    assert ph.read4ByteTxRx(port, 1, P2_PRES_POS) == (raw, COMM_SUCCESS, 0)


def test_p2_reg_write_action(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    for i in IDS:
        assert ph.regWriteTxRx(port, i, P2_GOAL_POS, 4, le32(1234)) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, 69)[0] == 1  # Registered Instruction
    assert ph.read4ByteTxRx(port, 1, P2_GOAL_POS)[0] != 1234
    assert ph.action(port, 0xFE) == COMM_SUCCESS  # broadcast: no status
    for i in IDS:
        assert ph.read4ByteTxRx(port, i, P2_GOAL_POS)[0] == 1234
    assert ph.read1ByteTxRx(port, 1, 69)[0] == 0


def test_p2_status_return_level(tmp_path: Path) -> None:
    rig = _open(tmp_path, 311, return_delay_time=0, status_return_level=1)
    try:
        ph, port = rig.ph, rig.port
        assert ph.ping(port, 1)[1] == COMM_SUCCESS
        assert ph.read1ByteTxRx(port, 1, P2_LED)[1] == COMM_SUCCESS
        assert ph.write1ByteTxRx(port, 1, P2_LED, 1)[0] == COMM_RX_TIMEOUT  # no write status
        assert rig.bus.servo(0).register('led') == 1
        assert ph.write1ByteTxRx(port, 1, 68, 0)[0] == COMM_RX_TIMEOUT
        assert ph.read1ByteTxRx(port, 1, P2_LED)[1] == COMM_RX_TIMEOUT  # level 0: ping only
        assert ph.ping(port, 1)[1] == COMM_SUCCESS
    finally:
        _close(rig)


def test_p2_factory_reset_and_clear(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    assert ph.read1ByteTxRx(port, 2, 9)[0] == 0  # rig RDT
    assert ph.factoryReset(port, 2, 0x02) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 9)[0] == 250  # factory RDT, ID kept
    assert ph.write1ByteTxRx(port, 2, 9, 0) == (COMM_SUCCESS, 0)
    p2.bus.servo(1).set_measured(2 * 2 * math.pi + 0.5)
    assert ph.read4ByteTxRx(port, 2, P2_PRES_POS)[0] > 4095
    assert ph.clearMultiTurn(port, 2) == (COMM_SUCCESS, 0)
    pos = ph.read4ByteTxRx(port, 2, P2_PRES_POS)[0]
    assert 0 <= pos <= 4095
    assert pos == 2048 + round(0.5 / RAD_PER_POSITION_UNIT)


def test_p2_indirect_address(p2: Rig) -> None:
    ph, port = p2.ph, p2.port
    # Indirect Address 1..2 -> Present Temperature(146), LED(65)
    assert ph.write2ByteTxRx(port, 1, 168, 146) == (COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, 170, P2_LED) == (COMM_SUCCESS, 0)
    p2.bus.servo(0).set_measured(0.0, temperature_c=33.0)
    assert ph.write1ByteTxRx(port, 1, 225, 1) == (COMM_SUCCESS, 0)  # LED via Indirect Data 2
    assert ph.readTxRx(port, 1, 224, 2)[0] == [33, 1]


def test_p2_firmware_311_speaking_protocol_1(tmp_path: Path) -> None:
    rig = _open(tmp_path, 311, protocol=1, return_delay_time=0)
    try:
        assert rig.ph.getProtocolVersion() == 1.0
        assert rig.ph.ping(rig.port, 4) == (311, COMM_SUCCESS, 0)
        assert rig.ph.read1ByteTxRx(rig.port, 4, 13)[0] == 1  # Protocol Type
    finally:
        _close(rig)


# ================================================================ SDK, Protocol 1.0
def _p1_bulk_read(gbr: GroupBulkRead) -> int:
    """dynamixel_sdk 4.1.0: GroupBulkRead.txPacket passes a 5th argument (fast_option) that
    Protocol1PacketHandler.bulkReadTx does not take (TypeError). Same packet, sent by hand."""
    try:
        return int(gbr.txRxPacket())
    except TypeError:
        gbr.makeParam()
        res = gbr.ph.bulkReadTx(gbr.port, gbr.param, len(gbr.data_dict) * 3)
        if res != COMM_SUCCESS:
            return int(res)
        return int(gbr.rxPacket())


def test_p1_ping_all_and_missing(p1: Rig) -> None:
    for i in IDS:
        assert p1.ph.ping(p1.port, i) == (310, COMM_SUCCESS, 0)
    assert p1.ph.ping(p1.port, 9)[1] == COMM_RX_TIMEOUT


def test_p1_write_read_present_values(p1: Rig) -> None:
    ph, port = p1.ph, p1.port
    assert ph.write1ByteTxRx(port, 1, P1_TORQUE, 1) == (COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, P1_GOAL_POS, 1024) == (COMM_SUCCESS, 0)
    cmd = p1.bus.servo(0).command()
    assert cmd.torque_enabled and cmd.operating_mode == OperatingMode.POSITION
    assert cmd.goal_position_rad == pytest.approx(-1024 * RAD_PER_POSITION_UNIT)
    p1.bus.servo(0).set_measured(-0.5, velocity_rad_s=-1.0, current_a=0.9, load_ratio=-0.25)
    pos = ph.read2ByteTxRx(port, 1, P1_PRES_POS)[0]
    speed = ph.read2ByteTxRx(port, 1, P1_PRES_SPEED)[0]
    load = ph.read2ByteTxRx(port, 1, P1_PRES_LOAD)[0]
    current = ph.read2ByteTxRx(port, 1, 68)[0]
    assert pos == 2048 + round(-0.5 / RAD_PER_POSITION_UNIT)
    assert speed & 0x400 and (speed & 0x3FF) == round(1.0 / RAD_S_PER_P1_SPEED_UNIT)
    assert load == 0x400 | 250  # 25 % CW
    assert current == 2048 + 200  # 4.5 mA/unit
    p1.bus.servo(0).set_measured(math.pi + 0.1)  # joint mode wraps to 0..4095
    assert (
        ph.read2ByteTxRx(port, 1, P1_PRES_POS)[0]
        == (2048 + round((math.pi + 0.1) / RAD_PER_POSITION_UNIT)) % 4096
    )


def test_p1_torque_mode_command(p1: Rig) -> None:
    ph, port = p1.ph, p1.port
    assert ph.write1ByteTxRx(port, 2, 70, 1) == (COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 2, 71, 1024 | 100) == (COMM_SUCCESS, 0)  # CW 100 units
    cmd = p1.bus.servo(1).command()
    assert cmd.operating_mode == OperatingMode.CURRENT
    assert cmd.goal_current_a == pytest.approx(-0.45)


def test_p1_sync_write_and_bulk_read(p1: Rig) -> None:
    ph, port = p1.ph, p1.port
    gsw = GroupSyncWrite(port, ph, P1_GOAL_POS, 2)
    for k, i in enumerate(IDS):
        assert gsw.addParam(i, [DXL_LOBYTE(1000 + 100 * k), DXL_HIBYTE(1000 + 100 * k)])
    assert gsw.txPacket() == COMM_SUCCESS
    for i in IDS:
        p1.bus.servo(i - 1).set_measured(-0.2 * i)
    gbr = GroupBulkRead(port, ph)
    for i in IDS:
        assert gbr.addParam(i, P1_GOAL_POS, 8)  # goal, moving speed, torque limit, present
    assert _p1_bulk_read(gbr) == COMM_SUCCESS
    for k, i in enumerate(IDS):
        assert gbr.getData(i, P1_GOAL_POS, 2) == 1000 + 100 * k
        assert gbr.getData(i, P1_TORQUE_LIMIT, 2) == 1023
        assert gbr.getData(i, P1_PRES_POS, 2) == 2048 + round(-0.2 * i / RAD_PER_POSITION_UNIT)


def test_p1_overload_bits_and_recovery(p1: Rig) -> None:
    ph, port = p1.ph, p1.port
    assert ph.write1ByteTxRx(port, 4, P1_TORQUE, 1) == (COMM_SUCCESS, 0)
    p1.bus.inject_hardware_error(4, 'overload')
    limit, res, err = ph.read2ByteTxRx(port, 4, P1_TORQUE_LIMIT)
    assert res == COMM_SUCCESS and err == 0x20  # overload bit
    assert limit == 0  # Alarm Shutdown(36) includes overload -> Torque Limit 0
    assert not p1.bus.servo(3).command().torque_enabled
    assert ph.read2ByteTxRx(port, 3, P1_TORQUE_LIMIT)[2] == 0
    assert ph.write2ByteTxRx(port, 4, P1_TORQUE_LIMIT, 1023) == (COMM_SUCCESS, 0)
    assert p1.bus.servo(3).command().torque_enabled
    p1.bus.servo(3).set_measured(0.0, temperature_c=90.0)
    assert ph.ping(port, 4)[2] == 0x04  # overheating bit (Alarm Shutdown includes it too)
    assert p1.bus.servo(3).register('torque_limit') == 0


def test_p1_error_bits(p1: Rig) -> None:
    ph, port = p1.ph, p1.port
    assert ph.write2ByteTxRx(port, 1, P1_PRES_POS, 5)[1] == 0x08  # read-only -> range
    assert ph.write2ByteTxRx(port, 1, P1_GOAL_POS, 5000)[1] == 0x08  # > 4095 in joint mode
    assert ph.write2ByteTxRx(port, 1, 6, 1000) == (COMM_SUCCESS, 0)  # CW angle limit
    assert ph.write2ByteTxRx(port, 1, 8, 3000) == (COMM_SUCCESS, 0)  # CCW angle limit
    assert ph.write2ByteTxRx(port, 1, P1_GOAL_POS, 3500)[1] == 0x02  # angle limit, clamped
    assert ph.read2ByteTxRx(port, 1, P1_GOAL_POS)[0] == 3000
    # 1.0 may write half of a 2-byte item
    assert ph.write1ByteTxRx(port, 1, P1_GOAL_POS, 0x10) == (COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 1, P1_GOAL_POS)[0] == 0x0B10
    # EEPROM is not locked by torque on 1.0
    assert ph.write1ByteTxRx(port, 1, P1_TORQUE, 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 11, 75) == (COMM_SUCCESS, 0)


def test_p1_modes_from_angle_limits(p1: Rig) -> None:
    ph, port = p1.ph, p1.port
    assert ph.write2ByteTxRx(port, 1, 8, 0) == (COMM_SUCCESS, 0)  # CW = CCW = 0: wheel
    assert ph.write2ByteTxRx(port, 1, 32, 1024 | 200) == (COMM_SUCCESS, 0)
    cmd = p1.bus.servo(0).command()
    assert cmd.operating_mode == OperatingMode.VELOCITY
    assert cmd.goal_velocity_rad_s == pytest.approx(-200 * RAD_S_PER_P1_SPEED_UNIT)
    assert ph.write2ByteTxRx(port, 2, 6, 4095) == (COMM_SUCCESS, 0)  # both 4095: multi-turn
    assert p1.bus.servo(1).command().operating_mode == OperatingMode.EXTENDED_POSITION
    assert ph.write2ByteTxRx(port, 2, P1_GOAL_POS, to_unsigned(-8192, 2)) == (COMM_SUCCESS, 0)
    p1.bus.servo(1).set_measured(-2 * 2 * math.pi)
    assert to_signed(ph.read2ByteTxRx(port, 2, P1_PRES_POS)[0], 2) == 2048 - 8192


def test_p1_reg_write_action_and_protocol_limits(p1: Rig) -> None:
    ph, port = p1.ph, p1.port
    assert ph.regWriteTxRx(port, 2, 25, 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 25)[0] == 0
    assert ph.read1ByteTxRx(port, 2, 44)[0] == 1  # Registered
    assert ph.action(port, 2) == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 2, 25)[0] == 1
    assert ph.action(port, 2) == COMM_SUCCESS
    # 1.0 has no reboot; an unknown instruction gets the instruction error bit
    assert ph.reboot(port, 2)[0] != COMM_SUCCESS
    p1.port.writePort(list(encode_p1(2, 0x08)))
    p1.port.setPacketTimeout(6)
    rx, res = ph.rxPacket(p1.port)
    assert res == COMM_SUCCESS and rx[4] == 0x40


# ================================================================ robustness
def _ping(protocol: int, dxl_id: int = 1) -> bytes:
    return encode_p1(dxl_id, 1) if protocol == 1 else encode_p2_instruction(dxl_id, 1)


def _status_parser(protocol: int) -> Protocol1Parser | Protocol2Parser:
    return Protocol1Parser(1.0) if protocol == 1 else Protocol2Parser(1.0)


@pytest.mark.parametrize('protocol', [1, 2])
@given(garbage=st.lists(st.binary(min_size=1, max_size=64), max_size=8))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_random_bytes_never_crash_and_ping_still_answered(
    protocol: int, garbage: list[bytes]
) -> None:
    bus = DynamixelBus(310 if protocol == 1 else 311, IDS, return_delay_time=0)
    t = 0.0
    for chunk in garbage:
        bus.handle_bytes(chunk, now_s=t)  # must not raise
        t += 0.001
    replies = bus.handle_bytes(_ping(protocol), now_s=t + 1.0)  # after the receive timeout
    assert [r.dxl_id for r in replies] == [1]
    pkt = _status_parser(protocol).feed(replies[0].data, 0.0)
    assert len(pkt) == 1 and pkt[0].valid


@pytest.mark.parametrize('protocol', [1, 2])
@given(cut=st.integers(1, 13), dxl_id=st.sampled_from(IDS))
@settings(max_examples=60, deadline=None)
def test_truncated_packet_then_ping(protocol: int, cut: int, dxl_id: int) -> None:
    bus = DynamixelBus(310 if protocol == 1 else 311, IDS, return_delay_time=0)
    if protocol == 1:
        full = encode_p1(dxl_id, 0x02, bytes([36, 2]))
    else:
        full = encode_p2_instruction(dxl_id, 0x02, bytes([132, 0, 4, 0]))
    part = full[: min(cut, len(full) - 1)]
    assert bus.handle_bytes(part, now_s=0.0) == []
    replies = bus.handle_bytes(_ping(protocol, dxl_id), now_s=0.5)
    assert [r.dxl_id for r in replies] == [dxl_id]


@pytest.mark.parametrize('protocol', [1, 2])
def test_bad_checksum_gets_error_status_bad_id_gets_nothing(protocol: int) -> None:
    bus = DynamixelBus(310 if protocol == 1 else 311, IDS, return_delay_time=0)
    bad = bytearray(_ping(protocol, 2))
    bad[-1] ^= 0x5A
    replies = bus.handle_bytes(bytes(bad), now_s=0.0)
    assert len(replies) == 1
    (status,) = _status_parser(protocol).feed(replies[0].data, 0.0)
    err = status.code if protocol == 1 else status.params[0]
    assert err == (0x10 if protocol == 1 else 3)
    assert bus.handle_bytes(_ping(protocol, 77), now_s=1.0) == []  # not mine
    assert bus.handle_bytes(_ping(protocol, 0xFE)[:-1] + b'\x00', now_s=2.0) == []  # broadcast
    assert bus.bad_packets == 2


def test_return_delay_time_honoured_in_order() -> None:
    bus = DynamixelBus(311, IDS)  # factory RDT 250 = 500 us
    bus.servo(2).write(9, bytes([10]))  # ID 3: 20 us
    bulk = b''.join(bytes([i, 132, 0, 4, 0]) for i in (4, 3, 1))
    replies = bus.handle_bytes(encode_p2_instruction(0xFE, 0x92, bulk), now_s=0.0)
    assert [r.dxl_id for r in replies] == [4, 3, 1]
    assert [r.delay_s for r in replies] == pytest.approx([500e-6, 20e-6, 500e-6])

    class FakeDevice:
        name = 'fake'

        def __init__(self, incoming: bytes) -> None:
            self.incoming = incoming
            self.log: list[tuple[str, object]] = []

        def open(self) -> FakeDevice:
            return self

        def read(self, timeout_s: float = 0.0) -> bytes:
            data, self.incoming = self.incoming, b''
            return data

        def write(self, data: bytes) -> int:
            self.log.append(('write', len(data)))
            return len(data)

    dev = FakeDevice(encode_p2_instruction(0xFE, 0x92, bulk))
    sleeps: list[float] = []

    def fake_sleep(s: float) -> None:
        dev.log.append(('sleep', s))
        sleeps.append(s)

    emu = DynamixelBusEmulator(bus, dev, sleep=fake_sleep)  # type: ignore[arg-type]
    assert emu.poll() == 3
    assert [k for k, _ in dev.log] == ['sleep', 'write'] * 3
    assert sleeps == pytest.approx([500e-6, 20e-6, 500e-6])


def test_garbage_over_the_pty_then_sdk_ping(p2: Rig) -> None:
    assert p2.port.ser is not None
    p2.port.ser.write(bytes.fromhex('FFFFFD0001FF00') + bytes(range(40)))  # LEN 255: stalls
    time.sleep(0.05)  # > the 10 ms receive timeout of the emulated servo
    assert p2.ph.ping(p2.port, 1) == (311, COMM_SUCCESS, 0)
    assert p2.emu.errors == 0


def test_fault_injection_corrupts_status(p2: Rig) -> None:
    from contiro_mock_hardware.pty_device import FaultConfig

    p2.emu.device.set_faults(FaultConfig(drop_probability=1.0))
    assert p2.ph.ping(p2.port, 1)[1] == COMM_RX_TIMEOUT
    p2.emu.device.set_faults(FaultConfig())
    assert p2.ph.ping(p2.port, 1)[1] == COMM_SUCCESS


def test_unplug_replug_with_sdk(p2: Rig) -> None:
    ph = p2.ph
    assert ph.ping(p2.port, 1)[1] == COMM_SUCCESS
    p2.emu.unplug()
    assert not p2.emu.link_path.exists()
    with pytest.raises(Exception):  # noqa: B017  (pyserial SerialException / OSError EIO)
        for _ in range(3):
            ph.ping(p2.port, 1)
    p2.port.is_using = False
    p2.port.closePort()
    p2.emu.replug()
    port = PortHandler(str(p2.emu.link_path))
    assert port.openPort()
    try:
        assert ph.ping(port, 1) == (311, COMM_SUCCESS, 0)
        assert ph.ping(port, 4) == (311, COMM_SUCCESS, 0)
    finally:
        port.closePort()


def test_physics_interface_validation() -> None:
    bus = DynamixelBus(311, IDS)
    with pytest.raises(ValueError, match='position_rad'):
        bus.servo(0).set_measured(math.nan)
    with pytest.raises(ValueError, match='kind'):
        bus.inject_hardware_error(1, 'gremlins')
    with pytest.raises(ValueError, match='index'):
        bus.servo(4)
    with pytest.raises(ValueError, match='ID 9'):
        bus.servo_by_id(9)
    with pytest.raises(ValueError, match='model_number'):
        DynamixelBus(12)
    with pytest.raises(ValueError, match='1.0 firmware'):
        DynamixelBus(310).inject_hardware_error(1, 'motor_encoder')
    assert bus.servo(0).write(64, b'') is ServoError.DATA_LENGTH
    assert [c.dxl_id for c in bus.commands()] == list(IDS)


_INSTRUCTIONS = [0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08, 0x10, 0x55, 0x82, 0x83, 0x8A, 0x92, 0x93]


@pytest.mark.parametrize('protocol', [1, 2])
@given(
    packets=st.lists(
        st.tuples(
            st.sampled_from([1, 2, 3, 4, 7, 0xFE]),
            st.one_of(st.sampled_from(_INSTRUCTIONS), st.integers(0, 255)),
            st.binary(max_size=40),
        ),
        min_size=1,
        max_size=6,
    )
)
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_random_valid_packets_never_crash(
    protocol: int, packets: list[tuple[int, int, bytes]]
) -> None:
    """Well-framed packets with random instructions/parameters (the parser accepts them, so
    every handler sees odd parameter counts, addresses and values)."""
    bus = DynamixelBus(310 if protocol == 1 else 311, IDS, return_delay_time=0)
    t = 0.0
    for dxl_id, inst, params in packets:
        if protocol == 1:
            pkt = encode_p1(dxl_id, inst, params)
        else:
            pkt = encode_p2_instruction(dxl_id, inst, params)
        for reply in bus.handle_bytes(pkt, now_s=t):
            (status,) = _status_parser(protocol).feed(reply.data, 0.0)
            assert status.valid
        t += 1.0
    for s in bus.servos:  # whatever the packets did (even new IDs), a ping is answered
        replies = bus.handle_bytes(_ping(protocol, s.dxl_id), now_s=t)
        assert s.dxl_id in [r.dxl_id for r in replies]
        t += 1.0


def test_p2_unicast_action_status_flag() -> None:
    for flag, expected in ((True, 1), (False, 0)):
        bus = DynamixelBus(311, IDS, p2_action_status=flag)
        bus.handle_bytes(encode_p2_instruction(1, 0x04, bytes([65, 0, 1])), now_s=0.0)
        replies = bus.handle_bytes(encode_p2_instruction(1, 0x05), now_s=1.0)
        assert len(replies) == expected
        assert bus.servo(0).register('led') == 1


def test_poll_mode_and_thread_stop(tmp_path: Path) -> None:
    bus = DynamixelBus(311, IDS, return_delay_time=0)
    emu = DynamixelBusEmulator(bus, link_dir=tmp_path)  # not started: the caller polls
    port = PortHandler(str(emu.link_path))
    ph = PacketHandler(2.0)
    try:
        assert port.openPort()
        bus.servo(1).set_measured(0.25)
        assert ph.readTx(port, 2, P2_PRES_POS, 4) == COMM_SUCCESS
        assert emu.poll(0.5) == 1
        data, res, err = ph.readRx(port, 2, 4)
        assert (res, err) == (COMM_SUCCESS, 0)
        assert data[0] | (data[1] << 8) == 2048 + round(0.25 / RAD_PER_POSITION_UNIT)
        emu.start()
        assert ph.ping(port, 3)[1] == COMM_SUCCESS
        emu.stop()
        assert emu._thread is None
        assert ph.ping(port, 3)[1] == COMM_RX_TIMEOUT  # nobody serves any more
        emu.start()
        assert ph.ping(port, 3)[1] == COMM_SUCCESS
    finally:
        port.closePort()
        emu.close()
    assert not emu.link_path.exists()


def test_p1_sdk_ping_needs_read_permission(tmp_path: Path) -> None:
    """The servo answers PING at any Status Return Level, but the SDK's 1.0 ping() also reads
    the model number, which level 0 does not answer: ping() then reports a timeout."""
    rig = _open(tmp_path, 310, return_delay_time=0, status_return_level=0)
    try:
        assert rig.ph.ping(rig.port, 1)[1] == COMM_RX_TIMEOUT
        rig.port.writePort(list(encode_p1(1, 0x01)))
        rig.port.setPacketTimeout(6)
        rx, res = rig.ph.rxPacket(rig.port)
        assert res == COMM_SUCCESS and rx[2] == 1 and rx[4] == 0
    finally:
        _close(rig)


def test_p1_input_voltage_bit_is_live_not_latched() -> None:
    bus = DynamixelBus(310, IDS, return_delay_time=0)
    servo = bus.servo(0)
    servo.set_measured(0.0, voltage_v=5.0)  # below Min Voltage Limit 6.0 V (60)
    (status,) = Protocol1Parser().feed(bus.handle_bytes(_ping(1), now_s=0.0)[0].data, 0.0)
    assert status.code == 0x01
    assert servo.register('torque_limit') == 1023  # not in Alarm Shutdown(36)
    servo.set_measured(0.0, voltage_v=12.0)
    (status,) = Protocol1Parser().feed(bus.handle_bytes(_ping(1), now_s=1.0)[0].data, 0.0)
    assert status.code == 0


def test_plant_thread_and_sdk_concurrently(p2: Rig) -> None:
    import threading

    stop = threading.Event()
    values = [0.1 * k for k in range(10)]

    def plant() -> None:
        k = 0
        while not stop.is_set():
            for s in p2.bus.servos:
                s.set_measured(values[k % len(values)])
                s.command()
            k += 1
            time.sleep(0.0005)  # a plant steps at a rate, it does not spin

    th = threading.Thread(target=plant)
    th.start()
    try:
        allowed = {2048 + round(v / RAD_PER_POSITION_UNIT) for v in values}
        gsr = GroupSyncRead(p2.port, p2.ph, P2_PRES_POS, 4)
        for i in IDS:
            gsr.addParam(i)
        for _ in range(30):
            assert gsr.txRxPacket() == COMM_SUCCESS
            assert {gsr.getData(i, P2_PRES_POS, 4) for i in IDS} <= allowed
    finally:
        stop.set()
        th.join()
    assert p2.emu.errors == 0


@pytest.mark.parametrize('protocol', [1, 2])
def test_host_cycles_count_a_write_then_a_read(protocol: int) -> None:
    """The lockstep mock steps on these: only a write followed by a read is a host cycle (a
    read alone, a second read, a ping or a corrupt write are not)."""
    bus = DynamixelBus(310 if protocol == 1 else 311, IDS, return_delay_time=0)
    if protocol == 1:
        write = encode_p1(1, 0x03, bytes([P1_GOAL_POS, 0x00, 0x08]))
        read = encode_p1(1, 0x02, bytes([P1_PRES_POS, 2]))
    else:
        write = encode_p2_instruction(1, 0x03, bytes([P2_GOAL_POS, 0, 0, 8, 0, 0]))
        read = encode_p2_instruction(1, 0x02, bytes([P2_PRES_POS, 0, 4, 0]))
    corrupt = bytearray(write)
    corrupt[-1] ^= 0x5A
    for data, cycles in [
        (read, 0),
        (write, 0),
        (_ping(protocol, 1), 0),
        (read, 1),
        (read, 1),
        (bytes(corrupt), 1),
        (read, 1),
        (write, 1),
        (write, 1),
        (read, 2),
    ]:
        bus.handle_bytes(data, now_s=0.0)
        assert bus.host_cycles == cycles
    assert bus.host_cycle_event.is_set()
