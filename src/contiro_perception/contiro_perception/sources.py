"""Input supervision of the observer (ROS-free, injected time): silent sources, arm stream choice.

:class:`SourceWatch` tells which inputs went silent: a source that has delivered at least one
accepted sample and then none for ``timeout_s`` (node clock) is silent until its next sample.
The node checks it on its publishing timer and reports a change on /diagnostics at once.

:class:`ArmSourceSelector` decides which arm stream feeds the arm estimator: the primary one
(``encoders`` or ``servo``), or the other one while the primary has been silent for longer than
``fallback_timeout_s`` (sample stamps), or both (``blend``). It counts the switches so that the
node can report them. A fallback sample offered with ``trusted=False`` (the servo stream before
its calibration against the encoders holds) is refused (``UNTRUSTED``): a stream that cannot be
trusted must not drive the arm, so the arm state then simply ends (the controller holds and
stops on its input-loss timeouts).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

__all__ = ['FEED', 'OUT_OF_ORDER', 'STANDBY', 'UNTRUSTED', 'ArmSourceSelector', 'SourceWatch']

FEED = 0
STANDBY = 1  # the fallback stream while the primary one is fresh: not fed
OUT_OF_ORDER = 2  # not newer than the previous sample of the same stream
UNTRUSTED = 3  # the fallback stream is due but cannot be trusted: not fed


class SourceWatch:
    """Last accepted sample time per source and the set of silent ones (module docstring)."""

    def __init__(self, names: Iterable[str], timeout_s: float) -> None:
        self._last = {name: -math.inf for name in names}
        self.timeout_s = _positive(timeout_s, 'timeout_s')
        self._silent: frozenset[str] = frozenset()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._last)

    def seen(self, name: str, now_s: float) -> None:
        """An accepted sample of ``name`` at ``now_s`` [s] (``KeyError`` for an unknown name)."""
        if name not in self._last:
            raise KeyError(name)
        self._last[name] = now_s

    def last_s(self, name: str) -> float:
        """Time [s] of the last accepted sample of ``name`` (``-inf``: none yet)."""
        return self._last[name]

    def check(self, now_s: float) -> bool:
        """Recompute the silent set at ``now_s`` [s]; ``True`` when it changed."""
        limit = now_s - self.timeout_s
        changed = False
        for name, last in self._last.items():
            silent = math.isfinite(last) and last < limit
            if silent != (name in self._silent):
                changed = True
                break
        if changed:
            self._silent = frozenset(
                name for name, last in self._last.items() if math.isfinite(last) and last < limit
            )
        return changed

    @property
    def silent(self) -> tuple[str, ...]:
        """Silent sources as of the last :meth:`check`, sorted."""
        return tuple(sorted(self._silent))

    def silent_for_s(self, name: str, now_s: float) -> float:
        """How long ``name`` has had no sample at ``now_s`` [s] (``inf`` if never)."""
        return now_s - self._last[name]


class ArmSourceSelector:
    """Which arm stream feeds the estimator (module docstring)."""

    STREAMS = ('encoders', 'servo')

    def __init__(self, primary: str, fallback_timeout_s: float) -> None:
        if primary not in (*self.STREAMS, 'blend'):
            raise ValueError(f"primary must be 'encoders', 'servo' or 'blend', got {primary!r}")
        self.primary = primary
        self.fallback_timeout_s = _non_negative(fallback_timeout_s, 'fallback_timeout_s')
        self._last = {name: -math.inf for name in self.STREAMS}
        #: the stream fed last ('blend' for both; '' before the first sample)
        self.feeding = ''
        self.switches = 0

    def offer(self, source: str, t_s: float, trusted: bool = True) -> int:
        """A finite, stamp-checked sample of ``source`` stamped ``t_s`` [s]: ``FEED``,
        ``STANDBY``, ``OUT_OF_ORDER`` or ``UNTRUSTED`` (``trusted`` is False and the sample is
        of the fallback stream, due because the primary is silent; the primary stream and
        ``blend`` ignore it). After a ``FEED`` that changed the stream, :attr:`feeding` names
        the new one and :attr:`switches` went up by one."""
        if t_s <= self._last[source]:
            return OUT_OF_ORDER
        self._last[source] = t_s
        if self.primary == 'blend':
            feeding = 'blend'
        else:
            primary_age_s = t_s - self._last[self.primary]
            if source != self.primary and primary_age_s <= self.fallback_timeout_s:
                # the primary one is live: it alone feeds the estimator
                return STANDBY
            if source != self.primary and not trusted:
                return UNTRUSTED
            feeding = source
        if feeding != self.feeding:
            if self.feeding:
                self.switches += 1
            self.feeding = feeding
        return FEED


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f'{name} must be finite and > 0, got {value!r}')
    return v


def _non_negative(value: float, name: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
    return v
