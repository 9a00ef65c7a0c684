"""Tests for contiro_control.ado (momentum disturbance observer and adaptive gain)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contiro_control.ado import (
    AdaptiveSwitchingGain,
    MomentumDisturbanceObserver,
    compensation_torque,
)
from contiro_model.dynamics import NominalDynamics
from contiro_model.rig import load_rig

RIG = load_rig()
DYN = NominalDynamics(RIG)


def _run_exact_model(
    d_fn: object, steps: int = 150, dt: float = 0.01, gain: float = 10.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plant = nominal model + d(t); the arm swings under a varying torque."""
    assert callable(d_fn)
    obs = MomentumDisturbanceObserver(DYN, gain)
    u = np.array([0.4, -0.3])
    du = np.array([0.5, 1.0])
    obs.reset(u, du)
    ts, ds, dhs = [], [], []
    for k in range(steps):
        t = k * dt
        tau = np.array([0.5 * math.sin(3 * t), 0.4 * math.cos(2 * t)])  # moves the state
        for j in range(4):
            u, du = DYN.rk4_step(u, du, tau + d_fn(t + j * dt / 4), dt / 4)
        dh = obs.update(u, du, tau, dt)
        ts.append(t + dt)
        ds.append(d_fn(t + dt))
        dhs.append(dh)
    return np.array(ts), np.array(ds), np.array(dhs)


def test_constant_disturbance_error_decays_exponentially() -> None:
    d0 = np.array([0.08, -0.05])
    t, d, dh = _run_exact_model(lambda t: d0)
    err = np.linalg.norm(d - dh, axis=1)
    # d(e)/dt = -G e  =>  |e(t)| = |d0| exp(-G t) (the state moves all the time; the
    # trapezoidal average over a period costs < 1 % of |d0|)
    expected = np.linalg.norm(d0) * np.exp(-10.0 * t)
    np.testing.assert_allclose(err, expected, atol=1e-2 * np.linalg.norm(d0))
    assert err[-1] < 2e-3 * np.linalg.norm(d0)  # floor: trapezoidal rule on a swinging arm


def test_slow_disturbance_tracked_with_first_order_lag() -> None:
    def d_fn(t: float) -> np.ndarray:
        return np.array([0.05 * math.sin(1.5 * t), 0.03])

    t, d, dh = _run_exact_model(d_fn, steps=200)
    # the error of a first-order observer on a sinusoid of w = 1.5: |e| <= |d_dot| / G
    tail = t > 0.6
    assert np.max(np.abs(d[tail] - dh[tail])) < 0.05 * 1.5 / 10.0 * 1.05


def test_zero_gain_switches_observer_off() -> None:
    _, _, dh = _run_exact_model(lambda t: np.array([0.1, 0.1]), steps=20, gain=0.0)
    assert not np.any(dh)


def test_observer_input_checks() -> None:
    obs = MomentumDisturbanceObserver(DYN)
    assert obs.gain_per_s == RIG.ado_observer_gain
    with pytest.raises(ValueError):
        MomentumDisturbanceObserver(DYN, -1.0)
    obs.reset(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match='du'):
        obs.update(np.zeros(2), np.array([np.nan, 0.0]), np.zeros(2), 0.01)
    with pytest.raises(ValueError, match='dt_s'):
        obs.update(np.zeros(2), np.zeros(2), np.zeros(2), 0.0)


def test_adaptive_gain_grows_outside_layer_leaks_inside_and_is_projected() -> None:
    gain = AdaptiveSwitchingGain(step_delta=10.0, leakage_per_s=1.0, phi_max=3.0)
    assert gain.value == 0.0
    v1 = gain.update(s_norm=1.0, boundary=0.1, kappa=0.5, dt_s=0.1)
    assert v1 == pytest.approx(0.5)  # delta kappa |s| dt
    for _ in range(100):
        gain.update(s_norm=5.0, boundary=0.1, kappa=1.0, dt_s=0.1)
    assert gain.value == 3.0  # projection onto [0, phi_max]
    v_in = gain.update(s_norm=0.05, boundary=0.1, kappa=1.0, dt_s=0.1)
    assert v_in == pytest.approx(3.0 * math.exp(-0.1))
    gain.reset()
    assert gain.value == 0.0
    with pytest.raises(ValueError):
        gain.update(s_norm=float('nan'), boundary=0.1, kappa=1.0, dt_s=0.1)
    with pytest.raises(ValueError):
        AdaptiveSwitchingGain(phi_max=1.0, phi_initial=2.0)


def test_compensation_torque_eq14() -> None:
    out = compensation_torque(np.array([0.1, -0.2]), 2.0, np.array([0.01, 0.0]), lambda_a=0.5)
    np.testing.assert_allclose(out, [-0.05 - 0.02, 0.1])
