"""Emulated Dynamixel MX-64 bus (ROS-free): servo control-table model, bus dispatcher and a
pty server that real ``dynamixel_sdk`` clients talk to.

Layers (each usable alone):
- :mod:`.dynamixel_codec`: packets, checksum/CRC, byte stuffing, stream parsers.
- :class:`EmulatedServo`: one MX-64 control table (model 310 = Protocol 1.0 firmware, model 311
  = 2.0 firmware, docs/hardware.md §1.2 / §1.3) with the servo's rules (access rights, ranges,
  EEPROM lock, status return level, reg write/action, shutdown latching) and the physics interface
  (:meth:`EmulatedServo.set_measured`, :meth:`EmulatedServo.command`).
- :class:`DynamixelBus`: N servos on one wire; turns instruction packets into status packets.
- :class:`DynamixelBusEmulator`: serves a :class:`DynamixelBus` on a :class:`PtyDevice`, either
  from the caller's loop (:meth:`DynamixelBusEmulator.poll`) or a background thread
  (:meth:`DynamixelBusEmulator.start` / :meth:`DynamixelBusEmulator.stop`).

Physics interface (SI units; angles are shaft angles of the servo horn):
``position_rad = (raw - zero_position_raw) * 2*pi/4096`` where ``zero_position_raw`` defaults
to 2048 (mid-range, the DWB convention). For 2.0 the Homing Offset(20), a Clear (multi-turn
reset) and the Drive Mode(10) reverse bit (modelled as a sign flip of position, velocity and
current about the zero) are applied; 2.0 positions are not wrapped; for 1.0 joint/wheel
modes the present position wraps to 0..4095 and multi-turn mode adds Multi Turn Offset(20) and
divides by Resolution Divider(22). ``EmulatedServo.command().goal_position_rad`` uses the same
mapping, so the plant compares it directly with the angle it feeds to ``set_measured`` (in the
single-turn modes the goal lies in [-pi, pi) around the zero: wrap your error).

Emulation choices where the facts are silent (documented, so drivers know what they test
against):
- 1.0 write to a read-only item, beyond the table, or a value out of range -> Range error bit;
  a Goal Position outside CW/CCW Angle Limit in joint mode is clamped and answered with the
  Angle Limit bit. 2.0: Access error (read-only, undefined-only span, EEPROM with torque on,
  beyond the table), Data Length (part of a multi-byte item), Data Range (value outside the
  item's range or an unknown Operating Mode), Data Limit (goal beyond Position/Velocity/
  Current/PWM Limit), Result Fail (malformed parameter count). Reserved bytes inside a span
  are skipped on write and read as 0.
- Hardware alarms: ``inject_hardware_error`` and the measured temperature/voltage checks trip an
  alarm. 2.0: alarms in Shutdown(63) latch into Hardware Error Status(70), clear Torque Enable,
  set the Alert bit of every status, and block Torque Enable = 1 until Reboot. Alarms not in
  Shutdown are not reported. 1.0: the alarm bit is reported in every status; alarms in Alarm
  Shutdown(18) also set Torque Limit(34) to 0. Writing a non-zero Torque Limit clears the
  latched 1.0 bits (the documented recovery); a persisting cause trips again.
- 2.0 unicast Action gets a status packet (Status Return Level 2 answers every unicast
  instruction; the facts file does not say otherwise, UNCONFIRMED for Action). Note that
  ``dynamixel_sdk``'s ``Protocol2PacketHandler.action`` does not read it, so the next call may
  receive it; prefer a broadcast Action. The flag ``p2_action_status`` turns it off.
- Not modelled: 1.0 EEPROM Lock(47) being irreversible until power-off, any automatic Torque
  Enable on a Goal Position write, Punch/compliance, gains (passed through raw).
- Present PWM reads 0; Moving(46/122) is |present speed| > 0 (1.0) or > Moving Threshold (2.0);
  Velocity/Position Trajectory mirror 0 / Goal Position (no profile generator here; the plant
  owns the motion).
- The baud register is stored but not enforced (a pty has no baud); Bus Watchdog(98), Fast
  Sync/Bulk Read (0x8A/0x9A, support on MX-64 2.0 unconfirmed) and 1.0 broadcast ping are
  not emulated (no reply).

Client-side note (dynamixel_sdk 4.1.0, what the tests found): ``GroupBulkRead.txPacket`` calls
``Protocol1PacketHandler.bulkReadTx`` with a fifth argument it does not accept, so a 1.0
``GroupBulkRead.txRxPacket()`` raises TypeError; ``ph.bulkReadTx(port, gbr.param, 3 * n)`` after
``gbr.makeParam()`` followed by ``gbr.rxPacket()`` sends the same packet and works.
"""

from __future__ import annotations

import contextlib
import math
import random
import struct
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from types import TracebackType
from typing import ClassVar, NamedTuple

from contiro_mock_hardware.dynamixel_codec import (
    Packet,
    Protocol1Parser,
    Protocol2Parser,
    encode_p1,
    encode_p2_status,
)
from contiro_mock_hardware.dynamixel_tables import (
    BROADCAST_ID,
    HARDWARE_ERROR_KINDS,
    P1_CURRENT_UNIT_A,
    P1_CURRENT_ZERO_RAW,
    P1_LOAD_UNIT_RATIO,
    P2_CURRENT_UNIT_A,
    P2_ERRBIT_ALERT,
    P2_EXTENDED_POSITION_RANGE,
    P2_VALID_OPERATING_MODES,
    RAD_PER_POSITION_UNIT,
    RAD_S_PER_P1_SPEED_UNIT,
    RAD_S_PER_P2_VELOCITY_UNIT,
    RETURN_DELAY_UNIT_S,
    STALL_CURRENT_A_12V,
    VOLTAGE_UNIT_V,
    ControlItem,
    Firmware,
    Instruction,
    OperatingMode,
    P1ErrorBit,
    P2ErrorNumber,
    baud_rate_from_register,
    decode_direction_bit10,
    encode_direction_bit10,
    firmware_for_model,
    to_signed,
    to_unsigned,
)
from contiro_mock_hardware.pty_device import DEFAULT_LINK_DIR, PtyDevice


class ServoError(Enum):
    """Protocol-neutral result of an instruction; mapped to the 1.0 bits / 2.0 numbers."""

    NONE = 'none'
    RANGE = 'range'
    ACCESS = 'access'
    DATA_LENGTH = 'data_length'
    DATA_LIMIT = 'data_limit'
    ANGLE_LIMIT = 'angle_limit'
    INSTRUCTION = 'instruction'
    RESULT_FAIL = 'result_fail'
    CHECKSUM = 'checksum'


