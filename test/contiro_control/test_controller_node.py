"""controller_node with mock_hardware_node as real processes (topic interface).

The test relays the mock's ground truth /mock/arm_state to /arm/state (standing in for the
observer), publishes /planner/reference and watches /servo/command, /controller/debug,
/diagnostics and the truth. Mode codes on /controller/debug: 0 waiting, 1 active, 2 safe hold,
3 estop, 4 commands stopped (inputs lost).
"""

from __future__ import annotations

import math
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from contiro_control.command_limit import RESTART_GAP_S
from contiro_ros_common.conversions import stamp_to_s
from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'
MOCK_PARAMS = (CONFIG / 'rig.yaml', CONFIG / 'mock_hardware.yaml')
CONTROLLER_PARAMS = (CONFIG / 'rig.yaml', CONFIG / 'controller.yaml')

# Debug layout indices (controller_node.DEBUG_FIELDS).
MODE = 8
ERR_X, ERR_Y = 9, 10
MEAS_X = 15


# The relay runs as its own process (not in the probe's executor thread, which also records
# three 100 Hz topics and starved the relay on a loaded machine). /test/relay_enable (latched
# Bool) switches it, to simulate a dead state source; /test/stamp_age_s (latched Float64) makes
# the relayed samples' stamps that much older (a state that arrives late).
RELAY_CODE = """
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from contiro_ros_common.qos import LATCHED_QOS, qos_for_topic

rclpy.init()
node = Node('arm_state_relay')
state = {'on': True, 'age_ns': 0}
out = node.create_publisher(JointState, '/arm/state', qos_for_topic('/arm/state'))


def relay(m):
    if not state['on']:
        return
    if state['age_ns']:
        ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec - state['age_ns']
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    out.publish(m)


node.create_subscription(JointState, '/mock/arm_state', relay, 10)
node.create_subscription(
    Bool, '/test/relay_enable', lambda m: state.__setitem__('on', bool(m.data)), LATCHED_QOS
)
node.create_subscription(
    Float64,
    '/test/stamp_age_s',
    lambda m: state.__setitem__('age_ns', round(m.data * 1e9)),
    LATCHED_QOS,
)
try:
    rclpy.spin(node)
except BaseException:
    pass
"""


class Relay:
    """/mock/arm_state -> /arm/state (the observer's topic) in a child process; switchable."""

    def __init__(self, launcher, probe) -> None:  # type: ignore[no-untyped-def]
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Float64

        from contiro_ros_common.qos import LATCHED_QOS

        launcher.start('relay', '', command=[sys.executable, '-c', RELAY_CODE])
        self.switch = probe.publisher('/test/relay_enable', Bool, LATCHED_QOS)
        self.age = probe.publisher('/test/stamp_age_s', Float64, LATCHED_QOS)
        self.truth = probe.record('/mock/arm_state', JointState)
        self._bool = Bool
        self._float = Float64

    def set_stamp_age(self, age_s: float) -> None:
        """Relay the samples with stamps ``age_s`` older than the mock's."""
        self.age.publish(self._float(data=float(age_s)))

    def enable(self, on: bool) -> None:
        self.switch.publish(self._bool(data=on))

    def u(self) -> np.ndarray:
        """The newest true bending vector (waits for the first sample)."""
        assert wait_until(lambda: self.truth.count() > 0, 10.0), 'no /mock/arm_state'
        return np.asarray(self.truth.last().position, dtype=np.float64)


def start_graph(launcher, tmp_path: Path, **controller_params: object) -> None:  # type: ignore[no-untyped-def]
    launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        MOCK_PARAMS,
        # truth at 100 Hz: the relay turns /mock/arm_state into the controller's /arm/state,
        # which the observer publishes at the encoder board's 100 Hz. The CC plant: these tests
        # check the controller against closed-form answers of its own model (the hold command
        # of a pose at rest); the MuJoCo chain still rings seconds after a move (first mode
        # 2.76 Hz, damping ratio 0.025), so the IMU term moves the first command after a
        # restart by 0.045 rad there (measured), and a 4 s move tracks at ~45 mrad rms
        {
            'physics': 'cc',
            'interface': 'topics',
            'device_dir': str(tmp_path / 'dev'),
            'camera_rate_hz': 0.0,
            'truth_rate_hz': 100.0,
        },
    )
    launcher.start(
        'controller', 'controller_node', CONTROLLER_PARAMS, {**SINGLE_PLAN, **controller_params}
    )


