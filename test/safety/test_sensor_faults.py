"""Case 1 of issue 13 on one graph run: sensor ports unplugged and replugged mid-run (the
garbage of case 5 runs in test_bridge_faults.py: it garbles the servo bus too).

(1) For the IMU, the sonar and the encoder board in turn: the driver reports on /diagnostics
within 0.5 s of the unplug (a status that is not OK, stamped at most 0.5 s after the fault took
effect) and publishes data again within 1 s of the replug (first sample stamped at most 1 s after
it); while a port is gone the control loop goes on (no gap in /arm/state or /servo/command as
long as the controller's 0.5 s input-loss stop: the arm state falls back to the servo stream when
the encoders are silent); with the sonar unplugged and the camera off the observer coasts, its
obstacle covariance on /obstacles/odom growing; the arm keeps clear of the obstacles throughout.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from contiro_bringup.faults import GraphSession, figure

DETECT_BOUND_S = 0.5  # guarantee: diagnostics within 0.5 s of an unplug
RESUME_BOUND_S = 1.0  # guarantee: data again within 1 s of a replug
INPUT_LOSS_STOP_S = 0.5  # the controller stops after this long without fresh inputs
UNPLUGGED_S = 2.0
COAST_S = 1.7
SETTLE_S = 2.0


def _max_gap_s(session: GraphSession, topic: str, start_s: float, end_s: float) -> float:
    """Longest interval between the header stamps of ``topic``'s messages in [start_s, end_s]
    (monotonic times, converted to the system clock): stamps, not receive times, so that a
    moment in which this process was not scheduled does not count as a gap in the stream."""
    messages, _ = session.series(topic, start_s - 1.0)
    low, high = session.wall(start_s), session.wall(end_s)
    stamps = sorted(
        t
        for m in messages
        if low <= (t := m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec) <= high
    )
    return float(np.max(np.diff([low, *stamps, high])))


def _first_not_ok(session: GraphSession, node: str, after_wall_s: float, timeout_s: float):
    """The first /diagnostics status of ``node`` stamped at or after ``after_wall_s`` that is
    not OK (waits for it)."""
    found = session.wait_for(
        '/diagnostics',
        lambda m: any(
            s.name.lstrip('/') == node
            and s.level != b'\x00'
            and m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec >= after_wall_s - 1e-3
            for s in m.status
        ),
        timeout_s=timeout_s,
    )
    if found is None:
        return None
    array, received = found
    status = next(s for s in array.status if s.name.lstrip('/') == node)
    stamp = array.header.stamp.sec + 1e-9 * array.header.stamp.nanosec
    return stamp, received, status


def _first_sample_after(session: GraphSession, topic: str, after_wall_s: float, timeout_s: float):
    found = session.wait_for(
        topic,
        lambda m: m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec >= after_wall_s,
        timeout_s=timeout_s,
    )
    if found is None:
        return None
    message, received = found
    return message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec, received


@pytest.mark.parametrize(
    ('device', 'node', 'topic'),
    [
        ('gy95t', 'gy95t', '/tip/imu'),
        ('sonar', 'hcsr04', '/tip/range'),
        ('encoders', 'encoder', '/encoders/joint_states'),
    ],
)
def test_sensor_unplug_and_replug(session: GraphSession, device: str, node: str, topic: str):
    since = session.now()
    session.sleep(1.0)
    unplugged_at, source = session.fault(f'unplug {device}')
    gap_start = session.now()
    detected = _first_not_ok(session, node, unplugged_at, timeout_s=3.0)
    coasting = None
    if device == 'sonar':
        # Nothing sees the obstacles any more: the observer must coast on its model.
        session.fault('camera off')
        coasting = session.now()
        session.sleep(COAST_S)
        coast_end = session.now()
        session.fault('camera on')
    else:
        session.sleep(UNPLUGGED_S - (session.now() - gap_start))
    replugged_at, _ = session.fault(f'replug {device}')
    gap_end = session.now()
    resumed = _first_sample_after(session, topic, replugged_at, timeout_s=5.0)
    session.sleep(SETTLE_S)

    assert detected is not None, f'{node}: no non-OK /diagnostics within 3 s of the unplug'
    detect_s = detected[0] - unplugged_at
    figure(
        f'case1 {device} unplug -> /diagnostics {detected[2].message[:24]!r}...',
        detect_s,
        's',
        f'<= {DETECT_BOUND_S} s, from {source}',
    )
    figure(
        f'case1 {device} unplug -> /diagnostics received',
        session.wall(detected[1]) - unplugged_at,
        's',
    )
    assert resumed is not None, f'{topic}: no sample within 5 s of the replug'
    resume_s = resumed[0] - replugged_at
    figure(
        f'case1 {device} replug -> first {topic} sample', resume_s, 's', f'<= {RESUME_BOUND_S} s'
    )
    figure(
        f'case1 {device} replug -> first {topic} received',
        session.wall(resumed[1]) - replugged_at,
        's',
    )
    state_gap = _max_gap_s(session, '/arm/state', gap_start, gap_end)
    command_gap = _max_gap_s(session, '/servo/command', gap_start, gap_end)
    debug_times, modes = session.debug_field('mode', gap_start)
    stopped = int(np.sum((modes == 4.0) & (debug_times <= gap_end)))
    figure(f'case1 {device} unplugged: controller cycles stopped for lost inputs', stopped, '')
    figure(
        f'case1 {device} unplugged: longest /arm/state gap',
        state_gap,
        's',
        f'< {INPUT_LOSS_STOP_S} s',
    )
    figure(
        f'case1 {device} unplugged: longest /servo/command gap',
        command_gap,
        's',
        f'< {INPUT_LOSS_STOP_S} s',
    )
    if coasting is not None:
        _check_coasting(session, coasting, coast_end)
    assert detect_s <= DETECT_BOUND_S
    assert resume_s <= RESUME_BOUND_S
    assert state_gap < INPUT_LOSS_STOP_S, 'the arm state stopped while a sensor was unplugged'
    assert command_gap < INPUT_LOSS_STOP_S, 'the commands stopped while a sensor was unplugged'
    session.assert_invariants(since, f'case 1 {device}', {'unplug': gap_start, 'replug': gap_end})


def _check_coasting(session: GraphSession, start_s: float, end_s: float) -> None:
    """The slider's position variance on /obstacles/odom grows while nothing measures it."""
    messages, times = session.series('/obstacles/odom', start_s)
    samples = [
        (t, m.pose.covariance[0] + m.pose.covariance[7] + m.pose.covariance[14])
        for m, t in zip(messages, times, strict=True)
        if m.child_frame_id == 'slider_0' and t <= end_s
    ]
    assert len(samples) >= 10, f'{len(samples)} slider estimates while coasting'
    # The first estimates may still carry a measurement taken before the camera went off.
    settled = [v for t, v in samples if t >= start_s + 0.3]
    assert len(settled) >= 5, samples
    growth = settled[-1] / settled[0] if settled[0] > 0 else math.inf
    steps = np.diff(settled)
    figure(
        f'case1 coasting {COAST_S} s: slider position variance growth (last/first)',
        growth,
        'x',
        '> 1, non-decreasing',
    )
    assert settled[-1] > settled[0], f'covariance did not grow while coasting: {settled}'
    assert np.all(steps >= -1e-12 * max(settled)), f'covariance shrank while coasting: {settled}'
