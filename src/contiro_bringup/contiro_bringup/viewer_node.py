"""viewer_node: the live view, a Foxglove WebSocket server fed from the graph (no ROS install
needed on the viewing side: open ``ws://HOST:PORT`` in Foxglove).

Serves, at ``rate_hz``:
- ``/contiro/scene`` (``foxglove.SceneUpdate``, protobuf): the estimated backbone and disks
  (/arm/state), the obstacle estimates with their ``uncertainty_sigmas`` ellipsoids
  (/obstacles/odom), the planned tip path (/planner/path), the task's tip path so far
  (/planner/task_tip); see contiro_bringup.live_view;
- ``/tf`` (``foxglove.FrameTransforms``): world, base_link, tip (from /arm/state), tip_imu,
  tip_sonar (contiro_model.frames), for the 3-D panel's frame list;
- ``/contiro/signals`` (JSON, one number per key, for the Plot panel): ``bending_error_rad``
  (/controller/debug), ``planned_clearance_m`` and ``solve_time_s`` (/planner/stats),
  ``tip_lateral_accel_g`` (/tip/imu), and ``true_clearance_m`` (/mock/min_clearance, on the
  mock only).

The server listens on ``host`` (default 127.0.0.1: only this machine; set 0.0.0.0 to view from
another one) and ``port`` (0: any free port, logged at start). The MarkerArray topics stay for
RViz on a full install. ``contiro up GRAPH --view`` adds this node to a graph.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64, Float64MultiArray

from contiro_bringup.live_view import LiveScene, ObstacleView
from contiro_ros_common import diagnostics as diag
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.params import ParamSpec, declare_node_parameters, declare_rig_parameters
from contiro_ros_common.qos import qos_for_topic

G0_M_S2 = 9.80665

PARAMS = (
    ParamSpec('host', '127.0.0.1', 'address the Foxglove WebSocket server listens on'),
    ParamSpec('port', 8765, 'its port (0: any free port, logged at start)', 0, 65535),
    ParamSpec('rate_hz', 20.0, 'scene and signals sent this often [Hz]', 0.5, 100.0),
    ParamSpec(
        'uncertainty_sigmas',
        3.0,
        'obstacle uncertainty drawn at this many standard deviations of the position estimate',
        0.0,
        10.0,
    ),
    ParamSpec(
        'obstacles.ids', ['static_0', 'slider_0'], 'obstacle ids (= /obstacles/odom child_frame_id)'
    ),
    ParamSpec('obstacles.radii_m', [0.025, 0.025], 'their radii [m], one per id'),
)


def _labelled(message: Float64MultiArray) -> dict[str, float]:
    """A contiro MultiArray (field names in the first dimension's label) as a dict."""
    if not message.layout.dim:
        return {}
    labels = [label.strip() for label in message.layout.dim[0].label.split(',')]
    return dict(zip(labels, (float(v) for v in message.data), strict=False))


class ViewerNode(Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__('viewer', **node_options)
        self.rig = declare_rig_parameters(self)
        p = declare_node_parameters(self, PARAMS)
        if len(p['obstacles.ids']) != len(p['obstacles.radii_m']):
            raise StartupError('parameter obstacles.radii_m needs one radius per obstacles.ids')
        self.radii = dict(zip(p['obstacles.ids'], p['obstacles.radii_m'], strict=True))
        self.scene = LiveScene(self.rig, float(p['uncertainty_sigmas']))
        import foxglove
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        try:
            self.server = foxglove.start_server(
                name='contiro', host=str(p['host']), port=int(p['port'])
            )
        except Exception as error:  # the port is taken, the address is not ours
            raise StartupError(
                f'live view: cannot listen on {p["host"]}:{p["port"]}: {error}'
            ) from None
        self.scene_channel = SceneUpdateChannel('/contiro/scene')
        self.signals_channel = foxglove.Channel('/contiro/signals', message_encoding='json')
        self.frames_channel = FrameTransformsChannel('/tf')
        self.get_logger().info(
            f'live view: open ws://{p["host"]}:{self.server.port} in Foxglove '
            '(scene /contiro/scene, frames /tf, plots /contiro/signals)'
        )
        self.diagnostics = diag.DiagnosticsReporter(self, hardware_id='foxglove')
        self.diagnostics.set_value('url', f'ws://{p["host"]}:{self.server.port}')
        # Streams of which only the newest message matters are kept serialised and decoded when a
        # scene is sent (20 Hz), not per message: three of them run at 100 Hz, and decoding
        # each took the viewer to ~20 % of a core. The others need every message.
        self._latest: dict[str, tuple[type, Any, bytes]] = {}
        for topic, kind, callback in (
            ('/arm/state', JointState, self._on_state),
            ('/planner/path', Path, self._on_path),
            ('/planner/stats', Float64MultiArray, self._on_stats),
            ('/controller/debug', Float64MultiArray, self._on_debug),
            ('/tip/imu', Imu, self._on_imu),
            ('/mock/min_clearance', Float64, self._on_clearance),
        ):
            self.create_subscription(
                kind, topic, self._keeper(topic, kind, callback), qos_for_topic(topic), raw=True
            )
        for topic, kind, callback in (
            ('/obstacles/odom', Odometry, self._on_obstacle),
            ('/planner/task_tip', PointStamped, self._on_task_tip),
        ):
            self.create_subscription(kind, topic, callback, qos_for_topic(topic))
        self.create_timer(1.0 / float(p['rate_hz']), self._send)
        self.sent = 0

    def _keeper(self, topic: str, kind: type, callback: Any) -> Any:
        def keep(serialized: bytes) -> None:
            self._latest[topic] = (kind, callback, serialized)

        return keep

    def _decode_latest(self) -> None:
        from rclpy.serialization import deserialize_message

        latest, self._latest = self._latest, {}
        for kind, callback, serialized in latest.values():
            try:
                callback(deserialize_message(serialized, kind))
            except Exception as error:  # a malformed message: skip it, say so
                self.diagnostics.count('decode_errors')
                self.diagnostics.error(f'live view: {error}')

    # ------------------------------------------------------------------ inputs
    def _on_state(self, message: JointState) -> None:
        if len(message.position) >= 2:
            self.scene.set_bending(np.array(message.position[:2], dtype=np.float64))

    def _on_obstacle(self, message: Odometry) -> None:
        p = message.pose.pose.position
        covariance = np.asarray(message.pose.covariance, dtype=np.float64).reshape(6, 6)[:3, :3]
        radius = self.radii.get(message.child_frame_id, 0.5 * self.rig.static_obstacle_diameter_m)
        self.scene.set_obstacle(
            ObstacleView(message.child_frame_id, np.array([p.x, p.y, p.z]), radius, covariance)
        )

    def _on_path(self, message: Path) -> None:
        points = [(q.pose.position.x, q.pose.position.y, q.pose.position.z) for q in message.poses]
        if points:
            self.scene.set_plan(np.array(points, dtype=np.float64))

    def _on_task_tip(self, message: PointStamped) -> None:
        q = message.point
        self.scene.add_task_tip(np.array([q.x, q.y, q.z]))

    def _on_stats(self, message: Float64MultiArray) -> None:
        stats = _labelled(message)
        self.scene.set_signal('solve_time_s', stats.get('solve_time_s', math.nan))
        self.scene.set_signal('planned_clearance_m', stats.get('min_clearance_m', math.nan))

    def _on_debug(self, message: Float64MultiArray) -> None:
        debug = _labelled(message)
        error = math.hypot(debug.get('error_x_rad', math.nan), debug.get('error_y_rad', math.nan))
        self.scene.set_signal('bending_error_rad', error)

    def _on_imu(self, message: Imu) -> None:
        a = message.linear_acceleration
        self.scene.set_signal('tip_lateral_accel_g', math.hypot(a.x, a.y) / G0_M_S2)

    def _on_clearance(self, message: Float64) -> None:
        self.scene.set_signal('true_clearance_m', float(message.data))

    # ------------------------------------------------------------------ output
    def _send(self) -> None:
        self._decode_latest()
        now_ns = self.get_clock().now().nanoseconds
        self.scene_channel.log(self.scene.scene(now_ns), log_time=now_ns)
        self.frames_channel.log(self.scene.frame_transforms(now_ns), log_time=now_ns)
        if self.scene.signals:
            self.signals_channel.log(dict(self.scene.signals), log_time=now_ns)
        self.sent += 1
        self.diagnostics.tick('sent')
        self.diagnostics.set_status(diag.OK, 'serving')

    def shutdown(self) -> None:
        self.server.stop()


main = main_for(ViewerNode)
