"""Tests for contiro_drivers.board_protocol (sensor-board framing, typed payloads, HC-SR04)."""

from __future__ import annotations

import binascii
import json
import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from contiro_drivers import board_protocol as bp

VECTORS = Path(__file__).resolve().parents[1] / 'vectors' / 'board_frames.json'


def _hex(s: str) -> bytes:
    return bytes.fromhex(s)


def _ref_crc(data: bytes) -> int:
    """Independent oracle: binascii.crc_hqx is CRC-16/XMODEM with a settable init."""
    return binascii.crc_hqx(data, 0xFFFF)


def _ref_frame(frame_type: int, seq: int, payload: bytes) -> bytes:
    body = bytes((len(payload), frame_type, seq)) + payload
    return b'\xa5\x5a' + body + struct.pack('<H', _ref_crc(body))


# --------------------------------------------------------------------------- CRC


def test_crc_check_value_hand_derived() -> None:
    assert bp.crc16_ccitt_false(b'123456789') == 0x29B1
    assert bp.crc16_ccitt_false(b'') == 0xFFFF
    # running CRC continues where it left off
    assert bp.crc16_ccitt_false(b'6789', init=bp.crc16_ccitt_false(b'12345')) == 0x29B1


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=80))
def test_crc_matches_independent_implementation(data: bytes) -> None:
    assert bp.crc16_ccitt_false(data) == _ref_crc(data)


def test_crc_vectors_from_json() -> None:
    doc = json.loads(VECTORS.read_text())
    assert doc['crc']['vectors'], 'no CRC vectors'
    for v in doc['crc']['vectors']:
        assert bp.crc16_ccitt_false(_hex(v['hex'])) == int(v['crc'], 16), v


# --------------------------------------------------------------------------- byte-exact vectors


def test_hand_derived_frame_bytes() -> None:
    # SET_PERIOD 100 ms, SEQ 0: body 02 81 00 64 00, CRC computed independently
    body = bytes((0x02, 0x81, 0x00, 0x64, 0x00))
    expected = b'\xa5\x5a' + body + _ref_crc(body).to_bytes(2, 'little')
    assert bp.encode_set_period(100, 0) == expected
    assert bp.encode_frame(0x7F, 3, b'') == b'\xa5\x5a\x00\x7f\x03' + _ref_crc(
        b'\x00\x7f\x03'
    ).to_bytes(2, 'little')


def test_json_frames_decode_exactly() -> None:
    doc = json.loads(VECTORS.read_text())
    seen: Counter[int] = Counter()
    for v in doc['frames']:
        raw = _hex(v['hex'])
        dec = bp.BoardFrameDecoder()
        frames = dec.feed(raw)
        assert len(frames) == 1, v['name']
        f = frames[0]
        assert (f.frame_type, f.seq, f.payload) == (v['type'], v['seq'], _hex(v['payload_hex']))
        assert dec.stats.frames_ok == 1
        assert dec.stats.crc_errors == dec.stats.length_errors == dec.stats.bytes_discarded == 0
        assert bp.encode_frame(f.frame_type, f.seq, f.payload) == raw
        d = v['decoded']
        seen[f.frame_type] += 1
        if f.frame_type == bp.TYPE_RANGE:
            r = bp.decode_range(f)
            assert r.board_time_us == d['board_time_us']
            assert r.echo_us == d['echo_high_time_us']
            assert r.temperature_c == (
                None
                if d['air_temperature_degc'] is None
                else pytest.approx(d['air_temperature_degc'])
            )
            comp = bp.echo_time_to_range_m(r.echo_us, r.temperature_c, True)
            unc = bp.echo_time_to_range_m(r.echo_us, r.temperature_c, False)
            for got, want in ((comp, d['range_m_compensated']), (unc, d['range_m_uncompensated'])):
                if want is None:
                    assert got is None
                else:
                    assert got == pytest.approx(want, rel=1e-9)
            if 'rep117_range' in d:
                mapped = bp.range_for_message(comp, 0.02, 4.0)
                assert mapped == (math.inf if d['rep117_range'] == 'inf' else -math.inf)
        elif f.frame_type == bp.TYPE_ENCODERS:
            e = bp.decode_encoders(f)
            assert e.board_time_us == d['board_time_us']
            assert list(e.counts) == d['counts']
            assert list(e.faults) == d['faults']
        elif f.frame_type == bp.TYPE_HEARTBEAT:
            h = bp.decode_heartbeat(f)
            assert (h.board_time_us, h.board_kind, h.firmware_version) == (
                d['board_time_us'],
                d['board_kind'],
                d['firmware_version'],
            )
        elif f.frame_type == bp.TYPE_SET_PERIOD:
            assert bp.encode_set_period(d['period_ms'], f.seq) == raw
    assert {bp.TYPE_RANGE, bp.TYPE_ENCODERS, bp.TYPE_HEARTBEAT, bp.TYPE_SET_PERIOD} <= set(seen)


