"""Raw <-> SI conversions and control-table constants for the Dynamixel MX-64 (both firmwares).

ROS-free, pure, vectorised: every conversion takes an array-like of any shape and returns a
numpy array of the same shape (call ``.tolist()`` / ``float()`` for message fields). Facts from
docs/hardware.md §1.2 (Protocol 1.0 firmware, model 310) and
1.3 (2.0 firmware, model 311).

Conventions (both firmwares, chosen here and used by the whole driver layer):

* **Shaft zero**: raw position 2048 (the middle of 0..4095) is 0 rad, as in ROBOTIS'
  dynamixel-workbench (``2048 = 0 rad``). ``rad = (raw - zero_raw) * 2*pi/4096`` with
  ``zero_raw = POSITION_ZERO_RAW`` unless a per-servo calibration passes another value.
* **Sign**: positive = counter-clockwise (CCW) seen from the horn, which is the direction in
  which the Dynamixel position value grows. The bit-10 direction fields of Protocol 1.0
  (0..1023 CCW, 1024..2047 CW) map to +/-.
* Torque from current uses a linear torque constant at the output shaft (gearbox included),
  :data:`TORQUE_CONSTANT_NM_PER_A` = 6.0 N*m / 4.1 A = 1.463 N*m/A, **derived** from the 12 V
  stall point (the facts give no better figure; no-load current and efficiency changes are
  ignored). Every function that needs it takes ``torque_constant_nm_per_a`` as a parameter.
* Protocol 1.0 Present Load and Torque Limit are fractions of the maximum torque with
  1023 = 100 % ("about 0.1 %/unit"); load -> N*m uses ``max_torque_nm`` (default 6.0 N*m,
  the 12 V stall torque; UNCONFIRMED that the load scale is stall-referenced).
* Out-of-range values raise ValueError. Command encoders accept ``clip=True`` to saturate
  explicitly instead.

(No paper equation is implemented here; this is device plumbing.)
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
import numpy.typing as npt

__all__ = [
    'MODEL_NUMBER_P1',
    'MODEL_NUMBER_P2',
    'P1_CURRENT_A_PER_UNIT',
    'P1_CURRENT_ZERO_RAW',
    'P1_FULL_SCALE_RAW',
    'P1_GOAL_TORQUE_A_PER_UNIT',
    'P1_SPEED_RPM_PER_UNIT',
    'P2_CURRENT_A_PER_UNIT',
    'P2_CURRENT_LIMIT_MAX_RAW',
    'P2_VELOCITY_RPM_PER_UNIT',
    'POSITION_RAD_PER_UNIT',
    'POSITION_UNITS_PER_REV',
    'POSITION_ZERO_RAW',
    'PRESENT_BLOCK_LEN',
    'STALL_CURRENT_A',
    'STALL_TORQUE_NM',
    'TORQUE_CONSTANT_NM_PER_A',
    'ControlTableP1',
    'ControlTableP2',
    'current_a_to_torque_nm',
    'decode_bit10_signed',
    'decode_present_block',
    'decode_present_blocks',
    'encode_bit10_signed',
    'from_signed',
    'p1_current_raw_to_a',
    'p1_goal_torque_raw_to_nm',
    'p1_load_raw_to_fraction',
    'p1_load_raw_to_nm',
    'p1_position_raw_to_rad',
    'p1_rad_to_goal_position_raw',
    'p1_speed_raw_to_rad_s',
    'p1_torque_limit_fraction_to_raw',
    'p1_torque_limit_raw_to_fraction',
    'p1_torque_nm_to_goal_torque_raw',
    'p2_current_a_to_goal_current_raw',
    'p2_current_raw_to_a',
    'p2_current_raw_to_torque_nm',
    'p2_position_raw_to_rad',
    'p2_rad_s_to_goal_velocity_raw',
    'p2_rad_to_goal_position_raw',
    'p2_torque_nm_to_goal_current_raw',
    'p2_velocity_raw_to_rad_s',
    'to_signed',
    'torque_nm_to_current_a',
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

MODEL_NUMBER_P1: Final = 310  # MX-64 with the Protocol 1.0 firmware
MODEL_NUMBER_P2: Final = 311  # MX-64(2.0)

POSITION_UNITS_PER_REV: Final = 4096
POSITION_RAD_PER_UNIT: Final = 2.0 * math.pi / POSITION_UNITS_PER_REV  # 0.088 deg
POSITION_ZERO_RAW: Final = 2048

STALL_TORQUE_NM: Final = 6.0  # at 12 V
STALL_CURRENT_A: Final = 4.1  # at 12 V
TORQUE_CONSTANT_NM_PER_A: Final = STALL_TORQUE_NM / STALL_CURRENT_A  # derived, ~1.463

_RPM_TO_RAD_S: Final = 2.0 * math.pi / 60.0

# Protocol 1.0 (model 310)
P1_SPEED_RPM_PER_UNIT: Final = 0.114  # Moving Speed(32); Present Speed(38) is "about 0.11"
P1_GOAL_TORQUE_A_PER_UNIT: Final = 4.5e-3  # Goal Torque(71)
P1_CURRENT_A_PER_UNIT: Final = 4.5e-3  # Current(68): I = 4.5 mA * (raw - 2048)
P1_CURRENT_ZERO_RAW: Final = 2048
P1_MAGNITUDE_MAX: Final = 1023
# Present Load / Max Torque / Torque Limit: raw value meaning 100 % of the maximum torque.
# The facts file's tables give 0.1 %/unit, so 1000 = 100 % (the emanual also says "1023 is
# about 100 %", 2.3 % apart). The mock uses the same reading, so both sides agree; every
# function takes ``full_scale_raw`` to override.
P1_FULL_SCALE_RAW: Final = 1000
P1_DIRECTION_BIT: Final = 0x400

# 2.0 firmware (model 311)
P2_VELOCITY_RPM_PER_UNIT: Final = 0.229
# MX-64(2.0); 2.69 mA is the XM430 unit (docs/hardware.md §1.3)
P2_CURRENT_A_PER_UNIT: Final = 3.36e-3
P2_CURRENT_LIMIT_MAX_RAW: Final = 1941
P2_GOAL_POSITION_EXTENDED_MAX: Final = 1_048_575
P2_VELOCITY_LIMIT_MAX_RAW: Final = 1023

PRESENT_BLOCK_LEN: Final = 10  # 2.0 firmware addr 126..135: current(2), velocity(4), position(4)


class ControlTableP1:
    """Control-table addresses (ADDR_*) and sizes in bytes (LEN_*), Protocol 1.0 firmware
    (model 310, docs/hardware.md §1.2). Names shared with :class:`ControlTableP2` mean the
    same item."""

    MODEL_NUMBER: Final = MODEL_NUMBER_P1
    ADDR_MODEL_NUMBER: Final = 0
    LEN_MODEL_NUMBER: Final = 2
    ADDR_FIRMWARE_VERSION: Final = 2
    LEN_FIRMWARE_VERSION: Final = 1
    ADDR_ID: Final = 3
    LEN_ID: Final = 1
    ADDR_BAUD_RATE: Final = 4
    LEN_BAUD_RATE: Final = 1
    ADDR_RETURN_DELAY_TIME: Final = 5
    LEN_RETURN_DELAY_TIME: Final = 1
    ADDR_CW_ANGLE_LIMIT: Final = 6
    LEN_CW_ANGLE_LIMIT: Final = 2
    ADDR_CCW_ANGLE_LIMIT: Final = 8
    LEN_CCW_ANGLE_LIMIT: Final = 2
    ADDR_TEMPERATURE_LIMIT: Final = 11
    LEN_TEMPERATURE_LIMIT: Final = 1
    ADDR_MAX_TORQUE: Final = 14
    LEN_MAX_TORQUE: Final = 2
    ADDR_STATUS_RETURN_LEVEL: Final = 16
    LEN_STATUS_RETURN_LEVEL: Final = 1
    ADDR_ALARM_LED: Final = 17
    LEN_ALARM_LED: Final = 1
    ADDR_SHUTDOWN: Final = 18
    LEN_SHUTDOWN: Final = 1
    ADDR_MULTI_TURN_OFFSET: Final = 20
    LEN_MULTI_TURN_OFFSET: Final = 2
    ADDR_TORQUE_ENABLE: Final = 24
    LEN_TORQUE_ENABLE: Final = 1
    ADDR_LED: Final = 25
    LEN_LED: Final = 1
    ADDR_D_GAIN: Final = 26
    ADDR_I_GAIN: Final = 27
    ADDR_P_GAIN: Final = 28
    LEN_GAIN: Final = 1
    ADDR_GOAL_POSITION: Final = 30
    LEN_GOAL_POSITION: Final = 2
    ADDR_MOVING_SPEED: Final = 32
    LEN_MOVING_SPEED: Final = 2
    ADDR_TORQUE_LIMIT: Final = 34
    LEN_TORQUE_LIMIT: Final = 2
    ADDR_PRESENT_POSITION: Final = 36
    LEN_PRESENT_POSITION: Final = 2
    ADDR_PRESENT_SPEED: Final = 38
    LEN_PRESENT_SPEED: Final = 2
    ADDR_PRESENT_LOAD: Final = 40
    LEN_PRESENT_LOAD: Final = 2
    ADDR_PRESENT_VOLTAGE: Final = 42
    LEN_PRESENT_VOLTAGE: Final = 1
    ADDR_PRESENT_TEMPERATURE: Final = 43
    LEN_PRESENT_TEMPERATURE: Final = 1
    ADDR_MOVING: Final = 46
    LEN_MOVING: Final = 1
    ADDR_CURRENT: Final = 68
    LEN_CURRENT: Final = 2
    ADDR_TORQUE_CTRL_MODE_ENABLE: Final = 70
    LEN_TORQUE_CTRL_MODE_ENABLE: Final = 1
    ADDR_GOAL_TORQUE: Final = 71
    LEN_GOAL_TORQUE: Final = 2
    ADDR_GOAL_ACCELERATION: Final = 73
    LEN_GOAL_ACCELERATION: Final = 1
    # One Bulk Read block: Present Position .. Present Temperature (36..43).
    ADDR_PRESENT_BLOCK: Final = 36
    LEN_PRESENT_BLOCK: Final = 8


class ControlTableP2:
    """Control-table addresses (ADDR_*) and sizes in bytes (LEN_*), 2.0 firmware (model 311,
    docs/hardware.md §1.3)."""

    MODEL_NUMBER: Final = MODEL_NUMBER_P2
    ADDR_MODEL_NUMBER: Final = 0
    LEN_MODEL_NUMBER: Final = 2
    ADDR_FIRMWARE_VERSION: Final = 6
    LEN_FIRMWARE_VERSION: Final = 1
    ADDR_ID: Final = 7
    LEN_ID: Final = 1
    ADDR_BAUD_RATE: Final = 8
    LEN_BAUD_RATE: Final = 1
    ADDR_RETURN_DELAY_TIME: Final = 9
    LEN_RETURN_DELAY_TIME: Final = 1
    ADDR_DRIVE_MODE: Final = 10
    LEN_DRIVE_MODE: Final = 1
    ADDR_OPERATING_MODE: Final = 11
    LEN_OPERATING_MODE: Final = 1
    ADDR_PROTOCOL_TYPE: Final = 13
    LEN_PROTOCOL_TYPE: Final = 1
    ADDR_HOMING_OFFSET: Final = 20
    LEN_HOMING_OFFSET: Final = 4
    ADDR_TEMPERATURE_LIMIT: Final = 31
    LEN_TEMPERATURE_LIMIT: Final = 1
    ADDR_CURRENT_LIMIT: Final = 38
    LEN_CURRENT_LIMIT: Final = 2
    ADDR_VELOCITY_LIMIT: Final = 44
    LEN_VELOCITY_LIMIT: Final = 4
    ADDR_MAX_POSITION_LIMIT: Final = 48
    LEN_MAX_POSITION_LIMIT: Final = 4
    ADDR_MIN_POSITION_LIMIT: Final = 52
    LEN_MIN_POSITION_LIMIT: Final = 4
    ADDR_SHUTDOWN: Final = 63
    LEN_SHUTDOWN: Final = 1
    ADDR_TORQUE_ENABLE: Final = 64
    LEN_TORQUE_ENABLE: Final = 1
    ADDR_LED: Final = 65
    LEN_LED: Final = 1
    ADDR_STATUS_RETURN_LEVEL: Final = 68
    LEN_STATUS_RETURN_LEVEL: Final = 1
    ADDR_HARDWARE_ERROR_STATUS: Final = 70
    LEN_HARDWARE_ERROR_STATUS: Final = 1
    ADDR_BUS_WATCHDOG: Final = 98
    LEN_BUS_WATCHDOG: Final = 1
    ADDR_GOAL_PWM: Final = 100
    LEN_GOAL_PWM: Final = 2
    ADDR_GOAL_CURRENT: Final = 102
    LEN_GOAL_CURRENT: Final = 2
    ADDR_GOAL_VELOCITY: Final = 104
    LEN_GOAL_VELOCITY: Final = 4
    ADDR_PROFILE_ACCELERATION: Final = 108
    LEN_PROFILE_ACCELERATION: Final = 4
    ADDR_PROFILE_VELOCITY: Final = 112
    LEN_PROFILE_VELOCITY: Final = 4
    ADDR_GOAL_POSITION: Final = 116
    LEN_GOAL_POSITION: Final = 4
    ADDR_REALTIME_TICK: Final = 120
    LEN_REALTIME_TICK: Final = 2
    ADDR_MOVING: Final = 122
    LEN_MOVING: Final = 1
    ADDR_MOVING_STATUS: Final = 123
    LEN_MOVING_STATUS: Final = 1
    ADDR_PRESENT_PWM: Final = 124
    LEN_PRESENT_PWM: Final = 2
    ADDR_PRESENT_CURRENT: Final = 126
    LEN_PRESENT_CURRENT: Final = 2
    ADDR_PRESENT_VELOCITY: Final = 128
    LEN_PRESENT_VELOCITY: Final = 4
    ADDR_PRESENT_POSITION: Final = 132
    LEN_PRESENT_POSITION: Final = 4
    ADDR_PRESENT_INPUT_VOLTAGE: Final = 144
    LEN_PRESENT_INPUT_VOLTAGE: Final = 2
    ADDR_PRESENT_TEMPERATURE: Final = 146
    LEN_PRESENT_TEMPERATURE: Final = 1
    # One Sync Read block: Present Current .. Present Position (126..135).
    ADDR_PRESENT_BLOCK: Final = 126
    LEN_PRESENT_BLOCK: Final = PRESENT_BLOCK_LEN
    # Operating Mode(11) values
    OPERATING_MODE_CURRENT: Final = 0
    OPERATING_MODE_VELOCITY: Final = 1
    OPERATING_MODE_POSITION: Final = 3
    OPERATING_MODE_EXTENDED_POSITION: Final = 4
    OPERATING_MODE_CURRENT_BASED_POSITION: Final = 5
    OPERATING_MODE_PWM: Final = 16


# --------------------------------------------------------------------------- integer helpers


def _as_int_array(raw: npt.ArrayLike, name: str) -> IntArray:
    a = np.asarray(raw)
    if a.dtype.kind not in 'iu':
        if a.dtype.kind == 'f' and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
            return a.astype(np.int64)
        raise ValueError(f'{name} must be integer raw values, got dtype {a.dtype}')
    return a.astype(np.int64)


def _check_range(a: IntArray, lo: int, hi: int, name: str) -> None:
    if a.size and (int(a.min()) < lo or int(a.max()) > hi):
        raise ValueError(f'{name} must be in [{lo}, {hi}], got values in [{a.min()}, {a.max()}]')


def to_signed(raw: npt.ArrayLike, bits: int) -> IntArray:
    """Two's complement: unsigned ``bits``-wide words (as the SDK returns them) -> signed.

    Raises ValueError for values outside [0, 2**bits).
    """
    if bits not in (8, 16, 32):
        raise ValueError(f'bits must be 8, 16 or 32, got {bits}')
    a = _as_int_array(raw, 'raw')
    _check_range(a, 0, (1 << bits) - 1, f'unsigned {bits}-bit raw')
    result: IntArray = np.where(a >= 1 << (bits - 1), a - (1 << bits), a)
    return result


def from_signed(value: npt.ArrayLike, bits: int) -> IntArray:
    """Inverse of :func:`to_signed`: signed values -> unsigned two's-complement words.

    Raises ValueError for values outside [-2**(bits-1), 2**(bits-1)).
    """
    if bits not in (8, 16, 32):
        raise ValueError(f'bits must be 8, 16 or 32, got {bits}')
    a = _as_int_array(value, 'value')
    _check_range(a, -(1 << (bits - 1)), (1 << (bits - 1)) - 1, f'signed {bits}-bit value')
    result: IntArray = a & ((1 << bits) - 1)
    return result


def decode_bit10_signed(raw: npt.ArrayLike) -> IntArray:
    """Protocol 1.0 direction-bit fields (Present Speed/Load, Goal Torque, wheel-mode Moving
    Speed): 0..1023 -> +0..+1023 (CCW), 1024..2047 -> -0..-1023 (CW). 0 and 1024 are both 0.

    Raises ValueError outside 0..2047 (bits 15..11 must be zero).
    """
    a = _as_int_array(raw, 'raw')
    _check_range(a, 0, 2047, 'bit-10 direction raw')
    mag = a & P1_MAGNITUDE_MAX
    result: IntArray = np.where(a & P1_DIRECTION_BIT, -mag, mag)
    return result


def encode_bit10_signed(value: npt.ArrayLike) -> IntArray:
    """Inverse of :func:`decode_bit10_signed`: -1023..1023 -> raw (negative = CW = 1024 + |v|).

    Zero encodes as 0. Raises ValueError outside -1023..1023.
    """
    a = _as_int_array(value, 'value')
    _check_range(a, -P1_MAGNITUDE_MAX, P1_MAGNITUDE_MAX, 'bit-10 signed value')
    result: IntArray = np.where(a < 0, P1_DIRECTION_BIT | -a, a)
    return result


def _round_command(units: FloatArray, lo: int, hi: int, clip: bool, name: str) -> IntArray:
    if not np.all(np.isfinite(units)):
        raise ValueError(f'{name}: command must be finite')
    r = np.rint(units)
    if clip:
        r = np.clip(r, lo, hi)
    elif r.size and (r.min() < lo or r.max() > hi):
        raise ValueError(
            f'{name}: command out of range [{lo}, {hi}] raw units '
            f'(got [{r.min():.0f}, {r.max():.0f}]); pass clip=True to saturate'
        )
    return r.astype(np.int64)


def _float(x: npt.ArrayLike) -> FloatArray:
    return np.asarray(x, dtype=np.float64)


# --------------------------------------------------------------------------- torque constant


def _check_kt(kt: float) -> None:
    if not math.isfinite(kt) or kt <= 0.0:
        raise ValueError(f'torque_constant_nm_per_a must be finite and > 0, got {kt}')


def current_a_to_torque_nm(
    current_a: npt.ArrayLike, torque_constant_nm_per_a: float = TORQUE_CONSTANT_NM_PER_A
) -> FloatArray:
    """Output-shaft torque = k_t * I (linear; default k_t derived from 6.0 N*m / 4.1 A)."""
    _check_kt(torque_constant_nm_per_a)
    return _float(current_a) * torque_constant_nm_per_a


def torque_nm_to_current_a(
    torque_nm: npt.ArrayLike, torque_constant_nm_per_a: float = TORQUE_CONSTANT_NM_PER_A
) -> FloatArray:
    """Inverse of :func:`current_a_to_torque_nm`."""
    _check_kt(torque_constant_nm_per_a)
    return _float(torque_nm) / torque_constant_nm_per_a


# --------------------------------------------------------------------------- Protocol 1.0


def p1_position_raw_to_rad(
    raw: npt.ArrayLike, *, zero_raw: int = POSITION_ZERO_RAW, multi_turn: bool = False
) -> FloatArray:
    """Present/Goal Position (36/30) -> shaft angle in rad, ``(raw - zero_raw) * 2pi/4096``.

    Joint mode: raw 0..4095. ``multi_turn=True``: raw is the unsigned 16-bit word of a
    two's-complement value in -28672..28672 (multi-turn mode).
    """
    if multi_turn:
        a = to_signed(raw, 16)
        _check_range(a, -28672, 28672, 'multi-turn position')
    else:
        a = _as_int_array(raw, 'raw')
        _check_range(a, 0, 4095, 'position raw')
    return (a - zero_raw).astype(np.float64) * POSITION_RAD_PER_UNIT


def p1_rad_to_goal_position_raw(
    angle_rad: npt.ArrayLike, *, zero_raw: int = POSITION_ZERO_RAW, clip: bool = False
) -> IntArray:
    """Shaft angle (rad) -> Goal Position(30) raw, joint mode 0..4095 (rounded)."""
    units = _float(angle_rad) / POSITION_RAD_PER_UNIT + zero_raw
    return _round_command(units, 0, 4095, clip, 'p1 goal position')


def p1_speed_raw_to_rad_s(
    raw: npt.ArrayLike, rpm_per_unit: float = P1_SPEED_RPM_PER_UNIT
) -> FloatArray:
    """Present Speed(38) (bit-10 direction) -> shaft speed in rad/s, CCW positive."""
    return decode_bit10_signed(raw).astype(np.float64) * (rpm_per_unit * _RPM_TO_RAD_S)


def _check_full_scale(full_scale_raw: float) -> None:
    if not math.isfinite(full_scale_raw) or full_scale_raw <= 0:
        raise ValueError(f'full_scale_raw must be finite and > 0, got {full_scale_raw}')


def p1_load_raw_to_fraction(
    raw: npt.ArrayLike, *, full_scale_raw: float = P1_FULL_SCALE_RAW
) -> FloatArray:
    """Present Load(40) (bit-10 direction) -> signed fraction of maximum torque
    (``full_scale_raw`` = 1023 means 1)."""
    _check_full_scale(full_scale_raw)
    return decode_bit10_signed(raw).astype(np.float64) / full_scale_raw


def p1_load_raw_to_nm(
    raw: npt.ArrayLike,
    max_torque_nm: float = STALL_TORQUE_NM,
    *,
    full_scale_raw: float = P1_FULL_SCALE_RAW,
) -> FloatArray:
    """Present Load(40) -> estimated shaft torque in N*m (CCW positive), fraction * max torque.

    Present Load is inferred by the servo, not measured; the stall-torque reference is
    UNCONFIRMED.
    """
    if not math.isfinite(max_torque_nm) or max_torque_nm <= 0:
        raise ValueError(f'max_torque_nm must be finite and > 0, got {max_torque_nm}')
    return p1_load_raw_to_fraction(raw, full_scale_raw=full_scale_raw) * max_torque_nm


def p1_current_raw_to_a(raw: npt.ArrayLike) -> FloatArray:
    """Current(68) -> motor current in A: 4.5 mA * (raw - 2048). Raises ValueError outside
    0..4095."""
    a = _as_int_array(raw, 'raw')
    _check_range(a, 0, 4095, 'current raw')
    return (a - P1_CURRENT_ZERO_RAW).astype(np.float64) * P1_CURRENT_A_PER_UNIT


def p1_goal_torque_raw_to_nm(
    raw: npt.ArrayLike, torque_constant_nm_per_a: float = TORQUE_CONSTANT_NM_PER_A
) -> FloatArray:
    """Goal Torque(71) raw (4.5 mA/unit, bit-10 direction) -> commanded torque in N*m."""
    current = decode_bit10_signed(raw).astype(np.float64) * P1_GOAL_TORQUE_A_PER_UNIT
    return current_a_to_torque_nm(current, torque_constant_nm_per_a)


def p1_torque_nm_to_goal_torque_raw(
    torque_nm: npt.ArrayLike,
    torque_constant_nm_per_a: float = TORQUE_CONSTANT_NM_PER_A,
    *,
    clip: bool = False,
) -> IntArray:
    """Torque command (N*m, CCW positive) -> Goal Torque(71) raw with the bit-10 direction.

    |raw magnitude| <= 1023 (4.6 A); the servo further caps it at Torque Limit(34).
    """
    units = torque_nm_to_current_a(torque_nm, torque_constant_nm_per_a) / P1_GOAL_TORQUE_A_PER_UNIT
    signed = _round_command(units, -P1_MAGNITUDE_MAX, P1_MAGNITUDE_MAX, clip, 'p1 goal torque')
    return encode_bit10_signed(signed)


def p1_torque_limit_raw_to_fraction(
    raw: npt.ArrayLike, *, full_scale_raw: float = P1_FULL_SCALE_RAW
) -> FloatArray:
    """Torque Limit(34) / Max Torque(14) raw 0..1023 -> fraction of maximum torque."""
    _check_full_scale(full_scale_raw)
    a = _as_int_array(raw, 'raw')
    _check_range(a, 0, P1_MAGNITUDE_MAX, 'torque limit raw')
    return a.astype(np.float64) / full_scale_raw


def p1_torque_limit_fraction_to_raw(
    fraction: npt.ArrayLike, *, full_scale_raw: float = P1_FULL_SCALE_RAW, clip: bool = False
) -> IntArray:
    """Fraction of maximum torque -> Torque Limit(34) raw, 0..1023."""
    _check_full_scale(full_scale_raw)
    units = _float(fraction) * full_scale_raw
    return _round_command(units, 0, P1_MAGNITUDE_MAX, clip, 'p1 torque limit')


# --------------------------------------------------------------------------- 2.0 firmware


def p2_position_raw_to_rad(
    raw: npt.ArrayLike, *, zero_raw: int = POSITION_ZERO_RAW, signed: bool = False
) -> FloatArray:
    """Present Position(132) -> shaft angle in rad, ``(value - zero_raw) * 2pi/4096``.

    ``raw`` is the unsigned 32-bit word as the SDK returns it (two's complement is undone
    here); pass ``signed=True`` if it is already a signed value (e.g. from
    :func:`decode_present_block`).
    """
    a = _as_int_array(raw, 'raw') if signed else to_signed(raw, 32)
    if signed:
        _check_range(a, -(1 << 31), (1 << 31) - 1, 'signed position')
    return (a - zero_raw).astype(np.float64) * POSITION_RAD_PER_UNIT


def p2_rad_to_goal_position_raw(
    angle_rad: npt.ArrayLike,
    *,
    zero_raw: int = POSITION_ZERO_RAW,
    extended: bool = False,
    clip: bool = False,
) -> IntArray:
    """Shaft angle (rad) -> Goal Position(116) as a signed value (write it with
    :func:`from_signed` (32 bit) or let the SDK pack it).

    Position mode: 0..4095. ``extended=True`` (modes 4/5): +-1 048 575.
    """
    units = _float(angle_rad) / POSITION_RAD_PER_UNIT + zero_raw
    if extended:
        lim = P2_GOAL_POSITION_EXTENDED_MAX
        return _round_command(units, -lim, lim, clip, 'p2 goal position')
    return _round_command(units, 0, 4095, clip, 'p2 goal position')


def p2_velocity_raw_to_rad_s(
    raw: npt.ArrayLike, *, signed: bool = False, rpm_per_unit: float = P2_VELOCITY_RPM_PER_UNIT
) -> FloatArray:
    """Present Velocity(128) (int32, 0.229 rpm/unit) -> shaft speed in rad/s (CCW positive).

    ``raw`` is the unsigned 32-bit word unless ``signed=True``.
    """
    a = _as_int_array(raw, 'raw') if signed else to_signed(raw, 32)
    return a.astype(np.float64) * (rpm_per_unit * _RPM_TO_RAD_S)


def p2_rad_s_to_goal_velocity_raw(
    speed_rad_s: npt.ArrayLike,
    *,
    limit_raw: int = P2_VELOCITY_LIMIT_MAX_RAW,
    rpm_per_unit: float = P2_VELOCITY_RPM_PER_UNIT,
    clip: bool = False,
) -> IntArray:
    """Shaft speed (rad/s) -> Goal Velocity(104) signed raw, |raw| <= ``limit_raw``."""
    units = _float(speed_rad_s) / (rpm_per_unit * _RPM_TO_RAD_S)
    return _round_command(units, -limit_raw, limit_raw, clip, 'p2 goal velocity')


def p2_current_raw_to_a(
    raw: npt.ArrayLike, *, signed: bool = False, a_per_unit: float = P2_CURRENT_A_PER_UNIT
) -> FloatArray:
    """Present Current(126) (int16) -> current in A (3.36 mA/unit for the MX-64(2.0)).

    ``raw`` is the unsigned 16-bit word unless ``signed=True``.
    """
    a = _as_int_array(raw, 'raw') if signed else to_signed(raw, 16)
    return a.astype(np.float64) * a_per_unit


def p2_current_raw_to_torque_nm(
    raw: npt.ArrayLike,
    torque_constant_nm_per_a: float = TORQUE_CONSTANT_NM_PER_A,
    *,
    signed: bool = False,
    a_per_unit: float = P2_CURRENT_A_PER_UNIT,
) -> FloatArray:
    """Present Current(126) -> estimated shaft torque in N*m via the torque constant."""
    current = p2_current_raw_to_a(raw, signed=signed, a_per_unit=a_per_unit)
    return current_a_to_torque_nm(current, torque_constant_nm_per_a)


def p2_current_a_to_goal_current_raw(
    current_a: npt.ArrayLike,
    *,
    limit_raw: int = P2_CURRENT_LIMIT_MAX_RAW,
    a_per_unit: float = P2_CURRENT_A_PER_UNIT,
    clip: bool = False,
) -> IntArray:
    """Current (A) -> Goal Current(102) signed raw, |raw| <= ``limit_raw`` (Current Limit)."""
    if not 0 <= limit_raw <= P2_CURRENT_LIMIT_MAX_RAW:
        raise ValueError(f'limit_raw must be in [0, {P2_CURRENT_LIMIT_MAX_RAW}], got {limit_raw}')
    units = _float(current_a) / a_per_unit
    return _round_command(units, -limit_raw, limit_raw, clip, 'p2 goal current')


def p2_torque_nm_to_goal_current_raw(
    torque_nm: npt.ArrayLike,
    torque_constant_nm_per_a: float = TORQUE_CONSTANT_NM_PER_A,
    *,
    limit_raw: int = P2_CURRENT_LIMIT_MAX_RAW,
    a_per_unit: float = P2_CURRENT_A_PER_UNIT,
    clip: bool = False,
) -> IntArray:
    """Torque command (N*m, CCW positive) -> Goal Current(102) signed raw (current mode)."""
    current = torque_nm_to_current_a(torque_nm, torque_constant_nm_per_a)
    return p2_current_a_to_goal_current_raw(
        current, limit_raw=limit_raw, a_per_unit=a_per_unit, clip=clip
    )


def decode_present_block(block: bytes | bytearray | memoryview) -> tuple[int, int, int]:
    """2.0 firmware addr 126..135 (10 bytes, little-endian) ->
    ``(current_raw int16, velocity_raw int32, position_raw int32)``, all signed.

    Raises ValueError unless exactly 10 bytes are given.
    """
    b = bytes(block)
    if len(b) != PRESENT_BLOCK_LEN:
        raise ValueError(f'present block must be {PRESENT_BLOCK_LEN} bytes, got {len(b)}')
    current = int.from_bytes(b[0:2], 'little', signed=True)
    velocity = int.from_bytes(b[2:6], 'little', signed=True)
    position = int.from_bytes(b[6:10], 'little', signed=True)
    return current, velocity, position


def decode_present_blocks(
    blocks: npt.ArrayLike,
) -> tuple[IntArray, IntArray, IntArray]:
    """Vectorised :func:`decode_present_block`: uint8 array ``(..., 10)`` -> three signed
    int64 arrays ``(...)`` (current_raw, velocity_raw, position_raw)."""
    a = np.asarray(blocks)
    if a.ndim < 1 or a.shape[-1] != PRESENT_BLOCK_LEN:
        raise ValueError(f'blocks must have shape (..., {PRESENT_BLOCK_LEN}), got {a.shape}')
    if a.dtype.kind not in 'iu':
        raise ValueError(f'blocks must be integer bytes, got dtype {a.dtype}')
    if a.size and (int(a.min()) < 0 or int(a.max()) > 255):
        raise ValueError('blocks must hold byte values 0..255')
    u8 = np.ascontiguousarray(a, dtype=np.uint8)
    current = u8[..., 0:2].copy().view('<i2')[..., 0].astype(np.int64)
    velocity = u8[..., 2:6].copy().view('<i4')[..., 0].astype(np.int64)
    position = u8[..., 6:10].copy().view('<i4')[..., 0].astype(np.int64)
    return current, velocity, position
