"""The processes and the listening node of ``pwl_demo`` (:mod:`pwl_identifier.cli.demo`).

`Children` starts the demo's node processes, each in a session of its own with its output in a
log file, and always stops them (`stop_process_group`: SIGINT, then SIGTERM, then SIGKILL, by
process group id); `Monitor` subscribes to a case's truth and estimates in an rclpy context of
its own (no rclpy signal handlers: the demo handles SIGINT and SIGTERM itself).
"""
from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import tempfile
from pathlib import Path

__all__ = ['Children', 'Monitor', 'stop_process_group']


class Monitor:
    """Subscribes to the truth and the estimates of one case (own rclpy context)."""

    def __init__(self, namespace: str, domain_id: int):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('pwl_demo_monitor', namespace=namespace,
                                      context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.inbox: queue.Queue = queue.Queue()
        self.node.create_subscription(
            JointState, 'pwl_sim_node/truth', lambda m: self.inbox.put(('truth', m)),
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL), raw=True)
        self.estimate_sub = self.node.create_subscription(
            JointState, 'pwl_identifier_node/estimate', lambda m: self.inbox.put(('est', m)),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self.untrusted_sub = self.node.create_subscription(
            JointState, 'pwl_identifier_node/estimate_untrusted',
            lambda m: self.inbox.put(('untrusted', m)),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)

    def spin(self, seconds: float):
        self.executor.spin_once(timeout_sec=seconds)

    def matched(self) -> bool:
        return self.estimate_sub.get_publisher_count() > 0 and \
            self.untrusted_sub.get_publisher_count() > 0

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def stop_process_group(proc: subprocess.Popen, timeout: float = 5.0) -> int | None:
    """Stop a child started with ``start_new_session=True``: SIGINT, then SIGTERM, then SIGKILL
    to its process group, waiting ``timeout``, 2 and 2 s; its return code (None if it outlived
    even SIGKILL's wait)."""
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            break
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            pass
    return proc.poll()


class Children:
    """Node processes of the demo, always stopped. ``shield``: a context manager (none by
    default) around the start of each, so that an interrupt cannot come between the creation
    of a process and its registration here (`subprocess.Popen` does not stop a child whose
    start it is interrupted in)."""

    def __init__(self, env, shield=None):
        self.env = env
        self.shield = shield or contextlib.nullcontext
        self.procs: dict = {}
        self.logs: dict = {}
        self.tmp = tempfile.TemporaryDirectory(prefix='pwl_demo_')

    def start(self, name, cmd):
        log = self.logs[name] = Path(self.tmp.name) / f'{name}.log'
        with self.shield(), open(log, 'wb') as out:
            self.procs[name] = subprocess.Popen(cmd, env=self.env, stdout=out,
                                                stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL,
                                                start_new_session=True)

    def tail(self, name, n=15):
        try:
            return '\n'.join(self.logs[name].read_text(errors='replace').splitlines()[-n:])
        except OSError:
            return ''

    def stop_all(self):
        for proc in self.procs.values():
            stop_process_group(proc)
        self.procs.clear()

    def close(self):
        self.stop_all()
        self.tmp.cleanup()