def test_json_invalid_frames_rejected() -> None:
    doc = json.loads(VECTORS.read_text())
    assert doc['invalid_frames']
    good = _ref_frame(bp.TYPE_HEARTBEAT, 5, b'\x01\x02\x03\x04\x01\x07')
    for v in doc['invalid_frames']:
        dec = bp.BoardFrameDecoder()
        frames = dec.feed(_hex(v['hex']) + good)
        assert frames == [bp.Frame(bp.TYPE_HEARTBEAT, 5, b'\x01\x02\x03\x04\x01\x07')], v['name']
        assert dec.stats.crc_errors + dec.stats.length_errors >= 1


def test_json_streams() -> None:
    doc = json.loads(VECTORS.read_text())
    for v in doc['streams']:
        raw = _hex(v['hex'])
        expected = [
            bp.Frame(e['type'], e['seq'], _hex(e['payload_hex'])) for e in v['expected_frames']
        ]
        whole = bp.BoardFrameDecoder()
        assert whole.feed(raw) == expected, v['name']
        bytewise = bp.BoardFrameDecoder()
        got = [f for k in range(len(raw)) for f in bytewise.feed(raw[k : k + 1])]
        assert got == expected
        assert bytewise.stats == whole.stats
        if 'expected_lost_frames' in v:
            assert whole.stats.frames_lost == v['expected_lost_frames']


# --------------------------------------------------------------------------- unit behaviour


def test_partial_frames_are_kept_across_feeds() -> None:
    frame = _ref_frame(bp.TYPE_RANGE, 1, struct.pack('<IIh', 10, 2000, 2150))
    dec = bp.BoardFrameDecoder()
    assert dec.feed(frame[:4]) == []
    assert dec.pending_bytes == 4
    assert dec.feed(frame[4:-1]) == []
    out = dec.feed(frame[-1:])
    assert len(out) == 1
    r = bp.decode_range(out[0])
    assert (r.board_time_us, r.echo_us, r.temperature_c) == (10, 2000, 21.5)
    assert r.has_echo
    assert dec.pending_bytes == 0


def test_bad_len_does_not_swallow_following_frame() -> None:
    good = _ref_frame(bp.TYPE_HEARTBEAT, 9, bytes(6))
    dec = bp.BoardFrameDecoder()
    # LEN 64 claims the good frame's bytes: nothing can be decided until 71 bytes are there
    assert dec.feed(b'\xa5\x5a\x40\x01' + good) == []
    frames = dec.feed(bytes(80))
    assert frames == [bp.Frame(bp.TYPE_HEARTBEAT, 9, bytes(6))]
    assert dec.stats.crc_errors == 1


def test_sequence_gap_counting_with_wrap() -> None:
    dec = bp.BoardFrameDecoder()
    stream = b''.join(_ref_frame(0x7F, s, bytes(6)) for s in (254, 255, 0, 1, 4, 4))
    assert len(dec.feed(stream)) == 6
    # 1 -> 4 loses 2 and 4 -> 4 (a repeat) reads as 255 lost: both are gaps
    assert dec.stats.seq_gaps == 2
    assert dec.stats.frames_lost == 2 + 255
    dec.reset()
    assert dec.last_seq is None
    dec.feed(_ref_frame(0x7F, 100, bytes(6)))
    assert dec.stats.seq_gaps == 2
    dec.reset(clear_stats=True)
    assert dec.stats.as_dict() == dict.fromkeys(dec.stats.as_dict(), 0)


def test_typed_decoders_reject_wrong_type_and_length() -> None:
    with pytest.raises(bp.FrameDecodeError, match='TYPE'):
        bp.decode_range(bp.Frame(bp.TYPE_HEARTBEAT, 0, bytes(10)))
    with pytest.raises(bp.FrameDecodeError, match='10 bytes'):
        bp.decode_range(bp.Frame(bp.TYPE_RANGE, 0, bytes(9)))
    with pytest.raises(bp.FrameDecodeError, match='4 \\+ 2n'):
        bp.decode_encoders(bp.Frame(bp.TYPE_ENCODERS, 0, bytes(7)))
    with pytest.raises(bp.FrameDecodeError, match='reserved'):
        bp.decode_encoders(bp.Frame(bp.TYPE_ENCODERS, 0, bytes(4) + b'\x00\x10'))
    with pytest.raises(bp.FrameDecodeError, match='6 bytes'):
        bp.decode_heartbeat(bp.Frame(bp.TYPE_HEARTBEAT, 0, bytes(5)))
    assert issubclass(bp.FrameDecodeError, ValueError)


