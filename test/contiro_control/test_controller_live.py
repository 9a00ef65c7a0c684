"""controller_node in-process: live parameters, input loss and bumpless (re)starts.

The node runs in a private rclpy context and is not spun: the test calls its callbacks
(``_on_state``, ``_on_reference``, ``_on_imu``, ``_on_estop``, ``_on_timer``) with messages it
builds, on a fake clock (``_now_s``), and reads what the control step used and what it
published (the publishers are replaced by recorders). Deterministic: no processes, no DDS
traffic, no wall-clock timing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytest.importorskip('rclpy')

import rclpy
from builtin_interfaces.msg import Duration
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from contiro_control import kernels
from contiro_control.allocation import TensionAllocator, position_commands
from contiro_control.controller_node import (
    DEBUG_FIELDS,
    MODE_ACTIVE,
    MODE_ESTOP,
    MODE_HOLD,
    MODE_OUTPUT_OFF,
    MODE_STOPPED,
    MODE_TAKE_UP,
    PARAMS,
    ControllerNode,
)
from contiro_drivers import dynamixel_units as du
from contiro_drivers.dynamixel_bridge_node import DynamixelBridgeNode
from contiro_drivers.dynamixel_bus_client import ControlMode, bus_client
from contiro_model.dynamics import NominalDynamics
from contiro_model.rig import load_rig

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG = load_rig()
MODE = DEBUG_FIELDS.index('mode')
DT = 0.01
TWO_PI = 2.0 * math.pi


def hold_command(u: np.ndarray) -> np.ndarray:
    """The hold command for the pose ``u``, computed independently of the node (static nominal
    load balanced by the cables, the mock's preloaded cables)."""
    dyn = NominalDynamics(RIG)
    static = dyn.gravity_vector(u) + dyn.elastic_force(u, np.zeros(2))
    tensions = TensionAllocator(RIG).allocate(static).tensions_n
    return position_commands(u, RIG, tensions, installed_tension_n=RIG.cable_pretension_n)


class Harness:
    """A ControllerNode driven by hand on a fake clock."""

    def __init__(self, node: ControllerNode, ideal_servos: bool = True) -> None:
        self.node = node
        self.t = 1000.0
        # run() feeds /servo/joint_states as ideal position servos would: at the last position
        # command (before the first, at the hold of the arm's pose); the controller's first
        # command waits for those present angles
        self.ideal_servos = ideal_servos
        node._now_s = lambda: self.t  # type: ignore[method-assign]
        self.commands: list[tuple[float, str, np.ndarray]] = []
        self.debug: list[np.ndarray] = []
        node.pub_command.publish = self._command  # type: ignore[method-assign]
        node.pub_debug.publish = lambda m: self.debug.append(np.array(m.data))  # type: ignore[method-assign]
        self.step_inputs: list[dict[str, Any]] = []
        law_step = node.law.step_into

        def spy(*args: Any) -> None:
            out, t, u, du, ur, dur, ddur, imu, dt = args
            self.step_inputs.append({'u': np.array(u), 'ur': np.array(ur), 'imu': imu})
            law_step(out, t, u, du, ur, dur, ddur, imu, dt)

        node.law.step_into = spy  # type: ignore[method-assign]

    def _command(self, message: JointState) -> None:
        if len(message.position) == 4:
            self.commands.append((self.t, 'position', np.array(message.position)))
        else:
            self.commands.append((self.t, 'effort', np.array(message.effort)))

    # ---------------------------------------------------------------- inputs
    def state(self, u: Any, du: Any = (0.0, 0.0), age_s: float = 0.0) -> None:
        message = JointState()
        message.name = ['bend_x', 'bend_y']
        message.position = [float(x) for x in u]
        message.velocity = [float(x) for x in du]
        ns = round((self.t - age_s) * 1e9)
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        self.node._on_state(message)

    def reference(self, u: Any, stamp_s: float | None = None) -> None:
        """A constant plan at ``u`` spanning 1 s from ``stamp_s`` (default: unstamped, so
        receive-time stamped)."""
        message = JointTrajectory()
        if stamp_s is not None:
            ns = round(stamp_s * 1e9)
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        message.joint_names = ['bend_x', 'bend_y']
        for k in range(21):
            point = JointTrajectoryPoint()
            point.positions = [float(x) for x in u]
            point.velocities = [0.0, 0.0]
            point.time_from_start = Duration(sec=0, nanosec=round(k * 0.05e9) % 1_000_000_000)
            point.time_from_start.sec = (k * 50) // 1000
            message.points.append(point)
        self.node._on_reference(message)

    def imu(self) -> None:
        message = Imu()
        message.linear_acceleration.z = 9.81
        self.node._on_imu(message)

    def estop(self, on: bool) -> None:
        self.node._on_estop(Bool(data=on))

    def output(self, active: bool) -> None:
        """/servo/output_active as the bridge publishes it."""
        self.node._on_output_active(Bool(data=active))

    # ---------------------------------------------------------------- time
    def run(self, seconds: float, u: Any = None, du: Any = (0.0, 0.0), **inputs: Any) -> None:
        """``seconds`` of 10 ms periods: a state sample at ``u`` each (the state-triggered
        cycle), or, with ``u = None``, only the watchdog timer (no fresh state)."""
        for _ in range(round(seconds / DT)):
            self.t += DT
            if inputs.get('reference') is not None:
                self.reference(inputs['reference'])
            if inputs.get('imu'):
                self.imu()
            self.feed_servos(u)
            if u is None:
                self.node._on_timer()
            else:
                self.state(u, du)

    def feed_servos(self, u: Any) -> None:
        """/servo/joint_states of ideal servos (see ``ideal_servos``)."""
        if not self.ideal_servos:
            return
        positions = [c for c in self.commands if c[1] == 'position']
        if positions and self.t - positions[-1][0] <= 0.1:  # commanded: at the last goal
            angles = positions[-1][2]
        elif u is not None:  # not commanded (torque off): back-driven to the arm's pose
            angles = hold_command(np.asarray(u, dtype=float))
        elif positions:
            angles = positions[-1][2]
        else:
            return
        message = JointState()
        message.name = ['servo_0', 'servo_1', 'servo_2', 'servo_3']
        message.position = [float(x) for x in angles]
        self.node._on_servo_state(message)

    def set(self, name: str, value: Any) -> Any:
        return self.node.set_parameters([Parameter(name, value=value)])[0]

    def mode(self) -> float:
        return float(self.debug[-1][MODE])


@pytest.fixture
def controller(tmp_path: Path) -> Iterator[Callable[..., Harness]]:
    made: list[tuple[Any, ControllerNode]] = []

    def make(**overrides: Any) -> Harness:
        context = rclpy.Context()
        args = ['--ros-args']
        for name in ('rig.yaml', 'controller.yaml'):
            args += ['--params-file', str(CONFIG / name)]
        if overrides:  # node-specific, so they win over config/controller.yaml
            path = tmp_path / f'overrides_{len(made)}.yaml'
            path.write_text(yaml.safe_dump({'controller': {'ros__parameters': overrides}}))
            args += ['--params-file', str(path)]
        rclpy.init(args=args, context=context)
        node = ControllerNode(context=context)
        made.append((context, node))
        return Harness(node)

    yield make
    for context, node in made:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


# ------------------------------------------------------------------ every live parameter
def _gain(index: int, scale: float = 1.0) -> Callable[[ControllerNode], float]:
    return lambda node: float(node.law._gains_k[index]) * scale


R = 'gains.ado_ritsmc.'
F = 'gains.fntsmc.'
#: live parameter -> (a new valid value, what the loop uses, read from where the step reads it)
LIVE: dict[str, tuple[Any, Callable[[ControllerNode], Any]]] = {
    'spring_anchor': ('reference', lambda n: 'reference' if n.anchor_reference else 'measured'),
    'stale_timeout_s': (0.1, lambda n: n.stale_timeout_s),
    'reference_timeout_s': (1.0, lambda n: n.reference_timeout_s),
    'clock_skew_warn_s': (0.05, lambda n: n.clock_skew_warn_s),
    'input_loss_stop_s': (1.5, lambda n: n.loss.stop_after_s),
    'state_age_soft_periods': (1.0, lambda n: n.age_policy.soft_age_s / n.dt_s),
    'state_age_hard_s': (0.08, lambda n: n.age_policy.hard_age_s),
    'imu_timeout_s': (0.02, lambda n: n.imu_timeout_s),
    'use_imu': (False, lambda n: n.use_imu),
    'latency_compensation': (False, lambda n: n.latency_compensation),
    'latency_compensation_max_s': (0.01, lambda n: n.latency_compensation_max_s),
    'blend_s': (1.0, lambda n: n.blend_s),
    'command_slew_rad_s': (2.0, lambda n: n.limiter.slew_rad_s),
    'command_restart_slew_rad_s': (0.5, lambda n: n.limiter.restart_slew_rad_s),
    'servo_state_wait_s': (1.0, lambda n: n.servo_state_wait_s),
    'blend_max_speed_rad_s': (1.0, lambda n: n.blend_max_speed_rad_s),
    'estop_action': ('hold', lambda n: 'hold' if n.estop_hold else 'zero_effort'),
    'measurement_filter': ('notch', lambda n: n.filter.kind),
    'filter_frequency_hz': (10.0, lambda n: n.filter.frequency_hz),
    'filter_q': (1.0, lambda n: n.filter.q),
    'filter_lead': (False, lambda n: n.filter.delay_s > 0.0),
    R + 'c1': (300.0, _gain(kernels.RG_C1)),
    R + 'c2': (20.0, _gain(kernels.RG_C2)),
    R + 'k1': (5.0, _gain(kernels.RG_K1)),
    R + 'k2': (2.0, _gain(kernels.RG_K2)),
    R + 'terminal_ratio': (1.5, lambda n: 1.0 / float(n.law._gains_k[kernels.RG_A2])),
    R + 'reaching_linear_gain': (5.0, _gain(kernels.RG_REACH_K1)),
    R + 'sliding_gain': (2.0, _gain(kernels.RG_SLIDING)),
    R + 'observer_gain': (4.0, _gain(kernels.RG_OBSERVER)),
    R + 'adapt_step': (10.0, _gain(kernels.RG_DELTA)),
    R + 'adapt_leakage_per_s': (1.0, _gain(kernels.RG_SIGMA)),
    R + 'phi_max': (100.0, _gain(kernels.RG_PHI_MAX)),
    R + 'lambda_a': (0.5, _gain(kernels.RG_LAMBDA)),
    R + 'reaching_horizon_s': (0.2, _gain(kernels.RG_HORIZON)),
    R + 'vibration_damping_n_s_per_m': (1.0, _gain(kernels.RG_CV)),
    R + 'vibration_highpass_hz': (2.0, _gain(kernels.RG_WH, 1.0 / TWO_PI)),
    R + 'vibration_integrator_hz': (2.5, _gain(kernels.RG_WL, 1.0 / TWO_PI)),
}
LIVE_FNTSMC: dict[str, tuple[Any, Callable[[ControllerNode], Any]]] = {
    F + 'k1': (2.0, _gain(kernels.FG_K1)),
    F + 'k2': (0.1, _gain(kernels.FG_K2)),
    F + 'g1': (2.5, _gain(kernels.FG_G1)),
    F + 'g2': (1.5, _gain(kernels.FG_G2)),
    F + 'eta1': (10.0, _gain(kernels.FG_ETA1)),
    F + 'eta2': (20.0, _gain(kernels.FG_ETA2)),
}
EXPECTED = {'filter_lead': False}
BUILTIN = {'use_sim_time', 'start_type_description_service'}


def test_the_tables_cover_every_live_parameter() -> None:
    live = {spec.name for spec in PARAMS if spec.live}
    assert live == set(LIVE) | set(LIVE_FNTSMC)


@pytest.mark.parametrize('name', sorted(LIVE) + sorted(LIVE_FNTSMC))
def test_a_live_change_changes_what_the_loop_uses(
    controller: Callable[..., Harness], name: str
) -> None:
    fntsmc = name in LIVE_FNTSMC
    h = controller(controller='fntsmc') if fntsmc else controller()
    value, used = (LIVE_FNTSMC if fntsmc else LIVE)[name]
    h.run(0.2, u=(0.1, 0.05))  # running: the change lands between cycles
    before = used(h.node)
    result = h.set(name, value)
    assert result.successful, result.reason
    after = used(h.node)
    expected = EXPECTED.get(name, value)
    assert after != before, f'{name}: the loop still uses {before!r}'
    assert after == pytest.approx(expected) if isinstance(expected, float) else after == expected
    h.run(0.1, u=(0.1, 0.05))  # and the loop runs on with it
    assert h.mode() == MODE_ACTIVE


def test_every_other_parameter_is_refused_with_the_reason(
    controller: Callable[..., Harness],
) -> None:
    h = controller()
    fixed = [
        name
        for name in h.node._parameters
        if name not in LIVE and name not in LIVE_FNTSMC and name not in BUILTIN
    ]
    assert {'controller', 'rate_hz', 'trigger', 'cables_preloaded'} <= set(fixed)
    assert any(name.startswith('rig.') for name in fixed)
    for name in fixed:
        current = h.node.get_parameter(name).value
        result = h.set(name, current)
        assert not result.successful, name
        assert 'read-only' in result.reason and name in result.reason, result.reason


@pytest.mark.parametrize(
    ('name', 'value', 'why'),
    [
        ('stale_timeout_s', 20.0, 'out of range'),
        ('blend_s', -1.0, 'out of range'),
        ('estop_action', 'brake', 'not one of'),
        ('filter_frequency_hz', 60.0, 'filter frequency must be in (0, 50.0) Hz'),
        ('state_age_hard_s', 0.01, 'soft < hard'),
        ('gains.fntsmc.k1', 2.0, 'not used: this controller runs ado_ritsmc'),
        ('stale_timeout_s', 'soon', 'type'),
    ],
)
def test_an_invalid_value_is_refused_with_its_reason(
    controller: Callable[..., Harness], name: str, value: Any, why: str
) -> None:
    h = controller()
    h.run(0.1, u=(0.0, 0.0))
    snapshot = (h.node.filter, h.node.age_policy, h.node.stale_timeout_s, h.node.blend_s)
    result = h.set(name, value)
    assert not result.successful
    assert why in result.reason, result.reason
    assert (h.node.filter, h.node.age_policy, h.node.stale_timeout_s, h.node.blend_s) == snapshot


def test_actuation_comes_from_the_rig(controller: Callable[..., Harness]) -> None:
    """rig.servo_actuation (config/rig.yaml, shared with the bridge) decides what is sent; in
    torque actuation no servo angles are computed, so spring_anchor could never apply."""
    h = controller()
    h.run(0.1, u=(0.1, 0.0))
    assert {kind for _, kind, _ in h.commands} == {'position'}
    h = controller(**{'rig.servo_actuation': 'torque'})
    h.run(0.1, u=(0.1, 0.0))
    assert {kind for _, kind, _ in h.commands} == {'effort'}
    result = h.set('spring_anchor', 'reference')
    assert not result.successful and 'rig.servo_actuation is torque' in result.reason
    assert not h.node.anchor_reference


def test_gains_the_law_rejects_are_refused_with_the_constructors_reason(
    controller: Callable[..., Harness],
) -> None:
    h = controller(controller='fntsmc')
    gains = h.node.law._gains_k.copy()
    result = h.set('gains.fntsmc.g1', 1.2)  # inside the range, but g1 must exceed g2 = 5/3
    assert not result.successful and 'g1 must exceed g2' in result.reason, result.reason
    np.testing.assert_array_equal(h.node.law._gains_k, gains)
    # two values that are only valid together go in one call
    both = h.node.set_parameters_atomically(
        [Parameter(F + 'g2', value=1.1), Parameter(F + 'g1', value=1.2)]
    )
    assert both.successful, both.reason
    assert h.node.law._gains_k[kernels.FG_G1] == 1.2


# ------------------------------------------------------------------ live changes, behaviour
def test_live_timeouts_and_input_loss_stop(controller: Callable[..., Harness]) -> None:
    h = controller(state_age_hard_s=1.0)  # only the receive time decides here
    h.run(0.5, u=(0.1, 0.0), reference=(0.1, 0.0))
    assert h.mode() == MODE_ACTIVE
    # no fresh state for 150 ms: still active under the default 0.2 s ...
    h.run(0.15)
    assert h.mode() == MODE_ACTIVE
    assert h.set('stale_timeout_s', 0.1).successful
    h.run(0.01)  # ... safe hold on the next cycle under 0.1 s
    assert h.mode() == MODE_HOLD and h.node.hold_reason == 'stale_state'
    h.run(0.3)
    assert h.commands[-1][0] == pytest.approx(h.t), 'holding: still commanding at 0.3 s'
    assert h.set('input_loss_stop_s', 0.2).successful
    n = len(h.commands)
    h.run(0.5)
    assert len(h.commands) == n and h.mode() == MODE_STOPPED, 'commands stop at once'
    status = h.node.diagnostics.status()
    assert status.level == b'\x02' and status.message == (
        'inputs lost: commands stopped (/arm/state)'
    ), status.message

    # reference timeout: a plan older than it holds, on the next cycle after a live change
    h2 = controller()
    h2.run(0.3, u=(0.0, 0.0), reference=(0.0, 0.0))
    h2.run(0.3, u=(0.0, 0.0))  # the planner went quiet 0.3 s ago: fine under 0.5 s
    assert h2.mode() == MODE_ACTIVE
    assert h2.set('reference_timeout_s', 0.2).successful
    h2.run(0.01, u=(0.0, 0.0))
    assert h2.mode() == MODE_HOLD and h2.node.hold_reason == 'stale_reference'


def test_live_estop_action_switches_the_latched_command(
    controller: Callable[..., Harness],
) -> None:
    """Position actuation (config/rig.yaml): zero_effort sends nothing (the bridge switches
    the torque off on /estop and rejects effort-only commands); hold sends the hold angles."""
    h = controller()
    u = np.array([0.15, -0.05])
    h.run(0.3, u=u)
    h.estop(True)
    n = len(h.commands)
    h.run(0.1, u=u)
    assert h.mode() == MODE_ESTOP
    assert len(h.commands) == n, 'zero_effort in position actuation publishes no command'
    assert h.set('estop_action', 'hold').successful
    h.run(0.02, u=u)
    kind, values = h.commands[-1][1:]
    assert kind == 'position'
    np.testing.assert_allclose(values, hold_command(u), atol=1e-9)


def test_live_imu_and_latency_settings_reach_the_step(controller: Callable[..., Harness]) -> None:
    h = controller()
    h.run(0.3, u=(0.1, 0.0), imu=True)
    assert h.step_inputs[-1]['imu'] is not None
    assert h.set('use_imu', False).successful
    h.run(0.02, u=(0.1, 0.0), imu=True)
    assert h.step_inputs[-1]['imu'] is None
    assert h.set('use_imu', True).successful
    h.imu()
    h.t += 0.03  # the IMU sample is 30 ms old at the next cycle
    h.state((0.1, 0.0))
    assert h.step_inputs[-1]['imu'] is not None  # imu_timeout_s 0.05
    assert h.set('imu_timeout_s', 0.02).successful
    h.t += 0.01
    h.state((0.1, 0.0))
    assert h.step_inputs[-1]['imu'] is None

    # latency compensation: a sample 20 ms old moving at 1 rad/s is predicted 20 mrad on
    assert h.set('measurement_filter', 'none').successful  # u_filt is then u_pred exactly
    # each aged sample still newer than the one before (an older one would be dropped)
    h.t += 0.03
    h.state((0.1, 0.0), du=(1.0, 0.0), age_s=0.02)
    assert h.step_inputs[-1]['u'][0] == pytest.approx(0.12)
    assert h.set('latency_compensation_max_s', 0.005).successful
    h.t += 0.01
    h.state((0.1, 0.0), du=(1.0, 0.0), age_s=0.02)
    assert h.step_inputs[-1]['u'][0] == pytest.approx(0.105)
    assert h.set('latency_compensation', False).successful
    h.t += 0.01
    h.state((0.1, 0.0), du=(1.0, 0.0), age_s=0.02)
    assert h.step_inputs[-1]['u'][0] == pytest.approx(0.1)


def test_live_filter_and_spring_anchor_change_the_command(
    controller: Callable[..., Harness],
) -> None:
    h = controller()
    u, target = np.array([0.1, 0.0]), np.array([0.2, 0.05])
    h.run(1.0, u=u, reference=target)  # the blend is over: reference = target
    node = h.node

    def expected(anchor: np.ndarray) -> np.ndarray:
        out = np.zeros(4)
        kernels.servo_positions_into(
            float(anchor[0]), float(anchor[1]), node.law_tensions, node.alloc_k,
            RIG.max_bending_rad, RIG.cable_stiffness_n_per_m, node.installed_n, out,
        )  # fmt: skip
        return out

    # the angles the law asks for (before the range clamp and the slew limit; the arm here does
    # not move, so the law winds the cables up faster than the slew limit lets the output go)
    np.testing.assert_allclose(node.command_target, expected(node.u_filt), atol=1e-12)
    assert h.set('spring_anchor', 'reference').successful
    h.run(0.01, u=u, reference=target)
    np.testing.assert_allclose(node.command_target, expected(target), atol=1e-12)
    assert np.max(np.abs(expected(target) - expected(node.u_filt))) > 0.01

    # a new cutoff: the filter is rebuilt, its output continues (constant input: no step)
    before = node.u_filt.copy()
    assert h.set('filter_frequency_hz', 5.0).successful
    h.run(0.01, u=u, reference=target)
    np.testing.assert_allclose(node.u_filt, before, atol=1e-9)
    h.run(0.01, u=u + np.array([0.05, 0.0]), reference=target)
    step_5hz = node.u_filt[0] - before[0]
    assert 0.0 < step_5hz < 0.05 * 0.1, step_5hz  # 5 Hz low-pass: a small first response


# ------------------------------------------------------------------ input loss and restart
def _first_commands(h: Harness, since: int, count: int) -> list[np.ndarray]:
    values = [c[2] for c in h.commands[since:] if c[1] == 'position']
    assert len(values) >= count
    return values[:count]


#: the first command after a (re)start equals the hold command at the measured pose up to the
#: law's dynamic terms (Q (ddu_ref - nu) at e = 0, the envelope): within 10 mrad of servo angle
FIRST_BOUND_RAD = 0.01
#: the next 50 ms follow the min-jerk blend (blend_s 0.5: the offset to the plan has moved by
#: s(0.1) = 0.9 %, its acceleration ramps up from 0): for an offset of up to 0.25 rad the
#: command stays within this of the hold at the measured pose (measured 0.022 rad for 0.25 rad,
#: the commands fed no plant motion back). Without the blend the first command alone steps by
#: 0.09-0.15 rad.
EARLY_BOUND_RAD = 0.03
EARLY_COMMANDS = 5


def test_inputs_lost_stop_then_resume_bumplessly_at_the_measured_pose(
    controller: Callable[..., Harness],
) -> None:
    h = controller()
    u0, target = np.array([0.0, 0.0]), np.array([0.25, -0.1])
    h.run(1.0, u=u0, reference=target)
    # the observer dies: hold after stale_timeout_s, commands stop input_loss_stop_s later
    lost_at = h.t
    h.run(1.0)
    last_command_t = h.commands[-1][0]
    stop_after = last_command_t - lost_at
    # the state's stamp age reaches state_age_hard_s (50 ms) first: safe hold, then 0.5 s;
    # the watchdog timer runs the cycles without fresh state every second period
    print(f'last /arm/state -> last /servo/command: {stop_after:.3f} s (0.05 + 0.5 s)')
    assert 0.5 <= stop_after <= 0.05 + 0.5 + 0.03
    assert h.mode() == MODE_STOPPED
    assert h.node.hold_command is not None
    held = h.node.hold_command.copy()  # the latched hold (the published angles approach it)
    # the bridge's safe state meanwhile: the arm sags to another pose
    u1 = np.array([0.08, -0.12])
    # state back, plan still stale: still stopped (one input back is not enough)
    n = len(h.commands)
    h.run(0.1, u=u1)
    assert len(h.commands) == n and h.node.diagnostics.message.endswith(
        '(/arm/state, /planner/reference)'
    ), h.node.diagnostics.message
    # the planner is back too: commands resume from the measured pose, not the latched one
    h.run(0.2, u=u1, reference=target)
    first = _first_commands(h, n, EARLY_COMMANDS)
    hold = hold_command(u1)
    jumps = [float(np.max(np.abs(c - hold))) for c in first]
    latched = float(np.max(np.abs(held - hold)))
    print(
        f'resume: first command {jumps[0]:.4f} rad, first 5 max {max(jumps):.4f} rad from the '
        f'hold at the measured pose; the latched hold is {latched:.4f} rad from it'
    )
    assert jumps[0] < FIRST_BOUND_RAD and max(jumps) < EARLY_BOUND_RAD, jumps
    assert latched > 5 * EARLY_BOUND_RAD  # resuming the latched hold would jump
    assert h.mode() == MODE_ACTIVE and h.node.diagnostics.level == b'\x00'


def test_a_restarted_controller_starts_bumplessly(controller: Callable[..., Harness]) -> None:
    """A controller process killed (SIGKILL) and started again begins like this: no state of
    its own, the arm wherever the last commands (or the bridge) left it, the planner's plan
    arriving before or after the first state sample."""
    u, target = np.array([0.12, 0.09]), np.array([-0.1, 0.2])
    hold = hold_command(u)
    for plan_first in (False, True):
        h = controller()
        if plan_first:
            h.reference(target)
        else:  # held at the start pose until the plan comes, then blended to it
            h.run(0.1, u=u)
            assert all(np.max(np.abs(c[2] - hold)) < FIRST_BOUND_RAD for c in h.commands)
        n = len(h.commands)
        h.run(0.3, u=u, reference=target)
        first = _first_commands(h, n, EARLY_COMMANDS)
        jumps = [float(np.max(np.abs(c - hold))) for c in first]
        print(f'restart (plan first: {plan_first}): first {jumps[0]:.4f} rad, '
              f'first 5 max {max(jumps):.4f} rad')  # fmt: skip
        assert jumps[0] < FIRST_BOUND_RAD and max(jumps) < EARLY_BOUND_RAD, jumps
    # without the blend (blend_s 0, a live value) the same start steps towards the plan
    h = controller()
    assert h.set('blend_s', 0.0).successful
    h.reference(target)
    h.run(DT, u=u, reference=target)
    assert h.mode() == MODE_TAKE_UP  # the hold at the pose, ramped from the present angles
    h.run(DT, u=u, reference=target)
    assert h.mode() == MODE_ACTIVE
    # what the law asked for (the published angle is slew-limited from the present ones)
    jump = float(np.max(np.abs(h.node.command_target - hold)))
    print(f'restart without blend: first command target {jump:.4f} rad from the hold')
    assert jump > EARLY_BOUND_RAD


def test_a_restart_takes_up_the_slack_before_the_law_runs(
    controller: Callable[..., Harness],
) -> None:
    """Slack cables after a torque-off (the shafts back-driven 0.3 rad from the hold): the
    commands ramp from the present angles to the hold at the measured pose at
    command_restart_slew_rad_s with the law not stepped (it would wind up on torque that does
    not reach the arm); then the law starts at the measured state with zero integral states."""
    h = controller()
    h.ideal_servos = False
    u, target = np.array([0.1, -0.05]), np.array([0.3, 0.1])
    hold = hold_command(u)
    slack = hold - 0.3
    rate = h.node.limiter.restart_slew_rad_s
    ramp_cycles = math.ceil(0.3 / (rate * DT))
    previous = slack
    for k in range(ramp_cycles + 5):
        h.t += DT
        h.reference(target)
        message = JointState()
        message.name = ['servo_0', 'servo_1', 'servo_2', 'servo_3']
        # the shafts follow the goals (taut from the hold on), from the slack pose
        message.position = [float(x) for x in (h.commands[-1][2] if h.commands else slack)]
        h.node._on_servo_state(message)
        h.state(u)
        command = h.commands[-1][2]
        assert np.max(np.abs(command - previous)) <= rate * DT + 1e-9
        previous = command
        if k < ramp_cycles - 1:
            assert h.mode() == MODE_TAKE_UP and not h.step_inputs, k
            np.testing.assert_allclose(command, np.minimum(slack + rate * DT * (k + 1), hold))
        if h.mode() == MODE_ACTIVE:
            break
    assert h.mode() == MODE_ACTIVE, 'the law did not start after the take-up'
    assert len(h.step_inputs) == 1
    assert all(v < 1e-6 for v in _integral_states(h.node).values()), _integral_states(h.node)
    assert h.node.diagnostics.counters['take_ups'] == 1


def test_a_take_up_cut_short_by_an_output_off_spell_starts_over(
    controller: Callable[..., Harness],
) -> None:
    """A take-up, then 3 s with the bridge's output off, then on: the new ramp is timed on its
    own (the 2 s bound would otherwise end it at once and start the law on slack cables)."""
    h = controller()
    h.ideal_servos = False
    u, target = np.array([0.1, -0.05]), np.array([0.3, 0.1])
    slack = hold_command(u) - 0.3

    def cycle(follow: bool) -> None:
        h.t += DT
        h.reference(target)
        message = JointState()
        message.name = ['servo_0', 'servo_1', 'servo_2', 'servo_3']
        shafts = h.commands[-1][2] if follow and h.commands else slack
        message.position = [float(x) for x in shafts]
        h.node._on_servo_state(message)
        h.state(u)

    for _ in range(10):
        cycle(follow=True)
    assert h.mode() == MODE_TAKE_UP
    h.output(False)
    for _ in range(300):
        cycle(follow=False)
    h.output(True)
    modes = []
    for _ in range(20):
        cycle(follow=True)
        modes.append(h.mode())
    assert modes[0] == MODE_TAKE_UP and all(m == MODE_TAKE_UP for m in modes[:15]), modes
    assert h.node.diagnostics.counters['take_ups_timed_out'] == 0


# ------------------------------------------------------------------ the bridge's output gate
def hold_efforts(u: np.ndarray) -> np.ndarray:
    """The servo torques [N m] of the hold at ``u`` (torque actuation), computed independently."""
    dyn = NominalDynamics(RIG)
    static = dyn.gravity_vector(u) + dyn.elastic_force(u, np.zeros(2))
    return TensionAllocator(RIG).allocate(static).tensions_n * RIG.pulley_radius_m


def moving_reference(t: float) -> np.ndarray:
    """A plan that keeps moving (0.5 Hz circle of 0.06 rad around (0.18, -0.04) rad)."""
    w = math.pi * (t - 1000.0)
    return np.array([0.18 + 0.06 * math.cos(w), -0.04 + 0.06 * math.sin(w)])


def run_moving(h: Harness, seconds: float, u: Any) -> None:
    """``seconds`` of 10 ms periods: a new plan (moving) and a state sample at ``u`` each."""
    for _ in range(round(seconds / DT)):
        h.t += DT
        h.reference(moving_reference(h.t))
        h.state(u)


def _integral_states(node: ControllerNode) -> dict[str, float]:
    """The law's integrating states: surface integral [rad/s], adaptive gain phi_hat
    [rad/s^2], disturbance estimate (observer output) [rad/s^2]."""
    st = node.law._state_k  # type: ignore[union-attr]
    return {
        'integral': float(np.linalg.norm(st[kernels.RS_INTEGRAL : kernels.RS_INTEGRAL + 2])),
        'phi_hat': float(st[kernels.RS_PHI]),
        'd_hat': float(np.linalg.norm(st[kernels.RS_EST : kernels.RS_EST + 2])),
    }


#: gated commands are the hold at the measured pose, computed by the compiled kernel; the test
#: computes it with numpy (the same formula): equal to rounding
GATED_ATOL_RAD = 1e-9


def _estop_release_then_enable(h: Harness, gate: bool) -> dict[str, Any]:
    """Track a moving plan, /estop, release, 3 s with the bridge's output off while the plan
    keeps moving and the arm stands (sagged to u1, then pushed to u2), then the output on.
    ``gate``: the bridge's /servo/output_active reaches the controller (False: no bridge
    messages, the controller as it was before the gate). Returns what the test checks."""
    u0, u1, u2 = np.array([0.05, 0.0]), np.array([0.08, -0.12]), np.array([0.1, -0.1])
    # No /servo/joint_states here (``h`` made with servo_state_wait_s 0: no wait for them)
    run_moving(h, 1.0, u0)
    assert h.mode() == MODE_ACTIVE
    h.estop(True)
    if gate:
        h.output(False)  # the bridge: torque off at the e-stop
    run_moving(h, 0.2, u1)
    h.estop(False)  # released; the bridge stays off until ~/enable_torque
    steps_before = len(h.step_inputs)
    n_off = len(h.commands)
    run_moving(h, 1.5, u1)
    run_moving(h, 1.5, u2)
    gated = h.commands[n_off:]
    result: dict[str, Any] = {
        'gated': gated,
        'steps_while_off': len(h.step_inputs) - steps_before,
        'mode_off': h.mode(),
        'status': h.node.diagnostics.message,
        'u1': u1,
        'u2': u2,
    }
    # the operator enables: the bridge writes the newest command (the hold at u2), then says so
    last_before = h.commands[-1][2]
    if gate:
        h.output(True)
    n_on = len(h.commands)
    run_moving(h, 0.02, u2)  # the take-up's one cycle (no servo states: no ramp), the law's first
    result['states_at_enable'] = _integral_states(h.node)
    run_moving(h, 0.28, u2)
    result['after'] = [c[2] for c in h.commands[n_on:]]
    result['last_before'] = last_before
    return result


def test_output_off_holds_the_measured_pose_and_enable_restarts_bumplessly(
    controller: Callable[..., Harness],
) -> None:
    h = controller(servo_state_wait_s=0.0)
    r = _estop_release_then_enable(h, gate=True)
    u1, u2 = r['u1'], r['u2']
    # while the output is off: the hold at the CURRENT measured pose, the law not stepped
    assert r['mode_off'] == MODE_OUTPUT_OFF
    assert r['status'].startswith('servo output off'), r['status']
    assert r['steps_while_off'] == 0
    gated = r['gated']
    assert len(gated) == 300 and {kind for _, kind, _ in gated} == {'position'}
    for k, (_, _, values) in enumerate(gated):
        expected = hold_command(u1 if k < 150 else u2)
        np.testing.assert_allclose(values, expected, atol=GATED_ATOL_RAD)
    # the output on: restart at the measured state, the blend from the measured pose
    hold = hold_command(u2)
    after = r['after']
    jumps = [float(np.max(np.abs(c - hold))) for c in after[:EARLY_COMMANDS]]
    step = float(np.max(np.abs(after[0] - r['last_before'])))
    states = r['states_at_enable']
    print(
        f'\n[output gate] e-stop, release, 3 s output off (plan moving): step at enable '
        f'(first command after - last before) {step:.2e} rad; first 5 commands max '
        f'{max(jumps):.4f} rad from the hold at the measured pose; law states one period '
        f'after: |integral| {states["integral"]:.2e} rad/s, phi_hat {states["phi_hat"]:.3f}, '
        f'|d_hat| {states["d_hat"]:.2e}'
    )
    assert step < FIRST_BOUND_RAD and jumps[0] < FIRST_BOUND_RAD, jumps
    assert max(jumps) < EARLY_BOUND_RAD, jumps
    assert h.mode() == MODE_ACTIVE and h.node.diagnostics.level == b'\x00'
    assert h.node.diagnostics.counters['output_restarts'] == 1
    assert h.node.diagnostics.values['servo_output'] == 'active'
    off_s = float(h.node.diagnostics.values['servo_output_last_off_s'])
    assert off_s == pytest.approx(3.2, abs=0.02)  # e-stop -> output on again, on the fake clock

    # the same sequence without the bridge's messages: the law runs 3 s against an arm that
    # does not move, its states wind up and the command at the enable is far from the hold
    h0 = controller(servo_state_wait_s=0.0)
    r0 = _estop_release_then_enable(h0, gate=False)
    step0 = float(np.max(np.abs(r0['after'][0] - hold)))
    s0 = r0['states_at_enable']
    print(
        f'[output gate] without the gate: first command at enable {step0:.4f} rad from the hold; '
        f'|integral| {s0["integral"]:.2e} rad/s, phi_hat {s0["phi_hat"]:.3f}, '
        f'|d_hat| {s0["d_hat"]:.2e}'
    )
    assert r0['steps_while_off'] == 300
    assert step0 > 3 * EARLY_BOUND_RAD
    assert states['integral'] < 0.1 * s0['integral']
    assert states['phi_hat'] < 0.1 * s0['phi_hat'] and states['d_hat'] < 0.1 * s0['d_hat']


def test_output_off_in_torque_actuation_holds_with_efforts(
    controller: Callable[..., Harness],
) -> None:
    """The bridge takes only efforts in torque actuation: the gated hold is the servo torques
    that hold the measured pose, so an enable can write it."""
    h = controller(**{'rig.servo_actuation': 'torque'})
    u = np.array([0.1, -0.05])
    h.output(False)  # the bridge's latched start value
    steps = len(h.step_inputs)
    h.run(0.5, u=u, reference=np.array([0.2, 0.1]))
    assert h.mode() == MODE_OUTPUT_OFF and len(h.step_inputs) == steps
    assert {kind for _, kind, _ in h.commands} == {'effort'}
    np.testing.assert_allclose(h.commands[-1][2], hold_efforts(u), atol=1e-9)
    h.output(True)
    h.run(0.1, u=u, reference=np.array([0.2, 0.1]))
    assert h.mode() == MODE_ACTIVE and len(h.step_inputs) == steps + 10


def test_input_loss_still_stops_commands_while_the_output_is_off(
    controller: Callable[..., Harness],
) -> None:
    h = controller()
    u = np.array([0.05, 0.05])
    h.run(0.3, u=u, reference=u)
    h.output(False)
    h.run(0.2, u=u, reference=u)
    assert h.mode() == MODE_OUTPUT_OFF
    n = len(h.commands)
    h.run(1.0)  # the observer dies
    assert h.mode() == MODE_STOPPED and len(h.commands) < n + 60
    # everything back (state, plan, output): restart from the measured pose
    h.run(0.1, u=u, reference=u)
    assert h.mode() == MODE_OUTPUT_OFF
    h.output(True)
    m = len(h.commands)
    h.run(0.1, u=u, reference=u)
    assert h.mode() == MODE_ACTIVE
    first = _first_commands(h, m, 1)[0]
    assert float(np.max(np.abs(first - hold_command(u)))) < FIRST_BOUND_RAD


def test_a_late_state_at_the_restart_holds_the_pose_held_while_off(
    controller: Callable[..., Harness],
) -> None:
    """The output comes back while /arm/state is too old to act on: the state-age hold is at
    the pose the gated hold was commanding, not at one from before the e-stop."""
    h = controller()
    u0, u1 = np.array([0.15, 0.1]), np.array([0.02, -0.08])
    h.run(0.5, u=u0, reference=u0)
    h.output(False)
    h.run(0.5, u=u1, reference=u0)
    h.output(True)
    h.t += 0.06 + DT  # a sample still newer than the last one, but 60 ms old on arrival
    h.state(u1, age_s=0.06)  # older than state_age_hard_s (0.05 s)
    assert h.mode() == MODE_HOLD and h.node.hold_reason == 'state_age'
    np.testing.assert_allclose(h.commands[-1][2], hold_command(u1), atol=GATED_ATOL_RAD)


# ------------------------------------------------------------------ the bridge's command check
class BridgeCheck:
    """The bridge's own /servo/command check, ``DynamixelBridgeNode._validate``, called on a
    stand-in that has the three attributes it reads (``mode`` from rig.servo_actuation,
    ``torque_limit_nm``, and a bus client for the encoder range; the client opens no port
    until ``connect``). It raises ``MessageError``/``ValueError`` for what the bridge counts
    as ``commands_rejected``."""

    def __init__(self, actuation: str, protocol: int, torque_limit_nm: float) -> None:
        self.mode = ControlMode(actuation)
        self.torque_limit_nm = torque_limit_nm
        self.client = bus_client(
            '/dev/null', 1_000_000, protocol, RIG.servo_ids, torque_limit_nm=torque_limit_nm
        )

    def __call__(self, message: JointState) -> np.ndarray:
        return DynamixelBridgeNode._validate(self, message)  # type: ignore[arg-type]


class Contract:
    """Every /servo/command the node publishes, checked at once by the bridge's check for both
    Dynamixel protocols (their encoder ranges differ), per labelled segment of the run."""

    def __init__(self, h: Harness, actuation: str, torque_limit_nm: float) -> None:
        self.h = h
        self.checks = [BridgeCheck(actuation, p, torque_limit_nm) for p in (1, 2)]
        self.label = ''
        self.per_label: dict[str, list[np.ndarray]] = {}
        # position actuation: the angles asked for, before the range clamp and the slew limit
        self.targets: dict[str, list[np.ndarray]] = {}
        self.modes: dict[str, set[float]] = {}
        self.rejected: list[str] = []
        recorder = h.node.pub_command.publish

        def check(message: JointState) -> None:
            values = None
            for bridge in self.checks:
                try:
                    values = np.array(bridge(message))
                except ValueError as error:  # MessageError is a ValueError
                    kind = 'effort' if len(message.effort) else 'position'
                    self.rejected.append(f'{self.label}: {kind} {error}')
            if values is not None:
                self.per_label.setdefault(self.label, []).append(values)
                target = h.node.command_target if actuation == 'position' else values
                self.targets.setdefault(self.label, []).append(target.copy())
            recorder(message)

        h.node.pub_command.publish = check  # type: ignore[method-assign]

    def segment(self, label: str) -> None:
        self.label = label
        self.per_label.setdefault(label, [])

    def note_mode(self) -> None:
        self.modes.setdefault(self.label, set()).add(self.h.node.mode)


def _bad_reference(h: Harness) -> None:
    message = JointTrajectory()
    message.joint_names = ['bend_x', 'elbow']
    message.points.append(JointTrajectoryPoint(positions=[0.0, 0.0]))
    h.node._on_reference(message)


def _contract_run(h: Harness, c: Contract) -> dict[str, np.ndarray]:
    """Every command-producing mode in turn; returns the pose each hold segment holds."""
    u = np.array([0.12, -0.06])
    held: dict[str, np.ndarray] = {}

    def run(label: str, seconds: float, **inputs: Any) -> None:
        c.segment(label)
        for _ in range(round(seconds / DT)):
            h.run(DT, **inputs)
            c.note_mode()

    run('active: start pose held', 0.3, u=u)
    run('active: tracking', 0.5, u=u, reference=np.array([0.2, 0.05]), imu=True)
    c.segment('active: state-age blend')
    h.t += 0.03  # the aged samples below are still newer than the last fresh one
    for _ in range(5):  # older than 2 periods, younger than state_age_hard_s 0.05 s
        h.t += DT
        h.reference(np.array([0.2, 0.05]))
        h.state(u, age_s=0.03)
        c.note_mode()
    c.segment('safe hold: state_age')
    h.t += 0.03 + DT
    h.state(u, age_s=0.06)
    c.note_mode()
    held['safe hold: state_age'] = u.copy()  # the pose the law acted on last
    run('active: after state_age', 0.1, u=u, reference=u)
    run('safe hold: stale_state', 0.3)  # no state: hold from 0.2 s, stop only from 0.7 s
    held['safe hold: stale_state'] = u.copy()
    run('active: after stale_state', 0.3, u=u, reference=u)
    run('safe hold: stale_reference', 0.7, u=u)  # no plan: hold from 0.5 s
    held['safe hold: stale_reference'] = u.copy()
    run('active: after stale_reference', 0.3, u=u, reference=u)
    c.segment('safe hold: invalid_reference')
    _bad_reference(h)
    for _ in range(20):
        h.run(DT, u=u)
        c.note_mode()
    held['safe hold: invalid_reference'] = u.copy()
    run('active: after invalid_reference', 0.3, u=u, reference=u)

    spy = h.node.law.step_into

    def broken(*_args: Any) -> None:
        raise ValueError('injected step failure')

    h.node.law.step_into = broken  # type: ignore[method-assign]
    run('safe hold: control_fault', 0.01, u=u, reference=u)
    held['safe hold: control_fault'] = u.copy()
    h.node.law.step_into = spy  # type: ignore[method-assign]
    run('active: after control_fault', 0.3, u=u, reference=u)

    h.output(False)
    u_off = np.array([0.05, 0.1])  # the arm moved meanwhile: the gated hold follows it
    run('output off', 0.3, u=u_off, reference=u)
    held['output off'] = u_off.copy()
    h.output(True)
    run('active: after output off', 0.3, u=u, reference=u)

    for action in ('hold', 'zero_effort'):
        assert h.set('estop_action', action).successful
        h.estop(True)
        run(f'estop: {action}', 0.2, u=u, reference=u)
        h.estop(False)
        run(f'active: after estop {action}', 0.3, u=u, reference=u)
    held['estop: hold'] = u.copy()
    return held


MODE_OF = {
    'active': MODE_ACTIVE,
    'safe hold': MODE_HOLD,
    'output off': MODE_OUTPUT_OFF,
    'estop': MODE_ESTOP,
}


@pytest.mark.parametrize('actuation', ['position', 'torque'])
def test_every_servo_command_passes_the_bridge_check(
    controller: Callable[..., Harness], actuation: str
) -> None:
    """Each /servo/command of every mode (active, blended, each safe-hold reason, output off,
    each estop_action) is one the bridge accepts for rig.servo_actuation: efforts within
    rig.servo_torque_limit_nm in torque actuation, positions in the encoder range in position
    actuation. The holds command the static hold at the held pose in the actuation's field;
    zero_effort is torques 0 in torque actuation and no command in position actuation."""
    h = controller(**{'rig.servo_actuation': actuation})
    c = Contract(h, actuation, RIG.servo_torque_limit_nm)
    held = _contract_run(h, c)
    assert not c.rejected, c.rejected[:5]
    for label, commands in c.per_label.items():
        mode = MODE_OF[label.split(':')[0]]
        assert mode in c.modes[label], (label, c.modes[label])
        print(f'{actuation} {label}: {len(commands)} commands, modes {sorted(c.modes[label])}')
        if label == 'estop: zero_effort' and actuation == 'position':
            assert not commands, 'position actuation: zero_effort publishes nothing'
            continue
        assert commands, f'{label}: no command published'
        if label == 'estop: zero_effort':
            assert not np.any(commands), 'torque actuation: zero_effort is torques 0'
        if label in held:
            pose = held[label]
            expected = hold_efforts(pose) if actuation == 'torque' else hold_command(pose)
            # the hold asked for (the published angles approach it at command_slew_rad_s)
            np.testing.assert_allclose(c.targets[label][-1], expected, atol=1e-9, err_msg=label)
    assert int(h.node.diagnostics.counters.get('state_age_blend_cycles', 0)) >= 5
    largest = max(float(np.max(np.abs(v))) for cs in c.per_label.values() for v in cs)
    print(f'{actuation}: largest |command| {largest:.3f} (limit {RIG.servo_torque_limit_nm} N m)')


@pytest.mark.parametrize('actuation', ['position', 'torque'])
@pytest.mark.parametrize('action', ['hold', 'zero_effort'])
def test_an_estop_before_any_state_sends_only_valid_commands(
    controller: Callable[..., Harness], actuation: str, action: str
) -> None:
    """No pose to hold yet: torque actuation sends torques 0, position actuation nothing."""
    h = controller(**{'rig.servo_actuation': actuation, 'estop_action': action})
    c = Contract(h, actuation, RIG.servo_torque_limit_nm)
    c.segment('estop')
    h.estop(True)
    h.run(0.1)
    assert h.mode() == MODE_ESTOP and not c.rejected, c.rejected
    commands = c.per_label['estop']
    if actuation == 'torque':  # the watchdog timer: at least every other 10 ms period
        assert len(commands) >= 5 and not np.any(commands)
    else:
        assert not commands
    h.estop(False)
    n = len(c.per_label['estop'])
    h.run(0.05)
    assert len(c.per_label['estop']) == n, 'released without a state: nothing is commanded'


def test_hold_torques_stay_within_the_servo_limit_over_the_workspace() -> None:
    """The static hold torques over the whole bending range (to the clip at max_bending_rad and
    beyond it), as the node computes them (kernels.hold_command_into)."""
    dyn = NominalDynamics(RIG)
    fractions, masses, params = dyn.kernel_model()
    from contiro_control.controller import allocation_array

    alloc = allocation_array(RIG)
    out, angles, efforts = np.zeros(kernels.OUT_SIZE), np.zeros(4), np.zeros(4)
    largest, largest_angle = 0.0, 0.0
    for theta in np.linspace(0.0, 1.2 * RIG.max_bending_rad, 49):
        for phi in np.linspace(0.0, TWO_PI, 73):
            kernels.hold_command_into(
                theta * math.cos(phi), theta * math.sin(phi), fractions, masses, params, alloc,
                RIG.max_bending_rad, RIG.cable_stiffness_n_per_m, RIG.cable_pretension_n,
                out, angles, efforts,
            )  # fmt: skip
            largest = max(largest, float(np.max(np.abs(efforts))))
            largest_angle = max(largest_angle, float(np.max(np.abs(angles))))
    print(
        f'largest hold torque {largest:.3f} N m (limit {RIG.servo_torque_limit_nm}), '
        f'largest hold angle {largest_angle:.3f} rad'
    )
    assert largest <= RIG.servo_torque_limit_nm
    assert largest_angle < math.pi  # inside the encoder range of both protocols


@pytest.mark.parametrize('limit_nm', [0.89, 1.61])
def test_saturated_torques_at_a_low_limit_pass_the_bridge_check(
    controller: Callable[..., Harness], limit_nm: float
) -> None:
    """A torque limit below what the law and the hold at a bent pose ask for: the active
    (saturated) commands and the hold are at the limit and the bridge accepts them. The two
    limits are ones where limit / pulley radius * pulley radius rounds above the limit."""
    assert limit_nm / RIG.pulley_radius_m * RIG.pulley_radius_m > limit_nm  # the rounding case
    u = np.array([1.2, 0.3])
    need = float(np.max(np.abs(hold_efforts(u))))
    assert need > limit_nm
    h = controller(**{'rig.servo_actuation': 'torque', 'rig.servo_torque_limit_nm': limit_nm})
    c = Contract(h, 'torque', limit_nm)
    c.segment('active')
    h.run(0.3, u=u, reference=np.array([0.0, 0.0]))
    c.segment('hold')
    h.run(0.3)  # no state: safe hold at u
    assert h.node.mode == MODE_HOLD and not c.rejected, c.rejected[:3]
    assert int(h.node.diagnostics.counters['saturated_steps']) > 0
    active = np.array(c.per_label['active'])
    last = c.per_label['hold'][-1]
    print(
        f'limit {limit_nm} N m: largest active |effort| {np.max(np.abs(active)):.17g}, hold at '
        f'{u.tolist()} needs {need:.3f} N m, sent {last.round(3).tolist()}'
    )
    assert float(np.max(np.abs(last))) == pytest.approx(limit_nm)


# ------------------------------------------------------------------ servo command limits
def _servo_state(h: Harness, angles: np.ndarray) -> None:
    """/servo/joint_states as the bridge publishes it: the present shaft angles [rad]."""
    message = JointState()
    message.name = ['servo_0', 'servo_1', 'servo_2', 'servo_3']
    message.position = [float(x) for x in angles]
    message.velocity = [0.0] * 4
    message.effort = [0.0] * 4
    h.node._on_servo_state(message)


def test_rearm_with_slack_cables_ramps_from_the_present_shaft_angles(
    controller: Callable[..., Harness],
) -> None:
    """Torque off (the bridge's output off: e-stop, alarm or command timeout), the cables go
    slack and the shafts are back-driven 1.5 rad from the hold at the arm's pose; on the re-arm
    the commands start at the present shaft angles and ramp at <= command_slew_rad_s to the
    law's command, every one inside the bridge's range."""
    h = controller()
    node = h.node
    slew = float(node.get_parameter('command_restart_slew_rad_s').value)
    u = np.array([0.25, -0.1])
    hold = hold_command(u)
    present = hold + np.array([-1.5, 1.5, -1.5, 1.5])  # the slack taken by the back-driven shafts
    shafts = hold.copy()

    def cycle() -> None:
        h.t += DT
        _servo_state(h, shafts)
        h.reference(u)
        h.state(u)

    for _ in range(100):
        cycle()
        shafts[:] = h.commands[-1][2]  # torque on: the servos follow their goal
    assert h.mode() == MODE_ACTIVE
    h.output(False)
    shafts[:] = present
    for _ in range(50):
        cycle()
    assert h.mode() == MODE_OUTPUT_OFF
    h.output(True)
    n = len(h.commands)
    at_enable = shafts.copy()
    asked = []
    for _ in range(150):
        cycle()
        asked.append(node.command_target.copy())  # the law's angles before the limits
        shafts[:] = h.commands[-1][2]  # the servo tracks its goal (no faster than commanded)
    after = np.array([c[2] for c in h.commands[n:]])
    times = np.array([c[0] for c in h.commands[n:]])
    first_step = float(np.max(np.abs(after[0] - at_enable)))
    rates = np.max(np.abs(np.diff(after, axis=0)), axis=1) / np.diff(times)
    far = float(np.max(np.abs(hold - at_enable)))
    settled = next(k for k, c in enumerate(after) if np.max(np.abs(c - asked[k])) < 1e-9)
    final = float(np.max(np.abs(after[-1] - hold_command(u))))
    print(
        f'\n[slack re-arm] present shafts {far:.3f} rad from the hold at the pose; first command '
        f'{first_step:.4f} rad from the present angle (limit {slew} rad/s x {DT} s); peak command '
        f'rate {rates.max():.3f} rad/s; on the law command after {settled * DT:.2f} s; '
        f'|command| max {np.abs(after).max():.3f} rad; final {final:.2e} rad from the hold; '
        f'slew-limited cycles {node.diagnostics.counters["command_slew_limited_cycles"]}'
    )
    assert first_step <= slew * DT + 1e-12
    assert np.all(rates <= slew + 1e-9), rates.max()
    assert np.all(np.abs(after) < math.pi)
    assert far / slew - 0.05 <= settled * DT <= far / slew + 0.2
    assert final < 0.01
    assert node.diagnostics.values['command_start_from'] == 'present'
    assert node.diagnostics.counters['command_slew_limited_cycles'] >= settled - 1


def test_commands_beyond_the_encoder_range_are_clamped_and_counted(
    controller: Callable[..., Harness],
) -> None:
    """A large bend the arm does not follow (slack cables, a blocked arm): the law winds the
    cables up to its tension cap, i.e. servo angles beyond +-pi; the published ones stay inside
    the range the bridge writes, every one passes both protocols' Goal Position conversion."""
    h = controller()
    node = h.node
    u, goal = np.array([1.3, 0.0]), np.array([1.55, 0.0])
    targets: list[float] = []
    published: list[np.ndarray] = []
    for _ in range(300):
        h.t += DT
        h.reference(goal)
        h.feed_servos(u)
        h.state(u)
        targets.append(float(np.max(np.abs(node.command_target))))
        published.append(h.commands[-1][2])
    largest = float(np.max(np.abs(published)))
    print(
        f'\n[range clamp] largest target {max(targets):.3f} rad, largest published {largest:.4f}'
        f' rad, clamped cycles {node.diagnostics.counters["command_clamped_cycles"]}'
    )
    assert max(targets) > math.pi  # the case this guards
    assert largest <= math.pi - 0.01 + 1e-12
    for values in published:  # the bridge's Goal Position conversions (strict: raise outside)
        for protocol in (1, 2):
            raw = (
                du.p1_rad_to_goal_position_raw(values)
                if protocol == 1
                else du.p2_rad_to_goal_position_raw(values)
            )
            assert int(raw.min()) >= 0 and int(raw.max()) <= 4095
    assert node.diagnostics.counters['command_clamped_cycles'] > 0


def test_a_restart_far_from_the_plan_blends_no_faster_than_the_limit(
    controller: Callable[..., Harness],
) -> None:
    """An arm that sprang back while the torque was off is far from the plan when the output
    returns: the blend then takes 1.875 x distance / blend_max_speed_rad_s, not blend_s, so the
    effective reference never moves faster than that limit (min-jerk peak 1.875 x mean)."""
    ref_x = DEBUG_FIELDS.index('reference_x_rad')
    h = controller()
    limit = float(h.node.get_parameter('blend_max_speed_rad_s').value)
    plan = np.array([0.6, 0.0])
    h.run(1.0, u=plan, reference=plan)
    h.output(False)
    h.run(1.0, u=np.array([0.0, 0.0]), reference=plan)  # limp: the arm is back at straight
    n = len(h.debug)
    h.output(True)
    h.run(3.0, u=np.array([0.0, 0.0]), reference=plan)
    refs = np.array([d[ref_x : ref_x + 2] for d in h.debug[n:] if d[MODE] == 1.0])
    speed = np.linalg.norm(np.diff(refs, axis=0), axis=1) / DT
    print(f'\n[far restart] 0.6 rad from the plan: peak reference speed {speed.max():.3f} rad/s '
          f'(limit {limit}); blend {h.node.blend_duration_s:.2f} s')  # fmt: skip
    assert refs.shape[0] > 100 and np.linalg.norm(refs[0]) < 0.02  # starts at the measured pose
    assert speed.max() <= limit * 1.01
    assert h.node.blend_duration_s == pytest.approx(1.875 * 0.6 / limit, rel=0.02)
    assert np.linalg.norm(refs[-1] - plan) < 0.01  # and it arrives on the plan


def test_a_state_not_newer_than_the_one_held_is_dropped(
    controller: Callable[..., Harness],
) -> None:
    """Duplicates (a flood of copies) and samples overtaken in delivery never replace the state
    nor run a cycle; a jump back of more than ordering.STAMP_RESET_S (a looping bag) is a new
    time base."""
    h = controller()
    u = np.array([0.1, 0.0])
    h.run(1.0, u=u, reference=u)
    node = h.node
    cycles = len(h.debug)
    held = np.array(node.state[0])
    for age_s, position in ((0.0, (0.3, 0.3)), (0.005, (0.3, 0.3)), (0.5, (0.3, 0.3))):
        h.state(position, age_s=age_s + (h.t - node.state_stamp_s))  # at or before the held one
    assert len(h.debug) == cycles
    np.testing.assert_array_equal(node.state[0], held)
    assert node.diagnostics.counters['state_not_newer'] == 3
    h.state((0.3, 0.3), age_s=(h.t - node.state_stamp_s) + 2.0)  # a new time base: taken
    np.testing.assert_allclose(node.state[0], [0.3, 0.3])


def test_a_plan_not_newer_than_the_one_held_is_dropped(
    controller: Callable[..., Harness],
) -> None:
    """A late copy of an older plan (the flood case: the reference jumped 0.1-0.18 rad between
    two plans) never replaces the newer one; a plan stamped more than ordering.STAMP_RESET_S
    back is a new time base and is taken."""
    h = controller()
    u = np.array([0.1, 0.0])
    h.run(0.5, u=u, reference=u)
    node = h.node
    h.reference((0.1, 0.0), stamp_s=h.t)
    h.reference((0.2, 0.0), stamp_s=h.t + 0.05)
    seq = node.reference_seq
    h.reference((0.1, 0.0), stamp_s=h.t)  # the copy of the older plan, late
    h.reference((0.2, 0.0), stamp_s=h.t + 0.05)  # and a duplicate of the newer one
    assert node.reference_seq == seq
    assert node.diagnostics.counters['reference_not_newer'] == 2
    h.t += 0.06
    h.state(u)
    assert h.debug[-1][MODE] == 1.0
    assert h.debug[-1][DEBUG_FIELDS.index('reference_x_rad')] == pytest.approx(0.2, abs=1e-9)
    h.reference((0.3, 0.0), stamp_s=h.t - 2.0)  # a new time base: taken
    assert node.reference_seq == seq + 1
