"""Dynamixel MX-64 bus client over ``dynamixel_sdk`` (ROS-free; the bridge node's whole bus side).

Everything goes through the SDK's ``PortHandler`` / ``PacketHandler`` / group classes; no packet
is built by hand. Facts from docs/hardware.md §1 (tables, packets, SDK
behaviour); units and signs from :mod:`contiro_drivers.dynamixel_units` (raw 2048 = 0 rad,
CCW positive, torque via the linear torque constant). No paper equation is implemented here.

One class per protocol, as the SDK has one packet handler per protocol: :class:`DynamixelBusClient`
holds what both share, :class:`Protocol1BusClient` (model 310) and :class:`Protocol2BusClient`
(model 311) what differs, and :func:`bus_client` picks one from the configured protocol, once.

Per control cycle the bridge makes exactly two bus transactions:

* one Sync Write of Goal Current(102) (2.0, current mode) / Goal Torque(71) (1.0, torque control
  mode) or Goal Position(116 / 30) for all servos (no status reply);
* one read of all servos' present values: 2.0 a Sync Read of the contiguous block 126..135
  (current, velocity, position); 1.0 a Bulk Read of 36..41 (position, speed, load) per servo,
  because Protocol 1.0 has no Sync Read. Signs are decoded per firmware (two's complement on
  2.0, the bit-10 direction on 1.0).

The status packets of these reads are received with ``PacketHandler.readRx`` one servo at a time
(the same calls the SDK's ``GroupSyncRead.rxPacket`` makes), because the group classes drop the
status error byte: that byte carries the 2.0 Alert bit (then Hardware Error Status(70) is read)
and the 1.0 overload / overheating / input-voltage bits. A read either returns fresh values for
every servo or fails as a whole (:class:`ReadResult` with ``reading=None``); partial or old data
is never returned as fresh. Exceptions from pyserial (unplugged adapter: EOF / EIO) are caught,
the SDK's ``is_using`` flag is released, and the call is reported as a port error.

SDK quirks handled here (dynamixel_sdk 4.1.0):

* ``GroupBulkRead.txPacket`` passes a 4th argument to ``Protocol1PacketHandler.bulkReadTx``,
  which does not take it (TypeError), so the 1.0 Bulk Read is sent with
  ``bulkReadTx(port, group.param, 3 * n)`` after ``group.makeParam()``.
* The SDK's packet timeout assumes a 16 ms USB latency timer
  (``tx_time * n + 2 * 16 + 2`` ms). :class:`TimedPortHandler` uses the measured latency
  timer of a ttyUSB adapter instead (or ``latency_timer_ms`` if given).
* ``PortHandler.setBaudRate`` only accepts its own list of rates (no 2.25 M / 4.5 M).
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Final

import dynamixel_sdk as sdk
import numpy as np
import numpy.typing as npt
import serial
from dynamixel_sdk import port_handler as sdk_port_handler

from contiro_drivers import dynamixel_units as du

__all__ = [
    'COMM_PORT_ERROR',
    'P1_HARDWARE_ERROR_BITS',
    'P2_HARDWARE_ERROR_BITS',
    'BusError',
    'BusSetupError',
    'ControlMode',
    'DynamixelBusClient',
    'ErrorBudget',
    'LatencyTimerInfo',
    'Protocol1BusClient',
    'Protocol2BusClient',
    'ReadResult',
    'ServoReading',
    'TimedPortHandler',
    'bus_client',
    'describe_hardware_error',
    'latency_timer_info',
    'p1_goal_torque_block',
    'wire_bytes_per_cycle',
]

FloatArray = npt.NDArray[np.float64]

COMM_PORT_ERROR: Final = -9999  # not an SDK code: pyserial raised (port gone, EIO, EOF)

# 2.0 Hardware Error Status(70) bits (docs/hardware.md §1.3).
P2_HARDWARE_ERROR_BITS: Final[dict[int, str]] = {
    0x01: 'input_voltage',
    0x04: 'overheating',
    0x08: 'motor_encoder',
    0x10: 'electrical_shock',
    0x20: 'overload',
}
# 1.0 status error byte bits that are hardware alarms (docs/hardware.md §1.4); the others
# (angle limit, range, checksum, instruction) are about the instruction, not the servo.
P1_HARDWARE_ERROR_BITS: Final[dict[int, str]] = {
    0x01: 'input_voltage',
    0x04: 'overheating',
    0x20: 'overload',
}
P1_INSTRUCTION_ERROR_BITS: Final[dict[int, str]] = {
    0x02: 'angle_limit',
    0x08: 'range',
    0x10: 'checksum',
    0x40: 'instruction',
}
P2_ALERT_BIT: Final = 0x80
P2_ERROR_NUMBERS: Final[dict[int, str]] = {
    1: 'result_fail',
    2: 'instruction',
    3: 'crc',
    4: 'data_range',
    5: 'data_length',
    6: 'data_limit',
    7: 'access',
}
P1_PRESENT_ADDR: Final = du.ControlTableP1.ADDR_PRESENT_POSITION  # 36
P1_PRESENT_LEN: Final = 6  # position(2) speed(2) load(2): 36..41
P1_TORQUE_CTRL_MODE_TORQUE: Final = 1
_SDK_LATENCY_TIMER_MS: Final = float(sdk_port_handler.LATENCY_TIMER)
_RETRYABLE: Final = (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT)
#: One 2.0 present block (126..135): current int16, velocity int32, position int32.
_P2_PRESENT: Final = struct.Struct('<hii')
# The unit factors of dynamixel_units' p2_*_raw_to_* conversions, as one float each (the
# per-cycle decode multiplies by the same numbers, so it equals those functions bit for bit).
_P2_RAD_S_PER_UNIT: Final = du.P2_VELOCITY_RPM_PER_UNIT * (2.0 * math.pi / 60.0)


class BusError(RuntimeError):
    """A bus operation failed (the message names the servo and the SDK result)."""


class BusSetupError(BusError):
    """The bus is not what the configuration says (wrong model, unusable set-up): refuse to run."""


class ServoMissingError(BusError):
    """A configured servo does not answer its ping: powered off, unplugged, or a reply lost on a
    loaded host. Not a set-up refusal: the bridge reports it and keeps trying to connect."""


class ControlMode(Enum):
    """What the bridge commands: output torque (current) or shaft position."""

    TORQUE = 'torque'
    POSITION = 'position'


def describe_hardware_error(protocol: int, bits: int) -> list[str]:
    """Names of the hardware alarms in ``bits`` (2.0: register 70; 1.0: status error byte)."""
    table = P2_HARDWARE_ERROR_BITS if protocol == 2 else P1_HARDWARE_ERROR_BITS
    return [name for bit, name in table.items() if bits & bit]


# --------------------------------------------------------------------------- latency timer


@dataclass(frozen=True)
class LatencyTimerInfo:
    """USB-serial latency timer of the port: ``value_ms`` is None when not applicable."""

    device: str  # the resolved device path, e.g. /dev/ttyUSB0 or /dev/pts/3
    value_ms: int | None
    status: str  # 'ok', 'high' (> 1 ms: slow polling), 'not applicable ...', 'unreadable ...'

    @property
    def summary(self) -> str:
        if self.value_ms is None:
            return self.status
        return f'{self.value_ms} ms ({self.status})'


def latency_timer_info(port_path: str, sysfs_root: str | Path = '/sys') -> LatencyTimerInfo:
    """Read ``/sys/bus/usb-serial/devices/<tty>/latency_timer`` when ``port_path`` resolves to
    a ttyUSB device (FTDI default 16 ms; 1 ms recommended, docs/hardware.md §1.6); report
    'not applicable' for anything else (ptys, ttyACM CDC devices)."""
    device = os.path.realpath(port_path)
    name = os.path.basename(device)
    if not name.startswith('ttyUSB'):
        return LatencyTimerInfo(device, None, f'not applicable ({device} is not a ttyUSB)')
    path = Path(sysfs_root) / 'bus' / 'usb-serial' / 'devices' / name / 'latency_timer'
    try:
        value = int(path.read_text(encoding='ascii').strip())
    except (OSError, ValueError) as error:
        return LatencyTimerInfo(device, None, f'unreadable ({path}: {error})')
    return LatencyTimerInfo(device, value, 'ok' if value <= 1 else 'high: set it to 1 ms')


class TimedPortHandler(sdk.PortHandler):  # type: ignore[misc]
    """``PortHandler`` whose packet timeout uses the real latency timer instead of the SDK's
    hard-coded 16 ms: ``tx_time * n + 2 * latency + 2`` ms (same formula as the SDK), and whose
    reads block briefly instead of spinning."""

    #: Longest a single read waits for the bytes it asked for [s]; below the smallest packet
    #: timeout (2 ms + 2 x latency timer), so a lost reply still times out on the SDK's clock.
    READ_BLOCK_S = 0.001

    def __init__(self, port_name: str, latency_timer_ms: float = _SDK_LATENCY_TIMER_MS) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = float(latency_timer_ms)

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (
            self.tx_time_per_byte * packet_length + 2.0 * self.latency_timer_ms + 2.0
        )

    def setupPort(self, cflag_baud: int) -> bool:
        # The SDK opens the port non-blocking (timeout=0) and its rxPacket calls readPort in a
        # tight loop until the status packet is complete: a core spins while the servos answer
        # (on the 2-core rig PC, against the process that has to answer in the mock). A short
        # blocking read returns as soon as the requested bytes are there, or after
        # READ_BLOCK_S with what arrived, so the SDK's own packet timeout still decides.
        opened = bool(super().setupPort(cflag_baud))
        self.ser.timeout = self.READ_BLOCK_S
        return opened

    def readPort(self, length: int) -> bytes:
        """``ser.read(length)`` with the same timeout and errors, in fewer Python steps.

        The SDK calls this about 8 times per bridge cycle; pyserial's read (timeout object,
        abort pipe, retry loop) cost more CPU than the rest of the cycle's own code. Wait for
        the descriptor (at most READ_BLOCK_S in all), read what is there, repeat until
        ``length`` bytes or the time is up. A descriptor that is readable but gives no bytes is
        a hung-up device: SerialException, as pyserial raises."""
        ser = self.ser
        if ser is None or not ser.is_open:
            raise serial.PortNotOpenError()
        if length <= 0:
            return b''
        fd = ser.fd
        out = b''
        deadline = time.monotonic() + self.READ_BLOCK_S
        wait_s = self.READ_BLOCK_S
        while True:
            ready, _, _ = select.select((fd,), (), (), wait_s)
            if ready:
                try:
                    chunk = os.read(fd, length - len(out))
                except (BlockingIOError, InterruptedError):  # spurious wake-up: wait again
                    chunk = None
                except OSError as error:
                    raise serial.SerialException(f'read failed: {error}') from error
                if chunk == b'':
                    raise serial.SerialException(
                        'device reports readiness to read but returned no data '
                        '(device disconnected or multiple access on port?)'
                    )
                if chunk:
                    out += chunk
                    if len(out) >= length:
                        return out
            wait_s = deadline - time.monotonic()
            if wait_s <= 0.0:
                return out


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class ServoReading:
    """Fresh present values of all servos (index order = the client's ``ids``), SI units.

    ``effort_nm``: 2.0 Present Current x torque constant; 1.0 Present Load x max torque (an
    estimate the servo infers, docs/hardware.md §1.2). ``raw``: (position, velocity,
    current/load) as signed integers per servo. ``stamp_s``: ``time.monotonic()`` when the last
    status arrived.
    """

    ids: tuple[int, ...]
    position_rad: FloatArray
    velocity_rad_s: FloatArray
    effort_nm: FloatArray
    raw: tuple[tuple[int, int, int], ...]
    stamp_s: float


@dataclass(frozen=True)
class ReadResult:
    """Outcome of one present-value read. ``reading`` is None whenever anything failed.

    ``hardware_errors``: ID -> alarm bits seen in this read (2.0 Hardware Error Status after an
    Alert; 1.0 status error byte hardware bits); reported even when the read failed later.
    """

    reading: ServoReading | None
    error: str = ''
    hardware_errors: dict[int, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.reading is not None


# --------------------------------------------------------------------------- error budget


class ErrorBudget:
    """Bounded tolerance to transient bus errors (like ROBOTIS' ``error_timeout_ms``).

    Failures are tolerated while they have lasted less than ``tolerance_s``; after that the
    budget is exhausted until the next success. Failed reads are still never used as data.
    """

    def __init__(self, tolerance_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        if not math.isfinite(tolerance_s) or tolerance_s < 0.0:
            raise ValueError(f'tolerance_s must be finite and >= 0, got {tolerance_s}')
        self.tolerance_s = tolerance_s
        self._clock = clock
        self._failing_since: float | None = None
        self.consecutive_failures = 0

    def success(self) -> None:
        self._failing_since = None
        self.consecutive_failures = 0

    def failure(self, now_s: float | None = None) -> None:
        now = self._clock() if now_s is None else now_s
        if self._failing_since is None:
            self._failing_since = now
        self.consecutive_failures += 1

    def failing_for_s(self, now_s: float | None = None) -> float:
        if self._failing_since is None:
            return 0.0
        now = self._clock() if now_s is None else now_s
        return now - self._failing_since

    def exhausted(self, now_s: float | None = None) -> bool:
        return self._failing_since is not None and self.failing_for_s(now_s) >= self.tolerance_s


# --------------------------------------------------------------------------- helpers


def _le_bytes(value: int, size: int) -> list[int]:
    """Little-endian byte list of an unsigned ``size``-byte word (the SDK's addParam format)."""
    return list(int(value).to_bytes(size, 'little', signed=False))


def _tx_group(_port: object, group: Any) -> Any:
    return group.txPacket()


def p1_goal_torque_block(raw: int) -> list[int]:
    """Goal Torque(71) raw (bit-10 direction word) as the 2 bytes a Sync Write carries."""
    return _le_bytes(raw, 2)


def wire_bytes_per_cycle(protocol: int, n_servos: int, mode: ControlMode) -> int:
    """Bytes on the wire for one bridge cycle (write + read), from the packet formats (facts
    §1.4 / §1.5), without byte stuffing. Used by the bench to compute the wire time."""
    if protocol == 2:
        # instruction: FF FF FD 00 ID LEN_L LEN_H INST params CRC_L CRC_H = 10 + params
        # status:      FF FF FD 00 ID LEN_L LEN_H 55 ERR params CRC_L CRC_H = 11 + params
        data_len = 2 if mode is ControlMode.TORQUE else 4
        sync_write = 10 + 4 + n_servos * (1 + data_len)
        sync_read = 10 + 4 + n_servos
        status = n_servos * (11 + du.PRESENT_BLOCK_LEN)
        return sync_write + sync_read + status
    # instruction: FF FF ID LEN INST params CHK = 6 + params; status: FF FF ID LEN ERR params CHK
    data_len = 2
    sync_write = 6 + 2 + n_servos * (1 + data_len)
    bulk_read = 6 + 1 + 3 * n_servos
    status = n_servos * (6 + P1_PRESENT_LEN)
    return sync_write + bulk_read + status


# --------------------------------------------------------------------------- the client


class DynamixelBusClient:
    """One MX-64 bus: set-up checks, modes, torque, per-cycle write/read, faults, recovery.

    What both protocols share; :class:`Protocol1BusClient` (model 310, Protocol 1.0 firmware)
    and :class:`Protocol2BusClient` (model 311, 2.0 firmware) hold what differs, as the SDK
    has one packet handler per protocol. :func:`bus_client` picks one from a protocol number,
    once. All methods are synchronous and not thread-safe: the caller serialises them (the
    bridge holds a lock). ``latency_timer_ms``: packet-timeout latency (None: the ttyUSB's
    sysfs value, or the SDK's 16 ms when there is none, e.g. a pty). ``retries``: extra
    attempts of a single-servo transaction (ping, register read/write, torque) whose status
    timed out or was corrupt; the per-cycle sync write / read are never retried.
    """

    #: Protocol major version, highest servo ID, the MX-64's model number on this firmware and
    #: its control table (set by each subclass).
    protocol: int
    max_id: int
    expected_model: int
    table: type[du.ControlTableP1] | type[du.ControlTableP2]
    #: How :meth:`reboot` clears an alarm on this firmware (for messages).
    reboot_description: str
    #: Bytes of one servo's answer to the per-cycle read.
    _present_len: int

    def __init__(
        self,
        port_path: str,
        baud: int,
        ids: Sequence[int],
        *,
        torque_constant_nm_per_a: float = du.TORQUE_CONSTANT_NM_PER_A,
        torque_limit_nm: float = du.STALL_TORQUE_NM,
        max_torque_nm: float = du.STALL_TORQUE_NM,
        latency_timer_ms: float | None = None,
        retries: int = 2,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not hasattr(type(self), 'protocol'):
            raise TypeError('a bus client speaks one protocol: use bus_client() or a subclass')
        ids_t = tuple(int(i) for i in ids)
        if not ids_t or len(set(ids_t)) != len(ids_t):
            raise ValueError(f'ids must be non-empty and distinct, got {list(ids)}')
        bad = [i for i in ids_t if not 0 <= i <= self.max_id]
        if bad:
            raise ValueError(
                f'servo ids must be in 0..{self.max_id} for protocol {self.protocol}: {bad}'
            )
        if not math.isfinite(torque_limit_nm) or torque_limit_nm <= 0.0:
            raise ValueError(f'torque_limit_nm must be finite and > 0, got {torque_limit_nm}')
        if not math.isfinite(max_torque_nm) or max_torque_nm <= 0.0:
            raise ValueError(f'max_torque_nm must be finite and > 0, got {max_torque_nm}')
        du.torque_nm_to_current_a(0.0, torque_constant_nm_per_a)  # validates k_t
        self.port_path = port_path
        self.baud = int(baud)
        self.ids = ids_t
        self.torque_constant_nm_per_a = float(torque_constant_nm_per_a)
        self.torque_limit_nm = float(torque_limit_nm)
        self.max_torque_nm = float(max_torque_nm)
        self._latency_override = latency_timer_ms
        if retries < 0:
            raise ValueError(f'retries must be >= 0, got {retries}')
        self.retries = int(retries)
        self.retried = 0  # single-servo transactions repeated after a timeout / corrupt status
        self._clock = clock
        self.port: Any = None
        self.packets: Any = sdk.PacketHandler(float(self.protocol))
        self.mode: ControlMode | None = None
        self.latency = LatencyTimerInfo(port_path, None, 'not checked')
        self.read_errors = 0
        self.write_errors = 0
        #: When the last torque-off Sync Write left (``clock``), None before the first.
        self.last_torque_off_sent_s: float | None = None
        self._read_group: Any = None
        self._write_groups: dict[tuple[int, int], Any] = {}  # (address, length) -> group

    # ------------------------------------------------------------------ port
    @property
    def is_open(self) -> bool:
        return self.port is not None and bool(self.port.is_open)

    def open(self) -> None:
        """Open the port at ``baud`` (BusError if it is missing or the rate is unsupported)."""
        self.close()
        self.latency = latency_timer_info(self.port_path)
        latency = self._latency_override
        if latency is None:
            latency = (
                float(self.latency.value_ms)
                if self.latency.value_ms is not None
                else _SDK_LATENCY_TIMER_MS
            )
        port = TimedPortHandler(self.port_path, latency)
        try:
            ok = port.setBaudRate(self.baud)
        except Exception as error:  # pyserial: SerialException / OSError (no such device)
            raise BusError(f'cannot open {self.port_path}: {error}') from None
        if not ok:
            raise BusError(
                f'cannot open {self.port_path}: baud {self.baud} is not one dynamixel_sdk '
                'supports (9600 .. 4000000, standard rates only)'
            )
        self.port = port
        self._make_groups()

    def close(self) -> None:
        self._write_groups.clear()
        port, self.port = self.port, None
        if port is not None and port.ser is not None:
            with contextlib.suppress(Exception):
                port.closePort()

    def _make_groups(self) -> None:
        """Build the per-cycle read group on the open port."""
        raise NotImplementedError

    def _sdk(self, call: Callable[..., Any], *args: Any) -> tuple[Any, str]:
        """Run one SDK call; returns (its result, '' or a port-error message). Never raises."""
        if self.port is None:
            return None, 'port not open'
        try:
            return call(self.port, *args), ''
        except Exception as error:  # pyserial raised: unplugged adapter, EIO, EOF
            self.port.is_using = False  # the SDK leaves its busy flag set on exceptions
            return None, f'port error: {type(error).__name__}: {error}'

    def _sdk_retry(
        self, call: Callable[..., Any], result_index: int, *args: Any
    ) -> tuple[Any, str]:
        """:meth:`_sdk` for one single-servo transaction, repeated up to ``retries`` more
        times when the status packet timed out or was corrupt (idempotent set-up, torque and
        register accesses only; the per-cycle read is never retried)."""
        for attempt in range(self.retries + 1):
            out, port_error = self._sdk(call, *args)
            if port_error or out[result_index] not in _RETRYABLE or attempt == self.retries:
                return out, port_error
            self.retried += 1
        raise AssertionError('unreachable')

    def _result_text(self, result: int, error: int = 0) -> str:
        if result == COMM_PORT_ERROR:
            return 'port error'
        if result != sdk.COMM_SUCCESS:
            return str(self.packets.getTxRxResult(result))
        if error:
            return self._error_text(error)
        return ''

    def _error_text(self, error: int) -> str:
        """The status error byte in words."""
        raise NotImplementedError

    # ------------------------------------------------------------------ single-servo access
    def read_register(self, dxl_id: int, address: int, length: int) -> tuple[int, int]:
        """Unsigned register value and the status error byte (BusError on a comm failure)."""
        readers = {
            1: self.packets.read1ByteTxRx,
            2: self.packets.read2ByteTxRx,
            4: self.packets.read4ByteTxRx,
        }
        out, port_error = self._sdk_retry(readers[length], 1, dxl_id, address)
        if port_error:
            raise BusError(f'servo {dxl_id}: read {address}: {port_error}')
        value, result, error = out
        if result != sdk.COMM_SUCCESS:
            raise BusError(f'servo {dxl_id}: read {address}: {self._result_text(result)}')
        return int(value), int(error)

    def write_register(self, dxl_id: int, address: int, length: int, value: int) -> int:
        """Write an unsigned value with a status reply; returns the status error byte
        (BusError on a comm failure or an instruction error such as range/access)."""
        writers = {
            1: self.packets.write1ByteTxRx,
            2: self.packets.write2ByteTxRx,
            4: self.packets.write4ByteTxRx,
        }
        out, port_error = self._sdk_retry(writers[length], 0, dxl_id, address, int(value))
        if port_error:
            raise BusError(f'servo {dxl_id}: write {address}: {port_error}')
        result, error = out
        if result != sdk.COMM_SUCCESS:
            raise BusError(f'servo {dxl_id}: write {address}: {self._result_text(result)}')
        if self._instruction_error(int(error)):
            raise BusError(f'servo {dxl_id}: write {address}={value}: {self._error_text(error)}')
        return int(error)

    def _instruction_error(self, error: int) -> bool:
        """Whether a status error byte says the instruction was refused."""
        raise NotImplementedError

    # ------------------------------------------------------------------ set-up checks
    def ping_all(self) -> dict[int, int]:
        """Ping every configured ID; returns ID -> model number.

        Raises ServoMissingError naming the IDs that do not answer, and BusError on a port error.
        """
        models: dict[int, int] = {}
        missing: list[str] = []
        for dxl_id in self.ids:
            out, port_error = self._sdk_retry(self.packets.ping, 1, dxl_id)
            if port_error:
                raise BusError(f'ping servo {dxl_id}: {port_error}')
            model, result, _error = out
            if result != sdk.COMM_SUCCESS:
                missing.append(f'{dxl_id} ({self._result_text(result)})')
                continue
            models[dxl_id] = int(model)
        if missing:
            raise ServoMissingError(
                f'servo ID(s) {", ".join(missing)} did not answer a Protocol '
                f'{self.protocol}.0 ping on {self.port_path} at {self.baud} baud'
            )
        return models

    def check_models(self, models: dict[int, int]) -> None:
        """Refuse models that do not match the protocol (310 for 1, 311 for 2)."""
        wrong = {i: m for i, m in models.items() if m != self.expected_model}
        if not wrong:
            return
        hint = self._model_hint(wrong)
        raise BusSetupError(
            f'servo model(s) {wrong} on {self.port_path} do not match protocol '
            f'{self.protocol}.0 (expected MX-64 model {self.expected_model}){hint}'
        )

    def _model_hint(self, wrong: dict[int, int]) -> str:
        """What to tell a user whose servos have the ``wrong`` models ('' = nothing)."""
        return ''

    def read_return_delay_times(self) -> dict[int, int]:
        """Return Delay Time raw (2 us/unit) per servo; rig practice is 0 (default 250)."""
        return {
            i: self.read_register(
                i, self.table.ADDR_RETURN_DELAY_TIME, self.table.LEN_RETURN_DELAY_TIME
            )[0]
            for i in self.ids
        }

    def connect(self) -> dict[int, int]:
        """open + ping_all + check_models; returns the model numbers."""
        self.open()
        models = self.ping_all()
        self.check_models(models)
        return models

    # ------------------------------------------------------------------ modes and torque
    def set_torque(self, enabled: bool, ids: Iterable[int] | None = None) -> None:
        """Torque Enable on/off with a status reply per servo (BusError naming failures; every
        servo is attempted even if one fails)."""
        failures: list[str] = []
        for dxl_id in self.ids if ids is None else ids:
            try:
                self.write_register(
                    dxl_id,
                    self.table.ADDR_TORQUE_ENABLE,
                    self.table.LEN_TORQUE_ENABLE,
                    1 if enabled else 0,
                )
            except BusError as error:
                failures.append(str(error))
        if failures:
            raise BusError('torque ' + ('on' if enabled else 'off') + ': ' + '; '.join(failures))

    def torque_off_broadcast(self) -> str:
        """One Sync Write of Torque Enable = 0 to every servo (no reply: the fastest torque
        off). Returns '' or what failed (never raises)."""
        group = sdk.GroupSyncWrite(
            self.port, self.packets, self.table.ADDR_TORQUE_ENABLE, self.table.LEN_TORQUE_ENABLE
        )
        for dxl_id in self.ids:
            group.addParam(dxl_id, [0])
        out, port_error = self._sdk(lambda _port: group.txPacket())
        if port_error:
            return port_error
        self.last_torque_off_sent_s = self._clock()
        if out != sdk.COMM_SUCCESS:
            return f'sync write: {self._result_text(out)}'
        return ''

    def torque_off_now(self) -> str:
        """Fastest torque off: :meth:`torque_off_broadcast`, then a confirmed write per servo.
        Returns '' or what failed (never raises: used on e-stop/shutdown)."""
        problem = self.torque_off_broadcast()
        if problem and not problem.startswith('sync write'):
            return problem  # the port itself failed
        problems = [problem] if problem else []
        try:
            self.set_torque(False)
        except BusError as error:
            problems.append(str(error))
        return '; '.join(problems)

    def read_torque_enabled(self) -> dict[int, bool]:
        return {
            i: self.read_register(i, self.table.ADDR_TORQUE_ENABLE, 1)[0] == 1 for i in self.ids
        }

    def configure_mode(self, mode: ControlMode) -> None:
        """Torque off, then select the operating mode on every servo (per firmware)."""
        self.set_torque(False)
        self._select_mode(mode)
        self.mode = mode

    def _select_mode(self, mode: ControlMode) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ per-cycle write
    def torque_to_raw(self, torque_nm: npt.ArrayLike) -> list[int]:
        """Torque commands (N*m, CCW positive) -> Goal Current (2.0, signed) or Goal Torque
        (1.0, bit-10 word) raw, saturated at ``torque_limit_nm`` and the servo's limit.

        Raises ValueError for non-finite values or the wrong count (the bridge rejects
        out-of-range commands before they get here; the clamp is the last line)."""
        t = np.asarray(torque_nm, dtype=np.float64).reshape(-1)
        if t.shape != (len(self.ids),):
            raise ValueError(f'need {len(self.ids)} torques, got {t.shape[0]}')
        if not np.all(np.isfinite(t)):
            raise ValueError(f'torque commands must be finite, got {t.tolist()}')
        t = np.clip(t, -self.torque_limit_nm, self.torque_limit_nm)
        return [int(v) for v in self._torque_raw(t)]

    def _torque_raw(self, torque_nm: FloatArray) -> npt.NDArray[np.int64]:
        raise NotImplementedError

    def position_to_raw(self, position_rad: npt.ArrayLike) -> list[int]:
        """Shaft angles (rad) -> Goal Position raw (0..4095 around raw 2048 = 0 rad).

        Raises ValueError for non-finite values, the wrong count or angles out of range."""
        q = np.asarray(position_rad, dtype=np.float64).reshape(-1)
        if q.shape != (len(self.ids),):
            raise ValueError(f'need {len(self.ids)} positions, got {q.shape[0]}')
        return [int(v) for v in self._position_raw(q)]

    def _position_raw(self, position_rad: FloatArray) -> npt.NDArray[np.int64]:
        raise NotImplementedError

    def _sync_write(self, address: int, length: int, words: Sequence[int]) -> str:
        # One group per (port, address, length), its parameters changed in place each cycle
        # (a new GroupSyncWrite per cycle rebuilt the SDK's dicts and lists every 5 ms).
        key = (address, length)
        group = self._write_groups.get(key)
        if group is None:
            group = sdk.GroupSyncWrite(self.port, self.packets, address, length)
            for dxl_id, word in zip(self.ids, words, strict=True):
                group.addParam(dxl_id, _le_bytes(word, length))
            self._write_groups[key] = group
        else:
            for dxl_id, word in zip(self.ids, words, strict=True):
                group.changeParam(dxl_id, _le_bytes(word, length))
        out, port_error = self._sdk(_tx_group, group)
        if port_error:
            self.write_errors += 1
            return port_error
        if out != sdk.COMM_SUCCESS:
            self.write_errors += 1
            return f'sync write: {self._result_text(out)}'
        return ''

    def write_goal_torque(self, torque_nm: npt.ArrayLike) -> str:
        """One Sync Write of the torque command (see :meth:`torque_to_raw`); '' or the error."""
        raise NotImplementedError

    def write_goal_position(self, position_rad: npt.ArrayLike) -> str:
        """One Sync Write of Goal Position (see :meth:`position_to_raw`); '' or the error."""
        raw = self.position_to_raw(position_rad)  # 0..4095: the unsigned word is the value
        t = self.table
        return self._sync_write(t.ADDR_GOAL_POSITION, t.LEN_GOAL_POSITION, raw)

    # ------------------------------------------------------------------ per-cycle read
    def read_present(self) -> ReadResult:
        """One read of every servo's present position/velocity/current (or load).

        2.0: Sync Read of 126..135; 1.0: Bulk Read of 36..41. Returns a ReadResult whose
        ``reading`` is None if any servo's status is missing or corrupt."""
        if self.port is None:
            return ReadResult(None, 'port not open')
        out, port_error = self._send_read_request()
        length = self._present_len
        if port_error:
            self.read_errors += 1
            return ReadResult(None, port_error)
        if out != sdk.COMM_SUCCESS:
            self.read_errors += 1
            return ReadResult(None, f'read request: {self._result_text(out)}')
        blocks: list[bytes] = []
        alarms: dict[int, int] = {}
        alerts: list[int] = []
        for dxl_id in self.ids:
            rx, port_error = self._sdk(self.packets.readRx, dxl_id, length)
            if port_error:
                self.read_errors += 1
                return ReadResult(None, port_error, alarms)
            data, result, error = rx
            if result != sdk.COMM_SUCCESS or len(data) != length:
                self.read_errors += 1
                text = self._result_text(result) if result != sdk.COMM_SUCCESS else 'short data'
                self.drain()
                return ReadResult(None, f'servo {dxl_id}: {text}', alarms)
            if error & self._alert_bits:
                alerts.append(dxl_id)
            elif error & self._alarm_bits:
                alarms[dxl_id] = int(error) & self._alarm_bits
            blocks.append(bytes(data))
        stamp = self._clock()
        for dxl_id in alerts:  # after the read: the status packets must all be consumed first
            try:
                alarms[dxl_id] = self._read_alarm_bits(dxl_id)
            except BusError:
                alarms[dxl_id] = P2_ALERT_BIT  # alert seen, details unreadable
        return ReadResult(self._decode(blocks, stamp), '', alarms)

    #: Status error bits that carry alarms themselves (1.0) or point to them (the 2.0 alert).
    _alarm_bits: int = 0
    _alert_bits: int = 0

    def _send_read_request(self) -> tuple[Any, str]:
        """Send the per-cycle read's request; (the SDK's result, '' or a port error)."""
        raise NotImplementedError

    def _read_alarm_bits(self, dxl_id: int) -> int:
        """The servo's hardware alarm bits (0 = healthy)."""
        raise NotImplementedError

    def drain(self, quiet_s: float = 0.003, max_s: float = 0.03) -> int:
        """Discard input until the line has been quiet for ``quiet_s`` (at most ``max_s``);
        returns the bytes dropped. Called after a failed read: status packets that arrive after
        their timeout must not be taken for the answers to the next request (the SDK matches
        status packets by ID only, and flushes the input only before it transmits)."""
        if self.port is None:
            return 0
        dropped = 0
        start = last = self._clock()
        try:
            while True:
                now = self._clock()
                waiting = int(self.port.getBytesAvailable())
                if waiting:
                    dropped += len(self.port.readPort(waiting))
                    last = now
                elif now - last >= quiet_s or now - start >= max_s:
                    return dropped
                time.sleep(0.0005)
        except Exception:  # the port went away: the next call reports it
            return dropped

    def _decode(self, blocks: Sequence[bytes], stamp_s: float) -> ServoReading:
        raise NotImplementedError

    # ------------------------------------------------------------------ faults and recovery
    def read_hardware_errors(self) -> dict[int, int]:
        """ID -> hardware alarm bits (0 = healthy). 2.0: Hardware Error Status(70); 1.0: the
        hardware bits of a status error byte (from a 1-byte read of Torque Enable)."""
        return {dxl_id: self._read_alarm_bits(dxl_id) for dxl_id in self.ids}

    def read_temperatures(self) -> dict[int, tuple[int, int]]:
        """ID -> (Present Temperature, Temperature Limit) [degC]: an overheating alarm whose
        cause persists (present >= limit) must not be reset."""
        t = self.table
        out: dict[int, tuple[int, int]] = {}
        for dxl_id in self.ids:
            present, _ = self.read_register(dxl_id, t.ADDR_PRESENT_TEMPERATURE, 1)
            limit, _ = self.read_register(dxl_id, t.ADDR_TEMPERATURE_LIMIT, 1)
            out[dxl_id] = (present, limit)
        return out

    def reboot(self, ids: Iterable[int] | None = None, timeout_s: float = 2.0) -> None:
        """Clear the servos' latched alarms (2.0: REBOOT; 1.0 has none: :meth:`recover`)."""
        raise NotImplementedError

    def recover(self, ids: Iterable[int] | None = None) -> None:
        """Clear latched alarms (2.0: reboot; 1.0: restore Torque Limit)."""
        raise NotImplementedError

    def restore_after_reboot(self) -> None:
        """Re-apply the operating mode after a reboot (2.0 mode is EEPROM, kept; 1.0 torque
        control mode lives in RAM)."""
        if self.mode is not None:
            self.configure_mode(self.mode)


class Protocol1BusClient(DynamixelBusClient):
    """Model 310 (Protocol 1.0 firmware): Bulk Read of 36..41, bit-10 direction words, alarms
    in the status error byte, Torque Ctrl Mode Enable(70), no reboot (docs/hardware.md §1.2,
    §1.4)."""

    protocol = 1
    max_id = 253
    expected_model = du.MODEL_NUMBER_P1
    table = du.ControlTableP1
    reboot_description = 'Protocol 1.0 has no reboot: Torque Limit restored on all servos'
    _present_len = P1_PRESENT_LEN
    _alarm_bits = sum(P1_HARDWARE_ERROR_BITS)

    def _make_groups(self) -> None:
        bulk = sdk.GroupBulkRead(self.port, self.packets)
        for dxl_id in self.ids:
            bulk.addParam(dxl_id, P1_PRESENT_ADDR, P1_PRESENT_LEN)
        bulk.makeParam()
        self._read_group = bulk

    def _send_read_request(self) -> tuple[Any, str]:
        # GroupBulkRead.txPacket passes bulkReadTx an argument it does not take (SDK 4.1.0)
        return self._sdk(self.packets.bulkReadTx, self._read_group.param, 3 * len(self.ids))

    def _error_text(self, error: int) -> str:
        bits = {**P1_HARDWARE_ERROR_BITS, **P1_INSTRUCTION_ERROR_BITS}
        return ', '.join(name for bit, name in bits.items() if error & bit)

    def _instruction_error(self, error: int) -> bool:
        # angle limit (0x02) is not a refusal of a register write
        return any(error & b for b in P1_INSTRUCTION_ERROR_BITS if b != 0x02)

    def _model_hint(self, wrong: dict[int, int]) -> str:
        if du.MODEL_NUMBER_P2 not in wrong.values():
            return ''
        return (
            ' (model 311 is the 2.0 firmware; with Protocol Type 1 it keeps the 2.0 table,'
            ' which this driver does not drive over Protocol 1.0: use protocol 2)'
        )

    def _select_mode(self, mode: ControlMode) -> None:
        """Torque Ctrl Mode Enable(70) = 1 (torque) or 0 (position, joint mode: the angle limits
        must not select wheel or multi-turn mode); a zero Torque Limit(34) left by an alarm is
        not touched here (see :meth:`recover`)."""
        t1 = du.ControlTableP1
        for dxl_id in self.ids:
            if mode is ControlMode.POSITION:
                cw, _ = self.read_register(dxl_id, t1.ADDR_CW_ANGLE_LIMIT, 2)
                ccw, _ = self.read_register(dxl_id, t1.ADDR_CCW_ANGLE_LIMIT, 2)
                if (cw, ccw) in ((0, 0), (4095, 4095)):
                    raise BusSetupError(
                        f'servo {dxl_id}: CW/CCW Angle Limit = {cw}/{ccw} selects wheel or '
                        'multi-turn mode; position mode needs joint mode'
                    )
            self.write_register(
                dxl_id,
                t1.ADDR_TORQUE_CTRL_MODE_ENABLE,
                1,
                P1_TORQUE_CTRL_MODE_TORQUE if mode is ControlMode.TORQUE else 0,
            )

    def _torque_raw(self, torque_nm: FloatArray) -> npt.NDArray[np.int64]:
        return du.p1_torque_nm_to_goal_torque_raw(
            torque_nm, self.torque_constant_nm_per_a, clip=True
        )

    def _position_raw(self, position_rad: FloatArray) -> npt.NDArray[np.int64]:
        return du.p1_rad_to_goal_position_raw(position_rad)

    def write_goal_torque(self, torque_nm: npt.ArrayLike) -> str:
        raw = self.torque_to_raw(torque_nm)  # bit-10 direction words
        t1 = du.ControlTableP1
        return self._sync_write(t1.ADDR_GOAL_TORQUE, t1.LEN_GOAL_TORQUE, raw)

    def _read_alarm_bits(self, dxl_id: int) -> int:
        # the hardware bits of the status error byte of a 1-byte read (of Torque Enable)
        _, error = self.read_register(dxl_id, du.ControlTableP1.ADDR_TORQUE_ENABLE, 1)
        return error & self._alarm_bits

    def _decode(self, blocks: Sequence[bytes], stamp_s: float) -> ServoReading:
        words = np.array(
            [[int.from_bytes(b[k : k + 2], 'little') for k in (0, 2, 4)] for b in blocks],
            dtype=np.int64,
        )
        pos = du.p1_position_raw_to_rad(words[:, 0])
        vel = du.p1_speed_raw_to_rad_s(words[:, 1])
        eff = du.p1_load_raw_to_nm(words[:, 2], self.max_torque_nm)
        speed = du.decode_bit10_signed(words[:, 1])
        load = du.decode_bit10_signed(words[:, 2])
        raw = tuple(
            (int(p), int(v), int(c)) for p, v, c in zip(words[:, 0], speed, load, strict=True)
        )
        return ServoReading(self.ids, pos, vel, eff, raw, stamp_s)

    def reboot(self, ids: Iterable[int] | None = None, timeout_s: float = 2.0) -> None:
        self.recover(ids)

    def recover(self, ids: Iterable[int] | None = None) -> None:
        """Write Torque Limit(34) = Max Torque(14): a shutdown sets Torque Limit to 0, a
        non-zero write recovers (docs/hardware.md §1.2)."""
        t1 = du.ControlTableP1
        for dxl_id in list(self.ids if ids is None else ids):
            max_torque, _ = self.read_register(dxl_id, t1.ADDR_MAX_TORQUE, t1.LEN_MAX_TORQUE)
            self.write_register(
                dxl_id, t1.ADDR_TORQUE_LIMIT, t1.LEN_TORQUE_LIMIT, max(max_torque, 1)
            )


class Protocol2BusClient(DynamixelBusClient):
    """Model 311 (2.0 firmware): Sync Read of 126..135, two's complement values, the status
    Alert bit and Hardware Error Status(70), Operating Mode(11), REBOOT (docs/hardware.md
    §1.3, §1.5)."""

    protocol = 2
    max_id = 252
    expected_model = du.MODEL_NUMBER_P2
    table = du.ControlTableP2
    reboot_description = 'rebooted all servos'
    _present_len = du.ControlTableP2.LEN_PRESENT_BLOCK
    _alert_bits = P2_ALERT_BIT

    def __init__(self, port_path: str, baud: int, ids: Sequence[int], **options: Any) -> None:
        super().__init__(port_path, baud, ids, **options)
        self.goal_current_limit_raw = du.P2_CURRENT_LIMIT_MAX_RAW  # read at configure_mode

    def _make_groups(self) -> None:
        t2 = du.ControlTableP2
        group = sdk.GroupSyncRead(
            self.port, self.packets, t2.ADDR_PRESENT_BLOCK, t2.LEN_PRESENT_BLOCK
        )
        for dxl_id in self.ids:
            group.addParam(dxl_id)
        group.makeParam()
        self._read_group = group

    def _send_read_request(self) -> tuple[Any, str]:
        return self._sdk(_tx_group, self._read_group)

    def _error_text(self, error: int) -> str:
        parts = []
        if error & P2_ALERT_BIT:
            parts.append('alert (hardware error)')
        number = error & 0x7F
        if number:
            parts.append(P2_ERROR_NUMBERS.get(number, f'error {number}'))
        return ', '.join(parts)

    def _instruction_error(self, error: int) -> bool:
        return (error & 0x7F) != 0

    def _select_mode(self, mode: ControlMode) -> None:
        """Operating Mode(11) = 0 (current) or 3 (position), written only when different (it
        is EEPROM); Current Limit(38) is read and bounds the goal current."""
        t2 = du.ControlTableP2
        wanted = (
            t2.OPERATING_MODE_CURRENT if mode is ControlMode.TORQUE else t2.OPERATING_MODE_POSITION
        )
        limits = []
        for dxl_id in self.ids:
            current, _ = self.read_register(dxl_id, t2.ADDR_OPERATING_MODE, 1)
            if current != wanted:
                self.write_register(dxl_id, t2.ADDR_OPERATING_MODE, 1, wanted)
            limits.append(self.read_register(dxl_id, t2.ADDR_CURRENT_LIMIT, 2)[0])
        self.goal_current_limit_raw = min(*limits, du.P2_CURRENT_LIMIT_MAX_RAW)

    def _torque_raw(self, torque_nm: FloatArray) -> npt.NDArray[np.int64]:
        return du.p2_torque_nm_to_goal_current_raw(
            torque_nm,
            self.torque_constant_nm_per_a,
            limit_raw=self.goal_current_limit_raw,
            clip=True,
        )

    def _position_raw(self, position_rad: FloatArray) -> npt.NDArray[np.int64]:
        return du.p2_rad_to_goal_position_raw(position_rad)

    def write_goal_torque(self, torque_nm: npt.ArrayLike) -> str:
        raw = self.torque_to_raw(torque_nm)
        words = [v & 0xFFFF for v in raw]  # two's complement (|raw| <= the current limit)
        t2 = du.ControlTableP2
        return self._sync_write(t2.ADDR_GOAL_CURRENT, t2.LEN_GOAL_CURRENT, words)

    def _read_alarm_bits(self, dxl_id: int) -> int:
        return self.read_register(dxl_id, du.ControlTableP2.ADDR_HARDWARE_ERROR_STATUS, 1)[0]

    def _decode(self, blocks: Sequence[bytes], stamp_s: float) -> ServoReading:
        # Per cycle: struct and float arithmetic on 4 servos (numpy's per-call overhead was
        # most of the cost); the same formulas as du.p2_*_raw_to_* (tested bit for bit).
        unpack = _P2_PRESENT.unpack
        values = [unpack(b) for b in blocks]  # (current, velocity, position), signed
        zero, rad = du.POSITION_ZERO_RAW, du.POSITION_RAD_PER_UNIT
        kt_a = du.P2_CURRENT_A_PER_UNIT
        kt = self.torque_constant_nm_per_a
        pos = np.array([float(p - zero) * rad for _c, _v, p in values])
        vel = np.array([float(v) * _P2_RAD_S_PER_UNIT for _c, v, _p in values])
        eff = np.array([float(c) * kt_a * kt for c, _v, _p in values])
        raw = tuple((p, v, c) for c, v, p in values)
        return ServoReading(self.ids, pos, vel, eff, raw, stamp_s)

    def reboot(self, ids: Iterable[int] | None = None, timeout_s: float = 2.0) -> None:
        """REBOOT (clears Hardware Error Status; RAM, incl. Torque Enable, returns to power-on
        values), then wait until each servo answers a ping again."""
        targets = list(self.ids if ids is None else ids)
        failures = []
        for dxl_id in targets:
            out, port_error = self._sdk(self.packets.reboot, dxl_id)
            if port_error:
                raise BusError(f'reboot servo {dxl_id}: {port_error}')
            result, _error = out
            if result != sdk.COMM_SUCCESS:
                failures.append(f'{dxl_id}: {self._result_text(result)}')
        deadline = self._clock() + timeout_s
        for dxl_id in targets:
            while True:
                out, port_error = self._sdk(self.packets.ping, dxl_id)
                if not port_error and out[1] == sdk.COMM_SUCCESS:
                    break
                if self._clock() > deadline:
                    failures.append(f'{dxl_id}: no answer after reboot')
                    break
                time.sleep(0.02)
        if failures:
            raise BusError('reboot: ' + '; '.join(failures))

    def recover(self, ids: Iterable[int] | None = None) -> None:
        self.reboot(ids)


def bus_client(
    port_path: str, baud: int, protocol: int, ids: Sequence[int], **options: Any
) -> DynamixelBusClient:
    """The client of the firmware's protocol (1: model 310, 2: model 311); ``options`` as
    :class:`DynamixelBusClient` takes them."""
    classes: dict[int, type[DynamixelBusClient]] = {1: Protocol1BusClient, 2: Protocol2BusClient}
    if protocol not in classes:
        raise ValueError(f'protocol must be 1 or 2, got {protocol}')
    return classes[protocol](port_path, baud, ids, **options)
