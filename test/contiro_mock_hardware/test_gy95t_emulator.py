"""Tests of the GY-95T emulator against the hand-derived vectors in test/vectors/gy95t_frames.json.

The decoding here is written from the facts file (hardware-facts.md section 2), not from the
emulator, so both sides are checked against one shared reading of the facts.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_mock_hardware.gy95t_emulator import (
    Gy95tConfig,
    Gy95tEmulator,
    Gy95tRawSample,
    ImuPhysicalState,
    command_bytes,
    query_bytes,
    range_register,
)
from contiro_model.rig import load_rig

VECTORS = json.loads(
    (Path(__file__).resolve().parents[1] / 'vectors' / 'gy95t_frames.json').read_text()
)
RIG = load_rig()
G = 9.80665
REST = ImuPhysicalState()


def quiet(**kwargs: Any) -> Gy95tEmulator:
    """A noise-free emulator (calibration instantaneous)."""
    kwargs.setdefault('accel_noise_m_s2', 0.0)
    kwargs.setdefault('gyro_noise_rad_s', 0.0)
    kwargs.setdefault('calibration_duration_s', 0.0)
    return Gy95tEmulator(RIG, **kwargs)


def split_frames(stream: bytes) -> tuple[list[bytes], list[bytes]]:
    """Independent test-side parser: (data frames A4 03 .., 4-byte echoes A4 06 ..)."""
    frames: list[bytes] = []
    echoes: list[bytes] = []
    i = 0
    while i < len(stream):
        assert stream[i] == 0xA4, f'unexpected byte 0x{stream[i]:02X} at {i}'
        if stream[i + 1] == 0x06:
            echoes.append(stream[i : i + 4])
            i += 4
            continue
        assert stream[i + 1] == 0x03
        n = stream[i + 3]
        frame = stream[i : i + 5 + n]
        assert sum(frame[:-1]) % 256 == frame[-1], 'bad SUM'
        frames.append(frame)
        i += 5 + n
    return frames, echoes


def decode(frame: bytes, range_reg: int) -> dict[str, Any]:
    """Facts section 2.4 scaling of a 0x08-based frame."""
    acc_idx, gyro_idx = (range_reg >> 2) & 3, range_reg & 3
    acc = struct.unpack_from('<3h', frame, 4)
    gyro = struct.unpack_from('<3h', frame, 10)
    euler = struct.unpack_from('<3h', frame, 16)
    (temp,) = struct.unpack_from('<h', frame, 23)
    out: dict[str, Any] = {
        'accel_m_s2': np.array(acc) * 2 ** (acc_idx + 1) / 32768 * G,
        'gyro_rad_s': np.radians(np.array(gyro) * (500 / 65536) * 2**gyro_idx),
        'euler_deg': np.array(euler) / 100,
        'temperature_degc': temp / 100,
        'raw_accel': acc,
        'raw_gyro': gyro,
    }
    if len(frame) == 40:
        out['quaternion'] = np.array(struct.unpack_from('<4h', frame, 31)) / 10000
    return out


# ---- vectors -------------------------------------------------------------------------------
@pytest.mark.parametrize('vec', VECTORS['commands'], ids=lambda v: v['name'])
def test_command_bytes_match_vectors(vec: dict[str, Any]) -> None:
    assert command_bytes(vec['reg'], vec['value']) == bytes.fromhex(vec['hex'])


@pytest.mark.parametrize('vec', VECTORS['query_requests'], ids=lambda v: v['name'])
def test_query_bytes_match_vectors(vec: dict[str, Any]) -> None:
    assert query_bytes(vec['start_reg'], vec['reg_count']) == bytes.fromhex(vec['hex'])


@pytest.mark.parametrize('vec', VECTORS['data_frames'], ids=lambda v: v['name'])
def test_raw_sample_encodes_vector_frames(vec: dict[str, Any]) -> None:
    raw = vec['raw']
    quat = raw['quaternion'] if raw['quaternion'] is not None else [0, 0, 0, 0]
    sample = Gy95tRawSample(
        accel=tuple(raw['accel']),
        gyro=tuple(raw['gyro']),
        euler=tuple(raw['euler']),
        mag_cal_level=raw['mag_cal_level'],
        temperature=raw['temperature'],
        mag=tuple(raw['mag']),
        quaternion=tuple(quat),
    )
    frame = sample.frame(vec['frame_bytes'])
    assert frame == bytes.fromhex(vec['hex'])
    assert len(frame) == vec['frame_bytes']
    dec = decode(frame, vec['range_reg'])
    np.testing.assert_allclose(dec['accel_m_s2'], vec['decoded']['accel_m_s2'])
    np.testing.assert_allclose(dec['gyro_rad_s'], vec['decoded']['gyro_rad_s'])
    np.testing.assert_allclose(dec['euler_deg'], vec['decoded']['euler_deg'])
    assert dec['temperature_degc'] == pytest.approx(vec['decoded']['temperature_degc'])


@pytest.mark.parametrize('vec', VECTORS['data_frames'], ids=lambda v: v['name'])
def test_emulator_produces_vector_frame_from_physical_state(vec: dict[str, Any]) -> None:
    """Feed the decoded physical values back in: the emulator must emit the vector bytes."""
    dec = vec['decoded']
    raw = vec['raw']
    cfg = Gy95tConfig(range_reg=vec['range_reg'], frame_bytes=vec['frame_bytes'])
    emu = quiet(config=cfg, mag_cal_level=raw['mag_cal_level'])
    got = emu.sample(
        ImuPhysicalState(
            specific_force_m_s2=dec['accel_m_s2'],
            angular_rate_rad_s=dec['gyro_rad_s'],
            temperature_degc=dec['temperature_degc'],
        )
    )
    assert got.accel == tuple(raw['accel'])
    assert got.gyro == tuple(raw['gyro'])
    assert got.temperature == raw['temperature']


def test_scaling_table() -> None:
    for row in VECTORS['scaling']:
        idx = row['range_index']
        if row['field'] == 'accel':
            reg = range_register(accel_index=idx, gyro_index=0)
            emu = quiet(config=Gy95tConfig(range_reg=reg))
            s = emu.sample(ImuPhysicalState(specific_force_m_s2=(row['g'] * G, 0.0, 0.0)))
            assert s.accel[0] == row['raw'], row
        else:
            reg = range_register(accel_index=0, gyro_index=idx)
            emu = quiet(config=Gy95tConfig(range_reg=reg))
            rate = math.radians(row['deg_s'])
            s = emu.sample(ImuPhysicalState(angular_rate_rad_s=(0.0, 0.0, rate)))
            assert s.gyro[2] == row['raw'], row


# ---- commands ------------------------------------------------------------------------------
@pytest.mark.parametrize('vec', VECTORS['commands'], ids=lambda v: v['name'])
def test_commands_are_echoed(vec: dict[str, Any]) -> None:
    emu = quiet()
    emu.feed(bytes.fromhex(vec['hex']))
    out = emu.produce(0.0, REST)
    _frames, echoes = split_frames(out)
    assert echoes == [bytes.fromhex(vec['echo_hex'])]
    assert out.startswith(bytes.fromhex(vec['echo_hex']))


def test_bad_sum_and_garbage_are_not_echoed_and_parser_resyncs() -> None:
    emu = quiet()
    good = command_bytes(0x02, 0x01)
    bad = bytearray(command_bytes(0x02, 0x03))
    bad[-1] ^= 0x10
    stream = b'\x00\xa4\xa4\x06' + bytes(bad) + good
    for b in stream:  # byte by byte, as a slow UART would deliver
        emu.feed(bytes([b]))
    _frames, echoes = split_frames(emu.produce(0.0, REST))
    assert echoes == [good[:4]]
    assert emu.rate_hz == 50.0
    assert emu.rejected_bytes > 0


def test_invalid_values_are_ignored_without_echo() -> None:
    emu = quiet()
    emu.feed(command_bytes(0x02, 0x07) + command_bytes(0x03, 0x05) + command_bytes(0x07, 0x40))
    _frames, echoes = split_frames(emu.produce(0.0, REST))
    assert echoes == []
    assert emu.rate_hz == 100.0
    assert emu.output_mode == 0


@pytest.mark.parametrize(('code', 'rate_hz'), [(0, 10.0), (1, 50.0), (2, 100.0), (3, 200.0)])
def test_rates_honoured(code: int, rate_hz: float) -> None:
    emu = quiet()
    emu.feed(command_bytes(0x02, code))
    count = 0
    for k in range(2000):  # 2 s polled at 1 kHz
        frames, _ = split_frames(emu.produce(k * 1e-3, REST))
        count += len(frames)
    assert count == pytest.approx(2 * rate_hz, abs=1)
    assert emu.rate_hz == rate_hz


def test_burst_is_capped_after_a_long_gap() -> None:
    emu = quiet(max_burst_frames=5)
    emu.produce(0.0, REST)
    frames, _ = split_frames(emu.produce(10.0, REST))
    assert len(frames) == 5
    frames, _ = split_frames(emu.produce(10.005, REST))
    assert len(frames) == 0  # schedule restarted at 10.0 + 1 period


def test_query_mode_answers_only_queries() -> None:
    emu = quiet()
    emu.feed(bytes.fromhex('A4 06 03 01 AE'))
    _f, echoes = split_frames(emu.produce(0.0, REST))
    assert echoes == [bytes.fromhex('A4 06 03 01')]
    assert all(emu.produce(0.01 * k, REST) == b'' for k in range(1, 100))
    emu.feed(query_bytes(0x08, 0x23))
    frames, _ = split_frames(emu.produce(1.0, REST))
    assert len(frames) == 1 and len(frames[0]) == 40
    emu.feed(query_bytes(0x08, 0x1B) + query_bytes(0x14, 6))
    frames, _ = split_frames(emu.produce(1.1, REST))
    assert [len(f) for f in frames] == [32, 11]
    assert frames[1][2:4] == bytes((0x14, 6))
    # back to continuous output
    emu.feed(bytes.fromhex('A4 06 03 00 AD'))
    frames, echoes = split_frames(emu.produce(1.2, REST))
    assert echoes == [bytes.fromhex('A4 06 03 00')] and len(frames) == 1


def test_query_past_register_end_is_ignored() -> None:
    emu = quiet(config=Gy95tConfig(output_mode=1))
    emu.feed(bytes((0xA4, 0x03, 0x20, 0x10, (0xA4 + 0x03 + 0x20 + 0x10) & 0xFF)))
    assert emu.produce(0.0, REST) == b''


def test_range_register_changes_scaling() -> None:
    emu = quiet()
    state = ImuPhysicalState(
        specific_force_m_s2=(0.0, 0.0, G), angular_rate_rad_s=(math.radians(100.0), 0.0, 0.0)
    )
    for acc_idx in range(4):
        for gyro_idx in range(4):
            reg = range_register(acc_idx, gyro_idx)
            emu.feed(command_bytes(0x07, reg))
            _frames, echoes = split_frames(emu.produce(0.0, state))
            assert echoes == [bytes((0xA4, 0x06, 0x07, reg))]
            s = emu.sample(state)
            assert s.accel[2] == 32768 // 2 ** (acc_idx + 1)
            assert s.gyro[0] == round(100.0 * 65536 / 500 / 2**gyro_idx)
            dec = decode(s.frame(40), reg)
            assert dec['accel_m_s2'][2] == pytest.approx(G, rel=1e-9)
            assert dec['gyro_rad_s'][0] == pytest.approx(math.radians(100.0), abs=1e-3)


def test_int16_saturation() -> None:
    emu = quiet(config=Gy95tConfig(range_reg=range_register(0, 0)))
    s = emu.sample(
        ImuPhysicalState(
            specific_force_m_s2=(5 * G, -5 * G, 1.999 * G),
            angular_rate_rad_s=(math.radians(300), math.radians(-300), 0.0),
            temperature_degc=400.0,
        )
    )
    assert s.accel == (32767, -32768, round(1.999 * 16384))
    assert s.gyro[:2] == (32767, -32768)
    assert s.temperature == 32767


def test_attitude_fields_from_quaternion() -> None:
    half = math.radians(30.0) / 2
    q = (math.cos(half), math.sin(half), 0.0, 0.0)  # roll 30 deg
    frame = quiet().sample(ImuPhysicalState(orientation_wxyz=q)).frame(40)
    dec = decode(frame, 0x8F)
    np.testing.assert_allclose(dec['euler_deg'], [30.0, 0.0, 0.0], atol=0.01)
    np.testing.assert_allclose(dec['quaternion'], q, atol=1e-4)
    half = math.radians(-120.0) / 2
    q = (math.cos(half), 0.0, 0.0, math.sin(half))  # yaw -120 deg
    dec = decode(quiet().sample(ImuPhysicalState(orientation_wxyz=q)).frame(40), 0x8F)
    np.testing.assert_allclose(dec['euler_deg'], [0.0, 0.0, -120.0], atol=0.01)
    with pytest.raises(ValueError, match='orientation'):
        quiet().sample(ImuPhysicalState(orientation_wxyz=(0.0, 0.0, 0.0, 0.0)))


def test_frame_form_32_has_no_quaternion() -> None:
    emu = quiet(config=Gy95tConfig(frame_bytes=32))
    frames, _ = split_frames(emu.produce(0.0, REST))
    assert [len(f) for f in frames] == [32]
    assert frames[0][:4] == bytes.fromhex('A4 03 08 1B')


# ---- noise, calibration, persistence --------------------------------------------------------
def test_noise_statistics_seeded() -> None:
    cfg = Gy95tConfig(range_reg=range_register(0, 0))
    emu = Gy95tEmulator(RIG, config=cfg, seed=3)
    state = ImuPhysicalState(specific_force_m_s2=(0.0, 0.0, G), angular_rate_rad_s=(0.0, 0.1, 0.0))
    samples = [decode(emu.sample(state).frame(32), cfg.range_reg) for _ in range(3000)]
    acc = np.array([s['accel_m_s2'] for s in samples])
    gyro = np.array([s['gyro_rad_s'] for s in samples])
    n = len(samples)
    sa, sg = RIG.imu_accel_accuracy_m_s2, RIG.imu_gyro_accuracy_rad_s
    np.testing.assert_allclose(acc.std(axis=0), sa, rtol=0.1)
    np.testing.assert_allclose(gyro.std(axis=0), sg, rtol=0.1)
    np.testing.assert_allclose(acc.mean(axis=0), [0, 0, G], atol=5 * sa / math.sqrt(n))
    np.testing.assert_allclose(gyro.mean(axis=0), [0, 0.1, 0], atol=5 * sg / math.sqrt(n) + 1e-4)
    # seeded: same seed -> same bytes, other seed -> different bytes
    a = Gy95tEmulator(RIG, seed=11).produce(0.0, state)
    b = Gy95tEmulator(RIG, seed=11).produce(0.0, state)
    c = Gy95tEmulator(RIG, seed=12).produce(0.0, state)
    assert a == b != c


def test_calibration_removes_bias_and_echoes_zero() -> None:
    emu = quiet(gyro_bias_rad_s=(0.02, 0.0, 0.0), calibration_duration_s=1.0)
    assert emu.sample(REST).gyro[0] != 0
    emu.feed(bytes.fromhex('A4 06 05 57 06'))
    _f, echoes = split_frames(emu.produce(0.0, REST))
    assert echoes == [bytes.fromhex('A4 06 05 00')]
    assert emu.calibrating
    emu.produce(0.5, REST)
    assert emu.calibrating and emu.sample(REST).gyro[0] != 0
    emu.produce(1.0, REST)
    assert not emu.calibrating
    assert emu.sample(REST).gyro == (0, 0, 0)


def stream_items(stream: bytes) -> list[bytes]:
    """Frames and echoes in stream order (the test-side parser's split, order kept)."""
    items: list[bytes] = []
    i = 0
    while i < len(stream):
        n = 4 if stream[i + 1] == 0x06 else 5 + stream[i + 3]
        items.append(stream[i : i + n])
        i += n
    return items


def test_frames_due_before_a_command_precede_its_echo() -> None:
    emu = quiet(config=Gy95tConfig(range_reg=range_register(0, 0)))
    emu.produce(0.0, REST)  # schedule running: frame 0 at t = 0
    emu.feed(command_bytes(0x07, range_register(3, 0)))  # read by the poll at 25 ms
    items = stream_items(emu.produce(0.025, REST))
    echo = bytes((0xA4, 0x06, 0x07, range_register(3, 0)))
    # frames due at 10 and 20 ms were sampled before the module took the command
    assert items == [items[0], items[1], echo]
    assert [decode(f, range_register(0, 0))['raw_accel'][2] for f in items[:2]] == [16384] * 2
    (after_echo,) = split_frames(emu.produce(0.030, REST))[0]
    assert decode(after_echo, range_register(3, 0))['raw_accel'][2] == 2048  # +-16 g now


def test_calibration_bias_follows_the_due_time_of_each_frame() -> None:
    """A late poll does not let frames sampled during the calibration out unbiased, nor bias
    the ones sampled after it."""
    bias_m_s2 = 0.5
    emu = quiet(
        config=Gy95tConfig(range_reg=range_register(0, 0)),
        accel_bias_m_s2=(0.0, 0.0, bias_m_s2),
        calibration_duration_s=0.045,
        max_burst_frames=20,
    )
    emu.produce(0.0, REST)
    emu.feed(bytes.fromhex('A4 06 05 57 06'))
    items = stream_items(emu.produce(0.0035, REST))  # takes the command at 3.5 ms
    assert items == [bytes.fromhex('A4 06 05 00')]
    frames, _ = split_frames(emu.produce(0.1, REST))  # 60 ms late: frames due 10..100 ms at once
    assert len(frames) == 10
    raw_z = [decode(f, range_register(0, 0))['raw_accel'][2] for f in frames]
    biased = round((G + bias_m_s2) * 32768 / (2 * G))
    # due 10..40 ms: before 3.5 + 45 ms; due 50..100 ms: after
    assert raw_z == [biased] * 4 + [16384] * 6
    assert not emu.calibrating


def test_save_survives_power_cycle_and_factory_reset_restores() -> None:
    emu = quiet()
    emu.feed(command_bytes(0x02, 0x00))  # 10 Hz, not saved
    emu.produce(0.0, REST)
    emu.power_cycle()
    assert emu.rate_hz == 100.0
    emu.feed(command_bytes(0x02, 0x00) + bytes.fromhex('A4 06 05 55 04'))
    _f, echoes = split_frames(emu.produce(0.0, REST))
    assert echoes == [bytes.fromhex('A4 06 02 00'), bytes.fromhex('A4 06 05 55')]
    emu.power_cycle()
    assert emu.rate_hz == 10.0
    emu.feed(bytes.fromhex('A4 06 05 AA 59'))
    _f, echoes = split_frames(emu.produce(0.0, REST))
    assert echoes == [bytes.fromhex('A4 06 05 00')]
    assert emu.rate_hz == 100.0
    emu.power_cycle()
    assert emu.rate_hz == 100.0


def test_config_validation() -> None:
    with pytest.raises(ValueError, match='frame_bytes'):
        Gy95tConfig(frame_bytes=33)
    with pytest.raises(ValueError, match='rate_code'):
        Gy95tConfig(rate_code=4)
    with pytest.raises(ValueError, match='range index'):
        range_register(4, 0)
    with pytest.raises(ValueError, match='bytes'):
        command_bytes(0x100, 0)


# ---- property test -------------------------------------------------------------------------
INT16 = st.integers(-32768, 32767)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(INT16, min_size=16, max_size=16),
    st.integers(0, 255),
    st.sampled_from([32, 40]),
)
def test_raw_frames_roundtrip_through_independent_parser(
    vals: list[int], cal: int, frame_bytes: int
) -> None:
    sample = Gy95tRawSample(
        accel=(vals[0], vals[1], vals[2]),
        gyro=(vals[3], vals[4], vals[5]),
        euler=(vals[6], vals[7], vals[8]),
        mag_cal_level=cal,
        temperature=vals[9],
        mag=(vals[10], vals[11], vals[12]),
        quaternion=(vals[13], vals[14], vals[15], vals[0]),
    )
    frame = sample.frame(frame_bytes)
    frames, echoes = split_frames(frame)
    assert frames == [frame] and not echoes
    assert struct.unpack_from('<9h', frame, 4) == tuple(vals[:9])
    assert frame[22] == cal
    assert struct.unpack_from('<h', frame, 23) == (vals[9],)
    assert struct.unpack_from('<3h', frame, 25) == tuple(vals[10:13])
    if frame_bytes == 40:
        assert struct.unpack_from('<4h', frame, 31) == (*vals[13:16], vals[0])
