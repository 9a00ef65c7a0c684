"""replanner_node: STO-MPC (or the GO-MPC / APF-MPC baselines) in a receding horizon.

Inputs: /arm/state (bend_x, bend_y), /obstacles/odom (one Odometry per obstacle), the task
reference (the O or V path from parameters, or a nav_msgs/Path on ``path_topic``) and the
bridge's /servo/output_active.
Outputs: /planner/reference (JointTrajectory over the horizon: positions, velocities,
accelerations), /planner/path (the planned tip path), /planner/markers, /planner/stats
(Float64MultiArray, layout in STATS_LAYOUT) and /diagnostics.

Each cycle runs in a worker thread. When a cycle's solve is still running at the next tick, the
previous plan is shifted to the current time and republished, and the overrun is counted.
STO-MPC runs on an anytime budget (contiro_planner.anytime): its sample count and iterations
shrink when solves take more than ``solve_budget_fraction`` of the period, never below
``min_samples``, and grow back with headroom; /planner/stats carries the budget of each solve.

Rejoin (when: contiro_planner.rejoin.RejoinPolicy): when planning resumes after a gap longer
than ``rejoin_gap_s`` (no fresh state, or a stall), and while the servo output is off after it
was on (every REJOIN_OFF_PERIOD_S) and once it is back, the plan approaches the task again
from the measured pose over ``blend_s`` at the task's present phase (tasks.rejoin_reference)
and the warm start is dropped: the arm sprang back meanwhile, and a plan aimed straight at the
task's present point asks a catch-up that overshoots.

Parameters: ``declare_node_parameters``; the ``live`` ones (rate, timeouts, budget, STO-MPC
tuning) apply from the next cycle (``StoMpc.retune``, ``AnytimeBudget.reconfigure``, a new
timer), the others are read-only (docs/planner.md, "Live parameters").
"""

from __future__ import annotations

import math
import threading
import time
from array import array
from typing import Any

import numpy as np
from geometry_msgs.msg import Point, PointStamped, PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from contiro_model import kinematics
from contiro_model.references import blend_from
from contiro_planner.anytime import AnytimeBudget, AnytimeConfig
from contiro_planner.planner import (
    PLANNER_KINDS,
    ObstaclePrediction,
    Plan,
    make_planner,
    planner_parameters,
)
from contiro_planner.problem import NLP_SOLVERS, TabulatedReference
from contiro_planner.receding import cylinder_as_spheres, plan_start, shift_plan
from contiro_planner.rejoin import RejoinPolicy
from contiro_planner.sto_mpc import StoMpc
from contiro_planner.tasks import (
    TASK_DEFAULTS,
    ShiftedReference,
    TimedPathReference,
    rejoin_reference,
    task_reference,
)
from contiro_ros_common import diagnostics as diag
from contiro_ros_common.clock_offset import StampDelayWindow
from contiro_ros_common.conversions import (
    ARM_JOINTS,
    MessageError,
    read_joint_state,
    s_to_stamp,
    stamp_to_s,
)
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.ordering import KeyedNewestStampGates, NewestStampGate
from contiro_ros_common.params import (
    ParamSpec,
    declare_node_parameters,
    declare_rig_parameters,
)
from contiro_ros_common.qos import COMMAND_QOS, DEFAULT_QOS, STATE_QOS, qos_for_topic

STATS_LAYOUT = (
    'solve_time_s',
    'cost',
    'min_clearance_m',
    'min_margin_m',
    'feasible',
    'violating_samples',
    'used_fallback',
    'overruns',
    'samples',  # K of this solve (STO-MPC's anytime budget; 0 for the NLP planners)
    'iterations',  # sampling rounds (STO-MPC) or NLP iterations of this solve
    'min_samples',  # the budget's floor (0 for the NLP planners)
)

