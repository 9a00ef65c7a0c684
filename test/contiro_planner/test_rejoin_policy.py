"""contiro_planner.rejoin.RejoinPolicy: when a plan rejoins the task (ROS-free, fake times)."""

from __future__ import annotations

import itertools

import pytest

from contiro_planner.rejoin import REJOIN_OFF_PERIOD_S, RejoinPolicy

DT = 0.05  # the replanner's period at 20 Hz


def _ticks(policy: RejoinPolicy, start_s: float, seconds: float) -> list[float]:
    """Plan every DT for ``seconds``; the times whose plan rejoined."""
    out = []
    for k in range(round(seconds / DT)):
        t = start_s + k * DT
        policy.planning(t)
        if policy.take(t):
            out.append(t)
    return out


def test_steady_planning_never_rejoins() -> None:
    policy = RejoinPolicy(0.5)
    policy.set_output(True)
    assert _ticks(policy, 0.0, 5.0) == []


@pytest.mark.parametrize(('gap_s', 'rejoins'), [(0.3, 0), (0.5, 0), (0.51, 1), (2.0, 1)])
def test_a_planning_gap_longer_than_gap_s_rejoins_once(gap_s: float, rejoins: int) -> None:
    policy = RejoinPolicy(0.5)
    policy.set_output(True)
    _ticks(policy, 0.0, 1.0)
    after = _ticks(policy, 0.95 + gap_s, 2.0)
    assert len(after) == rejoins
    if rejoins:
        assert after[0] == pytest.approx(0.95 + gap_s)  # the first plan after the gap


def test_output_off_after_on_rejoins_every_off_period_and_once_when_back() -> None:
    policy = RejoinPolicy(0.5)
    assert policy.set_output(True)
    assert not policy.set_output(True)  # no change
    _ticks(policy, 0.0, 1.0)
    assert policy.set_output(False)
    off = _ticks(policy, 1.0, 1.0)
    assert off[0] == pytest.approx(1.0)
    assert all(b - a >= REJOIN_OFF_PERIOD_S - 1e-9 for a, b in itertools.pairwise(off))
    assert len(off) == 4  # 1.0, 1.25, 1.5, 1.75
    policy.set_output(True)
    back = _ticks(policy, 2.0, 1.0)
    assert back == [pytest.approx(2.0)]


def test_an_output_never_on_asks_for_no_rejoin() -> None:
    policy = RejoinPolicy(0.5)
    policy.set_output(False)
    assert _ticks(policy, 0.0, 2.0) == []


def test_a_live_gap_change_acts_on_the_next_tick() -> None:
    policy = RejoinPolicy(0.5)
    policy.set_output(True)
    _ticks(policy, 0.0, 1.0)
    policy.gap_s = 2.0
    assert _ticks(policy, 1.95 + 1.0, 1.0) == []  # a 1 s gap is short now


def test_bad_periods_are_refused() -> None:
    with pytest.raises(ValueError, match='gap_s'):
        RejoinPolicy(0.0)
    with pytest.raises(ValueError, match='off_period_s'):
        RejoinPolicy(0.5, off_period_s=-1.0)
