"""ros2 launch file for rig users with a full ROS 2 install:

    ros2 launch contiro_bringup graph.launch.py graph:=real_rig
    ros2 launch contiro_bringup graph.launch.py graph:=sim_split host:=rig   # one host's part

It reads the same graph description as ``contiro up`` (config/graphs/<graph>.yaml), so the two
cannot drift apart: one launch_ros Node per graph node, with the same params files.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from contiro_bringup.launcher import launch_arguments, load_graph
from contiro_ros_common.process import config_dir


def _nodes(context, *args, **kwargs):
    graph = load_graph(LaunchConfiguration('graph').perform(context))
    host = LaunchConfiguration('host').perform(context)
    if host:
        graph = graph.for_host(host)
    return [Node(**launch_arguments(spec, config_dir())) for spec in graph.nodes]


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                'graph', default_value='sim', description='graph name in config/graphs/ or a path'
            ),
            DeclareLaunchArgument(
                'host', default_value='', description="a split graph: this host's nodes only"
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
