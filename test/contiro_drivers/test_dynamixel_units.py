"""Tests for contiro_drivers.dynamixel_units (MX-64 raw <-> SI, both firmwares)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_drivers import dynamixel_units as dx

UNIT = 2.0 * math.pi / 4096


# --------------------------------------------------------------------------- two's complement


def test_twos_complement_hand_values() -> None:
    assert dx.to_signed(0xFFFFFFFF, 32) == -1
    assert dx.to_signed(0x80000000, 32) == -(2**31)
    assert dx.to_signed(0x7FFFFFFF, 32) == 2**31 - 1
    assert dx.to_signed(0x8000, 16) == -32768
    assert dx.to_signed(0x7FFF, 16) == 32767
    assert dx.to_signed(0xFF, 8) == -1
    assert dx.from_signed(-1, 16) == 0xFFFF
    assert dx.from_signed(-(2**31), 32) == 0x80000000
    np.testing.assert_array_equal(dx.to_signed([0, 1, 0xFFFE], 16), [0, 1, -2])
    with pytest.raises(ValueError, match='unsigned 16-bit'):
        dx.to_signed(0x10000, 16)
    with pytest.raises(ValueError, match='signed 16-bit'):
        dx.from_signed(32768, 16)
    with pytest.raises(ValueError, match='bits'):
        dx.to_signed(0, 12)
    with pytest.raises(ValueError, match='integer'):
        dx.to_signed(1.5, 16)


@settings(max_examples=200, deadline=None)
@given(bits=st.sampled_from([8, 16, 32]), data=st.data())
def test_twos_complement_round_trip(bits: int, data: st.DataObject) -> None:
    v = data.draw(st.integers(-(1 << (bits - 1)), (1 << (bits - 1)) - 1))
    u = int(dx.from_signed(v, bits))
    assert 0 <= u < 1 << bits
    assert u == int.from_bytes(v.to_bytes(bits // 8, 'little', signed=True), 'little')
    assert int(dx.to_signed(u, bits)) == v


# --------------------------------------------------------------------------- bit-10 direction


def test_bit10_hand_values() -> None:
    np.testing.assert_array_equal(
        dx.decode_bit10_signed([0, 1, 1023, 1024, 1025, 2047]), [0, 1, 1023, 0, -1, -1023]
    )
    np.testing.assert_array_equal(dx.encode_bit10_signed([0, 5, -1, -1023]), [0, 5, 1025, 2047])
    with pytest.raises(ValueError, match='bit-10'):
        dx.decode_bit10_signed(2048)
    with pytest.raises(ValueError, match='bit-10'):
        dx.encode_bit10_signed(-1024)


@settings(max_examples=200, deadline=None)
@given(v=st.integers(-1023, 1023))
def test_bit10_round_trip(v: int) -> None:
    raw = int(dx.encode_bit10_signed(v))
    assert 0 <= raw <= 2047
    assert bool(raw & 0x400) == (v < 0)  # CW sets bit 10
    assert int(dx.decode_bit10_signed(raw)) == v


def test_p1_speed_and_load_signs() -> None:
    k = 0.114 * 2 * math.pi / 60
    np.testing.assert_allclose(dx.p1_speed_raw_to_rad_s([100, 1124, 1024]), [100 * k, -100 * k, 0])
    # 0.1 %/unit (facts tables): 1000 = 100 %, the bit-10 direction gives the sign
    np.testing.assert_allclose(dx.p1_load_raw_to_fraction([1000, 2024, 500]), [1, -1, 0.5])
    assert float(dx.p1_load_raw_to_nm(1000 + 1024)) == pytest.approx(-6.0)


# --------------------------------------------------------------------------- Protocol 1.0


def test_p1_position_zero_and_ends() -> None:
    np.testing.assert_allclose(
        dx.p1_position_raw_to_rad([2048, 0, 4095, 3072]),
        [0.0, -math.pi, math.pi - UNIT, math.pi / 2],
    )
    assert float(dx.p1_position_raw_to_rad(2048, zero_raw=1000)) == pytest.approx(1048 * UNIT)
    # multi-turn: signed 16-bit words
    assert float(dx.p1_position_raw_to_rad(0xFFFF, multi_turn=True)) == pytest.approx(-2049 * UNIT)
    with pytest.raises(ValueError, match='position raw'):
        dx.p1_position_raw_to_rad(4096)
    with pytest.raises(ValueError, match='multi-turn'):
        dx.p1_position_raw_to_rad(28673, multi_turn=True)


@settings(max_examples=200, deadline=None)
@given(angle=st.floats(-math.pi, math.pi - UNIT, allow_nan=False))
def test_p1_position_round_trip(angle: float) -> None:
    raw = dx.p1_rad_to_goal_position_raw(angle)
    assert 0 <= int(raw) <= 4095
    assert abs(float(dx.p1_position_raw_to_rad(raw)) - angle) <= UNIT / 2 + 1e-12


def test_p1_goal_position_range() -> None:
    with pytest.raises(ValueError, match='clip=True'):
        dx.p1_rad_to_goal_position_raw(4.0)
    assert int(dx.p1_rad_to_goal_position_raw(4.0, clip=True)) == 4095
    with pytest.raises(ValueError, match='finite'):
        dx.p1_rad_to_goal_position_raw(math.nan)


def test_p1_current_hand_value() -> None:
    # facts 1.2: 2148 = 450 mA, idle 2048 = 0
    np.testing.assert_allclose(dx.p1_current_raw_to_a([2148, 2048, 1948]), [0.45, 0.0, -0.45])


@settings(max_examples=200, deadline=None)
@given(torque=st.floats(-6.7, 6.7, allow_nan=False))
def test_p1_goal_torque_round_trip(torque: float) -> None:
    raw = int(dx.p1_torque_nm_to_goal_torque_raw(torque))
    assert 0 <= raw <= 2047
    if abs(torque) > 0.01:
        assert bool(raw & 0x400) == (torque < 0)
    step = 4.5e-3 * dx.TORQUE_CONSTANT_NM_PER_A
    assert abs(float(dx.p1_goal_torque_raw_to_nm(raw)) - torque) <= step / 2 + 1e-12


def test_p1_goal_torque_limits() -> None:
    max_nm = 1023 * 4.5e-3 * dx.TORQUE_CONSTANT_NM_PER_A
    with pytest.raises(ValueError, match='goal torque'):
        dx.p1_torque_nm_to_goal_torque_raw(max_nm + 0.01)
    np.testing.assert_array_equal(
        dx.p1_torque_nm_to_goal_torque_raw([100.0, -100.0], clip=True), [1023, 2047]
    )
    # 1 N*m with k_t = 1 N*m/A -> 1 A -> 222.2 -> 222 units
    assert int(dx.p1_torque_nm_to_goal_torque_raw(1.0, 1.0)) == 222
    with pytest.raises(ValueError, match='torque_constant'):
        dx.p1_torque_nm_to_goal_torque_raw(1.0, 0.0)


def test_p1_torque_limit() -> None:
    assert int(dx.p1_torque_limit_fraction_to_raw(1.0)) == 1000
    assert int(dx.p1_torque_limit_fraction_to_raw(0.5)) == 500
    assert float(dx.p1_torque_limit_raw_to_fraction(1000)) == 1.0
    with pytest.raises(ValueError, match='torque limit'):
        dx.p1_torque_limit_fraction_to_raw(1.2)
    # the emanual's "1023 is about 100 %" reading is available as an override
    assert int(dx.p1_torque_limit_fraction_to_raw(1.0, full_scale_raw=1023)) == 1023
    assert float(dx.p1_load_raw_to_fraction(1500, full_scale_raw=1000)) == pytest.approx(-0.476)
    with pytest.raises(ValueError, match='full_scale_raw'):
        dx.p1_load_raw_to_nm(0, full_scale_raw=0)


# --------------------------------------------------------------------------- 2.0 firmware


def test_torque_constant_is_derived_from_stall_point() -> None:
    assert pytest.approx(6.0 / 4.1) == dx.TORQUE_CONSTANT_NM_PER_A
    assert float(dx.current_a_to_torque_nm(4.1)) == pytest.approx(6.0)
    assert float(dx.torque_nm_to_current_a(6.0)) == pytest.approx(4.1)


def test_p2_hand_values() -> None:
    assert float(dx.p2_position_raw_to_rad(2048)) == 0.0
    assert float(dx.p2_position_raw_to_rad(0xFFFFFFFF)) == pytest.approx(-2049 * UNIT)
    assert float(dx.p2_position_raw_to_rad(-1, signed=True)) == pytest.approx(-2049 * UNIT)
    assert float(dx.p2_position_raw_to_rad(2048 + 4096 * 3)) == pytest.approx(6 * math.pi)
    rpm = 2 * math.pi / 60
    assert float(dx.p2_velocity_raw_to_rad_s(1)) == pytest.approx(0.229 * rpm)
    assert float(dx.p2_velocity_raw_to_rad_s(0xFFFFFFFF)) == pytest.approx(-0.229 * rpm)
    assert float(dx.p2_current_raw_to_a(0xFFFF)) == pytest.approx(-3.36e-3)
    assert float(dx.p2_current_raw_to_a(1941)) == pytest.approx(6.52176)
    assert float(dx.p2_current_raw_to_torque_nm(1000, 1.0)) == pytest.approx(3.36)


@settings(max_examples=200, deadline=None)
@given(angle=st.floats(-200.0, 200.0, allow_nan=False))
def test_p2_extended_position_round_trip(angle: float) -> None:
    raw = dx.p2_rad_to_goal_position_raw(angle, extended=True)
    word = dx.from_signed(raw, 32)  # what goes on the wire
    back = float(dx.p2_position_raw_to_rad(word))
    assert abs(back - angle) <= UNIT / 2 + 1e-9


@settings(max_examples=200, deadline=None)
@given(current=st.floats(-6.5, 6.5, allow_nan=False))
def test_p2_goal_current_round_trip(current: float) -> None:
    raw = int(dx.p2_current_a_to_goal_current_raw(current))
    assert abs(raw) <= 1941
    word = int(dx.from_signed(raw, 16))
    assert abs(float(dx.p2_current_raw_to_a(word)) - current) <= 3.36e-3 / 2 + 1e-12


def test_p2_command_limits_and_velocity() -> None:
    with pytest.raises(ValueError, match='goal current'):
        dx.p2_current_a_to_goal_current_raw(7.0)
    assert int(dx.p2_current_a_to_goal_current_raw(7.0, clip=True)) == 1941
    assert int(dx.p2_torque_nm_to_goal_current_raw(-1.0, 1.0, limit_raw=100, clip=True)) == -100
    with pytest.raises(ValueError, match='p2 goal position'):
        dx.p2_rad_to_goal_position_raw(4.0)
    v = dx.p2_rad_s_to_goal_velocity_raw([1.0, -1.0])
    np.testing.assert_array_equal(v, [42, -42])  # 1 rad/s / 0.02398 = 41.7
    np.testing.assert_allclose(dx.p2_velocity_raw_to_rad_s(v, signed=True), [1.0, -1.0], atol=0.013)


@settings(max_examples=200, deadline=None)
@given(
    c=st.integers(-(2**15), 2**15 - 1),
    v=st.integers(-(2**31), 2**31 - 1),
    p=st.integers(-(2**31), 2**31 - 1),
)
def test_present_block_decode(c: int, v: int, p: int) -> None:
    block = struct.pack('<hii', c, v, p)
    assert dx.decode_present_block(block) == (c, v, p)
    cur, vel, pos = dx.decode_present_blocks(np.frombuffer(block, dtype=np.uint8))
    assert (int(cur), int(vel), int(pos)) == (c, v, p)


def test_present_blocks_vectorised_and_layout() -> None:
    rng = np.random.default_rng(3)
    blocks = rng.integers(0, 256, size=(5, 4, 10))
    cur, vel, pos = dx.decode_present_blocks(blocks)
    assert cur.shape == vel.shape == pos.shape == (5, 4)
    for idx in np.ndindex(5, 4):
        want = (int(cur[idx]), int(vel[idx]), int(pos[idx]))
        assert dx.decode_present_block(bytes(blocks[idx].astype(np.uint8))) == want
    with pytest.raises(ValueError, match='10 bytes'):
        dx.decode_present_block(bytes(9))
    with pytest.raises(ValueError, match='shape'):
        dx.decode_present_blocks(np.zeros((3, 9), dtype=np.uint8))
    t = dx.ControlTableP2
    assert t.ADDR_PRESENT_BLOCK == t.ADDR_PRESENT_CURRENT == 126
    assert t.ADDR_PRESENT_VELOCITY == t.ADDR_PRESENT_CURRENT + t.LEN_PRESENT_CURRENT
    assert t.ADDR_PRESENT_POSITION == t.ADDR_PRESENT_VELOCITY + t.LEN_PRESENT_VELOCITY
    assert t.LEN_PRESENT_BLOCK == t.ADDR_PRESENT_POSITION + t.LEN_PRESENT_POSITION - 126 == 10


def test_control_table_addresses_from_facts() -> None:
    p1, p2 = dx.ControlTableP1, dx.ControlTableP2
    assert (p1.MODEL_NUMBER, p2.MODEL_NUMBER) == (310, 311)
    assert (p1.ADDR_TORQUE_ENABLE, p1.ADDR_GOAL_POSITION, p1.ADDR_PRESENT_POSITION) == (24, 30, 36)
    assert (p1.ADDR_TORQUE_CTRL_MODE_ENABLE, p1.ADDR_GOAL_TORQUE, p1.ADDR_TORQUE_LIMIT) == (
        70,
        71,
        34,
    )
    assert (p1.ADDR_PRESENT_SPEED, p1.ADDR_PRESENT_LOAD, p1.ADDR_CURRENT) == (38, 40, 68)
    assert (p2.ADDR_TORQUE_ENABLE, p2.ADDR_GOAL_POSITION, p2.ADDR_PRESENT_POSITION) == (
        64,
        116,
        132,
    )
    assert (p2.ADDR_OPERATING_MODE, p2.ADDR_GOAL_CURRENT, p2.ADDR_HARDWARE_ERROR_STATUS) == (
        11,
        102,
        70,
    )
    assert (p2.LEN_GOAL_POSITION, p2.LEN_GOAL_CURRENT, p2.LEN_PRESENT_CURRENT) == (4, 2, 2)
    # P1 bulk-read block 36..43 covers position, speed, load, voltage, temperature
    end = p1.ADDR_PRESENT_TEMPERATURE + p1.LEN_PRESENT_TEMPERATURE
    assert end - p1.ADDR_PRESENT_BLOCK == p1.LEN_PRESENT_BLOCK


def test_vectorised_shapes_preserved() -> None:
    raw = np.array([[2048, 0], [4095, 1024]])
    assert dx.p1_position_raw_to_rad(raw).shape == (2, 2)
    assert dx.p1_speed_raw_to_rad_s(raw % 2048).shape == (2, 2)
    assert dx.p2_velocity_raw_to_rad_s(np.zeros((3, 4), dtype=np.uint32)).shape == (3, 4)
