"""Another host's clock seen from this one, through the stamps of its messages (ROS-free).

On a graph split over two computers (docs/architecture.md, "Two computers") the controller
samples each plan at the plan's own stamps, which the workstation's clock wrote. With the two
clocks synchronised (chrony, PTP) that is right; with them apart by ``d`` the plan runs ``d``
early or late, and nothing else shows it. A message stamped when it was sent and received here
at ``receipt`` gives ``receipt - stamp = delay + (this clock - that clock)``. The smallest value
over a window is the clock difference plus the fastest delivery (well under a millisecond on a
wired link), so it measures the difference, and can map the other clock onto this one.

Stamps and receipts are seconds (float). A message that carries no stamp (0) is not recorded.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ['StampDelayWindow']


class StampDelayWindow:
    """The last ``window`` values of ``receipt - stamp`` [s] of one stream."""

    __slots__ = ('_count', '_next', '_reported', '_values', 'window')

    def __init__(self, window: int = 64) -> None:
        if not 1 <= window <= 100_000:
            raise ValueError(f'window must be in [1, 100000] samples, got {window!r}')
        self.window = int(window)
        self._values = np.full(self.window, math.nan)
        self._next = 0
        self._count = 0
        self._reported = ''

    @property
    def count(self) -> int:
        """Samples held (at most ``window``)."""
        return self._count

    def record(self, stamp_s: float, receipt_s: float) -> None:
        """One message stamped ``stamp_s`` received at ``receipt_s`` (this host's clock)."""
        if stamp_s == 0.0 or not (math.isfinite(stamp_s) and math.isfinite(receipt_s)):
            return
        self._values[self._next] = receipt_s - stamp_s
        self._next = (self._next + 1) % self.window
        self._count = min(self._count + 1, self.window)

    def offset_s(self) -> float:
        """This clock minus the other, plus the fastest delivery in the window [s] (NaN when
        empty): add it to a stamp of the other host to read it on this clock."""
        return float(np.nanmin(self._values)) if self._count else math.nan

    def median_s(self) -> float:
        """The median ``receipt - stamp`` [s]: the typical delay plus the clock difference."""
        return float(np.nanmedian(self._values)) if self._count else math.nan

    def skew_problem(self, tolerance_s: float, minimum_count: int = 10) -> str:
        """A sentence when the other clock looks more than ``tolerance_s`` [s] away from this
        one (the fastest message arrived before it was sent, or took longer than the
        tolerance), '' otherwise or while fewer than ``minimum_count`` samples are held."""
        if self._count < min(minimum_count, self.window):
            return ''
        offset = self.offset_s()
        if offset < -tolerance_s:
            return f'stamps {-1e3 * offset:.1f} ms ahead of this clock (clocks not in sync?)'
        if offset > tolerance_s:
            return (
                f'fastest message {1e3 * offset:.1f} ms after its stamp (clocks not in sync, '
                'or a slow link)'
            )
        return ''

    def changed_problem(self, tolerance_s: float, minimum_count: int = 10) -> str | None:
        """:meth:`skew_problem` when its kind (stamps ahead, stamps behind, none) differs from
        the one this returned last ('' once it clears), None while it is unchanged: a node
        reports it once, not at every check with a new figure."""
        problem = self.skew_problem(tolerance_s, minimum_count)
        kind = '' if not problem else ('ahead' if self.offset_s() < 0.0 else 'behind')
        if kind == self._reported:
            return None
        self._reported = kind
        return problem
