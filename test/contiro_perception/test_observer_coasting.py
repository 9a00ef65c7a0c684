"""observer_node coasts when an input goes silent, and says so (issue 13, case 1).

The observer alone, fed by the test at controlled rates (encoders and servo 100 Hz, camera
30 Hz per obstacle, sonar ~16 Hz; straight arm, the slider's rail above the tip so the sonar
sees it). One input at a time stops:

* camera: the static post is seen by nothing else, so its /obstacles/odom pose and twist
  covariance must grow strictly with every message until the camera returns, then drop; the
  camera must be named in ``silent_inputs`` on /diagnostics within 0.5 s of its last sample;
* encoders (and the sonar): the arm state must switch to the servo stream after
  arm.fallback_timeout_s (0.05 s) and /diagnostics must report the switch and both silent
  inputs within 0.5 s; the encoders' return switches back.

The latencies are measured from the test's last publish to the probe's receipt of the report
(so they include DDS and the probe's own scheduling) and printed.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG = CONFIG / 'rig.yaml'
OBSERVER = CONFIG / 'observer.yaml'
REPORT_WITHIN_S = 0.5  # the guarantee: a silent input named on /diagnostics within 0.5 s
RAIL_ABOVE_TIP = [0.0, 0.0, 0.9, 0.0, 1.0, 0.0]
SLIDER = (0.0, 0.0, 0.9)
STATIC = (0.26, 0.0, 0.0)


def _stamp(t_s: float) -> Any:
    from builtin_interfaces.msg import Time

    sec = math.floor(t_s)
    return Time(sec=sec, nanosec=int((t_s - sec) * 1e9))


def _stamp_s(message: Any) -> float:
    return float(message.header.stamp.sec) + 1e-9 * float(message.header.stamp.nanosec)


class Feeder:
    """Publishes the observer's inputs from the test at fixed rates; sources can be muted."""

    def __init__(self, probe: Any) -> None:
        from geometry_msgs.msg import TransformStamped
        from sensor_msgs.msg import JointState, Range

        from contiro_ros_common.conversions import obstacle_detection

        self.clock = probe.node.get_clock()
        self.enc = probe.publisher('/encoders/joint_states', JointState)
        self.servo = probe.publisher('/servo/joint_states', JointState)
        self.cam = probe.publisher('/camera/obstacles', TransformStamped)
        self.sonar = probe.publisher('/tip/range', Range)
        self.on = {'encoders': True, 'servo': True, 'camera': True, 'sonar': True}
        self.last_publish = {name: -math.inf for name in self.on}  # time.monotonic
        self.rng = np.random.default_rng(5)
        self.k = 0
        self._types = (JointState, obstacle_detection, Range)

    def now_s(self) -> float:
        return self.clock.now().nanoseconds * 1e-9

    def step(self) -> None:
        joint_state, detection, range_type = self._types
        t = self.now_s()
        if self.on['encoders']:
            message = joint_state(name=['enc_0', 'enc_1', 'enc_2', 'enc_3'], position=[0.0] * 4)
            message.header.stamp = _stamp(t)
            self.enc.publish(message)
            self.last_publish['encoders'] = time.monotonic()
        if self.on['servo']:
            message = joint_state(
                name=['servo_0', 'servo_1', 'servo_2', 'servo_3'], position=[0.0] * 4
            )
            message.header.stamp = _stamp(t + 0.0005)
            self.servo.publish(message)
            self.last_publish['servo'] = time.monotonic()
        if self.on['camera'] and self.k % 3 == 0:
            for obstacle_id, xyz in (('slider_0', SLIDER), ('static_0', STATIC)):
                jitter = self.rng.normal(0.0, 0.001, 3)
                centre = [float(a + b) for a, b in zip(xyz, jitter, strict=True)]
                self.cam.publish(detection(_stamp(t), obstacle_id, centre))
            self.last_publish['camera'] = time.monotonic()
        if self.on['sonar'] and self.k % 6 == 1:
            echo = range_type(radiation_type=range_type.ULTRASOUND, field_of_view=0.2618)
            echo.header.stamp = _stamp(t + 0.001)
            echo.min_range, echo.max_range = 0.02, 4.0
            echo.range = 0.275 + 0.001 * float(self.rng.normal())
            echo.variance = 9e-6
            self.sonar.publish(echo)
            self.last_publish['sonar'] = time.monotonic()
        self.k += 1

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


def _observer_values(array: Any) -> dict[str, str] | None:
    for status in array.status:
        if status.hardware_id == 'observer':
            return {kv.key: kv.value for kv in status.values}
    return None


def _first_report(recording: Any, since: float, predicate: Any) -> float | None:
    """Receive time (monotonic) of the first observer report after ``since`` that holds."""
    messages, times = recording.snapshot()
    for message, received in zip(messages, times, strict=True):
        if received < since:
            continue
        values = _observer_values(message)
        if values is not None and predicate(values):
            return received
    return None


def _silent(values: dict[str, str]) -> set[str]:
    return set(values.get('silent_inputs', 'none').split(','))


