"""Tests for contiro_drivers.gy95t_protocol (GY-95T UART frames, commands, SI scaling)."""

from __future__ import annotations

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

from contiro_drivers import gy95t_protocol as gy

VECTORS = Path(__file__).resolve().parents[1] / 'vectors' / 'gy95t_frames.json'
Event = gy.Gy95tFrame | gy.CommandEcho


def _hex(s: str) -> bytes:
    return bytes.fromhex(s)


def _ref_frame(start: int, data: bytes) -> bytes:
    head = bytes((0xA4, 0x03, start, len(data))) + data
    return head + bytes((sum(head) % 256,))


# --------------------------------------------------------------------------- commands


def test_hand_derived_command_bytes_from_facts_table() -> None:
    assert gy.command(0x02, 0x02) == _hex('A4 06 02 02 AE')
    assert gy.command(0x03, 0x00) == _hex('A4 06 03 00 AD')
    assert gy.command(0x05, 0x57) == _hex('A4 06 05 57 06')
    assert _hex('A4 06 02 02 AE') == gy.CMD_RATE_100HZ
    assert _hex('A4 06 03 00 AD') == gy.CMD_CONTINUOUS_OUTPUT
    assert _hex('A4 06 03 01 AE') == gy.CMD_QUERY_MODE
    assert _hex('A4 06 07 80 31') == gy.CMD_MOUNT_HORIZONTAL
    assert _hex('A4 06 05 57 06') == gy.CMD_CALIBRATE_ACCEL_GYRO
    assert _hex('A4 06 05 55 04') == gy.CMD_SAVE
    assert _hex('A4 06 05 AA 59') == gy.CMD_FACTORY_RESET
    assert [
        _hex('A4 06 02 00 AC'),
        _hex('A4 06 02 01 AD'),
        _hex('A4 06 02 03 AF'),
    ] == [gy.CMD_RATE_10HZ, gy.CMD_RATE_50HZ, gy.CMD_RATE_200HZ]
    assert gy.mode_command(gy.ModeConfig(True, 3, 3, 0)) == _hex('A4 06 07 8F 40')
    with pytest.raises(ValueError, match='rate_hz'):
        gy.rate_command(20)
    with pytest.raises(ValueError, match='reg'):
        gy.command(256, 0)


def test_json_commands_and_echoes() -> None:
    doc = json.loads(VECTORS.read_text())
    assert doc['commands']
    for v in doc['commands']:
        cmd = gy.command(v['reg'], v['value'])
        assert cmd == _hex(v['hex']), v['name']
        parser = gy.Gy95tParser()
        events = parser.feed(_hex(v['echo_hex']))
        assert len(events) == 1
        echo = events[0]
        assert isinstance(echo, gy.CommandEcho)
        assert echo.to_bytes() == _hex(v['echo_hex'])
        assert gy.is_echo_of(echo, cmd), v['name']
    assert not gy.is_echo_of(gy.CommandEcho(0x05, 0x00), gy.CMD_SAVE)
    assert gy.is_echo_of(gy.CommandEcho(0x05, 0x00), gy.CMD_FACTORY_RESET)


def test_json_query_requests() -> None:
    doc = json.loads(VECTORS.read_text())
    for v in doc.get('query_requests', []):
        assert gy.query_request(v['start_reg'], v['reg_count']) == _hex(v['hex'])
    assert gy.query_request() == _hex('A4 03 08 23 D2')
    with pytest.raises(ValueError, match='window'):
        gy.query_request(0x2B, 2)


def test_echo_with_trailing_sum_is_swallowed() -> None:
    p = gy.Gy95tParser()
    frame = _ref_frame(0x08, bytes(27))
    events = p.feed(gy.CMD_RATE_100HZ + frame)
    assert events == [gy.CommandEcho(2, 2), gy.Gy95tFrame(0x08, bytes(27))]
    assert p.stats.echo_sum_bytes == 1
    assert p.stats.bytes_discarded == 0


