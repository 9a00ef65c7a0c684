"""Dynamixel MX-64 control tables and unit constants for the bus emulator (ROS-free).

All figures come from docs/hardware.md:
- §1.2 Protocol 1.0 firmware (model 310) control table,
- §1.3 2.0 firmware (model 311) control table,
- §1.4 / §1.5 status error bits and error numbers.

This module is deliberately independent of ``contiro_drivers``: the drivers are written from
the same facts by someone else, and the emulator must not share their mistakes.

Unit choices worth knowing (each from the facts file):
- Position: 4096 units per revolution (0.088 deg/unit) on both firmwares.
- Protocol 1.0 speed: the Moving Speed page gives ~0.114 rpm/unit, the Present Speed page
  ~0.11 rpm/unit (DWB uses 0.11). The firmware has one unit; we use 0.114 rpm for both.
- Protocol 1.0 Current(68) and Goal Torque(71): 4.5 mA/unit (Current is offset by 2048).
- Protocol 1.0 Present Load(40): 0.1 % of max torque per unit, bit 10 = CW direction.
- 2.0 Present/Goal Current: **3.36 mA/unit** for MX-64(2.0). The 2.69 mA figure that appears
  in some code (DWB) is the XM430 unit, see the caveat in docs/hardware.md §1.3.
- 2.0 velocity: 0.229 rpm/unit (SDK's mx_64.model rounds to 0.0239691227 rad/s/unit; we use
  0.229 rpm exactly = 0.02398 rad/s/unit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

# ---------------------------------------------------------------- units (SI per raw unit)
POSITION_UNITS_PER_REV = 4096
RAD_PER_POSITION_UNIT = 2.0 * math.pi / POSITION_UNITS_PER_REV  # 0.088 deg
P1_SPEED_UNIT_RPM = 0.114
RAD_S_PER_P1_SPEED_UNIT = P1_SPEED_UNIT_RPM * 2.0 * math.pi / 60.0
P2_VELOCITY_UNIT_RPM = 0.229
RAD_S_PER_P2_VELOCITY_UNIT = P2_VELOCITY_UNIT_RPM * 2.0 * math.pi / 60.0
P1_CURRENT_UNIT_A = 4.5e-3  # Current(68) (offset 2048) and Goal Torque(71)
P1_CURRENT_ZERO_RAW = 2048
P2_CURRENT_UNIT_A = 3.36e-3  # Present Current(126), Goal Current(102), Current Limit(38)
P1_LOAD_UNIT_RATIO = 1e-3  # Present Load(40), Max Torque(14), Torque Limit(34): 0.1 %
VOLTAGE_UNIT_V = 0.1
TEMPERATURE_UNIT_C = 1.0
RETURN_DELAY_UNIT_S = 2e-6
# Stall figures at 12 V (docs/hardware.md §1.1): the load ratio of a current, and the plant's
# torque constant and winding resistance.
STALL_TORQUE_NM_12V = 6.0
STALL_CURRENT_A_12V = 4.1
SUPPLY_VOLTAGE_V = 12.0

MODEL_MX64_P1 = 310
MODEL_MX64_P2 = 311
BROADCAST_ID = 0xFE


class OperatingMode(IntEnum):
    """Operating modes in the 2.0 numbering (register 11). 1.0 modes are mapped onto these."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


class P1ErrorBit(IntEnum):
    """Protocol 1.0 status error byte bits (docs/hardware.md §1.4)."""

    INPUT_VOLTAGE = 0x01
    ANGLE_LIMIT = 0x02
    OVERHEATING = 0x04
    RANGE = 0x08
    CHECKSUM = 0x10
    OVERLOAD = 0x20
    INSTRUCTION = 0x40


class P2ErrorNumber(IntEnum):
    """Protocol 2.0 status error numbers (bits 6..0, docs/hardware.md §1.5)."""

    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


P2_ERRBIT_ALERT = 0x80


