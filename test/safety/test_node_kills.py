"""Case 4 of issue 13 on one graph run: the controller, the observer and the planner killed
and restarted.

SIGKILL of a node: the controller -> the bridge's command timeout (command_timeout_s 0.1 s
after the last command, then the last goal kept for keep_last_goal_s 0.4 s) turns every servo's
torque off; the observer or the planner -> the
controller holds, then stops commanding after input_loss_stop_s (0.5 s) and the bridge turns
the torque off. Restarted, the node resumes bumplessly: torque comes back, the reference starts
at the measured pose, the first new command is within BUMP_BOUND_RAD of the servos' present
angles, the arm does not jump (PEAK_SPEED_BOUND_RAD_S) and tracking returns.

The slider is parked (``parked_slider_overrides``): between the kill and the restart the arm is
out of the software's hands, and a limp arm cannot keep clear of an obstacle that drives into
it; the static post stays where it is, so "no contact" tests what the arm itself does.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from contiro_bringup.faults import GraphSession, debug_value, figure, parked_slider_overrides

COMMAND_TIMEOUT_S = 0.1  # config/dynamixel_bridge.yaml
KEEP_LAST_GOAL_S = 0.4  # config/dynamixel_bridge.yaml: the safe state follows after both
INPUT_LOSS_STOP_S = 0.5  # config/controller.yaml
STALE_STATE_S = 0.2  # controller stale_timeout_s
REFERENCE_TIMEOUT_S = 0.5  # controller reference_timeout_s
CYCLE_S = 0.01
# Scheduling allowance of a loaded 2-core machine on top of a timeout (a late bus cycle, a late
# timer); a node that ignored its timeout would still miss the bound by far.
SCHEDULING_S = 0.05
# (0-26 mrad measured, once 87 mrad after a controller restart in a fresh-clone CI run)
BUMP_BOUND_RAD = 0.1
RESTART_TIMEOUT_S = 60.0
RECONNECT_BOUND_S = 1.5  # bus_error_tolerance_s 0.2 + reconnect_period_s 0.25 + set-up
# A restart must not snap the servos onto a far goal: the first command within this of the
# present shaft angles, and the arm's true bending speed in the second after torque on below
# PEAK_SPEED_BOUND_RAD_S. A snap at servo speed showed 9.7 rad/s before the restart ramp; with
# it the restarts measured 0.6-1.44 rad/s (the observer's the highest: its start transient),
# the O path itself ~0.3 rad/s.
FIRST_COMMAND_OFFSET_BOUND_RAD = 0.15
PEAK_SPEED_BOUND_RAD_S = 2.5
# After the restart the arm rejoins the task: its bending in the 4.5 s after torque on stays
# within this of the larger of the task's own peak bending (the O path: 0.694 rad) and the
# arm's peak in the 2 s before the kill. A planner aiming straight at the task's present point
# overshot to 1.02-1.24 rad after an observer restart (before its rejoin, replanner_node
# rejoin_gap_s), a law wound up on slack cables by 0.10-0.17 rad. The task's peak is part of
# the bound because the arm on the chain tracks up to ~50 mrad inside or outside the plan: in
# one CI run it had tracked 0.656 rad in the 2 s before the kill and 0.720 rad (26 mrad above
# the task) after it, which against the 2 s window alone read as a 64 mrad overshoot.
OVERSHOOT_BOUND_RAD = 0.05


def _task_peak_bending_rad() -> float:
    """The peak bending [rad] of the task the module's replanner runs (one O period)."""
    from contiro_bringup.faults import MOVING_O_PATH
    from contiro_model.rig import load_rig, read_ros_params_yaml
    from contiro_planner.tasks import task_reference
    from contiro_ros_common.process import config_dir

    values = dict(read_ros_params_yaml(config_dir() / 'replanner.yaml'))
    values.update(MOVING_O_PATH['replanner'])
    task = task_reference(values, load_rig())
    u, _, _ = task.sample(np.linspace(0.0, float(values['task.o_period_s']), 2001))
    return float(np.max(np.hypot(u[:, 0], u[:, 1])))