def test_echo_value_a4_ambiguity() -> None:
    frame = _ref_frame(0x08, bytes(27))
    p = gy.Gy95tParser()
    # "A4 06 07" + a frame: the 0xA4 is the frame's header, not the echo's value
    assert p.feed(b'\xa4\x06\x07' + frame) == [gy.Gy95tFrame(0x08, bytes(27))]
    assert p.stats.echoes == 0
    p = gy.Gy95tParser()
    assert p.feed(b'\xa4\x06\x07\xa4\x00') == [gy.CommandEcho(7, 0xA4)]


# --------------------------------------------------------------------------- frames


def test_hand_derived_zero_frames() -> None:
    # header sum A4+03+08+1B = 0xCA, +0x23-0x1B for the 40-byte form = 0xD2
    short = _hex('A4 03 08 1B') + bytes(27) + b'\xca'
    long = _hex('A4 03 08 23') + bytes(35) + b'\xd2'
    assert len(short) == gy.FRAME_LEN_SHORT
    assert len(long) == gy.FRAME_LEN_LONG
    p = gy.Gy95tParser()
    events = p.feed(short + long)
    assert events == [gy.Gy95tFrame(8, bytes(27)), gy.Gy95tFrame(8, bytes(35))]
    assert isinstance(events[0], gy.Gy95tFrame) and isinstance(events[1], gy.Gy95tFrame)
    s = gy.decode_sample(events[1], 0x80)
    assert s.accel_m_s2 == (0.0, 0.0, 0.0)
    assert s.quaternion_norm == 0.0
    assert not s.quaternion_valid
    assert gy.decode_sample(events[0], 0x80).quaternion_wxyz is None


def test_json_data_frames_decode() -> None:
    doc = json.loads(VECTORS.read_text())
    assert doc['data_frames']
    for v in doc['data_frames']:
        raw = _hex(v['hex'])
        assert len(raw) == v['frame_bytes']
        p = gy.Gy95tParser()
        events = p.feed(raw)
        assert len(events) == 1, v['name']
        f = events[0]
        assert isinstance(f, gy.Gy95tFrame)
        assert f.to_bytes() == raw
        mode = gy.ModeConfig.from_byte(v['range_reg'])
        assert (mode.accel_range_idx, mode.gyro_range_idx, mode.mag_range_idx) == (
            v['accel_range_index'],
            v['gyro_range_index'],
            v['mag_range_index'],
        )
        s = gy.decode_sample(f, v['range_reg'])
        d = v['decoded']
        assert s.accel_m_s2 == pytest.approx(d['accel_m_s2'], abs=1e-12)
        assert s.gyro_rad_s == pytest.approx(d['gyro_rad_s'], abs=1e-12)
        assert s.euler_rad == pytest.approx([math.radians(x) for x in d['euler_deg']], abs=1e-12)
        assert s.mag_cal_level == d['mag_cal_level']
        assert s.temperature_c == pytest.approx(d['temperature_degc'])
        assert list(s.mag_raw or ()) == v['raw']['mag']
        if d['quaternion_wxyz'] is None:
            assert s.quaternion_wxyz is None
        else:
            assert s.quaternion_valid
            assert s.quaternion_wxyz == pytest.approx(d['quaternion_wxyz'], abs=1e-12)


def test_json_invalid_frame_rejected_then_next_decoded() -> None:
    doc = json.loads(VECTORS.read_text())
    good = _hex(doc['data_frames'][0]['hex'])
    for v in doc['invalid_frames']:
        p = gy.Gy95tParser()
        events = p.feed(_hex(v['hex']) + good)
        assert events == [gy.Gy95tFrame(8, good[4:-1])], v['name']
        assert p.stats.checksum_errors == 1


def test_scaling_table_from_json() -> None:
    doc = json.loads(VECTORS.read_text())
    for v in doc['scaling']:
        if v['field'] == 'accel':
            got = gy.accel_raw_to_m_s2(v['raw'], v['range_index'])
            assert got == pytest.approx(v['g'] * gy.STANDARD_GRAVITY_M_S2, rel=1e-12)
        elif v['field'] == 'gyro':
            got = gy.gyro_raw_to_rad_s(v['raw'], v['range_index'])
            assert got == pytest.approx(math.radians(v['deg_s']), rel=1e-12)


