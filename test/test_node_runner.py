"""The shared node runner (``node_runner.run_node``) and the error convention (``errors``).

A signal may arrive at any moment: while the node is still being built, while the executor is
between two waits, while a callback publishes. rclpy reports a context that a signal shut down
as an ``RCLError`` in those places ("publisher's context is invalid", "failed to initialize
wait set"), not as ``ExternalShutdownException``: a colcon run once saw
``pwl_identifier_node`` exit 1 with such a traceback on SIGTERM. Here the signal is sent by the
node to itself at each of those moments, so the race is hit every time.
"""
import subprocess
import textwrap

import pytest

from ros_helpers import PYTHON, ROOT, free_domain_id, ros_env

pytestmark = pytest.mark.ros

_NODE = textwrap.dedent('''
    import os, signal, sys, time
    from rclpy.node import Node
    from std_msgs.msg import String
    from pwl_identifier.errors import StartupError
    from pwl_identifier.ros.node_runner import run_node

    WHEN = sys.argv[1]

    def kill_self():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.3)           # rclpy's handler has shut the context down by now

    class Probe(Node):
        def __init__(self):
            super().__init__('probe')
            if WHEN == 'startup_error':
                raise StartupError("parameter 'x' must be > 0, got -1")
            if WHEN == 'internal':
                raise RuntimeError('a bug')
            if WHEN == 'construct':
                kill_self()
                self.create_publisher(String, 'chatter', 10)   # RCLError: context invalid
            self.pub = self.create_publisher(String, 'chatter', 10)
            if WHEN == 'callback':
                self.create_timer(0.01, self.tick)
            if WHEN == 'spin':    # built: the executor meets a shut-down context
                kill_self()

        def tick(self):
            kill_self()
            self.pub.publish(String(data='x'))                 # RCLError: context invalid

    sys.exit(run_node('probe', Probe, sys.argv[2:]))
''')


def _run(when: str, **env):
    with free_domain_id() as dom:
        return subprocess.run([PYTHON, '-c', _NODE, when], env=ros_env(dom, **env), cwd=ROOT,
                              capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize('when', ['construct', 'spin', 'callback'])
def test_a_signal_at_any_moment_is_a_clean_stop(when):
    proc = _run(when)
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr + proc.stdout
    assert 'RCLError' not in proc.stderr


def test_startup_error_is_one_line_and_exit_2():
    proc = _run('startup_error')
    assert proc.returncode == 2
    assert proc.stderr.strip() == "probe: parameter 'x' must be > 0, got -1"


def test_internal_error_is_one_line_and_exit_1_with_the_traceback_on_request():
    proc = _run('internal')
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('probe: internal error: RuntimeError: a bug')
    proc = _run('internal', PWL_DEBUG='1')
    assert proc.returncode == 1
    assert 'Traceback' in proc.stderr and 'in __init__' in proc.stderr