@pytest.mark.ros
def test_observer_coasts_with_growing_covariance_and_reports_silent_inputs(
    launcher: Any, probe: Any
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    launcher.start(
        'observer', 'observer_node', (RIG, OBSERVER), {'obstacles.rail_values': RAIL_ABOVE_TIP}
    )
    odom = probe.record('/obstacles/odom', Odometry)
    arm = probe.record('/arm/state', JointState)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    topics = ['/encoders/joint_states', '/servo/joint_states', '/camera/obstacles', '/tip/range']
    assert wait_until(
        lambda: all(probe.node.count_subscribers(t) > 0 for t in topics), timeout_s=30.0
    ), 'the observer must subscribe to its inputs'
    feed = Feeder(probe)

    def static_messages(after_s: float = -math.inf) -> list[Any]:
        return [
            m
            for m in odom.snapshot()[0]
            if m.child_frame_id == 'static_0' and _stamp_s(m) > after_s
        ]

    def all_fine() -> bool:
        last = diagnostics.last()
        values = _observer_values(last) if last is not None else None
        return (
            values is not None
            and _silent(values) == {'none'}
            and values.get('arm_stream') == 'encoders'
            and len(static_messages()) > 50
        )

    assert feed.run(20.0, until=all_fine), 'the observer must track with every input live'
    feed.run(1.0)

    # 1. The camera stops: the static post coasts.
    feed.on['camera'] = False
    feed.run(0.01)
    camera_stop = feed.last_publish['camera']
    last_camera_stamp_s = feed.now_s() - (time.monotonic() - camera_stop)
    feed.run(1.5)
    reported = _first_report(diagnostics, camera_stop, lambda v: 'camera' in _silent(v))
    coasting = static_messages(after_s=last_camera_stamp_s + 0.05)
    pose_var = np.array([m.pose.covariance[0] for m in coasting])
    twist_var = np.array([m.twist.covariance[0] for m in coasting])
    stamps = np.array([_stamp_s(m) for m in coasting])
    order = np.argsort(stamps)
    pose_var, twist_var, stamps = pose_var[order], twist_var[order], stamps[order]

    # 2. The camera returns: the covariance drops back, the report clears.
    feed.on['camera'] = True
    back = time.monotonic()
    assert feed.run(
        5.0, until=lambda: _first_report(diagnostics, back, lambda v: _silent(v) == {'none'})
    ), 'the report must clear when the camera returns'
    feed.run(0.5)
    settled = static_messages(after_s=feed.now_s() - 0.3)

    # 3. The encoders and the sonar stop: the arm falls back to the servo stream.
    feed.on['encoders'] = False
    feed.on['sonar'] = False
    feed.run(0.01)
    encoders_stop = feed.last_publish['encoders']
    sonar_stop = feed.last_publish['sonar']
    feed.run(1.5)
    switched = _first_report(diagnostics, encoders_stop, lambda v: v.get('arm_stream') == 'servo')
    enc_silent = _first_report(diagnostics, encoders_stop, lambda v: 'encoders' in _silent(v))
    sonar_silent = _first_report(diagnostics, sonar_stop, lambda v: 'sonar' in _silent(v))
    arm_count = arm.count()
    feed.run(0.5)
    arm_fed_by_servo = arm.count() - arm_count
    feed.on['encoders'] = True
    back = time.monotonic()
    returned = feed.run(
        5.0,
        until=lambda: _first_report(diagnostics, back, lambda v: v.get('arm_stream') == 'encoders'),
    )

    def late(t: float | None, since: float) -> str:
        return 'never' if t is None else f'{t - since:.3f} s'

    print(
        f'\ncamera silent reported after {late(reported, camera_stop)}; static_0 coasting: '
        f'{stamps.size} messages over {stamps[-1] - stamps[0] if stamps.size else 0:.2f} s, '
        f'pose var {pose_var[0] if pose_var.size else math.nan:.3e} -> '
        f'{pose_var[-1] if pose_var.size else math.nan:.3e} m^2, twist var '
        f'{twist_var[0] if twist_var.size else math.nan:.3e} -> '
        f'{twist_var[-1] if twist_var.size else math.nan:.3e} m^2/s^2; '
        f'after the camera returned {settled[-1].pose.covariance[0] if settled else math.nan:.3e}'
        f'\narm stream servo after {late(switched, encoders_stop)}, encoders silent after '
        f'{late(enc_silent, encoders_stop)}, sonar silent after {late(sonar_silent, sonar_stop)}; '
        f'{arm_fed_by_servo} /arm/state in 0.5 s from the servo stream'
    )
    assert reported is not None and reported - camera_stop <= REPORT_WITHIN_S
    assert stamps.size >= 40, 'the coasting track must keep publishing (50 Hz)'
    assert np.all(np.diff(stamps) > 0.0)
    assert np.all(np.diff(pose_var) > 0.0), 'pose covariance must grow while coasting'
    assert np.all(np.diff(twist_var) > 0.0), 'twist covariance must grow while coasting'
    assert settled and settled[-1].pose.covariance[0] < pose_var[-1], 'reset on measurements'
    assert switched is not None and switched - encoders_stop <= REPORT_WITHIN_S
    assert enc_silent is not None and enc_silent - encoders_stop <= REPORT_WITHIN_S
    assert sonar_silent is not None and sonar_silent - sonar_stop <= REPORT_WITHIN_S
    assert arm_fed_by_servo >= 20, 'the servo stream must feed /arm/state'
    assert returned, 'the arm state must return to the encoders'