def test_encoder_payload_bits() -> None:
    payload = struct.pack('<IHHH', 77, 0x0FFF, 0x8000 | 0x0123, 0)
    e = bp.decode_encoders(bp.Frame(bp.TYPE_ENCODERS, 0, payload))
    assert e.counts == (4095, 0x123, 0)
    assert e.faults == (False, True, False)


def test_temperature_sentinel_and_negative() -> None:
    r = bp.decode_range(bp.Frame(bp.TYPE_RANGE, 0, struct.pack('<IIh', 0, 0, 0x7FFF)))
    assert r.temperature_c is None
    assert not r.has_echo
    r = bp.decode_range(bp.Frame(bp.TYPE_RANGE, 0, struct.pack('<IIh', 0, 1, -1234)))
    assert r.temperature_c == pytest.approx(-12.34)


def test_encode_validation() -> None:
    with pytest.raises(ValueError, match='payload length'):
        bp.encode_frame(1, 0, bytes(65))
    with pytest.raises(ValueError, match='seq'):
        bp.encode_frame(1, 256, b'')
    with pytest.raises(ValueError, match='period_ms'):
        bp.encode_set_period(59, min_period_ms=bp.SONAR_MIN_PERIOD_MS)
    with pytest.raises(ValueError, match='period_ms'):
        bp.encode_set_period(65536)
    assert bp.encode_set_period(60, 1, min_period_ms=bp.SONAR_MIN_PERIOD_MS) == _hex(
        'A5 5A 02 81 01 3C 00 CB 89'
    )


def test_speed_of_sound_and_range() -> None:
    assert bp.speed_of_sound_m_s(None) == 343.0
    assert bp.speed_of_sound_m_s(20.0) == pytest.approx(331.3 + 12.12)
    # 5831 us at 20 degC -> 5831e-6 * 343.42 / 2
    assert bp.echo_time_to_range_m(5831, 20.0, True) == pytest.approx(5831e-6 * 343.42 / 2)
    assert bp.echo_time_to_range_m(5831, 20.0, False) == pytest.approx(5831e-6 * 343.0 / 2)
    assert bp.echo_time_to_range_m(5831, None, True) == pytest.approx(5831e-6 * 343.0 / 2)
    assert bp.echo_time_to_range_m(0, 20.0, True) is None
    with pytest.raises(ValueError, match='echo_us'):
        bp.echo_time_to_range_m(-1, None, True)
    with pytest.raises(ValueError, match='temperature'):
        bp.echo_time_to_range_m(100, 300.0, True)
    assert bp.echo_time_to_range_m(100, 300.0, False) == pytest.approx(100e-6 * 343.0 / 2)


def test_range_for_message_rep117() -> None:
    assert bp.range_for_message(None, 0.02, 4.0) == math.inf
    assert bp.range_for_message(4.5, 0.02, 4.0) == math.inf
    assert bp.range_for_message(0.01, 0.02, 4.0) == -math.inf
    assert bp.range_for_message(1.25, 0.02, 4.0) == 1.25
    assert bp.range_for_message(4.0, 0.02, 4.0) == 4.0
    assert bp.range_for_message(0.02, 0.02, 4.0) == 0.02
    assert math.isnan(bp.range_for_message(math.nan, 0.02, 4.0))
    with pytest.raises(ValueError, match='min_m'):
        bp.range_for_message(1.0, 4.0, 0.02)


@settings(max_examples=150, deadline=None)
@given(
    frame_type=st.integers(0, 255),
    seq=st.integers(0, 255),
    payload=st.binary(max_size=64),
    split=st.integers(0, 71),
)
def test_encode_decode_round_trip(frame_type: int, seq: int, payload: bytes, split: int) -> None:
    raw = bp.encode_frame(frame_type, seq, payload)
    assert raw == _ref_frame(frame_type, seq, payload)
    dec = bp.BoardFrameDecoder()
    got = dec.feed(raw[:split]) + dec.feed(raw[split:])
    assert got == [bp.Frame(frame_type, seq, payload)]


# --------------------------------------------------------------------------- stream fuzzing

