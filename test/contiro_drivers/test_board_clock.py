"""BoardClock: sensor-board stamps from the board's microsecond counter (no ROS, no real time)."""

from __future__ import annotations

import itertools
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from contiro_drivers.board_clock import BOARD_TIME_WRAP_US, BoardClock

PERIOD_US = 10_000
PERIOD_NS = PERIOD_US * 1000


def test_late_reads_do_not_move_the_stamps() -> None:
    """Frames every 10 ms read 0.5 ms + 0-4 ms of jitter late: the stamps keep the board's
    spacing to within how far the fastest read so far was from the floor (the offset only
    falls, to a smaller receipt - board time), never after their receipt; the receipt gaps
    spread over 8 ms."""
    rng = random.Random(3)
    clock = BoardClock(drift_ppm=0.0)
    stamps, receipts = [], []
    for k in range(500):
        sample_ns = 5_000_000_000 + k * PERIOD_NS
        receipts.append(sample_ns + 500_000 + rng.randrange(4_000_000))
        stamps.append(clock.stamp_ns(123_456 + k * PERIOD_US, receipts[-1]))
    gaps = [b - a for a, b in itertools.pairwise(stamps[100:])]
    assert min(gaps) > PERIOD_NS - 100_000 and max(gaps) == PERIOD_NS
    assert all(s <= r for s, r in zip(stamps, receipts, strict=True))
    sample_ns = 5_000_000_000 + 499 * PERIOD_NS
    assert 500_000 <= stamps[-1] - sample_ns < 600_000  # the floor: 0.5 ms transport


def test_a_stale_clock_reading_gives_an_even_stamp_series() -> None:
    """On sim time a driver sometimes reads a frame before it has the step's /clock: the
    receipt is then a whole period early. Stamps from the board clock stay 10 ms apart (after
    the first such frame lowered the offset, never two samples on one stamp)."""
    rng = random.Random(7)
    clock = BoardClock()
    stamps = []
    for k in range(2000):
        step_end_ns = (k + 1) * PERIOD_NS
        stale = rng.random() < 0.05
        receipt_ns = step_end_ns - (PERIOD_NS if stale else 0)
        stamps.append(clock.stamp_ns(7_000 + k * PERIOD_US, receipt_ns))
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    late = gaps[100:]  # 2 us of drift allowance per frame, pulled back by the next stale one
    assert min(late) > 0.98 * PERIOD_NS and max(late) < 1.02 * PERIOD_NS


def test_a_slower_board_clock_is_followed_within_the_drift_allowance() -> None:
    """A board 100 ppm slow: its counter falls behind the host by 0.1 ms per second. The
    offset's allowed rise (200 ppm) follows it; stamps stay within a few periods of the
    receipts after 100 s."""
    clock = BoardClock(drift_ppm=200.0)
    stamp = receipt = 0
    for k in range(10_000):
        receipt = 1_000_000_000 + k * PERIOD_NS + 300_000
        board_us = round(k * PERIOD_US * (1.0 - 100e-6))
        stamp = clock.stamp_ns(board_us, receipt)
    assert 0 <= receipt - stamp < 1_000_000


def test_a_reboot_or_a_long_gap_starts_the_mapping_over() -> None:
    clock = BoardClock(max_gap_s=1.0)
    first = clock.stamp_ns(50_000_000, 10_000_000_000)
    assert clock.stamp_ns(50_010_000, 10_010_000_000) == first + PERIOD_NS
    # the board rebooted: its counter restarts near 0; the mapping restarts at this receipt
    assert clock.stamp_ns(2_000, 12_000_000_000) == 12_000_000_000
    assert clock.restarts == 1
    # 5 s of silence (unplugged): again from the receipt
    assert clock.stamp_ns(5_002_000, 17_000_500_000) == 17_000_500_000
    assert clock.restarts == 2
    clock.reset()
    assert clock.stamp_ns(5_012_000, 18_000_000_000) == 18_000_000_000


def test_the_u32_counter_wraps_without_a_jump() -> None:
    clock = BoardClock()
    start = BOARD_TIME_WRAP_US - 3 * PERIOD_US
    stamps = [
        clock.stamp_ns((start + k * PERIOD_US) % BOARD_TIME_WRAP_US, 1_000_000_000 + k * PERIOD_NS)
        for k in range(6)
    ]
    assert [b - a for a, b in itertools.pairwise(stamps)] == [PERIOD_NS] * 5
    assert clock.restarts == 0


@given(
    st.lists(
        st.tuples(st.integers(0, BOARD_TIME_WRAP_US - 1), st.integers(0, 2**40)),
        min_size=1,
        max_size=60,
    )
)
def test_stamps_strictly_increase_unless_the_host_clock_jumps_back(
    frames: list[tuple[int, int]],
) -> None:
    """Any frames at all (repeated, backwards, wrapping board times): a stamp is never at or
    before the previous one, except after a jump back of more than max_gap_s."""
    clock = BoardClock(max_gap_s=1.0)
    previous = None
    for board_us, receipt_ns in frames:
        stamp = clock.stamp_ns(board_us, receipt_ns)
        if previous is not None:
            assert stamp > previous or stamp <= previous - 1_000_000_000
        previous = stamp


@pytest.mark.parametrize(
    ('settings', 'name'),
    [
        ({'drift_ppm': -1.0}, 'drift_ppm'),
        ({'max_gap_s': 0.0}, 'max_gap_s'),
        ({'max_lag_s': 0.0}, 'max_lag_s'),
        ({'relock_after_s': 100.0}, 'relock_after_s'),
    ],
)
def test_bad_settings_are_refused(settings: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        BoardClock(**settings)


def test_stamps_from_a_lagging_start_recover_after_the_relock_time() -> None:
    """On sim time a driver's clock lagged 0.25 s at start-up (its /clock not taken): the first
    receipts were that early, and the minimum held every later stamp 0.25 s old. Once the
    stamps have stayed more than max_lag_s behind the receipts for relock_after_s of board
    time, the mapping starts over: the stamps are the samples' (plus the transport) again."""
    clock = BoardClock(max_lag_s=0.1, relock_after_s=1.0)
    stamps, samples = [], []
    for k in range(500):
        sample_ns = 1_000_000_000 + k * PERIOD_NS
        lag_ns = 250_000_000 if k < 50 else 0  # the host clock 0.25 s behind for 0.5 s
        samples.append(sample_ns)
        stamps.append(clock.stamp_ns(k * PERIOD_US, sample_ns + 500_000 - lag_ns))
    old = [s - t for s, t in zip(stamps[50:140], samples[50:140], strict=True)]
    assert all(-250_000_000 <= d < -249_000_000 for d in old)  # held old until the relock
    assert clock.relocks == 1
    recovered = [s - t for s, t in zip(stamps[160:], samples[160:], strict=True)]
    assert all(0 <= d <= 500_000 for d in recovered)
    assert all(b > a for a, b in itertools.pairwise(stamps))  # the jump forward keeps order


def test_a_short_lag_never_relocks() -> None:
    """Stale readings of one step (10 ms, as in the sim test above) stay far below max_lag_s."""
    rng = random.Random(11)
    clock = BoardClock()
    for k in range(3000):
        receipt_ns = (k + 1) * PERIOD_NS - (PERIOD_NS if rng.random() < 0.05 else 0)
        clock.stamp_ns(k * PERIOD_US, receipt_ns)
    assert clock.relocks == 0
