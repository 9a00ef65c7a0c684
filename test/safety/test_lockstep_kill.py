"""Case 4 of issue 13 in lockstep (docs/mock_hardware.md §8): the controller killed while the
mock's clock waits for every bus cycle.

The bridge judges command ages on sim time there, and sim time only moves when the stack cycles
the bus. Killed, the controller stops the cycles: the mock steps once on its wall timeout, then
runs its clock free, the bridge's command timeout (on that clock) fires, and every servo's
torque goes off. Restarted, the controller commands again, the torque comes back and the clock
locks onto the bus cycles again.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from contiro_bringup.faults import GraphSession, figure, parked_slider_overrides

GRAPH_NAME = 'sim_lockstep'
GRAPH_OVERRIDES = parked_slider_overrides()
LOCKSTEP_TIMEOUT_S = 0.5  # config/mock_hardware.yaml; the clock runs free from the second
COMMAND_TIMEOUT_S = 0.1  # config/dynamixel_bridge.yaml: then the last goal kept ...
KEEP_LAST_GOAL_S = 0.4  # ... this long (both on sim time, at ~1x once the clock runs free)
# the free-running clock on a loaded machine (pinned beside a busy loop here: 0.5-0.6; the
# integration test's floor for a run that means anything)
MIN_FREE_REAL_TIME_FACTOR = 0.3
SCHEDULING_S = 0.25  # a late bus cycle or timer; a bridge that never timed out misses by far
RESTART_TIMEOUT_S = 60.0


def _lockstep_state(session: GraphSession, since_s: float) -> list[str]:
    return [value for _, value in session.diagnostic_values('mock_hardware', 'lockstep', since_s)]


def _wait_for_state(
    session: GraphSession, since_s: float, accept: Callable[[str], bool], timeout_s: float
) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(accept(state) for state in _lockstep_state(session, since_s)):
            return True
        session.sleep(0.2, check=False)
    return False


def _locked_steps(session: GraphSession, since_s: float) -> int:
    values = session.diagnostic_values('mock_hardware', 'lockstep_steps', since_s)
    return int(values[-1][1]) if values else 0


def _relock_report(session: GraphSession, since_s: float) -> str:
    """What the mock, the bridge and the controller said since ``since_s`` (a failure's
    evidence: did the commands stop, were they dropped, did the clock step without them?)."""
    lines = []
    for node, keys in (
        ('mock_hardware', ('lockstep', 'lockstep_steps', 'lockstep_timeouts')),
        ('dynamixel_bridge', ('output', 'commands', 'commands_not_newer', 'commands_rejected')),
        ('controller', ('servo_output', 'safe_hold_reason', 'inputs_lost', 'state_not_newer')),
    ):
        for key in keys:
            values = session.diagnostic_values(node, key, since_s)
            lines.append(f'{node}.{key}: {[v for _, v in values][-8:]}')
    return '\n'.join(lines)


@pytest.mark.slow
def test_controller_killed_in_lockstep_torque_off_then_back(session: GraphSession) -> None:
    before = session.now()
    assert _wait_for_state(session, before, lambda s: s == 'locked', 10.0), _lockstep_state(
        session, before
    )
    killed = session.now()
    session.runner.kill('controller')
    off = session.wait_torque(False, killed, timeout_s=10.0)
    assert off is not None, 'controller killed in lockstep: torque not off within 10 s'
    sim_s = COMMAND_TIMEOUT_S + KEEP_LAST_GOAL_S
    bound_s = 2 * LOCKSTEP_TIMEOUT_S + sim_s / MIN_FREE_REAL_TIME_FACTOR + SCHEDULING_S
    off_s = figure(
        'case4 lockstep: controller killed -> every servo off (wall)',
        off[1] - killed,
        's',
        f'<= 2 x lockstep timeout {LOCKSTEP_TIMEOUT_S} + (command timeout {COMMAND_TIMEOUT_S} '
        f'+ keep {KEEP_LAST_GOAL_S}) / {MIN_FREE_REAL_TIME_FACTOR} + {SCHEDULING_S} s',
    )
    assert off_s <= bound_s
    # the mock reports once per second of its clock, which crawls until it runs free
    assert _wait_for_state(session, killed, lambda s: s.startswith('free-running'), 10.0), (
        _lockstep_state(session, killed)
    )

    restarted = session.now()
    session.runner.restart('controller')
    on = session.wait_torque(True, restarted, timeout_s=RESTART_TIMEOUT_S)
    assert on is not None, 'controller restarted in lockstep: torque not back'
    figure('case4 lockstep: controller restarted -> every servo on (wall)', on[1] - restarted, 's')
    locked_since = session.now()
    # The mock reports its state once per second of its clock; a clock that locked and ran
    # slowly between two reports shows in its count of locked steps (one per bus cycle).
    steps_at_torque_on = _locked_steps(session, restarted)
    relocked = _wait_for_state(session, locked_since, lambda s: s == 'locked', 20.0) or (
        _locked_steps(session, locked_since) >= steps_at_torque_on + 100
    )
    assert relocked, _relock_report(session, restarted)
    contacts, _ = session.series('/mock/contact', killed)
    assert contacts, 'no /mock/contact recorded'
    assert not any(message.data for message in contacts), 'contact with an obstacle'
