"""Emulators of the project's two STM32 sensor boards (HC-SR04 sonar, 4 x AS5600 encoders).

ROS-free and pty-free byte producers/consumers: ``feed(host_bytes)`` takes host commands,
``produce(now_s, state)`` returns the frames due by ``now_s``. ``EmulatorBinding`` glues any such
emulator (also the GY-95T one) to a pseudo-terminal device.

Framing (contract "Sensor-board serial protocol", docs/serial_protocols.md), little endian::

    A5 5A | LEN | TYPE | SEQ | PAYLOAD (LEN bytes) | CRC16 LE

CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0) over LEN..PAYLOAD; check
value of b'123456789' is 0x29B1. This encoder is written independently of the drivers' decoder.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Generic, Protocol, TypeVar

import numpy as np

from contiro_model.rig import RigParameters, load_rig

SYNC = b'\xa5\x5a'
MAX_PAYLOAD = 64
HEADER_BYTES = 5  # SYNC(2) LEN TYPE SEQ
CRC_BYTES = 2
UINT32_MOD = 1 << 32
NO_THERMOMETER = 0x7FFF
ENCODER_FAULT_BIT = 0x8000
ENCODER_COUNT_MASK = 0x0FFF
HEARTBEAT_PERIOD_S = 1.0
SONAR_MIN_PERIOD_MS = 60
ENCODER_MIN_PERIOD_MS = 1  # our choice (not in the contract)


class FrameType(IntEnum):
    """TYPE byte values."""

    RANGE = 0x01
    ENCODERS = 0x10
    HEARTBEAT = 0x7F
    SET_PERIOD = 0x81


class BoardKind(IntEnum):
    """HEARTBEAT board_kind values."""

    SONAR = 1
    ENCODER = 2


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE, bitwise: poly 0x1021, init 0xFFFF, MSB first, xorout 0."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def encode_frame(frame_type: int, seq: int, payload: bytes, *, bad_crc: bool = False) -> bytes:
    """One frame ``A5 5A LEN TYPE SEQ PAYLOAD CRC``; ``bad_crc`` flips the CRC (fault injection)."""
    if not 0 <= frame_type <= 0xFF or not 0 <= seq <= 0xFF:
        raise ValueError(f'frame_type and seq must be bytes, got {frame_type}, {seq}')
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f'payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}')
    body = bytes((len(payload), frame_type, seq)) + payload
    crc = crc16_ccitt_false(body)
    if bad_crc:
        crc ^= 0xFFFF
    return SYNC + body + struct.pack('<H', crc)


def range_payload(board_time_us: int, echo_us: int, temperature_centi_degc: int) -> bytes:
    """RANGE payload: uint32 time, uint32 echo high time [us], int16 temperature [0.01 degC]."""
    return struct.pack('<IIh', board_time_us % UINT32_MOD, echo_us, temperature_centi_degc)


def encoders_payload(board_time_us: int, words: Sequence[int]) -> bytes:
    """ENCODERS payload: uint32 time, then one uint16 word (bits 0-11 count, bit 15 fault) each."""
    for w in words:
        if not 0 <= w <= 0xFFFF or w & 0x7000:
            raise ValueError(f'encoder word 0x{w:X} has bits 12-14 set or is out of range')
    return struct.pack(f'<I{len(words)}H', board_time_us % UINT32_MOD, *words)


def heartbeat_payload(board_time_us: int, board_kind: int, firmware_version: int) -> bytes:
    """HEARTBEAT payload: uint32 time, uint8 board_kind, uint8 firmware_version."""
    return struct.pack('<IBB', board_time_us % UINT32_MOD, board_kind, firmware_version)


def set_period_payload(period_ms: int) -> bytes:
    """SET_PERIOD payload (host -> board): uint16 period [ms]."""
    if not 0 <= period_ms <= 0xFFFF:
        raise ValueError(f'period_ms must fit uint16, got {period_ms}')
    return struct.pack('<H', period_ms)


def speed_of_sound_m_s(air_temperature_degc: float) -> float:
    """c = 331.3 + 0.606 T [m/s] (docs/hardware.md §3)."""
    return 331.3 + 0.606 * air_temperature_degc


class FrameParser:
    """Incremental frame decoder (used by the boards for host commands).

    Scans for SYNC; a frame with LEN > 64 or a bad CRC is dropped and the scan resumes one byte
    after the SYNC that started it.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.dropped_frames = 0

    def feed(self, data: bytes) -> list[tuple[int, int, bytes]]:
        """Add bytes; return the complete valid frames as (type, seq, payload)."""
        self._buf += data
        frames: list[tuple[int, int, bytes]] = []
        while True:
            start = self._buf.find(SYNC)
            if start < 0:
                # keep a trailing A5 that may be the first half of SYNC
                keep = 1 if self._buf[-1:] == SYNC[:1] else 0
                del self._buf[: len(self._buf) - keep]
                return frames
            del self._buf[:start]
            if len(self._buf) < HEADER_BYTES:
                return frames
            length = self._buf[2]
            if length > MAX_PAYLOAD:
                self.dropped_frames += 1
                del self._buf[:1]
                continue
            total = HEADER_BYTES + length + CRC_BYTES
            if len(self._buf) < total:
                return frames
            body = bytes(self._buf[2 : HEADER_BYTES + length])
            (crc,) = struct.unpack_from('<H', self._buf, HEADER_BYTES + length)
            if crc16_ccitt_false(body) != crc:
                self.dropped_frames += 1
                del self._buf[:1]
                continue
            frames.append((body[1], body[2], body[3:]))
            del self._buf[:total]


