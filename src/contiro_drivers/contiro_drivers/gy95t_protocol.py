"""Host-side codec for the GY-95T 9-axis attitude module (UART, 115200 8N1).

ROS-free. Facts from docs/hardware.md §2 (no vendor datasheet
exists; the facts are the agreement of several independent code bases).

Output frame (module -> host)::

    A4 03 <start_reg> <n> <n data bytes = registers start_reg .. start_reg+n-1> <SUM>

SUM = (sum of all preceding bytes) mod 256. The rig sees the 32-byte form (start 0x08, n = 27,
regs 0x08..0x22) and the 40-byte form (start 0x08, n = 35, quaternion included). The parser is
generic over (start_reg, n): it rejects ``start_reg >= 0x2C``, ``n == 0`` and
``start_reg + n > 0x2C`` (the register file ends at 0x2B) before waiting for data, and a frame
with a bad SUM; after any rejection it rescans from the byte after the rejected 0xA4.

Write command (host -> module): ``A4 06 <reg> <value> <SUM>`` (SUM = low byte of the 4-byte
sum). The module echoes the 4 command bytes ``A4 06 <reg> <value>``; for calibrate (05 57) and
factory reset (05 AA) the echo reads ``A4 06 05 00``. The parser reports echoes as
:class:`CommandEcho` events; it only accepts echoes of the configuration registers
0x00..0x07 (the echo carries no checksum, so this keeps garbage from being taken as one), and
if the byte right after an echo equals that command's SUM (and is not 0xA4) it is swallowed too,
in case a module echoes all five bytes (UNCONFIRMED which one real modules do). An echo whose
value byte is 0xA4 is only accepted if the byte after it is not 0x03/0x06 (otherwise that 0xA4 is
taken as the next frame's header).

Scaling to SI (:func:`decode_sample`), v = raw little-endian int16, range indices from the
mode register 0x07 (:class:`ModeConfig`):

* accelerometer: g = v * 2^(idx+1) / 32768, m/s^2 = g * 9.80665 (idx 0 = +-2 g ... 3 = +-16 g)
* gyroscope: deg/s = v * (500 / 65536) * 2^idx (idx 0 = +-250 ... 3 = +-2000), then rad/s
* Euler roll, pitch, yaw: v / 100 deg, returned in rad
* temperature: v / 100 degC
* quaternion Q0..Q3 = (w, x, y, z): v / 10000 (scale UNCONFIRMED); normalised when
  | |q| - 1 | <= tolerance, else returned unnormalised with ``quaternion_valid = False``
* magnetometer: raw only (unit and scale UNCONFIRMED)

(No paper equation is implemented here; this is device plumbing.)
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import asdict, dataclass
from typing import Final

__all__ = [
    'CMD_CALIBRATE_ACCEL_GYRO',
    'CMD_CONTINUOUS_OUTPUT',
    'CMD_FACTORY_RESET',
    'CMD_MAG_CAL_SAVE',
    'CMD_MAG_CAL_START',
    'CMD_MAG_CAL_STOP',
    'CMD_MOUNT_HORIZONTAL',
    'CMD_QUERY_MODE',
    'CMD_RATE_10HZ',
    'CMD_RATE_50HZ',
    'CMD_RATE_100HZ',
    'CMD_RATE_200HZ',
    'CMD_SAVE',
    'COMMAND_VALUE_CALIBRATE',
    'COMMAND_VALUE_FACTORY_RESET',
    'COMMAND_VALUE_MAG_CAL_SAVE',
    'COMMAND_VALUE_MAG_CAL_START',
    'COMMAND_VALUE_MAG_CAL_STOP',
    'COMMAND_VALUE_SAVE',
    'FRAME_LEN_LONG',
    'FRAME_LEN_SHORT',
    'HEADER',
    'OP_READ',
    'OP_WRITE',
    'OUTPUT_CONTINUOUS',
    'OUTPUT_QUERY',
    'RATE_CODES',
    'REG_ACCEL',
    'REG_BAUD',
    'REG_BROADCAST',
    'REG_CALIBRATION',
    'REG_COMMAND',
    'REG_COUNT',
    'REG_EULER',
    'REG_GYRO',
    'REG_INFO',
    'REG_MAG',
    'REG_MAG_CAL_LEVEL',
    'REG_MODE',
    'REG_OUTPUT_FORMAT',
    'REG_OUTPUT_MODE',
    'REG_QUATERNION',
    'REG_RATE',
    'REG_TEMPERATURE',
    'STANDARD_GRAVITY_M_S2',
    'CommandEcho',
    'Gy95tFrame',
    'Gy95tParser',
    'Gy95tStats',
    'ImuSample',
    'ModeConfig',
    'accel_raw_to_m_s2',
    'checksum',
    'command',
    'decode_sample',
    'expected_echoes',
    'gyro_raw_to_rad_s',
    'is_echo_of',
    'mode_command',
    'query_request',
    'rate_command',
]

HEADER: Final = 0xA4
OP_READ: Final = 0x03
OP_WRITE: Final = 0x06
REG_COUNT: Final = 0x2C  # registers 0x00..0x2B
FRAME_LEN_SHORT: Final = 32
FRAME_LEN_LONG: Final = 40
_FRAME_OVERHEAD: Final = 5  # header, opcode, start, n, SUM

REG_BROADCAST: Final = 0x00
REG_BAUD: Final = 0x01
REG_RATE: Final = 0x02
REG_OUTPUT_MODE: Final = 0x03
REG_OUTPUT_FORMAT: Final = 0x04
REG_COMMAND: Final = 0x05
REG_CALIBRATION: Final = 0x06
REG_MODE: Final = 0x07
REG_ACCEL: Final = 0x08
REG_GYRO: Final = 0x0E
REG_EULER: Final = 0x14
REG_MAG_CAL_LEVEL: Final = 0x1A
REG_TEMPERATURE: Final = 0x1B
REG_MAG: Final = 0x1D
REG_QUATERNION: Final = 0x23
REG_INFO: Final = 0x2B
_CONFIG_REG_END: Final = 0x08  # echoes are accepted for regs 0x00..0x07 only

RATE_CODES: Final[dict[int, int]] = {10: 0, 50: 1, 100: 2, 200: 3}
OUTPUT_CONTINUOUS: Final = 0x00
OUTPUT_QUERY: Final = 0x01
COMMAND_VALUE_SAVE: Final = 0x55
COMMAND_VALUE_FACTORY_RESET: Final = 0xAA
COMMAND_VALUE_CALIBRATE: Final = 0x57
COMMAND_VALUE_MAG_CAL_START: Final = 0x58
COMMAND_VALUE_MAG_CAL_STOP: Final = 0x59
COMMAND_VALUE_MAG_CAL_SAVE: Final = 0x5A
_MODE_HORIZONTAL_BIT: Final = 0x80

STANDARD_GRAVITY_M_S2: Final = 9.80665

_I16X3 = struct.Struct('<3h')
_I16X4 = struct.Struct('<4h')
_I16 = struct.Struct('<h')


def checksum(data: bytes | bytearray | memoryview) -> int:
    """GY-95T SUM: sum of the bytes mod 256."""
    return sum(bytes(data)) & 0xFF


def command(reg: int, value: int) -> bytes:
    """Write command ``A4 06 reg value SUM``. Raises ValueError if reg/value is not a byte."""
    if not 0 <= reg <= 0xFF or not 0 <= value <= 0xFF:
        raise ValueError(f'reg and value must be bytes 0..255, got reg={reg}, value={value}')
    head = bytes((HEADER, OP_WRITE, reg, value))
    return head + bytes((checksum(head),))


def query_request(
    start_reg: int = REG_ACCEL, n_regs: int = REG_QUATERNION + 8 - REG_ACCEL
) -> bytes:
    """Query-mode read request ``A4 03 <start_reg> <n_regs> SUM`` (default: regs 0x08..0x2A,
    answered by a 40-byte frame).

    The facts give no UART query-request format; this mirrors the output frame header and is a
    project convention (UNCONFIRMED on hardware). Raises ValueError for an impossible layout.
    """
    if not 0 <= start_reg < REG_COUNT or n_regs < 1 or start_reg + n_regs > REG_COUNT:
        raise ValueError(f'bad register window start=0x{start_reg:02X} n={n_regs}')
    head = bytes((HEADER, OP_READ, start_reg, n_regs))
    return head + bytes((checksum(head),))


def rate_command(rate_hz: int) -> bytes:
    """Update-rate command for 10, 50, 100 or 200 Hz (reg 0x02). ValueError otherwise."""
    if rate_hz not in RATE_CODES:
        raise ValueError(f'rate_hz must be one of {sorted(RATE_CODES)}, got {rate_hz}')
    return command(REG_RATE, RATE_CODES[rate_hz])


CMD_RATE_10HZ: Final = rate_command(10)
CMD_RATE_50HZ: Final = rate_command(50)
CMD_RATE_100HZ: Final = rate_command(100)  # A4 06 02 02 AE
CMD_RATE_200HZ: Final = rate_command(200)
CMD_CONTINUOUS_OUTPUT: Final = command(REG_OUTPUT_MODE, OUTPUT_CONTINUOUS)  # A4 06 03 00 AD
CMD_QUERY_MODE: Final = command(REG_OUTPUT_MODE, OUTPUT_QUERY)  # A4 06 03 01 AE
CMD_MOUNT_HORIZONTAL: Final = command(REG_MODE, _MODE_HORIZONTAL_BIT)  # A4 06 07 80 31
CMD_CALIBRATE_ACCEL_GYRO: Final = command(REG_COMMAND, COMMAND_VALUE_CALIBRATE)  # ..05 57 06
CMD_SAVE: Final = command(REG_COMMAND, COMMAND_VALUE_SAVE)  # A4 06 05 55 04
CMD_FACTORY_RESET: Final = command(REG_COMMAND, COMMAND_VALUE_FACTORY_RESET)  # ..05 AA 59
CMD_MAG_CAL_START: Final = command(REG_COMMAND, COMMAND_VALUE_MAG_CAL_START)
CMD_MAG_CAL_STOP: Final = command(REG_COMMAND, COMMAND_VALUE_MAG_CAL_STOP)
CMD_MAG_CAL_SAVE: Final = command(REG_COMMAND, COMMAND_VALUE_MAG_CAL_SAVE)


@dataclass(frozen=True, slots=True)
class ModeConfig:
    """Mode/mounting register 0x07: bit7 horizontal mount, bits 1:0 gyro range index,
    bits 3:2 accelerometer range index, bits 5:4 magnetometer range index (each 0..3).

    The factory-default ranges are UNCONFIRMED; the driver should write this register.
    """

    horizontal: bool = True
    gyro_range_idx: int = 0
    accel_range_idx: int = 0
    mag_range_idx: int = 0

    def __post_init__(self) -> None:
        for name in ('gyro_range_idx', 'accel_range_idx', 'mag_range_idx'):
            v = getattr(self, name)
            if not isinstance(v, int) or not 0 <= v <= 3:
                raise ValueError(f'{name} must be an int 0..3, got {v!r}')

    @classmethod
    def from_byte(cls, value: int) -> ModeConfig:
        """Decode a reg 0x07 byte (bit 6 is ignored)."""
        if not 0 <= value <= 0xFF:
            raise ValueError(f'mode byte must be 0..255, got {value}')
        return cls(
            horizontal=bool(value & _MODE_HORIZONTAL_BIT),
            gyro_range_idx=value & 0x3,
            accel_range_idx=(value >> 2) & 0x3,
            mag_range_idx=(value >> 4) & 0x3,
        )

    def to_byte(self) -> int:
        """Encode as the reg 0x07 byte."""
        return (
            (_MODE_HORIZONTAL_BIT if self.horizontal else 0)
            | self.gyro_range_idx
            | (self.accel_range_idx << 2)
            | (self.mag_range_idx << 4)
        )

    @property
    def accel_full_scale_g(self) -> float:
        """+- full scale of the accelerometer in g (2, 4, 8, 16)."""
        return float(2 ** (self.accel_range_idx + 1))

    @property
    def gyro_full_scale_deg_s(self) -> float:
        """+- full scale of the gyroscope in deg/s (250, 500, 1000, 2000)."""
        return 250.0 * float(1 << self.gyro_range_idx)


def mode_command(mode: ModeConfig) -> bytes:
    """Write command for the mode/mounting register 0x07."""
    return command(REG_MODE, mode.to_byte())


def accel_raw_to_m_s2(raw: float, accel_range_idx: int) -> float:
    """Accelerometer raw int16 -> m/s^2: raw * 2^(idx+1) / 32768 * 9.80665."""
    if not 0 <= accel_range_idx <= 3:
        raise ValueError(f'accel_range_idx must be 0..3, got {accel_range_idx}')
    return raw * float(2 << accel_range_idx) / 32768.0 * STANDARD_GRAVITY_M_S2


def gyro_raw_to_rad_s(raw: float, gyro_range_idx: int) -> float:
    """Gyroscope raw int16 -> rad/s: raw * (500/65536) * 2^idx deg/s * pi/180."""
    if not 0 <= gyro_range_idx <= 3:
        raise ValueError(f'gyro_range_idx must be 0..3, got {gyro_range_idx}')
    return math.radians(raw * (500.0 / 65536.0) * float(1 << gyro_range_idx))


# --------------------------------------------------------------------------- frames & parser


@dataclass(frozen=True, slots=True)
class Gy95tFrame:
    """A checksum-valid output frame: register values ``start_reg .. start_reg+len(data)-1``."""

    start_reg: int
    data: bytes

    @property
    def end_reg(self) -> int:
        """One past the last register in the frame."""
        return self.start_reg + len(self.data)

    def covers(self, reg: int, count: int = 1) -> bool:
        """True if registers ``reg .. reg+count-1`` are all in the frame."""
        return self.start_reg <= reg and reg + count <= self.end_reg

    def register(self, reg: int) -> int:
        """Unsigned byte value of one register. KeyError if not in the frame."""
        if not self.covers(reg):
            raise KeyError(
                f'register 0x{reg:02X} not in frame 0x{self.start_reg:02X}+{len(self.data)}'
            )
        return self.data[reg - self.start_reg]

    def to_bytes(self) -> bytes:
        """Re-encode the frame (for tests and logging)."""
        head = bytes((HEADER, OP_READ, self.start_reg, len(self.data))) + self.data
        return head + bytes((checksum(head),))


@dataclass(frozen=True, slots=True)
class CommandEcho:
    """A command echo ``A4 06 reg value`` seen in the stream."""

    reg: int
    value: int

    def to_bytes(self) -> bytes:
        """The four echo bytes."""
        return bytes((HEADER, OP_WRITE, self.reg, self.value))


def expected_echoes(cmd: bytes) -> tuple[CommandEcho, ...]:
    """The echo(es) the module may send for a command built by :func:`command`.

    Always the command's own ``reg value``; for calibrate (05 57) and factory reset (05 AA)
    also ``05 00`` (the form [RF] waits for). Raises ValueError for malformed commands.
    """
    if len(cmd) != 5 or cmd[0] != HEADER or cmd[1] != OP_WRITE or checksum(cmd[:4]) != cmd[4]:
        raise ValueError(f'not a GY-95T write command: {cmd.hex(" ")}')
    echoes = [CommandEcho(cmd[2], cmd[3])]
    if cmd[2] == REG_COMMAND and cmd[3] in (COMMAND_VALUE_CALIBRATE, COMMAND_VALUE_FACTORY_RESET):
        echoes.append(CommandEcho(REG_COMMAND, 0x00))
    return tuple(echoes)


def is_echo_of(echo: CommandEcho, cmd: bytes) -> bool:
    """True if ``echo`` acknowledges ``cmd`` (see :func:`expected_echoes`)."""
    return echo in expected_echoes(cmd)


@dataclass(slots=True)
class Gy95tStats:
    """Counters of a :class:`Gy95tParser`.

    * ``frames_ok``: checksum-valid output frames returned.
    * ``checksum_errors``: complete candidate frames dropped for a bad SUM.
    * ``length_errors``: candidates dropped for an impossible (start_reg, n) layout.
    * ``echoes``: command echoes recognised.
    * ``echo_sum_bytes``: SUM bytes swallowed right after an echo (five-byte echoes).
    * ``bytes_discarded``: bytes belonging to no returned frame or echo.
    """

    frames_ok: int = 0
    checksum_errors: int = 0
    length_errors: int = 0
    echoes: int = 0
    echo_sum_bytes: int = 0
    bytes_discarded: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for diagnostics key/values)."""
        return asdict(self)

    def reset(self) -> None:
        """Zero all counters."""
        self.frames_ok = 0
        self.checksum_errors = 0
        self.length_errors = 0
        self.echoes = 0
        self.echo_sum_bytes = 0
        self.bytes_discarded = 0