def test_layout_rules() -> None:
    p = gy.Gy95tParser()
    # start 0x2C and start+n > 0x2C are rejected without waiting for data
    assert p.feed(_hex('A4 03 2C 01')) == []
    assert p.feed(_hex('A4 03 20 0D')) == []
    assert p.feed(_hex('A4 03 08 00')) == []
    assert p.stats.length_errors == 3
    # start+n == 0x2C (the last register) is fine
    assert p.feed(_ref_frame(0x2B, b'\x07')) == [gy.Gy95tFrame(0x2B, b'\x07')]
    assert p.feed(_ref_frame(0x00, bytes(0x2C))) == [gy.Gy95tFrame(0x00, bytes(0x2C))]


def test_mode_byte_round_trip_and_scales() -> None:
    for b in range(256):
        if b & 0x40:
            continue
        assert gy.ModeConfig.from_byte(b).to_byte() == b
    m = gy.ModeConfig.from_byte(0x8B)
    assert (m.horizontal, m.gyro_range_idx, m.accel_range_idx) == (True, 3, 2)
    assert m.accel_full_scale_g == 8.0
    assert m.gyro_full_scale_deg_s == 2000.0
    with pytest.raises(ValueError, match='gyro_range_idx'):
        gy.ModeConfig(gyro_range_idx=4)


def test_scaling_hand_values() -> None:
    assert gy.accel_raw_to_m_s2(16384, 0) == pytest.approx(9.80665)
    assert gy.accel_raw_to_m_s2(2048, 3) == pytest.approx(9.80665)
    assert gy.gyro_raw_to_rad_s(-32768, 0) == pytest.approx(-math.radians(250.0))
    assert gy.gyro_raw_to_rad_s(32768, 3) == pytest.approx(math.radians(2000.0))


def test_quaternion_normalisation_and_flag() -> None:
    def frame(q: tuple[int, int, int, int]) -> gy.Gy95tFrame:
        return gy.Gy95tFrame(gy.REG_QUATERNION, struct.pack('<4h', *q))

    s = gy.decode_sample(frame((10200, 0, 0, 0)), 0)
    assert s.quaternion_valid
    assert s.quaternion_wxyz == pytest.approx((1.0, 0.0, 0.0, 0.0))
    assert s.quaternion_norm == pytest.approx(1.02)
    s = gy.decode_sample(frame((7000, 0, 0, 0)), 0)
    assert not s.quaternion_valid
    assert s.quaternion_wxyz == pytest.approx((0.7, 0.0, 0.0, 0.0))
    assert gy.decode_sample(frame((7000, 0, 0, 0)), 0, quaternion_tolerance=0.31).quaternion_valid
    assert s.accel_m_s2 is None and s.temperature_c is None


def test_mode_from_frame_or_error() -> None:
    data = bytearray(0x2B - 0x07)
    data[0] = 0x8F  # reg 0x07: accel idx 3, gyro idx 3
    data[1:3] = struct.pack('<h', 2048)  # accel x = 1 g at +-16 g
    f = gy.Gy95tFrame(0x07, bytes(data))
    s = gy.decode_sample(f)
    assert s.accel_m_s2 is not None
    assert s.accel_m_s2[0] == pytest.approx(9.80665)
    with pytest.raises(ValueError, match='0x07'):
        gy.decode_sample(gy.Gy95tFrame(0x08, bytes(27)))
    assert f.register(0x07) == 0x8F
    with pytest.raises(KeyError):
        f.register(0x06)


