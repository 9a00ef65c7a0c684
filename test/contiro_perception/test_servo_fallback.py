"""Servo calibration and the encoder -> servo fallback of the arm state (ROS-free, sample time).

The synthetic rig: the true bending runs an O path whose radius breathes (so the fit sees both
axes and several radii); the encoders measure it (0.5 mrad noise); the servo-derived bending
over-reads it by 43 % plus a pretension take-up bias and a small cubic term the affine fit
cannot represent, as the mock's cable stretch does (sim graph: 0.70 rad from the servos where
the encoders read 0.49 rad). Both streams at 100 Hz, 5 ms apart; the encoders drop out for 5 s.
The harness feeds the estimator exactly as the observer node does (selector decision, standby
samples to the calibration only).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from contiro_model import cables
from contiro_model.rig import load_rig
from contiro_perception.arm_state import ArmStateEstimator
from contiro_perception.servo_calibration import ServoCalibration
from contiro_perception.sources import FEED, OUT_OF_ORDER, UNTRUSTED, ArmSourceSelector

RIG = load_rig()
OVER_READ = 1.43
TAKE_UP_RAD = np.array([0.012, -0.008])
LOSS_S = (20.0, 25.0)
END_S = 35.0
# Guarantees checked (with the figures printed): across the encoder loss and return the arm
# state moves by at most STEP_BOUND_RAD between two published samples (the true motion is
# ~2 mrad per 10 ms), and it stays within ERROR_BOUND_RAD of the truth throughout.
STEP_BOUND_RAD = 0.01
ERROR_BOUND_RAD = 0.02


def _truth(t: float) -> np.ndarray:
    radius = 0.55 + 0.2 * math.sin(0.23 * t)
    w = 2.0 * math.pi / 20.0
    return radius * np.array([math.cos(w * t), math.sin(w * t)])


def _servo_bending(u: np.ndarray, nonlinear: float) -> np.ndarray:
    return OVER_READ * u + TAKE_UP_RAD + nonlinear * float(u @ u) * u


def _run(
    calibration: ServoCalibration | None, nonlinear: float = 0.01, servo_noise_rad: float = 1e-3
) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    est = ArmStateEstimator(RIG, encoder_weight=1.0, max_coast_s=0.05, calibration=calibration)
    sel = ArmSourceSelector('encoders', fallback_timeout_s=0.05)
    times, states, truths, feeding, untrusted = [], [], [], [], 0
    for k in range(int(END_S / 0.005)):
        t = 0.005 * k
        u = _truth(t)
        if k % 2 == 0:
            if LOSS_S[0] <= t < LOSS_S[1]:
                continue
            source = 'encoders'
            angles = cables.servo_angles_from_bending_vector(u + rng.normal(0.0, 5e-4, 2), RIG)
        else:
            source = 'servo'
            u_s = _servo_bending(u, nonlinear) + rng.normal(0.0, servo_noise_rad, 2)
            angles = cables.servo_angles_from_bending_vector(u_s, RIG)
        trusted = source != 'servo' or calibration is None or calibration.trusted
        decision = sel.offer(source, t, trusted)
        assert decision != OUT_OF_ORDER
        if decision != FEED:
            untrusted += decision == UNTRUSTED
            observe = est.observe_servo_angles if source == 'servo' else est.observe_encoder_angles
            observe(t, angles)
            continue
        update = est.update_servo_angles if source == 'servo' else est.update_encoder_angles
        if update(t, angles):
            times.append(t)
            states.append(est.state[0])
            truths.append(u)
            feeding.append(sel.feeding)
    return {
        't': np.array(times),
        'u': np.array(states),
        'truth': np.array(truths),
        'feeding': np.array(feeding),
        'untrusted': np.array(untrusted),
        'switches': np.array(sel.switches),
    }


def _window(run: dict[str, np.ndarray], start: float, end: float) -> np.ndarray:
    return (run['t'] >= start) & (run['t'] < end)


def test_calibration_recovers_the_affine_over_read() -> None:
    cal = ServoCalibration(time_constant_s=30.0, min_pairs=100)
    rng = np.random.default_rng(3)
    assert not cal.trusted
    for k in range(1500):
        t = 0.01 * k
        u = _truth(t)
        cal.observe_servo(t - 0.003, _servo_bending(u, 0.0) + rng.normal(0.0, 1e-4, 2))
        cal.observe_servo(t + 0.007, _servo_bending(_truth(t + 0.007), 0.0))
        assert cal.observe_encoder(t, u)
    print(f'\nG = {cal.gain.ravel()}, b = {cal.bias_rad}, residual {cal.residual_rms_rad:.2e} rad')
    np.testing.assert_allclose(cal.gain, np.eye(2) / OVER_READ, atol=2e-3)
    np.testing.assert_allclose(cal.bias_rad, -TAKE_UP_RAD / OVER_READ, atol=1e-3)
    assert cal.trusted
    u = np.array([-0.4, 0.3])
    np.testing.assert_allclose(cal.correct(_servo_bending(u, 0.0)), u, atol=2e-3)


def test_a_glitch_does_not_move_a_trusted_fit_but_a_lasting_one_ends_the_trust() -> None:
    cal = ServoCalibration(min_pairs=100, max_residual_rad=0.03, outlier_gate_rad=0.1)
    t = 0.0
    for k in range(300):
        t = 0.01 * k
        cal.observe_servo(t, _servo_bending(_truth(t), 0.0))
        cal.observe_encoder(t, _truth(t))
    assert cal.trusted
    theta = cal.theta.copy()
    t += 0.01
    cal.observe_servo(t, _servo_bending(_truth(t), 0.0))
    assert not cal.observe_encoder(t, _truth(t) + 0.5)  # one corrupted encoder frame
    assert cal.outliers == 1
    np.testing.assert_array_equal(cal.theta, theta)
    assert cal.trusted
    lost_after_s = math.nan
    for k in range(100):  # the streams now disagree by 0.3 rad for 1 s
        t += 0.01
        cal.observe_servo(t, _servo_bending(_truth(t), 0.0))
        cal.observe_encoder(t, _truth(t) + 0.3)
        if not cal.trusted:
            lost_after_s = 0.01 * (k + 1)
            break
    print(f'\ntrust lost {lost_after_s:.2f} s into a 0.3 rad disagreement')
    assert lost_after_s <= 0.5  # residual RMS (1 s forgetting) past 0.03 rad
    np.testing.assert_array_equal(cal.theta, theta)  # nothing of it was learnt while trusted


def test_calibration_pairs_only_close_samples_and_does_not_wind_up_when_still() -> None:
    cal = ServoCalibration(max_pair_gap_s=0.02, max_variance=100.0)
    assert not cal.observe_encoder(0.0, [0.1, 0.1])  # no servo sample yet
    cal.observe_servo(0.0, [0.2, 0.2])
    assert not cal.observe_encoder(0.05, [0.1, 0.1])  # 50 ms apart: no pair
    assert not cal.observe_encoder(0.01, [math.nan, 0.1])  # non-finite: ignored
    cal.observe_servo(0.01, [math.inf, 0.0])  # ignored, the 0.0 s sample stays
    assert cal.observe_encoder(0.01, [0.1, 0.1])
    # A still arm for 10 minutes: one direction of data only, the covariance stays capped.
    for k in range(60_000):
        t = 0.02 + 0.01 * k
        cal.observe_servo(t, [0.2, 0.2])
        cal.observe_encoder(t, [0.1, 0.1])
    assert float(np.trace(cal.covariance)) <= 100.0 + 1e-9
    assert np.all(np.isfinite(cal.theta))
    np.testing.assert_allclose(cal.correct([0.2, 0.2]), [0.1, 0.1], atol=1e-6)
    with pytest.raises(ValueError):
        ServoCalibration(time_constant_s=0.0)
    with pytest.raises(ValueError):
        ServoCalibration(min_pairs=0)


def test_encoder_loss_and_return_are_bumpless_with_the_calibration() -> None:
    run = _run(ServoCalibration(time_constant_s=30.0, max_residual_rad=0.03, min_pairs=200))
    t, u, truth = run['t'], run['u'], run['truth']
    error = np.linalg.norm(u - truth, axis=1)
    steps = np.linalg.norm(np.diff(u, axis=0), axis=1)
    around = (t[1:] > LOSS_S[0] - 0.5) & (t[1:] < LOSS_S[1] + 0.5)
    settled = t > 3.0  # the first seconds are the STO's start from the first sample
    fallback = _window(run, LOSS_S[0] + 0.05, LOSS_S[1])
    print(
        f'\n[fallback] max step around the switches {steps[around].max():.4f} rad '
        f'(bound {STEP_BOUND_RAD}), max |u - truth| {error[settled].max():.4f} rad '
        f'(bound {ERROR_BOUND_RAD}), on the servo stream {error[fallback].max():.4f} rad, '
        f'switches {int(run["switches"])}'
    )
    assert int(run['switches']) == 2  # to the servo stream and back
    assert set(run['feeding'][fallback]) == {'servo'}
    assert set(run['feeding'][_window(run, LOSS_S[1] + 0.02, END_S)]) == {'encoders'}
    # no gap longer than the fallback timeout plus one servo period
    assert float(np.max(np.diff(t))) <= 0.05 + 0.011
    assert steps[around].max() <= STEP_BOUND_RAD
    assert error[settled].max() <= ERROR_BOUND_RAD


def test_without_the_calibration_the_fallback_steps_by_the_stretch() -> None:
    """The failure the calibration removes: raw servo bending steps the state by ~0.3 rad."""
    run = _run(None)
    steps = np.linalg.norm(np.diff(run['u'], axis=0), axis=1)
    error = np.linalg.norm(run['u'] - run['truth'], axis=1)
    fallback = _window(run, LOSS_S[0] + 0.05, LOSS_S[1])
    print(
        f'\n[raw fallback] max step {steps.max():.3f} rad, max |u - truth| on the servo stream '
        f'{error[fallback].max():.3f} rad'
    )
    assert steps.max() > 0.1
    assert error[fallback].max() > 0.1


def test_an_untrusted_calibration_does_not_drive_the_arm() -> None:
    """Servo bending the affine fit cannot follow (residual ~0.1 rad > 0.03 rad): after the
    encoder loss nothing is fed, so the arm state ends instead of following the servo stream."""
    cal = ServoCalibration(max_residual_rad=0.03, min_pairs=200)
    run = _run(cal, servo_noise_rad=0.1)
    print(f'\n[untrusted] residual {cal.residual_rms_rad:.3f} rad, {int(run["untrusted"])} refused')
    assert not cal.trusted
    assert int(run['untrusted']) > 400  # every servo sample of the 5 s loss
    assert not np.any(_window(run, LOSS_S[0] + 0.01, LOSS_S[1]))
    assert set(run['feeding']) == {'encoders'}


def test_selector_refuses_only_an_untrusted_fallback() -> None:
    sel = ArmSourceSelector('encoders', fallback_timeout_s=0.05)
    assert sel.offer('encoders', 0.0) == FEED
    assert sel.offer('servo', 0.01, trusted=False) != FEED  # standby: the primary is live
    assert sel.offer('servo', 0.2, trusted=False) == UNTRUSTED
    assert sel.feeding == 'encoders' and sel.switches == 0
    assert sel.offer('servo', 0.21, trusted=True) == FEED
    assert sel.feeding == 'servo' and sel.switches == 1
    assert sel.offer('encoders', 0.22, trusted=False) == FEED  # the primary is never refused
    blend = ArmSourceSelector('blend', 0.05)
    assert blend.offer('servo', 0.0, trusted=False) == FEED
