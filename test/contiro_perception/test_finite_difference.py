"""Filtered finite-difference baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contiro_perception.finite_difference import (
    FiniteDifferenceObstacleEstimator,
    low_pass_coefficient,
)


def test_low_pass_coefficient() -> None:
    assert low_pass_coefficient(1.0, 0.0) == 0.0
    assert low_pass_coefficient(1.0, 0.1) == pytest.approx(1.0 - math.exp(-0.2 * math.pi))
    assert low_pass_coefficient(1.0, 100.0) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        FiniteDifferenceObstacleEstimator(cutoff_hz=0.0)


def test_first_order_response_to_a_velocity_step() -> None:
    """Noise-free: v_k - v_true decays by exp(-2 pi f_c dt) per sample, for irregular dt."""
    fc = 0.5
    fd = FiniteDifferenceObstacleEstimator(cutoff_hz=fc, initial_velocity_m_s=[0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    t, err = 0.0, -0.3
    fd.update(t, [0.0, 0.0, 0.0])
    for _ in range(30):
        dt = float(rng.uniform(0.04, 0.2))
        t += dt
        fd.update(t, [0.3 * t, 0.0, 0.0])
        err *= math.exp(-2.0 * math.pi * fc * dt)
        assert fd.state.velocity_m_s[0] - 0.3 == pytest.approx(err, abs=1e-12)
    assert fd.state.position_m[0] == pytest.approx(0.3 * t)
