"""Cases 10 and 4 of issue 13 on one graph run: nodes of the control path frozen for 100 ms,
then the controller, the observer and the planner killed and restarted.

(10) SIGSTOP, 100 ms, SIGCONT on the controller, the observer, the encoder driver and the
bridge in turn, mid-motion (the arm runs the O path): no contact, no command outside limits,
and the controller's tracking error (/controller/debug) is back within the bound its own
undisturbed run set (the larger of 1.5 x and +5 mrad of the 3 s before, and 10 mrad) within
RECOVERY_BOUND_S of the SIGCONT, staying there.
(4) SIGKILL of a node: the controller -> the bridge's command timeout (command_timeout_s
0.1 s after the last command) turns every servo's torque off; the observer or the planner ->
the controller holds, then stops commanding after input_loss_stop_s (0.5 s) and the bridge
turns the torque off. Restarted, the node resumes bumplessly: torque comes back, the first
new command is within BUMP_BOUND_RAD of the servos' present angles, and tracking returns.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from contiro_bringup.faults import GraphSession, figure

STALL_S = 0.1
RECOVERY_BOUND_S = 1.0
COMMAND_TIMEOUT_S = 0.1  # config/dynamixel_bridge.yaml
INPUT_LOSS_STOP_S = 0.5  # config/controller.yaml
STALE_STATE_S = 0.2  # controller stale_timeout_s
REFERENCE_TIMEOUT_S = 0.5  # controller reference_timeout_s
CYCLE_S = 0.01
# Scheduling allowance of a loaded 2-core machine on top of a timeout (a late bus cycle, a late
# timer); a node that ignored its timeout would still miss the bound by far.
SCHEDULING_S = 0.05
BUMP_BOUND_RAD = 0.05
RESTART_TIMEOUT_S = 60.0


def _recovery(
    session: GraphSession, frozen_s: float, resumed_s: float
) -> tuple[float, float, float]:
    """``(recovery_s, bound_rad, peak_rad)``: when the tracking error was back within the
    bound for good (up to 3 s after ``resumed_s``), the bound, and the peak error after."""
    times, error = session.tracking_error(frozen_s - 3.0)
    before = error[(times >= frozen_s - 3.0) & (times < frozen_s)]
    before = before[np.isfinite(before)]
    assert before.size > 100, f'only {before.size} tracking samples before the stall'
    baseline = float(before.max())
    bound = max(1.5 * baseline, baseline + 0.005, 0.01)
    window = (times >= resumed_s) & (times <= resumed_s + 3.0)
    after_t, after_e = times[window], error[window]
    assert after_t.size > 100, f'only {after_t.size} controller cycles in the 3 s after'
    outside = ~(after_e <= bound)  # NaN (hold, stop) counts as outside
    recovery = float(after_t[outside].max() - resumed_s) if outside.any() else 0.0
    if outside.any() and after_t[outside].max() >= after_t[-1] - 0.2:
        recovery = math.inf  # not back by the end of the window
    peak = float(np.nanmax(after_e)) if np.isfinite(after_e).any() else math.nan
    return recovery, bound, peak


@pytest.mark.parametrize('node', ['controller', 'observer', 'encoder', 'dynamixel_bridge'])
def test_stall_100ms_mid_motion(session: GraphSession, node: str) -> None:
    since = session.now()
    session.sleep(3.5)
    frozen = session.now()
    stopped_s = session.runner.pause(node, STALL_S)
    resumed = session.now()
    session.sleep(3.5)
    recovery, bound, peak = _recovery(session, frozen, resumed)
    torque_off = [s for s in session.torque_states(frozen) if any(v == 0.0 for v in s[2])]
    figure(f'case10 {node} stopped (SIGSTOP..SIGCONT, measured)', stopped_s, 's')
    figure(
        f'case10 {node} stall: tracking back within {1e3 * bound:.1f} mrad after',
        recovery,
        's',
        f'<= {RECOVERY_BOUND_S} s',
    )
    figure(f'case10 {node} stall: peak tracking error after', peak, 'mrad', scale=1e3)
    print(f'[safety] {node} stall: {len(torque_off)} torque states with a servo off')
    assert recovery <= RECOVERY_BOUND_S, f'{node}: tracking not back within {bound:.4f} rad'
    session.assert_invariants(since, f'case 10 {node} stall')


def _last_before(times: list[float], t: float) -> int:
    index = int(np.searchsorted(np.asarray(times), t, side='right')) - 1
    assert index >= 0, 'no message before the kill'
    return index


def _bump(session: GraphSession, since_s: float) -> tuple[float, float]:
    """``(receive_s, jump_rad)`` of the first /servo/command after ``since_s``: its largest
    difference to the servos' present angles (the newest /servo/joint_states before it)."""
    command = session.wait_for('/servo/command', since_s=since_s, timeout_s=RESTART_TIMEOUT_S)
    assert command is not None, 'no /servo/command after the restart'
    states, times = session.series('/servo/joint_states', since_s - 1.0)
    index = _last_before(times, command[1])
    present = np.array(states[index].position)
    jump = float(np.max(np.abs(np.array(command[0].position) - present)))
    return command[1], jump


