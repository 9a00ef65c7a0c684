"""dynamixel_bridge: the 4 MX-64 servos <-> /servo/command and /servo/joint_states.

Thin node over :mod:`contiro_drivers.dynamixel_bus_client` (everything on the bus goes through
dynamixel_sdk there). A dedicated bus thread runs the control cycle at ``cycle_rate_hz``; per
cycle it makes one Sync Write of the goals (only while the output is active) and one read of all
present values (2.0 Sync Read / 1.0 Bulk Read), and publishes /servo/joint_states (shaft rad,
rad/s, N*m; SENSOR_QOS) only from a read that succeeded: never stale or partial data.

Output rules (evaluated every cycle, in this order):

1. /estop true, ~/enable_torque false, or a latched hardware fault: torque off (at once, also
   from the /estop and service callbacks).
2. No valid command received since the last safety event, or the newest is older than
   ``command_timeout_s``: the safe state. ``torque_off``: torque off. ``hold``: servos that
   are on hold the present shaft angle (position control; in torque mode the servos are switched
   to position mode and back when commands resume); servos that are off stay off.
3. Otherwise: write the goal (torque mode: effort N*m -> goal current / goal torque through the
   torque constant; position mode: rad -> goal position), then torque on if it was off.

Commands (/servo/command, sensor_msgs/JointState servo_0..3) with unknown or missing joints,
non-finite values, no effort (torque mode) / position (position mode), |effort| above
``rig.servo_torque_limit_nm`` or a position outside the encoder range are rejected, counted
(``commands_rejected``) and never written. A hardware alarm (overload, overheating, input
voltage, ...) turns torque off and latches a fault (ERROR on /diagnostics) until ~/reset_fault
(which reboots 2.0 servos with an alarm / restores the 1.0 Torque Limit, then checks). Bus read
failures are tolerated for ``bus_error_tolerance_s`` (nothing is published meanwhile; single-servo
set-up and torque transactions are retried twice on a timeout); then the
port is closed and reopened every ``reconnect_period_s`` until the servos answer again (no
restart; while the port is gone the servos keep their last goal: the 2.0 Bus Watchdog(98) is
not used). On SIGINT/SIGTERM ``shutdown()`` applies ``safe_state`` through the SDK directly
(torque off by default).

Services: ~/enable_torque (std_srvs/SetBool), ~/reboot (std_srvs/Trigger, all servos; 2.0
REBOOT, 1.0 Torque Limit recovery), ~/reset_fault (std_srvs/Trigger).
/diagnostics (1 Hz, and at once on a status change): cycle rate, read/write errors, rejected
commands, latency timer, return delay times, hardware error bits, latched fault, reconnects,
last error.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from contiro_drivers import dynamixel_units as du
from contiro_drivers.dynamixel_bus_client import (
    BusError,
    BusSetupError,
    ControlMode,
    DynamixelBusClient,
    ErrorBudget,
    ServoReading,
    describe_hardware_error,
)
from contiro_drivers.ros_serial_driver import set_stamp
from contiro_ros_common.conversions import SERVO_JOINTS, MessageError, joint_state, read_joint_state
from contiro_ros_common.diagnostics import ERROR, OK, WARN, DiagnosticsReporter, RateMeter
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.params import (
    ParamSpec,
    add_validation,
    declare_parameters,
    declare_rig_parameters,
)
from contiro_ros_common.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS

PARAMS = (
    ParamSpec('port', '/dev/ttyUSB0', 'serial device of the servo bus', read_only=True),
    ParamSpec('baud', 1000000, 'bus baud rate (a dynamixel_sdk rate)', 9600, 4000000, True),
    ParamSpec(
        'protocol',
        2,
        '1 = MX-64 Protocol 1.0 firmware (model 310), 2 = 2.0 firmware (model 311)',
        1,
        2,
        read_only=True,
    ),
    ParamSpec(
        'mode', 'torque', 'what /servo/command sets', read_only=True, choices=('torque', 'position')
    ),
    ParamSpec('cycle_rate_hz', 200.0, 'bus cycle rate [Hz]', 100.0, 500.0, read_only=True),
    ParamSpec(
        'command_timeout_s', 0.1, 'no valid command for this long -> safe state [s]', 0.005, 10.0
    ),
    ParamSpec(
        'safe_state',
        'torque_off',
        'safe state on command timeout and shutdown',
        choices=('torque_off', 'hold'),
    ),
    ParamSpec(
        'bus_error_tolerance_s',
        0.2,
        'read failures tolerated this long, then reconnect [s]',
        0.0,
        10.0,
    ),
    ParamSpec('reconnect_period_s', 0.25, 'reopen attempts while disconnected [s]', 0.02, 10.0),
    ParamSpec('enable_on_start', True, 'operator enable at start (torque waits for a command)'),
    ParamSpec(
        'torque_constant_nm_per_a',
        du.TORQUE_CONSTANT_NM_PER_A,
        'output torque per motor current [N m/A] (derived 6.0 N m / 4.1 A)',
        0.1,
        10.0,
        read_only=True,
    ),
    ParamSpec(
        'latency_timer_ms',
        -1.0,
        'packet-timeout latency [ms]; < 0: the ttyUSB latency_timer, else the SDK 16 ms',
        -1.0,
        255.0,
        read_only=True,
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
)


class DynamixelBridgeNode(Node):
    """The servo bus driver (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('dynamixel_bridge')
        self.rig = declare_rig_parameters(self)
        p = declare_parameters(self, PARAMS)
        add_validation(self, PARAMS)
        self.add_post_set_parameters_callback(self._on_params_set)
        self.mode = ControlMode(p['mode'])
        self.period_s = 1.0 / float(p['cycle_rate_hz'])
        self.command_timeout_s = float(p['command_timeout_s'])
        self.safe_state = str(p['safe_state'])
        self.reconnect_period_s = float(p['reconnect_period_s'])
        self.torque_limit_nm = float(self.rig.servo_torque_limit_nm)
        ids = tuple(int(i) for i in self.rig.servo_ids)
        if len(ids) != len(SERVO_JOINTS):
            raise StartupError(f'rig.servo_ids must list {len(SERVO_JOINTS)} ids, got {ids}')
        latency = float(p['latency_timer_ms'])
        self.client = DynamixelBusClient(
            str(p['port']),
            int(p['baud']),
            int(p['protocol']),
            ids,
            torque_constant_nm_per_a=float(p['torque_constant_nm_per_a']),
            torque_limit_nm=self.torque_limit_nm,
            latency_timer_ms=None if latency < 0.0 else latency,
        )
        self.budget = ErrorBudget(float(p['bus_error_tolerance_s']))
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
        self._enabled = bool(p['enable_on_start'])
        self._estop = False
        self._fault: dict[int, int] = {}
        self._fresh_after_s = time.monotonic()
        self._command: np.ndarray | None = None
        self._command_time_s = -1.0
        self._last_reading: ServoReading | None = None
        self._slow_return_delay: dict[int, int] = {}
        self._status_key: tuple[object, ...] = ()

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
            ('safe_state', self.safe_state),
            ('connection', 'connecting'),
            ('output', 'off'),
            ('torque', 'unknown'),
            ('latency_timer', 'not checked'),
            ('return_delay_time', 'not checked'),
            ('models', 'not checked'),
            ('fault_latched', 'false'),
            ('estop', 'false'),
            ('enabled', str(self._enabled).lower()),
        ):
            self.diag.set_value(key, value)
        for dxl_id in ids:
            self.diag.set_value(f'hardware_error_{dxl_id}', '0x00')

        self.pub_states = self.create_publisher(JointState, '/servo/joint_states', SENSOR_QOS)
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

        with self._lock:
            try:
                self._connect()
            except BusSetupError as error:
                self.client.close()
                raise StartupError(str(error)) from None
            except BusError as error:
                self._disconnected(f'start-up: {error}')
        self._update_status()
        self._thread = threading.Thread(target=self._run, name='dynamixel-bus', daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ parameters
    def _on_params_set(self, parameters: list) -> None:  # type: ignore[type-arg]
        for parameter in parameters:
            if parameter.name == 'command_timeout_s':
                self.command_timeout_s = float(parameter.value)
            elif parameter.name == 'safe_state':
                self.safe_state = str(parameter.value)
                self.diag.set_value('safe_state', self.safe_state)
            elif parameter.name == 'bus_error_tolerance_s':
                self.budget.tolerance_s = float(parameter.value)
            elif parameter.name == 'reconnect_period_s':
                self.reconnect_period_s = float(parameter.value)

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
        self._fresh_after_s = time.monotonic()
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
        self._note_hardware_errors(errors)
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
        self._torque_on = None
        self._holding = False
        self._last_reading = None
        self._next_reconnect_s = time.monotonic() + self.reconnect_period_s
        self.diag.error(reason)
        self.diag.set_value('connection', 'disconnected')
        self.diag.set_value('torque', 'unknown')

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
            early = self._wake.wait(max(next_s - now, 0.0))
            if early:
                self._wake.clear()

    def _cycle(self) -> None:
        now = time.monotonic()
        if not self._connected:
            self._try_reconnect(now)
            if not self._connected:
                return
        self._apply_output(now)
        if not self._connected:
            return
        result = self.client.read_present()
        self.diag.counters['read_errors'] = self.client.read_errors
        self.diag.counters['write_errors'] = self.client.write_errors
        self.diag.counters['retries'] = self.client.retried
        if result.hardware_errors:
            self._note_hardware_errors(result.hardware_errors)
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
        client = self.client
        blocked = self._blocked_reason()
        if blocked:
            self._set_output_off(blocked)
            return
        with self._command_lock:
            command, command_time_s = self._command, self._command_time_s
        fresh = (
            command is not None
            and command_time_s >= self._fresh_after_s
            and now - command_time_s <= self.command_timeout_s
        )
        if not fresh:
            reason = 'no command' if command_time_s < self._fresh_after_s else 'timeout'
            if self.safe_state == 'hold' and self._torque_on:
                self._enter_hold()
                self.diag.set_value('output', f'hold ({reason})')
            else:
                self._set_output_off(f'safe ({reason})')
            return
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
        if self.diag.values.get('output') != 'active':
            self.diag.set_value('output', 'active')

    def _blocked_reason(self) -> str:
        if self._fault:
            return 'fault latched'
        if self._estop:
            return 'estop'
        if not self._enabled:
            return 'disabled'
        return ''

    def _set_output_off(self, why: str) -> None:
        if self._torque_on is not False or self._holding:
            self._torque_off(why)
        self.diag.set_value('output', f'off ({why})')

    def _torque_off(self, why: str) -> None:
        """Torque off now (sync write + confirmed writes). Called with the lock held."""
        self._holding = False
        if not self._connected:
            return
        problem = self.client.torque_off_now()
        if problem:
            self._torque_on = None
            self.diag.error(f'torque off ({why}): {problem}')
            self.get_logger().warning(f'torque off ({why}) not confirmed: {problem}; retrying')
            self.diag.set_value('torque', 'unknown')
            return
        self._torque_on = False
        self.diag.set_value('torque', 'off')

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

    def _note_hardware_errors(self, errors: dict[int, int]) -> None:
        new = {i: b for i, b in errors.items() if b and self._fault.get(i) != b}
        for dxl_id, bits in errors.items():
            self.diag.set_value(f'hardware_error_{dxl_id}', f'0x{bits:02x}')
        if not new:
            return
        self._fault.update(new)
        self.diag.count('hardware_faults')
        text = '; '.join(
            f'servo {i}: '
            + (', '.join(describe_hardware_error(self.client.protocol, b)) or f'0x{b:02x}')
            for i, b in new.items()
        )
        self.diag.error(f'hardware error: {text}')
        self.diag.set_value('fault_latched', 'true')
        self.get_logger().error(f'hardware error, torque off, fault latched: {text}')
        self._torque_off('hardware error')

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
        if self._fault:
            level, message = ERROR, 'hardware fault latched (torque off): call ~/reset_fault'
        elif not self._connected:
            level, message = ERROR, f'servo bus disconnected: {self.diag.last_error}'
        elif self.budget.consecutive_failures:
            level, message = WARN, 'bus read errors (within tolerance)'
        elif self._estop:
            level, message = WARN, 'e-stop: torque off'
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
        try:
            values = self._validate(message)
        except (MessageError, ValueError) as error:
            self.diag.count('commands_rejected')
            self.diag.error(f'/servo/command rejected: {error}')
            return
        with self._command_lock:  # never the bus lock: that one is held over bus I/O
            self._command = values
            self._command_time_s = time.monotonic()
        self.diag.count('commands')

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
        """Flags only: the bus thread, woken at once, turns the torque off (at most the rest
        of a running cycle later, as when this callback waited for the bus lock), so the
        executor never waits for the bus."""
        engaged = bool(message.data)
        if engaged:
            self._estop = True
            self.diag.count('estops')
        elif self._estop:
            self._fresh_after_s = time.monotonic()  # only commands after the release
            self._estop = False
        self.diag.set_value('estop', str(engaged).lower())
        self._wake.set()

    def _on_enable_torque(
        self, request: SetBool.Request, response: SetBool.Response
    ) -> SetBool.Response:
        with self._lock:
            if request.data:
                self._enabled = True
                self._fresh_after_s = time.monotonic()
                response.success = not self._fault and not self._estop
                response.message = (
                    'enabled: torque on with the next command'
                    if response.success
                    else 'enabled, but blocked: ' + self._blocked_reason()
                )
            else:
                self._enabled = False
                self._torque_off('disabled')
                response.success = self._torque_on is False or not self._connected
                response.message = 'torque off' if response.success else self.diag.last_error
            self.diag.set_value('enabled', str(self._enabled).lower())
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
            self._fresh_after_s = time.monotonic()
            for dxl_id, bits in errors.items():
                self.diag.set_value(f'hardware_error_{dxl_id}', f'0x{bits:02x}')
            response.success = True
            response.message = (
                'rebooted all servos'
                if self.client.protocol == 2
                else 'Protocol 1.0 has no reboot: Torque Limit restored on all servos'
            )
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
                response.message = f'hardware error persists: {still}'
                return response
            self._fault.clear()
            self._fresh_after_s = time.monotonic()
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
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        with self._lock:
            if self._connected:
                if self.safe_state == 'hold' and self._torque_on:
                    if not self._holding:
                        self._enter_hold()
                    outcome = 'holding' if self._holding else f'hold failed: {self.diag.last_error}'
                else:
                    problem = self.client.torque_off_now()
                    outcome = f'torque off failed: {problem}' if problem else 'torque off'
                print(f'[dynamixel_bridge] shutdown: {outcome}', flush=True)
            self.client.close()
            self._connected = False


main = main_for(DynamixelBridgeNode)
