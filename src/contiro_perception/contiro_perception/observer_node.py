"""observer_node: arm state and obstacle states for the planners (paper Sec. 2.2, 2.4).

Thin ROS wrapper around the ROS-free estimators (docs/perception.md):

* arm: :class:`~contiro_perception.arm_state.ArmStateEstimator` on /encoders/joint_states and/or
  /servo/joint_states (``arm.source``: the primary stream; the other one is only fed while the
  primary is stale, or both are blended with ``arm.encoder_weight``), optional /tip/imu attitude
  blend (``arm.imu_weight``) -> /arm/state (bend_x, bend_y: position + velocity; published on
  every accepted sample, and from the timer while coasting, at most ``arm.max_publish_coast_s``)
  and /arm/tip_pose (paper eq. (1)). Servo samples are corrected by a
  :class:`~contiro_perception.servo_calibration.ServoCalibration` fitted on the encoders
  (``arm.servo_calibration``); the servo stream stands in for the encoders only while that fit
  is trusted, else /arm/state ends;
* obstacles: one estimator per configured obstacle (``estimator``: super_twisting | kalman |
  finite_difference, :func:`~contiro_perception.obstacle_estimator.make_estimator`, paper eq. (9)),
  fed by the external camera (/camera/obstacles, TransformStamped: header.frame_id = world,
  child_frame_id = obstacle id, translation = centre) and by the tip sonar (/tip/range, centre
  along the beam from the estimated tip pose, associated to the predicted obstacle with the
  smallest Mahalanobis distance). Sliders (``obstacles.dynamic``) have their measurements
  projected on their rail. A vertical cylinder's axis has no height: a sonar hit only informs
  x, y (z is taken from the track).
  -> /obstacles/odom (one Odometry per obstacle, child_frame_id = id, twist in world axes,
  pose/twist covariance from the estimator) at ``publish_rate_hz``, /obstacles/markers.

Bad input (NaN/inf, REP 117 +-inf ranges, stamps older than ``stale_timeout_s`` or in the future,
out of order, outside the gate, unknown ids, camera detections not in ``world``) is rejected and
counted per source and reason on /diagnostics; estimates then coast with growing covariance.
Nothing non-finite is published. An input with no valid sample for ``input_timeout_s`` is listed
in ``silent_inputs`` (status WARN) and a switch of the arm stream (``arm_stream``) is reported,
both on /diagnostics at once (contiro_perception.sources).

Parameters: ``declare_node_parameters``; the ``live`` ones retune the running estimators, the
arm estimator, the stream selector and the timers in place (``_check`` refuses what they cannot
use, with the reason), the others are read-only (docs/perception.md, "Live parameters").
Output stamps come from the node clock; the estimates are extrapolated to that time.

Per-message cost: the estimators run their compiled steps (contiro_perception.kernels); the
output messages, their arrays and the diagnostics rate meters are made once and refilled; the
per-obstacle status strings are built by a 2 Hz timer, not per cycle. Callbacks that find the
context shut down (SIGINT/SIGTERM) return quietly instead of failing to publish.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from geometry_msgs.msg import Point, PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState, Range
from visualization_msgs.msg import Marker, MarkerArray

from contiro_model import frames
from contiro_perception import kernels as pk
from contiro_perception.arm_state import ArmStateEstimator, arm_tuning
from contiro_perception.obstacle_estimator import (
    CHI2_3DOF_99_99,
    estimator_tuning,
    make_estimator,
)
from contiro_perception.obstacle_measurement import (
    RailLine,
    SonarMount,
    project_covariance_onto_line,
    range_is_valid,
)
from contiro_perception.servo_calibration import ServoCalibration
from contiro_perception.sources import (
    FEED,
    OUT_OF_ORDER,
    UNTRUSTED,
    ArmSourceSelector,
    SourceWatch,
)
from contiro_ros_common import diagnostics as diag
from contiro_ros_common.conversions import (
    ARM_JOINTS,
    ENCODER_JOINTS,
    SERVO_JOINTS,
    WORLD_FRAME,
    MessageError,
    read_joint_state,
    s_to_stamp,
    stamp_to_s,
)
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.params import (
    ParamSpec,
    declare_node_parameters,
    declare_rig_parameters,
)
from contiro_ros_common.qos import (
    COMMAND_QOS,
    DEFAULT_QOS,
    SENSOR_QOS,
    STATE_QOS,
    qos_for_topic,
)
from contiro_ros_common.tf_broadcast import TfBroadcaster

KINDS = ('super_twisting', 'kalman', 'finite_difference')
UNKNOWN_ROTATION_VAR = 1.0e6  # Odometry orientation / angular-rate blocks: not estimated
STATUS_PERIOD_S = 0.5  # per-obstacle status strings for /diagnostics (reported at 1 Hz)

# Live parameters (``live=True``) take effect at once: the estimators, the arm estimator and the
# stream selector are retuned in place, the timers re-created. The others fix the node's
# structure (which estimator, which obstacles, which topics) and are read-only while it runs.
PARAMS = (
    ParamSpec('estimator', 'super_twisting', 'obstacle state estimator', choices=KINDS),
    ParamSpec(
        'publish_rate_hz',
        100.0,
        '/obstacles/odom rate (and arm coasting) [Hz]',
        1.0,
        500.0,
        live=True,
    ),
    ParamSpec(
        'markers_rate_hz', 10.0, '/obstacles/markers rate [Hz] (0: off)', 0.0, 100.0, live=True
    ),
    ParamSpec(
        'stale_timeout_s',
        0.5,
        'inputs stamped older than this are rejected [s]',
        1e-3,
        60.0,
        live=True,
    ),
    ParamSpec(
        'max_future_s', 0.1, 'inputs stamped further ahead are rejected [s]', 0.0, 10.0, live=True
    ),
    ParamSpec(
        'obstacle_timeout_s',
        2.0,
        'WARN when an obstacle has no update for [s]',
        0.01,
        3600.0,
        live=True,
    ),
    ParamSpec(
        'input_timeout_s',
        0.25,
        'an input with no accepted sample for this long is reported silent on /diagnostics [s]',
        0.01,
        60.0,
        live=True,
    ),
    # obstacles: the scene, no usable default (a rig user must state it)
    ParamSpec(
        'obstacles.ids',
        ['static_0', 'slider_0'],
        'obstacle ids (= camera child_frame_id)',
        required=True,
    ),
    ParamSpec(
        'obstacles.kinds',
        ['cylinder', 'sphere'],
        'cylinder (vertical) | sphere per id',
        required=True,
    ),
    ParamSpec(
        'obstacles.radii_m', [0.025, 0.025], 'radius per obstacle [m]', 0.0, 10.0, required=True
    ),
    ParamSpec(
        'obstacles.dynamic',
        [False, True],
        'per obstacle: moves on a rail (slider)',
        required=True,
    ),
    ParamSpec(
        'obstacles.rail_values',
        [0.1, 0.0, 0.55, 0.0, 1.0, 0.0],
        'per dynamic obstacle, in order: rail point xyz [m], direction xyz',
    ),
    ParamSpec(
        'obstacles.rail_floor_variance_m2', 1.0e-8, 'variance kept off-rail [m^2]', 1e-12, 1.0
    ),
    ParamSpec(
        'obstacles.cylinder_height_m', 0.6, 'cylinder marker height [m]', 0.0, 10.0, live=True
    ),
    # external source
    ParamSpec('camera.enabled', True, 'use the external obstacle positions'),
    ParamSpec('camera.topic', '/camera/obstacles', 'TransformStamped per detection (world -> id)'),
    ParamSpec(
        'camera.noise_m',
        0.002,
        'camera position noise, 1 sigma per axis [m]',
        1e-6,
        1.0,
        live=True,
    ),
    # sonar
    ParamSpec('sonar.enabled', True, 'use /tip/range'),
    ParamSpec('sonar.mount_offset_m', [0.0, 0.0, 0.0], 'sonar origin in the tip frame [m]'),
    ParamSpec('sonar.mount_axis', [0.0, 0.0, 1.0], 'sonar beam axis in the tip frame'),
    # frames (contiro_model.frames): /tf and /tf_static where tf2_msgs is installed
    ParamSpec('tf.enabled', True, 'publish the frame tree on /tf, /tf_static'),
    ParamSpec('tf.rate_hz', 30.0, 'rate of base_link -> tip on /tf [Hz]', 1.0, 200.0),
    ParamSpec(
        'sonar.association_gate_chi2',
        CHI2_3DOF_99_99,
        'squared Mahalanobis gate for associating a sonar centre',
        0.1,
        1.0e6,
        live=True,
    ),
    # estimator tuning (dynamic obstacles; static_* for the static ones)
    ParamSpec('gate_chi2', CHI2_3DOF_99_99, 'estimator Mahalanobis gate', 0.1, 1.0e6, live=True),
    ParamSpec(
        'max_consecutive_rejections', 8, 'gate rejections before re-init', 1, 10000, live=True
    ),
    ParamSpec(
        'initial_velocity_std_m_s', 0.1, 'initial velocity sigma [m/s]', 1e-6, 10.0, live=True
    ),
    ParamSpec(
        'max_coast_s',
        60.0,
        'extrapolation (and covariance growth) limit without measurements [s]',
        0.01,
        3600.0,
        live=True,
    ),
    # > 0: with no acceleration noise the twist covariance would not grow while coasting
    ParamSpec(
        'coast_accel_psd_m2_s3',
        1.0e-4,
        'STO/FD: coasting covariance PSD',
        1e-12,
        100.0,
        live=True,
    ),
    ParamSpec(
        'residual_tau_s',
        0.5,
        'STO/FD: residual covariance time constant [s]',
        1e-3,
        100.0,
        live=True,
    ),
    ParamSpec(
        'velocity_std_floor_m_s',
        1.0e-4,
        'STO/FD: velocity sigma floor [m/s]',
        1e-9,
        1.0,
        live=True,
    ),
    ParamSpec(
        'super_twisting.lipschitz_bound_m_s2',
        1.0,
        'STO L, dynamic [m/s^2]',
        1e-6,
        1e4,
        live=True,
    ),
    ParamSpec(
        'super_twisting.static_lipschitz_bound_m_s2',
        0.02,
        'STO L, static',
        1e-6,
        1e4,
        live=True,
    ),
    ParamSpec(
        'kalman.accel_psd_m2_s3', 3.0e-3, 'KF process noise q, dynamic', 1e-12, 100.0, live=True
    ),
    ParamSpec(
        'kalman.static_accel_psd_m2_s3',
        1.0e-6,
        'KF process noise q, static',
        1e-12,
        100.0,
        live=True,
    ),
    ParamSpec(
        'finite_difference.cutoff_hz', 1.0, 'FD low-pass cut-off, dynamic', 1e-4, 100.0, live=True
    ),
    ParamSpec(
        'finite_difference.static_cutoff_hz', 0.1, 'FD cut-off, static', 1e-4, 100.0, live=True
    ),
    # arm
    ParamSpec(
        'arm.source',
        'encoders',
        'primary arm stream; the other is fed only while it is stale (blend: both)',
        choices=('encoders', 'servo', 'blend'),
    ),
    ParamSpec('arm.encoder_weight', 0.5, 'blend weight of the encoders', 0.0, 1.0, live=True),
    ParamSpec('arm.imu_weight', 0.0, 'IMU attitude blend weight (0: off)', 0.0, 1.0, live=True),
    ParamSpec('arm.lipschitz_bound_rad_s2', 20.0, "arm STO bound on |u''|", 1e-3, 1e5, live=True),
    ParamSpec(
        'arm.encoder_pulley_radius_m',
        0.0,
        'encoder spool radius (0: rig pulley)',
        0.0,
        1.0,
        live=True,
    ),
    ParamSpec(
        'arm.encoder_offsets_rad',
        [0.0, 0.0, 0.0, 0.0],
        'encoder zero offsets [rad]',
        live=True,
    ),
    ParamSpec('arm.max_source_age_s', 0.05, 'sample age for blending [s]', 1e-3, 10.0, live=True),
    ParamSpec(
        'arm.fallback_timeout_s',
        0.05,
        'feed the other stream when the primary one is silent this long [s]',
        0.0,
        3600.0,
        live=True,
    ),
    ParamSpec('arm.max_coast_s', 0.5, 'arm extrapolation limit [s]', 0.0, 10.0, live=True),
    ParamSpec(
        'arm.max_publish_coast_s',
        0.1,
        'publish a coasting arm state at most this long after the last sample [s]',
        0.0,
        10.0,
        live=True,
    ),
    ParamSpec(
        'arm.servo_calibration',
        True,
        'fit encoder bending ~ G servo bending + b; the servo stream is used corrected, and '
        'as a fallback only while the fit holds',
    ),
    ParamSpec(
        'arm.calibration_time_constant_s', 30.0, 'calibration forgetting time [s]', 0.1, 3600.0
    ),
    ParamSpec(
        'arm.calibration_max_residual_rad',
        0.03,
        'calibration residual RMS above which the servo fallback is refused [rad]',
        1e-4,
        1.0,
    ),
    ParamSpec('arm.calibration_min_pairs', 200, 'pairs before the fit is trusted', 1, 1000000),
)

#: Live parameters that tune only one estimator kind (refused, with the reason, for the others).
KIND_PARAMS = {
    'coast_accel_psd_m2_s3': ('super_twisting', 'finite_difference'),
    'residual_tau_s': ('super_twisting', 'finite_difference'),
    'velocity_std_floor_m_s': ('super_twisting', 'finite_difference'),
    'super_twisting.lipschitz_bound_m_s2': ('super_twisting',),
    'super_twisting.static_lipschitz_bound_m_s2': ('super_twisting',),
    'kalman.accel_psd_m2_s3': ('kalman',),
    'kalman.static_accel_psd_m2_s3': ('kalman',),
    'finite_difference.cutoff_hz': ('finite_difference',),
    'finite_difference.static_cutoff_hz': ('finite_difference',),
}
ESTIMATOR_PARAMS = frozenset(
    {
        'gate_chi2',
        'max_consecutive_rejections',
        'initial_velocity_std_m_s',
        'max_coast_s',
        'camera.noise_m',
        *KIND_PARAMS,
    }
)
ARM_PARAMS = {
    'arm.lipschitz_bound_rad_s2': 'lipschitz_bound_rad_s2',
    'arm.imu_weight': 'imu_weight',
    'arm.encoder_weight': 'encoder_weight',
    'arm.encoder_pulley_radius_m': 'encoder_pulley_radius_m',
    'arm.encoder_offsets_rad': 'encoder_offsets_rad',
    'arm.max_source_age_s': 'max_source_age_s',
    'arm.max_coast_s': 'max_coast_s',
}
#: Inputs watched for silence (the IMU only while it is used).
SOURCES = ('encoders', 'servo', 'camera', 'sonar', 'imu')


class _Track:
    """One configured obstacle and its estimator."""

    def __init__(
        self,
        obstacle_id: str,
        kind: str,
        radius_m: float,
        rail: RailLine | None,
        estimator: object,
    ) -> None:
        self.obstacle_id = obstacle_id
        self.kind = kind
        self.radius_m = radius_m
        self.rail = rail
        self.estimator = estimator
        # Made once, refilled each cycle (no per-cycle message construction).
        self.odom = Odometry()
        self.odom.header.frame_id = 'world'
        self.odom.child_frame_id = obstacle_id
        self.odom.pose.pose.orientation.w = 1.0
        for field in (self.odom.pose.covariance, self.odom.twist.covariance):
            block = field.reshape(6, 6)
            block[3:6, 3:6] = UNKNOWN_ROTATION_VAR * np.eye(3)
        self.camera_var_m2 = np.zeros(3)  # set by the node: constant per track
        self.camera_z = np.zeros(3)
        self.sonar_centre = np.zeros(3)
        self.sonar_cov = np.zeros((3, 3))
        self.sonar_var = np.zeros(3)
        self.sonar_key = f'sonar_associated_{obstacle_id}'
        self.rail_point = np.array(rail.point_m if rail is not None else (0.0, 0.0, 0.0))
        self.rail_direction = np.array(rail.direction if rail is not None else (1.0, 0.0, 0.0))
        self.rail_floor = float(rail.floor_variance_m2) if rail is not None else 1.0


def _write_stamp(stamp: Any, t_s: float) -> None:
    """``s_to_stamp`` into an existing builtin_interfaces/Time."""
    sec = math.floor(t_s)
    stamp.sec = sec
    stamp.nanosec = round((t_s - sec) * 1e9) % 1_000_000_000


def _quiet_on_shutdown(callback: Callable[..., None]) -> Callable[..., None]:
    """Run ``callback`` unless the context is shut down; swallow its failure if that happened
    meanwhile.

    rclpy's SIGINT/SIGTERM handler shuts the context down between two callbacks or during one;
    a publish then fails with "publisher's context is invalid" and the executor would log it
    as a FATAL exception. That is the shutdown, not a fault. Any failure while the context is
    fine propagates.
    """
    node = callback.__self__  # type: ignore[attr-defined]

    @functools.wraps(callback)
    def guarded(*args: Any) -> None:
        if not node.context.ok():
            return
        try:
            callback(*args)
        except Exception:
            if node.context.ok():
                raise

    return guarded


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class ObserverNode(Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__('observer', **node_options)
        self.rig = declare_rig_parameters(self)
        self._node_clock = self.get_clock()  # looked up once: read on every message
        p = declare_node_parameters(self, PARAMS, apply=self._apply, check=self._check)
        self.p = p
        self.kind = p['estimator']
        self.diagnostics = diag.DiagnosticsReporter(self, hardware_id='observer')
        self.diagnostics.set_value('estimator', self.kind)
        self.diagnostics.set_value('arm_source', p['arm.source'])
        self.tracks = self._make_tracks(p)
        self.by_id = {t.obstacle_id: t for t in self.tracks}
        self._set_camera_variances(float(p['camera.noise_m']))

        try:
            self.mount = SonarMount(
                tuple(float(v) for v in p['sonar.mount_offset_m']),  # type: ignore[arg-type]
                tuple(float(v) for v in p['sonar.mount_axis']),  # type: ignore[arg-type]
            )
        except (ValueError, TypeError) as error:
            raise StartupError(f'sonar mount: {error}') from None

        source = p['arm.source']
        self.calibration = (
            ServoCalibration(
                time_constant_s=p['arm.calibration_time_constant_s'],
                max_residual_rad=p['arm.calibration_max_residual_rad'],
                min_pairs=p['arm.calibration_min_pairs'],
            )
            if p['arm.servo_calibration']
            else None
        )
        try:
            self.arm = ArmStateEstimator(
                self.rig, calibration=self.calibration, **self._arm_tuning(p)
            )
        except ValueError as error:
            raise StartupError(f'arm estimator parameters: {error}') from None
        self._max_publish_coast_s = float(p['arm.max_publish_coast_s'])
        self.arm_source = source
        self.selector = ArmSourceSelector(source, p['arm.fallback_timeout_s'])
        self.watch = SourceWatch(SOURCES, p['input_timeout_s'])
        self._arm_feeding = ''
        self._last_arm_publish_s = -math.inf
        self._now_checked_s = -math.inf  # node clock read by the last _check_stamp
        self.period_s = 1.0 / p['publish_rate_hz']
        # Parameters read on every message, looked up once (and refreshed by _apply).
        self._stale_timeout_s = float(p['stale_timeout_s'])
        self._max_future_s = float(p['max_future_s'])
        self._obstacle_timeout_s = float(p['obstacle_timeout_s'])
        self._association_gate = float(p['sonar.association_gate_chi2'])
        self._cylinder_height_m = float(p['obstacles.cylinder_height_m'])
        self._names = {'servo': list(SERVO_JOINTS), 'encoders': list(ENCODER_JOINTS)}
        self._meters: dict[str, diag.RateMeter] = {}
        self._accepted_keys = {
            source: f'{source}_accepted' for source in ('servo', 'encoders', 'camera', 'sonar')
        }
        # Output messages and arrays, made once and refilled.
        self._u = np.zeros(2)
        self._du = np.zeros(2)
        self._x6 = np.zeros(6)
        self._cov6 = np.zeros((6, 6))
        self._tip_rot = np.eye(3)
        self._tip_pos = np.zeros(3)
        self._work = np.zeros((3, 10))
        self._mount_offset = np.array(self.mount.offset_m, dtype=np.float64)
        self._mount_axis = np.array(self.mount.axis, dtype=np.float64)
        self._arm_msg = JointState(name=list(ARM_JOINTS), position=[0.0, 0.0], velocity=[0.0, 0.0])
        self._tip_msg = PoseStamped()
        self._tip_msg.header.frame_id = 'world'

        self.pub_arm = self.create_publisher(JointState, '/arm/state', COMMAND_QOS)
        self.pub_tip = self.create_publisher(PoseStamped, '/arm/tip_pose', DEFAULT_QOS)
        self.pub_odom = self.create_publisher(Odometry, '/obstacles/odom', STATE_QOS)
        self.pub_markers = self.create_publisher(MarkerArray, '/obstacles/markers', DEFAULT_QOS)

        quiet = _quiet_on_shutdown
        self.create_subscription(
            JointState,
            '/servo/joint_states',
            quiet(self._on_servo),
            qos_for_topic('/servo/joint_states'),
        )
        self.create_subscription(
            JointState,
            '/encoders/joint_states',
            quiet(self._on_encoders),
            qos_for_topic('/encoders/joint_states'),
        )
        self._imu_subscription: Any = None
        if p['arm.imu_weight'] > 0.0:
            self._subscribe_imu()
        if p['sonar.enabled']:
            self.create_subscription(Range, '/tip/range', quiet(self._on_range), SENSOR_QOS)
        if p['camera.enabled']:
            self.create_subscription(
                TransformStamped, p['camera.topic'], quiet(self._on_camera), STATE_QOS
            )
        self._timer = self.create_timer(self.period_s, quiet(self._on_timer))
        self.create_timer(STATUS_PERIOD_S, quiet(self._update_status))
        self._markers_timer: Any = None
        self._set_markers_rate(float(p['markers_rate_hz']))
        self._start_tf(p)
        self.diagnostics.set_status(diag.WARN, 'waiting for input')
        self._warm_up()

    # ------------------------------------------------------------------ live parameters
    def _estimator_tuning(self, p: dict[str, Any], static: bool) -> dict[str, Any]:
        """Keyword arguments of the estimator of a static / dynamic obstacle (the tuning part,
        which ``retune`` accepts too): ``obstacle_estimator.estimator_tuning``."""
        return estimator_tuning(self.kind, p, static)

    @staticmethod
    def _arm_tuning(p: dict[str, Any]) -> dict[str, Any]:
        return arm_tuning(p)

    def _check(self, changed: dict[str, Any]) -> str | None:
        """Why a live change cannot be used, or None (nothing is applied here)."""
        for name in changed:
            kinds = KIND_PARAMS.get(name)
            if kinds is not None and self.kind not in kinds:
                return (
                    f'{name} tunes the {" / ".join(kinds)} estimator; this observer runs '
                    f'{self.kind} (estimator is fixed at start)'
                )
        if 'arm.encoder_weight' in changed and self.arm_source != 'blend':
            return (
                f'arm.encoder_weight is used only with arm.source blend; this observer runs '
                f'arm.source {self.arm_source} (fixed at start)'
            )
        merged = {**self.p, **changed}
        if 'arm.encoder_offsets_rad' in changed and len(changed['arm.encoder_offsets_rad']) != 4:
            return 'arm.encoder_offsets_rad needs 4 values (one per encoder)'
        try:
            for static in (False, True):  # the same checks the running estimators make
                make_estimator(self.kind, **self._estimator_tuning(merged, static))
            ArmStateEstimator(self.rig, **self._arm_tuning(merged))
        except (ValueError, TypeError) as error:
            return f'refused: {error}'
        return None

    def _apply(self, changed: dict[str, Any]) -> None:
        """Apply checked live values to the running estimators, selector and timers."""
        self.p.update(changed)
        p = self.p
        if ESTIMATOR_PARAMS.intersection(changed):
            for track in self.tracks:
                track.estimator.retune(  # type: ignore[attr-defined]
                    **self._estimator_tuning(p, static=track.rail is None)
                )
            if 'camera.noise_m' in changed:
                self._set_camera_variances(float(p['camera.noise_m']))
        arm_changes = {ARM_PARAMS[n] for n in changed if n in ARM_PARAMS}
        if arm_changes:
            tuning = self._arm_tuning(p)
            self.arm.retune(**{k: tuning[k] for k in arm_changes})
        if 'arm.imu_weight' in changed and p['arm.imu_weight'] > 0.0:
            self._subscribe_imu()
        if 'arm.fallback_timeout_s' in changed:
            self.selector.fallback_timeout_s = float(p['arm.fallback_timeout_s'])
        self._max_publish_coast_s = float(p['arm.max_publish_coast_s'])
        if 'input_timeout_s' in changed:
            self.watch.timeout_s = float(p['input_timeout_s'])
        self._stale_timeout_s = float(p['stale_timeout_s'])
        self._max_future_s = float(p['max_future_s'])
        self._obstacle_timeout_s = float(p['obstacle_timeout_s'])
        self._association_gate = float(p['sonar.association_gate_chi2'])
        self._cylinder_height_m = float(p['obstacles.cylinder_height_m'])
        if 'publish_rate_hz' in changed:
            self.period_s = 1.0 / float(p['publish_rate_hz'])
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(self.period_s, _quiet_on_shutdown(self._on_timer))
        if 'markers_rate_hz' in changed:
            self._set_markers_rate(float(p['markers_rate_hz']))
        self.diagnostics.count('live_parameter_changes')

    def _set_camera_variances(self, noise_m: float) -> None:
        """A camera sample's per-axis variance per track (constant: the noise and the rail are
        fixed between parameter changes); refilled in place."""
        for track in self.tracks:
            cov = noise_m**2 * np.eye(3)
            if track.rail is not None:
                cov = project_covariance_onto_line(
                    cov, track.rail.direction, track.rail.floor_variance_m2
                )
            track.camera_var_m2[:] = np.diag(cov)

    def _set_markers_rate(self, rate_hz: float) -> None:
        if self._markers_timer is not None:
            self.destroy_timer(self._markers_timer)
            self._markers_timer = None
        if rate_hz > 0.0:
            self._markers_timer = self.create_timer(
                1.0 / rate_hz, _quiet_on_shutdown(self._publish_markers)
            )

    def _subscribe_imu(self) -> None:
        if self._imu_subscription is None:
            self._imu_subscription = self.create_subscription(
                Imu, '/tip/imu', _quiet_on_shutdown(self._on_imu), SENSOR_QOS
            )

    def _warm_up(self) -> None:
        """Compile (first start on a machine, ~3 s) or load from numba's disk cache (~0.4 s)
        every kernel of the callbacks now, before spinning, with the argument types the
        callbacks use: otherwise the first samples wait for it and are rejected as stale."""
        buffer = JointState(position=[0.0, 0.0, 0.0, 0.0]).position
        angles = np.frombuffer(buffer, dtype=np.float64)  # what _read_positions passes on
        pk.all_finite(angles)
        arm = ArmStateEstimator(self.rig)
        arm.update_encoder_angles(0.0, angles)
        arm.update_servo_angles(0.005, angles)
        arm.update_encoder_angles(0.01, angles)
        arm.predict(0.02)
        arm.state_into(self._u, self._du)
        est = make_estimator(self.kind)
        x, cov = self._x6, self._cov6
        for k in range(3):
            est.update(0.1 * k, np.array([0.1, 0.2, 0.3]), np.full(3, 1e-6))
        est.predict(0.5)
        est.state_into(x, cov)
        pk.all_finite(cov.reshape(36))
        odom = Odometry()
        pk.fill_odometry_covariances(cov, odom.pose.covariance, odom.twist.covariance)
        u0, u1 = float(self._u[0]), float(self._u[1])
        pk.tip_pose(u0, u1, self.rig.arm_length_m)
        pk.tip_rotation_into(u0, u1, self._tip_rot)
        for track in self.tracks:
            pk.project_onto_line_into(
                track.camera_z, track.rail_point, track.rail_direction, track.camera_z
            )
            pk.sonar_measurement(
                0.3,
                self._tip_pos,
                self._tip_rot,
                self._mount_offset,
                self._mount_axis,
                track.radius_m,
                0.003,
                0.26,
                track.rail is not None,
                track.rail_point,
                track.rail_direction,
                track.rail_floor,
                track.sonar_centre,
                track.sonar_cov,
            )
            pk.association_d2(
                track.sonar_centre, track.sonar_cov, x[0:3], cov[0:3, 0:3], self._work
            )

    # ------------------------------------------------------------------ set-up
    def _make_tracks(self, p: dict[str, object]) -> list[_Track]:
        ids = list(p['obstacles.ids'])  # type: ignore[call-overload]
        kinds = list(p['obstacles.kinds'])  # type: ignore[call-overload]
        radii = [float(r) for r in p['obstacles.radii_m']]  # type: ignore[attr-defined]
        dynamic = [bool(d) for d in p['obstacles.dynamic']]  # type: ignore[attr-defined]
        rails = [float(v) for v in p['obstacles.rail_values']]  # type: ignore[attr-defined]
        n = len(ids)
        if not (len(kinds) == len(radii) == len(dynamic) == n):
            raise StartupError(
                'obstacles.ids, kinds, radii_m and dynamic must have the same length '
                f'({n}, {len(kinds)}, {len(radii)}, {len(dynamic)})'
            )
        if len(set(ids)) != n:
            raise StartupError(f'obstacles.ids must be unique, got {ids}')
        bad = [k for k in kinds if k not in ('cylinder', 'sphere')]
        if bad:
            raise StartupError(f'obstacles.kinds must be cylinder or sphere, got {bad}')
        if len(rails) != 6 * sum(dynamic):
            raise StartupError(
                f'obstacles.rail_values needs 6 values per dynamic obstacle ({6 * sum(dynamic)}),'
                f' got {len(rails)}'
            )
        tracks = []
        k = 0
        for obstacle_id, kind, radius, moving in zip(ids, kinds, radii, dynamic, strict=True):
            rail = None
            if moving:
                v = rails[6 * k : 6 * k + 6]
                k += 1
                try:
                    rail = RailLine(
                        (v[0], v[1], v[2]),
                        (v[3], v[4], v[5]),
                        float(p['obstacles.rail_floor_variance_m2']),  # type: ignore[arg-type]
                    )
                except ValueError as error:
                    raise StartupError(f'rail of {obstacle_id}: {error}') from None
            tracks.append(
                _Track(obstacle_id, kind, radius, rail, self._make_estimator(p, static=not moving))
            )
        return tracks

    def _make_estimator(self, p: dict[str, object], static: bool) -> object:
        try:
            return make_estimator(self.kind, **self._estimator_tuning(p, static))
        except (ValueError, TypeError) as error:
            raise StartupError(f'estimator parameters: {error}') from None

    # ------------------------------------------------------------------ helpers
    def _now_s(self) -> float:
        return self._node_clock.now().nanoseconds * 1e-9

    def _reject(self, source: str, reason: str) -> None:
        self.diagnostics.count(f'{source}_rejected_{reason}')

    def _tick(self, key: str) -> None:
        """``diagnostics.tick`` with the rate meter looked up once per key."""
        meter = self._meters.get(key)
        if meter is None:
            meter = self.diagnostics.rates.setdefault(key, diag.RateMeter())
            self._meters[key] = meter
        self.diagnostics.counters[key] += 1
        meter.tick()

    def _check_stamp(self, source: str, t_s: float) -> bool:
        """Stamp sanity against the node clock (stale / future); counts the rejection."""
        now = self._now_s()
        self._now_checked_s = now
        if not math.isfinite(t_s):
            self._reject(source, 'nonfinite')
            return False
        if t_s < now - self._stale_timeout_s:
            self._reject(source, 'stale')
            return False
        if t_s > now + self._max_future_s:
            self._reject(source, 'future')
            return False
        return True

    def _offer(
        self, source: str, track: _Track, t_s: float, z: np.ndarray, var: np.ndarray
    ) -> bool:
        """Give a centre measurement to a track's estimator; count the outcome by reason."""
        est = track.estimator
        before = est.stats  # type: ignore[attr-defined]
        counts = (before.rejected_nonfinite, before.rejected_stale, before.rejected_gate)
        if est.update(t_s, z, var):  # type: ignore[attr-defined]
            self._tick(self._accepted_keys[source])
            return True
        after = est.stats  # type: ignore[attr-defined]
        if after.rejected_gate > counts[2]:
            self._reject(source, 'gate')
        elif after.rejected_stale > counts[1]:
            self._reject(source, 'out_of_order')
        else:
            self._reject(source, 'nonfinite')
        return False

    # ------------------------------------------------------------------ arm inputs
    def _on_servo(self, message: JointState) -> None:
        self._on_arm_sample('servo', message, SERVO_JOINTS)

    def _on_encoders(self, message: JointState) -> None:
        self._on_arm_sample('encoders', message, ENCODER_JOINTS)

    def _read_positions(self, source: str, message: JointState) -> np.ndarray | None:
        """The four positions in ``names`` order, or ``None`` (rejection counted).

        Fast path: the drivers send the joints in our order, so the array fields are read in
        place (no dict, no copies); anything else goes through ``read_joint_state``.
        """
        n = len(message.name)
        if (
            n == 4
            and len(message.position) == 4
            and len(message.velocity) in (0, 4)
            and len(message.effort) in (0, 4)
            and message.name == self._names[source]
        ):
            position = np.frombuffer(message.position, dtype=np.float64)
            finite = pk.all_finite(position)
            for field in (message.velocity, message.effort):
                if len(field):
                    finite = finite and pk.all_finite(np.frombuffer(field, dtype=np.float64))
            if not finite:
                self._reject(source, 'nonfinite')
                return None
            return position
        try:
            read, _velocity, _effort = read_joint_state(message, self._names[source])
        except MessageError:
            self._reject(source, 'nonfinite')
            return None
        if read is None:
            self._reject(source, 'no_position')
        return read

    def _on_arm_sample(self, source: str, message: JointState, names: tuple[str, ...]) -> None:
        del names  # self._names[source]
        t = stamp_to_s(message.header.stamp)
        position = self._read_positions(source, message)
        if position is None:
            return
        if not self._check_stamp(source, t):
            return
        self.watch.seen(source, self._now_checked_s)
        calibration = self.calibration
        trusted = source != 'servo' or calibration is None or calibration.trusted
        decision = self.selector.offer(source, t, trusted)
        if decision != FEED:
            if decision == OUT_OF_ORDER:
                self._reject(source, 'out_of_order')
                return
            # Not fed, but the calibration still sees both streams.
            if source == 'servo':
                self.arm.observe_servo_angles(t, position)
            else:
                self.arm.observe_encoder_angles(t, position)
            self.diagnostics.count(
                f'{source}_untrusted' if decision == UNTRUSTED else f'{source}_standby'
            )
            return
        if self.selector.feeding != self._arm_feeding:
            self._arm_stream_switched()
        update = (
            self.arm.update_servo_angles if source == 'servo' else self.arm.update_encoder_angles
        )
        if update(t, position):
            self._tick(self._accepted_keys[source])
            self._publish_arm(t)
        else:
            # Same stamp as the partner stream (kept for the blend) or non-finite result.
            self.diagnostics.count(f'{source}_not_fed')

    def _arm_stream_switched(self) -> None:
        """The arm estimate now comes from another stream: say so on /diagnostics at once."""
        self._arm_feeding = self.selector.feeding
        self.diagnostics.set_value('arm_stream', self._arm_feeding)
        self.diagnostics.set_value('arm_stream_switches', self.selector.switches)
        if self.selector.switches:
            self._update_status()
            self.diagnostics.publish()

    def _on_imu(self, message: Imu) -> None:
        t = stamp_to_s(message.header.stamp)
        q = message.orientation
        quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
        if not np.all(np.isfinite(quat)) or float(np.linalg.norm(quat)) < 1e-6:
            self._reject('imu', 'nonfinite')
            return
        if not self._check_stamp('imu', t):
            return
        self.watch.seen('imu', self._now_checked_s)
        if self.arm.update_imu_orientation(t, quat):
            self._tick('imu_accepted')
        else:
            self._reject('imu', 'nonfinite')

    # ------------------------------------------------------------------ obstacle inputs
    def _on_camera(self, message: TransformStamped) -> None:
        track = self.by_id.get(message.child_frame_id)
        if track is None:
            self._reject('camera', 'unknown_id')
            return
        if message.header.frame_id != WORLD_FRAME:
            self._reject('camera', 'wrong_frame')  # no transforms here: only world is usable
            return
        t = stamp_to_s(message.header.stamp)
        point = message.transform.translation
        x, y, z = point.x, point.y, point.z
        if not _finite(x, y, z):
            self._reject('camera', 'nonfinite')
            return
        if not self._check_stamp('camera', t):
            return
        self.watch.seen('camera', self._now_checked_s)
        centre = track.camera_z  # the estimators copy what they keep
        centre[0], centre[1], centre[2] = x, y, z
        if track.rail is not None:
            # project_onto_line, compiled.
            pk.project_onto_line_into(centre, track.rail_point, track.rail_direction, centre)
        self._offer('camera', track, t, centre, track.camera_var_m2)

    def _on_range(self, message: Range) -> None:
        r = float(message.range)
        if math.isnan(r):
            self._reject('sonar', 'nonfinite')
            return
        # No echo (+inf) or too close (-inf) are readings: the sonar is alive.
        self.watch.seen('sonar', self._now_s())
        if r == math.inf:
            self._reject('sonar', 'no_return')
            return
        if r == -math.inf:
            self._reject('sonar', 'too_close')
            return
        t = stamp_to_s(message.header.stamp)
        if not self._check_stamp('sonar', t):
            return
        lo = float(message.min_range) if _finite(message.min_range) else self.rig.sonar_min_range_m
        hi = float(message.max_range) if _finite(message.max_range) else self.rig.sonar_max_range_m
        if not range_is_valid(r, lo, hi):
            self._reject('sonar', 'out_of_range')
            return
        fov = float(message.field_of_view)
        if not (_finite(fov) and 0.0 < fov < math.pi):
            fov = self.rig.sonar_field_of_view_rad
        var = float(message.variance)
        # measurement_covariance reads the accuracy as a uniform +-a (variance a^2/3).
        accuracy = math.sqrt(3.0 * var) if _finite(var) and var > 0.0 else self.rig.sonar_accuracy_m
        self.arm.predict(t)
        u = self._u
        self.arm.state_into(u, self._du)
        u0, u1 = float(u[0]), float(u[1])
        tip_p, tip_r = self._tip_pos, self._tip_rot
        tip_p[0], tip_p[1], tip_p[2] = pk.tip_pose(u0, u1, self.rig.arm_length_m)[0:3]
        pk.tip_rotation_into(u0, u1, tip_r)
        x, pcov = self._x6, self._cov6
        best_d2 = math.inf
        best: _Track | None = None
        for track in self.tracks:
            est = track.estimator
            if not est.initialised:  # type: ignore[attr-defined]
                continue
            # obstacle_measurement_from_range (the range was checked above), compiled.
            centre, cov = track.sonar_centre, track.sonar_cov
            pk.sonar_measurement(
                r,
                tip_p,
                tip_r,
                self._mount_offset,
                self._mount_axis,
                track.radius_m,
                accuracy,
                fov,
                track.rail is not None,
                track.rail_point,
                track.rail_direction,
                track.rail_floor,
                centre,
                cov,
            )
            est.predict(t)  # type: ignore[attr-defined]
            est.state_into(x, pcov)  # type: ignore[attr-defined]
            if track.kind == 'cylinder':
                # The axis of a vertical cylinder has no height: keep the track's z.
                centre[2] = x[2]
                cov[2, :] = 0.0
                cov[:, 2] = 0.0
                cov[2, 2] = max(float(pcov[2, 2]), 1e-8)
            d2 = pk.association_d2(centre, cov, x[0:3], pcov[0:3, 0:3], self._work)
            if math.isfinite(d2) and (best is None or d2 < best_d2):
                best_d2, best = d2, track
        if best is None or best_d2 > self._association_gate:
            self._reject('sonar', 'unassociated')
            return
        cov = best.sonar_cov
        var = best.sonar_var
        var[0], var[1], var[2] = cov[0, 0], cov[1, 1], cov[2, 2]
        if self._offer('sonar', best, t, best.sonar_centre, var):
            self._tick(best.sonar_key)

    # ------------------------------------------------------------------ outputs
    def _start_tf(self, p: dict[str, Any]) -> None:
        self.tf: TfBroadcaster | None = None
        if not p['tf.enabled']:
            self.diagnostics.set_value('tf', 'off (tf.enabled is false)')
            return
        static = frames.static_transforms(self.mount.offset_m, self.mount.axis)
        self.tf = TfBroadcaster(self, static, s_to_stamp(self._now_s()))
        self.diagnostics.set_value('tf', self.tf.reason)
        if not self.tf.available:
            self.get_logger().info(self.tf.reason)
            return
        self.create_timer(1.0 / float(p['tf.rate_hz']), _quiet_on_shutdown(self._publish_tf))

    def _publish_tf(self) -> None:
        """base_link -> tip of the last published arm state, stamped like it."""
        if self.tf is None or self._last_arm_publish_s == -math.inf:
            return
        tip = frames.tip_transform(self._u, self.rig.arm_length_m)
        self.tf.publish(self._arm_msg.header.stamp, tip)

    def _publish_arm(self, t_s: float | None = None) -> None:
        """Publish the arm state at the sample time ``t_s`` or, coasting, at the node clock."""
        clock_now = self._now_s() if t_s is None else self._now_checked_s
        now = clock_now if t_s is None else t_s
        self.arm.predict(now)
        u, du = self._u, self._du
        self.arm.state_into(u, du)
        u0, u1, du0, du1 = float(u[0]), float(u[1]), float(du[0]), float(du[1])
        if not (_finite(u0, u1) and _finite(du0, du1)):
            self.diagnostics.count('output_nonfinite_suppressed')
            return
        arm = self._arm_msg
        _write_stamp(arm.header.stamp, now)
        position, velocity = arm.position, arm.velocity
        position[0], position[1] = u0, u1
        velocity[0], velocity[1] = du0, du1
        self.pub_arm.publish(arm)
        x, y, z, qx, qy, qz, qw = pk.tip_pose(u0, u1, self.rig.arm_length_m)
        tip = self._tip_msg
        tip.header.stamp = arm.header.stamp
        p, o = tip.pose.position, tip.pose.orientation
        p.x, p.y, p.z = x, y, z
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        self.pub_tip.publish(tip)
        # The clock read for this sample's stamp check (or just now, coasting): a second read
        # here would only move the coasting decision by the few us of this callback.
        self._last_arm_publish_s = clock_now
        self._tick('arm_published')

    def _on_timer(self) -> None:
        now = self._now_s()
        if self.watch.check(now):
            # An input went silent or came back: report it now, not at the next 1 Hz report.
            self._update_status()
            self.diagnostics.publish()
        if (
            self.arm.t_s > -math.inf
            and now - self._last_arm_publish_s > 1.5 * self.period_s
            and now - self.arm.sample_t_s <= self._max_publish_coast_s
        ):
            # Coasting: no arm sample for more than a period. Only briefly: a held state
            # stamped fresh would have the controller act on a pose the arm has left; past
            # max_publish_coast_s /arm/state ends and the controller holds, then stops.
            self._publish_arm()
        for track in self.tracks:
            est = track.estimator
            if not est.initialised:  # type: ignore[attr-defined]
                continue
            est.predict(now)  # type: ignore[attr-defined]
            if not self._fill_odometry(track, now):
                self.diagnostics.count('output_nonfinite_suppressed')
                continue
            self.pub_odom.publish(track.odom)
            self._tick('odom_published')

    def _fill_odometry(self, track: _Track, now_s: float) -> bool:
        """Refill ``track.odom`` with the estimate at the query time; ``False`` if not finite."""
        x, cov = self._x6, self._cov6
        track.estimator.state_into(x, cov)  # type: ignore[attr-defined]
        if not (pk.all_finite(x) and pk.all_finite(cov.reshape(36))):
            return False
        odom = track.odom
        _write_stamp(odom.header.stamp, now_s)
        pos = odom.pose.pose.position
        pos.x, pos.y, pos.z = float(x[0]), float(x[1]), float(x[2])
        lin = odom.twist.twist.linear
        lin.x, lin.y, lin.z = float(x[3]), float(x[4]), float(x[5])
        # The messages' covariances are numpy arrays: written in place.
        pk.fill_odometry_covariances(cov, odom.pose.covariance, odom.twist.covariance)
        return True

    def _update_status(self) -> None:
        """Counters and status line for /diagnostics (a 2 Hz timer: strings off the hot path)."""
        lost = [
            t.obstacle_id
            for t in self.tracks
            if t.estimator.initialised  # type: ignore[attr-defined]
            and t.estimator.time_since_update_s > self._obstacle_timeout_s  # type: ignore[attr-defined]
        ]
        started = [t for t in self.tracks if t.estimator.initialised]  # type: ignore[attr-defined]
        for track in self.tracks:
            s = track.estimator.stats  # type: ignore[attr-defined]
            self.diagnostics.set_value(
                f'obstacle_{track.obstacle_id}',
                f'accepted={s.accepted} nonfinite={s.rejected_nonfinite} stale={s.rejected_stale}'
                f' gate={s.rejected_gate} reinitialised={s.reinitialised}',
            )
        self.diagnostics.set_value('arm_accepted', self.arm.accepted)
        self.diagnostics.set_value('arm_rejected', self.arm.rejected)
        if self.calibration is not None:
            cal = self.calibration
            self.diagnostics.set_value('servo_calibration_trusted', cal.trusted)
            self.diagnostics.set_value('servo_calibration_pairs', cal.pairs)
            self.diagnostics.set_value(
                'servo_calibration_residual_rad', f'{cal.residual_rms_rad:.4f}'
            )
            g, b = cal.gain, cal.bias_rad
            self.diagnostics.set_value(
                'servo_calibration_g_b',
                ' '.join(f'{v:.3f}' for v in (*g.ravel(), *b)),
            )
        now = self._now_s()
        silent = self.watch.silent
        self.diagnostics.set_value('silent_inputs', ','.join(silent) if silent else 'none')
        for track in self.tracks:
            if track.estimator.initialised:  # type: ignore[attr-defined]
                age = max(0.0, now - track.estimator.last_update_s)  # type: ignore[attr-defined]
                self.diagnostics.set_value(f'coast_s_{track.obstacle_id}', f'{age:.3f}')
        notes = [f'{name} silent for {self.watch.silent_for_s(name, now):.2f} s' for name in silent]
        primary = self.arm_source
        if primary != 'blend' and self.selector.feeding not in ('', primary):
            notes.append(f'arm state from {self.selector.feeding} ({primary} silent)')
        if len(started) < len(self.tracks):
            missing = [t.obstacle_id for t in self.tracks if t not in started]
            notes.append('no measurement yet: ' + ', '.join(missing))
        elif lost:
            notes.append('coasting: ' + ', '.join(lost))
        if notes:
            self.diagnostics.set_status(diag.WARN, '; '.join(notes))
        else:
            self.diagnostics.set_status(diag.OK, f'tracking {len(self.tracks)} obstacles')

    def _publish_markers(self) -> None:
        stamp = s_to_stamp(self._now_s())
        array = MarkerArray()
        for i, track in enumerate(self.tracks):
            if not track.estimator.initialised:  # type: ignore[attr-defined]
                continue
            st = track.estimator.state  # type: ignore[attr-defined]
            p, v = st.position_m, st.velocity_m_s
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
                continue
            body = Marker()
            body.header.stamp = stamp
            body.header.frame_id = 'world'
            body.ns = 'obstacles'
            body.id = 2 * i
            body.action = Marker.ADD
            d = 2.0 * track.radius_m
            body.pose.orientation.w = 1.0
            body.pose.position.x, body.pose.position.y = float(p[0]), float(p[1])
            if track.kind == 'cylinder':
                h = self._cylinder_height_m
                body.type = Marker.CYLINDER
                body.pose.position.z = float(p[2]) + 0.5 * h
                body.scale.x, body.scale.y, body.scale.z = d, d, max(h, 1e-3)
            else:
                body.type = Marker.SPHERE
                body.pose.position.z = float(p[2])
                body.scale.x = body.scale.y = body.scale.z = max(d, 1e-3)
            body.color.r, body.color.g, body.color.b, body.color.a = (
                (0.9, 0.4, 0.1, 0.8) if track.rail is not None else (0.5, 0.5, 0.5, 0.8)
            )
            arrow = Marker()
            arrow.header = body.header
            arrow.ns = 'obstacle_velocity'
            arrow.id = 2 * i + 1
            arrow.type = Marker.ARROW
            arrow.action = Marker.ADD
            arrow.pose.orientation.w = 1.0
            start = Point()
            start.x, start.y, start.z = (float(x) for x in p)
            end = Point()
            end.x, end.y, end.z = (float(x) for x in p + 1.0 * v)  # 1 s of motion
            arrow.points = [start, end]
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.005, 0.01, 0.01
            arrow.color.g, arrow.color.a = 0.8, 1.0
            array.markers += [body, arrow]
        self.pub_markers.publish(array)


main = main_for(ObserverNode)
