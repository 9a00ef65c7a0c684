"""When the replanner re-approaches the task from the measured pose (ROS-free, times in s).

The replanner node asks :class:`RejoinPolicy` each planning tick whether the plan it starts
should rejoin the task (``tasks.rejoin_reference``: the start-up min-jerk approach, from the
measured pose at rest into the task at its present phase, warm start dropped). A rejoin is due

* once, in the first plan after a planning gap longer than ``gap_s`` (no fresh /arm/state for
  that long, or the process stalled): the arm was not planned for meanwhile, and planning
  straight at the task's present point asked a catch-up the tracker overshot (an observer
  restart swung the arm to 1.02-1.24 rad bending on a 0.70 rad O path);
* while /servo/output_active is false after it was true (e-stop, command timeout, a killed
  controller: the arm limp or held by the bridge while the task moves on), at most every
  ``off_period_s`` (a rejoin costs 10-20 ms of the blend's feasibility check), so that the plan
  the controller re-arms onto starts near the pose, and once more in the first plan after the
  output is back.

An output that was never on (the graph starting up) asks for nothing.
"""

from __future__ import annotations

import math

#: while the servo output is off the plans rejoin the task this often [s]. Rejoining only once
#: it was back left 0.03-0.048 rad of overshoot after a controller restart in 2 of 3 runs
#: (0.002-0.003 rad when rejoining every plan while off).
REJOIN_OFF_PERIOD_S = 0.25


class RejoinPolicy:
    """The rejoin rules of the module docstring, on the caller's clock."""

    __slots__ = (
        '_last_planning_s',
        '_last_rejoin_s',
        '_output_active',
        '_output_seen_active',
        '_pending',
        'gap_s',
        'off_period_s',
    )

    def __init__(self, gap_s: float, off_period_s: float = REJOIN_OFF_PERIOD_S) -> None:
        if not gap_s > 0.0 or not off_period_s > 0.0:
            raise ValueError(f'gap_s and off_period_s must be > 0, got {gap_s}, {off_period_s}')
        self.gap_s = gap_s  # live (the node's rejoin_gap_s)
        self.off_period_s = off_period_s
        self._last_planning_s: float | None = None
        self._last_rejoin_s = -math.inf
        self._output_seen_active = False
        self._output_active = False
        self._pending = False

    def set_output(self, active: bool) -> bool:
        """/servo/output_active; returns whether it changed."""
        if active == self._output_active:
            return False
        self._output_active = active
        if active:
            self._output_seen_active = True
        elif self._output_seen_active:
            self._pending = True
        return True

    def planning(self, now_s: float) -> None:
        """A tick with a fresh state (it plans, or finds a solve still running): a gap longer
        than ``gap_s`` since the last such tick makes a rejoin due."""
        last = self._last_planning_s
        if last is not None and now_s - last > self.gap_s:
            self._pending = True
        self._last_planning_s = now_s

    def take(self, now_s: float) -> bool:
        """Whether the plan started now rejoins (and, if so, that it was done)."""
        output_on = self._output_active or not self._output_seen_active
        rejoin = self._pending and (output_on or now_s - self._last_rejoin_s >= self.off_period_s)
        if output_on:
            self._pending = False
        if rejoin:
            self._last_rejoin_s = now_s
        return rejoin
