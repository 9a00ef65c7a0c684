"""controller_node: the joint-space controller at the rig's control rate (paper Sec. 2.3).

Thin ROS wrapper around the ROS-free core (``ritsmc``, ``fntsmc``, ``allocation``,
``controller``). Every period (node clock, ``rate_hz``, default 100 Hz as on the paper's rig):

1. take the newest /arm/state (``bend_x``, ``bend_y`` position + velocity) and pass it through
   the measurement low-pass (``measurement_filter``, docs/control.md Sec. 11);
2. sample /planner/reference (``trajectory_msgs/JointTrajectory``; times = header stamp, or the
   receive time if the stamp is zero, + ``time_from_start``) at the current time;
3. run ADO-RITSMC or FNTSMC (``controller``) with the tip IMU's specific force (/tip/imu);
4. publish /servo/command (``servo_0..3``: ``position`` [rad] with ``rig.servo_actuation =
   position``, ``effort`` [N m] with ``torque``; config/rig.yaml, the value the bridge reads
   too) and /controller/debug. Every command of every mode below carries exactly that field
   (the bridge rejects the other), efforts within ``rig.servo_torque_limit_nm``.

Supervision:

* no /arm/state yet: nothing is commanded (the servos keep what they have);
* state but no reference yet: the controller holds the pose measured when it started;
* safe hold (reasons ``stale_state``, ``stale_reference``, ``invalid_reference``): the servos
  are commanded to hold the pose latched at entry with the cable tensions that balance the
  nominal gravity and backbone elasticity there (no control law, no dependence on the stale
  input): in position actuation the servo angles that wind the cables to those tensions, in
  torque actuation the servo torques (tension x pulley radius, clipped to
  ``rig.servo_torque_limit_nm``). Left only on fresh valid input: a new state sample
  (``stale_state``) or a new valid reference message (the other two);
* state age (``now - /arm/state`` sample stamp, ``controller.StateAgePolicy``): up to
  ``state_age_soft_periods`` control periods the law's command goes out as computed; from there
  to ``state_age_hard_s`` (default 50 ms) it is blended linearly towards the safe-hold command
  at the pose acted on (servo angles, or servo torques in torque actuation): the feedback fades
  out with age; at or above it the state is not acted on: safe hold (reason ``state_age``) on
  the hold command of the last pose acted on, left on the next sample younger than the hard
  bound, the law continuing without a restart;
* inputs lost (``supervision.InputLossSupervisor``): after ``input_loss_stop_s`` in safe hold
  for a stale /arm/state (``stale_state``, ``state_age``) or /planner/reference
  (``stale_reference``), /servo/command stops (the bridge's command timeout takes the servos
  to its safe state), /diagnostics reports ERROR "inputs lost: commands stopped (<topics>)",
  /controller/debug mode 4; fresh inputs restart the law at the measured state with the
  bumpless blend below. A reference that never arrived is not lost (the start pose is held);
* /estop (``std_msgs/Bool``, transient local): ``true`` latches the emergency stop until
  ``false`` is received. ``estop_action``: ``hold`` = the safe-hold command at the pose
  measured at the e-stop (servo angles in position actuation, servo torques in torque
  actuation); ``zero_effort`` = servo torques 0 in torque actuation, and in position actuation
  no /servo/command at all (a goal angle cannot say "no effort", and the bridge rejects an
  effort-only command there; the bridge itself switches the torque off on /estop). Either way
  every command sent passes the bridge's check for ``rig.servo_actuation``;
* servo output (``supervision.OutputGate``): /servo/output_active (``std_msgs/Bool``, latched,
  from the bridge) ``false`` means the bridge writes no goals (e-stop, not yet enabled, fault
  latched, bus lost, waiting for fresh commands). Then, after the e-stop check, every cycle
  publishes the safe-hold command at the CURRENT measured pose (servo angles; servo torques in
  torque actuation) so that the first goal the bridge writes on enable is where the arm is;
  the law is not stepped (its integral, adaptive gain and disturbance observer stay as they
  were and are reset at the restart) and no blend advances; /controller/debug mode 5,
  /diagnostics WARN "servo output off", ``servo_output`` off. The first cycle with the output
  active again restarts the law at the measured state with the bumpless blend below, as after
  an input loss (counted in ``output_restarts``). Before the first message the output counts
  as active: a controller without a bridge (unit tests, the topic-mode mock graph) runs as
  before. An input-loss stop still applies while the output is off;
* bumpless (re)start: the controller is reset at the measured state and the reference is
  blended from the measured pose over ``blend_s`` (min-jerk offset), so the first command equals
  the hold command up to the dynamic terms; the same blend is used when the first reference
  arrives while holding.

Parameters (``PARAMS``, docs/control.md): ``controller`` is required; ``controller``,
``rate_hz``, ``trigger`` and ``cables_preloaded`` are fixed at start (read-only); all others are
live: ``_check`` refuses a value the core's constructors refuse (with their reason) and a change
of the gains of the law that does not run, ``_apply`` puts an accepted value into what the next
cycle uses (attributes, the kernel's gain array in place, a retuned filter).

/controller/debug (``std_msgs/Float64MultiArray``), layout ``DEBUG_FIELDS`` (also in
``layout.dim[0].label``): time, sliding variable (2), disturbance estimate (2) [N m], phi_hat,
saturated (0/1), step time [us], mode (0 waiting, 1 active, 2 safe hold, 3 estop, 4 commands
stopped for lost inputs, 5 servo output off, 6 taking up the cables after a restart), tracking
error (2) [rad], effective reference (2) [rad], generalized torque (2) [N m], filtered measured
bending (2) [rad], state age [s], state weight (1 normal, 0 hold). NaN where a field has no
value (e.g. in safe hold). The 100 Hz path reuses preallocated messages and arrays, and the
control step, filter and servo angles run as compiled kernels (``kernels``).
"""

from __future__ import annotations

import array
import math
import time
from typing import Any

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory

from contiro_control import kernels
from contiro_control.allocation import TensionAllocator, position_commands
from contiro_control.command_limit import RESTART_GAP_S, ServoCommandLimiter
from contiro_control.controller import (
    SampledReference,
    StateAgePolicy,
    StateFilter,
    allocation_array,
)
from contiro_control.fntsmc import FntsmcController, FntsmcGains
from contiro_control.ritsmc import AdoRitsmcController, RitsmcGains
from contiro_control.supervision import InputLossSupervisor, OutputGate, PendingPlan, TakeUpTimer
from contiro_model.dynamics import NominalDynamics
from contiro_model.references import min_jerk
from contiro_ros_common import diagnostics as diag
from contiro_ros_common.clock_offset import StampDelayWindow
from contiro_ros_common.conversions import (
    ARM_JOINTS,
    SERVO_JOINTS,
    MessageError,
    read_joint_state,
    stamp_to_s,
)
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.ordering import NewestStampGate
from contiro_ros_common.params import (
    ParamSpec,
    declare_node_parameters,
    declare_rig_parameters,
)
from contiro_ros_common.qos import LATCHED_QOS, SENSOR_QOS, qos_for_topic

DEBUG_FIELDS = (
    't_s',
    'sliding_x',
    'sliding_y',
    'disturbance_x_nm',
    'disturbance_y_nm',
    'phi_hat',
    'saturated',
    'step_time_us',
    'mode',
    'error_x_rad',
    'error_y_rad',
    'reference_x_rad',
    'reference_y_rad',
    'torque_x_nm',
    'torque_y_nm',
    'measured_x_rad',
    'measured_y_rad',
    'state_age_s',
    'state_weight',
)
#: A (re)start of the output waits at most this long for /servo/joint_states (the present
#: shaft angles the slew limiter starts from) before it starts from the hold command [s]. A
#: restarted controller on a loaded machine took over 1 s to hear from the bridge (a CI run:
#: started from the hold, 0.62 rad from the shafts); the bridge stays in its safe state meanwhile.
PRESENT_WAIT_S = 5.0
MODE_WAITING, MODE_ACTIVE, MODE_HOLD, MODE_ESTOP = 0.0, 1.0, 2.0, 3.0
#: safe hold for lost inputs held longer than input_loss_stop_s: no /servo/command
MODE_STOPPED = 4.0
#: the servo bridge's output is off (/servo/output_active false): hold command at the measured
#: pose, the law paused
MODE_OUTPUT_OFF = 5.0
#: position actuation, after a (re)start of the output: the hold command at the measured pose,
#: ramped from the present shaft angles at command_restart_slew_rad_s (the cables' slack taken
#: up); the law starts once the ramp has reached it (at most supervision.TAKE_UP_MAX_S)
MODE_TAKE_UP = 6.0
_D = {name: i for i, name in enumerate(DEBUG_FIELDS)}

