"""StampDelayWindow: another host's clock through its stamps (contiro_ros_common.clock_offset)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from contiro_ros_common.clock_offset import StampDelayWindow


def test_empty_window_says_nothing() -> None:
    window = StampDelayWindow(8)
    assert window.count == 0
    assert math.isnan(window.offset_s()) and math.isnan(window.median_s())
    assert window.skew_problem(0.02) == ''


def test_unstamped_and_non_finite_messages_are_not_recorded() -> None:
    window = StampDelayWindow(8)
    window.record(0.0, 5.0)
    window.record(math.nan, 5.0)
    window.record(1.0, math.inf)
    assert window.count == 0


@given(
    skew_s=st.floats(-5.0, 5.0),
    delays_s=st.lists(st.floats(1e-4, 0.05), min_size=1, max_size=200),
)
def test_offset_is_the_skew_plus_the_fastest_delay_of_the_window(
    skew_s: float, delays_s: list[float]
) -> None:
    """Messages sent every 50 ms by a clock ``skew_s`` behind this one: the offset maps a
    stamp onto this clock to within the fastest delivery, whatever the others took."""
    window = StampDelayWindow(64)
    for k, delay in enumerate(delays_s):
        stamp = 100.0 + 0.05 * k
        window.record(stamp, stamp + skew_s + delay)
    held = delays_s[-64:]
    assert window.count == len(held)
    assert window.offset_s() == pytest.approx(skew_s + min(held), abs=1e-9)
    assert window.median_s() == pytest.approx(skew_s + float(np.median(held)), abs=1e-9)


def test_skew_is_reported_either_way_and_only_beyond_the_tolerance() -> None:
    for skew_s, words in ((-0.5, 'ahead of this clock'), (0.5, 'after its stamp'), (0.0, '')):
        window = StampDelayWindow(16)
        for k in range(16):
            window.record(10.0 + 0.05 * k, 10.0 + 0.05 * k + skew_s + 0.002)
        problem = window.skew_problem(0.02)
        assert (words in problem) if words else problem == '', (skew_s, problem)
    young = StampDelayWindow(64)
    for k in range(5):
        young.record(1.0 + k, 1.0 + k - 1.0)
    assert young.skew_problem(0.02) == ''  # fewer than 10 samples: no verdict yet


def test_old_samples_leave_the_window() -> None:
    """A clock corrected (chrony stepped it) stops being reported once the window has moved on."""
    window = StampDelayWindow(10)
    for k in range(1, 11):
        window.record(float(k), k - 1.0)  # stamps 1 s ahead
    assert 'ahead' in window.skew_problem(0.02)
    for k in range(11, 21):
        window.record(float(k), k + 0.001)
    assert window.offset_s() == pytest.approx(0.001)
    assert window.skew_problem(0.02) == ''


@pytest.mark.parametrize('window', [0, -1, 100_001])
def test_bad_window_is_refused(window: int) -> None:
    with pytest.raises(ValueError, match='window'):
        StampDelayWindow(window)


def test_a_problem_is_reported_when_it_appears_changes_or_clears() -> None:
    window = StampDelayWindow(10)
    assert window.changed_problem(0.02) is None  # nothing to say yet
    for k in range(1, 11):
        window.record(float(k), k - 1.0)  # stamps 1 s ahead
    first = window.changed_problem(0.02)
    assert first is not None and 'ahead' in first
    assert window.changed_problem(0.02) is None  # unchanged: said once
    window.record(11.0, 9.5)  # further ahead: a new figure, the same problem
    assert window.changed_problem(0.02) is None
    for k in range(12, 22):
        window.record(float(k), k + 0.001)
    assert window.changed_problem(0.02) == ''  # cleared
    assert window.changed_problem(0.02) is None
