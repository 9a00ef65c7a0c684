"""When the GY-95T's accel/gyro calibration (``05 57``) has finished, judged from its stream.

ROS-free. The module gives no completion signal over UART: it echoes ``A4 06 05 00`` when it
takes the command ([RF] waits at most 2 s for that echo; the [RFpy] host class then sleeps 7 s),
and no register can be read back (docs/hardware.md §2). So a frame may be used once the
stream shows that the module's own clock has run a full calibration window since it took the
command:

* every frame after the calibrate echo in the byte stream was sampled after the module took the
  command, and the module samples ``rate_hz`` frames per second of its own clock. The
  ``frames_required + 1``-th frame after the echo, ``frames_required = ceil(duration_s * rate_hz
  * (1 + rate_tolerance))``, was therefore sampled at least ``duration_s`` after it, however late
  the host reads the bytes: a stalled process or a slow USB link delays them but keeps their
  order and count, and frames lost on the way only make the count later. ``rate_tolerance``
  covers the module's clock error (UNCONFIRMED; no datasheet).
* a host-clock wait of ``duration_s`` from reading the echo is also required; it holds the
  frames back if the module streams faster than expected.

A window timed only by the host clock from the echo's receipt is not enough: a frame sampled
just before the window ends, but read with more delay than the echo was, passes it (seen in CI
on a loaded machine: the first message carried the whole bias).

Only frames counted while the output rate is the acknowledged one are valid evidence, so the
driver starts the gate once both the calibrate and the rate command have been echoed (see
:meth:`CalibrationGate.start`).
"""

from __future__ import annotations

import math
from enum import Enum

__all__ = ['MODULE_RATE_TOLERANCE', 'CalibrationGate', 'CalibrationState', 'frames_required']

#: How much faster than the configured rate the module's frame clock may run (UNCONFIRMED: no
#: datasheet gives its clock; 5 % is our margin). A constant, not a node parameter, until
#: config/gy95t.yaml (which must set every parameter) carries it.
MODULE_RATE_TOLERANCE = 0.05


def frames_required(duration_s: float, rate_hz: float, rate_tolerance: float) -> int:
    """Frames to withhold after the module took the command: ceil(d * rate * (1 + tol))."""
    if not (math.isfinite(duration_s) and duration_s >= 0.0):
        raise ValueError(f'duration_s must be finite and >= 0, got {duration_s}')
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f'rate_hz must be finite and > 0, got {rate_hz}')
    if not (math.isfinite(rate_tolerance) and 0.0 <= rate_tolerance < 1.0):
        raise ValueError(f'rate_tolerance must be in [0, 1), got {rate_tolerance}')
    # round() first: 0.3 s * 100 Hz is 30.000000000000004 in floats, not 31 frames
    return math.ceil(round(duration_s * rate_hz * (1.0 + rate_tolerance), 9))


class CalibrationState(Enum):
    """Where the calibration of the current connection is."""

    NONE = 'none'  # none requested: frames pass
    REQUESTED = 'requested'  # sent, not yet taken by the module (no echo)
    RUNNING = 'running'  # taken: counting frames and host time
    DONE = 'done'  # finished: frames pass


class CalibrationGate:
    """Withholds frames until the stream proves the calibration finished (module docstring).

    ``request()`` when the command is sent, ``start(now_s)`` when the module has taken it (its
    echo, with the rate acknowledged), then ``admit(now_s)`` for every frame in stream order: it
    returns False while the calibration may still be running. ``reset()`` on every (re)connect.
    """

    def __init__(self, duration_s: float, rate_hz: float, rate_tolerance: float) -> None:
        self.duration_s = float(duration_s)
        self.frames_required = frames_required(duration_s, rate_hz, rate_tolerance)
        self.state = CalibrationState.NONE
        self.frames_counted = 0  # frames seen since start()
        self.started_s = -math.inf

    @property
    def active(self) -> bool:
        """True while frames are withheld (requested or running)."""
        return self.state in (CalibrationState.REQUESTED, CalibrationState.RUNNING)

    @property
    def frames_remaining(self) -> int:
        """Frames still to be withheld once running (all of them until started)."""
        if self.state is CalibrationState.RUNNING:
            return max(0, self.frames_required - self.frames_counted)
        return self.frames_required if self.state is CalibrationState.REQUESTED else 0

    def reset(self) -> None:
        """No calibration requested (a new connection)."""
        self.state = CalibrationState.NONE
        self.frames_counted = 0
        self.started_s = -math.inf

    def request(self) -> None:
        """The calibrate command was sent: withhold frames until :meth:`start`."""
        self.state = CalibrationState.REQUESTED
        self.frames_counted = 0
        self.started_s = -math.inf

    def start(self, now_s: float) -> None:
        """The module took the command by the point of the stream read at ``now_s``.

        Called again (a second echo: the module took a re-sent command and restarted), the
        count starts over."""
        self.state = CalibrationState.RUNNING
        self.frames_counted = 0
        self.started_s = now_s

    def admit(self, now_s: float) -> bool:
        """One frame, read at ``now_s``: True if it was sampled after the calibration."""
        if self.state is CalibrationState.NONE or self.state is CalibrationState.DONE:
            return True
        if self.state is CalibrationState.REQUESTED:
            return False
        if self.frames_counted < self.frames_required:
            self.frames_counted += 1
            return False
        if now_s - self.started_s < self.duration_s:
            return False
        self.state = CalibrationState.DONE
        return True
