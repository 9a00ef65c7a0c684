"""Host-side codec for the sensor-board serial framing (HC-SR04 board and encoder board).

ROS-free. The wire format is the project's own (working contract, "Sensor-board serial
protocol"); little-endian everywhere::

    offset 0-1 : SYNC  0xA5 0x5A
    offset 2   : LEN   uint8, payload length in bytes (0..64)
    offset 3   : TYPE  uint8
    offset 4   : SEQ   uint8, frame counter, wraps 255 -> 0
    offset 5.. : PAYLOAD (LEN bytes)
    last 2     : CRC   uint16 LE, CRC-16/CCITT-FALSE over LEN, TYPE, SEQ and PAYLOAD

This module holds

* :func:`crc16_ccitt_false` (poly 0x1021, init 0xFFFF, no reflection, xorout 0; check value
  ``b'123456789' -> 0x29B1``),
* :class:`BoardFrameDecoder`, a streaming decoder that keeps partial frames across
  :meth:`~BoardFrameDecoder.feed` calls, drops frames with LEN > 64 or a bad CRC whole and
  resynchronises by scanning for SYNC again (it restarts the scan just after the rejected SYNC,
  so a corrupted LEN can never swallow the valid frame behind it),
* typed payload decoders (:func:`decode_range`, :func:`decode_encoders`,
  :func:`decode_heartbeat`), the host -> board :func:`encode_set_period`,
* the HC-SR04 physics: :func:`echo_time_to_range_m` (distance = t_echo * c / 2 with
  c = 331.3 + 0.606 T m/s) and the REP 117 mapping :func:`range_for_message`.

(No paper equation is implemented here; this is device plumbing.)
"""

from __future__ import annotations

import binascii
import functools
import math
import struct
from dataclasses import asdict, dataclass
from typing import Final

__all__ = [
    'BOARD_KIND_ENCODER',
    'BOARD_KIND_SONAR',
    'CRC_LEN',
    'ENCODER_COUNT_MASK',
    'ENCODER_FAULT_BIT',
    'HEADER_LEN',
    'MAX_FRAME_LEN',
    'MAX_PAYLOAD_LEN',
    'MIN_FRAME_LEN',
    'SONAR_MIN_PERIOD_MS',
    'SPEED_OF_SOUND_DEFAULT_M_S',
    'SYNC',
    'TEMPERATURE_ABSENT_RAW',
    'TYPE_ENCODERS',
    'TYPE_HEARTBEAT',
    'TYPE_RANGE',
    'TYPE_SET_PERIOD',
    'BoardDecoderStats',
    'BoardFrameDecoder',
    'EncoderReading',
    'Frame',
    'FrameDecodeError',
    'Heartbeat',
    'RangeReading',
    'crc16_ccitt_false',
    'decode_encoders',
    'decode_heartbeat',
    'decode_range',
    'echo_time_to_range_m',
    'encode_frame',
    'encode_set_period',
    'range_for_message',
    'speed_of_sound_m_s',
]

SYNC: Final = b'\xa5\x5a'
HEADER_LEN: Final = 5  # SYNC (2) + LEN + TYPE + SEQ
CRC_LEN: Final = 2
MAX_PAYLOAD_LEN: Final = 64
MIN_FRAME_LEN: Final = HEADER_LEN + CRC_LEN  # 7 bytes, empty payload
MAX_FRAME_LEN: Final = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN  # 71 bytes

TYPE_RANGE: Final = 0x01
TYPE_ENCODERS: Final = 0x10
TYPE_HEARTBEAT: Final = 0x7F
TYPE_SET_PERIOD: Final = 0x81

BOARD_KIND_SONAR: Final = 1
BOARD_KIND_ENCODER: Final = 2

TEMPERATURE_ABSENT_RAW: Final = 0x7FFF
ENCODER_COUNT_MASK: Final = 0x0FFF
ENCODER_FAULT_BIT: Final = 0x8000
_ENCODER_RESERVED_BITS: Final = 0x7000

SONAR_MIN_PERIOD_MS: Final = 60
SPEED_OF_SOUND_DEFAULT_M_S: Final = 343.0
_SOUND_C0_M_S: Final = 331.3
_SOUND_DC_DT_M_S_K: Final = 0.606
# Air temperatures outside this band are treated as a sensor fault, not as physics.
_TEMPERATURE_VALID_RANGE_C: Final = (-50.0, 100.0)

_RANGE_PAYLOAD = struct.Struct('<IIh')
_HEARTBEAT_PAYLOAD = struct.Struct('<IBB')
_U32 = struct.Struct('<I')


