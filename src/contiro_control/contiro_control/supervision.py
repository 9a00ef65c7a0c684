"""Supervision of the controller: when holding turns into not commanding at all (input loss),
and when the servo bridge is not writing the commands (output gate).

The controller enters safe hold when an input goes stale (docs/control.md, safe hold): it
keeps position-commanding the pose latched at entry. A hold is meant to bridge a short gap; if
the input stays lost, commanding a pose measured long ago is no better than letting the servo
bridge put the servos in its own safe state. :class:`InputLossSupervisor` decides, once per
control cycle, whether the cycle's command goes out:

* a hold for a lost input (``stale_state``, ``state_age``: no usable /arm/state;
  ``stale_reference``: /planner/reference stopped) is timed from its start; the time keeps
  running while the reason changes from one lost input to another (state back but the plan
  still stale);
* once it has lasted ``stop_after_s``, the controller stops publishing /servo/command (the
  bridge's command timeout then takes the servos to its safe state) and reports the error,
  naming the inputs lost;
* any cycle that is not an input-loss hold (active control, an invalid reference, an emergency
  stop) ends the episode; if commands had stopped, the controller must restart from the
  measured state (:attr:`InputLossDecision.restart`), not continue the law, since the servos
  were not under its command meanwhile.

A second, independent gate, :class:`OutputGate`, follows the servo bridge's
``/servo/output_active``: while the bridge does not write goals (e-stop, not enabled, fault
latched, bus lost, waiting for fresh commands), the controller holds the current measured pose
without running its law, and restarts from the measured state when the output comes back.

A third, :class:`TakeUpTimer`, times the take-up after a (re)start of the output in position
actuation: while the command limiter's restart ramp runs from the present shaft angles (slack
cables after a torque-off), the controller holds the measured pose and does not step its law,
for at most ``max_s`` per ramp.

A fourth, :class:`PendingPlan`, holds a plan that arrives before the time it starts (its
header stamp): the replanner may stamp a plan with the time its solve is charged to end (in
lockstep, replanner ``plan_stamp``), and the controller keeps following the previous plan until
then, as the arm would while a real solve ran.

ROS-free; the time comes from the injected ``clock`` (seconds, any monotonic origin), or, for
:class:`TakeUpTimer` and :class:`PendingPlan`, with each call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

PlanT = TypeVar('PlanT')

__all__ = [
    'INPUT_LOSS_REASONS',
    'TAKE_UP_MAX_S',
    'InputLossDecision',
    'InputLossSupervisor',
    'OutputGate',
    'OutputGateDecision',
    'PendingPlan',
    'TakeUpTimer',
]

#: Safe-hold reasons that mean an input is lost, and the topic it is lost on.
INPUT_LOSS_REASONS = {
    'stale_state': '/arm/state',
    'state_age': '/arm/state',
    'stale_reference': '/planner/reference',
}


@dataclass(frozen=True)
class InputLossDecision:
    """One cycle's verdict: ``publish`` the command or not; ``restart`` the law at the measured
    state (True on the first cycle after commands had stopped)."""

    publish: bool
    restart: bool


_PUBLISH = InputLossDecision(publish=True, restart=False)
_SILENT = InputLossDecision(publish=False, restart=False)
_RESUME = InputLossDecision(publish=True, restart=True)


class InputLossSupervisor:
    """Stops commands after ``stop_after_s`` [s] of holding for lost inputs (module docstring).

    ValueError for a negative or non-finite ``stop_after_s`` (0: stop on the first hold cycle).
    """

    def __init__(self, stop_after_s: float, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._stop_after_s = self._checked(stop_after_s)
        self._since_s: float | None = None
        self._lost: list[str] = []
        self._lost_text = ''  # ', '.join(self._lost), built when it changes (not per cycle)
        self._stopped = False
        self.stops = 0  # episodes that ended in stopped commands

    @staticmethod
    def _checked(value: float) -> float:
        v = float(value)
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f'input_loss_stop_s must be finite and >= 0, got {value!r}')
        return v

    @property
    def stop_after_s(self) -> float:
        return self._stop_after_s

    @stop_after_s.setter
    def stop_after_s(self, value: float) -> None:
        """A live change: an episode under way is judged by the new bound from the next cycle
        (a longer bound does not restart stopped commands; fresh inputs do)."""
        self._stop_after_s = self._checked(value)

    @property
    def stopped(self) -> bool:
        """True while commands are stopped."""
        return self._stopped

    @property
    def lost_inputs(self) -> str:
        """The topics lost in the current episode, comma separated ('' when none)."""
        return self._lost_text

    def held_s(self) -> float:
        """How long the current input-loss hold has lasted [s] (0 when there is none)."""
        return 0.0 if self._since_s is None else self._clock() - self._since_s

    def update(self, hold_reason: str) -> InputLossDecision:
        """The verdict for a cycle in safe hold for ``hold_reason`` ('' when not holding)."""
        topic = INPUT_LOSS_REASONS.get(hold_reason)
        if topic is None:
            restart = self._stopped
            self._since_s = None
            if self._lost:
                self._lost = []
                self._lost_text = ''
            self._stopped = False
            return _RESUME if restart else _PUBLISH
        now = self._clock()
        if self._since_s is None:
            self._since_s = now
        if topic not in self._lost:
            self._lost.append(topic)
            self._lost_text = ', '.join(self._lost)
        if not self._stopped and now - self._since_s >= self._stop_after_s:
            self._stopped = True
            self.stops += 1
        return _SILENT if self._stopped else _PUBLISH


@dataclass(frozen=True)
class OutputGateDecision:
    """One cycle's verdict on the servo bridge's output: ``gated`` (the bridge is not writing
    goals: hold the measured pose, no control law) and ``restart`` (the output has just come
    back, or dropped since the last cycle: restart the law at the measured state)."""

    gated: bool
    restart: bool


_OPEN = OutputGateDecision(gated=False, restart=False)
_GATED = OutputGateDecision(gated=True, restart=False)
_REOPEN = OutputGateDecision(gated=False, restart=True)


class OutputGate:
    """Whether the servo bridge writes the controller's commands (``/servo/output_active``).

    The bridge publishes ``true`` exactly while it writes goals with torque on. While it does
    not (e-stop, disabled, fault latched, bus lost, no fresh command yet), the servos do not
    follow the controller, so running the law would wind its integral, adaptive and observer
    states up against an arm that does not move and advance the bumpless blend for nothing.
    Per control cycle :meth:`update` says:

    * **unknown** (no message yet): not gated. A controller without a bridge (unit tests, the
      topic-mode mock graph where the mock takes /servo/command itself) runs as before; the
      bridge publishes its state latched at start, so with a bridge a ``false`` arrives as soon
      as the two are matched;
    * ``false`` -> gated, every cycle until ``true``;
    * the first cycle after a ``false`` that is followed by ``true`` -> not gated, ``restart``.
      A ``false`` and ``true`` both received between two cycles also restart (the servos were
      not under command for a moment). A ``true`` from unknown does not restart: the bridge
      was writing these commands already (or a restarted controller started afresh anyway).

    ROS-free; ``clock`` (seconds, any monotonic origin) times how long the output was off.
    """

    def __init__(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._active: bool | None = None
        self._dropped = False  # a false was received since the last cycle
        self._gated = False  # the last cycle was gated
        self._off_since_s: float | None = None
        self.restarts = 0
        #: how long the last completed off period lasted [s] (None before the first)
        self.last_off_s: float | None = None

    @property
    def known(self) -> bool:
        """Whether any output state was received."""
        return self._active is not None

    @property
    def active(self) -> bool | None:
        """The bridge's output state as last received (None: unknown)."""
        return self._active

    @property
    def state_text(self) -> str:
        """'active', 'off' or 'unknown' (for /diagnostics)."""
        if self._active is None:
            return 'unknown'
        return 'active' if self._active else 'off'

    def off_for_s(self) -> float:
        """How long the output has been off [s] (0 while active or unknown)."""
        return 0.0 if self._off_since_s is None else self._clock() - self._off_since_s

    def set_output(self, active: bool) -> None:
        """A /servo/output_active message (repeats of the same value change nothing)."""
        active = bool(active)
        if active == self._active:
            return
        if not active:
            self._dropped = True
            self._off_since_s = self._clock()
        elif self._off_since_s is not None:
            self.last_off_s = self._clock() - self._off_since_s
            self._off_since_s = None
        self._active = active

    def update(self) -> OutputGateDecision:
        """The verdict for this control cycle."""
        if self._active is False:
            self._gated = True
            self._dropped = False
            return _GATED
        restart = self._gated or self._dropped
        self._gated = False
        self._dropped = False
        if restart:
            self.restarts += 1
            return _REOPEN
        return _OPEN


