"""What the Dynamixel bridge does with its servos each bus cycle (ROS-free, injected clock).

:func:`decide` is the pure rule: from the e-stop, the operator enable, a latched hardware
fault, the bus connection, the receipt time of the newest valid command, the time after which
commands count as fresh, and now, it picks one :class:`Action`:

1. bus not connected -> ``IDLE``: nothing is written (there is nothing to write to);
2. fault latched, /estop engaged, or not enabled -> ``TORQUE_OFF``;
3. the newest command is older than ``command_timeout_s`` while the output was writing goals,
   position actuation, torque on: ``KEEP`` the last goal (nothing written; the servos hold it
   by themselves) for up to ``keep_last_goal_s`` more: a controller that stalls for a moment
   (measured: 0.1-0.2 s on a loaded 2-core machine) stops the arm where it was commanded to
   be instead of dropping it. In torque actuation there is no such stage: a held current would
   drive the arm on;
4. no command received after ``fresh_after_s``, or the newest is older than that (3) -> the
   safe state: ``HOLD`` (present angle, only for servos whose torque is on) or
   ``TORQUE_OFF``;
5. otherwise -> ``WRITE`` the newest command.

:class:`BridgeOutput` keeps the flags those inputs come from and the transitions between them,
so the arming rules live in one tested place:

* /estop true disarms (enabled := false); /estop false only clears the e-stop: the output stays
  off until an explicit enable, and an enable is refused while the e-stop is engaged;
* an enable, a reconnect and a cleared fault all move ``fresh_after_s`` to now, so only
  commands received after that event can move the servos (never one from before).

The node executes the action on the bus; times are seconds on the clock passed in
(``time.monotonic`` in the node).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

SAFE_STATES = ('torque_off', 'hold')


class Action(Enum):
    """What the bus thread does this cycle."""

    IDLE = 'idle'  # bus gone: no writes
    TORQUE_OFF = 'torque_off'
    HOLD = 'hold'
    KEEP = 'keep'  # the servos keep the last goal written (a short gap in the commands)
    WRITE = 'write'


@dataclass(frozen=True)
class Decision:
    action: Action
    #: Why the output is not ``WRITE`` ('' when it is): shown on /diagnostics.
    reason: str


@dataclass(frozen=True)
class OutputInputs:
    """One cycle's inputs to :func:`decide` (times in seconds on one clock)."""

    estop: bool
    enabled: bool
    fault_latched: bool
    connected: bool
    #: Receipt time of the newest valid command, None if none was received.
    command_time_s: float | None
    #: Only commands received strictly after this time count.
    fresh_after_s: float
    now_s: float
    command_timeout_s: float
    safe_state: str = 'torque_off'
    #: Whether the servos' torque is on now (``HOLD`` needs it: a limp servo stays limp).
    torque_on: bool = False
    #: How long after ``command_timeout_s`` the last goal is kept (rule 3) [s]; 0: no keep.
    keep_last_goal_s: float = 0.0
    #: Whether the last cycle wrote the commands' goals (or kept the last one): rule 3 needs
    #: a goal of the controller's in force, with position actuation.
    writing_positions: bool = False


def decide(inputs: OutputInputs) -> Decision:
    """The action for one cycle (see the module docstring for the rules)."""
    if not inputs.connected:
        return Decision(Action.IDLE, 'disconnected')
    if inputs.fault_latched:
        return Decision(Action.TORQUE_OFF, 'fault latched')
    if inputs.estop:
        return Decision(Action.TORQUE_OFF, 'estop')
    if not inputs.enabled:
        return Decision(Action.TORQUE_OFF, 'disabled')
    t = inputs.command_time_s
    if t is None or t <= inputs.fresh_after_s:
        reason = 'no command'
    elif inputs.now_s - t > inputs.command_timeout_s:
        reason = 'timeout'
        if (
            inputs.writing_positions
            and inputs.torque_on
            and inputs.now_s - t <= inputs.command_timeout_s + inputs.keep_last_goal_s
        ):
            return Decision(Action.KEEP, 'command gap')
    else:
        return Decision(Action.WRITE, '')
    if inputs.safe_state == 'hold' and inputs.torque_on:
        return Decision(Action.HOLD, reason)
    return Decision(Action.TORQUE_OFF, reason)