KILL_CASES = {
    # node: (what stops the commands, its bound from the kill [s])
    'controller': ('the controller itself', 0.0),
    'observer': ('stale /arm/state', STALE_STATE_S + INPUT_LOSS_STOP_S),
    'replanner': ('stale /planner/reference', REFERENCE_TIMEOUT_S + INPUT_LOSS_STOP_S),
}


@pytest.mark.parametrize('node', list(KILL_CASES))
def test_kill_safe_state_then_bumpless_restart(session: GraphSession, node: str) -> None:
    cause, stop_bound = KILL_CASES[node]
    since = session.now()
    session.sleep(2.0)
    killed_wall = time.time()
    killed = session.now()
    session.runner.kill(node)
    off = session.wait_torque(False, killed, timeout_s=5.0)
    session.sleep(0.5, check=False)
    commands, _ = session.series('/servo/command', killed - 2.0)
    last = commands[-1] if commands else None
    assert last is not None
    last_stamp = last.header.stamp.sec + 1e-9 * last.header.stamp.nanosec
    stop_s = figure(
        f'case4 {node} killed -> last /servo/command ({cause})',
        last_stamp - killed_wall,
        's',
        f'<= {stop_bound} + {SCHEDULING_S} s',
    )
    assert off is not None, f'{node} killed: torque not off within 5 s'
    off_s = figure(
        f'case4 {node} killed: last command -> every servo off',
        off[0] - last_stamp,
        's',
        f'<= command_timeout {COMMAND_TIMEOUT_S} + {CYCLE_S} + {SCHEDULING_S} s',
    )
    figure(f'case4 {node} killed -> every servo off', off[0] - killed_wall, 's')
    restarted = session.now()
    session.runner.restart(node)
    on = session.wait_torque(True, restarted, timeout_s=RESTART_TIMEOUT_S)
    assert on is not None, f'{node} restarted: torque not back within {RESTART_TIMEOUT_S} s'
    figure(f'case4 {node} restart -> torque on', session.wall(on[1]) - session.wall(restarted), 's')
    _, jump = _bump(session, on[1] - 0.5)
    figure(
        f'case4 {node} restart: first command vs present servo angles',
        jump,
        'rad',
        f'<= {BUMP_BOUND_RAD} rad',
    )
    session.sleep(4.0)
    times, error = session.tracking_error(on[1])
    tail = error[times >= on[1] + 3.0]
    figure(
        f'case4 {node} restart: tracking error 3-4 s after torque on (max)',
        float(np.nanmax(tail)) if np.isfinite(tail).any() else math.nan,
        'mrad',
        scale=1e3,
    )
    assert stop_s <= stop_bound + SCHEDULING_S
    assert off_s <= COMMAND_TIMEOUT_S + CYCLE_S + SCHEDULING_S
    assert jump <= BUMP_BOUND_RAD
    assert np.isfinite(tail).sum() > 50, 'the controller is not tracking after the restart'
    session.assert_invariants(since, f'case 4 {node} killed')
