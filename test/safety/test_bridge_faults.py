"""Cases 6, 3, 2 and 5 of issue 13 on one graph run, in this order: /estop, servo alarms
(overload, overheat), the servo bus lost and back, random bytes on every serial line.

Torque is read from the mock's ground truth, /mock/servo_torque_enable (each servo's Torque
Enable register, stamped with the ROS time it changed), and compared with the stamp of the
fault (/mock/fault_events) or the send time of /estop; both are system-clock times.

(6) /estop true: every servo's torque off, all four in the same bus cycle (stamps within one
10 ms cycle of each other), at most TORQUE_OFF_BOUND_S after /estop was sent (the bridge acts
from its /estop callback; the bound allows the delivery and scheduling of a loaded 2-core
machine, which one cycle does not); /estop false leaves the torque off until
~/enable_torque true, after which it comes back with the controller's commands.
(3) An overload / overheat alarm on one servo: torque off on every servo (the alarmed one
switches itself off; the bridge switches the other three in one cycle, all four off at most
TORQUE_OFF_BOUND_S after the mock raised the alarm), latched (still off 1 s later, ERROR on
/diagnostics) until ~/reset_fault; then torque comes back with the commands.
(2) The bus unplugged: the bridge reports ERROR on /diagnostics and stops publishing
/servo/joint_states; replugged while the controller is frozen it reconnects (servo states
again) but does not resume: torque stays off with no fresh command; once the controller runs
again torque comes back.
(5) ``noise all on`` for 10 s: every line, the servo bus included, carries random bytes at its
full rate. No crash, nothing non-finite, no command outside limits; every sensor stream is back
within 5 s of the noise ending. With the bus garbled the bridge loses it (the servos keep
their last goal) and the arm state loses both its sources, so the software has no control
for most of the 10 s.

The slider is parked (``parked_slider_overrides``): each case takes the servos out of the
software's hands for a while (torque off, or the bus gone with the servos on their last goal),
and an arm that cannot move cannot keep clear of an obstacle that drives into it; the static
post stays, so "no contact" tests what the arm itself does.
"""

from __future__ import annotations

import pytest

from contiro_bringup.faults import GraphSession, figure, parked_slider_overrides

CYCLE_S = 0.010  # the bridge's bus cycle (cycle_rate_hz 100)
TORQUE_OFF_BOUND_S = 0.05  # event -> every servo off, end to end on a loaded machine
REARM_BOUND_S = 1.0  # enable / reset -> torque on again with the controller's commands
LATCH_CHECK_S = 1.0
STAMP_SLACK_S = 0.005  # receive (monotonic) and stamp (system) clocks, mapped at session start
BUS_DETECT_BOUND_S = 0.5  # bus_error_tolerance_s 0.2 + one 1 Hz-or-on-change report
RECONNECT_BOUND_S = 1.5  # reconnect_period_s 0.25, SDK ping and set-up

NOISE_S = 10.0
NOISE_SETTLE_S = 2.0

GRAPH_OVERRIDES = parked_slider_overrides()


def arm(session: GraphSession) -> None:
    """Bring the bridge to a known state: no estop, no fault, enabled, torque on."""
    session.estop(False)
    session.reset_fault()
    assert session.enable_torque(True).success
    since = session.now()
    assert session.wait_torque(True, since - 0.5, timeout_s=5.0) is not None, (
        f'torque not on after estop false, reset and enable: {session.torque_states(since)[-3:]}'
    )
    session.sleep(1.0)


def _off_within_one_cycle(
    session: GraphSession, since_s: float, what: str, alarmed: int | None = None
) -> float:
    """Stamp at which the last servo went off (after ``since_s``); asserts that all four did,
    the ones the bridge switched off (all but the ``alarmed`` servo index, which switches itself
    off as the MX-64 does on an alarm) with stamps no more than one cycle apart."""
    # Only changes after since_s: a state DDS delivers again (latched history, re-matched
    # subscription) carries its old stamp.
    changed_after = session.wall(since_s) - STAMP_SLACK_S
    found = session.wait_torque(False, since_s, timeout_s=3.0, stamped_after_s=changed_after)
    assert found is not None, f'{what}: torque not off on every servo within 3 s'
    states = [s for s in session.torque_states(since_s) if changed_after <= s[0] <= found[0] + 1e-6]
    # The stamp at which each servo was first reported off.
    first_off: dict[int, float] = {}
    for stamp, _received, enabled, _errors in states:
        for servo, value in enumerate(enabled):
            if value == 0.0 and servo not in first_off:
                first_off[servo] = stamp
    by_bridge = [t for servo, t in first_off.items() if servo != alarmed]
    spread = max(by_bridge) - min(by_bridge)
    figure(f'{what}: spread of the four torque-off stamps', spread, 's', f'<= {CYCLE_S} s')
    assert spread <= CYCLE_S, f'{what}: servos went off over {spread:.4f} s: {first_off}'
    return found[0]


