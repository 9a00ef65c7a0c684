"""contiro_ros_common.ordering: the newest-sample gates (ROS-free)."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from contiro_ros_common.ordering import STAMP_RESET_S, KeyedNewestStampGates, NewestStampGate

stamps = st.floats(min_value=1.0, max_value=1e4, allow_nan=False)


def test_newer_taken_older_and_equal_dropped_long_jump_back_taken() -> None:
    gate = NewestStampGate()
    assert gate.offer(10.0)
    assert not gate.offer(10.0)  # a duplicate
    assert not gate.offer(9.5)  # overtaken
    assert gate.offer(10.01)
    assert gate.offer(10.01 - STAMP_RESET_S - 0.1)  # a new time base
    assert gate.newest_s == pytest.approx(8.91)
    assert gate.dropped == 2


def test_unstamped_samples_are_always_taken_and_do_not_move_the_gate() -> None:
    gate = NewestStampGate()
    assert gate.offer(5.0)
    assert gate.offer(0.0) and gate.offer(0.0)
    assert not gate.offer(4.9)
    assert gate.newest_s == 5.0


def test_forget_takes_the_next_sample_whatever_its_stamp() -> None:
    gate = NewestStampGate()
    gate.offer(5.0)
    gate.forget()
    assert gate.offer(4.9)


def test_a_non_positive_reset_is_refused() -> None:
    with pytest.raises(ValueError, match='reset_s'):
        NewestStampGate(0.0)
    with pytest.raises(ValueError, match='reset_s'):
        KeyedNewestStampGates(-1.0)


@given(st.lists(stamps, max_size=60))
def test_the_taken_stamps_only_step_back_by_more_than_the_reset(values: list[float]) -> None:
    gate = NewestStampGate()
    taken = [t for t in values if gate.offer(t)]
    for before, after in itertools.pairwise(taken):
        assert after > before or before - after >= STAMP_RESET_S
    assert gate.dropped == len(values) - len(taken)


@given(st.lists(stamps, min_size=1, max_size=60, unique=True))
def test_an_increasing_stream_is_taken_whole(values: list[float]) -> None:
    gate = NewestStampGate()
    assert all(gate.offer(t) for t in sorted(values))
    assert gate.dropped == 0


def test_keyed_gates_judge_each_key_alone() -> None:
    gates = KeyedNewestStampGates()
    assert gates.offer('a', 10.0)
    assert gates.offer('b', 9.0)  # older than a's, but b's first
    assert not gates.offer('a', 9.9)
    assert not gates.offer('b', 9.0)
    assert gates.dropped == 2
