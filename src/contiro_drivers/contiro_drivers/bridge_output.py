"""What the Dynamixel bridge does with its servos each bus cycle (ROS-free, injected clock).

:func:`decide` is the pure rule: from the e-stop, the operator enable, a latched hardware
fault, the bus connection, the receipt time of the newest valid command, the time after which
commands count as fresh, and now, it picks one :class:`Action`:

1. bus not connected -> ``IDLE``: nothing is written (there is nothing to write to);
2. fault latched, /estop engaged, or not enabled -> ``TORQUE_OFF``;
3. no command received after ``fresh_after_s``, or the newest is older than
   ``command_timeout_s`` -> the safe state: ``HOLD`` (present angle, only for servos whose
   torque is on) or ``TORQUE_OFF``;
4. otherwise -> ``WRITE`` the newest command.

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
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._clock = clock
        self.command_timeout_s = command_timeout_s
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
    def inputs(self, command_time_s: float | None, torque_on: bool, now_s: float) -> OutputInputs:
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
        )

    def decide(
        self, command_time_s: float | None, torque_on: bool, now_s: float | None = None
    ) -> Decision:
        """The action for this cycle (``now_s`` defaults to the clock)."""
        now = self._clock() if now_s is None else now_s
        return decide(self.inputs(command_time_s, torque_on, now))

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
