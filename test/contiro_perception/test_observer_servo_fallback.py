"""observer_node: the encoder -> servo fallback of /arm/state is bumpless, or the state ends.

The observer alone, fed by the test at 100 Hz: the true bending runs a circle of ~0.5 rad whose
radius breathes; the encoders measure it; the servo-derived bending over-reads it by 43 % plus a
take-up bias (what the sim graph shows: 0.70 rad from the servos at 0.49 rad true). Before the
calibration the servo fallback stepped /arm/state by 0.2-0.45 rad on the rig; here the step at
the encoder loss and return and the error against the truth (at each message's stamp) are
measured and printed. The encoders are lost as soon as the observer's /diagnostics report the
calibration trusted: a trusted fit must be good at once, and the pairs it needs take longer when
this process is starved. With a servo stream the calibration cannot fit (0.1 rad noise), the
encoders are lost once the fit has its pairs (so its residual, not their count, refuses it): the
fallback is refused and /arm/state ends within arm.max_publish_coast_s (0.1 s) of the last
encoder sample, so the controller holds and then stops instead of acting on it.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from contiro_model import cables
from contiro_model.rig import load_rig

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG_YAML = CONFIG / 'rig.yaml'
OBSERVER = CONFIG / 'observer.yaml'
RIG = load_rig()
OVER_READ = 1.43
TAKE_UP_RAD = np.array([0.012, -0.008])
# Guarantees (figures printed), on the /arm/state messages the samples produced (stamped with a
# sample's stamp; the timer's coasting ones only hold the last state and would measure this
# process's scheduling): consecutive states differ from the true motion between their stamps by
# at most STEP_BOUND_RAD; each state is within ERROR_BOUND_RAD of the truth at its stamp (the
# STO lag at <= 0.5 rad/s included); an untrusted fallback ends
# /arm/state within END_BOUND_S of the last encoder sample (0.1 s + two timer periods + margin).
# (measured with the encoders lost at the first trusted report, test and observer on one core
# next to a busy loop, 17 runs: step 0.003-0.008 rad, error 0.004-0.017 rad; the fit with the
# old prior of 1 was trusted 0.045-0.156 rad off, 0.155 in a fresh-clone CI run; the
# uncalibrated switch steps 0.13 rad at core level and 0.2-0.3 rad in the graph)
STEP_BOUND_RAD = 0.06
ERROR_BOUND_RAD = 0.05
END_BOUND_S = 0.2
MIN_PAIRS = 200  # arm.calibration_min_pairs in config/observer.yaml
FEED_TIMEOUT_S = 30.0  # 200 pairs are 2 s at 100 Hz; a starved feeder may run at 40 Hz


def _truth(t: float) -> np.ndarray:
    radius = 0.45 + 0.15 * math.sin(1.3 * t)
    return radius * np.array([math.cos(0.6 * t), math.sin(0.6 * t)])


def _stamp(t_s: float) -> Any:
    from builtin_interfaces.msg import Time

    sec = math.floor(t_s)
    return Time(sec=sec, nanosec=int((t_s - sec) * 1e9))


def _ns(message: Any) -> int:
    return int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)


def _stamp_s(message: Any) -> float:
    return float(message.header.stamp.sec) + 1e-9 * float(message.header.stamp.nanosec)


def _observer_values(array: Any) -> dict[str, str] | None:
    for status in array.status:
        if status.hardware_id == 'observer':
            return {kv.key: kv.value for kv in status.values}
    return None


class ArmFeeder:
    def __init__(self, probe: Any, servo_noise_rad: float) -> None:
        from sensor_msgs.msg import JointState

        self.joint_state = JointState
        self.clock = probe.node.get_clock()
        self.enc = probe.publisher('/encoders/joint_states', JointState)
        self.servo = probe.publisher('/servo/joint_states', JointState)
        self.encoders_on = True
        self.last_encoder_stamp_s = -math.inf
        self.sent_ns: list[int] = []  # header stamps of every sample published
        self.noise = servo_noise_rad
        self.rng = np.random.default_rng(11)

    def step(self) -> None:
        t = self.clock.now().nanoseconds * 1e-9
        u = _truth(t)
        if self.encoders_on:
            message = self.joint_state(name=['enc_0', 'enc_1', 'enc_2', 'enc_3'])
            message.position = [float(v) for v in cables.servo_angles_from_bending_vector(u, RIG)]
            message.header.stamp = _stamp(t)
            self.sent_ns.append(_ns(message))
            self.enc.publish(message)
            self.last_encoder_stamp_s = t
        u_s = OVER_READ * u + TAKE_UP_RAD + self.rng.normal(0.0, self.noise, 2)
        message = self.joint_state(name=['servo_0', 'servo_1', 'servo_2', 'servo_3'])
        message.position = [float(v) for v in cables.servo_angles_from_bending_vector(u_s, RIG)]
        message.header.stamp = _stamp(t + 0.005)
        self.sent_ns.append(_ns(message))
        self.servo.publish(message)

    def run(self, duration_s: float, until: Any = None) -> bool:
        """Feed at 100 Hz for ``duration_s`` or until ``until()`` holds (then True)."""
        end = time.monotonic() + duration_s
        next_step = time.monotonic()
        while time.monotonic() < end:
            self.step()
            if until is not None and until():
                return True
            next_step += 0.01
            time.sleep(max(0.0, next_step - time.monotonic()))
        return until is None


def _start(
    launcher: Any, probe: Any, servo_noise_rad: float
) -> tuple[ArmFeeder, Any, dict[str, str]]:
    """Both streams until the observer reports the calibration trusted or, if the servo stream
    is noisy, reports its pairs; returns that report's values."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from contiro_ros_common.process import wait_until

    launcher.start('observer', 'observer_node', (RIG_YAML, OBSERVER), {})
    arm = probe.record('/arm/state', JointState)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    topics = ['/encoders/joint_states', '/servo/joint_states']
    assert wait_until(
        lambda: all(probe.node.count_subscribers(t) > 0 for t in topics), timeout_s=30.0
    ), 'the observer must subscribe to its inputs'
    feed = ArmFeeder(probe, servo_noise_rad)
    report: dict[str, str] = {}

    def ready() -> bool:
        last = diagnostics.last()
        values = _observer_values(last) if last is not None else None
        if values is None:
            return False
        report.update(values)
        if servo_noise_rad < 0.01:
            return values.get('servo_calibration_trusted') == 'True'
        return int(values.get('servo_calibration_pairs', '0')) >= MIN_PAIRS

    assert feed.run(FEED_TIMEOUT_S, until=ready), f'calibration not ready: {report}'
    return feed, arm, report


