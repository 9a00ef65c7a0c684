"""Newest-sample gates for the topics a node keeps only the latest value of.

A node that holds "the latest /arm/state" or "the latest plan" must not let an older sample
replace a newer one. On a quiet graph DDS delivers each publisher's samples in order, but a
duplicate or an overtaken copy (a relay, a second publisher, a replayed bag beside the live
graph, the safety suite's flood) would step the held value back in time: measured, the
controller switched between plans up to 0.18 rad apart and the planner planned from states tens
of ms old while every input topic was repeated 10x (docs/safety.md, case 9). The gate compares
header stamps, so it decides before the message is parsed and a dropped copy costs almost
nothing.

ROS-free: stamps are seconds (float).
"""

from __future__ import annotations

import math

#: A stamp this much [s] before the newest one taken starts a new time base (a replayed bag
#: looping, a restarted simulation clock, a publisher whose clock was reset) and is taken; a
#: smaller step back is an old sample and is dropped.
STAMP_RESET_S = 1.0


class NewestStampGate:
    """Takes a sample only if its header stamp is newer than the newest one taken.

    ``offer(stamp_s)`` returns True when the sample should be used (and records its stamp).
    A zero stamp (a publisher that does not stamp) is always taken and does not move the
    gate, so unstamped streams behave as before. ``dropped`` counts the samples refused.
    """

    __slots__ = ('dropped', 'newest_s', 'reset_s')

    def __init__(self, reset_s: float = STAMP_RESET_S) -> None:
        if not reset_s > 0.0:
            raise ValueError(f'reset_s must be > 0 s, got {reset_s}')
        self.reset_s = reset_s
        self.newest_s = -math.inf
        self.dropped = 0

    def offer(self, stamp_s: float) -> bool:
        if stamp_s == 0.0 or not math.isfinite(stamp_s):
            return True  # unstamped (or garbage the message check rejects with a reason)
        if stamp_s <= self.newest_s and self.newest_s - stamp_s < self.reset_s:
            self.dropped += 1
            return False
        self.newest_s = stamp_s
        return True

    def forget(self) -> None:
        """Take whatever comes next (the held value was discarded)."""
        self.newest_s = -math.inf


class KeyedNewestStampGates:
    """One :class:`NewestStampGate` per key (e.g. per obstacle id on a shared topic)."""

    __slots__ = ('_gates', 'reset_s')

    def __init__(self, reset_s: float = STAMP_RESET_S) -> None:
        NewestStampGate(reset_s)  # the same argument check
        self.reset_s = reset_s
        self._gates: dict[str, NewestStampGate] = {}

    def offer(self, key: str, stamp_s: float) -> bool:
        gate = self._gates.get(key)
        if gate is None:
            gate = self._gates[key] = NewestStampGate(self.reset_s)
        return gate.offer(stamp_s)

    @property
    def dropped(self) -> int:
        return sum(gate.dropped for gate in self._gates.values())
