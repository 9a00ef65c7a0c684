"""Super-twisting differentiator: gains, implicit discretisation, vectorisation, convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import metrics
from contiro_perception.super_twisting import (
    SuperTwistingDifferentiator,
    levant_gains,
    sto_step_explicit,
    sto_step_implicit,
)


def test_levant_gains() -> None:
    l1, l2 = levant_gains(4.0)
    assert float(l1) == pytest.approx(3.0)  # 1.5 sqrt(4)
    assert float(l2) == pytest.approx(4.4)  # 1.1 * 4
    l1v, l2v = levant_gains([1.0, 0.01])
    np.testing.assert_allclose(l1v, [1.5, 0.15])
    np.testing.assert_allclose(l2v, [1.1, 0.011])
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            levant_gains(bad)


@settings(max_examples=200, deadline=None)
@given(
    z0=st.floats(-1.0, 1.0),
    z1=st.floats(-1.0, 1.0),
    f=st.floats(-1.0, 1.0),
    h=st.floats(1e-3, 1.0),
    lb=st.floats(1e-3, 100.0),
)
def test_implicit_step_solves_the_implicit_equations(
    z0: float, z1: float, f: float, h: float, lb: float
) -> None:
    """z0+ = z0 + h(-l1 sqrt|e+| sgn + z1+), z1+ = z1 - h l2 s, s in Sgn(e+), e+ = z0+ - f."""
    l1, l2 = (float(x) for x in levant_gains(lb))
    z0n, z1n = (float(x) for x in sto_step_implicit(z0, z1, f, h, l1, l2))
    e = z0n - f
    s = (z1 - z1n) / (h * l2)
    tol = 1e-9 * (1.0 + abs(z0) + abs(z1) + abs(f) + h * l2)
    if abs(e) > 1e-12:
        assert s == pytest.approx(math.copysign(1.0, e), abs=1e-6)
    else:
        assert -1.0 - 1e-9 <= s <= 1.0 + 1e-9
    resid = z0n - (z0 + h * (-l1 * math.sqrt(abs(e)) * math.copysign(1.0, e) + z1n))
    assert abs(resid) <= tol


def test_vectorised_equals_per_dimension_scalar_runs() -> None:
    rng = np.random.default_rng(3)
    n, shape = 200, (3, 2)
    lb = np.array([[0.5, 1.0], [2.0, 4.0], [0.1, 8.0]])
    signal = np.cumsum(rng.normal(size=(n, *shape)) * 0.01, axis=0)
    dts = rng.uniform(0.01, 0.2, n)
    vec = SuperTwistingDifferentiator(lb, shape)
    vec.reset(signal[0])
    out = np.zeros((n, *shape))
    for k in range(1, n):
        out[k] = vec.step(signal[k], float(dts[k]))[1]
    for i in range(shape[0]):
        for j in range(shape[1]):
            sc = SuperTwistingDifferentiator(lb[i, j])
            sc.reset(signal[0, i, j])
            for k in range(1, n):
                z1 = sc.step(signal[k, i, j], float(dts[k]))[1]
                assert float(z1) == out[k, i, j]  # bit-identical


def test_finite_time_convergence_noise_free() -> None:
    """f = 0.5 a t^2 + b t with |f''| = a <= L: finite-time convergence to the O(L h) accuracy.

    In the sliding phase the implicit scheme gives z0 = f_k and z1 = (f_k - f_{k-1}) / h, i.e.
    the error settles *exactly* at -a h / 2 (Levant's sampled accuracy O(L h)), no chattering.
    """
    a_acc, lb, h = 0.8, 1.0, 0.01
    d = SuperTwistingDifferentiator(lb)
    d.reset(0.0, 1.0)  # derivative error 0.8 at t = 0 (f'(0) = 0.2)
    t = np.arange(1, 600) * h
    z1 = np.array([float(d.step(0.5 * a_acc * tk**2 + 0.2 * tk, h)[1]) for tk in t])
    err = z1 - (a_acc * t + 0.2)
    tc = metrics.convergence_time(t, err + 0.5 * a_acc * h, 1e-9)
    assert tc < 4.0
    assert metrics.total_variation(err[t > tc + 0.1]) < 1e-9
    assert abs(err[-1]) == pytest.approx(0.5 * a_acc * h, rel=1e-6)


def test_implicit_does_not_chatter_at_large_steps_where_explicit_does() -> None:
    """Constant-velocity signal at a 0.1 s step with L = 50: implicit settles exactly, the
    explicit scheme keeps switching with an amplitude ~ h * 1.1 L = 5.5 m/s."""
    lb, h, v = 50.0, 0.1, 0.3
    l1, l2 = levant_gains(lb)
    zi = (np.array(0.0), np.array(0.0))
    ze = (np.array(0.0), np.array(0.0))
    zi_hist, ze_hist = [], []
    for k in range(1, 200):
        f = v * k * h
        zi = sto_step_implicit(zi[0], zi[1], f, h, l1, l2)
        ze = sto_step_explicit(ze[0], ze[1], f, h, l1, l2)
        zi_hist.append(float(zi[1]))
        ze_hist.append(float(ze[1]))
    zi_arr, ze_arr = np.array(zi_hist[100:]), np.array(ze_hist[100:])
    assert np.max(np.abs(zi_arr - v)) < 1e-9
    assert metrics.total_variation(zi_arr) < 1e-9
    assert np.max(np.abs(ze_arr - v)) > 1.0
    assert metrics.total_variation(ze_arr) > 100.0


def test_variable_step_and_coast() -> None:
    d = SuperTwistingDifferentiator(1.0, (2,))
    d.reset([0.0, 1.0], [0.5, -0.5])
    z0, z1 = d.coast(0.2)
    np.testing.assert_allclose(z0, [0.1, 0.9])
    np.testing.assert_allclose(z1, [0.5, -0.5])
    # A long gap (dropout) then a sample exactly on the coasted line: stays on it.
    z0, z1 = d.step([0.1 + 0.5 * 1.3, 0.9 - 0.5 * 1.3], 1.3)
    np.testing.assert_allclose(z1, [0.5, -0.5], atol=1e-12)
    with pytest.raises(ValueError):
        d.step([0.0, 0.0], 0.0)
    with pytest.raises(ValueError):
        d.step([0.0, math.nan], 0.1)
    with pytest.raises(ValueError):
        d.step([0.0], 0.1)
    with pytest.raises(ValueError):
        d.coast(-0.1)
    with pytest.raises(ValueError):
        SuperTwistingDifferentiator(1.0, discretisation='rk4')  # type: ignore[arg-type]


@settings(max_examples=100, deadline=None)
@given(
    samples=st.lists(
        st.tuples(st.floats(1e-4, 5.0), st.floats(-1e3, 1e3)), min_size=1, max_size=50
    ),
    lb=st.floats(1e-4, 1e3),
)
def test_differentiator_outputs_finite(samples: list[tuple[float, float]], lb: float) -> None:
    d = SuperTwistingDifferentiator(lb, (1,))
    d.reset([0.0])
    for h, f in samples:
        z0, z1 = d.step([f], h)
        assert np.all(np.isfinite(z0)) and np.all(np.isfinite(z1))
