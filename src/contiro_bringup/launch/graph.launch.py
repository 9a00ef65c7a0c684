"""ros2 launch file for rig users with a full ROS 2 install:

    ros2 launch contiro_bringup graph.launch.py graph:=real_rig
    ros2 launch contiro_bringup graph.launch.py graph:=sim_split host:=rig   # one host's part

It reads the same graph description as ``contiro up`` (config/graphs/<graph>.yaml), so the two
cannot drift apart: one launch_ros Node per graph node, with the same params files. As
``contiro up`` does, it keeps DDS discovery on loopback (plus ``ROS_STATIC_PEERS`` if set: two
hosts), runs in ``domain_id:=`` (default: the environment's ROS_DOMAIN_ID, else 0), and shuts
the whole graph down when any node exits, naming it. Unlike ``contiro up`` it starts every node
at once rather than each after the one before has its ready topics, and Ctrl-C reaches every
node together rather than the bridge first (docs/architecture.md).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable, Shutdown
from launch.substitutions import EnvironmentVariable, LaunchConfiguration
from launch_ros.actions import Node

from contiro_bringup.launcher import launch_arguments, load_graph
from contiro_ros_common.process import config_dir


def _nodes(context, *args, **kwargs):
    graph = load_graph(LaunchConfiguration('graph').perform(context))
    host = LaunchConfiguration('host').perform(context)
    if host:
        graph = graph.for_host(host)
    return [
        Node(
            **launch_arguments(spec, config_dir()),
            on_exit=Shutdown(reason=f'node {spec.name} exited: the graph is stopped'),
        )
        for spec in graph.nodes
    ]


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                'graph', default_value='sim', description='graph name in config/graphs/ or a path'
            ),
            DeclareLaunchArgument(
                'host', default_value='', description="a split graph: this host's nodes only"
            ),
            DeclareLaunchArgument(
                'domain_id',
                default_value=EnvironmentVariable('ROS_DOMAIN_ID', default_value='0'),
                description='ROS_DOMAIN_ID of the graph (the same on every host of a split one)',
            ),
            SetEnvironmentVariable('ROS_DOMAIN_ID', LaunchConfiguration('domain_id')),
            SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
            OpaqueFunction(function=_nodes),
        ]
    )