class HardwareErrorBit(IntEnum):
    """2.0 Hardware Error Status(70) bits (docs/hardware.md §1.3)."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


# Hardware error kinds accepted by inject_hardware_error: kind -> (1.0 error bit, 2.0 bit).
# 0 in the 1.0 column = the 1.0 firmware has no such alarm.
HARDWARE_ERROR_KINDS: dict[str, tuple[int, int]] = {
    'input_voltage': (P1ErrorBit.INPUT_VOLTAGE, HardwareErrorBit.INPUT_VOLTAGE),
    'overheating': (P1ErrorBit.OVERHEATING, HardwareErrorBit.OVERHEATING),
    'overload': (P1ErrorBit.OVERLOAD, HardwareErrorBit.OVERLOAD),
    'motor_encoder': (0, HardwareErrorBit.MOTOR_ENCODER),
    'electrical_shock': (0, HardwareErrorBit.ELECTRICAL_SHOCK),
}


class Instruction(IntEnum):
    """Instruction codes (docs/hardware.md §1.4, §1.5)."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


@dataclass(frozen=True)
class ControlItem:
    """One control-table item. ``minimum``/``maximum`` bound the raw (signed if ``signed``)
    value; ``None`` defaults are filled at boot from the measured state (goal = present)."""

    name: str
    address: int
    size: int
    writable: bool
    default: int | None
    minimum: int = 0
    maximum: int = 0
    signed: bool = False


def _rw(
    name: str,
    address: int,
    size: int,
    default: int | None,
    minimum: int,
    maximum: int,
    signed: bool = False,
) -> ControlItem:
    return ControlItem(name, address, size, True, default, minimum, maximum, signed)


def _ro(
    name: str, address: int, size: int, default: int | None = 0, signed: bool = False
) -> ControlItem:
    return ControlItem(name, address, size, False, default, signed=signed)


# Protocol 1.0 firmware, model 310 (docs/hardware.md §1.2). EEPROM = addresses < 24.
P1_ITEMS: tuple[ControlItem, ...] = (
    _ro('model_number', 0, 2, MODEL_MX64_P1),
    _ro('firmware_version', 2, 1, 41),
    _rw('id', 3, 1, 1, 0, 253),
    _rw('baud_rate', 4, 1, 34, 0, 254),
    _rw('return_delay_time', 5, 1, 250, 0, 254),
    _rw('cw_angle_limit', 6, 2, 0, 0, 4095),
    _rw('ccw_angle_limit', 8, 2, 4095, 0, 4095),
    _rw('temperature_limit', 11, 1, 80, 0, 99),
    _rw('min_voltage_limit', 12, 1, 60, 50, 250),
    _rw('max_voltage_limit', 13, 1, 240, 50, 250),
    _rw('max_torque', 14, 2, 1023, 0, 1023),
    _rw('status_return_level', 16, 1, 2, 0, 2),
    _rw('alarm_led', 17, 1, 36, 0, 127),
    _rw('alarm_shutdown', 18, 1, 36, 0, 127),
    _rw('multi_turn_offset', 20, 2, 0, -24576, 24576, signed=True),
    _rw('resolution_divider', 22, 1, 1, 1, 4),
    _rw('torque_enable', 24, 1, 0, 0, 1),
    _rw('led', 25, 1, 0, 0, 1),
    _rw('d_gain', 26, 1, 0, 0, 254),
    _rw('i_gain', 27, 1, 0, 0, 254),
    _rw('p_gain', 28, 1, 32, 0, 254),
    # Goal Position range depends on the mode (0..4095, multi-turn -28672..28672): checked
    # in the servo model; the table range is the union.
    _rw('goal_position', 30, 2, None, -28672, 28672, signed=True),
    _rw('moving_speed', 32, 2, 0, 0, 2047),
    _rw('torque_limit', 34, 2, 1023, 0, 1023),
    _ro('present_position', 36, 2, 0, signed=True),
    _ro('present_speed', 38, 2),
    _ro('present_load', 40, 2),
    _ro('present_voltage', 42, 1, 120),
    _ro('present_temperature', 43, 1, 25),
    _ro('registered', 44, 1),
    _ro('moving', 46, 1),
    _rw('lock', 47, 1, 0, 0, 1),
    _rw('punch', 48, 2, 0, 0, 1023),
    _ro('realtime_tick', 50, 2),
    _rw('current', 68, 2, P1_CURRENT_ZERO_RAW, 0, 4095),
    _rw('torque_control_mode_enable', 70, 1, 0, 0, 1),
    _rw('goal_torque', 71, 2, 0, 0, 2047),
    _rw('goal_acceleration', 73, 1, 0, 0, 254),
)
P1_TABLE_SIZE = 74
P1_EEPROM_END = 24