_P1_ERROR_BITS: dict[ServoError, int] = {
    ServoError.NONE: 0,
    ServoError.RANGE: P1ErrorBit.RANGE,
    ServoError.ACCESS: P1ErrorBit.RANGE,
    ServoError.DATA_LENGTH: P1ErrorBit.RANGE,
    ServoError.DATA_LIMIT: P1ErrorBit.RANGE,
    ServoError.ANGLE_LIMIT: P1ErrorBit.ANGLE_LIMIT,
    ServoError.INSTRUCTION: P1ErrorBit.INSTRUCTION,
    ServoError.RESULT_FAIL: P1ErrorBit.INSTRUCTION,
    ServoError.CHECKSUM: P1ErrorBit.CHECKSUM,
}
_P2_ERROR_NUMBERS: dict[ServoError, int] = {
    ServoError.NONE: P2ErrorNumber.NONE,
    ServoError.RANGE: P2ErrorNumber.DATA_RANGE,
    ServoError.ACCESS: P2ErrorNumber.ACCESS,
    ServoError.DATA_LENGTH: P2ErrorNumber.DATA_LENGTH,
    ServoError.DATA_LIMIT: P2ErrorNumber.DATA_LIMIT,
    ServoError.ANGLE_LIMIT: P2ErrorNumber.DATA_LIMIT,
    ServoError.INSTRUCTION: P2ErrorNumber.INSTRUCTION,
    ServoError.RESULT_FAIL: P2ErrorNumber.RESULT_FAIL,
    ServoError.CHECKSUM: P2ErrorNumber.CRC,
}

_STRUCT_CODES = {
    (1, False): 'B',
    (1, True): 'b',
    (2, False): 'H',
    (2, True): 'h',
    (4, False): 'I',
    (4, True): 'i',
}
_CLEAR_MULTI_TURN = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


@dataclass(frozen=True)
class ServoCommand:
    """What the servo's controller is asked to do, in SI units (for the plant).

    ``operating_mode`` uses the 2.0 numbering; 1.0 is mapped: Torque Ctrl Mode Enable(70) = 1
    -> CURRENT, CW = CCW = 0 -> VELOCITY (wheel), CW = CCW = 4095 -> EXTENDED_POSITION
    (multi-turn), else POSITION (joint).
    ``torque_enabled`` is the effective output state (Torque Enable on, no shutdown, and on 1.0
    Torque Limit > 0).
    ``goal_velocity_rad_s``: 2.0 Goal Velocity; 1.0 wheel mode: signed Moving Speed; 1.0
    joint mode: Moving Speed as a speed limit (0.0 = no limit, the servo's "max speed").
    ``goal_current_a``: 2.0 Goal Current (the current command in mode 0, the current limit in
    mode 5); 1.0 Goal Torque (4.5 mA/unit, signed by bit 10).
    ``current_limit_a``: 2.0 Current Limit(38); 1.0 Torque Limit as a current
    (ratio x 4.1 A stall current at 12 V, an approximation).
    ``torque_limit_ratio``: 1.0 Torque Limit/1023; 2.0 PWM Limit/885.
    ``goal_pwm_ratio``: 2.0 Goal PWM/885 (the PWM command in mode 16, a PWM cap otherwise);
    1.0 has no PWM item and reports ``torque_limit_ratio``.
    ``profile_velocity_rad_s`` (2.0 Profile Velocity, 0 = none) and the raw
    ``profile_acceleration_raw`` and ``position_pid_raw`` gains are passed through.
    """

    dxl_id: int
    operating_mode: OperatingMode
    torque_enabled: bool
    goal_position_rad: float
    goal_velocity_rad_s: float
    goal_current_a: float
    current_limit_a: float
    torque_limit_ratio: float
    goal_pwm_ratio: float
    profile_velocity_rad_s: float
    profile_acceleration_raw: int
    position_pid_raw: tuple[int, int, int]
    led: bool


class OutputState(NamedTuple):
    """What a safety test watches on one servo: the Torque Enable register, whether the motor
    really drives (register on, no shutdown, 1.0 Torque Limit > 0), and the alarm bits (2.0
    Hardware Error Status(70); 1.0 the alarm bits of its status error byte)."""

    torque_enable: int
    output_on: bool
    hardware_error: int


#: Called (with the bus lock held, in the thread that made the change) when a servo's
#: :class:`OutputState` changes; must be quick and must not take locks the bus caller holds.
OutputWatcher = Callable[['EmulatedServo', OutputState], None]