_RG = RitsmcGains.conservative()
_FG = FntsmcGains()


def _gain(name: str, default: float, description: str, minimum: float, maximum: float) -> ParamSpec:
    """A gain: live (a retune takes effect on the next cycle; the controller's state carries
    on), checked by the gain class of its law (``ControllerNode._check``)."""
    return ParamSpec(name, default, description, minimum, maximum, live=True)


#: Parameters. ``live``: applied from the next control cycle (``ControllerNode._apply``);
#: the others fix the node's structure at start and are read-only.
PARAMS = (
    ParamSpec(
        'controller',
        'ado_ritsmc',
        'control law (required: a run comparing methods must say which one it is)',
        choices=('ado_ritsmc', 'fntsmc'),
        required=True,
    ),
    ParamSpec(
        'spring_anchor',
        'measured',
        'position actuation: servo angles at the measured pose (tension exact at the sample) or '
        'at the reference pose (the cables add a passive spring toward the reference)',
        choices=('measured', 'reference'),
        live=True,
    ),
    ParamSpec('rate_hz', 100.0, 'control rate [Hz]', 10.0, 1000.0),
    ParamSpec(
        'trigger',
        'state',
        'state: compute on each fresh /arm/state (at most rate_hz; least latency), the timer '
        'only watches for stale input; timer: compute on the rate_hz timer',
        choices=('state', 'timer'),
    ),
    ParamSpec(
        'stale_timeout_s',
        0.2,
        '/arm/state older than this -> safe hold [s]',
        0.005,
        10.0,
        live=True,
    ),
    ParamSpec(
        'reference_timeout_s',
        0.5,
        'last /planner/reference older than this -> safe hold [s] (0 = never stale)',
        0.0,
        3600.0,
        live=True,
    ),
    ParamSpec(
        'reference_clock',
        'shared',
        "the planner's clock: shared (one host, or hosts in sync: plans are sampled at their "
        'stamps) | estimated (hosts not in sync: stamps mapped onto this clock by the fastest '
        "plan's receipt - stamp; contiro_ros_common.clock_offset)",
        choices=('shared', 'estimated'),
    ),
    ParamSpec(
        'clock_skew_warn_s',
        0.02,
        "WARN on /diagnostics when the planner's stamps look this far from this clock [s] "
        '(the fastest plan of the last 64 arrived before its stamp, or this long after it)',
        0.001,
        10.0,
        live=True,
    ),
    ParamSpec(
        'input_loss_stop_s',
        0.5,
        'after this long in safe hold for a lost /arm/state or /planner/reference, stop '
        'publishing /servo/command (the bridge command timeout takes over) [s]',
        0.0,
        3600.0,
        live=True,
    ),
    ParamSpec(
        'state_age_soft_periods',
        2.0,
        'state age (now - /arm/state stamp) up to this many control periods: normal control',
        0.0,
        100.0,
        live=True,
    ),
    ParamSpec(
        'state_age_hard_s',
        0.05,
        'state age at or above this: hold the last safe command; between the soft bound and '
        'this the command is blended linearly towards it [s]',
        0.001,
        10.0,
        live=True,
    ),
    ParamSpec(
        'imu_timeout_s',
        0.05,
        'tip IMU sample older than this is not used [s]',
        0.0,
        10.0,
        live=True,
    ),
    ParamSpec('use_imu', True, 'feed the tip IMU to the vibration term', live=True),
    ParamSpec(
        'latency_compensation',
        True,
        'predict /arm/state to now with its velocity (age = now - header stamp, clipped to '
        '[0, latency_compensation_max_s])',
        live=True,
    ),
    ParamSpec(
        'latency_compensation_max_s',
        0.03,
        'largest age extrapolated by the latency compensation [s]: u + age du feeds the '
        'estimated rate straight into the servo angles, a long (load-spike) age makes it a '
        'positive rate feedback',
        0.0,
        1.0,
        live=True,
    ),
    ParamSpec(
        'blend_s',
        0.5,
        'bumpless blend of the reference from the measured pose [s] (the shortest; longer when '
        'the pose is far from the plan, see blend_max_speed_rad_s)',
        0.0,
        10.0,
        live=True,
    ),
    ParamSpec(
        'blend_max_speed_rad_s',
        0.5,
        'the blend takes at least as long as moving its distance at this peak bending speed '
        '(min-jerk peak 1.875 x mean) [rad/s]: a restart far from the plan (an arm sprung back '
        'while the torque was off) must not pull the arm onto it in blend_s',
        0.01,
        10.0,
        live=True,
    ),
    ParamSpec(
        'command_slew_rad_s',
        6.0,
        'position actuation: every published servo angle moves at most this fast [rad/s] '
        '(near the MX-64 no-load 6.6 rad/s: a plausibility limit tracking does not reach)',
        0.1,
        20.0,
        live=True,
    ),
    ParamSpec(
        'servo_state_wait_s',
        PRESENT_WAIT_S,
        'position actuation: a (re)start of the output waits at most this long for '
        '/servo/joint_states (the present shaft angles the restart ramp starts from) and then '
        'starts from the hold command; nothing is sent meanwhile [s] (0: no wait, for a set-up '
        'without servo feedback)',
        0.0,
        30.0,
        live=True,
    ),
    ParamSpec(
        'command_restart_slew_rad_s',
        1.0,
        'position actuation: after each (re)start of the output the commands start from the '
        'present shaft angles (/servo/joint_states) and move at most this fast [rad/s] until '
        "they reach the law's command (cable slack taken up gently)",
        0.05,
        20.0,
        live=True,
    ),
    ParamSpec(
        'estop_action',
        'zero_effort',
        'what /estop commands: hold = the safe hold at the pose at the e-stop (angles or '
        'torques per rig.servo_actuation); zero_effort = torques 0 in torque actuation, no '
        '/servo/command in position actuation (the bridge switches the torque off)',
        choices=('zero_effort', 'hold'),
        live=True,
    ),
    ParamSpec(
        'cables_preloaded',
        True,
        'cables carry rig.cable_pretension_n at the contract servo angle (the mock does)',
    ),
    ParamSpec(
        'measurement_filter',
        'lowpass',
        'conditioning of the measured state before the control law',
        choices=('lowpass', 'notch', 'none'),
        live=True,
    ),
    ParamSpec(
        'filter_frequency_hz',
        15.0,
        'low-pass cutoff / notch centre [Hz] (below rate_hz / 2)',
        0.1,
        499.0,
        live=True,
    ),
    ParamSpec('filter_q', 0.7071067811865476, 'filter quality factor', 0.05, 50.0, live=True),
    ParamSpec(
        'filter_lead',
        True,
        'advance the filtered u by the filter group delay with the filtered rate',
        live=True,
    ),
    # ADO-RITSMC (defaults: RitsmcGains.conservative(), tuned on the mock, docs/control.md)
    _gain('gains.ado_ritsmc.c1', _RG.c1, 'surface linear e gain [1/s^2]', 0.0, 1.0e5),
    _gain('gains.ado_ritsmc.c2', _RG.c2, 'surface linear e_dot gain [1/s]', 0.0, 1.0e4),
    _gain('gains.ado_ritsmc.k1', _RG.k1, 'surface terminal e gain', 0.0, 1.0e5),
    _gain('gains.ado_ritsmc.k2', _RG.k2, 'surface terminal e_dot gain', 0.0, 1.0e4),
    _gain('gains.ado_ritsmc.terminal_ratio', _RG.terminal_ratio, 'p/q', 1.001, 1.999),
    _gain('gains.ado_ritsmc.reaching_linear_gain', _RG.reaching_linear_gain, 'K1 [1/s]', 0.0, 1e4),
    _gain(
        'gains.ado_ritsmc.sliding_gain',
        -1.0,
        'K2 [rad/s^2] (< 0: rig.ritsmc_sliding_gain)',
        -1.0,
        1e4,
    ),
    _gain(
        'gains.ado_ritsmc.observer_gain', -1.0, 'G [1/s] (< 0: rig.ado_observer_gain)', -1.0, 1e4
    ),
    _gain('gains.ado_ritsmc.adapt_step', _RG.adapt_step, 'delta [1/s^2]', 0.0, 1e4),
    _gain('gains.ado_ritsmc.adapt_leakage_per_s', _RG.adapt_leakage_per_s, 'sigma', 0.0, 1e3),
    _gain('gains.ado_ritsmc.phi_max', _RG.phi_max, 'phi_max [rad/s^2]', 0.0, 1e5),
    _gain(
        'gains.ado_ritsmc.lambda_a', _RG.lambda_a, 'observer compensation (0: ADO off)', 0.0, 1.0
    ),
    _gain(
        'gains.ado_ritsmc.reaching_horizon_s',
        float(_RG.reaching_horizon_s or -1.0),
        'T_r [s] (< 0: two control periods)',
        -1.0,
        10.0,
    ),
    _gain(
        'gains.ado_ritsmc.vibration_damping_n_s_per_m',
        _RG.vibration_damping_n_s_per_m,
        'c_v [N s/m]',
        0.0,
        1e3,
    ),
    _gain('gains.ado_ritsmc.vibration_highpass_hz', _RG.vibration_highpass_hz, '[Hz]', 0.01, 50.0),
    _gain(
        'gains.ado_ritsmc.vibration_integrator_hz', _RG.vibration_integrator_hz, '[Hz]', 0.01, 50.0
    ),
    # FNTSMC baseline
    _gain('gains.fntsmc.k1', _FG.k1, 'surface k1', 0.0, 1e4),
    _gain('gains.fntsmc.k2', _FG.k2, 'surface k2 (> 0)', 1e-6, 1e4),
    _gain('gains.fntsmc.g1', _FG.g1, 'exponent g1 (> g2)', 1.0, 10.0),
    _gain('gains.fntsmc.g2', _FG.g2, 'exponent g2 in (1, 2)', 1.001, 1.999),
    _gain('gains.fntsmc.eta1', _FG.eta1, 'linear reaching gain', 0.0, 1e4),
    _gain('gains.fntsmc.eta2', _FG.eta2, 'switching gain [rad/s^2]', 0.0, 1e4),
)


