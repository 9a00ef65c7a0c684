"""dynamixel_bridge: the 4 MX-64 servos <-> /servo/command and /servo/joint_states.

Thin node over :mod:`contiro_drivers.dynamixel_bus_client` (everything on the bus goes through
dynamixel_sdk there). A dedicated bus thread runs the control cycle at ``cycle_rate_hz``; per
cycle it makes one Sync Write of the goals (only while the output is active) and one read of all
present values (2.0 Sync Read / 1.0 Bulk Read), and publishes /servo/joint_states (shaft rad,
rad/s, N*m; SENSOR_QOS) only from a read that succeeded: never stale or partial data.

What /servo/command carries (goal angle or effort) is ``rig.servo_actuation`` (rig.yaml),
the value the controller reads too; the bridge has no mode parameter of its own.

Output rules (:mod:`contiro_drivers.bridge_output`, evaluated every cycle, in this order):

1. Bus disconnected: nothing is written.
2. A latched hardware fault, /estop true, or not enabled: torque off on every servo. /estop
   true also disarms; when the bus is free the callback sends the torque-off Sync Write itself
   (it never waits for the bus), and the bus thread, woken at once, confirms it servo by servo
   (or sends it, after the transaction it is in). /estop false does NOT re-arm: the output stays off
   until ``~/enable_torque true`` (refused while the e-stop is engaged or a fault latched).
3. Position actuation, goals being written, and the newest command older than
   ``command_timeout_s``: nothing is written for up to ``keep_last_goal_s`` more, so the
   servos keep the last goal (a controller stalled for a moment stops the arm where it was
   commanded to be; torquing off for a 0.1-0.2 s stall dropped the arm into the slider in
   the safety suite's flood case). A fresh command is written at once; none by then: rule 4.
   Torque actuation has no keep stage.
4. No valid command received after the last enable / reconnect / fault reset / reboot, or
   the newest is older than that (``command_timeout_s`` [+ ``keep_last_goal_s``]): the safe
   state. ``torque_off``: torque off. ``hold``: servos that are on hold the present shaft
   angle (position control; in torque mode the servos are switched to position mode and back
   when commands resume); servos that are off stay off.
5. Otherwise: write the goal (torque mode: effort N*m -> goal current / goal torque through the
   torque constant; position mode: rad -> goal position), then torque on if it was off.

/servo/output_active (std_msgs/Bool, LATCHED_QOS: a late subscriber gets the current value)
says whether the controller's goals are in force: ``true`` exactly while the bridge writes the
commanded goals with torque on (rule 5) or keeps the last one (rule 3), ``false`` in every
other case (off, hold, disconnected, waiting for a fresh command). The bus thread publishes it
at start (``false``) and on every change, in the cycle of the change, right after the write or
the safe-state transaction (an /estop callback that already switched the torque off leaves the
publish to the cycle it wakes). The controller
pauses its law while it is ``false`` (docs/control.md), so that the goal written on the next
enable is the hold at the arm's present pose, not a reference that ran on meanwhile.

A command stamped no later than the newest one taken (a duplicate, or one overtaken in
delivery) is dropped unparsed (``commands_not_newer``): it neither steps the goal back nor
refreshes the timeout. Commands (/servo/command, sensor_msgs/JointState servo_0..3) with
unknown or missing joints,
non-finite values, no effort (torque mode) / position (position mode), |effort| above
``rig.servo_torque_limit_nm`` or a position outside the encoder range are rejected, counted
(``commands_rejected``) and never written. A hardware alarm (overload, overheating, input
voltage, ...) turns torque off and latches a fault (ERROR on /diagnostics) until ~/reset_fault
(which reboots 2.0 servos with an alarm / restores the 1.0 Torque Limit, then checks; it is
refused while the alarm persists, and an overheated servo is not rebooted while its Present
Temperature is at or above its Temperature Limit). The torque-off Sync Write follows in the
cycle whose status carried the alarm. Bus read
failures are tolerated for ``bus_error_tolerance_s`` (nothing is published meanwhile; single-servo
set-up and torque transactions are retried twice on a timeout); then the
port is closed and reopened every ``reconnect_period_s`` until the servos answer again (no
restart; while the port is gone the servos keep their last goal: the 2.0 Bus Watchdog(98) is
not used). A configured servo that does not answer its ping (at start-up or on a reconnect) is
handled the same way: ERROR naming the ID, retried every ``reconnect_period_s``; only a bus
that is the wrong thing (a servo of another model or firmware) makes the node refuse to start.
On SIGINT/SIGTERM ``shutdown()`` applies ``safe_state`` through the SDK directly (torque off by
default).

Lifecycle (a managed node, as ROS 2 hardware drivers are; ros2_control's convention):
*configure* opens the bus, pings and sets up the servos with torque off and starts the bus
thread, which reads the servos and publishes /servo/joint_states from then on (a bus of the
wrong models fails it; a missing one is retried); *activate* arms the output
(``enable_on_start``; torque on with the next fresh command); *deactivate* disarms it and turns
the torque off (the servos keep being read); *cleanup* and *shutdown* apply ``safe_state`` and
close the bus. ~/enable_torque is refused unless active. With ``autostart`` (the default) the
node configures and activates itself at start; ``lifecycle`` on /diagnostics gives the state.

Services: ~/enable_torque (std_srvs/SetBool), ~/reboot (std_srvs/Trigger, all servos; 2.0
REBOOT, 1.0 Torque Limit recovery), ~/reset_fault (std_srvs/Trigger).
/diagnostics (1 Hz, and at once on a status change): cycle rate, read/write errors, rejected
commands, latency timer, return delay times, hardware error bits, latched fault, reconnects,
last error, and the measured safety figures: ``estop_latency_ms`` (e-stop receipt -> torque-off
Sync Write sent), ``estop_confirmed_ms`` (-> every servo confirmed off), ``fault_latency_ms``
(the read request whose status carried an alarm -> torque-off Sync Write) and
``timeout_latency_ms`` (the newest command -> the safe state's write after a timeout).

Parameters: ``port`` is required (no guessed default); ``command_timeout_s``,
``keep_last_goal_s``, ``safe_state``,
``bus_error_tolerance_s`` and ``reconnect_period_s`` are live (they act from the next cycle);
all others are read-only while the node runs.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from contiro_drivers import dynamixel_units as du
from contiro_drivers.bridge_output import SAFE_STATES, Action, BridgeOutput
from contiro_drivers.dynamixel_bus_client import (
    BusError,
    BusSetupError,
    ControlMode,
    ErrorBudget,
    ServoReading,
    bus_client,
    describe_hardware_error,
)
from contiro_drivers.ros_serial_driver import AUTOSTART_SPEC, set_stamp
from contiro_ros_common.conversions import (
    SERVO_JOINTS,
    MessageError,
    joint_state,
    read_joint_state,
    stamp_to_s,
)
from contiro_ros_common.diagnostics import ERROR, OK, WARN, DiagnosticsReporter, RateMeter
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.ordering import NewestStampGate
from contiro_ros_common.params import ParamSpec, declare_node_parameters, declare_rig_parameters
from contiro_ros_common.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, qos_for_topic

PARAMS = (
    ParamSpec(
        'port',
        '/dev/ttyUSB0',
        'serial device of the servo bus (no default: a wrong guess talks to another device)',
        required=True,
    ),
    ParamSpec('baud', 1000000, 'bus baud rate (a dynamixel_sdk rate)', 9600, 4000000),
    ParamSpec(
        'protocol',
        2,
        '1 = MX-64 Protocol 1.0 firmware (model 310), 2 = 2.0 firmware (model 311)',
        1,
        2,
    ),
    ParamSpec('cycle_rate_hz', 200.0, 'bus cycle rate [Hz]', 100.0, 500.0),
    ParamSpec(
        'command_timeout_s',
        0.1,
        'no valid command for this long -> safe state [s]',
        0.005,
        10.0,
        live=True,
    ),
    ParamSpec(
        'keep_last_goal_s',
        0.4,
        'position actuation: after command_timeout_s the servos keep the last goal this much '
        'longer before the safe state [s] (0 = the safe state at the timeout)',
        0.0,
        10.0,
        live=True,
    ),
    ParamSpec(
        'safe_state',
        'torque_off',
        'safe state on command timeout and shutdown',
        choices=SAFE_STATES,
        live=True,
    ),
    ParamSpec(
        'bus_error_tolerance_s',
        0.2,
        'read failures tolerated this long, then reconnect [s]',
        0.0,
        10.0,
        live=True,
    ),
    ParamSpec(
        'reconnect_period_s',
        0.25,
        'reopen attempts while disconnected [s]',
        0.02,
        10.0,
        live=True,
    ),
    ParamSpec(
        'enable_on_start',
        True,
        'activation enables the output (torque waits for a command); false: ~/enable_torque',
    ),
    AUTOSTART_SPEC,
    ParamSpec(
        'lockstep',
        False,
        'write each /servo/command once, in a bus cycle run as soon as it arrives (the '
        'lockstep mock steps one control period per write-then-read cycle)',
    ),
    ParamSpec(
        'torque_constant_nm_per_a',
        du.TORQUE_CONSTANT_NM_PER_A,
        'output torque per motor current [N m/A] (derived 6.0 N m / 4.1 A)',
        0.1,
        10.0,
    ),
    ParamSpec(
        'latency_timer_ms',
        -1.0,
        'packet-timeout latency [ms]; < 0: the ttyUSB latency_timer, else the SDK 16 ms',
        -1.0,
        255.0,
    ),
)
_COUNTERS = (
    'cycles',
    'joint_states',
    'commands',
    'commands_rejected',
    'read_errors',
    'write_errors',
    'reconnects',
    'disconnects',
    'hardware_faults',
    'overruns',
    'retries',
    'estops',
    'errors',
    'commands_not_newer',
    'command_gaps_kept',
)


class DynamixelBridgeNode(LifecycleNode):
    """The servo bus driver (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('dynamixel_bridge')
        self.lifecycle_state = 'unconfigured'
        self.rig = declare_rig_parameters(self)
        p = declare_node_parameters(self, PARAMS, apply=self._apply_parameters)
        # rig.servo_actuation: the one value the controller and the bridge must agree on.
        self.mode = ControlMode(self.rig.servo_actuation)
        self.period_s = 1.0 / float(p['cycle_rate_hz'])
        self.reconnect_period_s = float(p['reconnect_period_s'])
        self.torque_limit_nm = float(self.rig.servo_torque_limit_nm)
        ids = tuple(int(i) for i in self.rig.servo_ids)
        if len(ids) != len(SERVO_JOINTS):
            raise StartupError(f'rig.servo_ids must list {len(SERVO_JOINTS)} ids, got {ids}')
        latency = float(p['latency_timer_ms'])
        self.client = bus_client(
            str(p['port']),
            int(p['baud']),
            int(p['protocol']),
            ids,
            torque_constant_nm_per_a=float(p['torque_constant_nm_per_a']),
            torque_limit_nm=self.torque_limit_nm,
            latency_timer_ms=None if latency < 0.0 else latency,
        )
        self.budget = ErrorBudget(float(p['bus_error_tolerance_s']))
        self._lockstep = bool(p['lockstep'])
        # Command ages: wall seconds, or in lockstep seconds of the node's (sim) clock, which
        # stands still while the mock waits for the stack: a slow machine is no command gap.
        self._command_clock: Callable[[], float] = (
            self._ros_seconds if self._lockstep else time.monotonic
        )
        self.output = BridgeOutput(
            command_timeout_s=float(p['command_timeout_s']),
            keep_last_goal_s=float(p['keep_last_goal_s']),
            safe_state=str(p['safe_state']),
            enabled=False,  # until activated (lifecycle)
            clock=self._command_clock,
        )
        self._lock = threading.RLock()  # the bus and the output state
        # The newest command: handed over under a lock of its own that is never held over bus
        # I/O, so the /servo/command callback never waits for a bus cycle on the executor.
        self._command_lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()  # run a cycle now (e-stop, stop), not at the next period
        self._connected = False
        self._next_reconnect_s = 0.0
        self._torque_on: bool | None = None  # None: unknown (a torque-off write failed)
        self._holding = False
        self._keeping = False  # in the keep stage (bridge_output rule 3)
        self._fault: dict[int, int] = {}
        self._command: np.ndarray | None = None
        self._command_time_s: float | None = None  # on _command_clock
        self._command_wall_s: float | None = None  # time.monotonic: the latency figures
        self._command_seq = 0  # commands accepted; lockstep writes each one once
        self._written_seq = 0
        self._command_order = NewestStampGate()  # only commands newer than the held one
        self._last_reading: ServoReading | None = None
        self._slow_return_delay: dict[int, int] = {}
        self._status_key: tuple[object, ...] = ()
        # The last cycle wrote a goal with torque on (not holding, not off): the timeout
        # figure, and what /servo/output_active says.
        self._active = False
        self._output_active_sent: bool | None = None  # last value on /servo/output_active
        # Measured safety figures [s] (also on /diagnostics): the e-stop's receipt -> the
        # torque-off Sync Write; the status carrying an alarm -> that write; the newest
        # command -> the safe state after a timeout.
        self._estop_received_s: float | None = None
        self._estop_unsent = False  # no torque-off Sync Write since the e-stop yet
        self.estop_latency_s: float | None = None
        self.estop_confirmed_s: float | None = None
        self.fault_latency_s: float | None = None
        self.timeout_latency_s: float | None = None
        self._timeout_command_s: float | None = None  # set on a timeout, until its write

        self.diag = DiagnosticsReporter(self, hardware_id=f'dynamixel bus at {p["port"]}')
        for key in _COUNTERS:
            self.diag.count(key, 0)
        for key in ('cycles', 'joint_states'):
            self.diag.rates[key] = RateMeter()
        for key, value in (
            ('port', p['port']),
            ('protocol', p['protocol']),
            ('mode', self.mode.value),
            ('cycle_rate_target_hz', p['cycle_rate_hz']),
            ('safe_state', self.output.safe_state),
            ('command_timeout_s', self.output.command_timeout_s),
            ('keep_last_goal_s', self.output.keep_last_goal_s),
            ('connection', 'connecting'),
            ('output', 'off'),
            ('torque', 'unknown'),
            ('latency_timer', 'not checked'),
            ('return_delay_time', 'not checked'),
            ('models', 'not checked'),
            ('fault_latched', 'false'),
            ('estop', 'false'),
            ('enabled', str(self.output.enabled).lower()),
        ):
            self.diag.set_value(key, value)
        for dxl_id in ids:
            self.diag.set_value(f'hardware_error_{dxl_id}', '0x00')

        self.pub_states = self.create_publisher(JointState, '/servo/joint_states', SENSOR_QOS)
        self.pub_output_active = self.create_publisher(
            Bool, '/servo/output_active', qos_for_topic('/servo/output_active')
        )
        self._output_active_message = Bool()
        self._publish_output_state()  # false at start (latched): nothing written yet
        # One message for the node's life: names once; per cycle the stamp and the three arrays
        # (publish serialises at once, so reusing it is safe).
        self._state_message = joint_state(SERVO_JOINTS, Time())
        self._state_stamp = self._state_message.header.stamp
        self._ros_clock = self.get_clock()
        self.create_subscription(JointState, '/servo/command', self._on_command, COMMAND_QOS)
        self.create_subscription(Bool, '/estop', self._on_estop, LATCHED_QOS)
        self.create_service(SetBool, '~/enable_torque', self._on_enable_torque)
        self.create_service(Trigger, '~/reboot', self._on_reboot)
        self.create_service(Trigger, '~/reset_fault', self._on_reset_fault)

        self._enable_on_activate = bool(p['enable_on_start'])
        self._thread: threading.Thread | None = None  # the bus thread, while configured
        self._setup_error = ''
        self._set_lifecycle('unconfigured')
        self.diag.set_value('connection', 'closed (unconfigured)')
        self.diag.set_status(WARN, 'unconfigured: waiting for a lifecycle manager')
        if p['autostart']:
            self.trigger_configure()
            if self._setup_error:  # the bus is the wrong thing: refuse to start
                raise StartupError(self._setup_error)
            self.trigger_activate()

    # ------------------------------------------------------------------ lifecycle
    # ros2_control's convention for a hardware interface: configured, the servos are read and
    # /servo/joint_states published with torque off; active, commands drive them.
    def _set_lifecycle(self, state: str) -> None:
        self.lifecycle_state = state
        self.diag.set_value('lifecycle', state)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the bus, ping and set up the servos (torque off), start the bus thread. A
        missing bus or servo is retried every ``reconnect_period_s``; a bus of the wrong
        models or firmware fails the transition."""
        with self._lock:
            try:
                self._connect()
            except BusSetupError as error:
                self.client.close()
                self._setup_error = str(error)
                self.get_logger().error(f'configure: {error}')
                return TransitionCallbackReturn.FAILURE
            except BusError as error:
                self._disconnected(f'start-up: {error}')
            self._set_lifecycle('inactive')
        self._update_status()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='dynamixel-bus', daemon=True)
        self._thread.start()
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Arm the output (``enable_on_start``): torque on with the next fresh command."""
        with self._lock:
            if self._enable_on_activate:
                problem = self.output.set_enabled(True)
                if problem:
                    self.get_logger().warning(f'activated, output not enabled: {problem}')
            self.diag.set_value('enabled', str(self.output.enabled).lower())
            self._set_lifecycle('active')
        self._wake.set()
        self._update_status()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Make safe: the output disarmed and torque off (the servos keep being read)."""
        with self._lock:
            self.output.set_enabled(False)
            self._torque_off('deactivated')
            self.diag.set_value('output', 'off (inactive)')
            self.diag.set_value('enabled', 'false')
            self._set_lifecycle('inactive')
        self._update_status()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the bus thread, apply the safe state and close the bus."""
        self._stop_bus()
        with self._lock:
            self._set_lifecycle('unconfigured')
            self.diag.set_value('connection', 'closed (unconfigured)')
        self.diag.set_status(WARN, 'unconfigured: bus closed')
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_bus()
        with self._lock:
            self._set_lifecycle('finalized')
        return super().on_shutdown(state)

    # ------------------------------------------------------------------ parameters
    def _apply_parameters(self, changed: dict[str, Any]) -> None:
        """Live changes (checked against PARAMS already); each acts from the next cycle."""
        if 'command_timeout_s' in changed:
            self.output.command_timeout_s = float(changed['command_timeout_s'])
            self.diag.set_value('command_timeout_s', self.output.command_timeout_s)
        if 'keep_last_goal_s' in changed:
            self.output.keep_last_goal_s = float(changed['keep_last_goal_s'])
            self.diag.set_value('keep_last_goal_s', self.output.keep_last_goal_s)
        if 'safe_state' in changed:
            self.output.safe_state = str(changed['safe_state'])
            self.diag.set_value('safe_state', self.output.safe_state)
        if 'bus_error_tolerance_s' in changed:
            self.budget.tolerance_s = float(changed['bus_error_tolerance_s'])
        if 'reconnect_period_s' in changed:
            self.reconnect_period_s = float(changed['reconnect_period_s'])
            # a pending attempt is not left waiting out the old (maybe long) period
            self._next_reconnect_s = min(
                self._next_reconnect_s, time.monotonic() + self.reconnect_period_s
            )
        self._wake.set()

    # ------------------------------------------------------------------ connection
    def _connect(self) -> None:
        """Open, ping, check models, RDT and latency timer, select the mode (torque off)."""
        client = self.client
        try:
            models = client.connect()
            client.configure_mode(self.mode)
            delays = client.read_return_delay_times()
            errors = client.read_hardware_errors()
        except BusError:
            client.close()
            raise
        self._connected = True
        self._torque_on = False
        self._holding = False
        self.output.set_connected(True)  # only commands received from now on count
        self.budget.success()
        self.diag.set_value('models', ', '.join(f'{i}:{m}' for i, m in models.items()))
        self.diag.set_value('latency_timer', client.latency.summary)
        self.diag.set_value('return_delay_time', ', '.join(f'{i}:{d}' for i, d in delays.items()))
        self.diag.set_value('connection', 'connected')
        self.diag.set_value('torque', 'off')
        slow = {i: d for i, d in delays.items() if d != 0}
        self._slow_return_delay = slow
        if slow:
            self.get_logger().warning(
                f'Return Delay Time not 0 (2 us/unit) on {slow}: every status waits that long'
            )
        if client.latency.value_ms is not None and client.latency.value_ms > 1:
            self.get_logger().warning(
                f'{client.latency.device} latency_timer = {client.latency.value_ms} ms; '
                'set it to 1 ms (udev rule) for fast bus cycles'
            )
        self._note_hardware_errors(errors, time.monotonic())
        self.get_logger().info(
            f'connected to {client.port_path} (protocol {client.protocol}.0, models {models}, '
            f'mode {self.mode.value}, latency timer {client.latency.summary})'
        )

    def _disconnected(self, reason: str) -> None:
        if self._connected:
            self.diag.count('disconnects')
            self.get_logger().error(f'servo bus lost: {reason}; reconnecting')
        self.client.close()
        self._connected = False
        self.output.set_connected(False)
        self._torque_on = None
        self._holding = False
        self._active = False
        self._last_reading = None
        self._next_reconnect_s = time.monotonic() + self.reconnect_period_s
        self.diag.error(reason)
        self.diag.set_value('connection', 'disconnected')
        self.diag.set_value('torque', 'unknown')
        self.diag.set_value('output', 'off (disconnected)')

    def _try_reconnect(self, now: float) -> None:
        if now < self._next_reconnect_s:
            return
        self._next_reconnect_s = now + self.reconnect_period_s
        try:
            self._connect()
        except BusError as error:
            self.client.close()
            self.diag.last_error = f'reconnect: {error}'
            return
        self.diag.count('reconnects')

    def _ros_seconds(self) -> float:
        """The node's ROS clock [s] (sim time under use_sim_time)."""
        return float(self.get_clock().now().nanoseconds) * 1e-9

    # ------------------------------------------------------------------ bus thread
    def _run(self) -> None:
        next_s = time.monotonic()
        early = False
        while not self._stop.is_set():
            started_s = time.monotonic()
            try:
                with self._lock:
                    self._cycle()
            except Exception as error:  # never let the bus thread die; report it
                self.diag.error(f'cycle: {type(error).__name__}: {error}')
                self.get_logger().error(f'bus cycle failed: {error}')
            self._update_status()
            if early:  # a cycle run at once (e-stop) restarts the period from its start
                next_s = started_s
            next_s += self.period_s
            now = time.monotonic()
            if next_s < now:
                self.diag.count('overruns')
                next_s = now
            wait_s = max(next_s - now, 0.0)
            expiry_s = self._timeout_expiry_s(self._command_clock())
            at_expiry = expiry_s is not None and expiry_s < wait_s
            early = self._wake.wait(expiry_s if at_expiry and expiry_s is not None else wait_s)
            if early:
                self._wake.clear()
            early = early or at_expiry

    def _timeout_expiry_s(self, now: float) -> float | None:
        """Seconds until the newest command times out into the safe state while the output
        is active, so the cycle that enters it runs at the timeout, not up to a period after."""
        if not self._active:
            return None
        with self._command_lock:
            command_s = self._command_time_s
        if command_s is None:
            return None
        after_s = self.output.safe_after_s(self._writing_positions())
        return max(command_s + after_s + 1e-4 - now, 0.0)

    def _writing_positions(self) -> bool:
        """The output writes the commands' goal angles (the keep stage can follow)."""
        return self._active and self.mode is ControlMode.POSITION

    def _publish_output_state(self) -> None:
        """/servo/output_active on a change of ``_active`` (called by the bus thread right
        after each output decision and at the end of each cycle; once at start)."""
        active = self._active
        if active == self._output_active_sent:
            return
        self._output_active_message.data = active
        try:
            self.pub_output_active.publish(self._output_active_message)
        except Exception:  # context shut down (SIGINT): shutdown() takes over
            return
        self._output_active_sent = active
        self.diag.set_value('output_active', str(active).lower())

    def _cycle(self) -> None:
        try:
            self._cycle_body()
        finally:  # a disconnect or an alarm in the read turns the output off too
            self._publish_output_state()

    def _cycle_body(self) -> None:
        now = time.monotonic()
        if not self._connected:
            self._try_reconnect(now)
            if not self._connected:
                return
        self._apply_output(self._command_clock())
        self._publish_output_state()  # at the write (or the safe state), before the read
        if not self._connected:
            return
        requested = time.monotonic()  # the alarm's status answers this read (an upper bound)
        result = self.client.read_present()
        self.diag.counters['read_errors'] = self.client.read_errors
        self.diag.counters['write_errors'] = self.client.write_errors
        self.diag.counters['retries'] = self.client.retried
        if result.hardware_errors:
            self._note_hardware_errors(result.hardware_errors, requested)
        if result.reading is None:
            self.budget.failure(now)
            self.diag.error(f'read: {result.error}')
            if self.budget.exhausted(now):
                self._disconnected(
                    f'no valid read for {self.budget.failing_for_s(now):.2f} s: {result.error}'
                )
            return
        self.budget.success()
        self._last_reading = result.reading
        self.diag.tick('cycles')
        self._publish(result.reading)

    def _apply_output(self, now: float) -> None:
        with self._command_lock:
            command, command_time_s = self._command, self._command_time_s
            command_wall_s, command_seq = self._command_wall_s, self._command_seq
        decision = self.output.decide(
            command_time_s if command is not None else None,
            torque_on=self._torque_on is True,
            now_s=now,
            writing_positions=self._writing_positions(),
        )
        action, reason = decision.action, decision.reason
        if action is Action.IDLE:
            return
        if action is Action.KEEP:
            # nothing written: the servos hold the last goal; output_active stays true (the
            # goal in force is still the controller's)
            if not self._keeping:
                self._keeping = True
                self.diag.count('command_gaps_kept')
                self.diag.set_value('output', f'keeping the last goal ({reason})')
            return
        self._keeping = False
        if action is not Action.WRITE and self._active and reason == 'timeout':
            self._active = False
            self._note_timeout(command_wall_s)
        if action is Action.TORQUE_OFF:
            self._active = False
            if reason in ('no command', 'timeout'):
                reason = f'safe ({reason})'
            self._set_output_off(reason)
            return
        if action is Action.HOLD:
            self._active = False  # holding the present angle: not the commands' goals
            self._enter_hold()
            self.diag.set_value('output', f'hold ({reason})')
            return
        if self._lockstep and self._active and command_seq == self._written_seq:
            return  # written once already: the servos hold it until the next command
        self._written_seq = command_seq
        self._write_goal(command)

    def _note_timeout(self, command_wall_s: float | None) -> None:
        """Record newest command -> safe state (wall clock): set when the safe-state write
        has left."""
        if command_wall_s is None:
            return
        self._timeout_command_s = command_wall_s

    def _write_goal(self, command: np.ndarray | None) -> None:
        client = self.client
        if self._holding:
            self._leave_hold()
        assert command is not None
        if self.mode is ControlMode.TORQUE:
            error = client.write_goal_torque(command)
        else:
            error = client.write_goal_position(command)
        if error:
            self.diag.error(f'write: {error}')
            return
        if not self._torque_on:
            try:
                client.set_torque(True)
                self._torque_on = True
                self.diag.set_value('torque', 'on')
            except BusError as failure:
                self.diag.error(str(failure))
                self._torque_off('torque on failed')
                return
        self._active = True
        if self.diag.values.get('output') != 'active':
            self.diag.set_value('output', 'active')

    def _set_output_off(self, why: str) -> None:
        if self._torque_on is not False or self._holding:
            self._torque_off(why)
        else:
            self._estop_received_s = None  # already off: nothing to measure
        self.diag.set_value('output', f'off ({why})')

    def _torque_off(self, why: str) -> None:
        """Torque off now (sync write + confirmed writes). Called with the lock held."""
        self._holding = False
        self._active = False
        if not self._connected:
            return
        problem = self.client.torque_off_now()
        self._record_torque_off()
        if problem:
            self._torque_on = None
            self.diag.error(f'torque off ({why}): {problem}')
            self.get_logger().warning(f'torque off ({why}) not confirmed: {problem}; retrying')
            self.diag.set_value('torque', 'unknown')
            return
        self._torque_on = False
        self.diag.set_value('torque', 'off')
        received = self._estop_received_s
        if received is not None and self.output.estop:
            self._estop_received_s = None
            self.estop_confirmed_s = time.monotonic() - received
            self.diag.set_value('estop_confirmed_ms', f'{1e3 * self.estop_confirmed_s:.2f}')

    def _record_torque_off(self) -> None:
        """Turn the torque-off Sync Write's send time into the measured safety figures."""
        sent = self.client.last_torque_off_sent_s
        if sent is None:
            return
        received = self._estop_received_s
        if received is not None and self.output.estop and self._estop_unsent:
            self._estop_unsent = False  # the first Sync Write after the e-stop counts
            self.estop_latency_s = sent - received
            self.diag.set_value('estop_latency_ms', f'{1e3 * self.estop_latency_s:.2f}')
        command_s = self._timeout_command_s
        if command_s is not None:
            self._timeout_command_s = None
            self.timeout_latency_s = sent - command_s
            self.diag.set_value('timeout_latency_ms', f'{1e3 * self.timeout_latency_s:.1f}')

    def _enter_hold(self) -> None:
        if self._holding or self._last_reading is None:
            if self._last_reading is None:
                self._torque_off('hold without a reading')
            return
        hold = self._last_reading.position_rad
        try:
            if self.mode is ControlMode.TORQUE:
                self.client.configure_mode(ControlMode.POSITION)  # torque off inside
                self._torque_on = False
            error = self.client.write_goal_position(np.clip(hold, -np.pi, np.pi - 2e-3))
            if error:
                raise BusError(error)
            command_s = self._timeout_command_s
            if command_s is not None:  # the hold goal has left: the safe state is commanded
                self._timeout_command_s = None
                self.timeout_latency_s = time.monotonic() - command_s
                self.diag.set_value('timeout_latency_ms', f'{1e3 * self.timeout_latency_s:.1f}')
            self.client.set_torque(True)
            self._torque_on = True
            self._holding = True
        except BusError as failure:
            self.diag.error(f'hold: {failure}')
            self._torque_off('hold failed')

    def _leave_hold(self) -> None:
        if self.mode is ControlMode.TORQUE:
            try:
                self.client.configure_mode(ControlMode.TORQUE)  # torque off inside
                self._torque_on = False
            except BusError as failure:
                self.diag.error(f'leave hold: {failure}')
                self._torque_on = None
        self._holding = False

    def _note_hardware_errors(self, errors: dict[int, int], received_s: float) -> None:
        """An alarm in a status (of a read requested at ``received_s``): torque off on every
        servo in this same cycle, fault latched."""
        new = {i: b for i, b in errors.items() if b and self._fault.get(i) != b}
        for dxl_id, bits in errors.items():
            self.diag.set_value(f'hardware_error_{dxl_id}', f'0x{bits:02x}')
        if not new:
            return
        self._fault.update(new)
        self.output.set_fault()
        self._torque_off('hardware error')
        sent = self.client.last_torque_off_sent_s
        if sent is not None and sent >= received_s:
            self.fault_latency_s = sent - received_s
            self.diag.set_value('fault_latency_ms', f'{1e3 * self.fault_latency_s:.2f}')
        self.diag.count('hardware_faults')
        text = '; '.join(
            f'servo {i}: '
            + (', '.join(describe_hardware_error(self.client.protocol, b)) or f'0x{b:02x}')
            for i, b in new.items()
        )
        self.diag.error(f'hardware error: {text}')
        self.diag.set_value('fault_latched', 'true')
        self.diag.set_value('output', 'off (fault latched)')
        self.get_logger().error(f'hardware error, torque off, fault latched: {text}')

    def _publish(self, reading: ServoReading) -> None:
        message = self._state_message
        set_stamp(self._state_stamp, self._ros_clock.now().nanoseconds)
        message.position = reading.position_rad
        message.velocity = reading.velocity_rad_s
        message.effort = reading.effort_nm
        try:
            self.pub_states.publish(message)
        except Exception:  # context shut down (SIGINT): shutdown() takes over
            return
        self.diag.tick('joint_states')

    # ------------------------------------------------------------------ status
    def _update_status(self) -> None:
        if self.lifecycle_state == 'unconfigured':
            return  # the transition set the status; nothing is connected
        if self._fault:
            level, message = ERROR, 'hardware fault latched (torque off): call ~/reset_fault'
        elif not self._connected:
            level, message = ERROR, f'servo bus disconnected: {self.diag.last_error}'
        elif self.budget.consecutive_failures:
            level, message = WARN, 'bus read errors (within tolerance)'
        elif self.output.estop:
            level, message = WARN, 'e-stop: torque off'
        elif self.lifecycle_state == 'inactive':
            level, message = WARN, 'inactive (lifecycle): servos read, torque off'
        elif not self.output.enabled:
            level, message = WARN, 'torque disabled: call ~/enable_torque'
        elif self.client.latency.value_ms is not None and self.client.latency.value_ms > 1:
            level, message = WARN, f'latency timer {self.client.latency.value_ms} ms (want 1)'
        elif self._slow_return_delay:
            level, message = WARN, f'Return Delay Time not 0: {self._slow_return_delay}'
        else:
            level, message = OK, str(self.diag.values.get('output', ''))
        values = self.diag.values
        key = (
            level,
            message.split(':')[0],
            values.get('output', ''),
            values.get('torque', ''),
            values.get('connection', ''),
        )
        self.diag.set_status(level, message)
        if key != self._status_key:
            self._status_key = key
            self.diag.publish()

    # ------------------------------------------------------------------ callbacks
    def _on_command(self, message: JointState) -> None:
        # A command not newer than the one held (a duplicate, or one overtaken in delivery) is
        # dropped unparsed: written, it would step the goal back, and it must not keep the
        # command timeout from firing (contiro_ros_common.ordering).
        if not self._command_order.offer(stamp_to_s(message.header.stamp)):
            self.diag.count('commands_not_newer')
            return
        try:
            values = self._validate(message)
        except (MessageError, ValueError) as error:
            self.diag.count('commands_rejected')
            self.diag.error(f'/servo/command rejected: {error}')
            return
        with self._command_lock:  # never the bus lock: that one is held over bus I/O
            self._command = values
            self._command_time_s = self._command_clock()
            self._command_wall_s = time.monotonic()
            self._command_seq += 1
        self.diag.count('commands')
        if self._lockstep:
            self._wake.set()

    def _validate(self, message: JointState) -> np.ndarray:
        position, _velocity, effort = read_joint_state(message, SERVO_JOINTS)
        if self.mode is ControlMode.TORQUE:
            if effort is None:
                raise MessageError('torque mode needs effort [N m]')
            over = np.abs(effort) > self.torque_limit_nm
            if np.any(over):
                raise MessageError(
                    f'effort {effort.tolist()} exceeds rig.servo_torque_limit_nm '
                    f'{self.torque_limit_nm}'
                )
            return effort
        if position is None:
            raise MessageError('position mode needs position [rad]')
        self.client.position_to_raw(position)  # ValueError outside the encoder range
        return position

    def _on_estop(self, message: Bool) -> None:
        """/estop true: disarm and turn the torque off here if the bus is free, else the bus
        thread does it, woken at once, after the transaction it is in (the callback never
        waits for the bus). /estop false only clears the e-stop: ~/enable_torque re-arms."""
        engaged = bool(message.data)
        if engaged:
            if not self.output.estop:
                self._estop_received_s = time.monotonic()
                self._estop_unsent = True
                self.diag.count('estops')
            self.output.set_estop(True)
            if self._lock.acquire(blocking=False):
                # The bus is free: the torque-off Sync Write goes out from here (no reply to
                # wait for); the bus thread, woken below, confirms it servo by servo.
                try:
                    if self._connected and not self.client.torque_off_broadcast():
                        self._torque_on = None  # sent, not yet confirmed
                        self._holding = False
                        self._active = False
                        self._record_torque_off()
                finally:
                    self._lock.release()
        else:
            self.output.set_estop(False)
        self.diag.set_value('estop', str(engaged).lower())
        self.diag.set_value('enabled', str(self.output.enabled).lower())
        self._wake.set()

    def _on_enable_torque(
        self, request: SetBool.Request, response: SetBool.Response
    ) -> SetBool.Response:
        with self._lock:
            if request.data and self.lifecycle_state != 'active':
                response.success = False
                response.message = f'{self.lifecycle_state}: activate the node first (lifecycle)'
                return response
            if request.data:
                problem = self.output.set_enabled(True)
                response.success = not problem
                response.message = (
                    problem or 'enabled: torque on with the next command received from now on'
                )
            else:
                self.output.set_enabled(False)
                self._torque_off('disabled')
                self.diag.set_value('output', 'off (disabled)')
                response.success = self._torque_on is False or not self._connected
                response.message = 'torque off' if response.success else self.diag.last_error
            self.diag.set_value('enabled', str(self.output.enabled).lower())
        self._update_status()
        return response

    def _on_reboot(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if not self._connected:
                response.success, response.message = False, 'bus not connected'
                return response
            try:
                self._torque_off('reboot')
                self.client.reboot()
                self.client.restore_after_reboot()
                errors = self.client.read_hardware_errors()
            except BusError as error:
                self.diag.error(f'reboot: {error}')
                response.success, response.message = False, str(error)
                return response
            self._torque_on = False
            self.output.refresh()
            for dxl_id, bits in errors.items():
                self.diag.set_value(f'hardware_error_{dxl_id}', f'0x{bits:02x}')
            response.success = True
            response.message = self.client.reboot_description
            if self._fault:
                response.message += '; fault still latched: call ~/reset_fault'
        return response

    def _on_reset_fault(
        self, _request: Trigger.Request, response: Trigger.Response
    ) -> Trigger.Response:
        with self._lock:
            if not self._connected:
                response.success, response.message = False, 'bus not connected'
                return response
            try:
                # An overheated servo is not rebooted while it is still hot: the alarm's
                # cause persists (a 2.0 reboot would clear the bits until the next check).
                hot = {
                    i: (t, limit)
                    for i, (t, limit) in self.client.read_temperatures().items()
                    if t >= limit
                }
                if hot:
                    text = ', '.join(
                        f'servo {i} at {t} degC (limit {lim})' for i, (t, lim) in hot.items()
                    )
                    response.success = False
                    response.message = f'overheating persists: {text}; fault stays latched'
                    return response
                errors = self.client.read_hardware_errors()
                alarmed = [i for i, b in errors.items() if b] or list(self._fault)
                if alarmed:
                    self._torque_off('reset fault')
                    self.client.recover(alarmed)
                    self.client.restore_after_reboot()
                    self._torque_on = False
                    errors = self.client.read_hardware_errors()
            except BusError as error:
                self.diag.error(f'reset fault: {error}')
                response.success, response.message = False, str(error)
                return response
            for dxl_id, bits in errors.items():
                self.diag.set_value(f'hardware_error_{dxl_id}', f'0x{bits:02x}')
            still = {i: b for i, b in errors.items() if b}
            if still:
                response.success = False
                response.message = f'hardware error persists: {still}; fault stays latched'
                return response
            self._fault.clear()
            self.output.clear_fault()  # only commands received from now on count
            self.diag.set_value('fault_latched', 'false')
            response.success = True
            response.message = 'fault cleared' + (
                f' (recovered servos {alarmed})' if alarmed else ''
            )
        self.get_logger().info(response.message)
        self._update_status()
        return response

    # ------------------------------------------------------------------ shutdown
    def shutdown(self) -> None:
        """Called on SIGINT/SIGTERM once the executor stopped: safe state through the SDK."""
        self._stop_bus()

    def _stop_bus(self) -> None:
        """Stop the bus thread, then ``safe_state`` through the SDK, and close the bus."""
        self._stop.set()
        self._wake.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        with self._lock:
            if self._connected:
                if self.output.safe_state == 'hold' and self._torque_on:
                    if not self._holding:
                        self._enter_hold()
                    outcome = 'holding' if self._holding else f'hold failed: {self.diag.last_error}'
                else:
                    problem = self.client.torque_off_now()
                    outcome = f'torque off failed: {problem}' if problem else 'torque off'
                print(f'[dynamixel_bridge] shutdown: {outcome}', flush=True)
            self.client.close()
            self._connected = False
            self._active = False
            self._publish_output_state()  # if the context still allows it


main = main_for(DynamixelBridgeNode)