#: These tests publish one long plan and no replanner runs: a plan is not stale by its age.
SINGLE_PLAN = {'reference_timeout_s': 0.0}
_CONTROLLER_YAML = yaml.safe_load((CONFIG / 'controller.yaml').read_text())['controller'][
    'ros__parameters'
]
#: config/controller.yaml command_slew_rad_s [rad/s]: the most any published angle moves
SLEW_RAD_S = float(_CONTROLLER_YAML['command_slew_rad_s'])
#: config/controller.yaml command_restart_slew_rad_s [rad/s]: the rate after each (re)start
RESTART_SLEW_RAD_S = float(_CONTROLLER_YAML['command_restart_slew_rad_s'])


def min_jerk_reference(u0: np.ndarray, u1: np.ndarray, duration_s: float, hold_s: float):  # type: ignore[no-untyped-def]
    """A min-jerk move u0 -> u1 then a hold, as a JointTrajectory sampled at 20 Hz."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from contiro_model.references import min_jerk

    message = JointTrajectory()
    message.joint_names = ['bend_x', 'bend_y']
    for t in np.arange(0.0, duration_s + hold_s + 1e-9, 0.05):
        s, ds, dds = (float(v) for v in min_jerk(t / duration_s))
        point = JointTrajectoryPoint()
        point.positions = [float(v) for v in u0 + s * (u1 - u0)]
        point.velocities = [float(v) for v in (ds / duration_s) * (u1 - u0)]
        point.accelerations = [float(v) for v in (dds / duration_s**2) * (u1 - u0)]
        sec = math.floor(t)
        point.time_from_start = Duration(sec=sec, nanosec=round((t - sec) * 1e9))
        message.points.append(point)
    return message


def hold_command(u: np.ndarray) -> np.ndarray:
    """The controller's hold command for the pose u (static nominal load, mock cables)."""
    from contiro_control.allocation import TensionAllocator, position_commands
    from contiro_model.dynamics import NominalDynamics
    from contiro_model.rig import load_rig

    rig = load_rig()
    dyn = NominalDynamics(rig)
    static = dyn.gravity_vector(u) + dyn.elastic_force(u, np.zeros(2))
    tensions = TensionAllocator(rig).allocate(static).tensions_n
    return position_commands(u, rig, tensions, installed_tension_n=rig.cable_pretension_n)


def check_bumpless(commands: list, debugs: list) -> np.ndarray:  # type: ignore[type-arg]
    """The first command of an active cycle equals the hold command for the pose it measured."""
    first_active = next(m for m in debugs if m.data[MODE] == 1.0)
    measured = np.array([first_active.data[MEAS_X], first_active.data[MEAS_X + 1]])
    first = np.asarray(next(m for m in commands if len(m.position) == 4).position)
    jump = float(np.max(np.abs(first - hold_command(measured))))
    print(f'bumpless: first active command {jump:.4f} rad from the hold at the measured pose')
    # identical up to Q (ddu_ref - nu) at e = 0, the vibration term and the envelope: < 10 mrad
    assert jump < 0.01, f'first command {first} is {jump:.4f} rad from the hold command'
    return first


def last_mode(debug) -> float:  # type: ignore[no-untyped-def]
    message = debug.last()
    return math.nan if message is None else float(message.data[MODE])


def controller_diagnostics(diagnostics) -> dict[str, str]:  # type: ignore[no-untyped-def]
    for message in reversed(diagnostics.snapshot()[0]):
        for status in message.status:
            if status.name == '/controller':
                return {kv.key: kv.value for kv in status.values}
    return {}


