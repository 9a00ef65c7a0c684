"""Tests of the sensor-board emulators against test/vectors/board_frames.json.

The vectors were built with struct + binascii.crc_hqx; this file adds a third, table-driven CRC
and its own frame splitter, so the emulator's encoder is checked against independent code.
"""

from __future__ import annotations

import binascii
import json
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_mock_hardware.sensor_board_emulator import (
    EmulatorBinding,
    EncoderBoardEmulator,
    EncoderPhysicalState,
    FrameParser,
    FrameType,
    SonarBoardEmulator,
    SonarPhysicalState,
    crc16_ccitt_false,
    encode_frame,
    set_period_payload,
    speed_of_sound_m_s,
)
from contiro_model.rig import load_rig

VECTORS = json.loads(
    (Path(__file__).resolve().parents[1] / 'vectors' / 'board_frames.json').read_text()
)
RIG = load_rig()


def _table() -> list[int]:
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
        table.append(c)
    return table


TABLE = _table()


def crc_table(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


Frame = tuple[int, int, bytes, bool]


def frames_of(stream: bytes) -> list[Frame]:
    """Independent splitter for a clean emulator stream: (type, seq, payload, crc_ok)."""
    out = []
    i = 0
    while i < len(stream):
        assert stream[i : i + 2] == b'\xa5\x5a', f'no SYNC at {i}'
        n = stream[i + 2]
        body = stream[i + 2 : i + 5 + n]
        (crc,) = struct.unpack_from('<H', stream, i + 5 + n)
        out.append((body[1], body[2], body[3:], binascii.crc_hqx(body, 0xFFFF) == crc))
        i += 7 + n
    return out


def run(
    board: Any, state: Any, t_end_s: float, dt_s: float = 1e-3, t0_s: float = 0.0
) -> list[Frame]:
    frames: list[Frame] = []
    for k in range(round((t_end_s - t0_s) / dt_s)):
        frames += frames_of(board.produce(t0_s + k * dt_s, state))
    return frames


def of_type(frames: list[Frame], frame_type: int) -> list[Frame]:
    return [f for f in frames if f[0] == frame_type]


def sonar(**kwargs: Any) -> SonarBoardEmulator:
    kwargs.setdefault('noise_m', 0.0)
    return SonarBoardEmulator(RIG, **kwargs)


# ---- CRC and encoder vs vectors ------------------------------------------------------------
@pytest.mark.parametrize('vec', VECTORS['crc']['vectors'], ids=lambda v: v['crc'])
def test_crc_vectors(vec: dict[str, Any]) -> None:
    data = bytes.fromhex(vec['hex'])
    assert crc16_ccitt_false(data) == int(vec['crc'], 16)
    assert crc_table(data) == int(vec['crc'], 16)


def test_crc_check_value() -> None:
    assert crc16_ccitt_false(b'123456789') == 0x29B1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=80))
def test_crc_matches_independent_implementations(data: bytes) -> None:
    assert crc16_ccitt_false(data) == crc_table(data) == binascii.crc_hqx(data, 0xFFFF)


@pytest.mark.parametrize('vec', VECTORS['frames'], ids=lambda v: v['name'])
def test_encoder_matches_vectors(vec: dict[str, Any]) -> None:
    frame = encode_frame(vec['type'], vec['seq'], bytes.fromhex(vec['payload_hex']))
    assert frame == bytes.fromhex(vec['hex'])
    assert struct.unpack('<H', frame[-2:])[0] == int(vec['crc'], 16)
    assert frame[2] == vec['len']


@pytest.mark.parametrize('vec', VECTORS['frames'], ids=lambda v: v['name'])
def test_parser_decodes_vectors(vec: dict[str, Any]) -> None:
    assert FrameParser().feed(bytes.fromhex(vec['hex'])) == [
        (vec['type'], vec['seq'], bytes.fromhex(vec['payload_hex']))
    ]


@pytest.mark.parametrize('vec', VECTORS['invalid_frames'], ids=lambda v: v['name'])
def test_parser_drops_invalid_vectors(vec: dict[str, Any]) -> None:
    parser = FrameParser()
    assert parser.feed(bytes.fromhex(vec['hex'])) == []
    assert parser.dropped_frames >= 1


