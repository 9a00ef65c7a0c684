"""Tests for contiro_model.metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import metrics

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(c=finite, n=st.integers(min_value=1, max_value=200))
def test_constant_error_gives_that_constant(c: float, n: int) -> None:
    err = np.full(n, c)
    assert metrics.rmse(err) == pytest.approx(abs(c), rel=1e-12, abs=1e-12)
    assert metrics.mae(err) == pytest.approx(abs(c), rel=1e-12, abs=1e-12)
    assert metrics.max_ae(err) == pytest.approx(abs(c), rel=1e-12, abs=1e-12)


def test_vector_errors_use_euclidean_row_norm() -> None:
    err = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    assert metrics.max_ae(err) == pytest.approx(5.0)
    assert metrics.mae(err) == pytest.approx(2.5)
    assert metrics.rmse(err) == pytest.approx(math.sqrt(12.5))


def test_reference_argument_is_subtracted() -> None:
    actual = np.array([1.0, 2.0, 3.0])
    ref = np.array([1.0, 1.0, 1.0])
    assert metrics.rmse(actual, ref) == pytest.approx(math.sqrt(5.0 / 3.0))
    with pytest.raises(ValueError, match='differ'):
        metrics.rmse(actual, ref[:2])


@settings(max_examples=60, deadline=None)
@given(
    data=st.lists(finite, min_size=1, max_size=100),
)
def test_rmse_mae_max_ordering(data: list[float]) -> None:
    e = np.array(data)
    assert metrics.mae(e) <= metrics.rmse(e) * (1 + 1e-12) + 1e-12
    assert metrics.rmse(e) <= metrics.max_ae(e) * (1 + 1e-12) + 1e-12


@pytest.mark.parametrize('fn', [metrics.rmse, metrics.mae, metrics.max_ae, metrics.total_variation])
@pytest.mark.parametrize(
    'bad', [np.array([]), np.array([1.0, np.nan]), np.array([np.inf]), np.zeros((2, 2, 2))]
)
def test_bad_records_raise(fn: object, bad: np.ndarray) -> None:
    assert callable(fn)
    with pytest.raises(ValueError):
        fn(bad)


def test_convergence_time_exponential_decay() -> None:
    t = np.linspace(0.0, 2.0, 2001)
    err = np.exp(-t / 0.1)
    # |e| <= 0.01 from t = 0.1 ln(100) = 0.4605 s on; resolution 1 ms
    assert metrics.convergence_time(t, err, 0.01) == pytest.approx(0.1 * math.log(100), abs=1e-3)


def test_convergence_time_ignores_early_entries_that_leave_again() -> None:
    t = np.arange(6, dtype=float)
    err = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    assert metrics.convergence_time(t, err, 0.5) == 3.0
    assert metrics.convergence_time(t, err, 2.0) == 0.0
    assert metrics.convergence_time(t, np.array([0, 0, 0, 0, 0, 1.0]), 0.5) == math.inf
    assert metrics.convergence_time(t, err, 0.5, start_s=2.0) == 1.0


@settings(max_examples=60, deadline=None)
@given(
    data=st.lists(st.floats(min_value=0, max_value=10), min_size=1, max_size=60),
    b1=st.floats(min_value=1e-3, max_value=10),
    b2=st.floats(min_value=1e-3, max_value=10),
)
def test_convergence_time_monotone_in_band(data: list[float], b1: float, b2: float) -> None:
    t = np.arange(len(data), dtype=float) * 0.01
    lo, hi = sorted((b1, b2))
    assert metrics.convergence_time(t, data, hi) <= metrics.convergence_time(t, data, lo)


def test_convergence_time_input_checks() -> None:
    t = np.array([0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match='samples'):
        metrics.convergence_time(t[:2], [1.0, 2.0, 3.0], 0.1)
    with pytest.raises(ValueError, match='increasing'):
        metrics.convergence_time([0.0, 0.0, 1.0], [1.0, 2.0, 3.0], 0.1)
    with pytest.raises(ValueError, match='band'):
        metrics.convergence_time(t, [1.0, 2.0, 3.0], 0.0)
    with pytest.raises(ValueError, match='start_s'):
        metrics.convergence_time(t, [1.0, 2.0, 3.0], 0.1, start_s=5.0)


def test_steady_state_error_final_window() -> None:
    t = np.linspace(0.0, 10.0, 101)
    err = np.where(t < 8.0, 5.0, 0.2)
    assert metrics.steady_state_error(t, err, 1.0) == pytest.approx(0.2)
    assert metrics.steady_state_error(t, err, 100.0) == pytest.approx(np.mean(err))
    with pytest.raises(ValueError, match='window_s'):
        metrics.steady_state_error(t, err, -1.0)


def test_peak_vibration_signed_and_vector() -> None:
    g = metrics.STANDARD_GRAVITY_M_S2
    acc = np.array([0.3 * g, -1.0 * g, 0.9 * g])
    assert metrics.peak_vibration_g(acc) == pytest.approx(-1.0)
    acc3 = np.array([[0.0, 3.0 * g, 4.0 * g], [g, 0.0, 0.0]])
    assert metrics.peak_vibration_g(acc3) == pytest.approx(5.0)
    assert metrics.peak_vibration_g(acc + 7.0, remove_mean=True) == pytest.approx(
        metrics.peak_vibration_g(acc - np.mean(acc))
    )


def test_amplitude_reduction_rate_paper_table4() -> None:
    assert metrics.amplitude_reduction_rate(-1.2, -1.0) == pytest.approx(1 / 6)
    assert metrics.amplitude_reduction_rate(1.0, 2.0) == pytest.approx(-1.0)
    with pytest.raises(ValueError):
        metrics.amplitude_reduction_rate(0.0, 1.0)
    with pytest.raises(ValueError):
        metrics.amplitude_reduction_rate(float('nan'), 1.0)


def test_disturbance_suppression_ratio() -> None:
    t = np.linspace(0, 1, 1000)
    d = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)], axis=1)
    assert metrics.disturbance_suppression_ratio(d, 0.1 * d) == pytest.approx(0.9)
    assert metrics.disturbance_suppression_ratio(d, np.zeros_like(d)) == pytest.approx(1.0)
    assert metrics.disturbance_suppression_ratio(d, d) == pytest.approx(0.0)
    with pytest.raises(ValueError, match='differ'):
        metrics.disturbance_suppression_ratio(d, d[:, :1])
    with pytest.raises(ValueError, match='zero RMS'):
        metrics.disturbance_suppression_ratio(np.zeros(3), np.zeros(3))


def test_total_variation() -> None:
    assert metrics.total_variation([0.0, 1.0, -1.0, 2.0]) == pytest.approx(6.0)
    assert metrics.total_variation([5.0]) == 0.0
    assert metrics.total_variation([[0.0, 0.0], [3.0, 4.0]]) == pytest.approx(5.0)


@settings(max_examples=40, deadline=None)
@given(data=st.lists(finite, min_size=2, max_size=50), c=finite)
def test_total_variation_shift_invariant_and_bounded(data: list[float], c: float) -> None:
    x = np.array(data)
    tv = metrics.total_variation(x)
    assert tv == pytest.approx(metrics.total_variation(x + c), rel=1e-9, abs=1e-6)
    assert tv >= np.max(x) - np.min(x) - 1e-9
