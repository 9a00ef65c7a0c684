"""A small /diagnostics publisher (diagnostic_updater is not available as a wheel).

Each node owns one :class:`DiagnosticsReporter`: it counts events (frames ok, CRC errors,
rejected inputs, overruns), measures rates, keeps the last error, and publishes one
``diagnostic_msgs/DiagnosticArray`` per period with OK / WARN / ERROR / STALE levels.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter, deque
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from contiro_ros_common.qos import DEFAULT_QOS

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


class RateMeter:
    """Event rate over a sliding window of wall-clock time [Hz]."""

    def __init__(self, window_s: float = 2.0) -> None:
        self._window_s = window_s
        self._stamps: deque[float] = deque()

    def tick(self, now_s: float | None = None) -> None:
        now = time.monotonic() if now_s is None else now_s
        self._stamps.append(now)
        while self._stamps and now - self._stamps[0] > self._window_s:
            self._stamps.popleft()

    def rate_hz(self, now_s: float | None = None) -> float:
        now = time.monotonic() if now_s is None else now_s
        while self._stamps and now - self._stamps[0] > self._window_s:
            self._stamps.popleft()
        if len(self._stamps) < 2:
            return 0.0
        span = max(now - self._stamps[0], 1e-9)
        return (len(self._stamps) - 1) / span


class DiagnosticsReporter:
    """Counters, values and a status level, published on /diagnostics every ``period_s``."""

    def __init__(
        self,
        node: Node,
        name: str | None = None,
        hardware_id: str = '',
        period_s: float = 1.0,
        lock: threading.RLock | None = None,
        before_report: Callable[[], None] | None = None,
    ) -> None:
        """``lock``: held while a report is built, for nodes that also count from a thread of
        their own under that lock (the serial drivers' data-driven reads). ``before_report``:
        called (under ``lock``) before every report is built, so a node can copy counters it
        keeps elsewhere into :attr:`counters` once per report instead of once per message."""
        self._node = node
        self._lock = lock
        self.before_report = before_report
        self.name = name or node.get_fully_qualified_name()
        self.hardware_id = hardware_id
        self.counters: Counter[str] = Counter()
        self.values: dict[str, str] = {}
        self.rates: dict[str, RateMeter] = {}
        self.level = OK
        self.message = 'starting'
        self.last_error = ''
        self._publisher = node.create_publisher(DiagnosticArray, '/diagnostics', DEFAULT_QOS)
        self._timer = node.create_timer(period_s, self.publish)

    def count(self, key: str, amount: int = 1) -> None:
        self.counters[key] += amount

    def tick(self, key: str) -> None:
        """Count one event of ``key`` and feed its rate meter."""
        self.counters[key] += 1
        meter = self.rates.get(key)
        if meter is None:  # not setdefault: that would build a RateMeter on every call
            meter = self.rates[key] = RateMeter()
        meter.tick()

    def set_value(self, key: str, value: object) -> None:
        self.values[key] = str(value)

    def set_status(self, level: bytes | int, message: str) -> None:
        self.level = level if isinstance(level, bytes) else bytes([level])
        self.message = message

    def error(self, message: str) -> None:
        """Record an error: it shows as the last error until replaced."""
        self.last_error = message
        self.counters['errors'] += 1

    def status(self) -> DiagnosticStatus:
        values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counters.items())]
        values += [
            KeyValue(key=f'{k}_rate_hz', value=f'{m.rate_hz():.2f}')
            for k, m in sorted(self.rates.items())
        ]
        values += [KeyValue(key=k, value=v) for k, v in sorted(self.values.items())]
        values.append(KeyValue(key='last_error', value=self.last_error))
        return DiagnosticStatus(
            level=self.level,
            name=self.name,
            message=self.message,
            hardware_id=self.hardware_id,
            values=values,
        )

    def publish(self) -> None:
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        with self._lock if self._lock is not None else contextlib.nullcontext():
            if self.before_report is not None:
                self.before_report()
            array.status = [self.status()]
        try:
            self._publisher.publish(array)
        except Exception:  # context already shut down: nothing left to report to
            pass
