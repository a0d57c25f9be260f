"""Shared fixtures for tests on a real ROS graph: domain ids, node processes, a test-side node.

Every ROS-graph test must run its processes on a domain of its own, with discovery confined to
loopback. Typical use::

    from ros_helpers import free_domain_id, RosProcesses, TestNode, node_command

    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        procs.start('sim', node_command('pwl_sim.sim_node', params='config/sdof_paper.yaml'))
        sub = tn.subscribe(JointState, '/pwl_identifier_node/estimate')
        ...

The domain id is reserved with a lock file, so concurrent pytest runs (other helpers, CI) do
not share a domain. Processes are started in their own session and always stopped on exit:
SIGINT, then SIGTERM, then SIGKILL to that process group, by its id.
"""
from __future__ import annotations

import contextlib
import fcntl
import itertools
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from pwl_identifier.cli.demo import stop_process_group

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable
_LOCK_DIR = Path(tempfile.gettempdir()) / 'pwl_ros_domains'
_counter = itertools.count()


@contextlib.contextmanager
def free_domain_id():
    """Reserve a ROS domain id in 1..100 not used by another test run on this machine.

    The id is derived from the pid and a counter and held with an ``flock`` on
    ``$TMPDIR/pwl_ros_domains/<id>.lock`` for the duration of the ``with`` block. Ids that a
    running process has in its environment (this pytest process's own, another test run's) are
    avoided.
    """
    _LOCK_DIR.mkdir(exist_ok=True)
    busy = _domains_in_use()
    start = os.getpid() * 7 + next(_counter) * 13
    for i in range(100):
        dom = (start + i) % 100 + 1
        if str(dom) in busy:
            continue
        f = open(_LOCK_DIR / f'{dom}.lock', 'w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        try:
            yield dom
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        return
    raise RuntimeError('no free ROS domain id in 1..100')


def _domains_in_use() -> set:
    """ROS_DOMAIN_ID values of the processes running now (ours included), from /proc: other
    test runs set theirs without our lock files."""
    used = {os.environ.get('ROS_DOMAIN_ID', '')}
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            env = Path(f'/proc/{pid}/environ').read_bytes()
        except OSError:
            continue
        for kv in env.split(b'\0'):
            if kv.startswith(b'ROS_DOMAIN_ID='):
                used.add(kv[14:].decode(errors='replace'))
    return used


def ros_env(domain_id: int, **extra) -> dict:
    """The environment for a child process: loopback discovery, ``ROS_DOMAIN_ID``, unbuffered."""
    env = dict(os.environ)
    env.pop('ROS_LOCALHOST_ONLY', None)  # deprecated; its presence only prints a warning
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain_id),
               PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT)] + [p for p in
                                        env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _ros_value(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_ros_value(x) for x in v) + ']'
    if isinstance(v, str):
        return v
    return repr(v)


def node_command(module: str, params: str | os.PathLike | None = None, name: str | None = None,
                 **overrides) -> list[str]:
    """``python -m module --ros-args [--params-file params] [-r __node:=name] [-p k:=v ...]``.

    Keyword ``overrides`` become ``-p key:=value`` (use ``**{'f.spring': 'linear'}`` for dotted
    names); relative ``params`` are taken from the repository root.
    """
    cmd = [PYTHON, '-m', module, '--ros-args']
    if params is not None:
        p = Path(params)
        cmd += ['--params-file', str(p if p.is_absolute() else ROOT / p)]
    if name is not None:
        cmd += ['-r', f'__node:={name}']
    for key, value in overrides.items():
        cmd += ['-p', f'{key}:={_ros_value(value)}']
    return cmd


class RosProcesses:
    """Start node processes on one domain and always stop them (context manager).

    Output of each process goes to a temporary file; :meth:`output` reads it.
    """

    def __init__(self, domain_id: int, cwd: str | os.PathLike = ROOT):
        self.domain_id = domain_id
        self.cwd = str(cwd)
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, Path] = {}
        self._tmp = tempfile.TemporaryDirectory(prefix='pwl_ros_procs_')

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop_all()
        self._tmp.cleanup()

    def start(self, name: str, cmd: list[str], **env) -> subprocess.Popen:
        log = Path(self._tmp.name) / f'{name}.log'
        with open(log, 'wb') as out:
            proc = subprocess.Popen(cmd, cwd=self.cwd, env=ros_env(self.domain_id, **env),
                                    stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs[name] = proc
        self._logs[name] = log
        return proc

    def output(self, name: str) -> str:
        try:
            return self._logs[name].read_text(errors='replace')
        except OSError:
            return ''

    def wait(self, name: str, timeout: float) -> int | None:
        """Wait for a process to exit; its return code, or None on timeout."""
        try:
            return self.procs[name].wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, name: str, timeout: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL (to the child's own process group); return code."""
        proc = self.procs[name]
        stop_process_group(proc, timeout)
        return proc.wait()

    def stop_all(self):
        for name in list(self.procs):
            self.stop(name)


class TestNode:
    """A test-side rclpy node on its own Context and domain, spun in a background thread.

    ``subscribe(type, topic, qos=None)`` returns a list that fills with received messages;
    ``wait_for(pred, timeout)`` polls a predicate. Shutdown joins the spin thread before the
    context is shut down.
    """

    __test__ = False  # not a pytest class

    def __init__(self, domain_id: int, name: str = 'pwl_test_node'):
        self.domain_id = domain_id
        self.name = name

    def __enter__(self):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.node = rclpy.create_node(self.name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.subscriptions = {}
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        return self

    def _spin(self):
        from rclpy.executors import ExternalShutdownException
        try:
            self.executor.spin()
        except (ExternalShutdownException, Exception):  # noqa: BLE001 - end of test
            pass

    def __exit__(self, *exc):
        self.executor.shutdown(timeout_sec=2.0)
        self._thread.join(5.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def subscribe(self, msg_type, topic: str, qos=None, raw: bool = False) -> list:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        received: list = []
        if qos is None:
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

        def cb(msg):
            with self.lock:
                received.append(msg)
        sub = self.node.create_subscription(msg_type, topic, cb, qos, raw=raw)
        self.subscriptions[topic] = sub
        return received

    def wait_matched(self, topic: str, timeout: float = 10.0) -> bool:
        """Wait until the subscription on ``topic`` is matched with a publisher."""
        sub = self.subscriptions[topic]
        return self.wait_for(lambda: sub.get_publisher_count() > 0, timeout)

    @staticmethod
    def wait_for(predicate, timeout: float, period: float = 0.05) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(period)
        return bool(predicate())


def call_service(test_node: 'TestNode', client, request, timeout: float = 10.0,
                 attempts: int = 3):
    """The response of ``client`` to ``request`` (None if none came), resending it when no
    answer comes within ``timeout / attempts``: ``wait_for_service`` can return before the
    service's response writer has matched the client's reader, and a request answered then is
    lost (a DDS discovery race). For idempotent requests only."""
    for _ in range(attempts):
        fut = client.call_async(request)
        if test_node.wait_for(fut.done, timeout / attempts):
            return fut.result()
        client.remove_pending_request(fut)
    return None


def publish_samples(test_node: 'TestNode', desc, t_ns, A, V, X, U, samples_per_message: int = 10,
                    namespace: str = '', pace_s: float = 0.0005, depth: int = 2000,
                    wait_subscribers: float = 10.0, mutate=None, skip=()):
    """Publish arrays on the four sample topics as the simulator would (raw CDR bytes).

    ``mutate(channel, k, stamp_ns, names, offsets_ns, values)`` may alter or multiply message
    ``k`` of ``channel``: it returns a list whose items are ``(stamp, names, offsets, values)``
    or raw ``bytes`` (hostile-input tests). Channels in ``skip`` are not published (a silent
    topic). Publishers are created once per test node and topic. Returns the number of rounds.
    """
    import numpy as np
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import JointTrajectory

    from pwl_identifier.io import cdr

    qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
    chans = {'acceleration': (A, desc.dofs), 'velocity': (V, desc.dofs),
             'displacement': (X, desc.dofs), 'force': (U, desc.forced)}
    cache = test_node.__dict__.setdefault('_sample_pubs', {})
    pubs = {}
    for c in chans:
        topic = f'{namespace}{c}'
        if topic not in cache:
            cache[topic] = test_node.node.create_publisher(JointTrajectory, topic, qos)
        pubs[c] = cache[topic]
    if not TestNode.wait_for(lambda: all(p.get_subscription_count() > 0
                                         for p in pubs.values()), wait_subscribers):
        raise RuntimeError('the identifier did not subscribe to the sample topics')
    t_ns = np.asarray(t_ns, np.int64)
    n = t_ns.shape[0]
    count = 0
    for k, s in enumerate(range(0, n, samples_per_message)):
        e = min(n, s + samples_per_message)
        stamp = int(t_ns[s])
        for c, (arr, names) in chans.items():
            if c in skip:
                continue
            msgs = [(stamp, list(names), t_ns[s:e] - stamp, np.asarray(arr[s:e], float))]
            if mutate is not None:
                msgs = mutate(c, k, *msgs[0])
            for m in msgs or []:
                if isinstance(m, (bytes, bytearray)):
                    pubs[c].publish(bytes(m))
                else:
                    st, nm, off, vals = m[:4]
                    fld = m[4] if len(m) > 4 else cdr.TOPIC_FIELD[c]
                    pubs[c].publish(cdr.encode_joint_trajectory(st, nm, off, fld, vals))
        count += 1
        if pace_s:
            time.sleep(pace_s)
    return count