class Gy95tParser:
    """Streaming parser for the GY-95T UART stream (output frames and command echoes).

    :meth:`feed` returns frames and echoes in stream order and keeps an incomplete tail.
    Invariant (tested): bytes fed == sum of returned frame lengths + 4 per echo
    + ``stats.echo_sum_bytes`` + ``stats.bytes_discarded`` + :attr:`pending_bytes`.

    The 8-bit SUM lets about 1 in 256 random corruptions of the frame *boundary* (a truncated
    frame, a corrupted length byte) through; single corrupted data or SUM bytes are always
    caught.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._echo_sum: int | None = None
        self.stats = Gy95tStats()

    @property
    def pending_bytes(self) -> int:
        """Bytes buffered while waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self, *, clear_stats: bool = False) -> None:
        """Forget buffered bytes (e.g. after a reconnect)."""
        self._buf.clear()
        self._echo_sum = None
        if clear_stats:
            self.stats.reset()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Gy95tFrame | CommandEcho]:
        """Append ``data`` to the stream and return every frame/echo completed by it."""
        buf = self._buf
        buf.extend(data)
        stats = self.stats
        out: list[Gy95tFrame | CommandEcho] = []
        n = len(buf)
        i = 0
        while True:
            if self._echo_sum is not None and i < n:
                if buf[i] == self._echo_sum:
                    stats.echo_sum_bytes += 1
                    i += 1
                self._echo_sum = None
            j = buf.find(HEADER, i)
            if j < 0:
                stats.bytes_discarded += n - i
                i = n
                break
            stats.bytes_discarded += j - i
            i = j
            if n - i < 4:
                if n - i >= 2 and buf[i + 1] not in (OP_READ, OP_WRITE):
                    stats.bytes_discarded += 1
                    i += 1
                    continue
                break
            op = buf[i + 1]
            if op == OP_READ:
                start, count = buf[i + 2], buf[i + 3]
                if start >= REG_COUNT or count == 0 or start + count > REG_COUNT:
                    stats.length_errors += 1
                    stats.bytes_discarded += 1
                    i += 1
                    continue
                total = count + _FRAME_OVERHEAD
                if n - i < total:
                    break
                end = i + total
                if sum(memoryview(buf)[i : end - 1]) & 0xFF != buf[end - 1]:
                    stats.checksum_errors += 1
                    stats.bytes_discarded += 1
                    i += 1
                    continue
                out.append(Gy95tFrame(start, bytes(buf[i + 4 : end - 1])))
                stats.frames_ok += 1
                i = end
            elif op == OP_WRITE and buf[i + 2] < _CONFIG_REG_END:
                reg, value = buf[i + 2], buf[i + 3]
                if value == HEADER:
                    # Ambiguous: the value byte may be the header of the next frame (a false
                    # echo at the tail of a corrupted frame). Decide with one more byte.
                    if n - i < 5:
                        break
                    if buf[i + 4] in (OP_READ, OP_WRITE):
                        stats.bytes_discarded += 1
                        i += 1
                        continue
                out.append(CommandEcho(reg, value))
                stats.echoes += 1
                i += 4
                s = (HEADER + OP_WRITE + reg + value) & 0xFF
                self._echo_sum = None if s == HEADER else s
            else:
                stats.bytes_discarded += 1
                i += 1
        del buf[:i]
        return out