@settings(max_examples=150, deadline=None)
@given(
    start=st.integers(0, 0x2B),
    data=st.binary(min_size=1, max_size=0x2C),
    split=st.integers(0, 50),
)
def test_frame_round_trip(start: int, data: bytes, split: int) -> None:
    data = data[: 0x2C - start]
    raw = _ref_frame(start, data)
    assert gy.Gy95tFrame(start, data).to_bytes() == raw
    p = gy.Gy95tParser()
    events = p.feed(raw[:split]) + p.feed(raw[split:])
    assert events == [gy.Gy95tFrame(start, data)]
    assert isinstance(events[0], gy.Gy95tFrame)
    gy.decode_sample(events[0], 0x80)  # never raises for a valid frame with a given mode


# --------------------------------------------------------------------------- stream fuzzing

GUARANTEED = ('data_byte', 'layout', 'header')
WILD = ('truncate', 'n_change', 'multi', 'insert')


@dataclass
class Planted:
    stream: bytearray = field(default_factory=bytearray)
    events: list[Event] = field(default_factory=list)
    kinds: Counter[str] = field(default_factory=Counter)
    n_frames: int = 0
    header_intact: int = 0


def _random_frame(rng: np.random.Generator) -> gy.Gy95tFrame:
    r = rng.random()
    if r < 0.3:
        start, n = 0x08, 27
    elif r < 0.6:
        start, n = 0x08, 35
    else:
        start = int(rng.integers(0, 0x2C))
        n = int(rng.integers(1, 0x2C - start + 1))
    return gy.Gy95tFrame(start, rng.bytes(n))


def _corrupt(rng: np.random.Generator, raw: bytes, kind: str) -> bytes:
    b = bytearray(raw)
    n = len(b)
    if kind == 'data_byte':  # one data or SUM byte: the 8-bit sum always catches it
        k = int(rng.integers(4, n))
        b[k] = (b[k] + int(rng.integers(1, 256))) % 256
    elif kind == 'layout':
        r = int(rng.integers(3))
        if r == 0:
            b[2] = int(rng.integers(0x2C, 256))
        elif r == 1:
            b[3] = 0
        else:
            b[3] = int(rng.integers(0x2C - b[2] + 1, 256))
    elif kind == 'header':
        if rng.random() < 0.5:
            b[0] ^= int(rng.integers(1, 256))
        else:
            b[1] = int(rng.choice([v for v in range(256) if v not in (3, 6)]))
    elif kind == 'truncate':
        return bytes(b[: int(rng.integers(1, n))])
    elif kind == 'n_change':  # another (valid) length; unchanged only if there is no other
        choices = [v for v in range(1, 0x2C - b[2] + 1) if v != b[3]] or [0]
        b[3] = int(rng.choice(choices))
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
    for _ in range(n_frames):
        r = rng.random()
        if r < 0.08:
            out.stream += rng.bytes(int(rng.integers(1, 24)))
            out.kinds['garbage'] += 1
        elif r < 0.12:
            value = int(rng.choice([v for v in range(256) if v != 0xA4]))
            echo = gy.CommandEcho(int(rng.integers(0, 8)), value)
            out.stream += echo.to_bytes()
            if rng.random() < 0.5:
                out.stream += bytes((sum(echo.to_bytes()) % 256,))
            out.events.append(echo)
        frame = _random_frame(rng)
        raw = frame.to_bytes()
        out.n_frames += 1
        if rng.random() < p_corrupt:
            kind = kinds[int(rng.integers(len(kinds)))]
            bad = _corrupt(rng, raw, kind)
            out.stream += bad
            out.kinds[kind] += 1
            out.header_intact += len(bad) >= 4 and bad[:2] == b'\xa4\x03'
        else:
            out.stream += raw
            out.events.append(frame)
    frame = _random_frame(rng)
    out.stream += frame.to_bytes()
    out.events.append(frame)
    out.n_frames += 1
    out.stream += bytes(50)  # zero padding: every pending candidate resolves
    return out


