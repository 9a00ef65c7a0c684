"""12-bit absolute encoder counts -> unwrapped angles in radians (encoder board channels).

ROS-free. Each channel reports a raw count c in 0..4095 (one revolution). The angle is

    angle_rad = direction * (C - offset_counts) * 2*pi / 4096

where C is the multi-turn count tracked by unwrapping: between two samples the count is
assumed to have moved by the *shortest* step, d = ((c_new - c_old + 2048) mod 4096) - 2048,
so d is in [-2048, 2047].

Speed limit: the shortest-step rule is unambiguous only while the shaft turns less than half a
revolution between two *processed* samples, i.e. for |omega| < pi * f_s rad/s (= f_s / 2 rev/s,
the Nyquist limit), f_s being the rate at which samples reach :meth:`EncoderUnwrapper.update`.
At the encoder board's 100 Hz that is 314 rad/s (3000 rpm); a lost frame halves the effective
f_s for that step, and a faulted sample (skipped) does the same. Faster motion aliases into a
wrong turn count, silently; keep a margin (the arm's joints turn far slower).

The first valid sample of each channel picks the turn so that the angle is in [-pi, pi)
(the arm starts near its straight pose); :meth:`EncoderUnwrapper.reset` re-arms that.

(No paper equation is implemented here; this is device plumbing.)
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from typing import Final

import numpy as np
import numpy.typing as npt

__all__ = [
    'COUNTS_PER_REV',
    'RAD_PER_COUNT',
    'EncoderUnwrapper',
    'max_trackable_speed_rad_s',
    'shortest_step',
    'unwrap_counts',
]

COUNTS_PER_REV: Final = 4096
HALF_REV: Final = COUNTS_PER_REV // 2
RAD_PER_COUNT: Final = 2.0 * math.pi / COUNTS_PER_REV

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def max_trackable_speed_rad_s(sample_rate_hz: float) -> float:
    """Upper bound on |omega| the shortest-step unwrap tolerates: pi * f_s (half a turn per
    sample). Raises ValueError for a non-positive or non-finite rate."""
    if not math.isfinite(sample_rate_hz) or sample_rate_hz <= 0:
        raise ValueError(f'sample_rate_hz must be finite and > 0, got {sample_rate_hz}')
    return math.pi * sample_rate_hz


def _counts(raw: npt.ArrayLike, name: str = 'counts') -> IntArray:
    a = np.asarray(raw)
    if a.dtype.kind not in 'iu':
        raise ValueError(f'{name} must be integers, got dtype {a.dtype}')
    a = a.astype(np.int64)
    if a.size and (int(a.min()) < 0 or int(a.max()) >= COUNTS_PER_REV):
        raise ValueError(f'{name} must be in [0, {COUNTS_PER_REV - 1}]')
    return a


def shortest_step(new: npt.ArrayLike, old: npt.ArrayLike) -> IntArray:
    """Shortest signed step from ``old`` to ``new`` counts (mod 4096), in [-2048, 2047]."""
    d = np.asarray(new, dtype=np.int64) - np.asarray(old, dtype=np.int64)
    result: IntArray = (d + HALF_REV) % COUNTS_PER_REV - HALF_REV
    return result


def unwrap_counts(counts: npt.ArrayLike, initial: npt.ArrayLike | None = None) -> IntArray:
    """Batch unwrap of a count sequence ``(T, ...)`` along axis 0 (shortest-step rule).

    Returns multi-turn counts; the first row equals ``counts[0]`` unless ``initial`` (the
    multi-turn count of the sample before ``counts[0]``) is given, in which case the first row
    is ``initial + shortest_step(counts[0], initial)``.
    """
    c = _counts(counts)
    if c.ndim == 0 or c.shape[0] == 0:
        raise ValueError('counts must have a leading time axis with at least one sample')
    steps = shortest_step(c[1:], c[:-1])
    if initial is None:
        first = c[0]
    else:
        init = np.asarray(initial, dtype=np.int64)
        first = init + shortest_step(c[0], init % COUNTS_PER_REV)
    out: IntArray = np.concatenate(
        [first[np.newaxis], first + np.cumsum(steps, axis=0, dtype=np.int64)], axis=0
    )
    return out


class EncoderUnwrapper:
    """Multi-turn tracker for ``n_channels`` 12-bit absolute encoders.

    Parameters: ``offsets_counts`` (raw count that means 0 rad, per channel, 0..4095) and
    ``directions`` (+1 or -1 per channel). Call :meth:`update` once per ENCODERS frame with
    the counts and (optionally) the fault flags; it returns the angles in rad. A faulted
    channel keeps its last angle and does not advance its tracking state (see the module
    docstring for the speed limit this implies).

    The state is kept in plain Python ints: with 4 channels the per-frame step is a handful of
    integer operations, which numpy's per-call overhead would multiply several times over
    (the 100 Hz driver path uses :meth:`update_sample`; :meth:`update` validates array-likes
    and runs the same step; :func:`unwrap_counts` is the batch numpy oracle the tests hold
    both to).
    """

    def __init__(
        self,
        n_channels: int,
        offsets_counts: Sequence[int] | None = None,
        directions: Sequence[int] | None = None,
    ) -> None:
        if not isinstance(n_channels, int) or n_channels < 1:
            raise ValueError(f'n_channels must be a positive int, got {n_channels!r}')
        offs = np.zeros(n_channels, dtype=np.int64) if offsets_counts is None else offsets_counts
        offsets = _counts(offs, 'offsets_counts')
        if offsets.shape != (n_channels,):
            raise ValueError(f'offsets_counts must have {n_channels} entries')
        dirs = np.ones(n_channels, dtype=np.int64) if directions is None else directions
        d = np.asarray(dirs)
        if d.shape != (n_channels,) or not np.all((d == 1) | (d == -1)):
            raise ValueError(f'directions must be {n_channels} values of +1 or -1')
        self.n_channels = n_channels
        self._offsets = [int(v) for v in offsets]
        self._directions = [int(v) for v in d]
        self._last_raw = [0] * n_channels
        self._multi = [0] * n_channels  # unwrapped count minus offset
        self._initialised = [False] * n_channels
        #: The current angles [rad], updated in place by :meth:`update_sample`.
        self.angles = array.array('d', [0.0] * n_channels)

    def reset(self) -> None:
        """Forget the tracking state; the next valid sample re-initialises each channel."""
        n = self.n_channels
        self._initialised[:] = [False] * n
        self._multi[:] = [0] * n
        self._last_raw[:] = [0] * n
        self.angles[:] = array.array('d', [0.0] * n)

    @property
    def initialised(self) -> BoolArray:
        """Per channel: has a valid sample been seen since construction/reset."""
        return np.array(self._initialised, dtype=bool)

    @property
    def unwrapped_counts(self) -> IntArray:
        """Multi-turn count relative to the offset, per channel (before the direction sign)."""
        return np.array(self._multi, dtype=np.int64)

    @property
    def turns(self) -> IntArray:
        """Whole signed revolutions of each channel's angle (floor of angle / 2pi)."""
        signed = np.array(self._directions, dtype=np.int64) * self.unwrapped_counts
        result: IntArray = np.floor_divide(signed, COUNTS_PER_REV)
        return result

    def angles_rad(self) -> FloatArray:
        """Current angles (rad); 0.0 for channels never initialised."""
        return np.array(self.angles, dtype=np.float64)

    def update_sample(
        self, counts: Sequence[int], faults: Sequence[bool] | None = None
    ) -> array.array[float]:
        """One sample, unchecked: ``counts`` are n ints in 0..4095 (the board decoder masks
        them to 12 bits), ``faults`` n flags. Returns :attr:`angles` (updated in place: copy
        it to keep a sample)."""
        multi, last, init = self._multi, self._last_raw, self._initialised
        angles, directions = self.angles, self._directions
        for k in range(self.n_channels):
            if faults is not None and faults[k]:
                continue
            c = counts[k]
            if init[k]:
                multi[k] += (c - last[k] + HALF_REV) % COUNTS_PER_REV - HALF_REV
            else:
                # First sample: the turn that puts (raw - offset) in [-2048, 2047].
                multi[k] = (c - self._offsets[k] + HALF_REV) % COUNTS_PER_REV - HALF_REV
                init[k] = True
            last[k] = c
            angles[k] = float(directions[k] * multi[k]) * RAD_PER_COUNT
        return angles

    def update(self, counts: npt.ArrayLike, faults: npt.ArrayLike | None = None) -> FloatArray:
        """Process one sample of all channels; returns the angles in rad, shape (n,).

        Raises ValueError on a wrong shape or counts outside 0..4095 (nothing is updated then).
        """
        c = _counts(counts)
        if c.shape != (self.n_channels,):
            raise ValueError(f'counts must have shape ({self.n_channels},), got {c.shape}')
        f: list[bool] | None = None
        if faults is not None:
            fa = np.asarray(faults, dtype=bool)
            if fa.shape != (self.n_channels,):
                raise ValueError(f'faults must have shape ({self.n_channels},), got {fa.shape}')
            f = [bool(v) for v in fa]
        self.update_sample([int(v) for v in c], f)
        return self.angles_rad()