def crc16_ccitt_false(data: bytes | bytearray | memoryview, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, xorout 0.

    ``init`` lets a caller continue a running CRC. Check value: ``b'123456789' -> 0x29B1``.
    The standard library's ``binascii.crc_hqx`` is this CRC, in C (0.2 us for a 20-byte frame
    against 4.8 us for a table loop in Python); the mock's emulator keeps its own table on
    purpose, so the two sides are written independently.
    """
    return binascii.crc_hqx(data, init & 0xFFFF)


class FrameDecodeError(ValueError):
    """A CRC-valid frame whose TYPE or payload does not match what the decoder expects."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One CRC-checked frame: TYPE, SEQ and the raw payload bytes."""

    frame_type: int
    seq: int
    payload: bytes


def encode_frame(frame_type: int, seq: int, payload: bytes = b'') -> bytes:
    """Build a complete frame ``SYNC LEN TYPE SEQ PAYLOAD CRC``.

    Raises ValueError if TYPE or SEQ is not a byte or the payload is longer than 64 bytes.
    """
    if not 0 <= frame_type <= 0xFF:
        raise ValueError(f'frame_type must be 0..255, got {frame_type}')
    if not 0 <= seq <= 0xFF:
        raise ValueError(f'seq must be 0..255, got {seq}')
    if len(payload) > MAX_PAYLOAD_LEN:
        raise ValueError(f'payload length must be <= {MAX_PAYLOAD_LEN}, got {len(payload)}')
    body = bytes((len(payload), frame_type, seq)) + bytes(payload)
    return SYNC + body + crc16_ccitt_false(body).to_bytes(2, 'little')


@dataclass(slots=True)
class BoardDecoderStats:
    """Counters of a :class:`BoardFrameDecoder` (monotonic until :meth:`reset`).

    * ``frames_ok``: frames that passed LEN and CRC checks and were returned.
    * ``crc_errors``: candidate frames (SYNC + LEN <= 64, complete) dropped for a bad CRC.
    * ``length_errors``: candidates dropped because LEN > 64.
    * ``bytes_discarded``: bytes removed from the stream that belong to no returned frame
      (garbage between frames plus the SYNC bytes of every rejected candidate).
    * ``seq_gaps``: number of SEQ discontinuities seen between consecutive good frames.
    * ``frames_lost``: sum of the frames missing according to SEQ (wrap 255 -> 0 handled).
      A board reset or a corrupted frame shows up here too.
    """

    frames_ok: int = 0
    crc_errors: int = 0
    length_errors: int = 0
    bytes_discarded: int = 0
    seq_gaps: int = 0
    frames_lost: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for diagnostics key/values)."""
        return asdict(self)

    def reset(self) -> None:
        """Zero all counters."""
        self.frames_ok = 0
        self.crc_errors = 0
        self.length_errors = 0
        self.bytes_discarded = 0
        self.seq_gaps = 0
        self.frames_lost = 0


class BoardFrameDecoder:
    """Streaming decoder for the sensor-board framing.

    Feed it whatever the serial port returned; it returns the complete, CRC-valid frames in
    stream order and keeps an incomplete tail for the next call. After a bad LEN or CRC it drops
    the candidate and rescans from the byte after its SYNC, so the next valid frame is always
    found (a random false match would need a 16-bit CRC collision). Between calls the buffer
    holds less than one maximum-size frame (71 bytes).

    Invariant (tested): bytes fed == sum of returned frame lengths + ``stats.bytes_discarded``
    + :attr:`pending_bytes`.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._last_seq: int | None = None
        self.stats = BoardDecoderStats()

    @property
    def pending_bytes(self) -> int:
        """Bytes buffered while waiting for the rest of a frame."""
        return len(self._buf)

    @property
    def last_seq(self) -> int | None:
        """SEQ of the last good frame (None before the first one or after :meth:`reset`)."""
        return self._last_seq

    def reset(self, *, clear_stats: bool = False) -> None:
        """Forget buffered bytes and SEQ history (e.g. after a reconnect)."""
        self._buf.clear()
        self._last_seq = None
        if clear_stats:
            self.stats.reset()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Append ``data`` to the stream and return every frame completed by it."""
        buf = self._buf
        buf.extend(data)
        stats = self.stats
        frames: list[Frame] = []
        n = len(buf)
        i = 0
        while True:
            j = buf.find(SYNC, i)
            if j < 0:
                # Keep a trailing 0xA5: it may be the first half of a SYNC.
                keep = 1 if n > i and buf[n - 1] == SYNC[0] else 0
                stats.bytes_discarded += n - keep - i
                i = n - keep
                break
            stats.bytes_discarded += j - i
            i = j
            if n - i < 3:
                break
            length = buf[i + 2]
            if length > MAX_PAYLOAD_LEN:
                stats.length_errors += 1
                stats.bytes_discarded += 2
                i += 2
                continue
            total = length + MIN_FRAME_LEN
            if n - i < total:
                break
            end = i + total
            received = buf[end - 2] | (buf[end - 1] << 8)
            if crc16_ccitt_false(memoryview(buf)[i + 2 : end - 2]) != received:
                stats.crc_errors += 1
                stats.bytes_discarded += 2
                i += 2
                continue
            seq = buf[i + 4]
            frames.append(Frame(buf[i + 3], seq, bytes(buf[i + HEADER_LEN : end - 2])))
            stats.frames_ok += 1
            if self._last_seq is not None:
                gap = (seq - self._last_seq - 1) & 0xFF
                if gap:
                    stats.seq_gaps += 1
                    stats.frames_lost += gap
            self._last_seq = seq
            i = end
        del buf[:i]
        return frames


# --------------------------------------------------------------------------- typed payloads


@dataclass(frozen=True, slots=True)
class RangeReading:
    """RANGE (0x01) payload. ``echo_us == 0`` means no echo within the ~38 ms timeout;
    ``temperature_c`` is None when the board has no thermometer (raw 0x7FFF)."""

    board_time_us: int
    echo_us: int
    temperature_c: float | None

    @property
    def has_echo(self) -> bool:
        """True if an echo was received."""
        return self.echo_us != 0


@dataclass(frozen=True, slots=True)
class EncoderReading:
    """ENCODERS (0x10) payload: raw 12-bit counts (0..4095) and per-channel fault flags
    (magnet missing / too weak)."""

    board_time_us: int
    counts: tuple[int, ...]
    faults: tuple[bool, ...]


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT (0x7F) payload. ``board_kind``: 1 = sonar, 2 = encoder."""

    board_time_us: int
    board_kind: int
    firmware_version: int