def _oracle(data: bytes) -> list[Event]:
    """Non-streaming reference of the documented parsing rules."""
    out: list[Event] = []
    p = 0
    echo_sum: int | None = None
    while p < len(data):
        if echo_sum is not None:
            if data[p] == echo_sum:
                p += 1
            echo_sum = None
            continue
        w = data[p : p + 5]
        if len(w) >= 4 and w[0] == 0xA4 and w[1] == 0x03:
            start, n = w[2], w[3]
            if start < 0x2C and 1 <= n <= 0x2C - start and p + n + 5 <= len(data):
                frame = data[p : p + n + 5]
                if sum(frame[:-1]) % 256 == frame[-1]:
                    out.append(gy.Gy95tFrame(start, frame[4:-1]))
                    p += n + 5
                    continue
        elif (
            len(w) >= 4
            and w[0] == 0xA4
            and w[1] == 0x06
            and w[2] < 8
            and (w[3] != 0xA4 or (len(w) == 5 and w[4] not in (3, 6)))
        ):
            out.append(gy.CommandEcho(w[2], w[3]))
            s = sum(w[:4]) % 256
            echo_sum = None if s == 0xA4 else s
            p += 4
            continue
        p += 1
    return out


def _feed_chunked(
    p: gy.Gy95tParser, data: bytes, rng: np.random.Generator, mean_chunk: int
) -> list[Event]:
    events: list[Event] = []
    k = 0
    while k < len(data):
        step = int(rng.geometric(1.0 / mean_chunk))
        events += p.feed(data[k : k + step])
        k += step
    return events


def _event_len(e: Event) -> int:
    return 4 if isinstance(e, gy.CommandEcho) else len(e.data) + 5


def _match(decoded: list[Event], planted: list[Event]) -> tuple[int, int]:
    """Greedy in-order match of frames (echoes ignored); returns (false_accepts, missing)."""
    got = [e for e in decoded if isinstance(e, gy.Gy95tFrame)]
    want = [e for e in planted if isinstance(e, gy.Gy95tFrame)]
    index: dict[gy.Gy95tFrame, list[int]] = {}
    for k, v in enumerate(want):
        index.setdefault(v, []).append(k)
    ptr = false = missing = 0
    for d in got:
        later = [k for k in index.get(d, []) if k >= ptr]
        if later:
            missing += later[0] - ptr
            ptr = later[0] + 1
        else:
            false += 1
    return false, missing + len(want) - ptr


def _is_subsequence(small: list[Event], big: list[Event]) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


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
        parser = gy.Gy95tParser()
        got = _feed_chunked(parser, data, np.random.default_rng(seed + 1), mean_chunk)
        whole = gy.Gy95tParser()
        assert whole.feed(data) == got  # chunking never changes the result
        assert whole.stats == parser.stats
        assert got == _oracle(data)
        s = parser.stats
        assert parser.pending_bytes == 0
        assert len(data) == (
            sum(_event_len(e) for e in got) + parser.stats.echo_sum_bytes + s.bytes_discarded
        )
        assert s.frames_ok + s.echoes == len(got)
        for e in got:
            if isinstance(e, gy.Gy95tFrame):
                gy.decode_sample(e, int(seed % 256) & 0xBF)
        false, missing = _match(got, planted.events)
        # each corrupted frame still starting with "A4 03" is counted as a SUM or layout error,
        # unless a false accept (8-bit SUM collision) swallowed it
        assert s.checksum_errors + s.length_errors >= planted.header_intact - 9 * false
        if exact:
            frames = [e for e in got if isinstance(e, gy.Gy95tFrame)]
            assert frames == [e for e in planted.events if isinstance(e, gy.Gy95tFrame)]
            assert _is_subsequence(planted.events, got)
            assert s.checksum_errors >= planted.kinds['data_byte']
            assert s.length_errors >= planted.kinds['layout']
        else:
            assert missing == 0 or false > 0
            assert missing <= 9 * false
        totals['frames'] += planted.n_frames
        totals['corrupted'] += sum(v for k, v in planted.kinds.items() if k != 'garbage')
        totals['false_accepts'] += false
        totals['extra_echoes'] += s.echoes - sum(
            isinstance(e, gy.CommandEcho) for e in planted.events
        )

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
    # an 8-bit SUM lets roughly 1 in 256 boundary errors through; far fewer than corruptions
    assert totals['false_accepts'] < totals['corrupted'] / 100
