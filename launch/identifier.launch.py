"""Run the identifier on your own system: ``ros2 launch pwl_identifier identifier.launch.py``.

``pwl_identifier_node`` subscribes to ``acceleration``, ``velocity``, ``displacement`` and
``force`` in ``namespace`` (remap them with a parameters file of your own, or publish there) and
publishes ``~/estimate`` and ``/diagnostics``; ``ros2 node`` / ``--help`` list its parameters.

Arguments:

* ``params_file`` (default: the installed ``config/sdof_paper.yaml``): the system description
  and the identifier settings (a ROS 2 parameters file; ``/**:`` or the node's name as key);
* ``namespace`` (default empty): the namespace of the node and of its topics, e.g. ``rig1``;
* ``use_sim_time`` (default false): take the time from ``/clock`` (e.g. ``pwl_bag play
  --clock``);
* ``log_level`` (default info): the node's log level (debug, info, warn, error, fatal).

Example: ``ros2 launch pwl_identifier identifier.launch.py params_file:=$HOME/rig.yaml
namespace:=rig1``.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'pwl_identifier'


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution([FindPackageShare(PACKAGE), 'config',
                                                'sdof_paper.yaml']),
            description='ROS 2 parameters file with the system description and the settings'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its topics'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='use /clock as the time source (true/false)'),
        DeclareLaunchArgument('log_level', default_value='info',
                              description='log level: debug, info, warn, error or fatal'),
        Node(package=PACKAGE, executable='pwl_identifier_node', name='pwl_identifier_node',
             namespace=LaunchConfiguration('namespace'),
             parameters=[LaunchConfiguration('params_file'),
                         {'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'),
                                                         value_type=bool)}],
             ros_arguments=['--log-level', LaunchConfiguration('log_level')],
             output='screen', emulate_tty=True),
    ])
