"""Case 10 of issue 13 on one graph run: nodes of the control path frozen for 100 ms mid-motion.

SIGSTOP, 100 ms, SIGCONT on the controller, the observer, the encoder driver and the bridge in
turn, while the arm runs the O path past the static post and the moving slider (control stays
with the software, so the moving obstacle stays in the scene): no contact, no command outside
limits, no servo's torque off (a stalled controller leaves the servos keeping its last goal:
the bridge's keep_last_goal_s), and the controller's tracking error (/controller/debug) is back
within the bound its own undisturbed run set (the larger of 1.5 x and +5 mrad of the largest
error since the path settled, the 3 s after each earlier stall left out, and 45 mrad) within
RECOVERY_BOUND_S of the SIGCONT, staying there.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from contiro_bringup.faults import GraphSession, figure

STALL_S = 0.1
RECOVERY_BOUND_S = 2.0
AFTER_S = 3.0  # the window after SIGCONT in which the error must be back and stay back
# The undisturbed envelope the bound scales with: every tracking sample from SETTLED_S after the
# probe started (the planner's start delay and blend are over) up to the stall, but for the
# AFTER_S after each earlier stall of the module. On the MuJoCo chain the O path's error moves
# with the path and the slider (40-72 mrad in places); the 3 s before a stall alone, which the
# bound used first, missed the larger places: a CI run failed an observer stall on a 72 mrad
# error 3 s after it against a 64 mrad bound, with the law running in 341 of 343 cycles.
SETTLED_S = 6.0
_EARLIER_STALLS: list[float] = []  # SIGCONT times (monotonic) of this module's cases so far
# Tracking bound floor: the O path's normal error reaches 7-40 mrad within a few seconds
# (the bound scales with the 3 s before the stall, never below this, which is above what the
# path itself reaches: a CI run at a 25 mrad floor failed on a 34 mrad error with the law
# running in every cycle).
MIN_TRACKING_BOUND_RAD = 0.045


def _recovery(
    session: GraphSession, frozen_s: float, resumed_s: float
) -> tuple[float, float, float]:
    """``(recovery_s, bound_rad, peak_rad)``: when the tracking error was back within the
    bound for good (up to AFTER_S after ``resumed_s``), the bound, and the peak error after."""
    times, error = session.tracking_error(session.started_s + SETTLED_S)
    undisturbed = times < frozen_s
    for earlier in _EARLIER_STALLS:
        undisturbed &= ~((times >= earlier) & (times <= earlier + AFTER_S))
    before = error[undisturbed]
    before = before[np.isfinite(before)]
    assert before.size > 100, f'only {before.size} undisturbed tracking samples before the stall'
    baseline = float(before.max())
    bound = max(1.5 * baseline, baseline + 0.005, MIN_TRACKING_BOUND_RAD)
    window = (times >= resumed_s) & (times <= resumed_s + AFTER_S)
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
    _EARLIER_STALLS.append(resumed)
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
    _, modes = session.debug_field('mode', resumed)
    counts = {float(k): int(v) for k, v in zip(*np.unique(modes, return_counts=True), strict=True)}
    assert recovery <= RECOVERY_BOUND_S, (
        f'{node}: tracking not back within {bound:.4f} rad; controller modes after the stall '
        f'(1 active, 2 hold, 4 stopped): {counts}'
    )
    assert not torque_off, f'{node} stall: a servo torqued off ({torque_off[0]})'
    session.assert_invariants(since, f'case 10 {node} stall', {'SIGSTOP': frozen})