@pytest.mark.parametrize('vec', VECTORS['streams'], ids=lambda v: v['name'])
def test_parser_resyncs_on_streams(vec: dict[str, Any]) -> None:
    data = bytes.fromhex(vec['hex'])
    expected = [
        (f['type'], f['seq'], bytes.fromhex(f['payload_hex'])) for f in vec['expected_frames']
    ]
    assert FrameParser().feed(data) == expected
    parser = FrameParser()
    got = []
    for b in data:  # byte by byte
        got += parser.feed(bytes([b]))
    assert got == expected


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=64), st.binary(max_size=20))
def test_encode_parse_roundtrip(frame_type: int, seq: int, payload: bytes, junk: bytes) -> None:
    junk = junk.replace(b'\xa5', b'\x00')
    frame = encode_frame(frame_type, seq, payload)
    assert FrameParser().feed(junk + frame + junk) == [(frame_type, seq, payload)]
    assert len(frame) == 7 + len(payload)


def test_encode_frame_rejects_oversize_payload() -> None:
    with pytest.raises(ValueError, match='exceeds 64'):
        encode_frame(1, 0, bytes(65))


# ---- sonar board ---------------------------------------------------------------------------
def test_sonar_echo_time_and_temperature() -> None:
    board = sonar()
    state = SonarPhysicalState(distance_m=1.0, air_temperature_degc=20.0)
    frames = of_type(frames_of(board.produce(0.0, state)), FrameType.RANGE)
    assert len(frames) == 1
    t_us, echo_us, temp = struct.unpack('<IIh', frames[0][2])
    assert t_us == 0 and temp == 2000
    assert echo_us == round(2.0 / speed_of_sound_m_s(20.0) * 1e6)
    # host formula from the contract recovers the distance to < 0.2 mm (1 us quantisation)
    assert echo_us * 1e-6 * (331.3 + 0.606 * temp / 100) / 2 == pytest.approx(1.0, abs=2e-4)


def test_sonar_timeout_beyond_max_range_and_short_echo_below_min() -> None:
    board = sonar()
    for d, expect_zero in [(math.inf, True), (4.01, True), (50.0, True), (3.99, False)]:
        echo = board.echo_time_us(SonarPhysicalState(distance_m=d))
        assert (echo == 0) == expect_zero, d
    close = board.echo_time_us(SonarPhysicalState(distance_m=0.005))
    assert 0 < close < 0.02 * 2 / 343.0 * 1e6
    assert board.echo_time_us(SonarPhysicalState(distance_m=0.0)) == 1
    with pytest.raises(ValueError, match='distance_m'):
        board.echo_time_us(SonarPhysicalState(distance_m=float('nan')))


def test_sonar_no_thermometer() -> None:
    frames = frames_of(sonar(has_thermometer=False).produce(0.0, SonarPhysicalState(1.0)))
    (_t, _e, temp) = struct.unpack('<IIh', of_type(frames, FrameType.RANGE)[0][2])
    assert temp == 0x7FFF


def test_sonar_noise_statistics_seeded() -> None:
    board = SonarBoardEmulator(RIG, seed=5)
    c = speed_of_sound_m_s(20.0)
    d = np.array([board.echo_time_us(SonarPhysicalState(2.0)) * 1e-6 * c / 2 for _ in range(3000)])
    assert d.std() == pytest.approx(RIG.sonar_accuracy_m, rel=0.1)
    assert d.mean() == pytest.approx(2.0, abs=5 * RIG.sonar_accuracy_m / math.sqrt(len(d)) + 1e-4)
    a = SonarBoardEmulator(RIG, seed=1).produce(0.0, SonarPhysicalState(1.0))
    b = SonarBoardEmulator(RIG, seed=1).produce(0.0, SonarPhysicalState(1.0))
    c2 = SonarBoardEmulator(RIG, seed=2).produce(0.0, SonarPhysicalState(1.0))
    assert a == b != c2


def test_sonar_cycle_heartbeat_and_board_time() -> None:
    frames = run(sonar(), SonarPhysicalState(1.0), 6.0)
    ranges = of_type(frames, FrameType.RANGE)
    beats = of_type(frames, FrameType.HEARTBEAT)
    assert len(ranges) == 100  # 6 s / 60 ms
    assert len(beats) == 6  # t = 0..5 s
    times = [struct.unpack_from('<I', f[2])[0] for f in ranges]
    assert np.all(np.diff(times) == 60_000)
    for f in beats:
        t_us, kind, fw = struct.unpack('<IBB', f[2])
        assert kind == 1 and fw == 1 and t_us % 1_000_000 == 0
    seqs = [f[1] for f in frames]
    assert seqs == [k & 0xFF for k in range(len(frames))]
    assert all(f[3] for f in frames)


