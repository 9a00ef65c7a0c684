"""The anytime budget: slow solves shrink it, fast ones grow it back, within its limits."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_planner.anytime import AnytimeBudget, AnytimeConfig

PERIOD = 0.05


def _budget(**kw: object) -> AnytimeBudget:
    params: dict[str, object] = {'period_s': PERIOD, 'nominal_samples': 1024, 'min_samples': 128}
    params.update(kw)
    return AnytimeBudget(AnytimeConfig(**params))  # type: ignore[arg-type]


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_slow_solve_shrinks_the_budget_in_proportion() -> None:
    budget = _budget()
    budget.record(0.05)  # twice the 25 ms target
    assert budget.samples < 1024
    assert budget.samples == pytest.approx(0.9 * 0.5 * 1024, abs=32)
    assert budget.samples % 32 == 0
    assert budget.shrinks == 1


def test_iterations_shrink_before_samples() -> None:
    budget = _budget(nominal_iterations=3)
    budget.record(0.0375)  # 1.5x the target: 3 iterations of work -> 1.8
    assert (budget.samples, budget.iterations) == (1024, 1)
    budget.record(0.05)
    assert budget.iterations == 1 and budget.samples < 1024


def test_never_below_the_minimum() -> None:
    budget = _budget(min_samples=100)
    for _ in range(20):
        budget.record(10.0)
    assert budget.samples == 100
    assert budget.iterations == 1


def test_fast_solves_grow_back_to_the_nominal_and_not_beyond() -> None:
    budget = _budget(nominal_iterations=2)
    budget.record(1.0)
    assert (budget.samples, budget.iterations) == (128, 1)
    seen = []
    for _ in range(200):
        budget.record(0.001)
        seen.append((budget.samples, budget.iterations))
    assert seen[-1] == (1024, 2)
    assert all(k <= 1024 and i <= 2 for k, i in seen)
    assert [k for k, _ in seen] == sorted(k for k, _ in seen)  # monotone growth
    # samples first, then iterations
    first_two = next(n for n, (_, i) in enumerate(seen) if i == 2)
    assert seen[first_two - 1][0] == 1024


def test_growth_needs_consecutive_headroom() -> None:
    budget = _budget(grow_after=3)
    budget.record(0.1)
    shrunk = budget.samples
    for _ in range(10):  # between grow and target fraction: hold
        budget.record(0.02)
    assert budget.samples == shrunk
    budget.record(0.001)
    budget.record(0.001)
    budget.record(0.02)  # breaks the streak
    budget.record(0.001)
    assert budget.samples == shrunk
    budget.record(0.001)
    budget.record(0.001)
    assert budget.samples > shrunk


def test_injected_clock_measures_the_solve() -> None:
    clock = FakeClock()
    budget = AnytimeBudget(
        AnytimeConfig(period_s=PERIOD, nominal_samples=512, min_samples=64), clock
    )
    clock.now = 10.0
    budget.begin()
    clock.now = 10.2  # a 200 ms solve against a 25 ms target
    assert budget.end() == pytest.approx(0.2)
    assert budget.samples == 64
    with pytest.raises(RuntimeError):
        budget.end()


def test_broken_measurements_are_ignored() -> None:
    budget = _budget()
    for bad in (float('nan'), float('inf'), -1.0):
        budget.record(bad)
    assert budget.samples == 1024


@given(durations=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=60))
@settings(max_examples=100, deadline=None)
def test_budget_stays_within_its_limits(durations: list[float]) -> None:
    budget = _budget(nominal_iterations=3, min_iterations=1, min_samples=200)
    for d in durations:
        before = budget.samples * budget.iterations
        budget.record(d)
        after = budget.samples * budget.iterations
        assert 200 <= budget.samples <= 1024
        assert 1 <= budget.iterations <= 3
        if d > 0.5 * PERIOD:  # too slow: less work, unless already at the minimum
            assert after < before or after == 200
        else:
            assert after >= before


@pytest.mark.parametrize(
    'kw',
    [
        {'min_samples': 2048},
        {'min_samples': 0},
        {'period_s': 0.0},
        {'min_iterations': 2},
        {'grow_fraction': 0.6},
        {'growth': 1.0},
        {'quantum': 0},
    ],
)
def test_config_is_validated(kw: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        _budget(**kw)
