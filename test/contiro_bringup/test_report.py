"""The run report computes its table from a bag: a synthetic bag with known errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from contiro_model import kinematics
from contiro_model.references import o_trajectory
from contiro_model.rig import load_rig


def write_bag(path: Path) -> dict[str, float]:
    from builtin_interfaces.msg import Duration
    from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from std_msgs.msg import Float64, Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from contiro_bringup.bag import _TYPESTORE, to_bag_qos
    from contiro_ros_common.conversions import s_to_stamp
    from contiro_ros_common.qos import qos_for_topic

    rig = load_rig()
    task = o_trajectory(rig=rig)
    offset = np.array([0.003, 0.0, 0.004])  # constant tip error: |e| = 5 mm
    types = {
        '/mock/tip_pose': 'geometry_msgs/msg/PoseStamped',
        '/planner/reference': 'trajectory_msgs/msg/JointTrajectory',
        '/mock/min_clearance': 'std_msgs/msg/Float64',
        '/planner/stats': 'std_msgs/msg/Float64MultiArray',
        '/mock/tip_specific_force': 'geometry_msgs/msg/Vector3Stamped',
        '/mock/obstacles': 'nav_msgs/msg/Odometry',
        '/planner/task_tip': 'geometry_msgs/msg/PointStamped',
        '/obstacles/odom': 'nav_msgs/msg/Odometry',
    }
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connections = {
        topic: writer.add_connection(
            topic,
            kind,
            typestore=_TYPESTORE,
            offered_qos_profiles=[to_bag_qos(qos_for_topic(topic))],
        )
        for topic, kind in types.items()
    }

    def put(topic: str, t: float, message: object) -> None:
        writer.write(connections[topic], int(t * 1e9), serialize_message(message))

    for k in range(200):
        t = 0.05 * k
        u, _, _ = task.sample(np.array(t))
        u_next, _, _ = task.sample(np.array(t + 0.05))
        reference = JointTrajectory(joint_names=['bend_x', 'bend_y'])
        reference.header.stamp = s_to_stamp(t)
        reference.points = [
            JointTrajectoryPoint(positions=[float(u[0]), float(u[1])]),
            JointTrajectoryPoint(
                positions=[float(u_next[0]), float(u_next[1])],
                time_from_start=Duration(sec=0, nanosec=50_000_000),
            ),
        ]
        put('/planner/reference', t, reference)
        task_tip = PointStamped()
        task_tip.header.stamp = s_to_stamp(t)
        task_tip.point.x, task_tip.point.y, task_tip.point.z = (float(v) for v in task.tip(t))
        put('/planner/task_tip', t, task_tip)
        tip = kinematics.tip_position(u, rig.arm_length_m) + offset
        pose = PoseStamped()
        pose.header.stamp = s_to_stamp(t + 1e-4)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in tip)
        put('/mock/tip_pose', t + 1e-4, pose)
        put('/mock/min_clearance', t, Float64(data=0.02 + 0.01 * math.sin(t)))
        put('/planner/stats', t, Float64MultiArray(data=[0.001 * (1 + k % 10), 0.0]))
        accel = Vector3Stamped()
        accel.header.stamp = s_to_stamp(t)
        accel.vector.x = -4.9 if k == 100 else 0.1
        put('/mock/tip_specific_force', t, accel)
        for topic, vy in (('/mock/obstacles', 0.1), ('/obstacles/odom', 0.1 + 0.002)):
            odom = Odometry(child_frame_id='slider_0')
            odom.header.stamp = s_to_stamp(t)
            odom.twist.twist.linear.y = vy
            put(topic, t, odom)
    writer.close()
    return {'tracking_rmse_m': 0.005, 'min_clearance_m': 0.01}


@pytest.mark.ros
def test_report_from_a_synthetic_bag(tmp_path: Path) -> None:
    from contiro_bringup.report import load_series, summarize, write_report

    expected = write_bag(tmp_path / 'bag')
    rig = load_rig()
    task = o_trajectory(rig=rig)
    summary = summarize(load_series(tmp_path / 'bag'), rig, task)
    assert summary['tracking_rmse_m'] == pytest.approx(expected['tracking_rmse_m'], rel=0.02)
    assert summary['tracking_max_ae_m'] == pytest.approx(0.005, rel=0.02)
    assert summary['task_rmse_m'] == pytest.approx(0.005, rel=0.02)
    assert summary['min_clearance_m'] == pytest.approx(0.01, abs=1e-3)
    assert summary['solve_max_s'] == pytest.approx(0.010)
    assert summary['peak_vibration_g'] == pytest.approx(4.9 / 9.80665, rel=1e-6)
    assert summary['obstacle_velocity_rmse_m_s']['slider_0'] == pytest.approx(0.002, rel=1e-6)
    assert 0.003 < summary['path_rmse_m'] < 0.006  # 5 mm off, partly along the path

    report = write_report(tmp_path, tmp_path / 'bag', rig, task, title='synthetic')
    text = report.read_text()
    assert '| tip vs task trajectory: RMSE / MAE / MaxAE | 5.00 / 5.00 / 5.00 mm |' in text
    for png in (
        'tip_path.png',
        'tracking_error.png',
        'obstacle_velocity.png',
        'solve_time.png',
        'vibration.png',
    ):
        assert (tmp_path / png).stat().st_size > 1000