GUARANTEED = ('byte', 'burst', 'len_over', 'sync', 'lost')
WILD = ('truncate', 'len_change', 'multi', 'insert')


@dataclass
class Planted:
    stream: bytearray = field(default_factory=bytearray)
    valid: list[bp.Frame] = field(default_factory=list)
    kinds: Counter[str] = field(default_factory=Counter)
    n_frames: int = 0
    sync_intact: int = 0  # corrupted frames that still start with SYNC + a LEN byte
    leading_lost: int = 0  # frames lost before the first valid one (no SEQ reference yet)


def _random_frame(rng: np.random.Generator, seq: int) -> tuple[bp.Frame, bytes]:
    kind = int(rng.integers(4))
    if kind == 0:
        ftype, payload = bp.TYPE_RANGE, rng.bytes(10)
    elif kind == 1:
        n = int(rng.integers(0, 31))
        words = rng.integers(0, 4096, n) | (rng.integers(0, 2, n) << 15)
        payload = rng.bytes(4) + struct.pack(f'<{n}H', *words.tolist())
        ftype = bp.TYPE_ENCODERS
    elif kind == 2:
        ftype, payload = bp.TYPE_HEARTBEAT, rng.bytes(6)
    else:
        ftype, payload = int(rng.integers(256)), rng.bytes(int(rng.integers(0, 65)))
    return bp.Frame(ftype, seq, payload), _ref_frame(ftype, seq, payload)


def _corrupt(rng: np.random.Generator, raw: bytes, kind: str) -> bytes:
    b = bytearray(raw)
    n = len(b)
    if kind == 'byte':  # one byte in TYPE..CRC: always caught by the CRC
        b[int(rng.integers(3, n))] ^= int(rng.integers(1, 256))
    elif kind == 'burst':  # <= 16-bit burst inside TYPE..PAYLOAD: always caught
        k = int(rng.integers(3, n - 3))
        x = int(rng.integers(1, 1 << 16))
        b[k] ^= x & 0xFF
        b[k + 1] ^= x >> 8
    elif kind == 'len_over':
        b[2] = int(rng.integers(65, 256))
    elif kind == 'sync':
        b[int(rng.integers(0, 2))] ^= int(rng.integers(1, 256))
    elif kind == 'lost':
        return b''
    elif kind == 'truncate':
        return bytes(b[: int(rng.integers(1, n))])
    elif kind == 'len_change':
        b[2] = (b[2] + int(rng.integers(1, 65))) % 65
    elif kind == 'multi':
        for _ in range(int(rng.integers(2, 7))):
            b[int(rng.integers(0, n))] = int(rng.integers(256))
    elif kind == 'insert':
        k = int(rng.integers(2, n))
        b[k:k] = rng.bytes(int(rng.integers(1, 12)))
    return bytes(b)


def _plant(seed: int, n_frames: int, p_corrupt: float, kinds: tuple[str, ...]) -> Planted:
    rng = np.random.default_rng(seed)
    out = Planted()
    seq = int(rng.integers(256))
    for _ in range(n_frames):
        if rng.random() < 0.1:
            out.stream += rng.bytes(int(rng.integers(1, 24)))
            out.kinds['garbage'] += 1
        frame, raw = _random_frame(rng, seq)
        seq = (seq + 1) & 0xFF
        out.n_frames += 1
        if rng.random() < p_corrupt:
            kind = kinds[int(rng.integers(len(kinds)))]
            bad = _corrupt(rng, raw, kind)
            out.stream += bad
            out.kinds[kind] += 1
            out.sync_intact += len(bad) >= 3 and bad[:2] == bp.SYNC
            out.leading_lost += not out.valid
        else:
            out.stream += raw
            out.valid.append(frame)
    frame, raw = _random_frame(rng, seq)  # always end on a good frame
    out.stream += raw
    out.valid.append(frame)
    out.n_frames += 1
    out.stream += bytes(bp.MAX_FRAME_LEN)  # zero padding: every pending candidate resolves
    return out


def _feed_chunked(
    dec: bp.BoardFrameDecoder, data: bytes, rng: np.random.Generator, mean_chunk: int
) -> list[bp.Frame]:
    frames: list[bp.Frame] = []
    k = 0
    while k < len(data):
        step = int(rng.geometric(1.0 / mean_chunk))
        frames += dec.feed(data[k : k + step])
        k += step
    return frames


