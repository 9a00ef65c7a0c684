"""mock_hardware_node: the simulated rig, standing in for the robot.

interface=serial: the four devices appear as pseudo-terminals under ``device_dir``
(dynamixel, gy95t, sonar, encoders) and the real drivers talk to them.
interface=topics: no serial layer; the node publishes the driver topics itself and takes
/servo/command directly (fast tests).
Always: ground truth under /mock/..., a noisy "camera" position per obstacle on
/camera/obstacles (the paper's USB camera; TransformStamped, world -> obstacle id), fault
commands on /mock/fault (std_msgs/String, see MockRig.apply_fault), optional /clock for sim
time.

Measurement hooks for the safety tests (both reliable, transient-local, so a late subscriber
still gets the history; stamps are this node's ROS clock, i.e. system time unless the node
itself runs on sim time, comparable with other processes' stamps on the same machine):

- /mock/fault_events (diagnostic_msgs/DiagnosticArray, depth 100): one message per fault
  command received, applied or refused. ``header.stamp``: when the fault took effect (read
  inside MockRig.apply_fault, right after the change). ``status[0]``: name ``mock_fault``,
  hardware_id ``mock_rig``, level OK (applied) or ERROR (refused), message = the command,
  values = what was done (e.g. ``device``, ``plugged``; ``error`` when refused).
- /mock/servo_torque_enable (sensor_msgs/JointState, depth 100; serial interface only): names
  servo_0..servo_3 (bus index order = rig.servo_ids), ``position[i]`` = the servo's Torque
  Enable register (1.0 / 0.0), ``velocity[i]`` = 1.0 if the motor really drives (register on,
  no alarm shutdown, 1.0 Torque Limit > 0), ``effort[i]`` = its hardware error bits (2.0
  Hardware Error Status(70); 1.0 the alarm bits of its status byte: 0x04 overheating, 0x20
  overload on both). One message per change of any servo's state, in order, stamped when the
  emulated servo applied it (taken in the bus emulator's thread, not when this node publishes),
  ``header.frame_id`` = the servo that changed; and the current state at 10 Hz, stamped with
  the last change, ``frame_id`` empty.

Parameters: truth_rate_hz, camera_rate_hz and camera_noise_m are live; all others read-only;
device_dir is required (see docs/mock_hardware.md section 6).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TransformStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, Range
from std_msgs.msg import Bool, Float64, String

from contiro_mock_hardware.mock_rig import (
    SENSOR_DEVICES,
    FaultEvent,
    MockRig,
    ServoOutputs,
    scenario_from_params,
)
from contiro_mock_hardware.pacing import LockstepPacer, SimPacer
from contiro_mock_hardware.plant import GroundTruth, ServoMode
from contiro_ros_common import diagnostics as diag
from contiro_ros_common.conversions import (
    ARM_JOINTS,
    ENCODER_JOINTS,
    SERVO_JOINTS,
    MessageError,
    joint_state,
    obstacle_detection,
    read_joint_state,
    rotation_to_quaternion,
    s_to_stamp,
)
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.params import (
    ParamSpec,
    declare_node_parameters,
    declare_rig_parameters,
)
from contiro_ros_common.qos import SENSOR_QOS, STATE_QOS, qos_for_topic

# Live: applied at once by _apply_parameters; all others are read-only while the node runs.
PARAMS = (
    ParamSpec(
        'interface',
        'serial',
        'serial: emulated ports; topics: publish driver topics',
        choices=('serial', 'topics'),
    ),
    ParamSpec(
        'device_dir',
        '/tmp/contiro',
        'directory of the pty symlinks (serial interface; every graph sets it)',
        required=True,
    ),
    ParamSpec('dynamixel_model', 311, 'servo firmware: 310 (Protocol 1.0) or 311 (2.0)', 310, 311),
    ParamSpec('physics_step_s', 0.001, 'fixed plant integration step [s]', 1.0e-5, 0.002),
    ParamSpec('real_time_factor', 1.0, 'simulated seconds per wall second', 0.05, 10.0),
    ParamSpec(
        'max_catch_up_s',
        0.05,
        'most sim time one physics pass may advance; a later pass slows the sim clock [s]',
        0.002,
        0.1,
    ),
    ParamSpec(
        'slow_real_time_fraction',
        0.8,
        'warn when the measured real-time factor falls below this x real_time_factor',
        0.1,
        1.0,
    ),
    ParamSpec('publish_clock', False, 'publish /clock (run the graph on sim time)'),
    ParamSpec(
        'lockstep',
        False,
        'advance one control period per bridge write-then-read cycle (serial interface, '
        'publish_clock; see pacing.LockstepPacer)',
    ),
    ParamSpec('lockstep_period_s', 0.01, 'lockstep: sim time per host cycle [s]', 0.001, 0.1),
    ParamSpec(
        'lockstep_timeout_s',
        0.5,
        'lockstep: wall time without a host cycle before the sim clock steps anyway [s]',
        0.01,
        10.0,
    ),
    ParamSpec(
        'physics',
        'mujoco',
        'plant: mujoco (disk chain, the default) | cc (constant curvature)',
        choices=('mujoco', 'cc'),
    ),
    ParamSpec('flex_mode', True, 'cc plant: simulate the first flexible bending mode'),
    ParamSpec('seed', 0, 'random seed of noise, disturbances and line noise', 0, 2**31 - 1),
    ParamSpec('truth_rate_hz', 50.0, 'rate of /mock/* ground truth [Hz]', 1.0, 500.0, live=True),
    ParamSpec('sensor_rate_hz', 100.0, 'topic interface: IMU/encoder/servo rate [Hz]', 1.0, 500.0),
    ParamSpec('camera_rate_hz', 30.0, 'obstacle camera rate [Hz] (0: off)', 0.0, 120.0, live=True),
    ParamSpec(
        'camera_noise_m',
        0.002,
        'obstacle camera position noise (1 sigma) [m]',
        0.0,
        0.1,
        live=True,
    ),
    *(
        ParamSpec(
            f'line_baud.{name}',
            115200,
            f'baud of the {name} line: the rate the noise fault sends at (baud / 10 B/s)',
            1200,
            4_000_000,
        )
        for name in SENSOR_DEVICES
    ),
    ParamSpec('scenario.static_ids', ['static_0'], 'static obstacle ids'),
    ParamSpec('scenario.static_kinds', ['cylinder'], 'cylinder | sphere per static obstacle'),
    ParamSpec(
        'scenario.static_positions_m',
        [0.26, 0.0, 0.0],
        'x y z per static obstacle (cylinder: axis x y) [m]',
    ),
    ParamSpec('scenario.static_diameters_m', [0.05], 'diameter per static obstacle [m]'),
    ParamSpec('scenario.slider_ids', ['slider_0'], 'dynamic obstacle ids'),
    ParamSpec(
        'scenario.slider_values',
        [0.1, 0.0, 0.55, 0.0, 1.0, 0.0, -0.25, 0.25, 0.1, -0.25, 0.0],
        'per slider: origin xyz, axis xyz, s_min, s_max, speed, start (nan=mid), t0',
    ),
    ParamSpec(
        'scenario.slider_profiles',
        ['back_and_forth'],
        'constant | back_and_forth | stop_and_go per slider',
    ),
    ParamSpec('scenario.initial_u', [0.0, 0.0], 'initial bending vector [rad]'),
)

# Event logs: a late subscriber (a test attaching after a fault) still gets the history.
SERVO_OUTPUT_PERIOD_S = 0.1  # /mock/servo_torque_enable also at 10 Hz


_PACING_LOG_PERIOD_S = 10.0  # at most one pacing log line of each kind per this
_MAX_SLEEP_S = 0.02  # longest physics-thread sleep (stop latency) [s]


class MockHardwareNode(Node):
    def __init__(self, **kwargs: object) -> None:
        super().__init__('mock_hardware', **kwargs)  # kwargs: in-process tests (context, args)
        self.rig = declare_rig_parameters(self)
        p = declare_node_parameters(self, PARAMS, apply=self._apply_parameters)
        self.params = p
        try:
            scenario = scenario_from_params(p)
        except ValueError as error:
            raise StartupError(f'parameter scenario.*: {error}') from None
        self.serial = p['interface'] == 'serial'
        if p['lockstep'] and not (self.serial and p['publish_clock']):
            raise StartupError(
                'parameter lockstep: needs interface serial (the bus cycle it waits for) and '
                'publish_clock true (the clock it steps)'
            )
        clock = self.get_clock()
        self.mock = MockRig(
            self.rig,
            scenario,
            serial=self.serial,
            device_dir=p['device_dir'],
            dynamixel_model=p['dynamixel_model'],
            physics_step_s=p['physics_step_s'],
            flex_mode=p['flex_mode'],
            physics=p['physics'],
            seed=p['seed'],
            event_clock_ns=lambda: clock.now().nanoseconds,
            line_baud={name: p[f'line_baud.{name}'] for name in SENSOR_DEVICES},
        )
        self._camera_noise_m = p['camera_noise_m']
        self._rng = np.random.default_rng(p['seed'] + 100)
        self._rtf = p['real_time_factor']
        self._sim_time = p['publish_clock']
        self.diagnostics = diag.DiagnosticsReporter(self, hardware_id='mock_rig')
        self.diagnostics.set_value('interface', p['interface'])
        if self.serial:
            for name, device in self.mock.emulators.devices.items():  # type: ignore[union-attr]
                self.diagnostics.set_value(f'port_{name}', device.link_path)

        # ground truth
        self.pub_tip = self.create_publisher(PoseStamped, '/mock/tip_pose', qos_for_topic(''))
        self.pub_arm = self.create_publisher(JointState, '/mock/arm_state', qos_for_topic(''))
        self.pub_obstacles = self.create_publisher(Odometry, '/mock/obstacles', STATE_QOS)
        self.pub_clearance = self.create_publisher(Float64, '/mock/min_clearance', 10)
        self.pub_contact = self.create_publisher(Bool, '/mock/contact', 10)
        self.pub_tensions = self.create_publisher(JointState, '/mock/cable_tensions', 10)
        self.pub_accel = self.create_publisher(Vector3Stamped, '/mock/tip_specific_force', 10)
        self.pub_camera = self.create_publisher(TransformStamped, '/camera/obstacles', STATE_QOS)
        self.pub_clock = self.create_publisher(Clock, '/clock', 10) if self._sim_time else None
        self.pub_fault_events = self.create_publisher(
            DiagnosticArray, '/mock/fault_events', qos_for_topic('/mock/fault_events')
        )
        self.create_subscription(String, '/mock/fault', self._on_fault, 10)
        self._make_truth_messages()
        self._truth_timer = self.create_timer(1.0 / p['truth_rate_hz'], self._publish_truth)
        self._camera_timer = (
            self.create_timer(1.0 / p['camera_rate_hz'], self._publish_camera)
            if p['camera_rate_hz'] > 0.0
            else None
        )
        if self.serial:
            self.pub_servo_outputs = self.create_publisher(
                JointState, '/mock/servo_torque_enable', qos_for_topic('/mock/servo_torque_enable')
            )
            # Published from a thread of its own, woken by the bus thread after each change (the
            # EventsExecutor has no guard conditions, and publishing in the bus thread would
            # delay the emulated servos' replies).
            self._outputs_wake = threading.Event()
            self.mock.on_output_change = self._outputs_wake.set

        if not self.serial:
            self.pub_imu = self.create_publisher(Imu, '/tip/imu', SENSOR_QOS)
            self.pub_range = self.create_publisher(Range, '/tip/range', SENSOR_QOS)
            self.pub_enc = self.create_publisher(JointState, '/encoders/joint_states', SENSOR_QOS)
            self.pub_servo = self.create_publisher(JointState, '/servo/joint_states', SENSOR_QOS)
            self.create_subscription(
                JointState, '/servo/command', self._on_command, qos_for_topic('/servo/command')
            )
            self.create_timer(1.0 / p['sensor_rate_hz'], self._publish_sensors)
            self.create_timer(self.rig.sonar_cycle_s, self._publish_range)

        self._stop = threading.Event()
        self._pacer = SimPacer(
            time.monotonic,
            real_time_factor=self._rtf,
            max_step_s=p['max_catch_up_s'],
            slow_below=p['slow_real_time_fraction'],
            recover_above=min(1.0, 0.5 * (1.0 + p['slow_real_time_fraction'])),
        )
        self._lockstep: LockstepPacer | None = None
        if p['lockstep']:
            self._lockstep = LockstepPacer(
                time.monotonic,
                self._pacer,
                period_s=p['lockstep_period_s'],
                timeout_s=p['lockstep_timeout_s'],
            )
            self.diagnostics.set_value('lockstep', 'waiting for the first bus cycle')
        self._physics = threading.Thread(
            target=self._run_physics if self._lockstep is None else self._run_lockstep,
            daemon=True,
        )
        self._physics.start()
        self._outputs_thread: threading.Thread | None = None
        if self.serial:
            self._outputs_thread = threading.Thread(
                target=self._run_servo_outputs, name='servo-outputs', daemon=True
            )
            self._outputs_thread.start()
        self.diagnostics.set_status(diag.OK, 'simulating')

    # ------------------------------------------------------------------ physics thread
    def _run_physics(self) -> None:
        """Advance the plant to the pacer's sim clock (wall time x real-time factor, at most
        ``max_catch_up_s`` per pass: a late pass slows the sim clock, see ``SimPacer``);
        emulators are served on the way. Sleeps until the next device I/O point is due on the
        sim clock (``MockRig.next_due_s``: servo sync, sensor frame, host poll; and the next
        /clock tick when publishing it), not every plant step: the plant catches up in one
        compiled call, and the frames are served at their sim time as before."""
        last_clock_s = -1.0
        pacer = self._pacer
        mock = self.mock
        stop = self._stop
        clock = Clock()
        sleep = time.sleep  # a plain sleep: Event.wait(timeout) costs a Condition per call
        while not stop.is_set():
            try:
                mock.advance_to(pacer.target())
            except Exception as error:  # report, keep the rig alive for the drivers
                if stop.is_set():
                    return  # ports closed under a last pass at shutdown
                self.diagnostics.error(f'physics: {error}')
                self.diagnostics.set_status(diag.ERROR, f'physics error: {error}')
                time.sleep(0.01)
            due_s = mock.next_due_s()
            # /clock at the plant's step (1 kHz), not on every pass of this loop
            if self.pub_clock is not None:
                if mock.plant.time_s >= last_clock_s + 1e-3:
                    last_clock_s = mock.plant.time_s
                    clock.clock = s_to_stamp(last_clock_s)
                    try:
                        self.pub_clock.publish(clock)
                    except Exception:
                        return  # the context is gone (shutdown)
                due_s = min(due_s, last_clock_s + 1e-3)
            # at most _MAX_SLEEP_S, so a stop is seen promptly
            sleep(min(_MAX_SLEEP_S, max(2e-4, pacer.wall_until(due_s))))

    def _run_lockstep(self) -> None:
        """Lockstep physics thread: one control period per bus cycle of the bridge (see
        ``LockstepPacer``: one period anyway after a wall timeout without one); free-running
        (as ``_run_physics``) until the first cycle and after two timeouts in a row.

        A locked step publishes /clock for its end *before* it advances the plant: the sensor
        frames of the step reach the drivers after their clocks read the step's end, so every
        sample is stamped with the end of the step it was taken in (as a real driver stamps
        on receipt: after the sample), not with the previous step's end on some runs and
        this one's on others, which made the stamps of two steps collide."""
        lockstep = self._lockstep
        assert lockstep is not None and self.mock.emulators is not None and self.pub_clock
        bus = self.mock.emulators.bus
        cycle = bus.host_cycle_event
        mock = self.mock
        stop = self._stop
        clock = Clock()
        published_s = -1.0
        while not stop.is_set():
            cycle.clear()  # before reading the count: a cycle after this wakes the wait
            target = lockstep.target(bus.host_cycles)
            if target is None:
                cycle.wait(min(_MAX_SLEEP_S, lockstep.wait_s()))
                continue
            locked = lockstep.locked
            if locked or target >= published_s + 1e-3:
                published_s = target
                clock.clock = s_to_stamp(target)
                try:
                    self.pub_clock.publish(clock)
                except Exception:
                    return  # the context is gone (shutdown)
            try:
                mock.advance_to(target)
            except Exception as error:
                if stop.is_set():
                    return
                self.diagnostics.error(f'physics: {error}')
                self.diagnostics.set_status(diag.ERROR, f'physics error: {error}')
                time.sleep(0.01)
            if not locked:
                due_s = min(mock.next_due_s(), published_s + 1e-3)
                time.sleep(min(_MAX_SLEEP_S, max(2e-4, self._pacer.wall_until(due_s))))

    def _report_pacing(self) -> None:
        """Real-time factor on /diagnostics; a log line when it falls below / recovers."""
        lockstep = self._lockstep
        if lockstep is not None:
            # the sim clock waits for the stack: a factor below 1 is not a fault here
            self.diagnostics.set_value(
                'real_time_factor', f'{lockstep.measured_real_time_factor:.3f}'
            )
            self.diagnostics.set_value(
                'lockstep', 'locked' if lockstep.locked else 'free-running (no bus cycle)'
            )
            self.diagnostics.set_value('lockstep_steps', str(lockstep.locked_steps))
            self.diagnostics.set_value('lockstep_timeouts', str(lockstep.timeouts))
            return
        pacer = self._pacer
        rtf = pacer.measured_real_time_factor
        self.diagnostics.set_value('real_time_factor', f'{rtf:.3f}')
        self.diagnostics.set_value('sim_time_dropped_s', f'{pacer.dropped_s:.3f}')
        if pacer.take_transition():
            if pacer.slow:
                message = (
                    f'real-time factor {rtf:.2f} < {pacer.slow_below:.2f} x '
                    f'{pacer.real_time_factor:g}: the sim clock runs slow (device frames stay '
                    f'due on it; {pacer.dropped_s:.2f} s of wall time not simulated so far)'
                )
                self.get_logger().warning(message, throttle_duration_sec=_PACING_LOG_PERIOD_S)
                self.diagnostics.set_status(diag.WARN, message)
            else:
                line = f'real-time factor back to {rtf:.2f}'
                self.get_logger().info(line, throttle_duration_sec=_PACING_LOG_PERIOD_S)
                self.diagnostics.set_status(diag.OK, 'simulating')

    def _stamp(self):  # type: ignore[no-untyped-def]
        if self._sim_time:
            return s_to_stamp(self.mock.plant.time_s)
        return self.get_clock().now().to_msg()

    # ------------------------------------------------------------------ ground truth
    def _make_truth_messages(self) -> None:
        """The /mock/* messages, built once and refilled per publish (no per-cycle churn)."""
        self._truth = GroundTruth()
        self._msg_tip = PoseStamped()
        self._msg_tip.header.frame_id = 'world'
        self._msg_arm = JointState(name=list(ARM_JOINTS), position=[0.0, 0.0], velocity=[0.0, 0.0])
        self._msg_tensions = JointState(
            name=['cable_0', 'cable_1', 'cable_2', 'cable_3'], effort=[0.0] * 4
        )
        self._msg_clearance = Float64()
        self._msg_contact = Bool()
        self._msg_accel = Vector3Stamped()
        self._msg_accel.header.frame_id = 'tip'
        self._msg_odom: dict[str, Odometry] = {}  # per obstacle id

    def _odometry(self, obstacle_id: str) -> Odometry:
        odom = self._msg_odom.get(obstacle_id)
        if odom is None:
            odom = Odometry()
            odom.header.frame_id = 'world'
            odom.child_frame_id = obstacle_id
            odom.pose.pose.orientation.w = 1.0
            self._msg_odom[obstacle_id] = odom
        return odom

    def _publish_truth(self) -> None:
        with self.mock.lock:
            truth = self.mock.plant.ground_truth_into(self._truth)
        stamp = self._stamp()
        tip = self._msg_tip
        tip.header.stamp = stamp
        p = truth.tip_position_m
        position = tip.pose.position
        position.x, position.y, position.z = float(p[0]), float(p[1]), float(p[2])
        q = truth.tip_quaternion_xyzw
        orientation = tip.pose.orientation
        orientation.x, orientation.y = float(q[0]), float(q[1])
        orientation.z, orientation.w = float(q[2]), float(q[3])
        self.pub_tip.publish(tip)
        arm = self._msg_arm
        arm.header.stamp = stamp
        arm.position[0], arm.position[1] = float(truth.u[0]), float(truth.u[1])
        arm.velocity[0], arm.velocity[1] = float(truth.du[0]), float(truth.du[1])
        self.pub_arm.publish(arm)
        for obstacle in truth.obstacles:
            odom = self._odometry(obstacle.obstacle_id)
            odom.header.stamp = stamp
            x, y, z = obstacle.position_m
            point = odom.pose.pose.position
            point.x, point.y, point.z = float(x), float(y), float(z)
            vx, vy, vz = obstacle.velocity_m_s
            linear = odom.twist.twist.linear
            linear.x, linear.y, linear.z = float(vx), float(vy), float(vz)
            self.pub_obstacles.publish(odom)
        self._msg_clearance.data = min(truth.min_clearance_m, 1.0e9)
        self.pub_clearance.publish(self._msg_clearance)
        self._msg_contact.data = truth.contact
        self.pub_contact.publish(self._msg_contact)
        tensions = self._msg_tensions
        tensions.header.stamp = stamp
        c = truth.cable_tension_n
        tensions.effort[0], tensions.effort[1] = float(c[0]), float(c[1])
        tensions.effort[2], tensions.effort[3] = float(c[2]), float(c[3])
        self.pub_tensions.publish(tensions)
        accel = self._msg_accel
        accel.header.stamp = stamp
        f = truth.imu_specific_force_m_s2
        accel.vector.x, accel.vector.y, accel.vector.z = float(f[0]), float(f[1]), float(f[2])
        self.pub_accel.publish(accel)
        self.diagnostics.set_value('sim_time_s', f'{truth.time_s:.3f}')
        self._report_pacing()
        self.diagnostics.set_value('min_clearance_m', f'{truth.min_clearance_m:.4f}')
        if truth.contact:
            self.diagnostics.count('contact_samples')

    def _publish_camera(self) -> None:
        if not self.mock.camera_enabled:
            return  # the 'camera off' fault
        with self.mock.lock:
            snapshots = self.mock.plant.obstacle_field.snapshots(self.mock.plant.time_s)
        noise = self._camera_noise_m
        stamp = self._stamp()
        for obstacle in snapshots:
            measured = obstacle.position_m + self._rng.normal(0.0, noise, 3)
            self.pub_camera.publish(obstacle_detection(stamp, obstacle.obstacle_id, measured))

    # ------------------------------------------------------------------ topic interface
    def _publish_sensors(self) -> None:
        with self.mock.lock:
            servos = self.mock.plant.servo_state
            specific, rate = self.mock.plant.imu_reading()
            _position, rotation = self.mock.plant.tip_pose()
            encoders = self.mock.encoder_angles_rad()
        stamp = self._stamp()
        self.pub_servo.publish(
            joint_state(
                SERVO_JOINTS,
                stamp,
                servos.angle_measured_rad,
                servos.velocity_rad_s,
                servos.torque_nm,
            )
        )
        resolution = 2.0 * math.pi / self.rig.encoder_counts_per_rev
        quantised = np.round(encoders / resolution) * resolution
        self.pub_enc.publish(joint_state(ENCODER_JOINTS, stamp, quantised))
        imu = Imu()
        imu.header.stamp = stamp
        imu.header.frame_id = 'tip_imu'
        accel_sigma = self.rig.imu_accel_accuracy_m_s2
        gyro_sigma = self.rig.imu_gyro_accuracy_rad_s
        a = specific + self._rng.normal(0.0, accel_sigma, 3)
        w = rate + self._rng.normal(0.0, gyro_sigma, 3)
        imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = (
            float(v) for v in a
        )
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = (
            float(v) for v in w
        )
        imu.orientation = rotation_to_quaternion(rotation)
        imu.linear_acceleration_covariance = list(np.diag([accel_sigma**2] * 3).ravel())
        imu.angular_velocity_covariance = list(np.diag([gyro_sigma**2] * 3).ravel())
        imu.orientation_covariance = list(np.diag([math.radians(0.5) ** 2] * 3).ravel())
        self.pub_imu.publish(imu)

    def _publish_range(self) -> None:
        with self.mock.lock:
            distance = self.mock.plant.sonar_range_m()
        message = Range()
        message.header.stamp = self._stamp()
        message.header.frame_id = 'tip_sonar'
        message.radiation_type = Range.ULTRASOUND
        message.field_of_view = float(self.rig.sonar_field_of_view_rad)
        message.min_range = float(self.rig.sonar_min_range_m)
        message.max_range = float(self.rig.sonar_max_range_m)
        message.variance = float(self.rig.sonar_accuracy_m**2)
        if distance is None or distance > self.rig.sonar_max_range_m:
            message.range = math.inf
        elif distance < self.rig.sonar_min_range_m:
            message.range = -math.inf
        else:
            message.range = float(distance + self._rng.normal(0.0, self.rig.sonar_accuracy_m))
        self.pub_range.publish(message)

    def _on_command(self, message: JointState) -> None:
        try:
            position, _velocity, effort = read_joint_state(message, SERVO_JOINTS)
        except MessageError as error:
            self.diagnostics.count('commands_rejected')
            self.diagnostics.error(f'/servo/command: {error}')
            return
        with self.mock.lock:
            for index in range(4):
                if effort is not None:
                    self.mock.plant.set_servo_command(index, ServoMode.TORQUE, float(effort[index]))
                elif position is not None:
                    self.mock.plant.set_servo_command(
                        index, ServoMode.POSITION, float(position[index])
                    )
                else:
                    self.mock.plant.set_servo_command(index, ServoMode.OFF)
        self.diagnostics.tick('commands')

    # ------------------------------------------------------------------ parameters
    def _apply_parameters(self, changed: dict[str, object]) -> None:
        """Live parameters (checked against their specs before this is called)."""
        if 'truth_rate_hz' in changed:
            self.destroy_timer(self._truth_timer)
            rate = float(changed['truth_rate_hz'])  # type: ignore[arg-type]
            self._truth_timer = self.create_timer(1.0 / rate, self._publish_truth)
        if 'camera_rate_hz' in changed:
            if self._camera_timer is not None:
                self.destroy_timer(self._camera_timer)
                self._camera_timer = None
            rate = float(changed['camera_rate_hz'])  # type: ignore[arg-type]
            if rate > 0.0:
                self._camera_timer = self.create_timer(1.0 / rate, self._publish_camera)
        if 'camera_noise_m' in changed:
            self._camera_noise_m = float(changed['camera_noise_m'])  # type: ignore[arg-type]
        for name, value in changed.items():
            self.params[name] = value
        self.get_logger().info(f'parameters applied: {changed}')

    # ------------------------------------------------------------------ faults, shutdown
    def _on_fault(self, message: String) -> None:
        event = self.mock.apply_fault(message.data)
        self.pub_fault_events.publish(fault_event_message(event))
        if not event.applied:
            self.get_logger().warning(f'fault command refused: {event.detail}')
            self.diagnostics.error(f'fault {message.data!r}: {event.detail}')
            return
        self.get_logger().info(f'fault: {event.detail}')
        self.diagnostics.count('faults_injected')

    def _run_servo_outputs(self) -> None:
        """/mock/servo_torque_enable: every change as soon as the bus thread reports it, in
        order, and the current state every SERVO_OUTPUT_PERIOD_S."""
        wake = self._outputs_wake
        next_periodic = time.monotonic()
        try:
            while not self._stop.is_set():
                for outputs in self.mock.take_output_changes():
                    self.pub_servo_outputs.publish(servo_outputs_message(outputs))
                now = time.monotonic()
                if now >= next_periodic:
                    outputs = self.mock.servo_outputs()
                    if outputs is not None:
                        self.pub_servo_outputs.publish(servo_outputs_message(outputs))
                    next_periodic = max(next_periodic + SERVO_OUTPUT_PERIOD_S, now)
                wake.wait(max(0.0, next_periodic - time.monotonic()))
                wake.clear()
        except Exception:
            if not self._stop.is_set():
                raise  # a real failure; at shutdown the context is simply gone

    def shutdown(self) -> None:
        self._stop.set()
        self._physics.join(timeout=2.0)
        if self._outputs_thread is not None:
            self._outputs_wake.set()
            self._outputs_thread.join(timeout=2.0)
        self.mock.close()


def ns_to_stamp(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def fault_event_message(event: FaultEvent) -> DiagnosticArray:
    """/mock/fault_events: one status named ``mock_fault`` per command."""
    status = DiagnosticStatus(
        level=DiagnosticStatus.OK if event.applied else DiagnosticStatus.ERROR,
        name='mock_fault',
        message=event.command,
        hardware_id='mock_rig',
        values=[KeyValue(key=key, value=value) for key, value in event.values],
    )
    message = DiagnosticArray(status=[status])
    message.header.stamp = ns_to_stamp(event.stamp_ns)
    return message


def servo_outputs_message(outputs: ServoOutputs) -> JointState:
    """/mock/servo_torque_enable: Torque Enable, effective output and alarm bits per servo."""
    message = JointState(
        name=list(SERVO_JOINTS),
        position=[float(state.torque_enable) for state in outputs.states],
        velocity=[1.0 if state.output_on else 0.0 for state in outputs.states],
        effort=[float(state.hardware_error) for state in outputs.states],
    )
    message.header.stamp = ns_to_stamp(outputs.stamp_ns)
    message.header.frame_id = '' if outputs.changed < 0 else SERVO_JOINTS[outputs.changed]
    return message


main = main_for(MockHardwareNode)
