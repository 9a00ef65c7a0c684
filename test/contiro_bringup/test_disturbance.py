"""Table 4's ADO ablation (contiro_bringup.disturbance): the metrics on synthetic series, the
first-order bound, and on the CC plant the observer's estimate and the closed loop's
suppression of a slow tip force, with the compensation on and off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contiro_bringup.disturbance import (
    DisturbanceConfig,
    DisturbanceRun,
    closed_loop_suppression,
    estimate_suppression,
    first_order_estimate_suppression,
    run_disturbance,
)


def test_first_order_bound() -> None:
    # 1 Hz through G = 10 1/s: the estimate lags, at most ~47 % of it is cancelled
    assert first_order_estimate_suppression(1.0, 10.0) == pytest.approx(
        1.0 - 2 * math.pi / math.hypot(2 * math.pi, 10.0)
    )
    assert first_order_estimate_suppression(1.0, 10.0) == pytest.approx(0.468, abs=1e-3)
    assert first_order_estimate_suppression(1e-6, 10.0) == pytest.approx(1.0, abs=1e-6)
    assert first_order_estimate_suppression(1.0, 40.0) > first_order_estimate_suppression(1.0, 10.0)


def _synthetic(d: np.ndarray, d_hat: np.ndarray, tip: np.ndarray) -> DisturbanceRun:
    t = np.arange(len(d)) * 0.01
    return DisturbanceRun(DisturbanceConfig(disturbance_start_s=0.0), t, tip, d, d_hat)


def test_suppression_metrics_on_known_series() -> None:
    n = 200
    d = np.column_stack([np.sin(np.linspace(0, 6, n)), np.zeros(n)])
    zeros2, zeros3 = np.zeros((n, 2)), np.zeros((n, 3))
    quiet = _synthetic(np.zeros((n, 2)), 0.1 * np.ones((n, 2)), zeros3)
    # an estimate that moved by exactly the injection cancels it all; one that did not move none
    exact = _synthetic(d, quiet.d_hat_nm + d, zeros3)
    assert estimate_suppression(exact, quiet) == pytest.approx(1.0)
    blind = _synthetic(d, quiet.d_hat_nm.copy(), zeros3)
    assert estimate_suppression(blind, quiet) == pytest.approx(0.0)
    half = _synthetic(d, quiet.d_hat_nm + 0.5 * d, zeros3)
    assert estimate_suppression(half, quiet) == pytest.approx(0.5)
    # closed loop: the tip deviation with the ADO a quarter of the one without
    off_tip = np.column_stack([np.zeros(n), 4e-3 * np.sin(np.linspace(0, 6, n)), np.zeros(n)])
    on = _synthetic(zeros2, zeros2, 0.25 * off_tip)
    off = _synthetic(zeros2, zeros2, off_tip)
    still = _synthetic(zeros2, zeros2, zeros3)
    ratio, d_on, d_off = closed_loop_suppression(on, still, off, still)
    assert ratio == pytest.approx(0.75)
    assert d_on == pytest.approx(0.25 * d_off)


@pytest.mark.parametrize(
    ('field', 'value'),
    [
        ('kind', 'chirp'),
        ('physics', 'ode'),
        ('actuation', 'velocity'),
        ('frequency_hz', 0.0),
        ('amplitude_n', math.nan),
        ('disturbance_start_s', 10.0),
    ],
)
def test_invalid_settings_are_refused(field: str, value: object) -> None:
    with pytest.raises(ValueError):
        DisturbanceConfig(**{field: value})  # type: ignore[arg-type]


def test_the_ado_estimates_and_cancels_a_slow_tip_force_on_the_cc_plant() -> None:
    base = DisturbanceConfig(physics='cc', kind='sine', frequency_hz=0.2, observer_gain_per_s=10.0)
    on = run_disturbance(base)
    on_quiet = run_disturbance(base.undisturbed())
    off_config = DisturbanceConfig(
        physics='cc', kind='sine', frequency_hz=0.2, observer_gain_per_s=10.0, lambda_a=0.0
    )
    off = run_disturbance(off_config)
    off_quiet = run_disturbance(off_config.undisturbed())
    # the injected generalized force is there and is what the 0.3 N tip force makes
    window = on.window
    assert np.max(np.abs(on.d_injected_nm[window])) > 0.05
    assert np.all(on_quiet.d_injected_nm == 0.0)
    # estimate: near the first-order bound (0.875 at 0.2 Hz, G = 10; 0.846 measured)
    estimate = estimate_suppression(on, on_quiet)
    assert 0.7 < estimate <= first_order_estimate_suppression(0.2, 10.0) + 0.05, estimate
    # closed loop: the compensation removes more than a third of the deviation (0.61 measured)
    ratio, d_on, d_off = closed_loop_suppression(on, on_quiet, off, off_quiet)
    assert ratio > 0.35, (ratio, d_on, d_off)
    assert d_off > 1e-3  # the disturbance moves the uncompensated tip by millimetres


def test_the_ado_on_the_measured_torque_comes_closer_to_its_bound() -> None:
    """Position actuation: fed the torque the cables exert (servo present positions against the
    cable encoders) the ADO no longer reads the servo loop's lag as disturbance (1 Hz, G = 10,
    CC plant: 43 % against 35 % on the commanded torque, bound 47 %)."""
    estimates = {}
    for applied in ('commanded', 'measured'):
        config = DisturbanceConfig(
            physics='cc', kind='sine', frequency_hz=1.0, observer_gain_per_s=10.0,
            applied_torque=applied, duration_s=5.0,
        )  # fmt: skip
        estimates[applied] = estimate_suppression(
            run_disturbance(config), run_disturbance(config.undisturbed())
        )
    bound = first_order_estimate_suppression(1.0, 10.0)
    assert estimates['commanded'] + 0.04 < estimates['measured'] <= bound + 0.02, estimates
    with pytest.raises(ValueError, match='applied_torque'):
        DisturbanceConfig(applied_torque='guessed')
