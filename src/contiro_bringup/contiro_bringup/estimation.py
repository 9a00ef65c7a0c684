"""The obstacle-estimator comparison as a labelled extension of paper Table 3 (issue 15, part 2).

In the paper, Tables 1 and 3 have the three planning pipelines as rows; reproduction.md
reproduces them as such (the same observer in each pipeline). This module asks the separate
question the benchmark in bench_observers.py answered only in the Kalman filter's best case:
which velocity estimator of paper eq. (9) -- super-twisting (Sec. 2.4), Kalman, filtered finite
difference -- tracks a manoeuvring obstacle best, when

- the obstacle does not move as any estimator's model says: ``MOTIONS`` are constant velocity,
  trapezoidal rest-to-rest moves, bounded-acceleration reversals at random times and random
  jerk, all within ``V_MAX_M_S`` and ``A_MAX_M_S2`` (the slider's limits);
- the measurement noise is not what any estimator is told: the camera's is Gaussian with
  outliers and dropouts, the sonar's is range-only through the HC-SR04's 15 degree cone
  (an unknown lateral offset biases the range, 3 mm steps, multipath echoes), and each
  estimator is told only the nominal variance;
- every estimator gets its prior from ONE number, the acceleration bound ``A_MAX_M_S2``
  (:func:`prior_tuning`), and is then tuned (:func:`tune`) on seeds that are not reported;
- the gate and re-initialisation are the same for all (the shared base class), and one row
  per estimator has the gate off.

The settling metric is the windowed RMS (:func:`windowed_rms`) staying inside a band, which one
noise excursion cannot dominate as the "last exit from a band" of a raw error can.

ROS-free and deterministic: every stream comes from its seed.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from contiro_perception.obstacle_estimator import (
    CHI2_3DOF_99_99,
    make_estimator,
    velocities_at,
)

FloatArray = NDArray[np.float64]

Motion = Literal['constant', 'trapezoid', 'reversals', 'random_jerk']
Sensor = Literal['camera', 'sonar']
MOTIONS: tuple[Motion, ...] = ('constant', 'trapezoid', 'reversals', 'random_jerk')
SENSORS: tuple[Sensor, ...] = ('camera', 'sonar')
#: The estimators compared; ``super_twisting_explicit`` is the forward-Euler discretisation of
#: the same observer (the implicit one is the node's default, super_twisting.py).
ESTIMATORS = ('super_twisting', 'super_twisting_explicit', 'kalman', 'finite_difference')

V_MAX_M_S = 0.3  # the slider's speed (config/scenarios)
A_MAX_M_S2 = 1.5  # its acceleration bound: the one number every estimator's prior comes from
TRAVEL_M = 0.4  # how far from its start a manoeuvring slider goes before it turns round
TRUTH_DT_S = 1e-3  # grid the motion is integrated on
QUERY_RATE_HZ = 100.0  # the controller reads the estimate at its rate
AXIS = np.array([1.0, 0.0, 0.0])  # the rail (for the sonar: along its beam)

CAMERA_RATE_HZ = 30.0
CAMERA_JITTER_S = 0.002
CAMERA_NOISE_M = 0.002  # per axis, Gaussian: what the estimators are told
CAMERA_OUTLIER_P = 0.02
CAMERA_OUTLIER_HALF_WIDTH_M = 0.025
CAMERA_DROPOUT_P = 0.02

SONAR_PERIOD_S = 0.060  # one HC-SR04 cycle
SONAR_JITTER_S = 0.005
SONAR_NOISE_HALF_WIDTH_M = 0.003  # uniform +-3 mm: what the estimators are told (as a variance)
SONAR_STEP_M = 0.003  # range resolution
SONAR_OUTLIER_P = 0.05  # multipath / a stray echo: a range anywhere in [0.02, 2] m
SONAR_DROPOUT_P = 0.05
SONAR_HALF_CONE_RAD = math.radians(7.5)
SONAR_NEAREST_M = 0.3  # the obstacle centre's nearest distance along the beam over a run
SONAR_LATERAL_OFFSET_M = 0.02  # the obstacle centre's unknown distance from the beam axis
OBSTACLE_RADIUS_M = 0.02

SETTLING_BAND_M_S = 0.03  # 10 % of the slider's speed
SETTLING_WINDOW_S = 0.5
GATE_OFF_CHI2 = 1e12
TUNING_FACTORS = (0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
TUNING_SEED_OFFSET = 10_000  # tuning seeds never overlap the reported ones


@dataclass(frozen=True)
class Trajectory:
    """Along-axis position [m], velocity [m/s] and acceleration [m/s^2] on ``t_s``."""

    t_s: FloatArray
    s_m: FloatArray
    v_m_s: FloatArray
    a_m_s2: FloatArray


@dataclass(frozen=True)
class Measurements:
    t_s: FloatArray  # (N,)
    z_m: FloatArray  # (N, 3) obstacle centre as the sensor reports it
    told_variance_m2: float  # per axis, what the estimators are given


@dataclass
class Run:
    """One estimator on one stream: the along-axis velocity error at the query rate."""

    t_s: FloatArray
    error_m_s: FloatArray
    rejected: int
    reinitialised: int

    def metrics(self) -> dict[str, float]:
        rms = windowed_rms(self.t_s, self.error_m_s, SETTLING_WINDOW_S)
        late = self.t_s >= 1.0
        return {
            'rmse_mm_s': 1e3 * float(np.sqrt(np.mean(self.error_m_s**2))),
            'settling_s': settling_time(self.t_s, rms, SETTLING_BAND_M_S),
            'peak_window_rms_mm_s': 1e3 * float(np.max(rms[late])) if late.any() else math.nan,
            'final_window_rms_mm_s': 1e3 * float(rms[-1]),
            'rejected': float(self.rejected),
            'reinitialised': float(self.reinitialised),
        }


# ------------------------------------------------------------------ metrics
def windowed_rms(t_s: FloatArray, error: FloatArray, window_s: float) -> FloatArray:
    """RMS of ``error`` over the trailing ``window_s`` at each sample (shorter at the start);
    uniform sampling assumed."""
    if window_s <= 0.0 or not math.isfinite(window_s):
        raise ValueError(f'window_s must be finite and > 0, got {window_s}')
    if t_s.size < 2:
        return np.abs(error.astype(np.float64))
    dt = float(t_s[1] - t_s[0])
    n = max(1, round(window_s / dt))
    squares = np.concatenate([[0.0], np.cumsum(error.astype(np.float64) ** 2)])
    index = np.arange(1, error.size + 1)
    start = np.maximum(0, index - n)
    return np.sqrt((squares[index] - squares[start]) / (index - start))


def settling_time(t_s: FloatArray, window_rms: FloatArray, band: float) -> float:
    """First time after which the windowed RMS stays inside ``band`` (inf: never, 0: always)."""
    outside = np.flatnonzero(window_rms > band)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == t_s.size - 1:
        return math.inf
    return float(t_s[last + 1] - t_s[0])


# ------------------------------------------------------------------ motions
def _turn_at_travel_end(s: float, v: float) -> bool:
    """Heading out past ``TRAVEL_M``: the slider must turn round."""
    return abs(s) > TRAVEL_M and s * v > 0.0


def trajectory(motion: Motion, seed: int, duration_s: float) -> Trajectory:
    """A slider motion along ``AXIS`` within ``V_MAX_M_S`` and ``A_MAX_M_S2`` (and, but for
    ``constant``, within about ``TRAVEL_M`` of its start: it turns round at the end)."""
    if motion not in MOTIONS:
        raise ValueError(f'unknown motion {motion!r}; expected one of {MOTIONS}')
    rng = np.random.default_rng([seed, MOTIONS.index(motion)])
    dt = TRUTH_DT_S
    t = np.arange(0.0, duration_s + 0.5 * dt, dt)
    v = np.empty(t.size)
    step = A_MAX_M_S2 * dt
    if motion == 'constant':
        v[:] = rng.uniform(0.5, 1.0) * V_MAX_M_S * rng.choice([-1.0, 1.0])
    elif motion in ('trapezoid', 'reversals'):
        # trapezoid: rest-to-rest moves of 0.6-1.2 s at full speed, alternating, dwelling
        # 0.2-0.6 s; reversals: speed targets of 1/3-1 x V_MAX held 0.8-2 s, reversing, never at
        # rest. The velocity follows its target at the acceleration bound.
        trapezoid = motion == 'trapezoid'
        sign = float(rng.choice([-1.0, 1.0]))
        target = 0.0 if trapezoid else sign * rng.uniform(1.0 / 3.0, 1.0) * V_MAX_M_S
        switch_at = rng.uniform(0.1, 0.4) if trapezoid else rng.uniform(0.8, 2.0)
        moving = not trapezoid
        vel, pos = target, 0.0
        for k, tk in enumerate(t):
            if tk >= switch_at:
                if trapezoid and moving:
                    target, moving = 0.0, False
                    switch_at = tk + rng.uniform(0.2, 0.6)
                else:
                    sign = -sign if abs(pos) < 0.5 * TRAVEL_M else -math.copysign(1.0, pos)
                    speed = V_MAX_M_S if trapezoid else rng.uniform(1.0 / 3.0, 1.0) * V_MAX_M_S
                    target, moving = sign * speed, True
                    switch_at = tk + (rng.uniform(0.6, 1.2) if trapezoid else rng.uniform(0.8, 2.0))
            if _turn_at_travel_end(pos, vel) and target * pos > 0.0:
                target = -target
            vel += min(step, max(-step, target - vel))
            pos += vel * dt
            v[k] = vel
    elif motion == 'random_jerk':
        # acceleration: a mean-reverting random walk in jerk, clipped to the bounds
        jerk_std = 25.0  # [m/s^3 / sqrt(Hz)]: reaches ~A_MAX within a few tenths of a second
        tau_s = 0.3
        acc, vel, pos = 0.0, rng.uniform(-1.0, 1.0) * V_MAX_M_S, 0.0
        kicks = rng.normal(0.0, jerk_std * math.sqrt(dt), t.size)
        for k in range(t.size):
            acc = min(A_MAX_M_S2, max(-A_MAX_M_S2, acc * (1.0 - dt / tau_s) + kicks[k]))
            if _turn_at_travel_end(pos, vel):
                acc = -math.copysign(A_MAX_M_S2, vel)
            vel += acc * dt
            if abs(vel) > V_MAX_M_S:
                vel = math.copysign(V_MAX_M_S, vel)
            pos += vel * dt
            v[k] = vel
    else:
        raise ValueError(f'unknown motion {motion!r}; expected one of {MOTIONS}')
    a = np.gradient(v, dt)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    return Trajectory(t, s, v, a)


# ------------------------------------------------------------------ sensors
def _sample_times(rng: np.random.Generator, period_s: float, jitter_s: float, end_s: float):
    n = int(end_s / period_s) + 1
    t = np.arange(n) * period_s + rng.uniform(-jitter_s, jitter_s, n)
    t[0] = 0.0
    return np.sort(t[(t >= 0.0) & (t <= end_s)])


def measurements(truth: Trajectory, sensor: Sensor, seed: int) -> Measurements:
    """What ``sensor`` reports of the obstacle on ``truth`` (3-D centre, world frame)."""
    if sensor not in SENSORS:
        raise ValueError(f'unknown sensor {sensor!r}; expected one of {SENSORS}')
    rng = np.random.default_rng([seed, 100 + SENSORS.index(sensor)])
    end = float(truth.t_s[-1])
    if sensor == 'camera':
        t = _sample_times(rng, 1.0 / CAMERA_RATE_HZ, CAMERA_JITTER_S, end)
        t = t[rng.uniform(size=t.size) > CAMERA_DROPOUT_P]
        s = np.interp(t, truth.t_s, truth.s_m)
        z = s[:, None] * AXIS[None, :] + rng.normal(0.0, CAMERA_NOISE_M, (t.size, 3))
        outlier = rng.uniform(size=t.size) < CAMERA_OUTLIER_P
        z[outlier] += rng.uniform(
            -CAMERA_OUTLIER_HALF_WIDTH_M, CAMERA_OUTLIER_HALF_WIDTH_M, (int(outlier.sum()), 3)
        )
        return Measurements(t, z, CAMERA_NOISE_M**2)
    # sonar
    t = _sample_times(rng, SONAR_PERIOD_S, SONAR_JITTER_S, end)
    # centre along the beam: the run's nearest point SONAR_NEAREST_M from the sensor
    offset = SONAR_NEAREST_M - float(np.min(truth.s_m))
    d = offset + np.interp(t, truth.t_s, truth.s_m)
    h = SONAR_LATERAL_OFFSET_M
    # the nearest surface point; an obstacle outside the cone or at the sensor gives no echo
    visible = (d > OBSTACLE_RADIUS_M) & (np.arctan2(h, np.maximum(d, 1e-9)) <= SONAR_HALF_CONE_RAD)
    visible &= rng.uniform(size=t.size) > SONAR_DROPOUT_P
    t, d = t[visible], d[visible]
    rng_m = np.hypot(d, h) - OBSTACLE_RADIUS_M
    rng_m += rng.uniform(-SONAR_NOISE_HALF_WIDTH_M, SONAR_NOISE_HALF_WIDTH_M, t.size)
    stray = rng.uniform(size=t.size) < SONAR_OUTLIER_P
    rng_m[stray] = rng.uniform(0.02, 2.0, int(stray.sum()))
    rng_m = SONAR_STEP_M * np.round(rng_m / SONAR_STEP_M)
    # the observer puts the centre on the beam axis one radius behind the echo
    along = rng_m + OBSTACLE_RADIUS_M - offset
    z = along[:, None] * AXIS[None, :]
    return Measurements(t, z, SONAR_NOISE_HALF_WIDTH_M**2 / 3.0)


# ------------------------------------------------------------------ estimators
def nominal_period_s(sensor: Sensor) -> float:
    return 1.0 / CAMERA_RATE_HZ if sensor == 'camera' else SONAR_PERIOD_S


def fd_cutoff_from_bound(accel_bound: float, noise_std_m: float, period_s: float) -> float:
    """Cut-off [Hz] of the filtered finite difference from the acceleration bound: the time
    constant ``tau`` minimising the RMS sum of the lag error ``A tau`` (a first-order filter on
    a ramp of slope ``A``) and the velocity noise it passes (a raw difference has std
    ``sqrt(2) sigma / T``; gain ``alpha = T / (tau + T)`` passes ``alpha / (2 - alpha)`` of its
    variance). For ``tau >> T`` the optimum is ``tau^3 = sigma^2 / (2 T A^2)``."""
    taus = np.geomspace(1e-3, 10.0, 4000)
    alpha = period_s / (taus + period_s)
    noise_var = 2.0 * noise_std_m**2 / period_s**2 * alpha / (2.0 - alpha)
    cost = (accel_bound * taus) ** 2 + noise_var
    return float(1.0 / (2.0 * math.pi * taus[int(np.argmin(cost))]))


def prior_tuning(estimator: str, sensor: Sensor, accel_bound: float = A_MAX_M_S2) -> float:
    """Each estimator's one knob from the same acceleration bound ``A`` [m/s^2]:
    super-twisting ``L = A`` (its convergence condition, |f''| <= L); Kalman white-acceleration
    PSD ``q = A^2 T`` (the discrete white-noise-acceleration model with std ``A`` per sample
    period ``T``); finite difference: :func:`fd_cutoff_from_bound`."""
    period = nominal_period_s(sensor)
    if estimator.startswith('super_twisting'):
        return accel_bound
    if estimator == 'kalman':
        return accel_bound**2 * period
    if estimator == 'finite_difference':
        told = CAMERA_NOISE_M if sensor == 'camera' else SONAR_NOISE_HALF_WIDTH_M / math.sqrt(3)
        return fd_cutoff_from_bound(accel_bound, told, period)
    raise ValueError(f'unknown estimator {estimator!r}; expected one of {ESTIMATORS}')


def make(estimator: str, knob: float, told_variance_m2: float, gate: bool = True) -> Any:
    """The estimator with its knob and the shared settings (same prior velocity 0 +- V_MAX,
    same gate and re-initialisation, or no gate)."""
    common: dict[str, Any] = {
        'default_variance_m2': told_variance_m2,
        'initial_velocity_std_m_s': V_MAX_M_S,
        'gate_chi2': CHI2_3DOF_99_99 if gate else GATE_OFF_CHI2,
    }
    if estimator == 'super_twisting':
        return make_estimator('super_twisting', lipschitz_bound_m_s2=knob, **common)
    if estimator == 'super_twisting_explicit':
        return make_estimator(
            'super_twisting', lipschitz_bound_m_s2=knob, discretisation='explicit', **common
        )
    if estimator == 'kalman':
        return make_estimator('kalman', accel_psd_m2_s3=knob, **common)
    if estimator == 'finite_difference':
        return make_estimator('finite_difference', cutoff_hz=knob, **common)
    raise ValueError(f'unknown estimator {estimator!r}; expected one of {ESTIMATORS}')


def run(estimator: Any, truth: Trajectory, stream: Measurements) -> Run:
    """Feed ``stream`` and read the velocity at the query rate, as the planner would."""
    t_query = np.arange(0.0, float(truth.t_s[-1]) + 1e-9, 1.0 / QUERY_RATE_HZ)
    estimate = velocities_at(estimator, stream.t_s, stream.z_m, t_query) @ AXIS
    error = estimate - np.interp(t_query, truth.t_s, truth.v_m_s)
    stats = estimator.stats
    return Run(t_query, error, int(stats.rejected_gate), int(stats.reinitialised))


@functools.lru_cache(maxsize=512)
def case(
    motion: Motion, sensor: Sensor, seed: int, duration_s: float
) -> tuple[Trajectory, Measurements]:
    """The truth and the stream of one seed, shared by every estimator and knob."""
    truth = trajectory(motion, seed, duration_s)
    return truth, measurements(truth, sensor, seed)


def evaluate(
    estimator: str,
    knob: float,
    motion: Motion,
    sensor: Sensor,
    seeds: Iterable[int],
    duration_s: float,
    gate: bool = True,
) -> list[dict[str, float]]:
    """Per-seed metrics of one cell (every estimator sees the same streams for a seed)."""
    out = []
    for seed in seeds:
        truth, stream = case(motion, sensor, seed, duration_s)
        out.append(
            run(make(estimator, knob, stream.told_variance_m2, gate), truth, stream).metrics()
        )
    return out


def tune(
    estimator: str,
    sensor: Sensor,
    seeds: Iterable[int],
    duration_s: float,
    factors: Iterable[float] = TUNING_FACTORS,
) -> tuple[float, dict[float, float]]:
    """The knob (prior x factor) with the lowest mean over ``MOTIONS`` of the RMSE relative to
    the prior's, on the tuning seeds; returns it and the score of every factor."""
    prior = prior_tuning(estimator, sensor)
    tuning_seeds = [TUNING_SEED_OFFSET + s for s in seeds]
    base = {
        m: float(
            np.mean(
                [
                    r['rmse_mm_s']
                    for r in evaluate(estimator, prior, m, sensor, tuning_seeds, duration_s)
                ]
            )
        )
        for m in MOTIONS
    }
    scores: dict[float, float] = {}
    for factor in factors:
        ratios = []
        for motion in MOTIONS:
            rows = evaluate(estimator, prior * factor, motion, sensor, tuning_seeds, duration_s)
            ratios.append(float(np.mean([r['rmse_mm_s'] for r in rows])) / base[motion])
        scores[factor] = float(np.mean(ratios))
    best = min(scores, key=lambda f: scores[f])
    return prior * best, scores


