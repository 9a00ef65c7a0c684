"""The estimator study of issue 15 (contiro_bringup.estimation): the motions keep the slider's
limits, the sensors' noise is what the module says and not what the estimators are told, the
metrics mean what they say, the priors follow their rules, tuning never sees a reported seed,
and a run repeats to the digit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_bringup import estimation as est


@pytest.mark.parametrize('motion', est.MOTIONS)
@pytest.mark.parametrize('seed', [0, 1, 7])
def test_every_motion_keeps_the_slider_speed_and_acceleration_bounds(motion, seed) -> None:
    truth = est.trajectory(motion, seed, 8.0)
    assert np.max(np.abs(truth.v_m_s)) <= est.V_MAX_M_S + 1e-9
    assert np.max(np.abs(truth.a_m_s2)) <= est.A_MAX_M_S2 * 1.001
    # position is the integral of velocity
    assert truth.s_m[-1] == pytest.approx(np.trapezoid(truth.v_m_s, truth.t_s), abs=1e-9)
    if motion != 'constant':
        # manoeuvres turn round near the end of the travel (overshoot: one braking distance)
        braking_m = est.V_MAX_M_S**2 / (2 * est.A_MAX_M_S2)
        assert np.max(np.abs(truth.s_m)) <= est.TRAVEL_M + braking_m + 1e-6
        assert np.ptp(truth.v_m_s) > est.V_MAX_M_S  # it does reverse


def test_the_motions_differ_and_repeat_for_a_seed() -> None:
    a = est.trajectory('reversals', 3, 6.0)
    assert np.array_equal(a.v_m_s, est.trajectory('reversals', 3, 6.0).v_m_s)
    assert not np.array_equal(a.v_m_s, est.trajectory('reversals', 4, 6.0).v_m_s)
    assert np.all(est.trajectory('constant', 3, 6.0).a_m_s2 == 0.0)
    with pytest.raises(ValueError, match='unknown motion'):
        est.trajectory('teleport', 0, 1.0)  # type: ignore[arg-type]


def test_camera_noise_has_its_stated_spread_and_outliers_the_estimators_are_not_told() -> None:
    truth = est.trajectory('constant', 0, 60.0)
    stream = est.measurements(truth, 'camera', 0)
    rate = stream.t_s.size / 60.0
    assert rate == pytest.approx(est.CAMERA_RATE_HZ * (1 - est.CAMERA_DROPOUT_P), rel=0.03)
    error = stream.z_m - np.interp(stream.t_s, truth.t_s, truth.s_m)[:, None] * est.AXIS
    inliers = np.all(np.abs(error) < 4 * est.CAMERA_NOISE_M, axis=1)
    assert np.std(error[inliers]) == pytest.approx(est.CAMERA_NOISE_M, rel=0.1)
    assert 0.005 < 1 - inliers.mean() < 0.04  # the outliers
    assert stream.told_variance_m2 == est.CAMERA_NOISE_M**2


def test_sonar_is_range_only_quantised_biased_by_the_cone_and_has_stray_echoes() -> None:
    truth = est.trajectory('random_jerk', 2, 60.0)
    stream = est.measurements(truth, 'sonar', 2)
    assert np.all(stream.z_m[:, 1:] == 0.0)  # only along the beam
    offset = est.SONAR_NEAREST_M - np.min(truth.s_m)
    ranges = stream.z_m[:, 0] + offset - est.OBSTACLE_RADIUS_M
    steps = ranges / est.SONAR_STEP_M
    assert np.allclose(steps, np.round(steps), atol=1e-6)
    error = stream.z_m[:, 0] - np.interp(stream.t_s, truth.t_s, truth.s_m)
    stray = np.abs(error) > 0.02
    assert 0.02 < stray.mean() < 0.09
    # the unknown lateral offset makes the reported distance long, never short (but for noise)
    assert np.median(error[~stray]) > 0.0
    assert stream.told_variance_m2 == pytest.approx(est.SONAR_NOISE_HALF_WIDTH_M**2 / 3)


def test_windowed_rms_and_settling_time() -> None:
    t = np.arange(0.0, 5.0, 0.01)
    error = np.where(t < 1.0, 0.1, 0.01)
    rms = est.windowed_rms(t, error, 0.5)
    assert rms[0] == pytest.approx(0.1) and rms[-1] == pytest.approx(0.01)
    assert est.settling_time(t, rms, 0.03) == pytest.approx(1.0 + 0.45, abs=0.02)
    assert est.settling_time(t, rms, 1.0) == 0.0
    assert est.settling_time(t, np.where(t < 4.99, 0.0, 1.0), 0.5) == math.inf
    # one noise excursion: the raw error leaves the band late, the windowed RMS does not
    spiky = error.copy()
    spiky[400] = 0.05
    assert est.settling_time(t, np.abs(spiky), 0.03) > 4.0
    assert est.settling_time(t, est.windowed_rms(t, spiky, 0.5), 0.03) < 1.6
    with pytest.raises(ValueError, match='window_s'):
        est.windowed_rms(t, error, 0.0)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-10.0, 10.0), min_size=2, max_size=200),
    st.floats(0.01, 3.0),
)
def test_windowed_rms_lies_between_zero_and_the_largest_error_in_its_window(values, window_s):
    error = np.array(values)
    t = np.arange(error.size) * 0.01
    rms = est.windowed_rms(t, error, window_s)
    assert np.all(rms >= 0.0)
    assert np.all(rms <= np.maximum.accumulate(np.abs(error)) + 1e-9)


def test_priors_follow_their_rules_from_the_one_acceleration_bound() -> None:
    for sensor in est.SENSORS:
        period = est.nominal_period_s(sensor)
        assert est.prior_tuning('super_twisting', sensor) == est.A_MAX_M_S2
        assert est.prior_tuning('kalman', sensor) == pytest.approx(est.A_MAX_M_S2**2 * period)
    # the finite difference's cut-off: tau^3 = sigma^2 / (2 T A^2) where tau >> T
    sigma, period, bound = 0.003, 0.01, 0.05
    tau = (sigma**2 / (2 * period * bound**2)) ** (1 / 3)
    cutoff = est.fd_cutoff_from_bound(bound, sigma, period)
    assert 1 / (2 * math.pi * cutoff) == pytest.approx(tau, rel=0.05)
    # a tighter bound filters harder
    assert est.fd_cutoff_from_bound(0.01, sigma, period) < cutoff
    with pytest.raises(ValueError, match='unknown estimator'):
        est.prior_tuning('oracle', 'camera')


def test_a_cell_repeats_to_the_digit_and_tuning_uses_other_seeds(monkeypatch) -> None:
    first = est.evaluate('super_twisting', 1.5, 'reversals', 'camera', [0, 1], 3.0)
    est.case.cache_clear()
    assert est.evaluate('super_twisting', 1.5, 'reversals', 'camera', [0, 1], 3.0) == first
    seen: list[int] = []
    original = est.case

    def spy(motion, sensor, seed, duration_s):
        seen.append(seed)
        return original(motion, sensor, seed, duration_s)

    monkeypatch.setattr(est, 'case', spy)
    knob, scores = est.tune('kalman', 'camera', range(2), 3.0, factors=(0.5, 1.0, 2.0))
    assert set(seen) == {est.TUNING_SEED_OFFSET, est.TUNING_SEED_OFFSET + 1}
    assert scores[1.0] == pytest.approx(1.0)
    best = min(scores, key=lambda f: scores[f])
    assert knob == pytest.approx(best * est.prior_tuning('kalman', 'camera'))


def test_the_gate_is_what_keeps_stray_sonar_echoes_out() -> None:
    knob = est.prior_tuning('kalman', 'sonar')
    gated = est.evaluate('kalman', knob, 'constant', 'sonar', [0, 1, 2], 4.0, gate=True)
    open_ = est.evaluate('kalman', knob, 'constant', 'sonar', [0, 1, 2], 4.0, gate=False)
    assert sum(r['rejected'] for r in gated) > 0 and all(r['rejected'] == 0 for r in open_)
    assert np.mean([r['rmse_mm_s'] for r in open_]) > 2 * np.mean([r['rmse_mm_s'] for r in gated])


def test_a_small_study_has_every_cell() -> None:
    cells, tuning = est.study(
        seeds=2,
        duration_s=2.0,
        tuning_seeds=2,
        estimators=('super_twisting', 'finite_difference'),
        sensors=('camera',),
        motions=('constant', 'trapezoid'),
        factors=(0.5, 1.0),
    )
    assert len(cells) == 2 * 3 * 2
    assert set(tuning) == {'super_twisting/camera', 'finite_difference/camera'}
    rows = est.cell_means(cells)
    assert all(math.isfinite(r['rmse_mm_s']) and r['n'] == 2 for r in rows)


def test_an_unknown_sensor_is_refused_by_name() -> None:
    truth = est.trajectory('constant', 0, 1.0)
    with pytest.raises(ValueError, match='unknown sensor'):
        est.measurements(truth, 'lidar', 0)  # type: ignore[arg-type]
