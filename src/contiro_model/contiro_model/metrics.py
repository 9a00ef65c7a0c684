"""Evaluation metrics for tracking, convergence, vibration and disturbance rejection.

These are the figures the paper reports (Sec. 3, Tables 2-4: RMSE, MAE, MaxAE of the tip
position, convergence of the tracking error "within 0.1-0.5 s", peak vibration acceleration in g,
vibration amplitude reduction rate, disturbance rejection rate) plus ``total_variation``, the
chattering measure used to compare ADO-RITSMC against the FNTSMC baseline.

Conventions shared by every function:

* An *error record* ``err`` is either a 1-D array ``(T,)`` of scalar errors or a 2-D array
  ``(T, k)`` of error vectors (e.g. ``k = 3`` tip-position errors in m, ``k = 2`` bending-vector
  errors in rad). Its *magnitude* at sample ``j`` is ``|err[j]|`` for 1-D input and the Euclidean
  norm ``||err[j, :]||_2`` for 2-D input. Units are those of ``err``.
* Time stamps ``t`` are a 1-D array ``(T,)`` in seconds, finite and strictly increasing.
* Empty, wrongly shaped, mismatched or non-finite input raises ``ValueError`` naming the argument.
  Nothing is clamped or silently dropped.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

STANDARD_GRAVITY_M_S2 = 9.80665
"""Conventional standard gravity g0 [m/s^2] used to express accelerations in g."""

FloatArray = NDArray[np.float64]

__all__ = [
    'STANDARD_GRAVITY_M_S2',
    'amplitude_reduction_rate',
    'convergence_time',
    'disturbance_suppression_ratio',
    'error_magnitude',
    'mae',
    'max_ae',
    'peak_vibration_g',
    'rmse',
    'steady_state_error',
    'total_variation',
]


def _as_record(x: ArrayLike, name: str) -> FloatArray:
    """Return ``x`` as a finite float array of shape (T,) or (T, k), T >= 1, k >= 1."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim not in (1, 2):
        raise ValueError(f'{name} must have shape (T,) or (T, k), got shape {arr.shape}')
    if arr.shape[0] == 0 or arr.size == 0:
        raise ValueError(f'{name} is empty (shape {arr.shape})')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def _as_time(t: ArrayLike, n: int, name: str = 't') -> FloatArray:
    """Return ``t`` as a finite, strictly increasing (T,) array with T == n."""
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f'{name} must be 1-D (T,), got shape {arr.shape}')
    if arr.shape[0] == 0:
        raise ValueError(f'{name} is empty')
    if arr.shape[0] != n:
        raise ValueError(f'{name} has {arr.shape[0]} samples but the record has {n}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} contains NaN or inf')
    if arr.shape[0] > 1 and not np.all(np.diff(arr) > 0.0):
        raise ValueError(f'{name} must be strictly increasing')
    return arr


def _positive_finite(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f'{name} must be finite and > 0, got {value!r}')
    return v


def error_magnitude(err: ArrayLike, reference: ArrayLike | None = None) -> FloatArray:
    """Per-sample error magnitude ``m[j]`` (T,), in the units of ``err``.

    With ``reference`` given, the error is ``err - reference`` (so ``err`` may be the measured
    signal); both must have the same shape. For 1-D records ``m[j] = |e[j]|``, for 2-D records
    ``m[j] = ||e[j, :]||_2`` (Euclidean norm of each row).
    """
    e = _as_record(err, 'err')
    if reference is not None:
        r = _as_record(reference, 'reference')
        if r.shape != e.shape:
            raise ValueError(f'err shape {e.shape} and reference shape {r.shape} differ')
        e = e - r
    if e.ndim == 1:
        return np.abs(e)
    out: FloatArray = np.linalg.norm(e, axis=1)
    return out


def rmse(err: ArrayLike, reference: ArrayLike | None = None) -> float:
    """Root mean square error ``sqrt( (1/T) * sum_j m[j]^2 )`` (paper Table 2, "RMSE").

    ``m[j]`` is the per-sample error magnitude (see :func:`error_magnitude`): for tip-position
    errors ``(T, 3)`` this is the RMS of the Euclidean distance between actual and reference tip.
    Every sample has equal weight (use uniformly sampled records). Units of ``err``.
    """
    m = error_magnitude(err, reference)
    return float(np.sqrt(np.mean(m * m)))


def mae(err: ArrayLike, reference: ArrayLike | None = None) -> float:
    """Mean absolute error ``(1/T) * sum_j m[j]`` (paper Table 2, "MAE"). Units of ``err``."""
    return float(np.mean(error_magnitude(err, reference)))


def max_ae(err: ArrayLike, reference: ArrayLike | None = None) -> float:
    """Maximum absolute error ``max_j m[j]`` (paper Table 2, "MaxAE"). Units of ``err``."""
    return float(np.max(error_magnitude(err, reference)))