def _ritsmc_gains(p: dict[str, object]) -> RitsmcGains:
    def g(name: str) -> float:
        return float(p['gains.ado_ritsmc.' + name])  # type: ignore[arg-type]

    return RitsmcGains(
        c1=g('c1'),
        c2=g('c2'),
        k1=g('k1'),
        k2=g('k2'),
        terminal_ratio=g('terminal_ratio'),
        reaching_linear_gain=g('reaching_linear_gain'),
        sliding_gain=None if g('sliding_gain') < 0.0 else g('sliding_gain'),
        observer_gain=None if g('observer_gain') < 0.0 else g('observer_gain'),
        adapt_step=g('adapt_step'),
        adapt_leakage_per_s=g('adapt_leakage_per_s'),
        phi_max=g('phi_max'),
        lambda_a=g('lambda_a'),
        reaching_horizon_s=None if g('reaching_horizon_s') <= 0.0 else g('reaching_horizon_s'),
        vibration_damping_n_s_per_m=g('vibration_damping_n_s_per_m'),
        vibration_highpass_hz=g('vibration_highpass_hz'),
        vibration_integrator_hz=g('vibration_integrator_hz'),
    )


def _fntsmc_gains(p: dict[str, object]) -> FntsmcGains:
    def g(name: str) -> float:
        return float(p['gains.fntsmc.' + name])  # type: ignore[arg-type]

    return FntsmcGains(
        k1=g('k1'), k2=g('k2'), g1=g('g1'), g2=g('g2'), eta1=g('eta1'), eta2=g('eta2')
    )


_FILTER_PARAMETERS = ('measurement_filter', 'filter_frequency_hz', 'filter_q', 'filter_lead')


def _filter_settings(p: dict[str, Any]) -> tuple[str, float, float, float]:
    """``(kind, frequency_hz, q, sample_rate_hz)`` of the measurement filter."""
    return (
        str(p['measurement_filter']),
        float(p['filter_frequency_hz']),
        float(p['filter_q']),
        float(p['rate_hz']),
    )