GRAPH_OVERRIDES = parked_slider_overrides()


def _last_before(times: list[float], t: float) -> int:
    index = int(np.searchsorted(np.asarray(times), t, side='right')) - 1
    assert index >= 0, 'no message before the kill'
    return index


def _bump(session: GraphSession, on_s: float) -> tuple[float, float, float, float]:
    """``(reference_jump_rad, offset_rad, peak_speed_rad_s, speed_before_rad_s)`` of a
    resumption whose torque came on at ``on_s`` (receive time).

    The reference jump is the distance of the controller's effective reference from the
    measured bending at its first active cycle (bumpless = the blend starts at the measured
    pose); the offset the largest servo command minus present angle then (in normal running
    the cable winding); the speeds the peak true bending speed (/mock/arm_state) in the 1 s
    after and in the 0.5 s before (a limp arm may still swing back from the torque-off)."""
    times, v = session.debug_fields(
        ['reference_x_rad', 'reference_y_rad', 'measured_x_rad', 'measured_y_rad', 'mode'],
        on_s - 1.0,
    )
    ref_x, ref_y = v['reference_x_rad'], v['reference_y_rad']
    meas_x, meas_y, mode = v['measured_x_rad'], v['measured_y_rad'], v['mode']
    # The first cycle of the law once the servos are on again (a controller that ran its law
    # while the output was off restarts it from the measured pose when the output comes on).
    active = np.flatnonzero((mode == 1.0) & (times >= on_s - 0.02))
    assert active.size, 'the controller never became active after the restart'
    first = active[0]
    reference_jump = float(np.hypot(ref_x[first] - meas_x[first], ref_y[first] - meas_y[first]))
    commands, command_times = session.series('/servo/command', times[first] - 0.05)
    states, state_times = session.series('/servo/joint_states', times[first] - 1.0)
    offset = math.nan
    if commands and states:
        present = np.array(states[_last_before(state_times, command_times[0])].position)
        offset = float(np.max(np.abs(np.array(commands[0].position) - present)))
    truth, truth_times = session.series('/mock/arm_state', on_s - 0.5)
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in truth])
    u = np.array([m.position[:2] for m in truth]).reshape(-1, 2)
    received = np.asarray(truth_times)
    speed = np.linalg.norm(np.diff(u, axis=0), axis=1) / np.maximum(np.diff(stamps), 1e-3)
    later = received[1:]
    before = speed[later < on_s]
    after = speed[(later >= on_s) & (later <= on_s + 1.0)]
    return (
        reference_jump,
        offset,
        float(after.max()) if after.size else math.nan,
        float(before.max()) if before.size else 0.0,
    )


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
        f'<= command_timeout {COMMAND_TIMEOUT_S} + keep {KEEP_LAST_GOAL_S} + {CYCLE_S} '
        f'+ {SCHEDULING_S} s',
    )
    figure(f'case4 {node} killed -> every servo off', off[0] - killed_wall, 's')
    restarted = session.now()
    session.runner.restart(node)
    on = session.wait_torque(True, restarted, timeout_s=RESTART_TIMEOUT_S)
    assert on is not None, f'{node} restarted: torque not back within {RESTART_TIMEOUT_S} s'
    figure(f'case4 {node} restart -> torque on', session.wall(on[1]) - session.wall(restarted), 's')
    # The restarted node's streams are discovered by the recorder first: wait for the law.
    active = session.wait_for(
        '/controller/debug',
        lambda m: debug_value(m, 'mode') == 1.0,
        since_s=on[1] - 0.02,
        timeout_s=10.0,
    )
    assert active is not None, f'{node} restarted: the control law not running within 10 s'
    session.sleep(max(0.0, active[1] + 1.2 - session.now()))
    reference_jump, offset, peak_speed, speed_before = _bump(session, on[1])
    figure(
        f'case4 {node} restart: effective reference - measured at the first active cycle',
        reference_jump,
        'rad',
        f'<= {BUMP_BOUND_RAD} rad',
    )
    figure(
        f'case4 {node} restart: first command - present servo angle',
        offset,
        'rad',
        f'<= {FIRST_COMMAND_OFFSET_BOUND_RAD} rad',
    )
    figure(
        f'case4 {node} restart: peak true bending speed in the 1 s after torque on',
        peak_speed,
        'rad/s',
        f'<= max({PEAK_SPEED_BOUND_RAD_S}, the 0.5 s before) rad/s',
    )
    figure(
        f'case4 {node} restart: peak true bending speed in the 0.5 s before',
        speed_before,
        'rad/s',
    )
    session.sleep(max(0.0, on[1] + 4.5 - session.now()))
    truth, truth_times = session.series('/mock/arm_state', since)
    bending = np.array([math.hypot(m.position[0], m.position[1]) for m in truth])
    bending_before = float(bending[np.asarray(truth_times) < killed].max())
    bending_after = session.max_bending_rad(on[1])
    task_peak = _task_peak_bending_rad()
    figure(
        f'case4 {node} restart: peak bending in the 4.5 s after torque on '
        '- max(peak in the 2 s before the kill, task peak)',
        bending_after - max(bending_before, task_peak),
        'rad',
        f'<= {OVERSHOOT_BOUND_RAD} rad (before {bending_before:.3f}, task {task_peak:.3f})',
    )
    times, error = session.tracking_error(on[1])
    tail = error[(times >= on[1] + 3.0) & (times <= on[1] + 4.5)]
    figure(
        f'case4 {node} restart: tracking error 3-4.5 s after torque on (max)',
        float(np.nanmax(tail)) if np.isfinite(tail).any() else math.nan,
        'mrad',
        scale=1e3,
    )
    assert stop_s <= stop_bound + SCHEDULING_S
    # A stall of the mock (its bus emulator starved on a loaded machine) can cost the bridge
    # the bus just then: while the bus is gone the servos keep their last goal, and the torque
    # goes off at the reconnect; the bridge reports the disconnect on /diagnostics.
    disconnects = {
        value
        for _, value in session.diagnostic_values('dynamixel_bridge', 'disconnects', killed - 1.5)
    }
    if len(disconnects) > 1:
        print(f'[safety] {node} killed: the bus dropped meanwhile (disconnects {disconnects})')
        assert off_s <= RECONNECT_BOUND_S, f'torque off {off_s:.2f} s after the last command'
    else:
        assert off_s <= COMMAND_TIMEOUT_S + KEEP_LAST_GOAL_S + CYCLE_S + SCHEDULING_S
    assert reference_jump <= BUMP_BOUND_RAD
    starts = [v for _, v in session.diagnostic_values('controller', 'command_start_from', on[1])]
    assert offset <= FIRST_COMMAND_OFFSET_BOUND_RAD, (
        f'first command {offset:.3f} rad off (controller command_start_from {starts[:3]})'
    )
    # the re-arm must not speed the arm up: a torque-off lets the sprung backbone swing back,
    # and that swing may still be on when the torque returns
    speed_bound = max(PEAK_SPEED_BOUND_RAD_S, speed_before)
    assert peak_speed <= speed_bound, f'the arm jumped at {peak_speed:.2f} rad/s'
    assert bending_after <= max(bending_before, task_peak) + OVERSHOOT_BOUND_RAD, (
        f'the arm overshot the task: {bending_after:.3f} rad after, {bending_before:.3f} '
        f'before, task peak {task_peak:.3f}'
    )
    assert np.isfinite(tail).sum() > 50, 'the controller is not tracking after the restart'
    session.assert_invariants(
        since, f'case 4 {node} killed', {'kill': killed, 'restart': restarted, 'torque on': on[1]}
    )