class BridgeOutput:
    """The bridge's output flags and their transitions (see the module docstring)."""

    def __init__(
        self,
        *,
        command_timeout_s: float,
        safe_state: str = 'torque_off',
        enabled: bool = True,
        keep_last_goal_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._clock = clock
        self.command_timeout_s = command_timeout_s
        self.keep_last_goal_s = keep_last_goal_s
        self.safe_state = safe_state
        self.enabled = enabled
        self.estop = False
        self.fault_latched = False
        self.connected = False
        self.fresh_after_s = clock()

    @property
    def safe_state(self) -> str:
        return self._safe_state

    @safe_state.setter
    def safe_state(self, value: str) -> None:
        if value not in SAFE_STATES:
            raise ValueError(f'safe_state must be one of {SAFE_STATES}, got {value!r}')
        self._safe_state = value

    @property
    def command_timeout_s(self) -> float:
        return self._command_timeout_s

    @command_timeout_s.setter
    def command_timeout_s(self, value: float) -> None:
        if not value > 0.0:
            raise ValueError(f'command_timeout_s must be > 0, got {value}')
        self._command_timeout_s = float(value)

    @property
    def keep_last_goal_s(self) -> float:
        return self._keep_last_goal_s

    @keep_last_goal_s.setter
    def keep_last_goal_s(self, value: float) -> None:
        if not value >= 0.0:
            raise ValueError(f'keep_last_goal_s must be >= 0, got {value}')
        self._keep_last_goal_s = float(value)

    def safe_after_s(self, writing_positions: bool) -> float:
        """How long after the newest command the safe state applies [s]."""
        if writing_positions:
            return self.command_timeout_s + self.keep_last_goal_s
        return self.command_timeout_s

    # ------------------------------------------------------------------ events
    def set_estop(self, engaged: bool) -> None:
        """/estop: engaging disarms; releasing leaves the output disarmed."""
        if engaged:
            self.estop = True
            self.enabled = False
        else:
            self.estop = False

    def set_enabled(self, enable: bool) -> str:
        """~/enable_torque. Returns '' if done, else why it was refused (no change then).

        Enabling counts only commands received from now on."""
        if not enable:
            self.enabled = False
            return ''
        if self.estop:
            return 'e-stop engaged: release /estop first'
        if self.fault_latched:
            return 'fault latched: call ~/reset_fault first'
        self.enabled = True
        self.fresh_after_s = self._clock()
        return ''

    def set_fault(self) -> None:
        self.fault_latched = True

    def clear_fault(self) -> None:
        """The fault was reset: only commands from now on count."""
        self.fault_latched = False
        self.fresh_after_s = self._clock()

    def set_connected(self, connected: bool) -> None:
        """A (re)connect counts only commands from now on; a loss stops all writes."""
        if connected:
            self.fresh_after_s = self._clock()
        self.connected = connected

    def refresh(self) -> None:
        """Forget the commands received so far (e.g. after a reboot of the servos)."""
        self.fresh_after_s = self._clock()

    # ------------------------------------------------------------------ per cycle
    def inputs(
        self,
        command_time_s: float | None,
        torque_on: bool,
        now_s: float,
        writing_positions: bool = False,
    ) -> OutputInputs:
        return OutputInputs(
            estop=self.estop,
            enabled=self.enabled,
            fault_latched=self.fault_latched,
            connected=self.connected,
            command_time_s=command_time_s,
            fresh_after_s=self.fresh_after_s,
            now_s=now_s,
            command_timeout_s=self.command_timeout_s,
            safe_state=self.safe_state,
            torque_on=torque_on,
            keep_last_goal_s=self.keep_last_goal_s,
            writing_positions=writing_positions,
        )

    def decide(
        self,
        command_time_s: float | None,
        torque_on: bool,
        now_s: float | None = None,
        writing_positions: bool = False,
    ) -> Decision:
        """The action for this cycle (``now_s`` defaults to the clock); ``writing_positions``:
        the last cycle wrote (or kept) the commands' goals in position actuation."""
        now = self._clock() if now_s is None else now_s
        return decide(self.inputs(command_time_s, torque_on, now, writing_positions))

    def blocked_reason(self) -> str:
        """Why no command can act now regardless of freshness ('' if one can)."""
        if not self.connected:
            return 'disconnected'
        if self.fault_latched:
            return 'fault latched'
        if self.estop:
            return 'estop'
        if not self.enabled:
            return 'disabled'
        return ''