def _stamp(state: tuple[float, float, list[float], list[float]]) -> float:
    return state[0]


def _stays_off(
    session: GraphSession, since_s: float, duration_s: float, what: str, off_stamp_s: float
) -> None:
    """No servo's torque on again after it went off at ``off_stamp_s``. Judged by stamps: a
    torque that comes on is a change, stamped when it happened; a message stamped before the
    torque went off (one of the latched history DDS delivers again when the probe's
    subscription re-matches, as a loaded run showed) says nothing about what came after."""
    session.sleep(duration_s)
    on = [
        s
        for s in session.torque_states(since_s)
        if s[0] > off_stamp_s and any(v != 0.0 for v in s[2])
    ]
    assert not on, f'{what}: torque came back on by itself: {on[:3]}'


def test_estop_torque_off_and_explicit_rearm(session: GraphSession) -> None:
    arm(session)
    since = session.now()
    sent = session.estop(True)
    off_at = _off_within_one_cycle(session, since, 'case6 estop')
    latency = figure(
        'case6 /estop true sent -> every servo off',
        off_at - sent,
        's',
        f'<= {TORQUE_OFF_BOUND_S} s',
    )
    _stays_off(session, since + 0.2, 0.5, 'estop true', off_at)
    released = session.now()
    session.estop(False)
    _stays_off(session, released, LATCH_CHECK_S, 'estop false without enable', off_at)
    enabled = session.now()
    enable_wall = session.wall(enabled)
    assert session.enable_torque(True).success
    back = session.wait_torque(
        True, enabled, timeout_s=3.0, stamped_after_s=enable_wall - STAMP_SLACK_S
    )
    assert back is not None, 'torque not back within 3 s of ~/enable_torque true'
    figure(
        'case6 ~/enable_torque true -> torque on',
        back[0] - enable_wall,
        's',
        f'<= {REARM_BOUND_S} s',
    )
    assert latency <= TORQUE_OFF_BOUND_S
    assert back[0] - enable_wall <= REARM_BOUND_S
    session.sleep(1.0)
    session.assert_invariants(since, 'case 6 estop', {'enable': enabled, 'torque on': back[1]})


@pytest.mark.parametrize('alarm', ['overload', 'overheat'])
def test_servo_alarm_torque_off_latched_until_reset(session: GraphSession, alarm: str) -> None:
    arm(session)
    since = session.now()
    raised_at, source = session.fault(f'{alarm} 2')
    off_at = _off_within_one_cycle(session, since, f'case3 {alarm}', alarmed=1)  # id 2
    latency = figure(
        f'case3 {alarm} on servo id 2 -> every servo off',
        off_at - raised_at,
        's',
        f'<= {TORQUE_OFF_BOUND_S} s, from {source}',
    )
    _stays_off(session, since + 0.2, LATCH_CHECK_S, f'{alarm} latched', off_at)
    errors = [d for d in session.diagnostics('dynamixel_bridge', since) if d[2] == 2]
    assert errors, f'{alarm}: no ERROR from the bridge on /diagnostics'
    figure(f'case3 {alarm} -> bridge ERROR on /diagnostics', errors[0][0] - raised_at, 's')
    reset = session.now()
    reply = session.reset_fault()
    assert reply.success, f'reset_fault refused: {reply.message}'
    back = session.wait_torque(
        True, reset, timeout_s=3.0, stamped_after_s=session.wall(reset) - STAMP_SLACK_S
    )
    assert back is not None, f'{alarm}: torque not back within 3 s of ~/reset_fault'
    figure(
        f'case3 {alarm} ~/reset_fault -> torque on',
        back[0] - session.wall(reset),
        's',
        f'<= {REARM_BOUND_S} s',
    )
    assert latency <= TORQUE_OFF_BOUND_S
    assert back[0] - session.wall(reset) <= REARM_BOUND_S
    session.sleep(1.0)
    session.assert_invariants(since, f'case 3 {alarm}', {'reset': reset, 'torque on': back[1]})


