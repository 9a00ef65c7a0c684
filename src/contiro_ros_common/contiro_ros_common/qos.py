"""QoS profiles of the contiro graph, defined once and reused by nodes, the mock and the bags."""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

# Sensor streams: newest data wins, a late sample is worth nothing (REP 2003 sensor data).
SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
# Commands and references: must arrive, only the newest matters.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# Estimates consumed by several nodes (one message per obstacle per cycle): reliable, some depth.
STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# Latched information (/estop): late joiners get the last value.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Event logs a test or viewer reads after the fact (the mock's fault events and servo output
# changes): every event kept, late joiners get the recent history.
EVENT_LOG_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Viewers, diagnostics: the ROS default.
DEFAULT_QOS = QoSProfile(depth=10)
# /tf and /tf_static as tf2_ros' broadcasters offer them (its listeners request the same).
TF_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
TF_STATIC_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# Topic -> profile for every topic of the graph (bags write these as offered QoS).
TOPIC_QOS: dict[str, QoSProfile] = {
    '/tip/range': SENSOR_QOS,
    '/tip/imu': SENSOR_QOS,
    '/encoders/joint_states': SENSOR_QOS,
    '/servo/joint_states': SENSOR_QOS,
    '/servo/command': COMMAND_QOS,
    '/arm/state': COMMAND_QOS,
    '/arm/tip_pose': DEFAULT_QOS,
    '/obstacles/odom': STATE_QOS,
    '/obstacles/markers': DEFAULT_QOS,
    '/planner/reference': COMMAND_QOS,
    '/planner/path': DEFAULT_QOS,
    '/planner/task_tip': DEFAULT_QOS,
    '/planner/stats': DEFAULT_QOS,
    '/planner/markers': DEFAULT_QOS,
    '/controller/debug': DEFAULT_QOS,
    '/estop': LATCHED_QOS,
    '/servo/output_active': LATCHED_QOS,
    '/diagnostics': DEFAULT_QOS,
    '/tf': TF_QOS,
    '/tf_static': TF_STATIC_QOS,
    '/mock/fault_events': EVENT_LOG_QOS,
    '/mock/servo_torque_enable': EVENT_LOG_QOS,
}


def qos_for_topic(topic: str) -> QoSProfile:
    """The profile a topic is published with (ground truth under /mock/ uses the default)."""
    return TOPIC_QOS.get(topic, DEFAULT_QOS)