def test_seq_wraps_and_board_time_wraps() -> None:
    board = EncoderBoardEmulator(RIG, board_time_offset_us=0xFFFFFFFF - 1_000_000)
    frames = run(board, EncoderPhysicalState(), 3.0)
    seqs = [f[1] for f in frames]
    assert len(frames) > 256 and seqs == [k & 0xFF for k in range(len(frames))]
    times = [struct.unpack_from('<I', f[2])[0] for f in of_type(frames, FrameType.ENCODERS)]
    assert min(times) < 2_000_000  # wrapped past 2^32
    assert max(times) > 0xF0000000


def test_set_period_replies_with_heartbeat_and_clamps() -> None:
    board = sonar()
    run(board, SonarPhysicalState(1.0), 0.5)
    board.feed(b'\x00\x01' + encode_frame(FrameType.SET_PERIOD, 0, set_period_payload(100)))
    out = frames_of(board.produce(0.5, SonarPhysicalState(1.0)))
    assert out[0][0] == FrameType.HEARTBEAT
    assert board.period_ms == 100
    frames = run(board, SonarPhysicalState(1.0), 2.5, t0_s=0.5)
    assert len(of_type(frames, FrameType.RANGE)) == pytest.approx(20, abs=1)
    board.feed(encode_frame(FrameType.SET_PERIOD, 1, set_period_payload(30)))
    assert of_type(frames_of(board.produce(2.5, SonarPhysicalState(1.0))), FrameType.HEARTBEAT)
    assert board.period_ms == 60
    # bad CRC / wrong length: ignored, no reply
    bad = bytearray(encode_frame(FrameType.SET_PERIOD, 2, set_period_payload(200)))
    bad[-1] ^= 1
    board.feed(bytes(bad) + encode_frame(FrameType.SET_PERIOD, 3, b'\x01'))
    assert not of_type(frames_of(board.produce(2.5005, SonarPhysicalState(1.0))), 0x7F)
    assert board.period_ms == 60


# ---- encoder board -------------------------------------------------------------------------
def test_encoder_counts_rate_and_fault() -> None:
    board = EncoderBoardEmulator(RIG, zero_offset_counts=(0, 0, 0, 100))
    angles = (0.0, math.pi / 2, -2 * math.pi / 4096, 0.0)
    state = EncoderPhysicalState(angles)
    assert board.words(state) == [0, 1024, 4095, 100]
    frames = run(board, state, 2.0)
    enc = of_type(frames, FrameType.ENCODERS)
    assert len(enc) == 200  # 100 Hz
    assert len(of_type(frames, FrameType.HEARTBEAT)) == 2
    words = struct.unpack('<I4H', enc[-1][2])[1:]
    assert words == (0, 1024, 4095, 100)
    assert len(enc[-1][2]) == 4 + 2 * 4
    board.set_fault(2)
    frames = frames_of(board.produce(2.0, state))
    words = struct.unpack('<I4H', of_type(frames, FrameType.ENCODERS)[0][2])[1:]
    assert words[2] == 0x8000 and words[1] == 1024
    assert all(w & 0x7000 == 0 for w in words)
    with pytest.raises(ValueError, match='channel'):
        board.set_fault(4)
    with pytest.raises(ValueError, match='angles'):
        board.words(EncoderPhysicalState((0.0,)))


def test_encoder_heartbeat_kind() -> None:
    frames = frames_of(
        EncoderBoardEmulator(RIG, firmware_version=7).produce(0.0, EncoderPhysicalState())
    )
    beat = of_type(frames, FrameType.HEARTBEAT)[0]
    assert struct.unpack('<IBB', beat[2]) == (0, 2, 7)


# ---- fault hooks ---------------------------------------------------------------------------
def test_freeze_repeats_values_but_time_and_seq_advance() -> None:
    board = EncoderBoardEmulator(RIG)
    run(board, EncoderPhysicalState((0.1, 0.2, 0.3, 0.4)), 0.05)
    board.freeze()
    frames = run(board, EncoderPhysicalState((1.0, 1.0, 1.0, 1.0)), 0.15, t0_s=0.05)
    enc = of_type(frames, FrameType.ENCODERS)
    assert len({f[2][4:] for f in enc}) == 1
    assert enc[0][2][4:] == struct.pack(
        '<4H', *[round(a / (2 * math.pi) * 4096) for a in (0.1, 0.2, 0.3, 0.4)]
    )
    assert len({f[2][:4] for f in enc}) == len(enc)
    board.freeze(False)
    frames = run(board, EncoderPhysicalState((1.0, 1.0, 1.0, 1.0)), 0.2, t0_s=0.15)
    assert of_type(frames, FrameType.ENCODERS)[-1][2][4:] == struct.pack('<4H', *[652] * 4)