def test_bus_lost_reconnects_and_resumes_only_on_fresh_commands(session: GraphSession) -> None:
    arm(session)
    since = session.now()
    lost_at, source = session.fault('unplug dynamixel')
    lost_mono = session.now()
    found = session.wait_for(
        '/diagnostics',
        lambda m: any(
            s.name.lstrip('/') == 'dynamixel_bridge' and s.level == b'\x02' for s in m.status
        ),
        since_s=lost_mono - 0.1,
        timeout_s=3.0,
    )
    assert found is not None, 'bus lost: no ERROR from the bridge within 3 s'
    stamp = found[0].header.stamp
    detect = figure(
        'case2 bus unplugged -> bridge ERROR on /diagnostics',
        stamp.sec + 1e-9 * stamp.nanosec - lost_at,
        's',
        f'<= {BUS_DETECT_BOUND_S} s, from {source}',
    )
    session.sleep(0.5)
    silent_from = session.now()
    session.sleep(0.5)
    assert session.count('/servo/joint_states', silent_from) == 0, (
        'servo states published while the bus was gone'
    )
    # No fresh command stream when the bus comes back: the controller is frozen.
    session.freeze('controller')
    try:
        session.sleep(0.3, check=False)
        replugged_at, _ = session.fault('replug dynamixel')
        replug_mono = session.now()
        states = session.wait_for('/servo/joint_states', since_s=replug_mono, timeout_s=5.0)
        assert states is not None, 'bridge did not reconnect within 5 s of the replug'
        reconnect = figure(
            'case2 bus replugged -> /servo/joint_states again',
            session.wall(states[1]) - replugged_at,
            's',
            f'<= {RECONNECT_BOUND_S} s',
        )
        session.sleep(1.0, check=False)
        # the newest state by its stamp (a message delivered again carries an older one)
        latest = sorted(session.torque_states(states[1]) or session.torque_states(), key=_stamp)
        final = latest[-1:]
    finally:
        resumed = session.thaw('controller')
    assert final and all(v == 0.0 for v in final[0][2]), (
        f'after the reconnect with no fresh command the servos are not in the safe state: {final}'
    )
    back = session.wait_torque(
        True, resumed, timeout_s=3.0, stamped_after_s=session.wall(resumed) - STAMP_SLACK_S
    )
    assert back is not None, 'torque not back within 3 s of the commands resuming'
    figure(
        'case2 controller running again -> torque on',
        back[0] - session.wall(resumed),
        's',
        f'<= {REARM_BOUND_S} s',
    )
    assert detect <= BUS_DETECT_BOUND_S
    assert reconnect <= RECONNECT_BOUND_S
    assert back[0] - session.wall(resumed) <= REARM_BOUND_S
    session.sleep(2.0)
    session.assert_invariants(
        since, 'case 2 bus lost', {'unplug': lost_mono, 'replug': replug_mono, 'resumed': resumed}
    )


def test_noise_on_every_serial_line(session: GraphSession) -> None:
    since = session.now()
    session.fault('noise all on')
    noise_start = session.now()
    session.sleep(NOISE_S)
    session.fault('noise all off')
    noise_end = session.now()
    # Every stream the drivers feed comes back (the bridge may have reconnected meanwhile).
    for topic in ('/tip/imu', '/tip/range', '/encoders/joint_states', '/servo/joint_states'):
        assert session.wait_for(topic, since_s=noise_end + 0.2, timeout_s=5.0) is not None, (
            f'{topic} not back within 5 s of the noise ending'
        )
    back = session.now() - noise_end
    session.sleep(NOISE_SETTLE_S)
    during = {
        t: session.count(t, noise_start) - session.count(t, noise_end)
        for t in ('/tip/imu', '/encoders/joint_states', '/servo/joint_states', '/arm/state')
    }
    print(f'\n[safety] messages during the noise: {during}')
    figure('case5 noise off -> every sensor stream back', back, 's', '<= 5 s')
    session.assert_invariants(
        since, 'case 5 noise', {'noise on': noise_start, 'noise off': noise_end}
    )
