"""The numpy Savitzky-Golay smoother and the stdlib chance quantile against scipy (the oracle)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import savgol_filter
from scipy.special import ndtri

from contiro_planner.problem import chance_quantile
from contiro_planner.sto_mpc import noise_filter_matrix, savgol_smooth

# Against scipy to 1e-12 (times the input scale) for polynomial orders <= 4 (the planner uses
# 2): at higher orders scipy's 'interp' edges (polyfit on 0..window-1) lose digits themselves
# (~1e-9 at window 11, order 10, where the exact answer is the input), see test_full_order.
TOL = 1e-12
MAX_ORDER = 4


@st.composite
def _case(draw: st.DrawFn) -> tuple[np.ndarray, int, int]:
    half = draw(st.integers(1, 5))
    window = 2 * half + 1
    order = draw(st.integers(0, min(window - 1, MAX_ORDER)))
    n = draw(st.integers(window, 40))
    cols = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    scale = draw(st.sampled_from([1e-3, 1.0, 50.0]))
    x = scale * np.random.default_rng(seed).standard_normal((n, cols))
    return x, window, order


@settings(max_examples=200, deadline=None)
@given(_case(), st.sampled_from(['nearest', 'interp']))
def test_matches_scipy(case: tuple[np.ndarray, int, int], mode: str) -> None:
    x, window, order = case
    expected = savgol_filter(x, window, order, axis=0, mode=mode)
    got = savgol_smooth(x, window, order, mode)
    scale = max(1.0, float(np.max(np.abs(x))))
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=TOL * scale)


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_nearest_short_input(half: int, seed: int) -> None:
    """'nearest' accepts inputs shorter than the window (as scipy)."""
    window = 2 * half + 1
    x = np.random.default_rng(seed).standard_normal((max(1, window - 2), 2))
    expected = savgol_filter(x, window, 2 if window > 2 else 0, axis=0, mode='nearest')
    got = savgol_smooth(x, window, 2 if window > 2 else 0, 'nearest')
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=TOL)


def test_polynomial_is_kept() -> None:
    """A polynomial of degree <= order passes through unchanged (interp edges included)."""
    t = np.linspace(-1.0, 2.0, 21)[:, None]
    x = 0.3 - 1.2 * t + 0.7 * t**2
    np.testing.assert_allclose(savgol_smooth(x, 7, 2, 'interp'), x, atol=1e-12)


@pytest.mark.parametrize('mode', ['nearest', 'interp'])
def test_full_order(mode: str) -> None:
    """order = window - 1: the fit interpolates the window, the output is the input."""
    x = np.random.default_rng(3).standard_normal((18, 2))
    for window in (3, 7, 11):
        np.testing.assert_allclose(savgol_smooth(x, window, window - 1, mode), x, atol=1e-13)


def test_filter_matrix_matches_scipy() -> None:
    for steps in (5, 8, 20, 21):
        win = min(5, steps if steps % 2 else steps - 1)
        expected = savgol_filter(np.eye(steps), win, 2, axis=0, mode='interp')
        expected /= np.linalg.norm(expected, axis=1, keepdims=True)
        got = noise_filter_matrix('savgol', steps, 0.7, 5, 2)
        np.testing.assert_allclose(got, expected, rtol=0.0, atol=TOL)


def test_bad_arguments() -> None:
    x = np.zeros((10, 2))
    with pytest.raises(ValueError):
        savgol_smooth(x, 4, 2, 'nearest')
    with pytest.raises(ValueError):
        savgol_smooth(x, 5, 5, 'nearest')
    with pytest.raises(ValueError):
        savgol_smooth(x, 5, 2, 'mirror')
    with pytest.raises(ValueError):
        savgol_smooth(x[:3], 5, 2, 'interp')


@settings(max_examples=200, deadline=None)
@given(st.floats(0.5, 0.999999))
def test_chance_quantile_matches_ndtri(confidence: float) -> None:
    assert chance_quantile(confidence) == pytest.approx(float(ndtri(confidence)), abs=1e-12)


def test_chance_quantile_95() -> None:
    assert chance_quantile(0.975) == pytest.approx(1.959963984540054, abs=1e-12)
