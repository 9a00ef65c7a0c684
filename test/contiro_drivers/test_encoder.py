"""Tests for contiro_drivers.encoder (12-bit absolute counts -> unwrapped radians)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_drivers import board_protocol as bp
from contiro_drivers import encoder as enc

VECTORS = Path(__file__).resolve().parents[1] / 'vectors' / 'board_frames.json'
UNIT = 2.0 * math.pi / 4096


def test_shortest_step() -> None:
    np.testing.assert_array_equal(
        enc.shortest_step([0, 4095, 10, 2048, 2047], [4095, 0, 10, 0, 0]), [1, -1, 0, -2048, 2047]
    )


def test_unwrap_across_boundary_both_directions() -> None:
    up = [4090, 4093, 0, 3, 6]
    np.testing.assert_array_equal(enc.unwrap_counts(up), [4090, 4093, 4096, 4099, 4102])
    down = [5, 2, 4095, 4092, 4089]
    np.testing.assert_array_equal(enc.unwrap_counts(down), [5, 2, -1, -4, -7])
    np.testing.assert_array_equal(enc.unwrap_counts([3, 4094], initial=-4096 + 1), [-4093, -4098])


def test_unwrapper_boundary_both_directions_with_offset_and_direction() -> None:
    u = enc.EncoderUnwrapper(2, offsets_counts=[4000, 100], directions=[1, -1])
    a = u.update([4000, 100])
    np.testing.assert_allclose(a, [0.0, 0.0])
    a = u.update([4095, 4090])  # +95 counts; -106 counts (through 0 backwards)
    np.testing.assert_allclose(a, [95 * UNIT, 106 * UNIT])
    a = u.update([50, 3000])  # +51 more across 4095 -> 0; -1090 more
    np.testing.assert_allclose(a, [146 * UNIT, 1196 * UNIT])
    assert u.unwrapped_counts.tolist() == [146, -1196]


def test_unwrapper_multiple_turns_and_turns_property() -> None:
    u = enc.EncoderUnwrapper(1)
    angle = 0.0
    raw = 0
    for _ in range(3 * 4096 // 1000 + 1):
        raw = (raw + 1000) % 4096
        angle = float(u.update([raw])[0])
    assert angle == pytest.approx(13 * 1000 * UNIT)
    assert int(u.turns[0]) == 13000 // 4096
    u.reset()
    assert not u.initialised[0]
    assert float(u.update([raw])[0]) == pytest.approx(((raw + 2048) % 4096 - 2048) * UNIT)


def test_first_sample_picks_angle_in_minus_pi_pi() -> None:
    u = enc.EncoderUnwrapper(3, offsets_counts=[0, 0, 2048])
    a = u.update([4095, 2048, 0])
    np.testing.assert_allclose(a, [-UNIT, -math.pi, -math.pi])
    assert np.all((a >= -math.pi) & (a < math.pi))


def test_faulted_channel_holds_and_resumes() -> None:
    u = enc.EncoderUnwrapper(2)
    u.update([10, 10], faults=[False, True])  # channel 1 not initialised yet
    assert u.initialised.tolist() == [True, False]
    a = u.update([4000, 20], faults=[True, False])
    np.testing.assert_allclose(a, [10 * UNIT, 20 * UNIT])  # channel 0 held
    a = u.update([4090, 25])
    np.testing.assert_allclose(a, [-6 * UNIT, 25 * UNIT])  # 10 -> 4090 is -16 counts


def test_validation() -> None:
    with pytest.raises(ValueError, match='n_channels'):
        enc.EncoderUnwrapper(0)
    with pytest.raises(ValueError, match='directions'):
        enc.EncoderUnwrapper(2, directions=[1, 0])
    with pytest.raises(ValueError, match='offsets_counts'):
        enc.EncoderUnwrapper(2, offsets_counts=[0, 4096])
    u = enc.EncoderUnwrapper(2)
    with pytest.raises(ValueError, match='counts'):
        u.update([0, 4096])
    with pytest.raises(ValueError, match='shape'):
        u.update([0, 1, 2])
    with pytest.raises(ValueError, match='integers'):
        u.update([0.5, 1.0])
    assert not u.initialised.any()  # nothing was updated by the failed calls
    with pytest.raises(ValueError, match='sample_rate_hz'):
        enc.max_trackable_speed_rad_s(0.0)


def test_speed_limit_documented_bound() -> None:
    rate = 100.0
    w_max = enc.max_trackable_speed_rad_s(rate)
    assert w_max == pytest.approx(math.pi * rate)
    t = np.arange(200) / rate
    for w, ok in ((0.99 * w_max, True), (1.01 * w_max, False)):
        true_counts = np.floor(w * t / UNIT).astype(np.int64)
        un = enc.unwrap_counts(true_counts % 4096)
        assert np.array_equal(un - un[0], true_counts - true_counts[0]) == ok


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    max_step=st.integers(1, 2047),
    start=st.integers(-50_000, 50_000),
)
def test_unwrap_recovers_any_walk_below_half_turn(seed: int, max_step: int, start: int) -> None:
    rng = np.random.default_rng(seed)
    steps = rng.integers(-max_step, max_step + 1, size=300)
    truth = start + np.concatenate([[0], np.cumsum(steps)])
    raw = truth % 4096
    np.testing.assert_array_equal(enc.unwrap_counts(raw, initial=truth[0]), truth)
    u = enc.EncoderUnwrapper(1, offsets_counts=[int(raw[0])], directions=[-1])
    angles = np.array([u.update([int(r)])[0] for r in raw])
    np.testing.assert_allclose(angles, -(truth - truth[0]) * UNIT, atol=1e-9)


def test_vectors_counts_to_angles() -> None:
    doc = json.loads(VECTORS.read_text())
    checked = 0
    for v in doc['frames']:
        if v['type'] != bp.TYPE_ENCODERS:
            continue
        (frame,) = bp.BoardFrameDecoder().feed(bytes.fromhex(v['hex']))
        reading = bp.decode_encoders(frame)
        want = np.array(v['decoded']['angles_rad'])
        got = np.array(reading.counts) * enc.RAD_PER_COUNT
        np.testing.assert_allclose(got, want, atol=1e-12)
        u = enc.EncoderUnwrapper(len(reading.counts))
        a = u.update(reading.counts, reading.faults)
        ok = ~np.array(reading.faults)
        # same angle modulo a turn for healthy channels; faulted ones are not initialised
        np.testing.assert_allclose(
            np.mod(a[ok] - want[ok] + math.pi, 2 * math.pi) - math.pi, 0, atol=1e-12
        )
        assert u.initialised.tolist() == ok.tolist()
        checked += 1
    assert checked >= 1


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    max_step=st.integers(1, 2047),
    fault_rate=st.sampled_from([0.0, 0.1, 0.5]),
)
def test_update_sample_matches_the_numpy_batch_unwrap_with_faults(
    seed: int, max_step: int, fault_rate: float
) -> None:
    """The per-frame path (plain ints, in place) against the batch numpy oracle: each channel
    of a 4-channel walk, faulted samples skipped, tracks the oracle's unwrap of the samples it
    was given; to 1e-12 rad (the same integer count times the same constant)."""
    rng = np.random.default_rng(seed)
    offsets = rng.integers(0, 4096, size=4)
    directions = rng.choice([-1, 1], size=4)
    truth = rng.integers(-9000, 9000, size=4) + np.cumsum(
        rng.integers(-max_step // 2, max_step // 2 + 1, size=(120, 4)), axis=0
    )
    raw = truth % 4096
    faults = rng.random((120, 4)) < fault_rate
    fast = enc.EncoderUnwrapper(4, offsets.tolist(), directions.tolist())
    checked = enc.EncoderUnwrapper(4, offsets.tolist(), directions.tolist())
    got = np.array(
        [list(fast.update_sample(r.tolist(), f.tolist())) for r, f in zip(raw, faults, strict=True)]
    )
    for r, f in zip(raw, faults, strict=True):  # the validating entry point agrees exactly
        checked.update(r, f)
    np.testing.assert_array_equal(checked.angles_rad(), got[-1])
    for k in range(4):
        seen = ~faults[:, k]
        if not seen.any():
            assert not fast.initialised[k] and got[-1, k] == 0.0
            continue
        first = int(np.argmax(seen))
        # the oracle: unwrap of the healthy samples, the first one put in [-2048, 2047]
        # relative to the offset (as the tracker does)
        counts = enc.unwrap_counts(raw[seen, k], initial=int(offsets[k]))
        want = directions[k] * (counts - offsets[k]) * enc.RAD_PER_COUNT
        held = np.maximum.accumulate(np.where(seen, np.arange(120), -1))[first:]
        np.testing.assert_allclose(got[first:, k], want[np.cumsum(seen)[held] - 1], atol=1e-12)