_TASK_DESCRIPTIONS = {
    'task.kind': 'task path: o (circle) or v (two legs, sharp turn)',
    'task.o_radius_m': 'O path: radius of the tip circle [m]',
    'task.o_period_s': 'O path: period [s]',
    'task.o_centre_xy_m': 'O path: centre in the x-y plane [m]',
    'task.o_revolutions': 'O path: revolutions',
    'task.v_start_xy_m': 'V path: start point (x, y) [m]',
    'task.v_vertex_xy_m': 'V path: vertex (x, y) [m]',
    'task.v_end_xy_m': 'V path: end point (x, y) [m]',
    'task.v_leg_duration_s': 'V path: duration of each leg [s]',
}

# Live parameters (``live=True``) take effect from the next cycle: the timer is re-created, the
# anytime budget reconfigured, STO-MPC retuned in place (StoMpc.retune). The others fix the
# node's structure (planner, buffers sized by samples and horizon, task, obstacle list) and are
# read-only while it runs. ``planner`` and ``task.kind`` have no usable default: a rig user
# must state them (config/replanner.yaml does).
PARAMS = (
    ParamSpec('planner', 'sto_mpc', 'planning method', choices=PLANNER_KINDS, required=True),
    ParamSpec(
        'replan_rate_hz', 20.0, 'replanning rate [Hz] (paper: 10-100)', 10.0, 100.0, live=True
    ),
    ParamSpec('blend_s', 3.0, 'smooth approach from the start pose to the task [s]', 0.5, 30.0),
    ParamSpec('start_delay_s', 1.0, 'wait after the first state before moving [s]', 0.0, 60.0),
    ParamSpec('path_topic', '', 'nav_msgs/Path task reference topic ("" = use task.*)'),
    ParamSpec(
        'state_timeout_s', 0.2, '/arm/state older than this: no plan [s]', 0.01, 5.0, live=True
    ),
    ParamSpec(
        'plan_stamp',
        'publish',
        'when a plan starts (its stamp): publish = when it is published (a real-time graph: the '
        'solve took that long); measured = cycle start + measured solve time; fixed = cycle start '
        '+ fixed_solve_time_s. On sim time (lockstep) the clock does not follow the solve, so '
        'measured or fixed charge its compute time to the sim clock; the controller follows the '
        'previous plan until a plan starts',
        choices=('publish', 'measured', 'fixed'),
    ),
    ParamSpec(
        'fixed_solve_time_s',
        0.01,
        'plan_stamp fixed: the solve time charged to every plan [s]',
        0.0,
        1.0,
    ),
    ParamSpec(
        'clock_skew_warn_s',
        0.02,
        "WARN on /diagnostics when /arm/state's stamps look this far from this clock [s] (the "
        "fastest of the last 64 arrived before its stamp, or this long after it: the rig's and "
        "this host's clocks not in sync)",
        0.001,
        10.0,
        live=True,
    ),
    ParamSpec(
        'rejoin_gap_s',
        0.5,
        'planning resumes after a gap longer than this: re-approach the task from the measured '
        'pose over blend_s (the controller stops after 0.5 s without input and the arm springs '
        'back meanwhile) [s]',
        0.05,
        60.0,
        live=True,
    ),
    ParamSpec(
        'obstacle_timeout_s',
        5.0,
        'forget an obstacle not seen for this long [s]',
        0.1,
        600.0,
        live=True,
    ),
    ParamSpec('obstacles.ids', ['static_0', 'slider_0'], 'known obstacle ids'),
    ParamSpec('obstacles.radii_m', [0.025, 0.025], 'radius per known obstacle id [m]', 0.001, 1.0),
    ParamSpec(
        'obstacles.kinds',
        ['cylinder', 'sphere'],
        'per known id: cylinder (vertical, from the base plane; /obstacles/odom gives its axis '
        'foot) or sphere',
    ),
    ParamSpec(
        'obstacles.cylinder_height_m',
        0.6,
        'height of the vertical cylinders [m]',
        0.0,
        10.0,
        live=True,
    ),
    ParamSpec('samples', 1024, 'STO-MPC: sampled control sequences K', 8, 65536),
    ParamSpec(
        'nlp_solver',
        'ipopt',
        'GO-MPC / APF-MPC: ipopt (to convergence) | sqp_rti (one QP per cycle)',
        choices=NLP_SOLVERS,
    ),
    ParamSpec(
        'min_samples',
        128,
        'STO-MPC: fewest samples the anytime budget may use when solves run long (<= samples)',
        8,
        65536,
        live=True,
    ),
    ParamSpec(
        'solve_budget_fraction',
        0.5,
        'STO-MPC: the anytime budget keeps solves within this fraction of the replanning period',
        0.1,
        1.0,
        live=True,
    ),
    ParamSpec('horizon_steps', 0, 'horizon N (0 = rig.mpc_horizon_steps)', 0, 500),
    ParamSpec('step_s', 0.0, 'horizon step dt [s] (0 = rig.mpc_step_s)', 0.0, 1.0),
    ParamSpec('confidence', 0.95, 'chance-constraint confidence level', 0.5, 0.999, live=True),
    ParamSpec(
        'safety_distance_m',
        0.01,
        'required surface clearance before uncertainty [m]',
        0.0,
        0.2,
        live=True,
    ),
    ParamSpec('seed', 0, 'sampling seed (same seed, same plans)', 0, 2**31 - 1),
    ParamSpec(
        'joint_speed_limit_rad_s',
        0.0,
        'bending-rate limit |du| of the plans [rad/s] (0 = from the servo speed)',
        0.0,
        20.0,
        live=True,
    ),
    ParamSpec(
        'noise_std_rad_s2',
        3.0,
        'STO-MPC: std of the sampled bending accelerations [rad/s^2]',
        0.01,
        100.0,
        live=True,
    ),
    ParamSpec(
        'tip_accel_limit_m_s2',
        2.0,
        'tip-acceleration limit of the plans (residual vibration) [m/s^2]',
        0.01,
        100.0,
        live=True,
    ),
    ParamSpec(
        'anchor_tolerance_rad',
        0.06,
        'plan from the previous plan at now while the measured state (predicted by its age) is '
        'within this of it, else from the measured state [rad] (0 = always measured)',
        0.0,
        0.5,
        live=True,
    ),
    *(
        ParamSpec(
            name,
            default,
            _TASK_DESCRIPTIONS[name],
            choices=('o', 'v') if name == 'task.kind' else (),
            required=name == 'task.kind',
        )
        for name, default in TASK_DEFAULTS.items()
    ),
)

