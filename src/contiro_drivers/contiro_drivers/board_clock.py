"""Stamps from a sensor board's own clock, mapped onto the host's clock (ROS-free).

Every sensor-board frame carries the board's microsecond counter (``board_time_us``, a u32
that wraps every ~71.6 min; board_protocol). A receipt stamp carries the host's read jitter
(USB polling, scheduling) and, on sim time, whether the driver had taken the newest /clock
before the frame's bytes: in a lockstep run a frame read just before its clock update was
stamped a whole control period early, two samples then shared a stamp and the next pair were
two periods apart. The board's counter has neither problem; what it lacks is the host's time
base, which this class estimates.

The mapping is ``stamp = board time + offset``. The offset is the smallest ``receipt - board
time`` seen (the frame that travelled fastest: no frame arrives before it was sampled), so a
late read never moves a stamp. A board clock slower than the host's makes that difference
grow; the offset may therefore rise by ``drift_ppm`` of the board time elapsed, and the next
fast frame pulls it down again. A board time that jumps back, or ahead by more than
``max_gap_s`` (a reboot, a reconnect after a long unplug), starts the mapping over from that
frame. Stamps strictly increase (1 ns steps if the board repeats a time).

A receipt can be too *early* only when the host clock lags: on sim time, a driver whose /clock
had not been taken for a while (a start-up stall of its executor) stamped frames a quarter
second early, the minimum locked onto that, and every later stamp was 0.25 s old (the
controller held for the state's age and stopped commanding). So a mapping whose stamps stay
more than ``max_lag_s`` behind the receipts for ``relock_after_s`` of board time starts over
from the current frame (``relocks``): a late read is a few ms, never that long.
"""

from __future__ import annotations

__all__ = ['BOARD_TIME_WRAP_US', 'BoardClock']

BOARD_TIME_WRAP_US = 1 << 32


class BoardClock:
    """``stamp_ns(board_time_us, receipt_ns)`` for one board's frames, in order."""

    def __init__(
        self,
        *,
        drift_ppm: float = 200.0,
        max_gap_s: float = 1.0,
        max_lag_s: float = 0.1,
        relock_after_s: float = 1.0,
    ) -> None:
        if not 0.0 <= drift_ppm <= 1e4:
            raise ValueError(f'drift_ppm must be in [0, 1e4], got {drift_ppm!r}')
        if not 0.0 < max_gap_s < BOARD_TIME_WRAP_US * 1e-6 / 2:
            raise ValueError(f'max_gap_s must be in (0, ~2147 s), got {max_gap_s!r}')
        if not 0.0 < max_lag_s <= 10.0:
            raise ValueError(f'max_lag_s must be in (0, 10] s, got {max_lag_s!r}')
        if not 0.0 < relock_after_s <= 60.0:
            raise ValueError(f'relock_after_s must be in (0, 60] s, got {relock_after_s!r}')
        self.drift_ppm = float(drift_ppm)
        self._max_gap_us = round(max_gap_s * 1e6)
        self._max_lag_ns = round(max_lag_s * 1e9)
        self._relock_ns = round(relock_after_s * 1e9)
        self._lagging_since_ns: int | None = None  # board time the stamps fell behind
        self.relocks = 0
        self._raw_us: int | None = None
        self._board_ns = 0  # unwrapped board time since the mapping started
        self._offset_ns = 0
        self._last_stamp_ns: int | None = None
        self.restarts = 0

    def reset(self) -> None:
        """Forget the mapping (a reconnect: the next frame starts it over)."""
        self._raw_us = None

    @property
    def offset_ns(self) -> int:
        """Host time minus unwrapped board time [ns] of the current mapping."""
        return self._offset_ns

    def stamp_ns(self, board_time_us: int, receipt_ns: int) -> int:
        """The host-clock stamp [ns] of a frame with ``board_time_us`` read at ``receipt_ns``."""
        raw = int(board_time_us) % BOARD_TIME_WRAP_US
        previous = self._raw_us
        delta_us = None if previous is None else (raw - previous) % BOARD_TIME_WRAP_US
        if delta_us is None or delta_us > self._max_gap_us:
            if previous is not None:
                self.restarts += 1
            self._board_ns = 0
            self._offset_ns = receipt_ns
        else:
            self._board_ns += delta_us * 1000
            # a slower board clock: let the offset follow it up, at most drift_ppm
            self._offset_ns += round(delta_us * 1e-3 * self.drift_ppm)
            self._offset_ns = min(self._offset_ns, receipt_ns - self._board_ns)
        self._raw_us = raw
        stamp = self._board_ns + self._offset_ns
        if receipt_ns - stamp <= self._max_lag_ns:
            self._lagging_since_ns = None
        elif self._lagging_since_ns is None:
            self._lagging_since_ns = self._board_ns
        elif self._board_ns - self._lagging_since_ns >= self._relock_ns:
            # the offset came from receipts on a lagging clock: map from this frame again
            self._offset_ns = receipt_ns - self._board_ns
            stamp = receipt_ns
            self._lagging_since_ns = None
            self.relocks += 1
        last = self._last_stamp_ns
        if last is not None and stamp <= last and stamp > last - self._max_gap_us * 1000:
            stamp = last + 1
        self._last_stamp_ns = stamp
        return stamp