def _check_type(frame: Frame, expected: int, name: str) -> None:
    if frame.frame_type != expected:
        raise FrameDecodeError(
            f'{name} decoder needs TYPE 0x{expected:02X}, got 0x{frame.frame_type:02X}'
        )


def decode_range(frame: Frame) -> RangeReading:
    """Decode a RANGE frame (payload: u32 time_us, u32 echo_us, i16 temperature centi-degC).

    Raises FrameDecodeError (a ValueError) on a wrong TYPE or payload length.
    """
    _check_type(frame, TYPE_RANGE, 'RANGE')
    if len(frame.payload) != _RANGE_PAYLOAD.size:
        raise FrameDecodeError(
            f'RANGE payload must be {_RANGE_PAYLOAD.size} bytes, got {len(frame.payload)}'
        )
    time_us, echo_us, temp_raw = _RANGE_PAYLOAD.unpack(frame.payload)
    temperature = None if temp_raw == TEMPERATURE_ABSENT_RAW else temp_raw / 100.0
    return RangeReading(time_us, echo_us, temperature)


def decode_encoders(frame: Frame) -> EncoderReading:
    """Decode an ENCODERS frame (payload: u32 time_us, then n x u16 with bits 0..11 = count,
    bit 15 = fault, bits 12..14 = 0).

    Raises FrameDecodeError on a wrong TYPE, a payload that is not 4 + 2n bytes, or set
    reserved bits 12..14 (a firmware/protocol error, so the whole reading is refused).
    """
    _check_type(frame, TYPE_ENCODERS, 'ENCODERS')
    payload = frame.payload
    if len(payload) < 4 or (len(payload) - 4) % 2:
        raise FrameDecodeError(f'ENCODERS payload must be 4 + 2n bytes, got {len(payload)}')
    (time_us,) = _U32.unpack_from(payload)
    words = _u16_words((len(payload) - 4) // 2).unpack_from(payload, 4)
    for k, w in enumerate(words):
        if w & _ENCODER_RESERVED_BITS:
            raise FrameDecodeError(f'ENCODERS channel {k}: reserved bits 12..14 set (0x{w:04X})')
    counts = tuple(w & ENCODER_COUNT_MASK for w in words)
    faults = tuple(bool(w & ENCODER_FAULT_BIT) for w in words)
    return EncoderReading(time_us, counts, faults)


@functools.cache
def _u16_words(n: int) -> struct.Struct:
    """``n`` little-endian u16, compiled once per channel count (not formatted per frame)."""
    return struct.Struct(f'<{n}H')


def decode_heartbeat(frame: Frame) -> Heartbeat:
    """Decode a HEARTBEAT frame (payload: u32 time_us, u8 board_kind, u8 firmware_version).

    Raises FrameDecodeError on a wrong TYPE or payload length. Unknown board kinds are passed
    through (the caller decides).
    """
    _check_type(frame, TYPE_HEARTBEAT, 'HEARTBEAT')
    if len(frame.payload) != _HEARTBEAT_PAYLOAD.size:
        raise FrameDecodeError(
            f'HEARTBEAT payload must be {_HEARTBEAT_PAYLOAD.size} bytes, got {len(frame.payload)}'
        )
    time_us, kind, version = _HEARTBEAT_PAYLOAD.unpack(frame.payload)
    return Heartbeat(time_us, kind, version)


def encode_set_period(period_ms: int, seq: int = 0, *, min_period_ms: int = 1) -> bytes:
    """Host -> board SET_PERIOD (0x81) frame with a u16 measurement period in ms.

    Use ``min_period_ms=SONAR_MIN_PERIOD_MS`` (60) for the sonar board. Raises ValueError if
    the period is below ``min_period_ms`` or above 65535, or ``seq`` is not 0..255.
    """
    if not isinstance(period_ms, int) or isinstance(period_ms, bool):
        raise ValueError(f'period_ms must be an int, got {period_ms!r}')
    lo = max(1, min_period_ms)
    if not lo <= period_ms <= 0xFFFF:
        raise ValueError(f'period_ms must be in [{lo}, 65535], got {period_ms}')
    return encode_frame(TYPE_SET_PERIOD, seq, period_ms.to_bytes(2, 'little'))


# --------------------------------------------------------------------------- HC-SR04 physics


def speed_of_sound_m_s(temperature_c: float | None = None) -> float:
    """c = 331.3 + 0.606 T m/s (good to about +-30 degC); 343.0 m/s when T is None.

    Raises ValueError for a non-finite temperature or one outside [-50, 100] degC (treated as a
    thermometer fault).
    """
    if temperature_c is None:
        return SPEED_OF_SOUND_DEFAULT_M_S
    lo, hi = _TEMPERATURE_VALID_RANGE_C
    if not math.isfinite(temperature_c) or not lo <= temperature_c <= hi:
        raise ValueError(f'temperature_c must be finite in [{lo}, {hi}], got {temperature_c}')
    return _SOUND_C0_M_S + _SOUND_DC_DT_M_S_K * temperature_c


def echo_time_to_range_m(
    echo_us: float, temperature_c: float | None = None, compensate: bool = True
) -> float | None:
    """Distance in metres from the echo high time: ``echo_us * 1e-6 * c / 2``.

    Returns None for ``echo_us == 0`` (no echo; map it with :func:`range_for_message`). c comes
    from :func:`speed_of_sound_m_s` with ``temperature_c`` when ``compensate`` is True and a
    temperature is known, else 343.0 m/s. Raises ValueError for negative or non-finite echo
    times and for implausible temperatures (only when they are used).
    """
    if not math.isfinite(echo_us) or echo_us < 0:
        raise ValueError(f'echo_us must be finite and >= 0, got {echo_us}')
    if echo_us == 0:
        return None
    c = speed_of_sound_m_s(temperature_c if compensate else None)
    return echo_us * 1e-6 * c / 2.0


def range_for_message(distance_m: float | None, min_m: float, max_m: float) -> float:
    """Map a distance to the ``sensor_msgs/Range.range`` value per REP 117.

    * None (no echo) or ``distance_m > max_m`` -> +inf (nothing within range),
    * ``distance_m < min_m`` -> -inf (too close to measure),
    * NaN stays NaN (erroneous reading),
    * otherwise ``distance_m`` unchanged.

    Raises ValueError unless ``0 <= min_m < max_m`` are finite.
    """
    if not (math.isfinite(min_m) and math.isfinite(max_m)) or not 0.0 <= min_m < max_m:
        raise ValueError(f'need finite 0 <= min_m < max_m, got min_m={min_m}, max_m={max_m}')
    if distance_m is None:
        return math.inf
    if math.isnan(distance_m):
        return math.nan
    if distance_m > max_m:
        return math.inf
    if distance_m < min_m:
        return -math.inf
    return float(distance_m)
