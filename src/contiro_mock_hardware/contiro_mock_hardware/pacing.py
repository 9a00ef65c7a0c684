"""Pacing of the mock's simulated clock against the wall clock, ROS-free.

The mock's sim clock advances with the physics actually done. Each pass of the physics loop
asks :meth:`SimPacer.target` for the sim time to advance to: the previous target plus the wall
time since the previous pass times the configured real-time factor, but never more than
``max_step_s`` of sim time in one pass. On a machine that keeps up (passes every ~1 ms) the sim
clock follows the wall clock exactly; when a pass comes late (the machine is busy, the process
was descheduled, the physics took longer than real time) the sim clock moves at most
``max_step_s`` and the rest of the wall time is dropped: the simulation slows down instead of
bursting to catch up, and every device frame stays due on the sim clock, so the sensor
streams slow down together with the servo bus instead of starving.

The measured real-time factor (sim seconds per wall second over the last ``window_s`` of wall
time) and the total dropped time are reported; :attr:`SimPacer.slow` turns on when the
measured factor falls below ``slow_below`` x the configured one and off again above
``recover_above`` x (hysteresis), and :meth:`SimPacer.take_transition` hands each change out
once so the caller can log it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

__all__ = ['LockstepPacer', 'SimPacer']


class _RateWindow:
    """Sim seconds per wall second over windows of ``window_s`` wall seconds."""

    def __init__(self, window_s: float, wall_s: float, sim_s: float, initial: float) -> None:
        self.window_s = window_s
        self.measured = initial
        self.restart(wall_s, sim_s)

    def restart(self, wall_s: float, sim_s: float) -> None:
        self._wall_s = wall_s
        self._sim_s = sim_s

    def update(self, wall_s: float, sim_s: float) -> bool:
        """True when a window completed (and :attr:`measured` was renewed)."""
        elapsed = wall_s - self._wall_s
        if elapsed < self.window_s:
            return False
        self.measured = (sim_s - self._sim_s) / elapsed
        self.restart(wall_s, sim_s)
        return True


class SimPacer:
    """Sim clock that follows ``clock`` (wall seconds) x ``real_time_factor``, at most
    ``max_step_s`` of sim time per :meth:`target` call."""

    def __init__(
        self,
        clock: Callable[[], float],
        *,
        real_time_factor: float = 1.0,
        max_step_s: float = 0.01,
        window_s: float = 1.0,
        slow_below: float = 0.9,
        recover_above: float = 0.95,
        sim_start_s: float = 0.0,
    ) -> None:
        for name, value in (
            ('real_time_factor', real_time_factor),
            ('max_step_s', max_step_s),
            ('window_s', window_s),
        ):
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be finite and > 0, got {value!r}')
        if not 0.0 < slow_below <= recover_above <= 1.0:
            raise ValueError('need 0 < slow_below <= recover_above <= 1')
        self._clock = clock
        self.real_time_factor = float(real_time_factor)
        self.max_step_s = float(max_step_s)
        self.window_s = float(window_s)
        self.slow_below = float(slow_below)
        self.recover_above = float(recover_above)
        self._sim_s = float(sim_start_s)
        self._wall_s = clock()
        self._window = _RateWindow(self.window_s, self._wall_s, self._sim_s, real_time_factor)
        self._dropped_s = 0.0
        self._slow = False
        self._transition = False
        self._capped_passes = 0

    @property
    def sim_time_s(self) -> float:
        """The sim time of the last target [s]."""
        return self._sim_s

    @property
    def measured_real_time_factor(self) -> float:
        """Sim seconds per wall second over the last complete window."""
        return self._window.measured

    @property
    def dropped_s(self) -> float:
        """Wall time not simulated so far, in sim seconds (the sim clock's total slip)."""
        return self._dropped_s

    @property
    def capped_passes(self) -> int:
        """Passes whose sim advance was limited to ``max_step_s``."""
        return self._capped_passes

    @property
    def slow(self) -> bool:
        """Whether the measured factor is below ``slow_below`` x the configured one."""
        return self._slow

    def target(self) -> float:
        """The sim time [s] to advance to now (call once per pass of the physics loop)."""
        wall = self._clock()
        wanted = (wall - self._wall_s) * self.real_time_factor
        self._wall_s = wall
        step = wanted
        if step > self.max_step_s:
            self._dropped_s += step - self.max_step_s
            self._capped_passes += 1
            step = self.max_step_s
        elif step < 0.0:
            step = 0.0
        self._sim_s += step
        if self._window.update(wall, self._sim_s):
            ratio = self._window.measured / self.real_time_factor
            if not self._slow and ratio < self.slow_below:
                self._slow = True
                self._transition = True
            elif self._slow and ratio >= self.recover_above:
                self._slow = False
                self._transition = True
        return self._sim_s

    def take_transition(self) -> bool:
        """True once after each change of :attr:`slow` (for a log line)."""
        changed = self._transition
        self._transition = False
        return changed

    def resync(self, sim_time_s: float) -> None:
        """Continue from ``sim_time_s`` now (after the sim clock was advanced by someone else:
        a lockstep pass); the measurement window restarts."""
        self._sim_s = float(sim_time_s)
        self._wall_s = self._clock()
        self._window.restart(self._wall_s, self._sim_s)

    def wall_until(self, sim_time_s: float) -> float:
        """Wall seconds from the last pass until the sim clock would reach ``sim_time_s``."""
        return max(0.0, (sim_time_s - self._sim_s) / self.real_time_factor)


class LockstepPacer:
    """Sim clock advanced one control period per host control cycle (lockstep), ROS-free.

    The host's cycle is the bridge's write of the goals followed by its read of the present
    state (``DynamixelBus.host_cycles``). Once the first cycle has come, each cycle moves the
    sim clock to the next multiple of ``period_s`` and the clock then waits for the next one,
    however long the control stack takes: the simulated rig sees the same timing on a fast
    and on a slow machine. A wait is bounded: after ``timeout_s`` of wall time without a cycle
    the clock steps one period anyway (counted in :attr:`timeouts`; the servos then hold their
    goal for one more period, as on a rig whose controller missed a deadline). Until the first
    cycle, and from the ``free_after_timeouts``-th timeout in a row until the next cycle, the
    clock runs free on ``free_run`` (a :class:`SimPacer`): at start-up the bridge's set-up
    writes and reads count as a cycle before any controller commands, and a stopped node
    leaves the rig running in real time, as the real-time graph does.
    """

    def __init__(
        self,
        clock: Callable[[], float],
        free_run: SimPacer,
        *,
        period_s: float = 0.01,
        timeout_s: float = 0.5,
        free_after_timeouts: int = 2,
        window_s: float = 1.0,
    ) -> None:
        for name, value in (('period_s', period_s), ('timeout_s', timeout_s)):
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be finite and > 0, got {value!r}')
        self._clock = clock
        self.free_run = free_run
        if free_after_timeouts < 1:
            raise ValueError(f'free_after_timeouts must be >= 1, got {free_after_timeouts!r}')
        self.period_s = float(period_s)
        self.timeout_s = float(timeout_s)
        self.free_after_timeouts = int(free_after_timeouts)
        self._timeouts_in_row = 0
        self.window_s = float(window_s)
        self._locked = False
        self._cycles_seen = 0
        self._sim_s = free_run.sim_time_s
        self._last_step_wall_s = clock()
        self._window = _RateWindow(self.window_s, self._last_step_wall_s, self._sim_s, 0.0)
        self.locked_steps = 0
        self.timeouts = 0

    @property
    def locked(self) -> bool:
        """Whether the sim clock steps with the host's cycles (False: free-running)."""
        return self._locked

    @property
    def sim_time_s(self) -> float:
        return self._sim_s

    @property
    def measured_real_time_factor(self) -> float:
        """Sim seconds per wall second over the last complete window."""
        return self._window.measured

    def target(self, host_cycles: int) -> float | None:
        """The sim time [s] to advance to now, given the host's cycle count, or None: wait for
        the next cycle (call again when it comes, or after :meth:`wait_s`)."""
        wall = self._clock()
        if host_cycles != self._cycles_seen:
            self._cycles_seen = host_cycles
            self._locked = True
            self._timeouts_in_row = 0
            self.locked_steps += 1
        elif self._locked and wall - self._last_step_wall_s >= self.timeout_s:
            self.timeouts += 1
            self._timeouts_in_row += 1
            if self._timeouts_in_row >= self.free_after_timeouts:
                self._locked = False
                self.free_run.resync(self._sim_s)
                self._measure(wall)
                return self._sim_s
        elif self._locked:
            self._measure(wall)
            return None
        else:
            self._sim_s = self.free_run.target()
            self._measure(wall)
            return self._sim_s
        # the next multiple of the period: the first locked step may be a partial one
        self._sim_s = (math.floor(self._sim_s / self.period_s + 1e-6) + 1) * self.period_s
        self._last_step_wall_s = wall
        self._measure(wall)
        return self._sim_s

    def wait_s(self) -> float:
        """Wall seconds until a locked clock steps without a cycle (0 when free-running)."""
        if not self._locked:
            return 0.0
        return max(0.0, self._last_step_wall_s + self.timeout_s - self._clock())

    def _measure(self, wall: float) -> None:
        self._window.update(wall, self._sim_s)