def convergence_time(
    t: ArrayLike,
    err: ArrayLike,
    band: float,
    *,
    start_s: float | None = None,
) -> float:
    """Convergence (settling) time of an error record, in seconds.

    Definition. Let ``t0 = start_s`` (default ``t[0]``) and consider only samples with
    ``t[j] >= t0``. The convergence instant is the earliest sample time ``t[k]`` such that the
    error magnitude stays inside the band for the rest of the record::

        m[j] <= band   for every j >= k.

    The function returns ``t[k] - t0``; it is ``0.0`` when the error is inside the band from the
    first considered sample on, and ``math.inf`` when the last sample is outside the band (the
    error has not converged within the record). Band rule: ``band`` is an absolute threshold in
    the units of ``err`` (> 0); pass e.g. ``band = 0.02 * m[0]`` for a 2 % relative band. The
    boundary is inclusive (``m == band`` counts as inside). Because the condition only gets
    weaker as ``band`` grows, the result is non-increasing in ``band``. The resolution is one
    sample period (no interpolation between samples).
    """
    m = error_magnitude(err)
    tt = _as_time(t, m.shape[0])
    b = _positive_finite(band, 'band')
    t0 = float(tt[0]) if start_s is None else float(start_s)
    if not math.isfinite(t0):
        raise ValueError(f'start_s must be finite, got {start_s!r}')
    sel = tt >= t0
    if not np.any(sel):
        raise ValueError(f'start_s = {t0} is after the last sample t = {tt[-1]}')
    ts = tt[sel]
    outside = np.nonzero(m[sel] > b)[0]
    if outside.size == 0:
        return 0.0
    last_out = int(outside[-1])
    if last_out == ts.shape[0] - 1:
        return math.inf
    return float(ts[last_out + 1] - t0)


def steady_state_error(t: ArrayLike, err: ArrayLike, window_s: float) -> float:
    """Steady-state error: mean error magnitude over the final window of the record.

    Definition: the mean of ``m[j]`` over all samples with ``t[j] >= t[-1] - window_s`` (the last
    ``window_s`` seconds, both ends inclusive; at least the last sample). ``window_s`` > 0; a
    window longer than the record averages the whole record. Units of ``err``.
    """
    m = error_magnitude(err)
    tt = _as_time(t, m.shape[0])
    w = _positive_finite(window_s, 'window_s')
    sel = tt >= tt[-1] - w
    return float(np.mean(m[sel]))


def peak_vibration_g(acc_m_s2: ArrayLike, *, remove_mean: bool = False) -> float:
    """Peak vibration acceleration in units of standard gravity g0 = 9.80665 m/s^2 (Table 4).

    For a 1-D record (one acceleration axis, e.g. the tip IMU's lateral axis) the result is the
    *signed* sample with the largest magnitude, divided by g0: the paper reports "-1.0 g" this
    way. For a 2-D record ``(T, k)`` it is the largest Euclidean norm of a row divided by g0
    (non-negative). With ``remove_mean`` the record's mean (per axis) is subtracted first, which
    removes a constant gravity or bias component. Ties in magnitude pick the first sample.
    """
    a = _as_record(acc_m_s2, 'acc_m_s2')
    if remove_mean:
        a = a - np.mean(a, axis=0)
    if a.ndim == 1:
        k = int(np.argmax(np.abs(a)))
        return float(a[k] / STANDARD_GRAVITY_M_S2)
    return float(np.max(np.linalg.norm(a, axis=1)) / STANDARD_GRAVITY_M_S2)


def amplitude_reduction_rate(peak_baseline: float, peak_new: float) -> float:
    """Vibration amplitude reduction rate ``(|peak_baseline| - |peak_new|) / |peak_baseline|``.

    A fraction (multiply by 100 for %): the paper's Table 4 value 16.7 % is
    ``amplitude_reduction_rate(-1.2, -1.0)``. Signs of the peaks are ignored (amplitudes), the
    result is negative when the new peak is larger. ``peak_baseline`` must be finite and non-zero.
    """
    b = float(peak_baseline)
    n = float(peak_new)
    if not (math.isfinite(b) and math.isfinite(n)):
        raise ValueError('peak_baseline and peak_new must be finite')
    if b == 0.0:
        raise ValueError('peak_baseline must be non-zero')
    return (abs(b) - abs(n)) / abs(b)


def disturbance_suppression_ratio(disturbance: ArrayLike, residual: ArrayLike) -> float:
    """Disturbance suppression (rejection) ratio ``1 - rms(residual) / rms(disturbance)``.

    ``disturbance`` is the injected disturbance record, ``residual`` what is left of it after
    compensation (e.g. ``d - d_hat``, or the tracking error with compensation divided by the one
    without, expressed in the same units). Both must have the same shape (T,) or (T, k); ``rms``
    is the root mean square of the per-sample magnitude (see :func:`rmse`). A fraction: 1 = fully
    suppressed, 0 = no effect, negative = amplified (the paper reports "> 90 %", Table 4).
    ``rms(disturbance)`` must be non-zero.
    """
    d = _as_record(disturbance, 'disturbance')
    r = _as_record(residual, 'residual')
    if d.shape != r.shape:
        raise ValueError(f'disturbance shape {d.shape} and residual shape {r.shape} differ')
    rd = rmse(d)
    if rd == 0.0:
        raise ValueError('disturbance has zero RMS; the ratio is undefined')
    return 1.0 - rmse(r) / rd


def total_variation(signal: ArrayLike) -> float:
    """Total variation ``sum_j ||x[j+1] - x[j]||`` of a sampled signal (chattering measure).

    For a 1-D signal the terms are ``|x[j+1] - x[j]|``; for a 2-D ``(T, k)`` signal they are the
    Euclidean norms of the row differences. A single sample has total variation 0. Units of the
    signal; compare signals of equal duration and sampling rate.
    """
    x = _as_record(signal, 'signal')
    if x.shape[0] < 2:
        return 0.0
    dx = np.diff(x, axis=0)
    if x.ndim == 1:
        return float(np.sum(np.abs(dx)))
    return float(np.sum(np.linalg.norm(dx, axis=1)))