def _oracle(data: bytes) -> list[bp.Frame]:
    """Non-streaming reference: at each position try a frame, else move on by one byte."""
    frames = []
    p = 0
    while p + 2 < len(data):
        if data[p] == 0xA5 and data[p + 1] == 0x5A and data[p + 2] <= 64:
            end = p + data[p + 2] + 7
            if end <= len(data) and _ref_crc(data[p + 2 : end - 2]) == int.from_bytes(
                data[end - 2 : end], 'little'
            ):
                frames.append(bp.Frame(data[p + 3], data[p + 4], data[p + 5 : end - 2]))
                p = end
                continue
        p += 1
    return frames


def _check_typed(frames: list[bp.Frame]) -> None:
    decoders = {
        bp.TYPE_RANGE: bp.decode_range,
        bp.TYPE_ENCODERS: bp.decode_encoders,
        bp.TYPE_HEARTBEAT: bp.decode_heartbeat,
    }
    for f in frames:
        fn = decoders.get(f.frame_type)
        if fn is not None:
            try:
                fn(f)
            except bp.FrameDecodeError:
                pass


def _match(decoded: list[bp.Frame], valid: list[bp.Frame]) -> tuple[int, int]:
    """Greedy in-order match; returns (false_accepts, missing_valid)."""
    ptr = false = missing = 0
    index: dict[bp.Frame, list[int]] = {}
    for k, v in enumerate(valid):
        index.setdefault(v, []).append(k)
    for d in decoded:
        later = [k for k in index.get(d, []) if k >= ptr]
        if later:
            missing += later[0] - ptr
            ptr = later[0] + 1
        else:
            false += 1
    missing += len(valid) - ptr
    return false, missing


FUZZ_EXAMPLES = 130
FRAMES_PER_EXAMPLE = 400


def _run_fuzz(kinds: tuple[str, ...], exact: bool) -> Counter[str]:
    totals: Counter[str] = Counter()

    @settings(
        max_examples=FUZZ_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(
        seed=st.integers(0, 2**32 - 1),
        p_corrupt=st.sampled_from([0.05, 0.2, 0.5]),
        mean_chunk=st.sampled_from([1, 7, 64, 1000]),
    )
    def prop(seed: int, p_corrupt: float, mean_chunk: int) -> None:
        planted = _plant(seed, FRAMES_PER_EXAMPLE, p_corrupt, kinds)
        data = bytes(planted.stream)
        dec = bp.BoardFrameDecoder()
        got = _feed_chunked(dec, data, np.random.default_rng(seed + 1), mean_chunk)
        whole = bp.BoardFrameDecoder()
        assert whole.feed(data) == got  # chunking never changes the result
        assert whole.stats == dec.stats
        assert got == _oracle(data)
        st_ = dec.stats
        assert dec.pending_bytes == 0
        assert len(data) == sum(len(f.payload) + 7 for f in got) + st_.bytes_discarded
        assert st_.frames_ok == len(got)
        _check_typed(got)
        false, missing = _match(got, planted.valid)
        rejected_frames = sum(v for k, v in planted.kinds.items() if k not in ('garbage', 'lost'))
        # each corrupted frame that still starts with SYNC is counted as a CRC or LEN error,
        # unless a false accept (CRC collision) swallowed it
        assert st_.crc_errors + st_.length_errors >= planted.sync_intact - 11 * false
        if exact:
            # every corrupted frame rejected, every valid frame decoded, in order
            assert got == planted.valid
            assert st_.crc_errors >= planted.kinds['byte'] + planted.kinds['burst']
            assert st_.length_errors >= planted.kinds['len_over']
            lost = planted.n_frames - len(planted.valid) - planted.leading_lost
            assert st_.frames_lost == lost
        else:
            assert missing == 0 or false > 0
            assert missing <= 11 * false
        totals['frames'] += planted.n_frames
        totals['corrupted'] += rejected_frames + planted.kinds['lost']
        totals['false_accepts'] += false
        totals['bytes'] += len(data)

    prop()
    return totals


def test_fuzz_guaranteed_corruptions_all_rejected_next_frame_decoded() -> None:
    totals = _run_fuzz(GUARANTEED, exact=True)
    assert totals['frames'] >= FUZZ_EXAMPLES * FRAMES_PER_EXAMPLE
    assert totals['corrupted'] > 5000
    assert totals['false_accepts'] == 0


def test_fuzz_wild_truncation_and_random_damage() -> None:
    totals = _run_fuzz(GUARANTEED + WILD, exact=False)
    assert totals['frames'] >= FUZZ_EXAMPLES * FRAMES_PER_EXAMPLE
    # a 16-bit CRC lets ~1 in 65536 boundary errors through
    assert totals['false_accepts'] <= 3
