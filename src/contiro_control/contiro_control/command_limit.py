"""Servo position-command limits: the encoder range clamp and the slew limiter (ROS-free).

Every angle the controller publishes on /servo/command in position actuation goes through
:class:`ServoCommandLimiter`:

1. **Range clamp.** The bridge writes Goal Position raw 0..4095 around raw 2048 = 0 rad, i.e.
   shaft angles in ``[-pi, pi)``, and refuses the whole command otherwise
   (``DynamixelBusClient.position_to_raw``). The target is clamped into
   ``[-pi + margin, pi - margin]``. In position actuation the winding that stretches a cable to
   its tension, ``(T - T_0) / (k r_p)``, is 2.1 rad at the allocator's tension cap (servo torque
   limit / pulley radius) with the rig's stiff cables; on top of a large bend's kinematic angle
   that is beyond the range. Clamping the angle caps that cable's tension at what the range can
   wind, which is all the servo could do anyway.
2. **Slew limit.** The published angle moves at most ``slew_rad_s`` per second towards the
   clamped target (a plausibility limit near the servo's own top speed: tracking never needs
   more). On every (re)start of the output (:meth:`restart`) it starts from the present shaft
   angles (/servo/joint_states, :meth:`set_present`) if they are known and fresh, else from the
   first target (the hold command), and moves at the gentler ``restart_slew_rad_s`` until it has
   caught up with the target (a cycle in which no servo was slew-limited). A gap of more than
   ``RESTART_GAP_S`` between two commands is a restart too. With the torque off the cables go
   slack and the shafts are back-driven; without this the servo's own position loop takes up
   the slack at its full speed when the torque comes back, and the arm jumps.

The 100 Hz path allocates nothing: one compiled kernel on preallocated arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from contiro_model.jit import kernel

FloatArray = NDArray[np.float64]

#: margin inside the bridge's encoder range [rad] (6.5 raw steps of 0.0015 rad)
RANGE_MARGIN_RAD = 0.01
#: the bridge's accepted shaft-angle range [-pi, pi) less the margin [rad]
POSITION_MIN_RAD = -math.pi + RANGE_MARGIN_RAD
POSITION_MAX_RAD = math.pi - RANGE_MARGIN_RAD
#: a gap between two commands longer than this [s] is a restart of the output (the bridge's
#: command timeout, 0.1 s, has put the servos in its safe state meanwhile, or nothing was sent
#: on purpose: e-stop in position actuation, inputs lost): the next command starts from the
#: present angles again
RESTART_GAP_S = 0.1


@kernel
def limit_commands_into(
    command: FloatArray,
    last: FloatArray,
    max_step_rad: float,
    lower_rad: float,
    upper_rad: float,
) -> int:
    """Clamp ``command`` into ``[lower_rad, upper_rad]``, then move ``last`` towards it by at most
    ``max_step_rad`` per servo and write the result back into ``command`` (in place).

    Returns ``clamped + 2 * slewed`` (bit 0: a target was outside the range; bit 1: the slew
    limit bound on some servo)."""
    flags = 0
    for i in range(command.size):
        target = command[i]
        if target > upper_rad:
            target = upper_rad
            flags |= 1
        elif target < lower_rad:
            target = lower_rad
            flags |= 1
        step = target - last[i]
        if step > max_step_rad:
            step = max_step_rad
            flags |= 2
        elif step < -max_step_rad:
            step = -max_step_rad
            flags |= 2
        last[i] += step
        command[i] = last[i]
    return flags


class ServoCommandLimiter:
    """Range clamp + slew limit of the servo angle commands (see the module docstring).

    ``slew_rad_s`` and ``restart_slew_rad_s`` [rad/s] may change between calls (live
    parameters); ``period_s`` is the nominal control period, the time credited to the first
    command after a restart.
    ``present_timeout_s``: present angles older than this are not used as the starting point.
    """

    def __init__(
        self,
        size: int,
        slew_rad_s: float,
        period_s: float,
        *,
        lower_rad: float = POSITION_MIN_RAD,
        upper_rad: float = POSITION_MAX_RAD,
        present_timeout_s: float = 0.1,
        restart_slew_rad_s: float | None = None,
    ) -> None:
        if size <= 0:
            raise ValueError(f'size must be > 0, got {size}')
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f'period_s must be finite and > 0, got {period_s}')
        if not (math.isfinite(lower_rad) and math.isfinite(upper_rad) and lower_rad < upper_rad):
            raise ValueError(f'need finite lower_rad < upper_rad, got {lower_rad}, {upper_rad}')
        self.slew_rad_s = slew_rad_s  # checked by the property
        self.restart_slew_rad_s = slew_rad_s if restart_slew_rad_s is None else restart_slew_rad_s
        self.catching_up = False  # after a (re)start, until the output reached the target
        self.period_s = float(period_s)
        self.lower_rad = float(lower_rad)
        self.upper_rad = float(upper_rad)
        self.present_timeout_s = float(present_timeout_s)
        self.last = np.zeros(size)  # the last published angles [rad]
        self.present = np.zeros(size)  # the latest present shaft angles [rad]
        self.present_s = -math.inf
        self.last_s = -math.inf
        self.primed = False
        self.started_from_present = False
        # saturation counters (for /diagnostics)
        self.commands = 0
        self.clamped = 0
        self.slewed = 0
        self.starts = 0  # (re)starts of the output: the first command and every restart

    @property
    def slew_rad_s(self) -> float:
        return self._slew_rad_s

    @slew_rad_s.setter
    def slew_rad_s(self, value: float) -> None:
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f'slew_rad_s must be finite and > 0, got {value}')
        self._slew_rad_s = float(value)

    @property
    def restart_slew_rad_s(self) -> float:
        return self._restart_slew_rad_s

    @restart_slew_rad_s.setter
    def restart_slew_rad_s(self, value: float) -> None:
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f'restart_slew_rad_s must be finite and > 0, got {value}')
        self._restart_slew_rad_s = float(value)

    def restart(self) -> None:
        """The output (re)starts: the next command starts from the present angles."""
        self.primed = False

    def set_present(self, angles: FloatArray, now_s: float) -> None:
        """The servos' present shaft angles [rad] at ``now_s`` [s]; non-finite ones are ignored
        (the previous values stay)."""
        if angles.shape != self.present.shape or not np.isfinite(angles).all():
            return
        self.present[:] = angles
        self.present_s = now_s

    def present_known(self, now_s: float) -> bool:
        return now_s - self.present_s <= self.present_timeout_s

    def apply(self, command: FloatArray, now_s: float) -> int:
        """Limit ``command`` (the target angles [rad], finite) in place; returns the kernel's
        flags (bit 0 clamped, bit 1 slew-limited)."""
        if self.primed and now_s - self.last_s > RESTART_GAP_S:
            self.primed = False
        if not self.primed:
            self.starts += 1
            self.started_from_present = self.present_known(now_s)
            if self.started_from_present:
                np.clip(self.present, self.lower_rad, self.upper_rad, out=self.last)
            else:
                np.clip(command, self.lower_rad, self.upper_rad, out=self.last)
            interval = self.period_s
            self.primed = True
            self.catching_up = True
        else:
            # a repeated or backwards time moves nothing
            interval = max(now_s - self.last_s, 0.0)
        self.last_s = now_s
        rate = self._restart_slew_rad_s if self.catching_up else self._slew_rad_s
        flags = int(
            limit_commands_into(command, self.last, rate * interval, self.lower_rad, self.upper_rad)
        )
        if self.catching_up and not flags & 2:
            self.catching_up = False
        self.commands += 1
        if flags & 1:
            self.clamped += 1
        if flags & 2:
            self.slewed += 1
        return flags

    def warm_up(self) -> None:
        """Load the compiled kernel before the first cycle."""
        limit_commands_into(np.zeros(1), np.zeros(1), 0.1, -1.0, 1.0)
