"""The scaffolding shared by the streaming serial sensor drivers (sonar board, GY-95T, encoders).

:class:`SerialDriverNode` owns what the three drivers did alike: the common parameters
(:func:`port_parameter_specs`, :func:`link_parameter_specs`), the /diagnostics reporter, the
reconnecting :class:`~contiro_drivers.serial_link.SerialLink` with its
:class:`~contiro_drivers.serial_link.LinkHealth`, the read timer, the OK / WARN / ERROR status
update, the link and parser counters, receipt stamps on the node clock and the shutdown.

A driver subclasses it in two steps: ``__init__`` calls ``super().__init__(name)`` (declares
the ``rig.*`` parameters into ``self.rig``), then :meth:`declare_driver_parameters` with its
specs, sets up its own state and its data publisher (``create_lifecycle_publisher``), and
calls :meth:`start_driver` last.

The drivers are managed (lifecycle) nodes, the ROS 2 convention for hardware: *configure* opens
the port (and keeps reconnecting to it; ``on_connected`` runs inside it when the device is
there), *activate* lets the data out (the lifecycle publisher), *deactivate* holds it back while
the port keeps being read, *cleanup* and *shutdown* close the port. With ``autostart`` (the
default) the node configures and activates itself at start; with ``autostart: false`` it waits
unconfigured for a manager (``contiro up`` with a graph node's ``lifecycle: managed``, or any
lifecycle client on ``<node>/change_state``). The state is on /diagnostics as ``lifecycle``.

At run time the base calls the hooks:

* :meth:`on_bytes` with every non-empty read (parse, publish; stamps from
  :meth:`receipt_stamps`); :meth:`on_poll` after every poll, data or not;
* :meth:`on_connected` on every (re)connect (reset the parser, configure the device),
  :meth:`on_disconnected` after a lost connection was recorded;
* :meth:`parser_counters` (merged into the diagnostics counters with the link's, before each
  report), :meth:`before_report` (format per-frame values once per report),
  :meth:`status_warning` (forces WARN while non-empty) and :meth:`status_details` (extra
  diagnostics values refreshed on a status change).

(No paper equation is implemented here; this is device plumbing.)
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from contiro_drivers.board_clock import BoardClock
from contiro_drivers.serial_link import LinkHealth, PortWatcher, SerialLink, receipt_stamps_ns
from contiro_ros_common.diagnostics import ERROR, OK, WARN, DiagnosticsReporter
from contiro_ros_common.node_main import StartupError
from contiro_ros_common.params import ParamSpec, declare_node_parameters, declare_rig_parameters

LEVELS = {'OK': OK, 'WARN': WARN, 'ERROR': ERROR}
#: Read-timer rate while the port watcher reads the frames [Hz]: reconnect attempts (the
#: backoff starts at 50 ms) and staleness (timeouts of 200 ms and more) need no more.
HOUSEKEEPING_RATE_HZ = 25.0


def port_parameter_specs(
    default_port: str, device: str, baud_description: str, max_baud: int
) -> tuple[ParamSpec, ...]:
    """``port`` (required: a guessed device may be another one) and ``baud_rate`` (115200
    default), the first parameters of every driver; both read-only."""
    return (
        ParamSpec('port', default_port, f'serial device of the {device}', required=True),
        ParamSpec('baud_rate', 115200, baud_description, 1200, max_baud),
    )


def link_parameter_specs(stale_timeout_s: float) -> tuple[ParamSpec, ...]:
    """Polling, reconnect backoff, staleness and /diagnostics period, the last parameters.

    Live: ``read_rate_hz`` (the timer's period), the reconnect backoff (from the next retry)
    and ``stale_timeout_s`` (from the next status check)."""
    return (
        ParamSpec(
            'read_rate_hz',
            250.0,
            'port polling rate [Hz]; with read_on_data the timer only reconnects and checks '
            f'staleness, at min(read_rate_hz, {HOUSEKEEPING_RATE_HZ:.0f} Hz)',
            20.0,
            2000.0,
            live=True,
        ),
        ParamSpec(
            'read_on_data',
            True,
            'also read as soon as bytes arrive (a thread waits on the port), not only on the timer',
        ),
        ParamSpec(
            'reconnect_min_backoff_s', 0.05, 'first reconnect delay [s]', 0.001, 10.0, live=True
        ),
        ParamSpec(
            'reconnect_max_backoff_s', 0.5, 'reconnect delay cap [s]', 0.001, 60.0, live=True
        ),
        ParamSpec(
            'stale_timeout_s',
            stale_timeout_s,
            'no valid frame for this long -> WARN [s]',
            0.01,
            60.0,
            live=True,
        ),
        ParamSpec('diagnostics_period_s', 1.0, '/diagnostics publishing period [s]', 0.1, 60.0),
        AUTOSTART_SPEC,
    )


#: Every managed node's ``autostart`` (the drivers and the bridge).
AUTOSTART_SPEC = ParamSpec(
    'autostart',
    True,
    'configure and activate at start; false: wait unconfigured for a lifecycle manager',
)


#: The sensor boards' ``stamp_source`` (their frames carry the board's microsecond counter).
STAMP_SOURCE_SPEC = ParamSpec(
    'stamp_source',
    'receipt',
    'receipt: the node clock when the bytes were read; board_clock: the board counter in each '
    'frame mapped onto the node clock (board_clock.BoardClock: no read jitter, and on sim '
    'time no dependence on when /clock was taken)',
    choices=('receipt', 'board_clock'),
)


def set_stamp(stamp: Time, ns: int) -> None:
    """Write ``ns`` [ns] into the Time message ``stamp`` in place."""
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)


class SerialDriverNode(LifecycleNode):
    """Base of the serial sensor drivers (see the module docstring)."""

    def __init__(self, node_name: str) -> None:
        super().__init__(node_name)
        self._link: SerialLink | None = None  # while configured
        self._read_timer: Any = None
        self._watcher: PortWatcher | None = None
        self._ros_clock = self.get_clock()
        self.rig = declare_rig_parameters(self)
        self._frame_period_ns = 1
        self._last_ns: int | None = None
        self._board_clock: BoardClock | None = None

    # ------------------------------------------------------------------ set-up
    def declare_driver_parameters(self, specs: Sequence[ParamSpec]) -> dict[str, Any]:
        """Declare and validate ``specs``; return ``{name: value}``. Live changes are checked
        by :meth:`check_parameters` and applied by :meth:`apply_parameters`."""
        p = declare_node_parameters(self, specs, apply=self._apply_live, check=self._check_live)
        self._live_values: dict[str, Any] = dict(p)
        problem = self.check_parameters(p)
        if problem:
            raise StartupError(problem)
        return p

    def check_parameters(self, values: Mapping[str, Any]) -> str | None:
        """Why the combination ``values`` (all parameters) is not usable, or None. Drivers
        extend it (and call this one)."""
        if values['reconnect_min_backoff_s'] > values['reconnect_max_backoff_s']:
            return 'reconnect_min_backoff_s must be <= reconnect_max_backoff_s'
        return None

    def apply_parameters(self, changed: Mapping[str, Any]) -> None:
        """Apply live changes of the base parameters; drivers extend it (and call this).
        Unconfigured, the values are kept (``_live_values``) for the next configure."""
        if self._link is None:
            return
        if 'read_rate_hz' in changed:
            self._read_timer.timer_period_ns = round(1e9 / self._timer_rate_hz())
        if 'reconnect_min_backoff_s' in changed:
            self._link.reconnect_min_s = float(changed['reconnect_min_backoff_s'])
        if 'reconnect_max_backoff_s' in changed:
            self._link.reconnect_max_s = float(changed['reconnect_max_backoff_s'])
        if 'stale_timeout_s' in changed:
            self._health.stale_timeout_s = float(changed['stale_timeout_s'])

    def _check_live(self, changed: dict[str, Any]) -> str | None:
        return self.check_parameters({**self._live_values, **changed})

    def _apply_live(self, changed: dict[str, Any]) -> None:
        self._live_values.update(changed)
        with self._read_lock:
            self.apply_parameters(changed)

    def _timer_rate_hz(self) -> float:
        rate_hz = float(self._live_values['read_rate_hz'])
        if self._live_values['read_on_data']:
            rate_hz = min(rate_hz, HOUSEKEEPING_RATE_HZ)
        return rate_hz

    def start_driver(
        self,
        p: Mapping[str, Any],
        hardware: str,
        frame_period_ns: int,
        values: Mapping[str, object],
    ) -> None:
        """Diagnostics, then configure and activate with ``autostart``; call last in the
        subclass ``__init__``.

        ``hardware`` names the device in the diagnostics hardware_id (``'<hardware> at
        <port>'``), ``frame_period_ns`` is the nominal frame period queued frames are
        back-dated by, ``values`` are constant diagnostics values (besides ``port``).
        """
        self._frame_period_ns = frame_period_ns
        self._port = str(p['port'])
        self._baud_rate = int(p['baud_rate'])
        # Reads run on the executor (timer) and on the port watcher's thread: one lock.
        self._read_lock = threading.RLock()
        self._diag = DiagnosticsReporter(
            self,
            hardware_id=f'{hardware} at {p["port"]}',
            period_s=float(p['diagnostics_period_s']),
            lock=self._read_lock,
            before_report=self._sync_counters,
        )
        self._diag.set_value('port', p['port'])
        for key, value in values.items():
            self._diag.set_value(key, value)
        self._set_lifecycle('unconfigured')
        self._diag.set_status(WARN, 'unconfigured: waiting for a lifecycle manager')
        if p['autostart']:
            self.trigger_configure()
            self.trigger_activate()

    def _set_lifecycle(self, state: str) -> None:
        self.lifecycle_state = state
        self._diag.set_value('lifecycle', state)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the port (a missing one is retried with backoff) and start reading it."""
        v = self._live_values
        with self._read_lock:
            self._link = SerialLink(
                self._port,
                self._baud_rate,
                reconnect_min_s=float(v['reconnect_min_backoff_s']),
                reconnect_max_s=float(v['reconnect_max_backoff_s']),
                on_connect=self.on_connected,
                on_disconnect=self._on_disconnect,
            )
            self._health = LinkHealth(self._link, float(v['stale_timeout_s']))
            if not self._link.open():
                self.get_logger().warning(
                    f'{self._link.path} not available ({self._link.stats.last_error}); retrying'
                )
            self._set_lifecycle('inactive')
            self._update_status()
        # Data-driven reads: the timer alone quantises receipt times (and so the stamps and the
        # control loop's period) to its period. A thread waits for the port to become readable
        # and reads at once (rclpy's EventsExecutor has no guard conditions to hand over with);
        # the timer keeps polling for reconnects and staleness. That needs no 250 Hz: at
        # 250 Hz the idle timer alone cost about 2 % of a core per driver (docs/status.md).
        self._read_timer = self.create_timer(1.0 / self._timer_rate_hz(), self._on_read_timer)
        if v['read_on_data']:
            self._watcher = PortWatcher(self._link.fileno, self._read_on_data).start()
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Let the data out: the lifecycle publishers send from now on."""
        result = super().on_activate(state)
        with self._read_lock:
            self._set_lifecycle('active')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Hold the data back; the port stays open and read (the parser keeps its sync)."""
        result = super().on_deactivate(state)
        with self._read_lock:
            self._set_lifecycle('inactive')
        return result

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the port."""
        self._close_port()
        with self._read_lock:
            self._set_lifecycle('unconfigured')
            self._diag.set_status(WARN, 'unconfigured: port closed')
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close_port()
        with self._read_lock:
            self._set_lifecycle('finalized')
        return super().on_shutdown(state)

    def _close_port(self) -> None:
        watcher, self._watcher = self._watcher, None
        if watcher is not None:
            watcher.stop()
        if self._read_timer is not None:
            self.destroy_timer(self._read_timer)
            self._read_timer = None
        with self._read_lock:
            link, self._link = self._link, None
            if link is not None:
                link.close()

    # ------------------------------------------------------------------ hooks
    def on_bytes(self, data: bytes, now_s: float) -> None:
        """Parse and publish ``data`` read at ``now_s`` (time.monotonic)."""
        raise NotImplementedError

    def on_poll(self, now_s: float) -> None:
        """Called after every poll (and after :meth:`on_bytes`), with or without data."""

    def on_connected(self) -> None:
        """The port (re)opened: reset the parser, (re)configure the device."""

    def on_disconnected(self, reason: str) -> None:
        """The connection was lost (already recorded as the last error)."""

    def parser_counters(self) -> Mapping[str, int]:
        """The parser's counters for /diagnostics."""
        return {}

    def status_warning(self, now_s: float) -> str:
        """A reason to report WARN at ``now_s`` while connected and fresh ('' = none)."""
        return ''

    def status_details(self) -> Mapping[str, object]:
        """Extra diagnostics values refreshed on each status change."""
        return {}

    def before_report(self) -> None:
        """Format values kept per frame (e.g. a temperature) into the diagnostics, once per
        report instead of once per frame."""

    # ------------------------------------------------------------------ link events
    def _on_disconnect(self, reason: str) -> None:
        if self._board_clock is not None:
            self._board_clock.reset()  # the board may come back rebooted
        self._diag.error(reason)
        self.on_disconnected(reason)
        self.get_logger().warning(f'lost {self._port}: {reason}; reconnecting')

    # ------------------------------------------------------------------ reading
    def _on_read_timer(self) -> None:
        with self._read_lock:
            if self._link is None:
                return  # cleaned up while this read waited for the lock
            data = self._link.poll()
            now_s = time.monotonic()
            if data:
                self.on_bytes(data, now_s)  # counters are copied once per report, not here
            self.on_poll(now_s)
            self._update_status()

    def _read_on_data(self) -> None:
        """The watcher thread's read: a failure is logged and counted (the executor would
        have stopped the node; a thread would swallow it), except during shutdown."""
        try:
            self._on_read_timer()
        except Exception as error:
            if not self.context.ok():
                return
            self.get_logger().error(f'reading {self._port}: {error!r}')
            with self._read_lock:
                self._diag.error(f'read on data: {error!r}')

    def receipt_stamps_ns(self, count: int) -> list[int]:
        """Receipt stamps [ns] on the node clock now; frames that queued up are back-dated.

        Integers, written into the driver's preallocated message with :func:`set_stamp` (no
        Time message per frame)."""
        now_ns = self._ros_clock.now().nanoseconds
        stamps = receipt_stamps_ns(now_ns, count, self._frame_period_ns, self._last_ns)
        if stamps:
            self._last_ns = stamps[-1]
        return stamps

    def use_board_clock(self, p: Mapping[str, Any]) -> None:
        """Stamp frames from the board's clock when ``p['stamp_source']`` says so (see
        :meth:`frame_stamp_ns`)."""
        if p['stamp_source'] == 'board_clock':
            self._board_clock = BoardClock()

    def frame_stamp_ns(self, board_time_us: int, receipt_ns: int) -> int:
        """A frame's stamp [ns]: ``receipt_ns`` (from :meth:`receipt_stamps_ns`), or with
        ``stamp_source: board_clock`` the frame's board time on the node clock."""
        board_clock = self._board_clock
        if board_clock is None:
            return receipt_ns
        return board_clock.stamp_ns(board_time_us, receipt_ns)

    def receipt_stamps(self, count: int) -> list[Time]:
        """:meth:`receipt_stamps_ns` as Time messages."""
        return [
            Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            for ns in self.receipt_stamps_ns(count)
        ]

    # ------------------------------------------------------------------ diagnostics
    def _sync_counters(self) -> None:
        """Copy the parser's and the link's counters into the report (before each one)."""
        counters = self._diag.counters
        for key, value in self.parser_counters().items():  # set, not add (Counter.update)
            counters[key] = value
        if self._link is None:
            self.before_report()
            return
        link = self._link.stats
        counters['reconnects'] = link.reconnects
        counters['disconnects'] = link.disconnects
        counters['open_failures'] = link.open_failures
        counters['write_errors'] = link.write_errors
        if self._board_clock is not None:
            counters['board_clock_restarts'] = self._board_clock.restarts
            counters['board_clock_relocks'] = self._board_clock.relocks
        if not self._link.connected:
            self._diag.last_error = link.last_error
        self.before_report()

    def _update_status(self) -> None:
        if self._link is None:
            return
        now_s = time.monotonic()
        level, message, changed = self._health.evaluate(now_s, self.status_warning(now_s))
        if changed:
            self._diag.set_value('link', self._link.state)
            for key, value in self.status_details().items():
                self._diag.set_value(key, value)
            self._diag.set_status(LEVELS[level], message)
            self._diag.publish()  # copies the counters and the last error first
        elif level != 'OK':  # keep the text current for the periodic report
            self._diag.message = message

    def shutdown(self) -> None:
        self._close_port()