def test_dropout_stops_output_and_leaves_seq_gap() -> None:
    board = sonar()
    before = run(board, SonarPhysicalState(1.0), 0.3)
    board.dropout()
    assert run(board, SonarPhysicalState(1.0), 1.3, t0_s=0.3) == []
    board.feed(encode_frame(FrameType.SET_PERIOD, 0, set_period_payload(100)))  # ignored
    board.dropout(False)
    after = run(board, SonarPhysicalState(1.0), 1.5, t0_s=1.3)
    assert board.period_ms == 60
    assert after and (after[0][1] - before[-1][1]) % 256 > 1
    assert board.frames_lost > 0
    # hung board: SEQ does not advance
    board.dropout(advance_seq=False)
    assert run(board, SonarPhysicalState(1.0), 2.0, t0_s=1.5) == []
    board.dropout(False)
    resumed = run(board, SonarPhysicalState(1.0), 2.1, t0_s=2.0)
    assert resumed[0][1] == (after[-1][1] + 1) % 256


def test_corrupt_crc_next_k_frames() -> None:
    board = EncoderBoardEmulator(RIG)
    board.corrupt_crc(3)
    stream = b''.join(board.produce(k * 0.01, EncoderPhysicalState()) for k in range(6))
    flags = [f[3] for f in frames_of(stream)]
    assert flags[:3] == [False] * 3 and all(flags[3:]) and len(flags) == 7  # + 1 heartbeat
    assert len(FrameParser().feed(stream)) == len(flags) - 3


def test_power_cycle_restarts_seq_clock_and_period() -> None:
    board = sonar()
    board.feed(encode_frame(FrameType.SET_PERIOD, 0, set_period_payload(200)))
    run(board, SonarPhysicalState(1.0), 1.0)
    board.power_cycle()
    assert board.period_ms == 60
    frames = frames_of(board.produce(5.0, SonarPhysicalState(1.0)))
    assert frames[0][1] == 0 and struct.unpack_from('<I', frames[0][2])[0] == 0


# ---- binding -------------------------------------------------------------------------------
class FakeDevice:
    def __init__(self) -> None:
        self.inbox = b''
        self.written = b''
        self.plugged = True

    def read(self) -> bytes:
        data, self.inbox = self.inbox, b''
        return data

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def unplug(self) -> None:
        self.plugged = False

    def replug(self) -> None:
        self.plugged = True


def test_binding_moves_bytes_and_power_cycles_on_replug() -> None:
    dev = FakeDevice()
    board = sonar()
    binding = EmulatorBinding(dev, board)
    dev.inbox = encode_frame(FrameType.SET_PERIOD, 0, set_period_payload(120))
    out = binding.step(0.0, SonarPhysicalState(1.0))
    assert out and dev.written == out and binding.bytes_in == 9
    assert board.period_ms == 120
    binding.unplug()
    assert not dev.plugged
    binding.replug()
    assert dev.plugged and board.period_ms == 60


def test_binding_is_silent_while_unplugged() -> None:
    dev = FakeDevice()
    binding = EmulatorBinding(dev, EncoderBoardEmulator(RIG))
    dev.plugged = False
    dev.is_plugged = False  # type: ignore[attr-defined]
    assert binding.step(0.0, EncoderPhysicalState()) == b''
    assert dev.written == b''


def test_binding_on_real_pty(tmp_path: Path) -> None:
    import os
    import select
    import tty

    from contiro_mock_hardware.pty_device import PtyDevice

    with PtyDevice('encoders', tmp_path) as dev:
        board = EncoderBoardEmulator(RIG)
        binding = EmulatorBinding(dev, board)
        fd = os.open(tmp_path / 'encoders', os.O_RDWR | os.O_NOCTTY)
        try:
            tty.setraw(fd)
            os.write(fd, encode_frame(FrameType.SET_PERIOD, 0, set_period_payload(20)))
            got = b''
            for k in range(200):
                binding.step(k * 0.01, EncoderPhysicalState((0.0, 0.0, 0.0, math.pi)))
                while select.select([fd], [], [], 0.0)[0]:
                    got += os.read(fd, 4096)
                if binding.bytes_in and len(FrameParser().feed(got)) >= 5:
                    break
            while select.select([fd], [], [], 0.05)[0]:
                got += os.read(fd, 4096)
        finally:
            os.close(fd)
    frames = FrameParser().feed(got)
    assert binding.bytes_in == 9
    assert board.period_ms == 20
    enc = [f for f in frames if f[0] == FrameType.ENCODERS]
    assert enc and struct.unpack('<I4H', enc[-1][2])[1:] == (0, 0, 0, 2048)