# --------------------------------------------------------------------------- SI decoding


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One GY-95T frame in SI units; a field is None when its registers are not in the frame.

    Axes are the module's own (x, y, z) axes; the driver maps them to the ``tip_imu`` frame.
    ``quaternion_wxyz`` is unit-norm when ``quaternion_valid``; otherwise it is the raw
    v/10000 vector (or None if absent) and must not be used as an orientation.
    """

    accel_m_s2: tuple[float, float, float] | None
    gyro_rad_s: tuple[float, float, float] | None
    euler_rad: tuple[float, float, float] | None  # roll, pitch, yaw
    mag_cal_level: int | None
    temperature_c: float | None
    mag_raw: tuple[int, int, int] | None
    quaternion_wxyz: tuple[float, float, float, float] | None
    quaternion_norm: float | None
    quaternion_valid: bool


@functools.cache
def _scales(mode: ModeConfig) -> tuple[float, float]:
    """(accel m/s^2 per LSB, gyro rad/s per LSB) of a mode, computed once per mode."""
    accel = 2.0 ** (mode.accel_range_idx + 1) / 32768.0 * STANDARD_GRAVITY_M_S2
    return accel, math.radians(500.0 / 65536.0 * 2.0**mode.gyro_range_idx)


_EULER_RAD_PER_LSB: Final = math.radians(0.01)


def decode_sample(
    frame: Gy95tFrame,
    mode: ModeConfig | int | None = None,
    *,
    quaternion_tolerance: float = 0.05,
) -> ImuSample:
    """Decode a frame to SI using the range indices of the mode register 0x07.

    ``mode`` is the :class:`ModeConfig` (or raw reg 0x07 byte) that was written to the module;
    None reads reg 0x07 from the frame itself and raises ValueError if the frame does not
    contain it. The quaternion is normalised when ``abs(|q| - 1) <= quaternion_tolerance``.
    """
    if mode is None:
        if not frame.covers(REG_MODE):
            raise ValueError('mode is None and the frame does not contain register 0x07')
        mode = ModeConfig.from_byte(frame.register(REG_MODE))
    elif isinstance(mode, int):
        mode = ModeConfig.from_byte(mode)
    if not math.isfinite(quaternion_tolerance) or not 0.0 <= quaternion_tolerance < 1.0:
        raise ValueError(f'quaternion_tolerance must be in [0, 1), got {quaternion_tolerance}')

    # Byte offsets into frame.data, computed once here (this runs for every 100 Hz frame).
    data, start = frame.data, frame.start_reg
    end = start + len(data)
    accel_k, gyro_k = _scales(mode)
    accel = gyro = euler = None
    if start <= REG_ACCEL and end >= REG_ACCEL + 6:
        ax, ay, az = _I16X3.unpack_from(data, REG_ACCEL - start)
        accel = (ax * accel_k, ay * accel_k, az * accel_k)
    if start <= REG_GYRO and end >= REG_GYRO + 6:
        gx, gy, gz = _I16X3.unpack_from(data, REG_GYRO - start)
        gyro = (gx * gyro_k, gy * gyro_k, gz * gyro_k)
    if start <= REG_EULER and end >= REG_EULER + 6:
        r, p, y = _I16X3.unpack_from(data, REG_EULER - start)
        k = _EULER_RAD_PER_LSB
        euler = (r * k, p * k, y * k)
    cal = data[REG_MAG_CAL_LEVEL - start] if start <= REG_MAG_CAL_LEVEL < end else None
    temperature = None
    if start <= REG_TEMPERATURE and end >= REG_TEMPERATURE + 2:
        temperature = _I16.unpack_from(data, REG_TEMPERATURE - start)[0] / 100.0
    mag = None
    if start <= REG_MAG and end >= REG_MAG + 6:
        mag = _I16X3.unpack_from(data, REG_MAG - start)

    quat: tuple[float, float, float, float] | None = None
    norm: float | None = None
    valid = False
    if start <= REG_QUATERNION and end >= REG_QUATERNION + 8:
        qw, qx, qy, qz = _I16X4.unpack_from(data, REG_QUATERNION - start)
        w, x, y, z = qw / 10000.0, qx / 10000.0, qy / 10000.0, qz / 10000.0
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(norm - 1.0) <= quaternion_tolerance:
            quat = (w / norm, x / norm, y / norm, z / norm)
            valid = True
        else:
            quat = (w, x, y, z)
    return ImuSample(
        accel_m_s2=accel,
        gyro_rad_s=gyro,
        euler_rad=euler,
        mag_cal_level=cal,
        temperature_c=temperature,
        mag_raw=mag,
        quaternion_wxyz=quat,
        quaternion_norm=norm,
        quaternion_valid=valid,
    )