class EmulatedServo:
    """One MX-64 with firmware model 310 (Protocol 1.0 table) or 311 (2.0 table).

    Thread-safe: every public method takes the bus lock (shared with the packet server), so
    the plant may call :meth:`set_measured` / :meth:`command` from its own thread.
    """

    def __init__(
        self,
        firmware: Firmware,
        dxl_id: int,
        *,
        zero_position_raw: int = 2048,
        overrides: Mapping[str, int] | None = None,
        clock: Callable[[], float] = time.monotonic,
        lock: threading.RLock | None = None,
    ) -> None:
        self.firmware = firmware
        self.is_p2 = firmware.native_protocol == 2
        self._items = {it.name: it for it in firmware.items}
        self._codec = {
            it.name: (struct.Struct('<' + _STRUCT_CODES[it.size, it.signed]), it.address)
            for it in firmware.items
        }
        self._bounds = {
            it.name: (
                (-(1 << (8 * it.size - 1)), (1 << (8 * it.size - 1)) - 1)
                if it.signed
                else (0, (1 << (8 * it.size)) - 1)
            )
            for it in firmware.items
        }
        self._amap = firmware.address_map()
        self._indirect_data: dict[int, ControlItem] = {}
        for it in firmware.items:
            if it.name.startswith('indirect_data_'):
                n = it.name.removeprefix('indirect_data_')
                self._indirect_data[it.address] = self._items[f'indirect_address_{n}']
        self.zero_position_raw = int(zero_position_raw)
        self._clock = clock
        self._t0 = clock()
        self._lock = lock if lock is not None else threading.RLock()
        self._mem = bytearray(firmware.table_size)
        # bumped on every register change: command() is rebuilt only after one (the mock reads
        # it every 2 ms; decoding it costs ~15 us)
        self._revision = 0
        self._command_key: tuple[int, int, int] | None = None
        self._command_cache: ServoCommand | None = None
        # measured state (SI)
        self._position_rad = 0.0
        self._velocity_rad_s = 0.0
        self._current_a = 0.0
        self._load_ratio: float | None = None
        self._temperature_c = 25.0
        self._voltage_v = 12.0
        # alarm state
        self._p1_latched = 0
        self._p1_active = 0
        self._turn_offset_raw = 0
        self._registered: tuple[int, bytes] | None = None
        self.reboots = 0
        self.watcher: OutputWatcher | None = None
        self._watched: OutputState | None = None
        self._factory_defaults()
        item_id = self._items['id']
        if not item_id.minimum <= dxl_id <= item_id.maximum:
            raise ValueError(
                f'dxl_id must be in {item_id.minimum}..{item_id.maximum}, got {dxl_id}'
            )
        self._put('id', dxl_id)
        checked: list[tuple[ControlItem, int]] = []
        for name, value in (overrides or {}).items():
            item = self._items.get(name)
            if item is None:
                raise ValueError(f'unknown control-table item {name!r}')
            if not item.minimum <= value <= item.maximum:
                raise ValueError(f'{name} must be in {item.minimum}..{item.maximum}, got {value}')
            checked.append((item, value))
        # EEPROM overrides before power-on (e.g. Max Torque loads Torque Limit), RAM ones after
        # (like a driver's start-up writes: a reboot resets them, as on the real servo).
        for item, value in checked:
            if item.address < firmware.eeprom_end:
                self._put(item.name, value)
        self._power_on()
        for item, value in checked:
            if item.address >= firmware.eeprom_end:
                self._put(item.name, value)
        self._refresh()

    # ------------------------------------------------------------- raw register access
    def _get(self, name: str) -> int:
        st, address = self._codec[name]
        value: int = st.unpack_from(self._mem, address)[0]
        return value

    def _decode(self, mem: bytearray, item: ControlItem) -> int:
        st, address = self._codec[item.name]
        value: int = st.unpack_from(mem, address)[0]
        return value

    def _put(self, name: str, value: int, mem: bytearray | None = None) -> None:
        st, address = self._codec[name]
        item = self._items[name]
        v = int(value)
        if item.signed:
            v = to_signed(to_unsigned(v, item.size), item.size)
        else:
            v = to_unsigned(v, item.size)
        st.pack_into(self._mem if mem is None else mem, address, v)
        self._revision += 1

    def _put_clamped(self, name: str, value: int) -> None:
        lo, hi = self._bounds[name]
        self._put(name, min(max(int(value), lo), hi))

    def _factory_defaults(self, keep: Iterable[str] = ()) -> None:
        kept = {name: self._get(name) for name in keep}
        for it in self.firmware.items:
            if it.address < self.firmware.eeprom_end and it.default is not None:
                self._put(it.name, it.default)
        for name, value in kept.items():
            self._put(name, value)

    def _power_on(self) -> None:
        """RAM area to its power-on values (EEPROM kept); clears alarms and registrations."""
        eeprom_end = self.firmware.eeprom_end
        self._mem[eeprom_end:] = bytes(len(self._mem) - eeprom_end)
        self._revision += 1
        for it in self.firmware.items:
            if it.address >= eeprom_end and it.default is not None:
                self._put(it.name, it.default)
        self._p1_latched = 0
        self._turn_offset_raw = 0
        self._registered = None
        if self.is_p2:
            self._put('goal_pwm', self._get('pwm_limit'))
            self._put('goal_current', self._get('current_limit'))
        else:
            self._put('torque_limit', self._get('max_torque'))
        self._refresh()
        self._put('goal_position', self._get('present_position'))
        self._refresh()
        self._check_watch()

    # ------------------------------------------------------------- identity and status
    @property
    def dxl_id(self) -> int:
        with self._lock:
            return self._get('id')

    @property
    def model_number(self) -> int:
        return self.firmware.model_number

    @property
    def firmware_version(self) -> int:
        with self._lock:
            return self._get('firmware_version')

    @property
    def status_return_level(self) -> int:
        with self._lock:
            return self._get('status_return_level')

    @property
    def return_delay_s(self) -> float:
        """Return Delay Time in seconds (2 us/unit)."""
        with self._lock:
            return self._get('return_delay_time') * RETURN_DELAY_UNIT_S

    @property
    def baud_rate(self) -> int | None:
        """Baud rate the Baud Rate register selects (stored only; a pty ignores baud)."""
        with self._lock:
            return baud_rate_from_register(self.firmware.native_protocol, self._get('baud_rate'))

    @property
    def hardware_error_status(self) -> int:
        """2.0 Hardware Error Status(70); for 1.0 the latched alarm bits."""
        with self._lock:
            return self._get('hardware_error_status') if self.is_p2 else self._p1_latched

    @property
    def has_alert(self) -> bool:
        """True when a hardware alarm is latched (2.0 Alert bit / 1.0 latched bits)."""
        return self.hardware_error_status != 0

    def output_state(self) -> OutputState:
        """Torque Enable register, effective output and alarm bits (see :class:`OutputState`)."""
        with self._lock:
            torque_enable = self._get('torque_enable')
            if self.is_p2:
                alarm = self._get('hardware_error_status')
                on = torque_enable == 1 and alarm == 0
            else:
                alarm = self._p1_latched | self._p1_active
                on = torque_enable == 1 and self._get('torque_limit') > 0
            return OutputState(torque_enable, on, alarm)

    def watch(self, watcher: OutputWatcher | None) -> OutputState:
        """Call ``watcher`` on every later change of :meth:`output_state` (None: stop);
        returns the state now. Checked only where it can change (writes, actions, reboots,
        alarm trips), so watching costs nothing on the physics thread's register syncs."""
        with self._lock:
            self.watcher = watcher
            self._watched = self.output_state()
            return self._watched

    def _check_watch(self) -> None:
        watcher = self.watcher
        if watcher is None:
            return
        state = self.output_state()
        if state != self._watched:
            self._watched = state
            watcher(self, state)

    @property
    def p1_alarm_bits(self) -> int:
        """Alarm bits this servo adds to every Protocol 1.0 status error byte."""
        with self._lock:
            return self._p1_latched | self._p1_active

    def register(self, name: str) -> int:
        """Value of a control-table item by name (signed items decoded); for tests/diagnostics."""
        with self._lock:
            if name not in self._items:
                raise ValueError(f'unknown control-table item {name!r}')
            self._refresh()
            return self._get(name)

    def replies_to(self, instruction: int) -> bool:
        """Status Return Level rule: 0 = PING only, 1 = PING + reads, 2 = all."""
        if instruction == Instruction.PING:
            return True
        level = self.status_return_level
        if level == 0:
            return False
        if level == 1:
            return instruction in (Instruction.READ, Instruction.SYNC_READ, Instruction.BULK_READ)
        return True

    # ------------------------------------------------------------- physics interface
    def set_measured(
        self,
        position_rad: float,
        velocity_rad_s: float = 0.0,
        current_a: float = 0.0,
        temperature_c: float = 25.0,
        voltage_v: float = 12.0,
        load_ratio: float | None = None,
    ) -> None:
        """Feed the plant's state into the present-value registers.

        ``position_rad``/``velocity_rad_s``: shaft angle and rate (CCW positive, the servo's
        counting direction). ``current_a``: motor current (2.0 Present Current, 1.0 Current(68)).
        ``load_ratio``: signed output torque as a fraction of max torque for the 1.0 Present
        Load (default: ``current_a / 4.1 A``, the 12 V stall current). Temperature above
        Temperature Limit or voltage outside the Min/Max Voltage Limit trips the alarm.
        """
        values = (position_rad, velocity_rad_s, current_a, temperature_c, voltage_v)
        names = ('position_rad', 'velocity_rad_s', 'current_a', 'temperature_c', 'voltage_v')
        for n, v in zip(names, values, strict=True):
            if not math.isfinite(v):
                raise ValueError(f'{n} must be finite, got {v}')
        if load_ratio is not None and not math.isfinite(load_ratio):
            raise ValueError(f'load_ratio must be finite, got {load_ratio}')
        with self._lock:
            self._position_rad = float(position_rad)
            self._velocity_rad_s = float(velocity_rad_s)
            self._current_a = float(current_a)
            self._temperature_c = float(temperature_c)
            self._voltage_v = float(voltage_v)
            self._load_ratio = None if load_ratio is None else float(load_ratio)
            self._check_conditions()
            # present-value registers are rebuilt from these on every read (lazy)

    def command(self) -> ServoCommand:
        """The current command (see :class:`ServoCommand`)."""
        with self._lock:
            key = (self._revision, self.zero_position_raw, self._turn_offset_raw)
            if key != self._command_key or self._command_cache is None:
                self._command_cache = self._command_p2() if self.is_p2 else self._command_p1()
                self._command_key = key
            return self._command_cache

    def inject_hardware_error(self, kind: str) -> None:
        """Trip a hardware alarm: 'overload', 'overheating', 'input_voltage' (both firmwares),
        'electrical_shock', 'motor_encoder' (2.0 only). See the module docstring for effects."""
        if kind not in HARDWARE_ERROR_KINDS:
            raise ValueError(f'kind must be one of {sorted(HARDWARE_ERROR_KINDS)}, got {kind!r}')
        p1_bit, p2_bit = HARDWARE_ERROR_KINDS[kind]
        with self._lock:
            if self.is_p2:
                self._trip_p2(p2_bit)
            else:
                if p1_bit == 0:
                    raise ValueError(f'the Protocol 1.0 firmware has no {kind!r} alarm')
                self._trip_p1(p1_bit)
            self._refresh()

    def reboot(self) -> None:
        """Reboot: RAM to power-on values, alarms cleared, EEPROM kept."""
        with self._lock:
            self.reboots += 1
            self._power_on()

    def power_cycle(self) -> None:
        """Same as :meth:`reboot` (also clears a 1.0 EEPROM Lock, which lives in RAM)."""
        self.reboot()

    def factory_reset(self, option: int = 0xFF) -> ServoError:
        """Factory reset (0xFF all, 0x01 all but ID, 0x02 all but ID and baud; 1.0: all)."""
        with self._lock:
            if option == 0xFF:
                keep: tuple[str, ...] = ()
            elif option == 0x01:
                keep = ('id',)
            elif option == 0x02:
                keep = ('id', 'baud_rate')
            else:
                return ServoError.RANGE
            self._factory_defaults(keep)
            self._put('id', self._get('id') if keep else self._items['id'].default or 1)
            self._power_on()
            return ServoError.NONE

    # ------------------------------------------------------------- instructions
    def read(self, address: int, length: int) -> tuple[ServoError, bytes]:
        """Read ``length`` bytes from ``address`` (Access error past the table end)."""
        with self._lock:
            if address < 0 or length < 0 or address + length > self.firmware.table_size:
                return ServoError.ACCESS, b''
            self._refresh()
            data = bytearray(self._mem[address : address + length])
            if self.is_p2:
                for k in range(length):
                    addr_item = self._indirect_data.get(address + k)
                    if addr_item is not None:
                        target = self._decode(self._mem, addr_item)
                        data[k] = self._mem[target] if 0 <= target < len(self._mem) else 0
            return ServoError.NONE, bytes(data)

    def write(self, address: int, data: bytes) -> ServoError:
        """Write bytes at ``address`` with the servo's checks; nothing is written on error
        (except a 1.0 Goal Position clamped to the angle limits: Angle Limit error)."""
        with self._lock:
            return self._write(address, bytes(data), commit=True)

    def reg_write(self, address: int, data: bytes) -> ServoError:
        """Check and store a write for a later Action (Registered flag = 1)."""
        with self._lock:
            err = self._write(address, bytes(data), commit=False)
            if err in (ServoError.NONE, ServoError.ANGLE_LIMIT):
                self._registered = (address, bytes(data))
                self._put('registered_instruction' if self.is_p2 else 'registered', 1)
            return err

    def action(self) -> ServoError:
        """Execute the registered write (Instruction error if none)."""
        with self._lock:
            if self._registered is None:
                return ServoError.INSTRUCTION
            address, data = self._registered
            self._registered = None
            self._put('registered_instruction' if self.is_p2 else 'registered', 0)
            return self._write(address, data, commit=True)

    def clear(self, params: bytes) -> ServoError:
        """2.0 Clear: ``01 44 58 4C 22`` resets the multi-turn count (position -> 0..4095)."""
        with self._lock:
            if params != _CLEAR_MULTI_TURN:
                return ServoError.RANGE
            base = self._p2_position_raw_unwrapped()
            self._turn_offset_raw = (base // 4096) * 4096
            self._refresh()
            return ServoError.NONE

    def _write(self, address: int, data: bytes, *, commit: bool) -> ServoError:
        fw = self.firmware
        n = len(data)
        if n == 0:
            return ServoError.DATA_LENGTH
        if address < 0 or address + n > fw.table_size:
            return ServoError.ACCESS
        new = bytearray(self._mem)
        touched: dict[str, ControlItem] = {}
        direct_bytes: dict[str, int] = {}
        for k, b in enumerate(data):
            a = address + k
            item = self._amap.get(a)
            if item is None:
                continue  # reserved byte
            if self.is_p2 and a in self._indirect_data:
                target = self._decode(self._mem, self._indirect_data[a])
                titem = self._amap.get(target)
                if titem is None or target in self._indirect_data:
                    continue
                new[target] = b
                touched[titem.name] = titem
                continue
            new[a] = b
            touched[item.name] = item
            direct_bytes[item.name] = direct_bytes.get(item.name, 0) + 1
        if not touched:
            return ServoError.ACCESS
        torque_on = self._get('torque_enable') == 1
        for name, item in touched.items():
            if not item.writable:
                return ServoError.ACCESS
            if self.is_p2 and name in direct_bytes and direct_bytes[name] != item.size:
                return ServoError.DATA_LENGTH
            if item.address < fw.eeprom_end:
                if self.is_p2 and torque_on:
                    return ServoError.ACCESS
                if not self.is_p2 and self._get('lock') == 1:
                    return ServoError.ACCESS
            value = self._decode(new, item)
            if not item.minimum <= value <= item.maximum:
                return ServoError.RANGE
        result = ServoError.NONE
        if self.is_p2:
            err = self._check_p2_limits(new, touched)
            if err is not ServoError.NONE:
                return err
            if (
                'torque_enable' in touched
                and self._decode(new, touched['torque_enable']) == 1
                and self._get('hardware_error_status') != 0
            ):
                self._put('torque_enable', 0, new)  # only REBOOT restores torque
        else:
            err, result = self._check_p1_limits(new, touched)
            if err is not ServoError.NONE:
                return err
        if not commit:
            return result
        old_mode = self._get('operating_mode') if self.is_p2 else None
        self._mem[:] = new
        self._revision += 1
        if self.is_p2:
            if old_mode is not None and self._get('operating_mode') != old_mode:
                # changing the mode resets Goal PWM/Current (docs/hardware.md §1.3)
                self._put('goal_pwm', self._get('pwm_limit'))
                self._put('goal_current', self._get('current_limit'))
        elif 'torque_limit' in touched and self._get('torque_limit') > 0:
            self._p1_latched = 0  # documented 1.0 recovery from an alarm shutdown
        self._refresh()
        self._check_watch()
        return result

    def _check_p2_limits(self, new: bytearray, touched: Mapping[str, ControlItem]) -> ServoError:
        def val(name: str) -> int:
            return self._decode(new, self._items[name])

        if 'operating_mode' in touched and val('operating_mode') not in P2_VALID_OPERATING_MODES:
            return ServoError.RANGE
        if 'goal_position' in touched:
            gp = val('goal_position')
            mode = val('operating_mode')
            if mode in (OperatingMode.EXTENDED_POSITION, OperatingMode.CURRENT_BASED_POSITION):
                if abs(gp) > P2_EXTENDED_POSITION_RANGE:
                    return ServoError.RANGE
            elif not val('min_position_limit') <= gp <= val('max_position_limit'):
                return ServoError.DATA_LIMIT
        if 'goal_velocity' in touched and abs(val('goal_velocity')) > val('velocity_limit'):
            return ServoError.DATA_LIMIT
        if 'goal_current' in touched and abs(val('goal_current')) > val('current_limit'):
            return ServoError.DATA_LIMIT
        if 'goal_pwm' in touched and abs(val('goal_pwm')) > val('pwm_limit'):
            return ServoError.DATA_LIMIT
        return ServoError.NONE

    def _check_p1_limits(
        self, new: bytearray, touched: Mapping[str, ControlItem]
    ) -> tuple[ServoError, ServoError]:
        """(refusing error, non-refusing result) for the 1.0 firmware."""

        def val(name: str) -> int:
            return self._decode(new, self._items[name])

        mode = self._p1_mode(val('cw_angle_limit'), val('ccw_angle_limit'), 0)
        result = ServoError.NONE
        if (
            'moving_speed' in touched
            and mode != OperatingMode.VELOCITY
            and val('moving_speed') > 1023
        ):
            return ServoError.RANGE, result
        if 'goal_position' in touched and mode != OperatingMode.EXTENDED_POSITION:
            gp = val('goal_position')
            if not 0 <= gp <= 4095:
                return ServoError.RANGE, result
            if mode == OperatingMode.POSITION:
                lo, hi = val('cw_angle_limit'), val('ccw_angle_limit')
                if gp < lo or gp > hi:
                    self._put('goal_position', min(max(gp, lo), hi), new)
                    result = ServoError.ANGLE_LIMIT
        return ServoError.NONE, result

    # ------------------------------------------------------------- alarms
    def _trip_p2(self, bit: int) -> None:
        if bit & self._get('shutdown'):
            self._put('hardware_error_status', self._get('hardware_error_status') | bit)
            self._put('torque_enable', 0)
            self._check_watch()

    def _trip_p1(self, bit: int) -> None:
        self._p1_latched |= bit
        if bit & self._get('alarm_shutdown'):
            self._put('torque_limit', 0)
        self._check_watch()

    def _check_conditions(self) -> None:
        if self.is_p2:
            over_temp = self._temperature_c > self._get('temperature_limit')
            lo_v = self._get('min_voltage_limit') * VOLTAGE_UNIT_V
            hi_v = self._get('max_voltage_limit') * VOLTAGE_UNIT_V
            if over_temp:
                self._trip_p2(HARDWARE_ERROR_KINDS['overheating'][1])
            if not lo_v <= self._voltage_v <= hi_v:
                self._trip_p2(HARDWARE_ERROR_KINDS['input_voltage'][1])
            return
        active = 0
        if self._temperature_c > self._get('temperature_limit'):
            active |= P1ErrorBit.OVERHEATING
        lo_v = self._get('min_voltage_limit') * VOLTAGE_UNIT_V
        hi_v = self._get('max_voltage_limit') * VOLTAGE_UNIT_V
        if not lo_v <= self._voltage_v <= hi_v:
            active |= P1ErrorBit.INPUT_VOLTAGE
        if active != self._p1_active:
            self._p1_active = active
            self._check_watch()
        shutdown = active & self._get('alarm_shutdown')
        for bit in (P1ErrorBit.OVERHEATING, P1ErrorBit.INPUT_VOLTAGE):
            if shutdown & bit:
                self._trip_p1(bit)

    # ------------------------------------------------------------- present values
    def _position_units(self) -> int:
        return round(self._position_rad / RAD_PER_POSITION_UNIT)

    def _p2_sign(self) -> int:
        return -1 if self._get('drive_mode') & 0x01 else 1

    def _p2_position_raw_unwrapped(self) -> int:
        return (
            self._p2_sign() * self._position_units()
            + self.zero_position_raw
            + self._get('homing_offset')
        )

    @staticmethod
    def _p1_mode(cw: int, ccw: int, torque_mode: int) -> OperatingMode:
        if torque_mode == 1:
            return OperatingMode.CURRENT
        if cw == 0 and ccw == 0:
            return OperatingMode.VELOCITY
        if cw == 4095 and ccw == 4095:
            return OperatingMode.EXTENDED_POSITION
        return OperatingMode.POSITION

    def _p1_current_mode(self) -> OperatingMode:
        return self._p1_mode(
            self._get('cw_angle_limit'),
            self._get('ccw_angle_limit'),
            self._get('torque_control_mode_enable'),
        )

    def _refresh(self) -> None:
        tick = int((self._clock() - self._t0) * 1000.0) % 32768
        self._put('realtime_tick', tick)
        temperature = min(max(round(self._temperature_c), 0), 255)
        if self.is_p2:
            sign = self._p2_sign()
            pos = self._p2_position_raw_unwrapped() - self._turn_offset_raw
            self._put('present_position', min(max(pos, _INT32_MIN), _INT32_MAX))
            vel = sign * round(self._velocity_rad_s / RAD_S_PER_P2_VELOCITY_UNIT)
            self._put_clamped('present_velocity', vel)
            self._put_clamped('present_current', sign * round(self._current_a / P2_CURRENT_UNIT_A))
            self._put_clamped(
                'present_input_voltage', max(round(self._voltage_v / VOLTAGE_UNIT_V), 0)
            )
            self._put('present_temperature', temperature)
            self._put('present_pwm', 0)
            self._put('moving', 1 if abs(vel) > self._get('moving_threshold') else 0)
            self._put('velocity_trajectory', 0)
            self._put('position_trajectory', self._get('goal_position'))
            return
        units = self._position_units() + self.zero_position_raw
        if self._p1_current_mode() == OperatingMode.EXTENDED_POSITION:
            pos = (units + self._get('multi_turn_offset')) // self._get('resolution_divider')
            pos = min(max(pos, -28672), 28672)
        else:
            pos = units % 4096
        self._put('present_position', pos)
        speed = round(self._velocity_rad_s / RAD_S_PER_P1_SPEED_UNIT)
        self._put('present_speed', encode_direction_bit10(speed))
        load = self._load_ratio
        if load is None:
            load = self._current_a / STALL_CURRENT_A_12V
        self._put('present_load', encode_direction_bit10(round(load / P1_LOAD_UNIT_RATIO)))
        self._put('present_voltage', min(max(round(self._voltage_v / VOLTAGE_UNIT_V), 0), 255))
        self._put('present_temperature', temperature)
        current = P1_CURRENT_ZERO_RAW + round(self._current_a / P1_CURRENT_UNIT_A)
        self._put('current', min(max(current, 0), 4095))
        self._put('moving', 1 if speed != 0 else 0)

    # ------------------------------------------------------------- commands
    def _command_p2(self) -> ServoCommand:
        sign = self._p2_sign()
        goal_units = (
            self._get('goal_position')
            + self._turn_offset_raw
            - self._get('homing_offset')
            - self.zero_position_raw
        )
        mode = OperatingMode(self._get('operating_mode'))
        return ServoCommand(
            dxl_id=self._get('id'),
            operating_mode=mode,
            torque_enabled=self._get('torque_enable') == 1
            and self._get('hardware_error_status') == 0,
            goal_position_rad=sign * goal_units * RAD_PER_POSITION_UNIT,
            goal_velocity_rad_s=sign * self._get('goal_velocity') * RAD_S_PER_P2_VELOCITY_UNIT,
            goal_current_a=sign * self._get('goal_current') * P2_CURRENT_UNIT_A,
            current_limit_a=self._get('current_limit') * P2_CURRENT_UNIT_A,
            torque_limit_ratio=self._get('pwm_limit') / 885.0,
            goal_pwm_ratio=sign * self._get('goal_pwm') / 885.0,
            profile_velocity_rad_s=self._get('profile_velocity') * RAD_S_PER_P2_VELOCITY_UNIT,
            profile_acceleration_raw=self._get('profile_acceleration'),
            position_pid_raw=(
                self._get('position_p_gain'),
                self._get('position_i_gain'),
                self._get('position_d_gain'),
            ),
            led=self._get('led') == 1,
        )

    def _command_p1(self) -> ServoCommand:
        mode = self._p1_current_mode()
        goal = self._get('goal_position')
        if mode == OperatingMode.EXTENDED_POSITION:
            units = (
                goal * self._get('resolution_divider')
                - self._get('multi_turn_offset')
                - self.zero_position_raw
            )
        else:
            units = goal - self.zero_position_raw
        speed_raw = self._get('moving_speed')
        if mode == OperatingMode.VELOCITY:
            goal_vel = decode_direction_bit10(speed_raw) * RAD_S_PER_P1_SPEED_UNIT
        else:
            goal_vel = (speed_raw & 0x3FF) * RAD_S_PER_P1_SPEED_UNIT
        torque_limit = self._get('torque_limit')
        ratio = torque_limit / 1023.0
        return ServoCommand(
            dxl_id=self._get('id'),
            operating_mode=mode,
            torque_enabled=self._get('torque_enable') == 1 and torque_limit > 0,
            goal_position_rad=units * RAD_PER_POSITION_UNIT,
            goal_velocity_rad_s=goal_vel,
            goal_current_a=decode_direction_bit10(self._get('goal_torque')) * P1_CURRENT_UNIT_A,
            current_limit_a=ratio * STALL_CURRENT_A_12V,
            torque_limit_ratio=ratio,
            goal_pwm_ratio=ratio,
            profile_velocity_rad_s=0.0,
            profile_acceleration_raw=self._get('goal_acceleration'),
            position_pid_raw=(self._get('p_gain'), self._get('i_gain'), self._get('d_gain')),
            led=self._get('led') == 1,
        )


class Reply(NamedTuple):
    """A status packet to send after ``delay_s`` (the servo's Return Delay Time)."""

    delay_s: float
    data: bytes
    dxl_id: int


class DynamixelBus:
    """N emulated MX-64 servos on one half-duplex wire.

    ``model_number`` 310 (Protocol 1.0 firmware) or 311 (2.0 firmware). ``protocol`` defaults
    to the firmware's native one (311 with ``protocol=1`` = Protocol Type(13) = 1: 2.0 table,
    1.0 packets). ``return_delay_time`` / ``status_return_level`` / ``baud_rate`` set those
    registers (raw values; ``None`` = factory default, e.g. RDT 250 = 500 us; rig practice is
    RDT 0). They are EEPROM items except the 2.0 Status Return Level(68), which is RAM and so
    returns to 2 after a Reboot, as on the real servo. Servos are addressed by *index*
    (``servo(0)`` .. ``servo(N-1)``, stable even if the host changes an ID) or by current ID
    (``servo_by_id``).
    """

    def __init__(
        self,
        model_number: int = 311,
        ids: Sequence[int] = (1, 2, 3, 4),
        *,
        protocol: int | None = None,
        return_delay_time: int | None = None,
        status_return_level: int | None = None,
        baud_rate: int | None = None,
        zero_position_raw: int = 2048,
        clock: Callable[[], float] = time.monotonic,
        inter_byte_timeout_s: float = 0.01,
        p2_action_status: bool = True,
    ) -> None:
        firmware = firmware_for_model(model_number)
        self.firmware = firmware
        self.protocol = firmware.native_protocol if protocol is None else protocol
        if self.protocol not in (1, 2):
            raise ValueError(f'protocol must be 1 or 2, got {protocol}')
        if len(set(ids)) != len(ids) or not ids:
            raise ValueError(f'ids must be non-empty and distinct, got {list(ids)}')
        overrides: dict[str, int] = {}
        if return_delay_time is not None:
            overrides['return_delay_time'] = return_delay_time
        if status_return_level is not None:
            overrides['status_return_level'] = status_return_level
        if baud_rate is not None:
            overrides['baud_rate'] = baud_rate
        if firmware.native_protocol == 2:
            overrides['protocol_type'] = self.protocol
        self._clock = clock
        self.lock = threading.RLock()
        self._servos = tuple(
            EmulatedServo(
                firmware,
                i,
                zero_position_raw=zero_position_raw,
                overrides=overrides,
                clock=clock,
                lock=self.lock,
            )
            for i in ids
        )
        self.p2_action_status = p2_action_status
        self._parser: Protocol1Parser | Protocol2Parser = (
            Protocol1Parser(inter_byte_timeout_s)
            if self.protocol == 1
            else Protocol2Parser(inter_byte_timeout_s)
        )
        self.packets_handled = 0
        self.bad_packets = 0
        #: host control cycles seen: a write instruction followed by a read (the bridge writes
        #: the goals, then reads the present state); the lockstep mock advances one control
        #: period per cycle, and waits on :attr:`host_cycle_event` for the next one
        self.host_cycles = 0
        self.host_cycle_event = threading.Event()
        self._written_since_read = False

    # ------------------------------------------------------------- servos
    @property
    def servos(self) -> tuple[EmulatedServo, ...]:
        return self._servos

    def servo(self, index: int) -> EmulatedServo:
        """Servo by index 0..N-1 (construction order of ``ids``)."""
        if not 0 <= index < len(self._servos):
            raise ValueError(f'servo index must be in 0..{len(self._servos) - 1}, got {index}')
        return self._servos[index]

    def servo_by_id(self, dxl_id: int) -> EmulatedServo:
        """Servo whose ID register is ``dxl_id`` (ValueError if none)."""
        for s in self._servos:
            if s.dxl_id == dxl_id:
                return s
        raise ValueError(f'no servo with ID {dxl_id}')

    def inject_hardware_error(self, dxl_id: int, kind: str) -> None:
        """``servo_by_id(dxl_id).inject_hardware_error(kind)``."""
        self.servo_by_id(dxl_id).inject_hardware_error(kind)

    def watch(self, watcher: Callable[[int, OutputState], None] | None) -> list[OutputState]:
        """Call ``watcher(index, state)`` whenever a servo's :class:`OutputState` changes, from
        the thread that applied the change (the bus server's for a host write), with the bus
        lock held; returns every servo's state now. None stops watching."""
        with self.lock:
            states = []
            for index, servo in enumerate(self._servos):
                if watcher is None:
                    states.append(servo.watch(None))
                else:
                    states.append(servo.watch(_IndexedWatcher(index, watcher)))
            return states

    def commands(self) -> tuple[ServoCommand, ...]:
        """Commands of all servos in index order (one lock acquisition)."""
        with self.lock:
            return tuple(s.command() for s in self._servos)

    def reset_parser(self) -> None:
        """Forget partially received bytes (e.g. after an unplug)."""
        with self.lock:
            self._parser.reset()

    # ------------------------------------------------------------- wire
    def handle_bytes(self, data: bytes, now_s: float | None = None) -> list[Reply]:
        """Feed bytes from the host; returns the status packets to send, in wire order."""
        now = self._clock() if now_s is None else now_s
        with self.lock:
            replies: list[Reply] = []
            for pkt in self._parser.feed(data, now):
                replies.extend(self.handle_packet(pkt))
            return replies

    def handle_packet(self, pkt: Packet) -> list[Reply]:
        """Status packets for one received instruction packet (never raises on bad input)."""
        with self.lock:
            self.packets_handled += 1
            if not pkt.valid:
                self.bad_packets += 1
                return [
                    self._status(s, ServoError.CHECKSUM)
                    for s in self._targets(pkt.dxl_id, broadcast_ok=False)
                    if s.replies_to(pkt.code)
                ]
            handler = self._handlers.get(pkt.code)
            if handler is None:
                return [
                    self._status(s, ServoError.INSTRUCTION)
                    for s in self._targets(pkt.dxl_id, broadcast_ok=False)
                    if s.replies_to(pkt.code)
                ]
            replies = handler(self, pkt)
            # counted after the handler, with the lock still held: a lockstep advance woken by
            # the event cannot sync the registers under a read that is being answered
            if pkt.code in _WRITE_INSTRUCTIONS:
                self._written_since_read = True
            elif pkt.code in _READ_INSTRUCTIONS and self._written_since_read:
                self._written_since_read = False
                self.host_cycles += 1
                self.host_cycle_event.set()
            return replies

    # ------------------------------------------------------------- helpers
    def _targets(self, dxl_id: int, *, broadcast_ok: bool) -> list[EmulatedServo]:
        if dxl_id == BROADCAST_ID:
            return list(self._servos) if broadcast_ok else []
        return [s for s in self._servos if s.dxl_id == dxl_id]

    def _status(self, servo: EmulatedServo, err: ServoError, params: bytes = b'') -> Reply:
        dxl_id = servo.dxl_id
        if self.protocol == 1:
            code = _P1_ERROR_BITS[err] | servo.p1_alarm_bits
            if servo.is_p2 and servo.has_alert:
                code |= _p2_hw_to_p1_bits(servo.hardware_error_status)
            data = encode_p1(dxl_id, code & 0x7F, params)
        else:
            code = _P2_ERROR_NUMBERS[err]
            if servo.has_alert:
                code |= P2_ERRBIT_ALERT
            data = encode_p2_status(dxl_id, code, params)
        return Reply(servo.return_delay_s, data, dxl_id)

    def _addr_len(self, params: bytes, offset: int = 0) -> tuple[int, int]:
        if self.protocol == 1:
            return params[offset], params[offset + 1]
        return (
            params[offset] | (params[offset + 1] << 8),
            params[offset + 2] | (params[offset + 3] << 8),
        )

    def _malformed(self, pkt: Packet) -> list[Reply]:
        err = ServoError.INSTRUCTION if self.protocol == 1 else ServoError.RESULT_FAIL
        return [
            self._status(s, err)
            for s in self._targets(pkt.dxl_id, broadcast_ok=False)
            if s.replies_to(pkt.code)
        ]

    # ------------------------------------------------------------- instruction handlers
    def _on_ping(self, pkt: Packet) -> list[Reply]:
        if pkt.dxl_id == BROADCAST_ID and self.protocol == 1:
            return []
        out = []
        for s in self._targets(pkt.dxl_id, broadcast_ok=True):
            params = b''
            if self.protocol == 2:
                params = bytes(
                    [s.model_number & 0xFF, s.model_number >> 8, s.firmware_version & 0xFF]
                )
            out.append(self._status(s, ServoError.NONE, params))
        return out

    def _on_read(self, pkt: Packet) -> list[Reply]:
        if len(pkt.params) != (2 if self.protocol == 1 else 4):
            return self._malformed(pkt)
        address, length = self._addr_len(pkt.params)
        out = []
        for s in self._targets(pkt.dxl_id, broadcast_ok=False):
            if s.replies_to(pkt.code):
                err, data = s.read(address, length)
                out.append(self._status(s, err, data))
        return out

    def _on_write(self, pkt: Packet) -> list[Reply]:
        head = 1 if self.protocol == 1 else 2
        if len(pkt.params) < head + 1:
            return self._malformed(pkt)
        address = pkt.params[0] if head == 1 else pkt.params[0] | (pkt.params[1] << 8)
        data = pkt.params[head:]
        out = []
        for s in self._targets(pkt.dxl_id, broadcast_ok=True):
            if pkt.code == Instruction.REG_WRITE:
                err = s.reg_write(address, data)
            else:
                err = s.write(address, data)
            if pkt.dxl_id != BROADCAST_ID and s.replies_to(pkt.code):
                out.append(self._status(s, err))
        return out

    def _on_action(self, pkt: Packet) -> list[Reply]:
        out = []
        for s in self._targets(pkt.dxl_id, broadcast_ok=True):
            err = s.action()
            if pkt.dxl_id == BROADCAST_ID or not s.replies_to(pkt.code):
                continue
            if self.protocol == 2 and not self.p2_action_status:
                continue
            out.append(self._status(s, err))
        return out

    def _on_factory_reset(self, pkt: Packet) -> list[Reply]:
        if self.protocol == 1:
            if pkt.params:
                return self._malformed(pkt)
            option = 0xFF
        else:
            if len(pkt.params) != 1:
                return self._malformed(pkt)
            option = pkt.params[0]
        out = []
        for s in self._targets(pkt.dxl_id, broadcast_ok=True):
            err = ServoError.RANGE if option not in (0xFF, 0x01, 0x02) else ServoError.NONE
            if pkt.dxl_id != BROADCAST_ID and s.replies_to(pkt.code):
                out.append(self._status(s, err))  # answered with the old ID, then reset
            if err is ServoError.NONE:
                s.factory_reset(option)
        return out

    def _on_reboot(self, pkt: Packet) -> list[Reply]:
        if self.protocol == 1:
            return self._on_unknown(pkt)
        out = []
        for s in self._targets(pkt.dxl_id, broadcast_ok=True):
            if pkt.dxl_id != BROADCAST_ID and s.replies_to(pkt.code):
                out.append(self._status(s, ServoError.NONE))
            s.reboot()
        return out

    def _on_clear(self, pkt: Packet) -> list[Reply]:
        if self.protocol == 1:
            return self._on_unknown(pkt)
        out = []
        for s in self._targets(pkt.dxl_id, broadcast_ok=True):
            err = s.clear(pkt.params)
            if pkt.dxl_id != BROADCAST_ID and s.replies_to(pkt.code):
                out.append(self._status(s, err))
        return out

    def _on_sync_write(self, pkt: Packet) -> list[Reply]:
        if pkt.dxl_id != BROADCAST_ID:
            return []
        p = pkt.params
        head = 2 if self.protocol == 1 else 4
        if len(p) < head:
            return []
        address, length = self._addr_len(p)
        block = length + 1
        body = p[head:]
        if length == 0 or len(body) % block != 0:
            return []
        for k in range(0, len(body), block):
            for s in self._targets(body[k], broadcast_ok=False):
                s.write(address, body[k + 1 : k + block])
        return []

    def _on_sync_read(self, pkt: Packet) -> list[Reply]:
        if self.protocol == 1:
            return self._on_unknown(pkt)
        if pkt.dxl_id != BROADCAST_ID or len(pkt.params) < 5:
            return []
        address, length = self._addr_len(pkt.params)
        return self._read_many((i, address, length) for i in pkt.params[4:])

    def _on_bulk_read(self, pkt: Packet) -> list[Reply]:
        if pkt.dxl_id != BROADCAST_ID:
            return []
        p = pkt.params
        requests: list[tuple[int, int, int]] = []
        if self.protocol == 1:
            if not p or (len(p) - 1) % 3 != 0:
                return []
            for k in range(1, len(p), 3):
                requests.append((p[k + 1], p[k + 2], p[k]))  # [len, id, addr]
        else:
            if not p or len(p) % 5 != 0:
                return []
            for k in range(0, len(p), 5):
                requests.append((p[k], p[k + 1] | (p[k + 2] << 8), p[k + 3] | (p[k + 4] << 8)))
        return self._read_many(requests)

    def _read_many(self, requests: Iterable[tuple[int, int, int]]) -> list[Reply]:
        out = []
        seen: set[int] = set()
        for dxl_id, address, length in requests:
            if dxl_id in seen or dxl_id == BROADCAST_ID:
                continue  # a repeated ID: only its first entry counts
            seen.add(dxl_id)
            for s in self._targets(dxl_id, broadcast_ok=False):
                if s.replies_to(Instruction.BULK_READ):
                    err, data = s.read(address, length)
                    out.append(self._status(s, err, data))
        return out

    def _on_bulk_write(self, pkt: Packet) -> list[Reply]:
        if self.protocol == 1:
            return self._on_unknown(pkt)
        if pkt.dxl_id != BROADCAST_ID:
            return []
        p = pkt.params
        k = 0
        while k + 5 <= len(p):
            dxl_id = p[k]
            address, length = self._addr_len(p, k + 1)
            data = p[k + 5 : k + 5 + length]
            if length == 0 or len(data) != length:
                break
            for s in self._targets(dxl_id, broadcast_ok=False):
                s.write(address, data)
            k += 5 + length
        return []

    def _on_unknown(self, pkt: Packet) -> list[Reply]:
        return [
            self._status(s, ServoError.INSTRUCTION)
            for s in self._targets(pkt.dxl_id, broadcast_ok=False)
            if s.replies_to(pkt.code)
        ]

    _handlers: ClassVar[dict[int, Callable[[DynamixelBus, Packet], list[Reply]]]] = {
        Instruction.PING: _on_ping,
        Instruction.READ: _on_read,
        Instruction.WRITE: _on_write,
        Instruction.REG_WRITE: _on_write,
        Instruction.ACTION: _on_action,
        Instruction.FACTORY_RESET: _on_factory_reset,
        Instruction.REBOOT: _on_reboot,
        Instruction.CLEAR: _on_clear,
        Instruction.SYNC_WRITE: _on_sync_write,
        Instruction.SYNC_READ: _on_sync_read,
        Instruction.BULK_READ: _on_bulk_read,
        Instruction.BULK_WRITE: _on_bulk_write,
    }


_WRITE_INSTRUCTIONS = frozenset(
    {
        Instruction.WRITE,
        Instruction.REG_WRITE,
        Instruction.ACTION,
        Instruction.SYNC_WRITE,
        Instruction.BULK_WRITE,
    }
)
_READ_INSTRUCTIONS = frozenset({Instruction.READ, Instruction.SYNC_READ, Instruction.BULK_READ})


class _IndexedWatcher:
    """Adapts a bus watcher ``(index, state)`` to one servo's watcher."""

    def __init__(self, index: int, watcher: Callable[[int, OutputState], None]) -> None:
        self.index = index
        self.watcher = watcher

    def __call__(self, _servo: EmulatedServo, state: OutputState) -> None:
        self.watcher(self.index, state)


def _p2_hw_to_p1_bits(hw: int) -> int:
    """2.0 hardware error bits as 1.0 status bits (2.0 firmware answering 1.0 packets)."""
    bits = 0
    for p1_bit, p2_bit in HARDWARE_ERROR_KINDS.values():
        if hw & p2_bit:
            bits |= p1_bit
    return bits


class DynamixelBusEmulator:
    """Serves a :class:`DynamixelBus` on a pty (default symlink ``/tmp/contiro/dynamixel``).

    Use :meth:`poll` from your own loop, or :meth:`start` a background thread and
    :meth:`stop` it. ``honour_return_delay`` sleeps each servo's Return Delay Time before its
    status packet (bulk/sync reads: one after another, as on the wire);
    ``simulate_wire_time`` additionally sleeps the 10 bits/byte transmission time at the baud
    rate the servo's Baud Rate register selects. Exceptions inside the serving loop are
    counted (``errors``, ``last_error``) and never stop it.
    """

    def __init__(
        self,
        bus: DynamixelBus,
        device: PtyDevice | None = None,
        *,
        name: str = 'dynamixel',
        link_dir: str | Path = DEFAULT_LINK_DIR,
        honour_return_delay: bool = True,
        simulate_wire_time: bool = False,
        poll_interval_s: float = 0.005,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.bus = bus
        self.device = device if device is not None else PtyDevice(name, link_dir)
        self.device.open()
        self.honour_return_delay = honour_return_delay
        self.simulate_wire_time = simulate_wire_time
        self.poll_interval_s = poll_interval_s
        self._sleep = sleep
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._noise: random.Random | None = None
        self.noise_replies = 0
        self.errors = 0
        self.last_error: BaseException | None = None

    def set_noise(self, rng: random.Random | None) -> None:
        """Answer every instruction with random bytes of the status packet's length drawn from
        ``rng`` instead of the status packet (None: normal status packets again). The
        instructions themselves are still executed: only the servo-to-host direction is noise."""
        self._noise = rng

    @property
    def noise_on(self) -> bool:
        return self._noise is not None

    @property
    def link_path(self) -> Path:
        return self.device.link_path

    def poll(self, timeout_s: float = 0.0) -> int:
        """Read what the host sent (waiting up to ``timeout_s``), answer it; returns the
        number of status packets written."""
        data = self.device.read(timeout_s)
        replies = self.bus.handle_bytes(data)
        for reply in replies:
            delay = reply.delay_s if self.honour_return_delay else 0.0
            if self.simulate_wire_time:
                baud = self._baud_of(reply.dxl_id)
                if baud:
                    delay += len(reply.data) * 10.0 / baud
            if delay > 0.0:
                self._sleep(delay)
            noise = self._noise
            if noise is None:
                self.device.write(reply.data)
            else:
                self.device.write(noise.randbytes(len(reply.data)))
                self.noise_replies += 1
        return len(replies)

    def _baud_of(self, dxl_id: int) -> int | None:
        with contextlib.suppress(ValueError):
            return self.bus.servo_by_id(dxl_id).baud_rate
        return None

    def start(self) -> DynamixelBusEmulator:
        """Serve from a daemon thread until :meth:`stop`."""
        if self._thread is not None and self._thread.is_alive():
            return self
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name=f'dxl-emulator-{self.device.name}', daemon=True
        )
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll(self.poll_interval_s)
            except Exception as exc:  # keep serving whatever happens
                self.errors += 1
                self.last_error = exc
                self._stop.wait(self.poll_interval_s)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the serving thread (the pty stays plugged)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def close(self) -> None:
        """Stop and unplug."""
        self.stop()
        self.device.close()

    def unplug(self) -> None:
        self.device.unplug()
        self.bus.reset_parser()

    def replug(self) -> None:
        self.device.replug()
        self.bus.reset_parser()

    def __enter__(self) -> DynamixelBusEmulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