@dataclass
class StudyCell:
    estimator: str
    setting: str  # 'prior', 'tuned', 'tuned, no gate'
    knob: float
    motion: Motion
    sensor: Sensor
    runs: list[dict[str, float]] = field(default_factory=list)


def study(
    seeds: int,
    duration_s: float,
    tuning_seeds: int,
    estimators: Iterable[str] = ESTIMATORS,
    sensors: Iterable[Sensor] = SENSORS,
    motions: Iterable[Motion] = MOTIONS,
    factors: Iterable[float] = TUNING_FACTORS,
    progress: Any = None,
) -> tuple[list[StudyCell], dict[str, Any]]:
    """The whole comparison: per estimator and sensor the prior, the tuned knob and the tuned
    knob without the gate, on every motion, ``seeds`` reported seeds each. Returns the cells and
    the tuning record (knobs and scores)."""
    cells: list[StudyCell] = []
    tuning: dict[str, Any] = {}
    factors = tuple(factors)
    motions = tuple(motions)
    for sensor in sensors:
        for estimator in estimators:
            prior = prior_tuning(estimator, sensor)
            tuned, scores = tune(estimator, sensor, range(tuning_seeds), duration_s, factors)
            tuning[f'{estimator}/{sensor}'] = {'prior': prior, 'tuned': tuned, 'scores': scores}
            for setting, knob, gate in (
                ('prior', prior, True),
                ('tuned', tuned, True),
                ('tuned, no gate', tuned, False),
            ):
                for motion in motions:
                    cell = StudyCell(estimator, setting, knob, motion, sensor)
                    cell.runs = evaluate(
                        estimator, knob, motion, sensor, range(seeds), duration_s, gate
                    )
                    cells.append(cell)
                    if progress is not None:
                        progress(cell)
    return cells, tuning


def cell_means(cells: Iterable[StudyCell]) -> list[Mapping[str, Any]]:
    """One row per cell with the mean of each metric (inf settling counted as not settled)."""
    rows = []
    for c in cells:
        row: dict[str, Any] = {
            'estimator': c.estimator,
            'setting': c.setting,
            'knob': c.knob,
            'motion': c.motion,
            'sensor': c.sensor,
        }
        for name in c.runs[0]:
            values = np.array([r[name] for r in c.runs])
            finite = values[np.isfinite(values)]
            row[name] = float(np.mean(finite)) if finite.size else math.inf
        row['settled'] = sum(math.isfinite(r['settling_s']) for r in c.runs)
        row['n'] = len(c.runs)
        rows.append(row)
    return rows