#: the longest take-up [s]: the law starts then even if the ramp is still on (a limp arm that
#: keeps swinging moves the hold target on)
TAKE_UP_MAX_S = 2.0


class TakeUpTimer:
    """Whether a control cycle takes up slack (holds the measured pose, law not stepped) after
    a (re)start of the output in position actuation.

    Stepping the law while the cables are slack winds it up: its torque does not reach the
    arm, so the disturbance observer and the surface integral grow, and the arm overshoots once
    the cables are taut (measured: 0.1-0.17 rad past the O path after a planner restart). Each
    ramp of the command limiter (``ramp``: its start count) is timed on its own: an output-off
    spell between two take-ups starts the next one over. A ramp that has not caught up after
    ``max_s`` lets the law run for the rest of that ramp (it is not taken up again).
    """

    __slots__ = ('_ramp', '_since_s', '_timed_out_ramp', 'max_s', 'taken_up', 'timed_out')

    def __init__(self, max_s: float = TAKE_UP_MAX_S) -> None:
        if not max_s > 0.0:
            raise ValueError(f'max_s must be > 0, got {max_s}')
        self.max_s = max_s
        self._ramp: int | None = None
        self._since_s: float | None = None
        self._timed_out_ramp: int | None = None
        self.taken_up = 0  # take-ups started
        self.timed_out = 0  # take-ups ended by max_s

    def holds(self, now_s: float, primed: bool, catching_up: bool, ramp: int) -> bool:
        """True while this cycle takes up slack. ``primed``: the limiter has started (before,
        the start may still wait for the present angles: hold, untimed); ``catching_up``: its
        restart ramp is still on."""
        if primed and not catching_up:
            self._since_s = None
            return False
        if not primed:
            return True
        if ramp == self._timed_out_ramp:
            return False
        if self._since_s is None or ramp != self._ramp:
            self._since_s = now_s
            self._ramp = ramp
            self.taken_up += 1
            return True
        if now_s - self._since_s > self.max_s:
            self._timed_out_ramp = ramp
            self._since_s = None
            self.timed_out += 1
            return False
        return True


class PendingPlan(Generic[PlanT]):
    """The newest plan received before its start time [s], until that time comes.

    ``offer(plan, start_s, now_s)`` returns the plan when it starts now or earlier (use it at
    once; any plan still waiting is dropped: this one is newer), else keeps it and returns None.
    ``due(now_s)`` returns the kept plan once ``now_s`` reaches its start, once. A newer plan
    offered while one waits replaces it (plans arrive in stamp order).
    """

    __slots__ = ('_plan', '_start_s', 'deferred')

    def __init__(self) -> None:
        self._plan: PlanT | None = None
        self._start_s = math.inf
        self.deferred = 0  # plans that had to wait for their start

    @property
    def waiting(self) -> bool:
        return self._plan is not None

    def offer(self, plan: PlanT, start_s: float, now_s: float) -> PlanT | None:
        if start_s <= now_s:
            self.clear()
            return plan
        self._plan, self._start_s = plan, start_s
        self.deferred += 1
        return None

    def due(self, now_s: float) -> PlanT | None:
        plan = self._plan
        if plan is None or now_s < self._start_s:
            return None
        self.clear()
        return plan

    def clear(self) -> None:
        self._plan, self._start_s = None, math.inf
