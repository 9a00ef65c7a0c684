"""Input-loss supervision of the controller: when holding turns into not commanding at all.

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

ROS-free; the time comes from the injected ``clock`` (seconds, any monotonic origin).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ['INPUT_LOSS_REASONS', 'InputLossDecision', 'InputLossSupervisor']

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
