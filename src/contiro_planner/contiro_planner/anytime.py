"""Anytime sample budget of a sampling planner (ROS-free).

The replanner must finish a solve within its replanning period (else the cycle overruns and the
previous plan is republished). :class:`AnytimeBudget` keeps the STO-MPC budget, sample count K
and iterations I, such that the measured solve times stay below ``target_fraction`` of the
period: a solve that ran long shrinks the budget in proportion (the solve time is about linear
in K I), iterations first, then samples, never below the minimum; when recent solves left
headroom (below ``grow_fraction`` of the period, ``grow_after`` times in a row) the budget grows
back by ``growth`` per solve, samples first, never above the nominal. Durations come from an
injected clock (:meth:`begin` / :meth:`end`) or are passed in (:meth:`record`), so the policy
is tested without timing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ['AnytimeBudget', 'AnytimeConfig']


@dataclass(frozen=True)
class AnytimeConfig:
    """Limits and policy of :class:`AnytimeBudget` (``ValueError`` when inconsistent)."""

    period_s: float  # replanning period [s]
    nominal_samples: int  # K at full budget (the configured num_samples)
    min_samples: int  # never fewer samples than this
    nominal_iterations: int = 1
    min_iterations: int = 1
    target_fraction: float = 0.5  # aim: solve time <= this fraction of the period
    grow_fraction: float = 0.3  # headroom: solve time below this fraction of the period
    grow_after: int = 3  # consecutive solves with headroom before growing
    growth: float = 1.25  # budget factor per growing step
    quantum: int = 32  # samples are multiples of this (bounded set of buffer sizes)

    def __post_init__(self) -> None:
        if not math.isfinite(self.period_s) or self.period_s <= 0.0:
            raise ValueError(f'period_s must be finite and > 0, got {self.period_s!r}')
        for name in ('nominal_samples', 'min_samples', 'nominal_iterations', 'min_iterations'):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
        if self.min_samples > self.nominal_samples:
            raise ValueError(
                f'min_samples ({self.min_samples}) must be <= nominal_samples '
                f'({self.nominal_samples})'
            )
        if self.min_iterations > self.nominal_iterations:
            raise ValueError('min_iterations must be <= nominal_iterations')
        if not 0.0 < self.grow_fraction < self.target_fraction <= 1.0:
            raise ValueError('need 0 < grow_fraction < target_fraction <= 1')
        if not isinstance(self.grow_after, int) or self.grow_after < 1:
            raise ValueError(f'grow_after must be an integer >= 1, got {self.grow_after!r}')
        if not math.isfinite(self.growth) or self.growth <= 1.0:
            raise ValueError(f'growth must be > 1, got {self.growth!r}')
        if not isinstance(self.quantum, int) or self.quantum < 1:
            raise ValueError(f'quantum must be an integer >= 1, got {self.quantum!r}')


class AnytimeBudget:
    """The (samples, iterations) budget of the next solve, adapted to measured solve times."""

    def __init__(
        self, config: AnytimeConfig, clock: Callable[[], float] = time.perf_counter
    ) -> None:
        self.config = config
        self._clock = clock
        self._samples = config.nominal_samples
        self._iterations = config.nominal_iterations
        self._headroom = 0
        self._started: float | None = None
        self.shrinks = 0
        self.last_duration_s = math.nan

    @property
    def samples(self) -> int:
        """K for the next solve (min_samples <= K <= nominal_samples)."""
        return self._samples

    @property
    def iterations(self) -> int:
        """Iterations for the next solve."""
        return self._iterations

    @property
    def min_samples(self) -> int:
        return self.config.min_samples

    def begin(self) -> None:
        """Mark the start of a solve (injected clock)."""
        self._started = self._clock()

    def end(self) -> float:
        """Mark the end of the solve begun by :meth:`begin`; records and returns its duration."""
        if self._started is None:
            raise RuntimeError('end() without begin()')
        duration = self._clock() - self._started
        self._started = None
        self.record(duration)
        return duration

    def record(self, duration_s: float) -> None:
        """Adapt the budget to a solve of ``duration_s`` [s] run with the current budget."""
        cfg = self.config
        if not math.isfinite(duration_s) or duration_s < 0.0:
            return  # a broken measurement says nothing about the budget
        self.last_duration_s = duration_s
        target = cfg.target_fraction * cfg.period_s
        if duration_s > target:
            self._headroom = 0
            self.shrinks += 1
            self._shrink(target / duration_s)
        elif duration_s < cfg.grow_fraction * cfg.period_s:
            self._headroom += 1
            if self._headroom >= cfg.grow_after:
                self._grow()
        else:
            self._headroom = 0

    def reconfigure(self, config: AnytimeConfig) -> None:
        """Use new limits from the next solve on (a live parameter change); the current budget
        is kept, clamped into the new limits."""
        self.config = config
        self._samples = self._quantise(self._samples)  # clamped into [min, nominal]
        self._iterations = min(
            config.nominal_iterations, max(config.min_iterations, self._iterations)
        )
        self._headroom = 0

    def reset(self) -> None:
        """Back to the nominal budget."""
        self._samples = self.config.nominal_samples
        self._iterations = self.config.nominal_iterations
        self._headroom = 0

    # ------------------------------------------------------------------ policy
    def _quantise(self, samples: float) -> int:
        cfg = self.config
        k = int(samples) // cfg.quantum * cfg.quantum
        return min(cfg.nominal_samples, max(cfg.min_samples, k))

    def _shrink(self, ratio: float) -> None:
        """Scale the work K I by ``ratio`` < 1 (a margin below it): iterations first."""
        cfg = self.config
        work = 0.9 * ratio * self._samples * self._iterations
        iterations = max(cfg.min_iterations, min(self._iterations, int(work // self._samples)))
        self._iterations = iterations
        self._samples = self._quantise(min(self._samples, work / iterations))

    def _grow(self) -> None:
        cfg = self.config
        if self._samples < cfg.nominal_samples:
            grown = max(self._samples * cfg.growth, self._samples + cfg.quantum)
            self._samples = self._quantise(grown)
        elif self._iterations < cfg.nominal_iterations:
            self._iterations += 1