def _indirect_items() -> tuple[ControlItem, ...]:
    items: list[ControlItem] = []
    for n in range(1, 57):
        if n <= 28:
            addr_address = 168 + 2 * (n - 1)
            data_address = 224 + (n - 1)
        else:
            addr_address = 578 + 2 * (n - 29)
            data_address = 634 + (n - 29)
        # Default: each indirect address points at its own indirect data byte (as X series).
        items.append(_rw(f'indirect_address_{n}', addr_address, 2, data_address, 64, 661))
        items.append(_rw(f'indirect_data_{n}', data_address, 1, 0, 0, 255))
    return tuple(items)


# 2.0 firmware, model 311 (docs/hardware.md §1.3). EEPROM = addresses < 64.
P2_ITEMS: tuple[ControlItem, ...] = (
    _ro('model_number', 0, 2, MODEL_MX64_P2),
    _ro('model_information', 2, 4, 0),
    _ro('firmware_version', 6, 1, 45),
    _rw('id', 7, 1, 1, 0, 252),
    _rw('baud_rate', 8, 1, 1, 0, 7),
    _rw('return_delay_time', 9, 1, 250, 0, 254),
    _rw('drive_mode', 10, 1, 0, 0, 5),
    _rw('operating_mode', 11, 1, 3, 0, 16),
    _rw('secondary_id', 12, 1, 255, 0, 255),
    _rw('protocol_type', 13, 1, 2, 1, 2),
    _rw('homing_offset', 20, 4, 0, -1044479, 1044479, signed=True),
    _rw('moving_threshold', 24, 4, 10, 0, 1023),
    _rw('temperature_limit', 31, 1, 80, 0, 100),
    _rw('max_voltage_limit', 32, 2, 160, 95, 160),
    _rw('min_voltage_limit', 34, 2, 95, 95, 160),
    _rw('pwm_limit', 36, 2, 885, 0, 885),
    _rw('current_limit', 38, 2, 1941, 0, 1941),
    _rw('acceleration_limit', 40, 4, 32767, 0, 32767),
    _rw('velocity_limit', 44, 4, 435, 0, 1023),
    _rw('max_position_limit', 48, 4, 4095, 0, 4095),
    _rw('min_position_limit', 52, 4, 0, 0, 4095),
    _rw('shutdown', 63, 1, 52, 0, 255),
    _rw('torque_enable', 64, 1, 0, 0, 1),
    _rw('led', 65, 1, 0, 0, 1),
    _rw('status_return_level', 68, 1, 2, 0, 2),
    _ro('registered_instruction', 69, 1),
    _ro('hardware_error_status', 70, 1),
    _rw('velocity_i_gain', 76, 2, 1920, 0, 16383),
    _rw('velocity_p_gain', 78, 2, 100, 0, 16383),
    _rw('position_d_gain', 80, 2, 0, 0, 16383),
    _rw('position_i_gain', 82, 2, 0, 0, 16383),
    _rw('position_p_gain', 84, 2, 850, 0, 16383),
    _rw('feedforward_2nd_gain', 88, 2, 0, 0, 16383),
    _rw('feedforward_1st_gain', 90, 2, 0, 0, 16383),
    _rw('bus_watchdog', 98, 1, 0, 0, 127),
    # Goal PWM/Current/Velocity/Position: full raw range here; the limits held in other
    # registers (PWM/Current/Velocity/Position Limit) are Data Limit checks in the model.
    _rw('goal_pwm', 100, 2, 885, -32768, 32767, signed=True),
    _rw('goal_current', 102, 2, 1941, -32768, 32767, signed=True),
    _rw('goal_velocity', 104, 4, 0, -(2**31), 2**31 - 1, signed=True),
    _rw('profile_acceleration', 108, 4, 0, 0, 32767),
    _rw('profile_velocity', 112, 4, 0, 0, 32767),
    _rw('goal_position', 116, 4, None, -(2**31), 2**31 - 1, signed=True),
    _ro('realtime_tick', 120, 2),
    _ro('moving', 122, 1),
    _ro('moving_status', 123, 1),
    _ro('present_pwm', 124, 2, signed=True),
    _ro('present_current', 126, 2, signed=True),
    _ro('present_velocity', 128, 4, signed=True),
    _ro('present_position', 132, 4, signed=True),
    _ro('velocity_trajectory', 136, 4, signed=True),
    _ro('position_trajectory', 140, 4, signed=True),
    _ro('present_input_voltage', 144, 2, 120),
    _ro('present_temperature', 146, 1, 25),
    *_indirect_items(),
)
P2_TABLE_SIZE = 662
P2_EEPROM_END = 64
P2_VALID_OPERATING_MODES = frozenset(int(m) for m in OperatingMode)
P2_EXTENDED_POSITION_RANGE = 1_048_575  # +-256 rev in modes 4 and 5