class ControllerNode(Node):
    def __init__(self, **node_options: Any) -> None:
        """``node_options`` go to rclpy's Node (a test passes its own ``context``)."""
        super().__init__('controller', **node_options)
        self.rig = declare_rig_parameters(self)
        p = declare_node_parameters(self, PARAMS, apply=self._apply, check=self._check)
        self.params = p
        rig = self.rig
        self.dt_s = 1.0 / float(p['rate_hz'])
        problem = self._check(p)  # both laws' gains, the filter, the state-age bounds
        if problem is not None:
            raise StartupError(f'controller parameters: {problem}')
        if p['controller'] == 'ado_ritsmc':
            self.law: AdoRitsmcController | FntsmcController = AdoRitsmcController(
                rig, _ritsmc_gains(p)
            )
        else:
            self.law = FntsmcController(rig, _fntsmc_gains(p))
        self.filter = self._make_filter()
        # the one source of truth shared with the bridge: config/rig.yaml rig.servo_actuation
        self.actuation = rig.servo_actuation
        # the clock looked up on each call: the node's time source is the one _now_s gives
        clock = lambda: self._now_s()  # noqa: E731, PLW0108
        self.loss = InputLossSupervisor(float(p['input_loss_stop_s']), clock)
        self.gate = OutputGate(clock)  # /servo/output_active of the bridge
        # position actuation: encoder-range clamp + slew limit of every published angle
        self.limiter = ServoCommandLimiter(
            len(SERVO_JOINTS), float(p['command_slew_rad_s']), self.dt_s
        )
        self.present_buffer = np.zeros(len(SERVO_JOINTS))
        self._withheld_since_s = math.nan  # a start waiting for /servo/joint_states since
        self.command_target = np.zeros(len(SERVO_JOINTS))
        self._take_live_values(p)
        self.installed_n = rig.cable_pretension_n if p['cables_preloaded'] else 0.0
        self.dynamics = NominalDynamics(rig)
        self.allocator = TensionAllocator(rig)

        # inputs (latest values)
        self.state: tuple[np.ndarray, np.ndarray] | None = None
        self.state_rx_s = -math.inf
        self.state_stamp_s = -math.inf
        self.state_order = NewestStampGate()  # /arm/state: only samples newer than the held one
        self.reference_order = NewestStampGate()  # /planner/reference: the same for plans
        # receipt - stamp of the plans: the planner host's clock seen from here (two hosts)
        self.reference_delays = StampDelayWindow()
        self.pending_plan: PendingPlan[SampledReference] = PendingPlan()
        self.reference_clock_estimated = p['reference_clock'] == 'estimated'
        self.state_seq = 0
        self.imu: np.ndarray | None = None
        self.imu_rx_s = -math.inf
        self.reference: SampledReference | None = None
        self.reference_rx_s = -math.inf
        self.reference_seq = 0
        self.reference_problem = ''
        self.estop = False

        # supervisor
        self.mode = MODE_WAITING
        self.hold_reason = ''
        self.hold_pose: np.ndarray | None = None
        self.hold_state_seq = -1
        self.hold_reference_seq = -1
        # the latched safe hold: servo angles [rad] and servo torques [N m] (the one the
        # actuation takes is sent)
        self.hold_command: np.ndarray | None = None
        self.hold_command_effort: np.ndarray | None = None
        self.estop_efforts = np.zeros(4)
        self.torque_limit_nm = float(rig.servo_torque_limit_nm)
        self.start_pose: np.ndarray | None = None  # reference when there is none
        self.blend_offset = np.zeros(2)
        self.blend_t0 = 0.0
        self.blend_duration_s = 0.0  # of the blend in progress: blend_s or longer [s]
        self.had_reference = False
        self.last_ref = np.zeros(2)
        self.step_times_us = np.zeros(100)
        self.step_count = 0
        self.state_age_max_s = 0.0
        self.state_weight_min = 1.0
        # state-age degradation: the pose of the last state the law acted on
        self.safe_pose: np.ndarray | None = None
        self.kernel_model = self.dynamics.kernel_model()
        self.hold_scratch = np.zeros(kernels.OUT_SIZE)
        self.hold_angles = np.zeros(4)
        self.hold_efforts = np.zeros(4)
        # the hold at the current measured pose while the bridge's output is off
        self.gate_scratch = np.zeros(kernels.OUT_SIZE)
        self.gate_angles = np.zeros(4)
        self.gate_efforts = np.zeros(4)
        self.resume_without_reset = False
        self.take_up = TakeUpTimer()  # MODE_TAKE_UP: per restart ramp of the limiter
        self.mode_stopped_reported = 0  # InputLossSupervisor.stops already logged
        self.lost_reported = ''
        self.lost_message = ''

        # preallocated per-cycle buffers (the 100 Hz path allocates nothing of its own)
        self.alloc_k = allocation_array(rig)
        self.law_out = np.zeros(kernels.OUT_SIZE)
        self.u_pred = np.zeros(2)
        self.u_filt = np.zeros(2)
        self.du_filt = np.zeros(2)
        self.ref_buffer = np.zeros(6)  # u, du, ddu of the effective reference
        self.ref_u = self.ref_buffer[0:2]
        self.ref_du = self.ref_buffer[2:4]
        self.ref_ddu = self.ref_buffer[4:6]
        self.blending = False
        self.state_u = np.zeros(2)
        self.state_du = np.zeros(2)
        self.state_pair = (self.state_u, self.state_du)
        self.imu_buffer = np.zeros(3)
        self.law_tensions = self.law_out[kernels.OUT_TENSIONS : kernels.OUT_TENSIONS + 4]
        self.law_servo = self.law_out[kernels.OUT_SERVO : kernels.OUT_SERVO + 4]
        self._last_command_ns = -(2**62)  # the newest /servo/command stamp [ns]
        self.msg_position = JointState()
        self.msg_position.name = list(SERVO_JOINTS)
        self.msg_position.position = array.array('d', bytes(8 * 4))
        self.msg_effort = JointState()
        self.msg_effort.name = list(SERVO_JOINTS)
        self.msg_effort.effort = array.array('d', bytes(8 * 4))
        self.msg_debug = Float64MultiArray()
        self.msg_debug.layout.dim = [
            MultiArrayDimension(label=','.join(DEBUG_FIELDS), size=len(DEBUG_FIELDS), stride=1)
        ]
        self.msg_debug.data = array.array('d', [math.nan] * len(DEBUG_FIELDS))
        # numpy views on the messages' buffers: kernels write the values in place
        self.debug_values = np.frombuffer(self.msg_debug.data, dtype=np.float64)
        self.command_position = np.frombuffer(self.msg_position.position, dtype=np.float64)
        self.command_effort = np.frombuffer(self.msg_effort.effort, dtype=np.float64)

        self.pub_command = self.create_publisher(
            JointState, '/servo/command', qos_for_topic('/servo/command')
        )
        self.pub_debug = self.create_publisher(
            Float64MultiArray, '/controller/debug', qos_for_topic('/controller/debug')
        )
        self.create_subscription(
            JointState, '/arm/state', self._on_state, qos_for_topic('/arm/state')
        )
        self.create_subscription(Imu, '/tip/imu', self._on_imu, SENSOR_QOS)
        self.create_subscription(
            JointTrajectory,
            '/planner/reference',
            self._on_reference,
            qos_for_topic('/planner/reference'),
        )
        self.create_subscription(Bool, '/estop', self._on_estop, LATCHED_QOS)
        self.create_subscription(
            JointState,
            '/servo/joint_states',
            self._on_servo_state,
            qos_for_topic('/servo/joint_states'),
        )
        self.create_subscription(
            Bool,
            '/servo/output_active',
            self._on_output_active,
            qos_for_topic('/servo/output_active'),
        )
        self.diagnostics = diag.DiagnosticsReporter(self, hardware_id='controller')
        self.diagnostics.set_value('servo_output', self.gate.state_text)
        self.diagnostics.count('output_restarts', 0)
        for key in ('command_clamped_cycles', 'command_slew_limited_cycles', 'command_starts'):
            self.diagnostics.count(key, 0)
        self.diagnostics.set_value('command_start_from', '')
        self.diagnostics.set_value('controller', p['controller'])
        self.diagnostics.set_value('actuation', self.actuation)
        self.diagnostics.set_status(diag.WARN, 'waiting for /arm/state')
        self.event_driven = p['trigger'] == 'state'
        self.last_cycle_s = -1.0e9
        self.cycle_state_stamp_s = -1.0e9  # stamp of the /arm/state the last event cycle used
        self.diagnostics.set_value('trigger', p['trigger'])
        # Load the compiled kernels before the first cycle (numba's on-disk cache: ~0.5 s; a
        # fresh machine compiles for seconds), not inside it.
        self.law.warm_up()
        self.filter.warm_up()
        self.limiter.warm_up()
        SampledReference([0.0, 1.0], np.zeros((2, 2)), np.zeros((2, 2))).sample_into(
            0.5, self.ref_buffer
        )
        SampledReference([0.0, 1.0], np.zeros((2, 2))).sample_into(0.5, self.ref_buffer)
        kernels.servo_positions_into(
            0.0, 0.0, np.zeros(4), self.alloc_k, 1.0, 1.0, 0.0, np.zeros(4)
        )
        self.safe_pose = np.zeros(2)
        self._safe_hold()
        self.safe_pose = None
        self.create_timer(self.dt_s, self._on_timer)

    # ------------------------------------------------------------------ helpers
    def _make_filter(self, p: dict[str, Any] | None = None) -> StateFilter:
        v = self.params if p is None else p
        return StateFilter(*_filter_settings(v), lead=bool(v['filter_lead']))

    # ------------------------------------------------------------------ live parameters
    def _check(self, changed: dict[str, Any]) -> str | None:
        """Why the values ``changed`` (merged over the current ones) cannot be used, or None.

        Builds what the core would build from them, so a value its constructors refuse (gains,
        filter, state-age bounds) is refused here with their reason and nothing is applied.
        A live change of the other law's gains is refused: it would be accepted and ignored.
        """
        v = {**self.params, **changed}
        inactive = 'gains.fntsmc.' if v['controller'] == 'ado_ritsmc' else 'gains.ado_ritsmc.'
        if changed is not self.params:
            # refused: what can never take effect in this process (values that a live switch
            # can bring into use later, e.g. filter_q under measurement_filter none, are kept)
            unused = sorted(name for name in changed if name.startswith(inactive))
            if unused:
                return (
                    f'{unused[0]} is not used: this controller runs {v["controller"]} '
                    '(controller is fixed at start)'
                )
            if 'spring_anchor' in changed and self.rig.servo_actuation == 'torque':
                return 'spring_anchor is not used: rig.servo_actuation is torque'
        try:
            _ritsmc_gains(v)
            _fntsmc_gains(v)
            StateFilter(*_filter_settings(v), lead=bool(v['filter_lead']))
            StateAgePolicy.for_period(
                self.dt_s, float(v['state_age_hard_s']), float(v['state_age_soft_periods'])
            )
        except ValueError as error:
            return str(error)
        return None

    def _apply(self, changed: dict[str, Any]) -> None:
        """A live change (already checked): from the next cycle on the loop uses it."""
        self.params.update(changed)
        v = self.params
        if any(name.startswith('gains.') for name in changed):
            if isinstance(self.law, AdoRitsmcController):
                self.law.set_gains(_ritsmc_gains(v))
            else:
                self.law.set_gains(_fntsmc_gains(v))
        if any(name in changed for name in _FILTER_PARAMETERS):
            self.filter = self.filter.retuned(*_filter_settings(v), lead=bool(v['filter_lead']))
        blend_changed = {'blend_s', 'blend_max_speed_rad_s'} & set(changed)
        old_duration = self.blend_duration_s
        self.loss.stop_after_s = float(v['input_loss_stop_s'])
        self._take_live_values(v)
        if blend_changed and self.blending and old_duration > 0.0:
            # keep the blend's progress: the reference does not step
            tau = (self._now_s() - self.blend_t0) / old_duration
            self.blend_duration_s = self._blend_duration(self.blend_offset)
            self.blend_t0 = self._now_s() - tau * self.blend_duration_s
        self.get_logger().info(
            'parameters changed: ' + ', '.join(f'{k} = {changed[k]!r}' for k in sorted(changed))
        )
        self.diagnostics.count('parameter_changes')

    def _take_live_values(self, v: dict[str, Any]) -> None:
        """The live values the 100 Hz path reads, as plain attributes (no dict look-ups)."""
        self.age_policy = StateAgePolicy.for_period(
            self.dt_s, float(v['state_age_hard_s']), float(v['state_age_soft_periods'])
        )
        self.stale_timeout_s = float(v['stale_timeout_s'])
        self.reference_timeout_s = float(v['reference_timeout_s'])
        self.clock_skew_warn_s = float(v['clock_skew_warn_s'])
        self.imu_timeout_s = float(v['imu_timeout_s'])
        self.use_imu = bool(v['use_imu'])
        self.latency_compensation = bool(v['latency_compensation'])
        self.latency_compensation_max_s = float(v['latency_compensation_max_s'])
        self.blend_s = float(v['blend_s'])
        self.blend_max_speed_rad_s = float(v['blend_max_speed_rad_s'])
        self.estop_hold = v['estop_action'] == 'hold'
        self.limiter.slew_rad_s = float(v['command_slew_rad_s'])
        self.limiter.restart_slew_rad_s = float(v['command_restart_slew_rad_s'])
        self.servo_state_wait_s = float(v['servo_state_wait_s'])
        self.anchor_reference = v['spring_anchor'] == 'reference'

    def _now_s(self) -> float:
        return float(self.get_clock().now().nanoseconds) * 1e-9

    # ------------------------------------------------------------------ callbacks
    def _read_state(self, message: JointState) -> None:
        """Copy ``(u, du)`` into the preallocated state arrays; MessageError if unusable.

        The observer's layout (``bend_x, bend_y`` in order) is read field by field without new
        arrays; any other layout goes through ``read_joint_state`` (same checks, same errors).
        """
        names = message.name
        position = message.position
        velocity = message.velocity
        if (
            len(names) == 2
            and names[0] == ARM_JOINTS[0]
            and names[1] == ARM_JOINTS[1]
            and len(position) == 2
            and len(velocity) == 2
            and len(message.effort) in (0, 2)
        ):
            p0, p1, v0, v1 = position[0], position[1], velocity[0], velocity[1]
            if not (math.isfinite(p0) and math.isfinite(p1)):
                raise MessageError(f'non-finite position: {[p0, p1]}')
            if not (math.isfinite(v0) and math.isfinite(v1)):
                raise MessageError(f'non-finite velocity: {[v0, v1]}')
            if len(message.effort) and not all(math.isfinite(x) for x in message.effort):
                raise MessageError(f'non-finite effort: {list(message.effort)}')
            u, du = self.state_u, self.state_du
            u[0] = p0
            u[1] = p1
            du[0] = v0
            du[1] = v1
            return
        pos, vel, _effort = read_joint_state(message, ARM_JOINTS)
        if pos is None or vel is None:
            raise MessageError('position and velocity are required')
        self.state_u[:] = pos
        self.state_du[:] = vel

    def _on_state(self, message: JointState) -> None:
        stamp = stamp_to_s(message.header.stamp)
        # A sample not newer than the one held (a duplicate, or one overtaken in delivery) is
        # dropped before it is parsed into the state buffer: acting on it would step the
        # state back in time (contiro_ros_common.ordering; a long jump back is a new time base).
        if not self.state_order.offer(stamp):
            self.diagnostics.count('state_not_newer')
            return
        try:
            self._read_state(message)
        except MessageError as error:
            self.diagnostics.count('state_rejected')
            self.diagnostics.error(f'/arm/state: {error}')
            return
        self.state = self.state_pair
        self.state_rx_s = self._now_s()
        self.state_stamp_s = stamp if stamp > 0.0 else self.state_rx_s
        self.state_seq += 1
        self.diagnostics.tick('state')
        # One cycle per sensor period, judged by the samples' stamps: judged by arrival time, a
        # sample that arrives a little early after a late one was skipped and the command
        # period doubled. Samples closer than half a period (a faster source) are dropped; a
        # stamp that jumps back (a replayed bag looping) counts as new.
        gap_s = abs(self.state_stamp_s - self.cycle_state_stamp_s)
        if self.event_driven and gap_s >= 0.5 * self.dt_s:
            self.cycle_state_stamp_s = self.state_stamp_s
            self._guarded_cycle(self.state_rx_s)

    def _on_imu(self, message: Imu) -> None:
        a = message.linear_acceleration
        x, y, z = a.x, a.y, a.z
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            self.diagnostics.count('imu_rejected')
            return
        values = self.imu_buffer
        values[0] = x
        values[1] = y
        values[2] = z
        self.imu = values
        self.imu_rx_s = self._now_s()

    def _on_reference(self, message: JointTrajectory) -> None:
        # A plan not newer than the one held (a duplicate, or one overtaken in delivery) is
        # dropped unparsed: a late copy of an older plan replaced the newer one, and the
        # reference jumped between the two (0.1-0.18 rad apart in the flood case).
        stamp_s = stamp_to_s(message.header.stamp)
        if not self.reference_order.offer(stamp_s):
            self.diagnostics.count('reference_not_newer')
            return
        now = self._now_s()
        self.reference_delays.record(stamp_s, now)
        start = self._plan_start_s(stamp_s, now)
        try:
            reference = self._parse_reference(message, start)
        except (MessageError, ValueError) as error:
            self.reference = None
            self.pending_plan.clear()
            self.reference_problem = str(error)
            self.reference_seq += 1
            self.diagnostics.count('reference_rejected')
            self.diagnostics.error(f'/planner/reference: {error}')
            return
        # a plan stamped ahead (its solve charged to end then) waits; the last one runs on
        ready = self.pending_plan.offer(reference, start, now)
        if ready is not None:
            self.reference = ready
        self.reference_problem = ''
        self.reference_rx_s = now
        self.reference_seq += 1
        self.diagnostics.tick('reference')

    def _plan_start_s(self, stamp_s: float, now_s: float) -> float:
        """When a plan starts on this clock: its stamp (now for an unstamped one), mapped from
        the planner's clock with ``reference_clock: estimated``."""
        if stamp_s == 0.0:
            return now_s
        if self.reference_clock_estimated and self.reference_delays.count:
            return stamp_s + self.reference_delays.offset_s()
        return stamp_s

    def _parse_reference(self, message: JointTrajectory, start: float) -> SampledReference:
        names = list(message.joint_names)
        if sorted(names) != sorted(ARM_JOINTS) or len(names) != 2:
            raise MessageError(f'joint_names must be {list(ARM_JOINTS)}, got {names}')
        order = [names.index(n) for n in ARM_JOINTS]
        if not message.points:
            raise MessageError('no trajectory points')
        times, pos, vel, acc = [], [], [], []
        for k, point in enumerate(message.points):
            if len(point.positions) != 2:
                raise MessageError(f'point {k}: {len(point.positions)} positions for 2 joints')
            times.append(start + stamp_to_s(point.time_from_start))
            pos.append([point.positions[i] for i in order])
            vel.append([point.velocities[i] for i in order] if len(point.velocities) == 2 else None)
            acc.append(
                [point.accelerations[i] for i in order] if len(point.accelerations) == 2 else None
            )
        du = None if any(v is None for v in vel) else vel
        ddu = None if any(a is None for a in acc) else acc
        return SampledReference(times, pos, du, ddu, self.rig.max_bending_rad)

    def _on_output_active(self, message: Bool) -> None:
        """/servo/output_active (the bridge, latched): whether it writes goals now."""
        active = bool(message.data)
        if active == self.gate.active:
            return
        self.gate.set_output(active)
        self.diagnostics.set_value('servo_output', self.gate.state_text)
        off_s = self.gate.last_off_s
        if active and off_s is not None:
            self.diagnostics.set_value('servo_output_last_off_s', f'{off_s:.2f}')
        self.get_logger().info(f'/servo/output_active: {self.gate.state_text}')

    def _on_servo_state(self, message: JointState) -> None:
        """/servo/joint_states (the bridge): the present shaft angles, where the slew limiter
        starts after a (re)start of the output. Another layout or a non-finite angle is
        ignored (the limiter then starts from the hold command)."""
        names = message.name
        position = message.position
        if len(position) != len(SERVO_JOINTS) or len(names) != len(SERVO_JOINTS):
            return
        buffer = self.present_buffer
        for i, name in enumerate(SERVO_JOINTS):
            if names[i] != name:
                return
            buffer[i] = position[i]
        self.limiter.set_present(buffer, self._now_s())

    def _on_estop(self, message: Bool) -> None:
        if bool(message.data) and not self.estop:
            self.get_logger().warning('/estop: emergency stop latched')
            self.diagnostics.count('estops')
        elif not message.data and self.estop:
            self.get_logger().info('/estop released')
        self.estop = bool(message.data)

    # ------------------------------------------------------------------ commands
    def _publish_command(self, values: np.ndarray, kind: str) -> None:
        """/servo/command from the preallocated message of ``kind`` (values copied in).

        Torques are clipped to ``rig.servo_torque_limit_nm``: the allocator caps the tensions
        at limit / pulley radius, and that product times the radius can come out one rounding
        step above the limit (e.g. 0.89 N m with a 12 mm pulley), which the bridge's strict
        check would reject; the clip changes nothing else."""
        if kind == 'torque':
            message, view = self.msg_effort, self.command_effort
        else:
            message, view = self.msg_position, self.command_position
        if values is not view:
            view[:] = values
        ns = self.get_clock().now().nanoseconds
        # Stamps strictly increase: on sim time two cycles can run on one /clock reading (the
        # state's bytes beat the clock update), and the bridge drops a command not newer
        # than the last; a jump back of more than 1 s is a new time base (a bag looping).
        last_ns = self._last_command_ns
        if last_ns - 1_000_000_000 < ns <= last_ns:
            ns = last_ns + 1
        self._last_command_ns = ns
        if kind == 'torque':
            np.clip(view, -self.torque_limit_nm, self.torque_limit_nm, out=view)
        else:
            now = self._now_s()
            if self._withhold_start(now):
                return
            self._limit_positions(view, now)
        message.header.stamp.sec = ns // 1_000_000_000
        message.header.stamp.nanosec = ns % 1_000_000_000
        self.pub_command.publish(message)

    def _withhold_start(self, now: float) -> bool:
        """True while a (re)start of the output waits for the present shaft angles.

        The limiter ramps from where the shafts are; a restarted controller process that has not
        yet received /servo/joint_states would otherwise start from the hold command, which may
        be far from them (slack cables after a torque-off), and the servo would snap there. Up
        to ``servo_state_wait_s`` nothing is sent (the bridge stays in its safe state); after
        that the limiter starts from the hold command (a set-up without /servo/joint_states).
        Not shortened when no publisher is seen: a restarted process on a loaded machine took
        over 1 s to discover the bridge at all (a CI run: started from the hold, 0.61 rad from
        the shafts)."""
        limiter = self.limiter
        if limiter.primed and now - limiter.last_s <= RESTART_GAP_S:
            self._withheld_since_s = math.nan
            return False
        if limiter.present_known(now):
            self._withheld_since_s = math.nan
            return False
        if self.servo_state_wait_s <= 0.0:
            return False
        if math.isnan(self._withheld_since_s):
            self._withheld_since_s = now
            self.diagnostics.count('command_starts_waiting_for_servo_states')
        return now - self._withheld_since_s < self.servo_state_wait_s

    def _limit_positions(self, view: np.ndarray, now: float) -> None:
        """Angles into the bridge's range, at most ``command_slew_rad_s`` from the last one
        (``ServoCommandLimiter``), counted on /diagnostics (not while the output is off: the
        bridge does not write those, and each starts over from the present angles)."""
        limiter = self.limiter
        starts = limiter.starts
        self.command_target[:] = view  # what the law / hold asked for (before the limits)
        flags = limiter.apply(view, now)
        if self.mode == MODE_OUTPUT_OFF:
            return
        if limiter.starts != starts:
            self.diagnostics.count('command_starts')
            self.diagnostics.set_value(
                'command_start_from', 'present' if limiter.started_from_present else 'hold'
            )
        if flags & 1:
            self.diagnostics.count('command_clamped_cycles')
        if flags & 2:
            self.diagnostics.count('command_slew_limited_cycles')

    def _publish_hold(self) -> None:
        """The latched safe-hold command (``hold_command`` / ``hold_command_effort``)."""
        assert self.hold_command is not None and self.hold_command_effort is not None
        self._publish_hold_values(self.hold_command, self.hold_command_effort)

    def _publish_hold_values(self, angles: np.ndarray, efforts: np.ndarray) -> None:
        """A hold command in what the bridge takes for ``rig.servo_actuation``: the servo
        angles in position actuation, the servo torques in torque actuation."""
        self._publish_command(efforts if self.actuation == 'torque' else angles, self.actuation)

    def _hold_for(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(servo angles [rad], servo torques [N m])`` holding ``u`` against the static load."""
        theta = float(np.linalg.norm(u))
        if theta > self.rig.max_bending_rad:
            u = u * (self.rig.max_bending_rad / theta)
        static = self.dynamics.gravity_vector(u) + self.dynamics.elastic_force(u, np.zeros(2))
        tensions = self.allocator.allocate(static).tensions_n
        angles = position_commands(u, self.rig, tensions, installed_tension_n=self.installed_n)
        return angles, tensions * self.rig.pulley_radius_m

    def _safe_hold(self) -> tuple[np.ndarray, np.ndarray]:
        """``(servo angles, servo torques)`` (preallocated, overwritten by the next call): the
        safe-hold command at the pose of the last state the law acted on (compiled
        ``kernels.hold_command_into``, the same as :meth:`_hold_for`)."""
        pose = self.safe_pose if self.safe_pose is not None else self._measured_pose()
        fr, ms, par = self.kernel_model
        kernels.hold_command_into(
            float(pose[0]), float(pose[1]), fr, ms, par, self.alloc_k,
            self.rig.max_bending_rad, self.rig.cable_stiffness_n_per_m, self.installed_n,
            self.hold_scratch, self.hold_angles, self.hold_efforts,
        )  # fmt: skip
        return self.hold_angles, self.hold_efforts

    def _publish_debug_mode(self, now: float, mode: float) -> None:
        """/controller/debug of a cycle without control law: time, mode, state age/weight."""
        values = self.debug_values
        values.fill(math.nan)
        values[_D['t_s']] = now
        values[_D['mode']] = mode
        if self.state is not None:
            age = now - self.state_stamp_s
            values[_D['state_age_s']] = age
            values[_D['state_weight']] = self.age_policy.weight(age)
        self.pub_debug.publish(self.msg_debug)

    def _enter_hold(self, reason: str, now: float) -> None:
        if self.mode != MODE_HOLD or self.hold_reason != reason:
            if reason == 'state_age':  # can recur under load: one line a second at most
                self.get_logger().warning(f'safe hold: {reason}', throttle_duration_sec=1.0)
            else:
                self.get_logger().warning(f'safe hold: {reason}')
            self.diagnostics.count(f'safe_hold_{reason}')
        if self.mode != MODE_HOLD:
            assert self.state is not None
            # a state-age hold from active control continues the law (no restart) on fresh state
            self.resume_without_reset = reason == 'state_age' and self.mode == MODE_ACTIVE
            if reason == 'state_age' and self.safe_pose is not None:
                # the command the blend was fading towards: the hold at the last pose acted on
                self.hold_pose = self.safe_pose.copy()
                angles, efforts = self._safe_hold()
                self.hold_command, self.hold_command_effort = angles.copy(), efforts.copy()
            else:
                pose = self._measured_pose()
                self.hold_pose = pose
                self.hold_command, self.hold_command_effort = self._hold_for(pose)
        elif reason != 'state_age':
            self.resume_without_reset = False
        self.mode = MODE_HOLD
        self.hold_reason = reason
        self.hold_state_seq = self.state_seq
        self.hold_reference_seq = self.reference_seq
        self.diagnostics.set_status(diag.WARN, f'safe hold: {reason}')
        self.diagnostics.set_value('safe_hold_reason', reason)

    def _measured_pose(self) -> np.ndarray:
        assert self.state is not None
        return np.asarray(self.state[0], dtype=np.float64).copy()

    # ------------------------------------------------------------------ the control period
    def _on_timer(self) -> None:
        now = self._now_s()
        # Event-driven: the state callback runs the cycles; the timer steps in only when no
        # cycle ran for 1.5 periods (no fresh state), so stale input still reaches safe hold.
        if self.event_driven and now - self.last_cycle_s < 1.5 * self.dt_s:
            return
        self._guarded_cycle(now)

    def _guarded_cycle(self, now: float) -> None:
        """:meth:`_cycle`, quiet when SIGINT/SIGTERM shuts the context down meanwhile.

        rclpy's signal handler shuts the context down between two callbacks or during one; a
        publish then fails with "publisher's context is invalid". That is the shutdown, not a
        fault (the servos keep their last command): return instead of letting the executor log
        a FATAL exception. Any other failure, or one while the context is fine, propagates.
        """
        if not self.context.ok():
            return
        try:
            self._cycle(now)
        except Exception:
            if self.context.ok():
                raise

    def _cycle(self, now: float) -> None:
        self.last_cycle_s = now
        self.diagnostics.tick('cycles')
        if self.pending_plan.waiting:
            due = self.pending_plan.due(now)
            if due is not None:
                self.reference = due
        if self.estop:
            self._estop_cycle(now)
            return
        if self.state is None:
            self.mode = MODE_WAITING
            self.diagnostics.set_status(diag.WARN, 'waiting for /arm/state')
            return
        reason = self._hold_reason(now)
        decision = self.loss.update(reason)
        if decision.restart:
            # commands were stopped: the servos were the bridge's meanwhile, so neither the
            # latched hold nor the law's state is valid; start over at the measured state
            self.get_logger().info('inputs back: commanding again from the measured pose')
            self.mode = MODE_WAITING
            self.resume_without_reset = False
            self.limiter.restart()
        gate = self.gate.update()
        if gate.restart:
            # the bridge writes again: the arm was not under this law meanwhile, so restart
            # at the measured state with the blend (the same as after an input loss)
            self.get_logger().info('servo output active: restarting from the measured pose')
            self.diagnostics.count('output_restarts')
            self.mode = MODE_WAITING
            self.resume_without_reset = False
            self.limiter.restart()
        if gate.gated:
            if not decision.publish:
                self._inputs_lost_cycle(now)
                return
            self._output_off_cycle(now, reason)
            return
        if reason:
            self._enter_hold(reason, now)
            if not decision.publish:
                self._inputs_lost_cycle(now)
                return
            self._publish_hold()
            self._publish_debug_mode(now, MODE_HOLD)
            return
        if self.mode == MODE_HOLD and self.hold_reason == 'state_age' and self.resume_without_reset:
            # fresh state after a state-age hold: the law continues where it was
            self.mode = MODE_ACTIVE
            self.hold_reason = ''
            self.diagnostics.set_value('safe_hold_reason', '')
            self.diagnostics.set_status(diag.OK, 'active')
        if self.mode != MODE_ACTIVE:
            if self._take_up_cycle(now):
                return
            self._start(now)
        self._active_cycle(now)

    def _take_up_cycle(self, now: float) -> bool:
        """Position actuation after a (re)start of the output: while the slew limiter ramps
        from the present shaft angles (slack cables after a torque-off), command the hold at the
        measured pose and do not step the law; True while this lasts (supervision.TakeUpTimer:
        why, and the bound). The law then starts at the measured state with the bumpless blend.
        """
        if self.actuation == 'torque':
            return False
        limiter, timer = self.limiter, self.take_up
        started, timed_out = timer.taken_up, timer.timed_out
        holds = timer.holds(now, limiter.primed, limiter.catching_up, limiter.starts)
        if timer.taken_up != started:
            self.diagnostics.count('take_ups')
        if timer.timed_out != timed_out:
            self.diagnostics.count('take_ups_timed_out')
        if not holds:
            return False
        self._hold_measured_pose()
        self._publish_command(self.gate_angles, 'position')
        self.mode = MODE_TAKE_UP
        self._publish_debug_mode(now, MODE_TAKE_UP)
        return True

    def _hold_measured_pose(self) -> None:
        """The hold command at the measured pose into ``gate_angles`` / ``gate_efforts``; that
        pose becomes the safe pose (a state-age hold right after a restart holds this one)."""
        assert self.state is not None
        u = self.state[0]
        if self.safe_pose is None:
            self.safe_pose = np.zeros(2)
        self.safe_pose[:] = u
        fr, ms, par = self.kernel_model
        kernels.hold_command_into(
            float(u[0]), float(u[1]), fr, ms, par, self.alloc_k,
            self.rig.max_bending_rad, self.rig.cable_stiffness_n_per_m, self.installed_n,
            self.gate_scratch, self.gate_angles, self.gate_efforts,
        )  # fmt: skip

    def _output_off_cycle(self, now: float, reason: str) -> None:
        """The bridge does not write goals (``OutputGate``): command the safe hold at the
        current measured pose, so the first goal it writes on enable is where the arm is; the
        law is not stepped (its integral, adaptive and observer states cannot wind up) and no
        blend runs; the next active cycle restarts at the measured state."""
        assert self.state is not None
        if self.mode != MODE_OUTPUT_OFF:
            self.get_logger().warning(
                'servo output off (/servo/output_active false): holding the measured pose, '
                'control law paused'
            )
            self.diagnostics.count('output_off_periods')
            self.diagnostics.set_value('safe_hold_reason', '')
        self.mode = MODE_OUTPUT_OFF
        self.hold_reason = ''
        self.resume_without_reset = False
        self._hold_measured_pose()
        # the bridge does not write these: each starts from the present angles, so the goal it
        # has when it enables is (one slew step from) where the shafts are
        self.limiter.restart()
        self._publish_hold_values(self.gate_angles, self.gate_efforts)
        self.diagnostics.set_status(
            diag.WARN,
            'servo output off: holding the measured pose'
            if not reason
            else f'servo output off: holding the measured pose ({reason})',
        )
        self._publish_debug_mode(now, MODE_OUTPUT_OFF)

    def _inputs_lost_cycle(self, now: float) -> None:
        """Held too long for lost inputs (``InputLossSupervisor``): no /servo/command."""
        if self.mode_stopped_reported != self.loss.stops:
            self.mode_stopped_reported = self.loss.stops
            self.get_logger().error(
                f'inputs lost ({self.loss.lost_inputs}): /servo/command stopped after '
                f'{self.loss.held_s():.2f} s in safe hold'
            )
            self.diagnostics.count('input_loss_stops')
        lost = self.loss.lost_inputs
        if lost != self.lost_reported:  # the message is built when it changes, not per cycle
            self.lost_reported = lost
            self.lost_message = f'inputs lost: commands stopped ({lost})'
            self.diagnostics.set_value('inputs_lost', lost)
        self.diagnostics.set_status(diag.ERROR, self.lost_message)
        self._publish_debug_mode(now, MODE_STOPPED)

    def _hold_reason(self, now: float) -> str:
        """Why the controller must (stay in) safe hold now, '' if it may run."""
        if self.mode == MODE_HOLD:
            # resume only on fresh valid input
            if self.hold_reason == 'stale_state' and self.state_seq == self.hold_state_seq:
                return 'stale_state'
            if (
                self.hold_reason in ('invalid_reference', 'stale_reference')
                and self.reference_seq == self.hold_reference_seq
            ):
                return self.hold_reason
        if now - self.state_rx_s > self.stale_timeout_s:
            return 'stale_state'
        if self.age_policy.weight(now - self.state_stamp_s) == 0.0:
            return 'state_age'  # never act on a state this old (StateAgePolicy)
        if self.reference_problem:
            return 'invalid_reference'
        timeout = self.reference_timeout_s
        if self.reference is not None and timeout > 0.0 and now - self.reference_rx_s > timeout:
            return 'stale_reference'
        return ''

    def _estop_cycle(self, now: float) -> None:
        """The latched e-stop (``estop_action``, see the module docstring): ``hold`` = the
        safe-hold command at the pose latched at entry, in what the actuation takes;
        ``zero_effort`` = servo torques 0 in torque actuation and no /servo/command at all in
        position actuation (no goal angle means zero effort; the bridge switches the torque
        off on /estop itself and would reject an effort-only command)."""
        if self.mode != MODE_ESTOP:
            pose = self._measured_pose() if self.state is not None else None
            self.hold_pose = pose
            if pose is None:
                self.hold_command = self.hold_command_effort = None
            else:
                self.hold_command, self.hold_command_effort = self._hold_for(pose)
        self.mode = MODE_ESTOP
        self.diagnostics.set_status(diag.ERROR, 'emergency stop (latched until /estop false)')
        if self.estop_hold and self.hold_command is not None:
            self._publish_hold()
        elif self.actuation == 'torque':
            self.estop_efforts.fill(0.0)
            self._publish_command(self.estop_efforts, 'torque')
        # else position actuation, zero_effort (or hold before any state): nothing to send
        self._publish_debug_mode(now, MODE_ESTOP)

    def _start(self, now: float) -> None:
        """Bumpless (re)start at the measured state."""
        assert self.state is not None
        u, du = self.state
        self.filter.reset(u, du)
        self.law.reset(u, du)
        self.start_pose = u.copy()
        self.had_reference = self.reference is not None
        target = self.start_pose if self.reference is None else self.reference.sample(now)[0]
        self._begin_blend(u - target, now)
        self.mode = MODE_ACTIVE
        self.hold_reason = ''
        self.diagnostics.set_value('safe_hold_reason', '')
        self.diagnostics.set_value('inputs_lost', '')
        self.lost_reported = ''
        self.diagnostics.set_status(diag.OK, 'active')
        self.get_logger().info(f'control active at u = {np.round(u, 4).tolist()} rad')

    def _begin_blend(self, offset: np.ndarray, now: float) -> None:
        self.blend_offset = np.asarray(offset, dtype=np.float64).copy()
        self.blending = bool(np.any(self.blend_offset))
        self.blend_t0 = now
        self.blend_duration_s = self._blend_duration(self.blend_offset)

    def _blend_duration(self, offset: np.ndarray) -> float:
        """``blend_s``, or longer: a min-jerk blend over distance D in T peaks at 1.875 D / T,
        kept at or below ``blend_max_speed_rad_s``."""
        if self.blend_s <= 0.0:
            return 0.0
        distance = float(np.hypot(offset[0], offset[1]))
        return max(self.blend_s, 1.875 * distance / self.blend_max_speed_rad_s)

    def _reference_at(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The effective reference ``(u, du, ddu)`` at ``now``: views of one preallocated
        buffer, valid until the next call."""
        ur, dur, ddur = self.ref_u, self.ref_du, self.ref_ddu
        if self.reference is None:
            assert self.start_pose is not None
            ur[:] = self.start_pose
            dur.fill(0.0)
            ddur.fill(0.0)
        else:
            self.reference.sample_into(now, self.ref_buffer)
            if not self.had_reference:
                # first reference while holding: blend from the reference held so far
                self.had_reference = True
                self._begin_blend(self.last_ref - ur, now)
        blend = self.blend_duration_s
        if blend > 0.0 and self.blending:
            tau = (now - self.blend_t0) / blend
            if tau >= 1.0:
                self.blend_offset.fill(0.0)
                self.blending = False
            else:
                s, ds, dds = (float(v) for v in min_jerk(tau))
                offset = self.blend_offset
                ur += (1.0 - s) * offset
                dur -= (ds / blend) * offset
                ddur -= (dds / blend**2) * offset
        self.last_ref[:] = ur
        return ur, dur, ddur

    def _active_cycle(self, now: float) -> None:
        assert self.state is not None
        u, du = self.state
        started = time.perf_counter()
        age_s = now - self.state_stamp_s
        weight = self.age_policy.weight(age_s)
        up = self.u_pred
        if self.latency_compensation:
            age = min(
                max(age_s, 0.0),
                self.stale_timeout_s,
                self.latency_compensation_max_s,
            )
            up[0] = u[0] + age * du[0]
            up[1] = u[1] + age * du[1]
        else:
            up[:] = u
        uf, duf = self.u_filt, self.du_filt
        ur, dur, ddur = self._reference_at(now)
        imu = None
        if self.use_imu and self.imu is not None and now - self.imu_rx_s <= self.imu_timeout_s:
            imu = self.imu
        out = self.law_out
        torque_mode = self.actuation == 'torque'
        command = self.command_effort if torque_mode else self.command_position
        try:
            self.filter.apply_into(up, du, uf, duf)
            self.law.step_into(out, now, uf, duf, ur, dur, ddur, imu, self.dt_s)
            if torque_mode:
                command[:] = self.law_servo
            else:
                anchor = ur if self.anchor_reference else uf
                kernels.servo_positions_into(
                    float(anchor[0]),
                    float(anchor[1]),
                    self.law_tensions,
                    self.alloc_k,
                    self.rig.max_bending_rad,
                    self.rig.cable_stiffness_n_per_m,
                    self.installed_n,
                    command,
                )
                if not np.isfinite(command).all():
                    raise ValueError('position commands are not finite')
        except ValueError as error:  # cannot happen for validated inputs; never send garbage
            self.diagnostics.error(f'control step: {error}')
            self._enter_hold('control_fault', now)
            self._publish_hold()
            self._publish_debug_mode(now, MODE_HOLD)
            return
        if self.safe_pose is None:
            self.safe_pose = np.zeros(2)
        self.safe_pose[:] = u
        if weight < 1.0:
            # aging state: fade towards the safe-hold command at this pose (weight 0 at the hard
            # bound), i.e. the feedback action fades out; not towards an older pose, which a
            # persistently late state would pull the arm back to
            hold_angles, hold_efforts = self._safe_hold()
            self.age_policy.blend_into(
                command, command, hold_efforts if torque_mode else hold_angles, weight
            )
            self.diagnostics.count('state_age_blend_cycles')
        elapsed_us = (time.perf_counter() - started) * 1e6
        self._publish_command(command, self.actuation)
        self._account(elapsed_us, age_s, weight)
        if out[kernels.OUT_SATURATED] != 0.0:
            self.diagnostics.count('saturated_steps')
        dbg = self.law.debug_array
        v = self.debug_values
        v[_D['t_s']] = now
        v[_D['sliding_x']] = dbg[kernels.DBG_SLIDING]
        v[_D['sliding_y']] = dbg[kernels.DBG_SLIDING + 1]
        v[_D['disturbance_x_nm']] = dbg[kernels.DBG_D_HAT]
        v[_D['disturbance_y_nm']] = dbg[kernels.DBG_D_HAT + 1]
        v[_D['phi_hat']] = dbg[kernels.DBG_PHI_HAT]
        v[_D['saturated']] = out[kernels.OUT_SATURATED]
        v[_D['step_time_us']] = elapsed_us
        v[_D['mode']] = MODE_ACTIVE
        v[_D['error_x_rad']] = uf[0] - ur[0]
        v[_D['error_y_rad']] = uf[1] - ur[1]
        v[_D['reference_x_rad']] = ur[0]
        v[_D['reference_y_rad']] = ur[1]
        v[_D['torque_x_nm']] = out[kernels.OUT_TORQUE]
        v[_D['torque_y_nm']] = out[kernels.OUT_TORQUE + 1]
        v[_D['measured_x_rad']] = uf[0]
        v[_D['measured_y_rad']] = uf[1]
        v[_D['state_age_s']] = age_s
        v[_D['state_weight']] = weight
        self.pub_debug.publish(self.msg_debug)

    def _account(self, elapsed_us: float, age_s: float, weight: float) -> None:
        """Step time and state age into /diagnostics, once every 100 cycles."""
        self.step_times_us[self.step_count] = elapsed_us
        self.step_count += 1
        self.state_age_max_s = max(self.state_age_max_s, age_s)
        self.state_weight_min = min(self.state_weight_min, weight)
        if self.step_count < self.step_times_us.size:
            return
        times = self.step_times_us
        self.diagnostics.set_value('step_time_p50_us', f'{np.percentile(times, 50):.0f}')
        self.diagnostics.set_value('step_time_max_us', f'{np.max(times):.0f}')
        self.diagnostics.set_value('state_age_max_ms', f'{1e3 * self.state_age_max_s:.1f}')
        self.diagnostics.set_value('state_weight_min', f'{self.state_weight_min:.2f}')
        self._check_reference_clock()
        self.step_count = 0
        self.state_age_max_s = 0.0
        self.state_weight_min = 1.0

    def _check_reference_clock(self) -> None:
        """The plans' receipt - stamp on /diagnostics (once a second), and a warning when the
        planner's clock looks out of step with this one (a split graph whose hosts are not in
        sync: docs/architecture.md, "Two computers")."""
        delays = self.reference_delays
        if not delays.count:
            return
        self.diagnostics.set_value('reference_delay_min_ms', f'{1e3 * delays.offset_s():.2f}')
        self.diagnostics.set_value('reference_delay_p50_ms', f'{1e3 * delays.median_s():.2f}')
        self.diagnostics.set_value('plans_deferred', str(self.pending_plan.deferred))
        if self.reference_clock_estimated:
            return  # mapped onto this clock: an offset is expected, not a problem
        problem = delays.changed_problem(self.clock_skew_warn_s)
        if problem is not None:
            self.diagnostics.set_value('reference_clock', problem or 'ok')
            if problem:
                self.get_logger().warning(
                    f'/planner/reference {problem}: plans are sampled at their stamps, so they '
                    'run early or late by that much; synchronise the clocks (chrony) or set '
                    'reference_clock: estimated'
                )

    def shutdown(self) -> None:
        """Nothing to release: the servos keep their last command (the bridge owns torque-off)."""


main = main_for(ControllerNode)
