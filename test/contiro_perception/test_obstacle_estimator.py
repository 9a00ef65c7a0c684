"""Behaviour shared by the three obstacle estimators (STO, Kalman, filtered finite difference)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import metrics
from contiro_perception.finite_difference import FiniteDifferenceObstacleEstimator
from contiro_perception.kalman import KalmanObstacleEstimator
from contiro_perception.obstacle_estimator import (
    BaseObstacleEstimator,
    EstimatorKind,
    ObstacleEstimator,
    constant_velocity_covariance,
    make_estimator,
    velocities_at,
    white_acceleration_noise,
)
from contiro_perception.super_twisting import SuperTwistingObstacleEstimator

KINDS: tuple[EstimatorKind, ...] = ('super_twisting', 'kalman', 'finite_difference')
SPEED = 0.3


def run_on_grid(
    est: BaseObstacleEstimator, t_meas: np.ndarray, z: np.ndarray, duration_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Feed the stream, query at 100 Hz; return (t_grid, velocity (T, 3))."""
    tq = np.arange(0.0, duration_s + 1e-9, 0.01)
    return tq, velocities_at(est, t_meas, z, tq)


@pytest.mark.parametrize('kind', KINDS)
def test_velocities_at_applies_exactly_the_samples_up_to_each_query(kind: EstimatorKind) -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.45])
    z = np.outer(SPEED * t, [1.0, 0.0, 0.0])
    est = make_estimator(kind)
    out = velocities_at(est, t, z, np.array([0.0, 0.2, 0.25]))
    assert out.shape == (3, 3) and np.all(np.isfinite(out))
    # offered: the three samples up to 0.25 s, not 0.3 and 0.45 (accepted or gated)
    assert est.stats.accepted + est.stats.rejected == 3
    assert est.t_s == pytest.approx(0.25)
    # the same estimator fed by hand gives the same last velocity
    manual = make_estimator(kind)
    for time_s, position in zip(t[:3], z[:3], strict=True):
        manual.update(float(time_s), position)
    manual.predict(0.25)
    np.testing.assert_array_equal(out[-1], manual.state.velocity_m_s)


def test_factory_builds_each_kind_and_rejects_unknown() -> None:
    assert isinstance(make_estimator('super_twisting'), SuperTwistingObstacleEstimator)
    assert isinstance(make_estimator('kalman'), KalmanObstacleEstimator)
    assert isinstance(
        make_estimator('finite_difference', cutoff_hz=1.0), FiniteDifferenceObstacleEstimator
    )
    for kind in KINDS:
        assert isinstance(make_estimator(kind), ObstacleEstimator)
    with pytest.raises(ValueError, match='unknown estimator kind'):
        make_estimator('particle')  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        make_estimator('kalman', no_such_parameter=1.0)


def test_white_acceleration_noise_is_consistent_under_splitting() -> None:
    """Propagating over a then b equals propagating over a + b (exact discretisation)."""
    p0 = np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4])
    q = 0.02
    split = constant_velocity_covariance(constant_velocity_covariance(p0, 0.3, q), 0.45, q)
    whole = constant_velocity_covariance(p0, 0.75, q)
    np.testing.assert_allclose(split, whole, rtol=1e-12, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(white_acceleration_noise(0.1, q)) >= -1e-18)


