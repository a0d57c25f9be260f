"""The live demo on a real Jazzy install: ``ros2 launch pwl_identifier demo.launch.py``.

The same as ``pwl_demo`` (``python -m pwl_identifier.cli.demo``): for the paper's SDOF case, then
its 3DOF case, ``pwl_sim_node`` and ``pwl_identifier_node`` run in a namespace of the case
(``/sdof``, ``/mdof3``) with the case's parameters file, and ``pwl_demo --monitor`` prints truth
vs estimate as the estimates arrive and, at the end, CONVERGED or NOT CONVERGED with the reason.
When a case's monitor exits, that case's nodes are stopped and the next case starts; after the
last one the launch shuts down. Discovery is confined to loopback.

Arguments: ``case:=all|sdof|mdof3`` (default all), ``estimator:=exact|two_step`` (default exact:
the exact-basis estimate; two_step: the paper's closed form alone).
"""
import os

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction,
                            RegisterEventHandler, SetEnvironmentVariable)
from launch.event_handlers import OnProcessExit
from launch.events import matches_action, Shutdown
from launch.events.process import ShutdownProcess
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'pwl_identifier'
CASES = {   # case: (parameters file, namespace, windows to watch)
    'sdof': ('sdof_paper.yaml', '/sdof', 7),
    'mdof3': ('mdof3_paper.yaml', '/mdof3', 9),
}


def _config(name):
    try:
        from ament_index_python.packages import get_package_share_directory
        return os.path.join(get_package_share_directory(PACKAGE), 'config', name)
    except Exception:  # noqa: BLE001 - a source tree without an install
        return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                            'config', name)


def _case_actions(case, estimator):
    cfg, ns, windows = CASES[case]
    path = _config(cfg)
    ident = Node(package=PACKAGE, executable='pwl_identifier_node', namespace=ns,
                 parameters=[path, {'estimator': estimator}], output='screen')
    sim = Node(package=PACKAGE, executable='pwl_sim_node', namespace=ns,
               parameters=[path, {'realtime': True, 'wait_for_subscribers': 1,
                                  'exit_when_done': True}], output='screen')
    monitor = Node(package=PACKAGE, executable='pwl_demo', name='pwl_demo_monitor',
                   arguments=['--monitor', case, '--windows', str(windows),
                              '--estimator', estimator], output='screen')
    return [ident, monitor, sim], ident, sim, monitor


def _setup(context, *args, **kwargs):
    which = LaunchConfiguration('case').perform(context)
    estimator = LaunchConfiguration('estimator').perform(context)
    if estimator not in ('exact', 'two_step'):
        raise RuntimeError(f'estimator must be exact or two_step, got {estimator!r}')
    if which not in ('all', *CASES):
        raise RuntimeError(f"case must be all, sdof or mdof3, got {which!r}")
    order = list(CASES) if which == 'all' else [which]
    built = [_case_actions(c, estimator) for c in order]
    actions = [LogInfo(msg=f'pwl demo: {", ".join(order)}; estimator {estimator}')]
    actions += built[0][0]
    for i, (_, ident, sim, monitor) in enumerate(built):
        then = [EmitEvent(event=ShutdownProcess(process_matcher=matches_action(ident))),
                EmitEvent(event=ShutdownProcess(process_matcher=matches_action(sim)))]
        if i + 1 < len(built):
            then += built[i + 1][0]
        else:
            then.append(EmitEvent(event=Shutdown(reason='pwl demo finished')))
        actions.append(RegisterEventHandler(OnProcessExit(target_action=monitor,
                                                          on_exit=then)))
    return actions


def generate_launch_description():
    return LaunchDescription([
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
        DeclareLaunchArgument('case', default_value='all',
                              description='all, sdof (paper Sec. 5.1) or mdof3 (Sec. 5.2)'),
        DeclareLaunchArgument('estimator', default_value='exact',
                              description="exact (the exact-basis estimate) or two_step (the "
                                          "paper's closed form alone)"),
        OpaqueFunction(function=_setup),
    ])
