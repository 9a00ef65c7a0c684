"""How long a graph has run: wall seconds, or /clock seconds for a graph on sim time.

A lockstep graph (config/graphs/sim_lockstep.yaml) runs its clock at whatever rate the machine
allows, so "run the task for 20 s" means 20 s of /clock there, not of the wall clock; the demo
and the closed-loop runs count with this.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

__all__ = ['RunClock', 'publishes_clock']


def publishes_clock(graph: Any) -> bool:
    """Whether a node of ``graph`` (a ``launcher.Graph``) publishes /clock (the mock's
    ``publish_clock``): the graph then runs on sim time."""
    return any(bool(node.parameters.get('publish_clock')) for node in graph.nodes)


class RunClock:
    """Seconds since :meth:`start`: of the wall clock, or of /clock when ``probe`` (a
    ``RosProbe``) is given."""

    def __init__(self, probe: Any | None = None) -> None:
        self._lock = threading.Lock()
        self._clock_s = math.nan
        self._origin_s = math.nan
        self.sim_time = probe is not None
        if probe is not None:
            from rosgraph_msgs.msg import Clock

            probe.node.create_subscription(Clock, '/clock', self._on_clock, 10)

    def _on_clock(self, message: Any) -> None:
        with self._lock:
            self._clock_s = message.clock.sec + 1e-9 * message.clock.nanosec

    def now_s(self) -> float:
        """The clock's reading [s] (NaN on sim time before the first /clock)."""
        if not self.sim_time:
            return time.monotonic()
        with self._lock:
            return self._clock_s

    def start(self, timeout_s: float = 30.0) -> None:
        """Take the origin now (on sim time: the first /clock, waited for up to ``timeout_s``
        of wall time; TimeoutError after)."""
        deadline = time.monotonic() + timeout_s
        while math.isnan(now := self.now_s()):
            if time.monotonic() > deadline:
                raise TimeoutError(f'no /clock within {timeout_s:g} s')
            time.sleep(0.01)
        self._origin_s = now

    def elapsed_s(self) -> float:
        """Seconds since :meth:`start` on this clock."""
        return self.now_s() - self._origin_s