@pytest.mark.parametrize('kind', KINDS)
def test_velocity_error_converges_on_hcsr04_stream(
    kind: EstimatorKind, stream_factory: Callable[..., Any], initial_velocity: np.ndarray
) -> None:
    """0.3 m/s obstacle, +-3 mm / ~16 Hz / dropouts, initial velocity error -0.02 m/s (Fig. 10).

    Bounds (per seed, default parameters), measured with contiro_model.metrics on the along-rail
    velocity error:

    * convergence into a band of 0.01 m/s (half the initial error) within 1.5 s. The paper
      reports 0.48-0.95 s for its three observers; with 16 Hz samples, 1.5 s is ~24 samples,
      and the slowest default (STO, L = 0.02 m/s^2: the velocity estimate moves by at most
      h * 1.1 L per sample in the non-sliding branches, plus the injection of the accumulated
      position error) needs ~0.8 s on these seeds.
    * steady-state error (mean |e| over the last 1 s) below 6 mm/s: 4x the least-squares limit
      for 16 samples of sigma = 3 mm / sqrt(3) spread over 1 s (~1.5 mm/s), leaving room for the
      noise-driven jitter of the STO and the finite difference.
    * no sample of |e| above 0.03 m/s after the start (no divergence or blow-up at dropouts).
    """
    for seed in (0, 1, 2):
        s = stream_factory(seed, 5.0)
        est = make_estimator(kind, initial_velocity_m_s=initial_velocity)
        tq, v = run_on_grid(est, s.t_s, s.z_m, 5.0)
        e = v[:, 0] - SPEED
        assert e[0] == pytest.approx(-0.02)
        t_conv = metrics.convergence_time(tq, e, 0.01)
        ss = metrics.steady_state_error(tq, e, 1.0)
        assert t_conv < 1.5, (kind, seed, t_conv)
        assert ss < 0.006, (kind, seed, ss)
        assert metrics.max_ae(e) < 0.03
        assert est.stats.rejected_gate == 0
        assert est.stats.accepted == s.t_s.size