@dataclass(frozen=True)
class Firmware:
    """A firmware flavour: model number, control table and which protocol it natively speaks."""

    model_number: int
    native_protocol: int
    items: tuple[ControlItem, ...]
    table_size: int
    eeprom_end: int

    def item(self, name: str) -> ControlItem:
        for it in self.items:
            if it.name == name:
                return it
        raise KeyError(name)

    def address_map(self) -> dict[int, ControlItem]:
        """Item keyed by every byte address it covers."""
        out: dict[int, ControlItem] = {}
        for it in self.items:
            for a in range(it.address, it.address + it.size):
                out[a] = it
        return out


FIRMWARE_P1 = Firmware(MODEL_MX64_P1, 1, P1_ITEMS, P1_TABLE_SIZE, P1_EEPROM_END)
FIRMWARE_P2 = Firmware(MODEL_MX64_P2, 2, P2_ITEMS, P2_TABLE_SIZE, P2_EEPROM_END)


def firmware_for_model(model_number: int) -> Firmware:
    """Firmware for model 310 (Protocol 1.0 table) or 311 (2.0 table); ValueError otherwise."""
    if model_number == MODEL_MX64_P1:
        return FIRMWARE_P1
    if model_number == MODEL_MX64_P2:
        return FIRMWARE_P2
    raise ValueError(f'model_number must be 310 or 311, got {model_number}')


# ---------------------------------------------------------------- raw encodings
def to_signed(raw: int, size_bytes: int) -> int:
    """Two's complement interpretation of an unsigned little-endian register value."""
    bits = 8 * size_bytes
    raw &= (1 << bits) - 1
    return raw - (1 << bits) if raw >= 1 << (bits - 1) else raw


def to_unsigned(value: int, size_bytes: int) -> int:
    """Two's complement encoding of a signed value into ``size_bytes`` bytes."""
    return value & ((1 << (8 * size_bytes)) - 1)


def encode_direction_bit10(value: int) -> int:
    """Sign-magnitude with bit 10 = CW (negative) direction, magnitude saturated to 1023
    (Protocol 1.0 Present Speed/Load, Goal Torque, wheel-mode Moving Speed)."""
    magnitude = min(abs(value), 1023)
    return magnitude | 0x400 if value < 0 else magnitude


def decode_direction_bit10(raw: int) -> int:
    """Inverse of :func:`encode_direction_bit10` (CCW positive)."""
    magnitude = raw & 0x3FF
    return -magnitude if raw & 0x400 else magnitude


def baud_rate_from_register(protocol: int, value: int) -> int | None:
    """Baud rate in bit/s for a Baud Rate register value (None if unknown)."""
    if protocol == 2:
        table = {
            0: 9600,
            1: 57600,
            2: 115200,
            3: 1_000_000,
            4: 2_000_000,
            5: 3_000_000,
            6: 4_000_000,
            7: 4_500_000,
        }
        return table.get(value)
    special = {250: 2_250_000, 251: 2_500_000, 252: 3_000_000}
    if value in special:
        return special[value]
    return round(2_000_000 / (value + 1)) if value < 250 else None
