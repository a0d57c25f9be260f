"""Run the simulator: ``ros2 launch pwl_identifier sim.launch.py``.

``pwl_sim_node`` publishes a simulation of the system in ``params_file`` on ``acceleration``,
``velocity``, ``displacement``, ``force`` and ``~/truth``, in ``namespace`` (start
``identifier.launch.py`` with the same arguments beside it to identify it live).

Arguments: ``params_file`` (default: the installed ``config/sdof_paper.yaml``: the system, its
true values, the excitation, the simulator settings), ``namespace`` (default empty),
``use_sim_time`` (default false), ``log_level`` (default info).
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
            description='ROS 2 parameters file: system, true values, excitation, settings'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its topics'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='use /clock as the time source (true/false)'),
        DeclareLaunchArgument('log_level', default_value='info',
                              description='log level: debug, info, warn, error or fatal'),
        Node(package=PACKAGE, executable='pwl_sim_node', name='pwl_sim_node',
             namespace=LaunchConfiguration('namespace'),
             parameters=[LaunchConfiguration('params_file'),
                         {'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'),
                                                         value_type=bool)}],
             ros_arguments=['--log-level', LaunchConfiguration('log_level')],
             output='screen', emulate_tty=True),
    ])