@pytest.mark.parametrize('kind', KINDS)
def test_noise_free_line_is_tracked_exactly(kind: EstimatorKind) -> None:
    """Started with the true velocity on a noise-free line, every estimator stays on it."""
    est = make_estimator(kind, initial_velocity_m_s=[SPEED, 0.0, 0.0])
    t = np.cumsum(np.r_[0.0, np.full(40, 0.0625)])
    for tk in t:
        assert est.update(float(tk), [SPEED * tk, 0.1, 0.2])
    st_ = est.state
    np.testing.assert_allclose(st_.velocity_m_s, [SPEED, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(st_.position_m, [SPEED * t[-1], 0.1, 0.2], atol=1e-9)


@pytest.mark.parametrize('kind', KINDS)
def test_rejects_nonfinite_stale_and_out_of_gate_and_coasts(kind: EstimatorKind) -> None:
    est = make_estimator(kind, initial_velocity_m_s=[SPEED, 0.0, 0.0])
    for k in range(20):
        assert est.update(0.0625 * k, [SPEED * 0.0625 * k, 0.0, 0.0])
    t_last = 0.0625 * 19
    st0 = est.state
    cov0 = est.covariance.copy()

    assert not est.update(t_last + 0.06, [math.nan, 0.0, 0.0])
    assert not est.update(t_last + 0.06, [0.0, math.inf, 0.0])
    assert not est.update(math.nan, [0.0, 0.0, 0.0])
    assert not est.update(t_last + 0.06, [0.0, 0.0, 0.0], [1e-6, -1.0, 1e-6])
    assert not est.update(t_last + 0.06, [0.0, 0.0, 0.0], [1e-6, math.nan, 1e-6])
    assert est.stats.rejected_nonfinite == 5
    assert not est.update(t_last, [SPEED * t_last, 0.0, 0.0])  # same stamp: stale
    assert not est.update(t_last - 0.5, [0.0, 0.0, 0.0])  # out of order
    assert est.stats.rejected_stale == 2
    assert not est.update(t_last + 0.06, [SPEED * t_last + 0.5, 0.0, 0.0])  # 0.5 m jump
    assert est.stats.rejected_gate == 1
    assert est.stats.rejected == 8
    assert est.stats.accepted == 20
    # Nothing rejected changed the estimate.
    np.testing.assert_array_equal(est.state.velocity_m_s, st0.velocity_m_s)
    np.testing.assert_array_equal(est.covariance, cov0)

    # Coasting: position follows eq. (9), covariance grows monotonically.
    traces = []
    for dt in (0.1, 0.5, 1.0, 3.0):
        est.predict(t_last + dt)
        s = est.state
        np.testing.assert_allclose(s.position_m, st0.position_m + dt * st0.velocity_m_s)
        traces.append((np.trace(s.position_cov_m2), np.trace(s.velocity_cov_m2_s2)))
        assert np.all(np.isfinite(s.position_cov_m2))
        assert np.all(np.linalg.eigvalsh(s.position_cov_m2) > 0.0)
    tr = np.array(traces)
    assert np.all(np.diff(tr[:, 0]) > 0.0) and np.all(np.diff(tr[:, 1]) > 0.0)
    assert tr[0, 0] > np.trace(st0.position_cov_m2)
    # After 3 s coasting the gate is wide enough again for a moderate surprise.
    assert est.update(t_last + 3.0, [SPEED * (t_last + 3.0) + 0.02, 0.0, 0.0])


@pytest.mark.parametrize('kind', KINDS)
def test_lost_track_reinitialises_after_consecutive_rejections(kind: EstimatorKind) -> None:
    est = make_estimator(kind, max_consecutive_rejections=3)
    for k in range(10):
        est.update(0.1 * k, [0.0, 0.0, 0.0])
    results = [est.update(1.0 + 0.1 * k, [2.0, 0.0, 0.0]) for k in range(3)]
    assert results == [False, False, True]
    assert est.stats.reinitialised == 1
    np.testing.assert_allclose(est.state.position_m, [2.0, 0.0, 0.0])


@pytest.mark.parametrize('kind', KINDS)
def test_predict_ahead_matches_eq9_iterated(kind: EstimatorKind) -> None:
    """Paper eq. (9) with xi = 0: w(k+1) = w(k) + T V(k), V(k+1) = V(k)."""
    est = make_estimator(kind, initial_velocity_m_s=[0.1, -0.2, 0.05])
    est.update(0.0, [0.1, 0.2, 0.3])
    est.update(0.07, [0.107, 0.186, 0.3035])
    est.predict(0.1)
    s = est.state
    dt_step, n = 0.05, 10  # paper: N = 10, dt = 0.05 s
    w, v = s.position_m.copy(), s.velocity_m_s.copy()
    iterated = []
    for _ in range(n):
        w = w + dt_step * v
        iterated.append(w.copy())
    out = est.predict_ahead(dt_step * np.arange(1, n + 1))
    assert out.shape == (n, 3)
    np.testing.assert_allclose(out, np.array(iterated), rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.predict_ahead(np.zeros(1))[0], s.position_m)
    covs = est.predict_ahead_covariance(dt_step * np.arange(n + 1))
    assert covs.shape == (n + 1, 3, 3)
    np.testing.assert_allclose(covs[0], s.position_cov_m2, atol=1e-15)
    assert np.all(np.diff([np.trace(c) for c in covs]) > 0.0)
    full = constant_velocity_covariance(est.covariance, 0.3, est.accel_psd_m2_s3)
    np.testing.assert_allclose(est.predict_ahead_covariance([0.3])[0], full[0:3, 0:3], rtol=1e-12)
    with pytest.raises(ValueError):
        est.predict_ahead([0.1, -0.1])
    with pytest.raises(ValueError):
        est.predict_ahead([[0.1]])
    with pytest.raises(ValueError):
        est.predict(math.inf)


@pytest.mark.parametrize('kind', KINDS)
def test_query_frequency_does_not_change_the_estimate(
    kind: EstimatorKind, stream_factory: Callable[..., Any]
) -> None:
    s = stream_factory(7, 2.0)
    a = make_estimator(kind)
    b = make_estimator(kind)
    for k in range(s.t_s.size):
        a.update(float(s.t_s[k]), s.z_m[k])
        if k + 1 < s.t_s.size:
            for tq in np.linspace(s.t_s[k], s.t_s[k + 1], 7)[1:-1]:
                a.predict(float(tq))
        b.update(float(s.t_s[k]), s.z_m[k])
    np.testing.assert_allclose(a.state.velocity_m_s, b.state.velocity_m_s, atol=1e-15)
    np.testing.assert_allclose(a.covariance, b.covariance, atol=1e-18)


def test_kalman_reports_a_consistent_covariance(stream_factory: Callable[..., Any]) -> None:
    """Normalised estimation error squared of the velocity (after the transient) is O(1).

    The filter's R matches the uniform noise variance and its q is larger than the true (zero)
    acceleration, so NEES should be at most ~1 per axis and not orders of magnitude below.
    """
    nees = []
    for seed in range(5):
        s = stream_factory(seed, 4.0)
        est = make_estimator('kalman', initial_velocity_m_s=[0.28, 0.0, 0.0])
        for k in range(s.t_s.size):
            est.update(float(s.t_s[k]), s.z_m[k])
            if s.t_s[k] > 1.5:
                st_ = est.state
                e = st_.velocity_m_s - np.array([SPEED, 0.0, 0.0])
                nees.append(float(e @ np.linalg.solve(st_.velocity_cov_m2_s2, e)))
    mean_nees = float(np.mean(nees))
    assert 0.1 < mean_nees < 3.0 * 1.5, mean_nees


@pytest.mark.parametrize('kind', ['super_twisting', 'finite_difference'])
def test_residual_covariance_is_honest(
    kind: EstimatorKind, stream_factory: Callable[..., Any]
) -> None:
    """Reported velocity sigma after the transient is within [0.5, 6] x the actual RMS error."""
    errs, sds = [], []
    for seed in range(5):
        s = stream_factory(seed, 5.0)
        est = make_estimator(kind, initial_velocity_m_s=[0.28, 0.0, 0.0])
        for k in range(s.t_s.size):
            est.update(float(s.t_s[k]), s.z_m[k])
            if s.t_s[k] > 2.5:
                st_ = est.state
                errs.append(st_.velocity_m_s[0] - SPEED)
                sds.append(math.sqrt(st_.velocity_cov_m2_s2[0, 0]))
    ratio = float(np.mean(sds)) / float(np.sqrt(np.mean(np.square(errs))))
    assert 0.5 < ratio < 6.0, ratio


@pytest.mark.parametrize('kind', KINDS)
def test_extreme_clock_values_stay_finite(kind: EstimatorKind) -> None:
    est = make_estimator(kind)
    est.predict(1e300)  # before the first measurement
    assert all(np.all(np.isfinite(a)) for a in est.state)
    est.update(0.0, [0.0, 0.0, 0.0])
    est.update(0.1, [0.03, 0.0, 0.0])
    est.predict(1e300)
    assert all(np.all(np.isfinite(a)) for a in est.state)
    est.update(1e300, [1.0, 2.0, 3.0])
    est.update(1e301, [1.0, 2.0, 3.0])
    assert all(np.all(np.isfinite(a)) for a in est.state)
    assert np.all(np.isfinite(est.covariance))
    with pytest.raises(ValueError):
        est.predict_ahead([1e9])


def test_reset_validates_input() -> None:
    est = make_estimator('kalman')
    with pytest.raises(ValueError):
        est.reset(0.0, [math.nan, 0.0, 0.0])
    with pytest.raises(ValueError):
        est.update(0.0, [0.0, 0.0])
    with pytest.raises(ValueError):
        make_estimator('kalman', gate_chi2=-1.0)
    est.reset(1.0, [0.0, 0.0, 0.0], [0.1, 0.0, 0.0])
    assert est.initialised and est.t_s == 1.0


_finite = st.floats(-10.0, 10.0, allow_nan=False)
_any = st.one_of(
    _finite,
    st.just(math.nan),
    st.just(math.inf),
    st.just(-math.inf),
    st.floats(-1e6, 1e6, allow_nan=False),
)


@settings(max_examples=60, deadline=None)
@given(
    kind=st.sampled_from(KINDS),
    events=st.lists(
        st.tuples(
            st.floats(-0.05, 0.5, allow_nan=False),  # time step (may go backwards)
            st.tuples(_any, _any, _any),
            st.one_of(st.none(), st.tuples(_any, _any, _any)),
            st.booleans(),  # also predict
        ),
        min_size=1,
        max_size=40,
    ),
)
def test_outputs_always_finite(
    kind: EstimatorKind,
    events: list[tuple[float, tuple[float, float, float], tuple[float, float, float] | None, bool]],
) -> None:
    est = make_estimator(kind)
    t = 0.0
    for dt, z, var, do_predict in events:
        t += dt
        accepted = est.update(t, np.array(z), None if var is None else np.array(var))
        if not np.all(np.isfinite(z)):
            assert not accepted
        if do_predict:
            est.predict(t + 0.05)
        s = est.state
        for arr in s:
            assert np.all(np.isfinite(arr))
        assert np.all(np.isfinite(est.predict_ahead(np.array([0.0, 0.5, 1.0]))))
        assert np.all(np.isfinite(est.predict_ahead_covariance(np.array([0.5]))))
    st_ = est.stats
    assert st_.accepted + st_.rejected == len(events)