@pytest.mark.ros
def test_tracks_a_move_estop_and_bumpless_restart(launcher, probe, tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    relay = Relay(launcher, probe)
    commands = probe.record('/servo/command', JointState)
    debug = probe.record('/controller/debug', Float64MultiArray)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    reference = probe.publisher('/planner/reference', JointTrajectory)
    estop = probe.publisher('/estop', Bool)
    start_graph(launcher, tmp_path)
    assert wait_until(lambda: last_mode(debug) == 1.0 and commands.count() > 50, 40.0)

    # Start without a reference: the controller holds the (straight) pose it found.
    first = commands.snapshot()[0][0]
    assert len(first.position) == 4 and len(first.effort) == 0, 'position actuation'
    assert np.max(np.abs(np.asarray(first.position) - hold_command(relay.u()))) < 0.01

    # Track a 4 s min-jerk move to a bent pose (peak rate 0.16 rad/s), then hold it.
    target = np.array([0.3, -0.15])
    assert wait_until(lambda: probe.node.count_subscribers('/planner/reference') > 0, 10.0)
    reference.publish(min_jerk_reference(relay.u(), target, 4.0, 30.0))
    t0 = time.monotonic()
    time.sleep(4.5)
    messages, times = debug.snapshot()
    moving = [m for m, t in zip(messages, times, strict=True) if t0 + 0.2 < t < t0 + 4.5]
    assert len(moving) > 100
    errors = [math.hypot(m.data[ERR_X], m.data[ERR_Y]) for m in moving if m.data[MODE] == 1.0]
    rms = math.sqrt(sum(x * x for x in errors) / len(errors))
    print(f'move: rms {rms:.4f} rad, max {max(errors):.4f} rad over {len(errors)} samples')
    # Bounds. On the ROS-free mock loop (test_mock_closed_loop) such a move is tracked within a
    # few mrad. Here two processes exchange state and commands over DDS on a shared 2-core
    # machine; with other suites running (load 8-10) the loop was measured at 50-100 Hz with
    # bursts of 20-200 ms (rms 1-36 mrad, peaks 3-125 mrad in ten runs). The bounds separate
    # that from not tracking: the move is 0.34 rad, an arm left on the hold command would lag
    # the reference by up to 0.34 rad.
    assert rms < 0.06, f'tracking rms {rms:.4f} rad during the move'
    assert max(errors) < 0.2, f'tracking error peaked at {max(errors):.4f} rad during the move'
    # Truth after the move: the friction / quantisation floor is ~1 mrad; allow 10 mrad.
    assert wait_until(lambda: np.linalg.norm(relay.u() - target) < 0.01, 6.0), relay.u()
    diag = controller_diagnostics(diagnostics)
    assert int(diag.get('cycles', '0')) > 100 and 'cycles_rate_hz' in diag, diag
    assert 'step_time_p50_us' in diag and 'step_time_max_us' in diag, diag

    # E-stop (zero_effort, position actuation): no command, latched (the topic-mode mock has no
    # bridge to switch the torque off: its servos keep the last goal); release -> bumpless
    # restart at the measured pose.
    estop.publish(Bool(data=True))
    assert wait_until(lambda: last_mode(debug) == 3.0, 5.0)
    time.sleep(0.3)
    n_estop = commands.count()
    time.sleep(0.3)
    assert commands.count() == n_estop, 'zero_effort in position actuation sends nothing'
    time.sleep(1.0)
    assert last_mode(debug) == 3.0, 'estop stays latched'

    # Release at rest: the bumpless bound is the static one (a moving arm adds the law's
    # velocity terms; once measured 10.4 mrad for a release under load, 4 mrad at rest).
    def at_rest() -> bool:
        return float(np.linalg.norm(relay.truth.last().velocity)) < 0.02

    assert wait_until(at_rest, 5.0), list(relay.truth.last().velocity)
    n_before, d_before = commands.count(), debug.count()
    estop.publish(Bool(data=False))
    assert wait_until(lambda: last_mode(debug) == 1.0, 5.0)
    check_bumpless(commands.snapshot()[0][n_before:], debug.snapshot()[0][d_before:])
    # ... and the blend brings the arm back to the reference target
    assert wait_until(lambda: np.linalg.norm(relay.u() - target) < 0.01, 10.0)

    # Bumpless restart: a new controller process continues from the measured state. Kill the old
    # one at rest (a loaded machine can leave it in a transient), the servos keep its command.
    def settled() -> bool:
        d = debug.last().data
        return d[MODE] == 1.0 and math.hypot(d[1], d[2]) < 0.1 and math.hypot(d[9], d[10]) < 5e-3

    assert wait_until(settled, 10.0), list(debug.last().data)
    # SIGKILL, as a crash: no shutdown code runs (the servos keep the last command)
    old = launcher.processes[-1]
    old.signal(signal.SIGKILL)
    assert old.wait(10.0) == -signal.SIGKILL
    time.sleep(0.3)
    last_old = np.asarray(commands.last().position)
    n_before, d_before = commands.count(), debug.count()
    restart_s = probe.node.get_clock().now().nanoseconds * 1e-9
    launcher.start('controller', 'controller_node', CONTROLLER_PARAMS, SINGLE_PLAN)
    assert wait_until(lambda: commands.count() > n_before + 5, 30.0)
    # Only what the new process sent: on a loaded machine a last sample of the old one can
    # still be on its way when the count is taken.
    new_commands = [
        m for m in commands.snapshot()[0][n_before:] if stamp_to_s(m.header.stamp) >= restart_s
    ]
    new_debug = [m for m in debug.snapshot()[0][d_before:] if m.data[0] >= restart_s]
    first_new = check_bumpless(new_commands, new_debug)
    jump = float(np.max(np.abs(first_new - last_old)))
    print(f"restart after SIGKILL: first command {jump:.4f} rad from the killed one's last")
    # the old command also carried the ADO estimate of the unmodelled static load (cable
    # friction, hardening backbone): 0.03 rad of shaft = 0.36 mm of cable = 7 N of tension
    assert jump < 0.03, (
        f'restart jumped the servo command by {jump:.4f} rad: {last_old} -> {first_new}'
    )


@pytest.mark.ros
def test_bad_reference_and_stale_state_hold_then_recover(launcher, probe, tmp_path: Path) -> None:
    from builtin_interfaces.msg import Duration
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    relay = Relay(launcher, probe)
    commands = probe.record('/servo/command', JointState)
    debug = probe.record('/controller/debug', Float64MultiArray)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    reference = probe.publisher('/planner/reference', JointTrajectory)
    start_graph(launcher, tmp_path)
    assert wait_until(lambda: last_mode(debug) == 1.0, 40.0)
    assert wait_until(lambda: probe.node.count_subscribers('/planner/reference') > 0, 10.0)
    good = min_jerk_reference(relay.u(), np.array([0.2, 0.1]), 1.0, 30.0)

    def bad(kind: str) -> JointTrajectory:
        message = JointTrajectory()
        message.joint_names = ['bend_x', 'bend_y']
        for k, t in enumerate((0.0, 0.5, 0.5 if kind == 'times' else 1.0)):
            point = JointTrajectoryPoint()
            point.positions = [math.nan if (kind == 'nan' and k == 1) else 0.1, 0.0]
            point.time_from_start = Duration(sec=0, nanosec=int(t * 1e9))
            message.points.append(point)
        return message

    for kind, reason in (('nan', 'invalid_reference'), ('times', 'invalid_reference')):
        reference.publish(bad(kind))
        assert wait_until(lambda: last_mode(debug) == 2.0, 5.0), kind
        time.sleep(0.3)
        held = commands.last()
        assert len(held.position) == 4 and all(math.isfinite(v) for v in held.position)
        assert last_mode(debug) == 2.0, f'{kind}: stays in safe hold until fresh valid input'
        assert wait_until(
            lambda r=reason: int(controller_diagnostics(diagnostics).get(f'safe_hold_{r}', 0)) >= 1,
            3.0,
        )
        reference.publish(good)
        assert wait_until(lambda: last_mode(debug) == 1.0, 5.0), f'{kind}: recovers'

    # Stale state: the relay stops -> safe hold; after input_loss_stop_s the commands stop
    # (mode 4, ERROR naming /arm/state); it resumes -> active again, bumpless.
    assert wait_until(lambda: np.linalg.norm(relay.u() - np.array([0.2, 0.1])) < 0.02, 8.0)
    relay.enable(False)
    off_s = time.monotonic()
    assert wait_until(lambda: last_mode(debug) == 2.0, 3.0)
    pose_at_hold = relay.u()
    assert wait_until(lambda: last_mode(debug) == 4.0, 3.0), 'commands must stop'
    n_stopped = commands.count()
    last_command_s = commands.snapshot()[1][-1]
    print(f'relay off -> last /servo/command {last_command_s - off_s:.3f} s (guarantee 0.55 s)')
    # 0.05 s (state age) + 0.5 s (input_loss_stop_s); the bound adds the relay's and DDS's
    # latency on a loaded machine and fails for a controller that keeps holding
    assert last_command_s - off_s < 1.0
    time.sleep(0.5)
    assert commands.count() == n_stopped, 'no /servo/command while the state is lost'
    drift = float(np.linalg.norm(relay.u() - pose_at_hold))
    # the mock keeps the last command (the real bridge's timeout would take over): the hold
    # wound the cables for the static load at the latched pose, the arm stays put
    assert drift < 0.02, f'arm drifted {drift:.4f} rad after the commands stopped'
    assert wait_until(
        lambda: (
            int(controller_diagnostics(diagnostics).get('input_loss_stops', 0)) >= 1
            and controller_diagnostics(diagnostics).get('inputs_lost') == '/arm/state'
        ),
        3.0,
    ), controller_diagnostics(diagnostics)
    relay.enable(True)
    d_back = debug.count()
    assert wait_until(lambda: last_mode(debug) == 1.0, 3.0)
    resumed = [m for m in commands.snapshot()[0][n_stopped:] if len(m.position) == 4]
    check_bumpless(resumed, debug.snapshot()[0][d_back:])
    assert wait_until(lambda: np.linalg.norm(relay.u() - np.array([0.2, 0.1])) < 0.01, 5.0)


@pytest.mark.ros
def test_sigint_while_commanding_logs_no_exception(launcher, probe, tmp_path: Path) -> None:
    """Ctrl-C while the control cycles publish: a clean exit, no exception or traceback logged
    (a cycle that runs as the context shuts down must not log a FATAL publish error)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from contiro_control.controller_node import DEBUG_FIELDS

    Relay(launcher, probe)
    commands = probe.record('/servo/command', JointState)
    debug = probe.record('/controller/debug', Float64MultiArray)
    start_graph(launcher, tmp_path)
    assert wait_until(lambda: last_mode(debug) == 1.0 and commands.count() > 100, 40.0)
    # the debug message carries the state age and the blend weight
    last = debug.last().data
    age = last[DEBUG_FIELDS.index('state_age_s')]
    weight = last[DEBUG_FIELDS.index('state_weight')]
    assert math.isfinite(age) and 0.0 <= weight <= 1.0, (age, weight)
    controller = launcher.processes[-1]
    code = controller.stop()
    output = controller.output()
    assert code == 0, output
    for word in ('Exception', 'Traceback', 'FATAL'):
        assert word not in output, output


@pytest.mark.ros
def test_invalid_state_age_bounds_refuse_to_start(launcher) -> None:  # type: ignore[no-untyped-def]
    process = launcher.start(
        'controller',
        'controller_node',
        CONTROLLER_PARAMS,
        {'state_age_soft_periods': 10.0, 'state_age_hard_s': 0.05},
    )
    assert wait_until(lambda: not process.is_running(), 30.0)
    assert process.returncode == 2
    assert 'state age' in process.output()


@pytest.mark.ros
def test_state_age_blends_then_holds_then_resumes(launcher, probe, tmp_path: Path) -> None:
    """Samples stamped 35 ms old: commands blended (0 < weight < 1, still active); 150 ms old:
    safe hold ``state_age`` on one constant command; fresh stamps: active again."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from contiro_control.controller_node import DEBUG_FIELDS

    age_i = DEBUG_FIELDS.index('state_age_s')
    weight_i = DEBUG_FIELDS.index('state_weight')
    relay = Relay(launcher, probe)
    commands = probe.record('/servo/command', JointState)
    debug = probe.record('/controller/debug', Float64MultiArray)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    # a generous stale timeout: only the stamp age may decide here; and a hold this test
    # watches for a second must not end in stopped commands
    start_graph(launcher, tmp_path, stale_timeout_s=1.0, input_loss_stop_s=30.0)
    assert wait_until(lambda: last_mode(debug) == 1.0 and commands.count() > 50, 40.0)
    fresh = [m.data[weight_i] for m in debug.snapshot()[0][-30:]]
    assert np.median(fresh) == 1.0, fresh

    relay.set_stamp_age(0.035)  # inside (20 ms, 50 ms): weight 0.5 minus transport latency
    time.sleep(1.0)
    n0 = debug.count()
    time.sleep(1.0)
    window = debug.snapshot()[0][n0:]
    assert len(window) > 20
    blended = [m for m in window if m.data[MODE] == 1.0 and 0.0 < m.data[weight_i] < 1.0]
    assert len(blended) > 0.5 * len(window), [(m.data[MODE], m.data[weight_i]) for m in window]
    for m in blended:
        expected = (0.05 - m.data[age_i]) / 0.03
        assert abs(m.data[weight_i] - expected) < 1e-9

    relay.set_stamp_age(0.15)  # beyond the hard bound: never acts on the state
    assert wait_until(lambda: last_mode(debug) == 2.0, 5.0)
    time.sleep(0.5)
    n1 = commands.count()
    time.sleep(0.5)
    held = [np.asarray(m.position) for m in commands.snapshot()[0][n1:]]
    assert len(held) > 10 and all(len(h) == 4 for h in held)
    assert all(np.array_equal(h, held[0]) for h in held), 'one constant hold command'
    assert last_mode(debug) == 2.0
    assert wait_until(
        lambda: int(controller_diagnostics(diagnostics).get('safe_hold_state_age', 0)) >= 1, 3.0
    )

    relay.set_stamp_age(0.0)
    assert wait_until(lambda: last_mode(debug) == 1.0, 5.0)


BRIDGE_PARAMS = (CONFIG / 'rig.yaml', CONFIG / 'dynamixel_bridge.yaml')


@pytest.mark.ros
def test_with_the_bridge_an_estop_release_waits_for_the_enable_and_resumes_bumplessly(
    launcher, probe, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    """Mock on pseudo-terminals + the real bridge + controller (+ the relay as the observer).

    After /estop false the bridge stays off until ~/enable_torque; the controller sees it on
    /servo/output_active (mode 5: the hold at the measured pose, the law paused) while the plan
    moves on for 3 s; the enable writes that hold, and the controller restarts from the
    measured pose (mode 1) with the blend. Every gated command starts over from the present
    shaft angles (/servo/joint_states: with the torque off the slack cables let the shafts be
    back-driven), so the goal written at the enable is where the shafts are, and from there the
    published angles move at most command_slew_rad_s."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64MultiArray
    from std_srvs.srv import SetBool
    from trajectory_msgs.msg import JointTrajectory

    relay = Relay(launcher, probe)
    commands = probe.record('/servo/command', JointState)
    present = probe.record('/servo/joint_states', JointState)
    debug = probe.record('/controller/debug', Float64MultiArray)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    output = probe.record('/servo/output_active', Bool)
    reference = probe.publisher('/planner/reference', JointTrajectory)
    estop = probe.publisher('/estop', Bool)
    device_dir = tmp_path / 'dev'
    mock = launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        MOCK_PARAMS,
        {
            'interface': 'serial',
            'device_dir': str(device_dir),
            'camera_rate_hz': 0.0,
            'truth_rate_hz': 100.0,
            'physics': 'cc',  # a rigid CC arm: the servo path alone is under test
            'flex_mode': False,
        },
    )
    port = device_dir / 'dynamixel'
    assert wait_until(port.exists, 30.0), mock.output()
    bridge = launcher.start(
        'dynamixel_bridge', 'dynamixel_bridge', BRIDGE_PARAMS, {'port': str(port)}
    )
    launcher.start('controller', 'controller_node', CONTROLLER_PARAMS, SINGLE_PLAN)
    # start: the bridge's latched false, then true once it writes the controller's commands
    assert wait_until(lambda: output.count() > 0 and output.last().data is True, 40.0), (
        bridge.output()
    )
    assert wait_until(lambda: last_mode(debug) == 1.0, 10.0)

    target = np.array([0.2, -0.1])
    assert wait_until(lambda: probe.node.count_subscribers('/planner/reference') > 0, 10.0)
    reference.publish(min_jerk_reference(relay.u(), target, 3.0, 60.0))
    assert wait_until(lambda: np.linalg.norm(relay.u() - target) < 0.02, 20.0), relay.u()

    estop.publish(Bool(data=True))
    assert wait_until(lambda: output.last().data is False, 5.0)
    assert wait_until(lambda: last_mode(debug) == 3.0, 5.0)

    def at_rest() -> bool:
        return float(np.linalg.norm(relay.truth.last().velocity)) < 0.02

    time.sleep(0.5)
    assert wait_until(at_rest, 10.0), list(relay.truth.last().velocity)
    estop.publish(Bool(data=False))
    assert wait_until(lambda: last_mode(debug) == 5.0, 5.0), last_mode(debug)
    # the plan moves on while the output is off
    target2 = np.array([-0.15, 0.2])
    reference.publish(min_jerk_reference(target, target2, 3.0, 60.0))
    off_from = debug.count()
    time.sleep(3.0)
    modes = [m.data[MODE] for m in debug.snapshot()[0][off_from:]]
    assert modes and set(modes) == {5.0}, sorted(set(modes))
    assert output.last().data is False
    u_off = relay.u()
    gated = np.asarray(commands.last().position)
    shafts = np.asarray(present.last().position)
    hold_off = hold_command(u_off)
    # each gated command is a (re)start: one 10 ms period at command_restart_slew_rad_s
    slew_step = RESTART_SLEW_RAD_S * 0.01
    # one slew step from the present angles towards the hold at the pose (the shafts at rest)
    expected_gated = shafts + np.clip(hold_off - shafts, -slew_step, slew_step)
    gated_error = float(np.max(np.abs(gated - expected_gated)))
    print(
        f'[output gate, processes] output off: present shafts '
        f'{np.max(np.abs(shafts - hold_off)):.4f} rad from the hold at the pose; gated command '
        f'{gated_error:.4f} rad from present + one slew step'
    )
    assert gated_error < 0.01, f'gated command {gated_error:.4f} rad from present + one step'
    status = next(
        s for s in reversed(diagnostics.snapshot()[0]) if s.status[0].name == '/controller'
    )
    assert status.status[0].message.startswith('servo output off'), status.status[0].message

    client = probe.node.create_client(SetBool, '/dynamixel_bridge/enable_torque')
    assert client.wait_for_service(timeout_sec=10.0)
    n_before, d_before, o_before = commands.count(), debug.count(), output.count()
    enabled_s = probe.node.get_clock().now().nanoseconds * 1e-9
    future = client.call_async(SetBool.Request(data=True))
    assert wait_until(future.done, 15.0) and future.result().success, future.result()
    assert wait_until(lambda: output.count() > o_before and output.last().data is True, 5.0)
    assert wait_until(lambda: last_mode(debug) == 1.0, 5.0)
    new_commands = commands.snapshot()[0][n_before:]
    active_debug = next(m for m in debug.snapshot()[0][d_before:] if m.data[MODE] == 1.0)
    active_t = float(active_debug.data[0])  # the cycle's time; its command is stamped after
    measured = np.array([active_debug.data[MEAS_X], active_debug.data[MEAS_X + 1]])
    stamps = [stamp_to_s(m.header.stamp) for m in new_commands]
    k = next(i for i, t in enumerate(stamps) if t >= active_t)
    first_active = np.asarray(new_commands[k].position)
    last_gated = np.asarray(new_commands[k - 1].position) if k > 0 else gated
    to_hold = float(np.max(np.abs(first_active - hold_command(measured))))
    step = float(np.max(np.abs(first_active - last_gated)))
    # from the enable on the published angles move at most command_slew_rad_s per second of
    # their stamps (a gap over RESTART_GAP_S would be a restart from the present angles)
    angles = np.array([m.position for m in new_commands])
    gaps = np.diff(stamps)
    moves = np.max(np.abs(np.diff(angles, axis=0)), axis=1)
    steady = gaps <= RESTART_GAP_S
    excess = float(np.max(moves[steady] - SLEW_RAD_S * gaps[steady]))
    rate = float(np.max(moves[steady] / np.maximum(gaps[steady], 1e-4)))
    truth, truth_times = relay.truth.snapshot()
    after = [
        float(np.linalg.norm(m.velocity[:2]))
        for m, t in zip(truth, truth_times, strict=True)
        if stamp_to_s(m.header.stamp) >= enabled_s
    ][:100]
    print(
        f'[output gate, processes] step at enable: first active command {step:.4f} rad from the '
        f'last gated one, {to_hold:.4f} rad from the hold at its measured pose; peak true '
        f'bending rate in the 1 s after the enable {max(after):.3f} rad/s'
    )
    print(
        f'[output gate, processes] first active command {to_hold:.4f} rad from the hold at its '
        f'pose; peak command rate after the enable {rate:.3f} rad/s (limit {SLEW_RAD_S}), '
        f'largest gap {float(gaps.max()):.3f} s'
    )
    # the stamp is taken microseconds before the limiter reads the clock: 0.1 ms of slack
    assert excess <= SLEW_RAD_S * 1e-4, f'a command moved {excess:.2e} rad beyond the limit'
    assert step <= SLEW_RAD_S * 0.1, f'the enable stepped the servo command by {step:.4f} rad'
    # and the blend then takes the arm to the plan that moved on
    assert wait_until(lambda: np.linalg.norm(relay.u() - target2) < 0.02, 20.0), relay.u()


def _restamped(plan, stamp_ns: int, dropped_s: float):  # type: ignore[no-untyped-def]
    """``plan`` as a planner that replans every 50 ms sends it: stamped ``stamp_ns``, the
    points before ``dropped_s`` into the move gone, the others' times from that stamp."""
    from builtin_interfaces.msg import Duration, Time
    from trajectory_msgs.msg import JointTrajectory

    message = JointTrajectory()
    message.joint_names = list(plan.joint_names)
    message.header.stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    for point in plan.points:
        t = stamp_to_s(point.time_from_start) - dropped_s
        if t < -1e-9:
            continue
        t = max(t, 0.0)
        point.time_from_start = Duration(sec=math.floor(t), nanosec=round((t % 1.0) * 1e9))
        message.points.append(point)
    return message


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('reference_clock', ['shared', 'estimated'])
def test_a_planner_clock_ahead_is_reported_or_mapped(
    launcher, probe, tmp_path: Path, reference_clock: str
) -> None:
    """A planner on another host whose clock is 2 s ahead (a split graph without clock sync):
    with ``reference_clock: shared`` its plans run 2 s late and /diagnostics says why; with
    ``estimated`` they are mapped onto the controller's clock and run on time."""
    import copy

    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from contiro_bringup.faults import debug_value

    skew_s = 2.0
    relay = Relay(launcher, probe)
    debug = probe.record('/controller/debug', Float64MultiArray)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    reference = probe.publisher('/planner/reference', JointTrajectory)
    start_graph(launcher, tmp_path, reference_clock=reference_clock)
    assert wait_until(lambda: last_mode(debug) == 1.0, 40.0)
    assert wait_until(lambda: probe.node.count_subscribers('/planner/reference') > 0, 10.0)
    u0 = relay.u()
    target = u0 + np.array([0.3, 0.0])
    plan = min_jerk_reference(u0, target, 4.0, 10.0)
    started_ns = probe.node.get_clock().now().nanoseconds
    for k in range(12):  # 12 plans at 20 Hz: a verdict needs 10
        sent_ns = started_ns + round(0.05e9 * k)
        reference.publish(_restamped(copy.deepcopy(plan), sent_ns + round(skew_s * 1e9), 0.05 * k))
        time.sleep(max(0.0, (sent_ns + 0.05e9 - probe.node.get_clock().now().nanoseconds) / 1e9))
    # 1.5 s into the move on this clock: min-jerk s(1.5 / 4) = 0.3, 0.09 rad along
    time.sleep(max(0.0, 1.5 - (probe.node.get_clock().now().nanoseconds - started_ns) / 1e9))
    moved = abs(debug_value(debug.last(), 'reference_x_rad') - u0[0])
    assert wait_until(lambda: 'reference_delay_min_ms' in controller_diagnostics(diagnostics), 5.0)
    diag = controller_diagnostics(diagnostics)
    print(f'{reference_clock}: reference moved {moved:.3f} rad at 1.5 s; diagnostics {diag}')
    assert float(diag['reference_delay_min_ms']) == pytest.approx(-1e3 * skew_s, abs=100.0)
    if reference_clock == 'shared':
        assert moved < 0.01, 'the plan should start 2 s late on the planner clock'
        said = lambda: controller_diagnostics(diagnostics).get('reference_clock', '')  # noqa: E731
        assert wait_until(lambda: 'ahead of this clock' in said(), 5.0), said()
    else:
        assert 0.05 < moved < 0.15, 'the mapped plan should be 1.5 s into its move'
        assert 'reference_clock' not in diag or diag['reference_clock'] == 'ok', diag