def _series(
    arm: Any, since_s: float, sent_ns: list[int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    sent = np.sort(np.array(sent_ns if sent_ns is not None else [], dtype=np.int64))

    def was_sent(message: Any) -> bool:
        # The observer's stamp went through a float64 of ~1.7e9 s (0.24 us apart): compare to
        # 1 us (the samples are >= 5 ms apart), not exactly (that dropped half of them).
        k = int(np.searchsorted(sent, _ns(message)))
        near = sent[max(0, k - 1) : k + 1]
        return bool(near.size) and int(np.min(np.abs(near - _ns(message)))) <= 1000

    messages = [
        m for m in arm.snapshot()[0] if _stamp_s(m) >= since_s and (sent_ns is None or was_sent(m))
    ]
    messages.sort(key=_stamp_s)
    stamps = np.array([_stamp_s(m) for m in messages])
    states = np.array([list(m.position) for m in messages]).reshape(-1, 2)
    return stamps, states


@pytest.mark.ros
def test_encoder_loss_and_return_are_bumpless(launcher: Any, probe: Any) -> None:
    feed, arm, report = _start(launcher, probe, servo_noise_rad=1e-3)
    start_s = feed.last_encoder_stamp_s - 1.0
    feed.encoders_on = False
    lost_s = feed.last_encoder_stamp_s
    feed.run(2.0)
    feed.encoders_on = True
    feed.run(0.01)
    back_s = feed.last_encoder_stamp_s
    feed.run(1.0)
    stamps, states = _series(arm, start_s, feed.sent_ns)
    truth = np.array([_truth(t) for t in stamps]).reshape(-1, 2)
    error = np.linalg.norm(states - truth, axis=1)
    steps = np.linalg.norm(np.diff(states - truth, axis=0), axis=1)
    on_servo = (stamps > lost_s + 0.1) & (stamps < back_s)
    print(
        f'\n[observer fallback] {stamps.size} /arm/state, {int(on_servo.sum())} from the servo '
        f'stream; max step beyond the true motion {steps.max():.4f} rad '
        f'(bound {STEP_BOUND_RAD}), max |u - truth| '
        f'{error.max():.4f} rad (bound {ERROR_BOUND_RAD}), on the servo stream '
        f'{error[on_servo].max() if on_servo.any() else math.nan:.4f} rad, largest stamp gap '
        f'{np.diff(stamps).max():.3f} s; encoders lost at '
        f'{report.get("servo_calibration_pairs")} pairs, residual '
        f'{report.get("servo_calibration_residual_rad")} rad'
    )
    # >= 30 of the ~200 servo samples (the feeder slows to ~40 Hz on a loaded machine)
    assert on_servo.sum() >= 30, 'the calibrated servo stream must carry /arm/state'
    assert steps.max() <= STEP_BOUND_RAD
    assert error.max() <= ERROR_BOUND_RAD


@pytest.mark.ros
def test_untrusted_servo_fallback_ends_the_arm_state(launcher: Any, probe: Any) -> None:
    feed, arm, report = _start(launcher, probe, servo_noise_rad=0.1)
    assert report.get('servo_calibration_trusted') == 'False', report
    feed.encoders_on = False
    lost_s = feed.last_encoder_stamp_s
    feed.run(1.0)
    stamps, _ = _series(arm, lost_s)
    last = float(stamps.max()) - lost_s if stamps.size else 0.0
    print(
        f'\n[observer untrusted fallback] last /arm/state {last:.3f} s after the last encoder; '
        f'{report.get("servo_calibration_pairs")} pairs, residual '
        f'{report.get("servo_calibration_residual_rad")} rad'
    )
    assert last <= END_BOUND_S, 'an untrusted servo stream must not carry /arm/state'
    feed.encoders_on = True
    feed.run(0.5)
    stamps, _ = _series(arm, feed.last_encoder_stamp_s - 0.3)
    assert stamps.size >= 10, 'the encoders must bring /arm/state back'