#: Live parameters that retune the planner itself (StoMpc.TUNABLE; node name = config field).
PLANNER_TUNING = (
    'confidence',
    'safety_distance_m',
    'tip_accel_limit_m_s2',
    'joint_speed_limit_rad_s',
    'noise_std_rad_s2',
)
BUDGET_PARAMS = ('min_samples', 'solve_budget_fraction', 'replan_rate_hz')


class ReplannerNode(Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__('replanner', **node_options)
        self.rig = declare_rig_parameters(self)
        p = declare_node_parameters(self, PARAMS, apply=self._apply, check=self._check)
        self.p = p
        if len(p['obstacles.ids']) != len(p['obstacles.radii_m']):
            raise StartupError('parameter obstacles.radii_m needs one radius per obstacles.ids')
        self.radii = dict(zip(p['obstacles.ids'], p['obstacles.radii_m'], strict=True))
        if len(p['obstacles.kinds']) != len(p['obstacles.ids']):
            raise StartupError('parameter obstacles.kinds needs one kind per obstacles.ids')
        bad = [k for k in p['obstacles.kinds'] if k not in ('cylinder', 'sphere')]
        if bad:
            raise StartupError(f'obstacles.kinds must be cylinder or sphere, got {bad}')
        self.cylinders = {
            i
            for i, k in zip(p['obstacles.ids'], p['obstacles.kinds'], strict=True)
            if k == 'cylinder'
        }
        try:
            self.task = None if p['path_topic'] else task_reference(p, self.rig)
        except ValueError as error:
            raise StartupError(f'task reference refused: {error}') from None
        planner_params = planner_parameters(p['planner'], p)
        try:
            self.planner = make_planner(p['planner'], self.rig, **planner_params)
        except ValueError as error:
            raise StartupError(f'planner parameters refused: {error}') from None
        self.budget: AnytimeBudget | None = None
        if isinstance(self.planner, StoMpc):
            try:
                self.budget = AnytimeBudget(self._budget_config(p))
            except ValueError as error:
                raise StartupError(f'anytime budget refused: {error}') from None
            # compile / load the kernels now, not in the first solve (a cold compile is ~10 s)
            self.planner.warm_up()

        self.diagnostics = diag.DiagnosticsReporter(self, hardware_id=p['planner'])
        self.diagnostics.set_value('planner', p['planner'])
        self.pub_reference = self.create_publisher(
            JointTrajectory, '/planner/reference', COMMAND_QOS
        )
        self.pub_path = self.create_publisher(Path, '/planner/path', DEFAULT_QOS)
        self.pub_markers = self.create_publisher(MarkerArray, '/planner/markers', DEFAULT_QOS)
        self.pub_stats = self.create_publisher(Float64MultiArray, '/planner/stats', DEFAULT_QOS)
        # The task trajectory's tip now (before replanning): what the arm was asked to follow.
        self.pub_task_tip = self.create_publisher(PointStamped, '/planner/task_tip', DEFAULT_QOS)
        self.create_subscription(JointState, '/arm/state', self._on_state, COMMAND_QOS)
        self.create_subscription(Odometry, '/obstacles/odom', self._on_obstacle, STATE_QOS)
        if p['path_topic']:
            self.create_subscription(Path, p['path_topic'], self._on_path, COMMAND_QOS)
        self.create_subscription(
            Bool,
            '/servo/output_active',
            self._on_output_active,
            qos_for_topic('/servo/output_active'),
        )

        self._lock = threading.Lock()
        self._state: tuple[float, np.ndarray, np.ndarray] | None = None
        self._obstacles: dict[str, tuple[float, ObstaclePrediction]] = {}
        # only samples newer than the held one (per obstacle id for /obstacles/odom)
        self._state_order = NewestStampGate()
        # receipt - stamp of /arm/state: the rig host's clock seen from here (two hosts)
        self._state_delays = StampDelayWindow()
        self._obstacle_order = KeyedNewestStampGates()
        self._reference: ShiftedReference | None = None
        # the task or path reference before any rejoin: a rejoin blends into this one
        self._base_reference: ShiftedReference | None = None
        self._first_state_s: float | None = None
        # when a plan rejoins the task from the measured pose (a planning gap, or the servo
        # output off after it was on): contiro_planner.rejoin
        self.rejoin = RejoinPolicy(float(self.p['rejoin_gap_s']))
        self._last_plan: Plan | None = None
        self._worker: threading.Thread | None = None
        self.overruns = 0
        self._publish_lock = threading.Lock()
        self._init_reference_message(self.planner.horizon_steps + 1)
        self._last_published_s = -math.inf
        self._solve_times: list[float] = []
        # Held by a solve and by a live change of the planner or its budget (a change waits
        # for the running solve, at most one period).
        self._planner_lock = threading.Lock()
        self._timer = self.create_timer(1.0 / p['replan_rate_hz'], self._tick)
        self.diagnostics.set_status(diag.WARN, 'waiting for /arm/state')

    # ------------------------------------------------------------------ live parameters
    def _budget_config(self, p: dict[str, Any]) -> AnytimeConfig:
        fraction = float(p['solve_budget_fraction'])
        assert isinstance(self.planner, StoMpc)
        return AnytimeConfig(
            period_s=1.0 / p['replan_rate_hz'],
            nominal_samples=int(p['samples']),
            min_samples=int(p['min_samples']),
            nominal_iterations=self.planner.config.iterations,
            target_fraction=fraction,
            grow_fraction=0.6 * fraction,
        )

    @staticmethod
    def _planner_changes(changed: dict[str, Any]) -> dict[str, Any]:
        out = {name: changed[name] for name in PLANNER_TUNING if name in changed}
        if out.get('joint_speed_limit_rad_s') == 0.0:
            out['joint_speed_limit_rad_s'] = None  # 0: from the servo speed
        return out

    def _check(self, changed: dict[str, Any]) -> str | None:
        """Why a live change cannot be used, or None (nothing is applied here)."""
        merged = {**self.p, **changed}
        sto_only = [n for n in changed if n in PLANNER_TUNING or n in BUDGET_PARAMS[:2]]
        if sto_only and not isinstance(self.planner, StoMpc):
            return (
                f'{sto_only[0]} is retuned live only by sto_mpc; this replanner runs '
                f'{self.p["planner"]} (restart it with the new value)'
            )
        if isinstance(self.planner, StoMpc):
            try:
                self.planner.tuned(**self._planner_changes(changed))
                self._budget_config(merged)
            except (ValueError, TypeError) as error:
                return f'refused: {error}'
        return None

    def _apply(self, changed: dict[str, Any]) -> None:
        """Apply checked live values to the running planner, budget and timer."""
        self.p.update(changed)
        planner_changes = self._planner_changes(changed)
        with self._planner_lock:
            if planner_changes and isinstance(self.planner, StoMpc):
                self.planner.retune(**planner_changes)
            if self.budget is not None and any(n in changed for n in BUDGET_PARAMS):
                self.budget.reconfigure(self._budget_config(self.p))
        if 'rejoin_gap_s' in changed:
            with self._lock:
                self.rejoin.gap_s = float(changed['rejoin_gap_s'])
        if 'replan_rate_hz' in changed:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / self.p['replan_rate_hz'], self._tick)
        self.diagnostics.count('live_parameter_changes')

    # ------------------------------------------------------------------ inputs
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_state(self, message: JointState) -> None:
        # a late copy of an older state would have the next plan start from where the arm was
        # (contiro_ros_common.ordering): dropped before it is parsed
        stamp = stamp_to_s(message.header.stamp)
        if not self._state_order.offer(stamp):
            self.diagnostics.count('state_not_newer')
            return
        try:
            u, du, _ = read_joint_state(message, ARM_JOINTS)
        except MessageError as error:
            self.diagnostics.count('state_rejected')
            self.diagnostics.error(f'/arm/state: {error}')
            return
        if u is None or du is None:
            self.diagnostics.count('state_rejected')
            return
        now = self._now_s()
        self._state_delays.record(stamp, now)
        if 0.0 < stamp <= now:
            # its age (at most 30 ms, as the controller: a long age times a noisy rate is worse)
            u = u + min(now - stamp, 0.03) * du
        with self._lock:
            self._state = (now, u, du)
            if self._first_state_s is None:
                self._first_state_s = now
        self.diagnostics.tick('state')

    def _on_obstacle(self, message: Odometry) -> None:
        obstacle_id = message.child_frame_id
        if not self._obstacle_order.offer(obstacle_id, stamp_to_s(message.header.stamp)):
            self.diagnostics.count('obstacle_not_newer')  # an older estimate of this obstacle
            return
        p, v = message.pose.pose.position, message.twist.twist.linear
        pose_cov = np.asarray(message.pose.covariance, dtype=np.float64).reshape(6, 6)[:3, :3]
        twist_cov = np.asarray(message.twist.covariance, dtype=np.float64).reshape(6, 6)[:3, :3]
        radius = self.radii.get(obstacle_id, 0.5 * self.rig.static_obstacle_diameter_m)
        try:
            prediction = ObstaclePrediction(
                position_m=np.array([p.x, p.y, p.z]),
                velocity_m_s=np.array([v.x, v.y, v.z]),
                radius_m=radius,
                stamp_s=stamp_to_s(message.header.stamp),
                position_cov_m2=pose_cov,
                velocity_cov_m2_s2=twist_cov,
                obstacle_id=obstacle_id,
            )
        except ValueError as error:
            self.diagnostics.count('obstacle_rejected')
            self.diagnostics.error(f'/obstacles/odom {obstacle_id!r}: {error}')
            return
        with self._lock:
            self._obstacles[obstacle_id] = (self._now_s(), prediction)
        self.diagnostics.tick('obstacle')

    def _on_output_active(self, message: Bool) -> None:
        """/servo/output_active (the bridge, latched). After it was on, an off means the arm is
        limp or held by the bridge and springs away from the plan while the task moves on: the
        plans rejoin the task from the measured pose while it is off and once it is back."""
        active = bool(message.data)
        with self._lock:
            if not self.rejoin.set_output(active):
                return
        self.diagnostics.set_value('servo_output_active', str(active).lower())

    def _on_path(self, message: Path) -> None:
        times = [stamp_to_s(pose.header.stamp) for pose in message.poses]
        tips = [[q.pose.position.x, q.pose.position.y, q.pose.position.z] for q in message.poses]
        try:
            path = TimedPathReference(times, tips, self.rig)
        except ValueError as error:
            self.diagnostics.count('path_rejected')
            self.diagnostics.error(f'{self.p["path_topic"]}: {error}')
            return
        with self._lock:
            self._reference = self._base_reference = ShiftedReference(path, times[0])
        self.diagnostics.count('paths_accepted')

    # ------------------------------------------------------------------ cycle
    def _tick(self) -> None:
        now = self._now_s()
        with self._lock:
            state = self._state
            busy = self._worker is not None and self._worker.is_alive()
        if state is None or now - state[0] > self.p['state_timeout_s']:
            self.diagnostics.set_status(diag.WARN, 'no fresh /arm/state: not planning')
            return
        with self._lock:
            self.rejoin.planning(now)
        if busy:
            self.overruns += 1
            self.diagnostics.count('overruns')
            if self._last_plan is not None:
                shifted = shift_plan(self._last_plan, now)
                if shifted is not None:
                    self._publish_reference(*shifted)
            return
        with self._lock:
            rejoin = self.rejoin.take(now)
        self._worker = threading.Thread(target=self._solve, args=(now, state, rejoin), daemon=True)
        self._worker.start()

    def _current_reference(self, now: float, u: np.ndarray) -> ShiftedReference | None:
        if self._reference is not None or self.task is None:
            return self._reference
        assert self._first_state_s is not None
        start = self._first_state_s + self.p['start_delay_s']
        if now < start:
            return None
        # Approach the task from wherever the arm is, then follow it. Tabulated once: the
        # references solve IK per sample, too slow to evaluate every cycle.
        blended = blend_from(u, self.task, self.p['blend_s'], self.rig)
        table = TabulatedReference(blended, 0.0, blended.duration_s, 0.01)
        self._reference = self._base_reference = ShiftedReference(table, now)
        self.diagnostics.set_value('task_start_s', f'{now:.3f}')
        return self._reference

    def _rejoin(self, now: float, u: np.ndarray) -> bool:
        """Approach the task again from the measured pose (tasks.rejoin_reference): planning
        resumes after a gap (no fresh state, or this process stalled), or the servo output was
        off. Called under ``_lock``; returns whether the reference was replaced (then the caller
        drops the warm start)."""
        if self._base_reference is None:
            return False
        try:
            self._reference = rejoin_reference(
                self._base_reference, u, now, float(self.p['blend_s']), self.rig
            )
        except ValueError as error:
            self.diagnostics.error(f'rejoin refused, planning at the task directly: {error}')
            return False
        self._last_plan = None
        self.diagnostics.count('rejoins')
        return True

    def _solve(
        self, now: float, state: tuple[float, np.ndarray, np.ndarray], rejoin: bool = False
    ) -> None:
        _stamp, u, du = state
        if rejoin:
            with self._lock:
                rejoined = self._rejoin(now, u)
            if rejoined:
                with self._planner_lock:
                    self.planner.reset()
        with self._lock:
            fresh = {
                k: o
                for k, (seen, o) in self._obstacles.items()
                if now - seen <= self.p['obstacle_timeout_s']
            }
            for k in set(self._obstacles) - set(fresh):
                del self._obstacles[k]
                self.diagnostics.count('obstacles_forgotten')
            reference = self._current_reference(now, u)
        if reference is None:
            self.diagnostics.set_status(diag.OK, 'holding until the task starts')
            return
        task_tip = kinematics.tip_position(
            reference.sample(np.array(now))[0], self.rig.arm_length_m
        )
        point = PointStamped()
        point.header.stamp = s_to_stamp(now)
        point.header.frame_id = 'world'
        point.point.x, point.point.y, point.point.z = (float(v) for v in task_tip)
        try:
            self.pub_task_tip.publish(point)
        except Exception:
            return
        u0, du0 = self._plan_start(now, _stamp, u, du)
        obstacles = self._planner_obstacles(list(fresh.values()), u0)
        with self._planner_lock:
            if self.budget is not None and isinstance(self.planner, StoMpc):
                self.planner.set_budget(self.budget.samples, self.budget.iterations)
            started = time.perf_counter()
            try:
                plan = self.planner.plan(now, u0, du0, reference, obstacles)
            except ValueError as error:
                self.diagnostics.count('plan_errors')
                self.diagnostics.error(f'plan: {error}')
                return
            solve_s = time.perf_counter() - started
            if self.budget is not None:
                self.budget.record(solve_s)
        self._last_plan = plan
        # Published from its start on (plan_stamp), never before a plan already sent: the
        # controller then never receives a reference older than one already sent (an overrun
        # cycle may have sent a shifted plan meanwhile).
        shifted = shift_plan(plan, max(self._plan_stamp_s(now, solve_s), self._last_published_s))
        if shifted is not None:
            self._publish_reference(*shifted)
        self._publish_extras(now, plan, solve_s)

    def _plan_stamp_s(self, started_s: float, solve_s: float) -> float:
        """When the plan of a cycle started at ``started_s`` starts (``plan_stamp``)."""
        mode = self.p['plan_stamp']
        if mode == 'measured':
            return started_s + solve_s
        if mode == 'fixed':
            return started_s + float(self.p['fixed_solve_time_s'])
        return self._now_s()

    def _planner_obstacles(
        self, obstacles: list[ObstaclePrediction], u: np.ndarray
    ) -> list[ObstaclePrediction]:
        """The obstacles as the planner's spheres (vertical posts covered by two spheres)."""
        tip_z = float(kinematics.tip_position(u, self.rig.arm_length_m)[2])
        height = float(self.p['obstacles.cylinder_height_m'])
        out: list[ObstaclePrediction] = []
        for o in obstacles:
            if o.obstacle_id in self.cylinders:
                out.extend(cylinder_as_spheres(o, tip_z, height))
            else:
                out.append(o)
        return out

    def _plan_start(
        self, now: float, state_s: float, u: np.ndarray, du: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The state this cycle's plan starts from (see receding.plan_start)."""
        u0, du0, anchored = plan_start(
            self._last_plan,
            now,
            u + (now - state_s) * du,
            du,
            float(self.p['anchor_tolerance_rad']),
        )
        self.diagnostics.count('anchored_plans' if anchored else 'measured_plans')
        return u0, du0

    # ------------------------------------------------------------------ outputs
    def _init_reference_message(self, points: int) -> None:
        """The /planner/reference message and its points, allocated once."""
        self._reference_message = JointTrajectory()
        self._reference_message.header.frame_id = 'world'
        self._reference_message.joint_names = list(ARM_JOINTS)
        self._reference_points = [JointTrajectoryPoint() for _ in range(points)]

    def _publish_reference(
        self, times: np.ndarray, u: np.ndarray, du: np.ndarray, ddu: np.ndarray
    ) -> None:
        now = float(times[0])
        count = len(times)
        with self._publish_lock:
            if now < self._last_published_s:
                return
            self._last_published_s = now
            # one preallocated message refilled in place (publish serialises it before it
            # returns); array('d') fields skip the per-element checks of list assignment
            message = self._reference_message
            points = self._reference_points
            while len(points) < count:  # a longer plan than the horizon (never in practice)
                points.append(JointTrajectoryPoint())
            message.header.stamp = s_to_stamp(now)
            offsets = times - now
            wholes = np.floor(offsets)
            nanos = np.round((offsets - wholes) * 1e9).astype(np.int64) % 1_000_000_000
            for k in range(count):
                point = points[k]
                point.positions = array('d', u[k].tobytes())
                point.velocities = array('d', du[k].tobytes())
                point.accelerations = array('d', ddu[k].tobytes())
                duration = point.time_from_start
                duration.sec = int(wholes[k])
                duration.nanosec = int(nanos[k])
            message.points = points[:count]
            try:
                self.pub_reference.publish(message)
            except Exception:  # shutting down
                return
        self.diagnostics.tick('plans')

    def _publish_extras(self, now: float, plan: Plan, solve_s: float) -> None:
        stamp = s_to_stamp(now)
        path = Path()
        path.header.stamp = stamp
        path.header.frame_id = 'world'
        for tip in plan.tip_m:
            pose = PoseStamped()
            pose.header = path.header
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
                float(v) for v in tip
            )
            pose.pose.orientation.w = 1.0
            path.poses.append(pose)
        marker = Marker(ns='planner', id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
        marker.header = path.header
        marker.scale.x = 0.004
        marker.color.g, marker.color.a = 0.8, 1.0
        marker.pose.orientation.w = 1.0
        marker.points = [Point(x=float(t[0]), y=float(t[1]), z=float(t[2])) for t in plan.tip_m]
        stats = plan.stats
        values = [
            solve_s,
            plan.cost,
            plan.min_clearance_m,
            plan.min_margin_m,
            float(plan.feasible),
            float(stats.num_violating_samples),
            float(stats.used_fallback),
            float(self.overruns),
            float(stats.num_samples),
            float(stats.iterations),
            float(self.budget.min_samples if self.budget is not None else 0),
        ]
        stats_message = Float64MultiArray(data=[v if math.isfinite(v) else 1.0e9 for v in values])
        stats_message.layout.dim = [
            MultiArrayDimension(label=','.join(STATS_LAYOUT), size=len(values), stride=1)
        ]
        try:
            self.pub_path.publish(path)
            self.pub_markers.publish(MarkerArray(markers=[marker]))
            self.pub_stats.publish(stats_message)
        except Exception:
            return
        self._solve_times.append(solve_s)
        recent = self._solve_times[-200:]
        self.diagnostics.set_value('solve_time_p50_ms', f'{1e3 * np.percentile(recent, 50):.2f}')
        self.diagnostics.set_value('solve_time_max_ms', f'{1e3 * max(recent):.2f}')
        self.diagnostics.set_value('min_clearance_m', f'{plan.min_clearance_m:.4f}')
        self._check_state_clock()
        if self.budget is not None:
            self.diagnostics.set_value('samples', str(stats.num_samples))
            self.diagnostics.set_value('budget_shrinks', str(self.budget.shrinks))
        if plan.feasible:
            self.diagnostics.set_status(diag.OK, 'planning')
        else:
            self.diagnostics.count('infeasible')
            self.diagnostics.set_status(diag.WARN, 'no feasible plan: stopping the arm safely')

    def _check_state_clock(self) -> None:
        """/arm/state's receipt - stamp on /diagnostics, and a warning when the rig's clock looks
        out of step with this one (docs/architecture.md, "Two computers")."""
        delays = self._state_delays
        if not delays.count:
            return
        self.diagnostics.set_value('state_delay_min_ms', f'{1e3 * delays.offset_s():.2f}')
        problem = delays.changed_problem(float(self.p['clock_skew_warn_s']))
        if problem is not None:
            self.diagnostics.set_value('state_clock', problem or 'ok')
            if problem:
                self.get_logger().warning(
                    f'/arm/state {problem}: the plans this host stamps are sampled on the '
                    "rig's clock; synchronise the clocks (chrony)"
                )

    def shutdown(self) -> None:
        if self._worker is not None:
            self._worker.join(timeout=2.0)


main = main_for(ReplannerNode)