class _Schedule:
    """Ticks at t0 + k * period; t0 = first poll after (re)start."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.t0_s: float | None = None
        self.k = 0

    def restart(self, period_s: float | None = None) -> None:
        if period_s is not None:
            self.period_s = period_s
        self.t0_s = None
        self.k = 0

    def due(self, now_s: float, max_burst: int) -> list[float]:
        if self.t0_s is None:
            self.t0_s = now_s
            self.k = 0
        times: list[float] = []
        while (t := self.t0_s + self.k * self.period_s) <= now_s + 1e-9:
            if len(times) >= max_burst:
                self.t0_s = now_s + self.period_s
                self.k = 0
                break
            times.append(t)
            self.k += 1
        return times


class _SensorBoard:
    """Common board behaviour: SEQ, board clock, heartbeat, SET_PERIOD, fault hooks."""

    board_kind: BoardKind
    min_period_ms: int

    def __init__(
        self,
        period_ms: int,
        *,
        firmware_version: int,
        board_time_offset_us: int,
        max_burst_frames: int,
    ) -> None:
        if not 0 <= firmware_version <= 0xFF:
            raise ValueError(f'firmware_version must be a byte, got {firmware_version}')
        if max_burst_frames < 1:
            raise ValueError('max_burst_frames must be >= 1')
        self.firmware_version = firmware_version
        self.board_time_offset_us = board_time_offset_us
        self.max_burst_frames = max_burst_frames
        self.period_ms = self._clamp_period(period_ms)
        self.seq = 0
        self._parser = FrameParser()
        self._boot_s: float | None = None
        self._measure = _Schedule(self.period_ms / 1000.0)
        self._heartbeat = _Schedule(HEARTBEAT_PERIOD_S)
        self._reply_heartbeats = 0
        self._frozen_payload: bytes | None = None
        self._last_values: bytes | None = None  # last measurement payload after the time stamp
        self._freeze = False
        self._dropout = False
        self._dropout_advances_seq = True
        self._bad_crc_frames = 0
        self.frames_sent = 0
        self.frames_lost = 0  # frames swallowed by a dropout

    def _clamp_period(self, period_ms: int) -> int:
        return max(self.min_period_ms, min(0xFFFF, int(period_ms)))

    @property
    def period_s(self) -> float:
        """Current measurement period [s]."""
        return self.period_ms / 1000.0

    # ---- fault hooks -------------------------------------------------------------------------
    def freeze(self, on: bool = True) -> None:
        """Frozen value: measurement payloads repeat the last one (time stamp and SEQ advance)."""
        self._freeze = on
        self._frozen_payload = self._last_values if on else None

    def dropout(self, on: bool = True, *, advance_seq: bool = True) -> None:
        """Stop sending (and ignore commands) while on. ``advance_seq``: SEQ keeps counting the
        frames that were not sent (link loss, host sees a SEQ gap); False = board hung."""
        if self._dropout and not on:
            self._measure.restart()
            self._heartbeat.restart()
        self._dropout = on
        self._dropout_advances_seq = advance_seq

    def corrupt_crc(self, frame_count: int) -> None:
        """Send the next ``frame_count`` frames (any type) with a wrong CRC."""
        if frame_count < 0:
            raise ValueError('frame_count must be >= 0')
        self._bad_crc_frames = frame_count

    def power_cycle(self) -> None:
        """Reboot: board clock, SEQ, period and schedules restart (faults are kept)."""
        self.seq = 0
        self._boot_s = None
        self._parser = FrameParser()
        self._reply_heartbeats = 0
        self._frozen_payload = self._last_values if self._freeze else None
        self._reset_period()
        self._measure.restart(self.period_s)
        self._heartbeat.restart()

    def _reset_period(self) -> None:
        raise NotImplementedError

    # ---- host -> board -----------------------------------------------------------------------
    def feed(self, host_bytes: bytes) -> None:
        """Take host bytes; SET_PERIOD (LEN 2) sets the period and queues a HEARTBEAT reply.

        Periods below the board minimum (sonar 60 ms, encoder 1 ms) are raised to it.
        Other types and malformed payloads are ignored.
        """
        for frame_type, _seq, payload in self._parser.feed(host_bytes):
            if self._dropout:
                continue
            if frame_type == FrameType.SET_PERIOD and len(payload) == 2:
                (period_ms,) = struct.unpack('<H', payload)
                self.period_ms = self._clamp_period(period_ms)
                self._measure.restart(self.period_s)
                self._reply_heartbeats += 1

    # ---- board -> host -----------------------------------------------------------------------
    def board_time_us(self, t_s: float) -> int:
        """Board clock at host time ``t_s`` (uint32 us since boot + offset, wraps)."""
        boot = t_s if self._boot_s is None else self._boot_s
        return (self.board_time_offset_us + round((t_s - boot) * 1e6)) % UINT32_MOD

    def _emit(self, frame_type: int, payload: bytes) -> bytes:
        seq = self.seq
        self.seq = (self.seq + 1) & 0xFF
        if self._dropout:  # link loss: the frame is counted by SEQ but never arrives
            self.frames_lost += 1
            return b''
        bad = self._bad_crc_frames > 0
        if bad:
            self._bad_crc_frames -= 1
        self.frames_sent += 1
        return encode_frame(frame_type, seq, payload, bad_crc=bad)

    def _heartbeat_frame(self, t_s: float) -> bytes:
        payload = heartbeat_payload(
            self.board_time_us(t_s), int(self.board_kind), self.firmware_version
        )
        return self._emit(FrameType.HEARTBEAT, payload)

    def _produce(self, now_s: float, measure: _MeasureFn) -> bytes:
        if self._boot_s is None:
            self._boot_s = now_s
        if self._dropout and not self._dropout_advances_seq:
            return b''  # hung: nothing happens, schedules resume afterwards
        out = bytearray()
        for _ in range(self._reply_heartbeats):
            out += self._heartbeat_frame(now_s)
        self._reply_heartbeats = 0
        events = [(t, 0) for t in self._heartbeat.due(now_s, self.max_burst_frames)]
        events += [(t, 1) for t in self._measure.due(now_s, self.max_burst_frames)]
        events.sort()
        for t, kind in events:
            if kind == 0:
                out += self._heartbeat_frame(t)
            else:
                frame_type, payload = measure(t)
                if self._freeze:
                    if self._frozen_payload is None:
                        self._frozen_payload = payload[4:]
                    payload = payload[:4] + self._frozen_payload
                self._last_values = payload[4:]
                out += self._emit(frame_type, payload)
        return bytes(out)


class _MeasureFn(Protocol):
    def __call__(self, t_s: float) -> tuple[int, bytes]: ...


@dataclass(frozen=True)
class SonarPhysicalState:
    """True sonar scene: distance along the sensor axis to the nearest reflector [m] (math.inf =
    nothing) and the air temperature [degC]."""

    distance_m: float = math.inf
    air_temperature_degc: float = 20.0


class SonarBoardEmulator(_SensorBoard):
    """HC-SR04 board: one RANGE frame per cycle (default rig.sonar_cycle_s), HEARTBEAT at 1 Hz.

    echo_us = round(2 d / c * 1e6), d = true distance + N(0, rig.sonar_accuracy_m), c from the
    true air temperature. Nothing within rig.sonar_max_range_m (or d not finite) -> echo 0
    (timeout). Below the minimum range the (short) echo is still sent, at least 1 us, so the host
    sees range < min (REP 117 -inf). Temperature field: the board thermometer (0x7FFF if none).
    """

    board_kind = BoardKind.SONAR
    min_period_ms = SONAR_MIN_PERIOD_MS

    def __init__(
        self,
        rig: RigParameters | None = None,
        *,
        seed: int = 0,
        noise_m: float | None = None,
        period_ms: int | None = None,
        has_thermometer: bool = True,
        firmware_version: int = 1,
        board_time_offset_us: int = 0,
        max_burst_frames: int = 10,
    ) -> None:
        rig = load_rig() if rig is None else rig
        self.max_range_m = rig.sonar_max_range_m
        self.min_range_m = rig.sonar_min_range_m
        self.noise_m = rig.sonar_accuracy_m if noise_m is None else noise_m
        if self.noise_m < 0.0:
            raise ValueError('noise_m must be >= 0')
        self._default_period_ms = (
            round(rig.sonar_cycle_s * 1000.0) if period_ms is None else period_ms
        )
        self.has_thermometer = has_thermometer
        self._rng = np.random.default_rng(seed)
        super().__init__(
            self._default_period_ms,
            firmware_version=firmware_version,
            board_time_offset_us=board_time_offset_us,
            max_burst_frames=max_burst_frames,
        )

    def _reset_period(self) -> None:
        self.period_ms = self._clamp_period(self._default_period_ms)

    def echo_time_us(self, state: SonarPhysicalState) -> int:
        """One noisy echo high time [us] for ``state`` (0 = timeout); draws from the RNG."""
        d = state.distance_m
        if math.isnan(d) or d < 0.0:
            raise ValueError(f'distance_m must be >= 0 or inf, got {d}')
        if not math.isfinite(d) or d > self.max_range_m:
            return 0
        measured = d + float(self._rng.normal()) * self.noise_m
        c = speed_of_sound_m_s(state.air_temperature_degc)
        return max(1, round(2.0 * max(measured, 0.0) / c * 1e6))

    def temperature_field(self, state: SonarPhysicalState) -> int:
        """The RANGE temperature field [0.01 degC], 0x7FFF without thermometer."""
        if not self.has_thermometer:
            return NO_THERMOMETER
        return max(-32768, min(32766, round(state.air_temperature_degc * 100.0)))

    def produce(self, now_s: float, state: SonarPhysicalState) -> bytes:
        """Frames due by ``now_s``: SET_PERIOD replies, heartbeats and RANGE frames by time."""

        def measure(t_s: float) -> tuple[int, bytes]:
            payload = range_payload(
                self.board_time_us(t_s), self.echo_time_us(state), self.temperature_field(state)
            )
            return FrameType.RANGE, payload

        return self._produce(now_s, measure)


@dataclass(frozen=True)
class EncoderPhysicalState:
    """True shaft angles of the encoders [rad], one per channel."""

    angles_rad: Sequence[float] = (0.0, 0.0, 0.0, 0.0)


class EncoderBoardEmulator(_SensorBoard):
    """Encoder board: ENCODERS frames at 100 Hz (period 10 ms), HEARTBEAT at 1 Hz.

    count = (round(angle / 2 pi * 4096) + zero_offset_counts) mod 4096. A faulted channel
    (``set_fault``) sends count 0 with bit 15 set.
    """

    board_kind = BoardKind.ENCODER
    min_period_ms = ENCODER_MIN_PERIOD_MS

    def __init__(
        self,
        rig: RigParameters | None = None,
        *,
        channel_count: int = 4,
        period_ms: int = 10,
        zero_offset_counts: Sequence[int] | None = None,
        firmware_version: int = 1,
        board_time_offset_us: int = 0,
        max_burst_frames: int = 10,
    ) -> None:
        rig = load_rig() if rig is None else rig
        if rig.encoder_bits != 12:
            raise ValueError(f'the encoder frame carries 12-bit counts, rig has {rig.encoder_bits}')
        if not 1 <= channel_count <= (MAX_PAYLOAD - 4) // 2:
            raise ValueError(f'channel_count must be 1..30, got {channel_count}')
        self.channel_count = channel_count
        offsets = [0] * channel_count if zero_offset_counts is None else list(zero_offset_counts)
        if len(offsets) != channel_count:
            raise ValueError(f'zero_offset_counts needs {channel_count} entries')
        self.zero_offset_counts = offsets
        self.faults = [False] * channel_count
        self._default_period_ms = period_ms
        super().__init__(
            period_ms,
            firmware_version=firmware_version,
            board_time_offset_us=board_time_offset_us,
            max_burst_frames=max_burst_frames,
        )

    def _reset_period(self) -> None:
        self.period_ms = self._clamp_period(self._default_period_ms)

    def set_fault(self, channel: int, on: bool = True) -> None:
        """Fault bit (magnet missing/too weak) on one channel."""
        if not 0 <= channel < self.channel_count:
            raise ValueError(f'channel must be 0..{self.channel_count - 1}, got {channel}')
        self.faults[channel] = on

    def words(self, state: EncoderPhysicalState) -> list[int]:
        """The uint16 words (count | fault bit) for ``state``."""
        angles = list(state.angles_rad)
        if len(angles) != self.channel_count:
            raise ValueError(f'need {self.channel_count} angles, got {len(angles)}')
        out: list[int] = []
        for ch, angle in enumerate(angles):
            if not math.isfinite(angle):
                raise ValueError(f'angle of channel {ch} is not finite: {angle}')
            if self.faults[ch]:
                out.append(ENCODER_FAULT_BIT)
                continue
            count = round(angle / (2.0 * math.pi) * 4096.0) + self.zero_offset_counts[ch]
            out.append(count % 4096)
        return out

    def produce(self, now_s: float, state: EncoderPhysicalState) -> bytes:
        """Frames due by ``now_s``: SET_PERIOD replies, heartbeats and ENCODERS frames."""

        def measure(t_s: float) -> tuple[int, bytes]:
            return FrameType.ENCODERS, encoders_payload(self.board_time_us(t_s), self.words(state))

        return self._produce(now_s, measure)


# ---- pty glue --------------------------------------------------------------------------------
S_contra = TypeVar('S_contra', contravariant=True)
S = TypeVar('S')


class ByteEmulator(Protocol[S_contra]):
    """What the binding needs from an emulator (GY-95T, sonar board, encoder board)."""

    def feed(self, host_bytes: bytes) -> None: ...

    def produce(self, now_s: float, state: S_contra) -> bytes: ...


class ByteDevice(Protocol):
    """What the binding needs from a pty device (``pty_device.PtyDevice``: ``read()`` returns
    b'' when nothing arrived, never blocks with its default timeout; optional ``is_plugged``,
    ``unplug()``, ``replug()``)."""

    def read(self) -> bytes: ...

    def write(self, data: bytes) -> object: ...


class EmulatorBinding(Generic[S]):
    """Thin glue: one emulator on one pty device.

    ``step(now_s, state)`` moves host bytes from the device into the emulator, then writes what
    the emulator produced. ``unplug``/``replug`` forward to the device; a replug also power-cycles
    the emulator (the USB device lost power), if it has ``power_cycle()``.
    """

    def __init__(self, device: ByteDevice, emulator: ByteEmulator[S]) -> None:
        self.device = device
        self.emulator = emulator
        self.bytes_in = 0
        self.bytes_out = 0

    def step(self, now_s: float, state: S) -> bytes:
        """One poll; returns the bytes handed to the device (before its fault injection).

        While the device reports ``is_plugged == False`` the emulator is unpowered: nothing is
        read or produced."""
        if not getattr(self.device, 'is_plugged', True):
            return b''
        host = self.device.read()
        if host:
            self.bytes_in += len(host)
            self.emulator.feed(host)
        out = self.emulator.produce(now_s, state)
        if out:
            self.device.write(out)
            self.bytes_out += len(out)
        return out

    def unplug(self) -> None:
        """Forward to ``device.unplug()``."""
        unplug = getattr(self.device, 'unplug', None)
        if unplug is not None:
            unplug()

    def replug(self) -> None:
        """Forward to ``device.replug()`` and power-cycle the emulator."""
        replug = getattr(self.device, 'replug', None)
        if replug is not None:
            replug()
        power_cycle = getattr(self.emulator, 'power_cycle', None)
        if power_cycle is not None:
            power_cycle()
