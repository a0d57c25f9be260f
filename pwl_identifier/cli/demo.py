"""The live demo: simulator node + identifier node on a local ROS graph, truth vs estimate.

``python -m pwl_identifier.cli.demo`` (console script ``pwl_demo``; ``scripts/demo.sh`` sets up the
environment first) runs, for the paper's SDOF case (``config/sdof_paper.yaml``, Sec. 5.1) and
then its 3DOF case (``config/mdof3_paper.yaml``, Sec. 5.2):

- ``pwl_sim_node`` and ``pwl_identifier_node`` as separate processes, in a namespace of the case,
  discovery confined to loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and a ROS domain
  id of the demo's own (``--domain-id``, default ``$ROS_DOMAIN_ID`` or one derived from the pid);
- a monitor that reads the truth (``pwl_sim_node/truth``) and every estimate
  (``pwl_identifier_node/estimate``, the trusted windows, and
  ``pwl_identifier_node/estimate_untrusted``) and prints truth, estimate, error and verdict per
  parameter as the estimates arrive.

It exits 0 when every case converged: the last ``--settle`` windows (default 3) have every true
parameter within ``--tolerance`` (default 1 % with the exact-basis estimate, the default;
``--estimator two_step`` shows the paper's closed form alone, with 5 % on masses, stiffnesses
and knots, damping shown but not judged). Otherwise it exits 1 with a message saying which
parameter did not converge, or which process failed. The child processes are always stopped
(SIGINT, then SIGTERM, then SIGKILL, each by its process id).

``--monitor CASE --namespace NS`` runs only the monitor (the launch file ``demo.launch.py``
starts the nodes itself).
"""
from __future__ import annotations

import math
import os
import queue
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pwl_identifier.errors import ArgumentParser, run_cli

__all__ = ['CASES', 'main', 'converged', 'config_dir', 'stop_process_group']

#: case name -> (config file, title, namespace)
CASES = {
    'sdof': ('sdof_paper.yaml', 'SDOF, paper Sec. 5.1 (1 kHz, 4 s)', '/sdof'),
    'mdof3': ('mdof3_paper.yaml', '3DOF chain, paper Sec. 5.2 (500 Hz, 10 s, sequential)',
              '/mdof3'),
    # not in 'all' (the quick start's demo): --case one_sided_stop
    'one_sided_stop': ('one_sided_stop.yaml', 'SDOF one-sided stop (bilinear spring, 1 kHz, '
                       '4 s)', '/one_sided_stop'),
}


def config_dir() -> Path:
    """The ``config/`` directory: beside the package in a source tree, else the installed share."""
    here = Path(__file__).resolve().parents[2] / 'config'
    if (here / 'sdof_paper.yaml').is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('pwl_identifier')) / 'config'
    except Exception:  # noqa: BLE001 - not installed with ament
        return here


def converged(history, truth, tolerance, settle, skip_damping=False):
    """Did the last ``settle`` estimates converge on the truth?

    Parameters
    ----------
    history : list of dict
        Estimates by parameter name, oldest first.
    truth : dict
        True values by parameter name.
    tolerance : float
        Largest relative error allowed.
    settle : int
        Number of newest estimates that must all be within the tolerance.

    Returns
    -------
    ok : bool
    reason : str
        Why not (the worst parameter), or a summary.
    """
    if len(history) < settle:
        return False, f'only {len(history)} estimate(s), need {settle}'
    worst, worst_key = 0.0, None
    for est in history[-settle:]:
        for key, true in truth.items():
            if skip_damping and key.endswith('.c'):
                continue
            if key not in est:
                alt = [k for k in est if k.startswith(key.split('.')[0] + '.')]
                return False, f'{key} not identified (estimate has {", ".join(alt)})'
            err = abs(est[key] - true) / abs(true) if true else abs(est[key])
            if not math.isfinite(err) or err > worst:
                worst, worst_key = (err if math.isfinite(err) else math.inf), key
    if worst > tolerance:
        return False, (f'{worst_key} is {worst * 100:.3g} % off in the last {settle} windows '
                       f'(tolerance {tolerance * 100:g} %)')
    return True, f'every parameter within {worst * 100:.2g} % over the last {settle} windows'


_VERDICT = {0: 'ok', 1: 'warn', 2: 'not identified'}


def _table(title, index, stamp_ns, est, se, truth, skip_damping, codes=None, trusted=True):
    codes = codes or {}
    lines = [f'{title}: window {index}, newest sample t = {stamp_ns * 1e-9:.3f} s, '
             + ('trusted' if trusted else 'UNTRUSTED (on estimate_untrusted)'),
             f'    {"parameter":<10} {"truth":>13} {"estimate":>13} {"std err":>11} '
             f'{"error":>10}  verdict']
    for key in list(truth) + [k for k in est if k not in truth]:
        t = truth.get(key)
        e = est.get(key)
        s = se.get(key, math.nan)
        err = '' if t is None or e is None or t == 0 else f'{(e - t) / t * 100:+9.3f}%'
        if skip_damping and key.endswith('.c') and err:
            err += ' (not judged)'
        c = codes.get(key)
        lines.append(f'    {key:<10} {"" if t is None else f"{t:13.6g}":>13} '
                     f'{"-" if e is None else f"{e:13.6g}":>13} '
                     f'{"" if not math.isfinite(s) else f"{s:11.3g}":>11} {err:>10}  '
                     f'{_VERDICT.get(int(c), "?") if c is not None and math.isfinite(c) else ""}')
    return '\n'.join(lines)


class _Monitor:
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


class _Children:
    """Node processes of the demo, always stopped."""

    def __init__(self, env):
        self.env = env
        self.procs: dict = {}
        self.logs: dict = {}
        self.tmp = tempfile.TemporaryDirectory(prefix='pwl_demo_')

    def start(self, name, cmd):
        log = Path(self.tmp.name) / f'{name}.log'
        with open(log, 'wb') as out:
            self.procs[name] = subprocess.Popen(cmd, env=self.env, stdout=out,
                                                stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL,
                                                start_new_session=True)
        self.logs[name] = log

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


def _case_facts(case):
    """True values and the number of windows a run of the case's parameters file gives."""
    from pwl_identifier.contract import DEFAULTS
    from pwl_identifier.method.parameters_file import load_description, load_parameters_file
    path = config_dir() / CASES[case][0]
    flat = load_parameters_file(path, 'pwl_identifier_node')
    n = int(round(float(flat.get('duration', 0)) * float(flat.get('rate_hz', 0))))
    window, hop = (int(flat.get(k, DEFAULTS[k])) for k in ('window', 'hop'))
    windows = 0 if n < window else 1 + (n - window) // hop
    return dict(load_description(path).truth), windows


def _watch(case, mon, args, children=None, out=print):
    """Print estimates as they arrive; return (ok, message)."""
    from pwl_identifier.io import cdr
    cfg, title, _ = CASES[case]
    truth, history, n = None, [], 0
    file_truth, expected = _case_facts(case)
    pending = []
    started = time.monotonic()
    deadline = started + args.timeout
    skip_damping = args.estimator != 'exact' or args.noise > 0    # damping: no target under noise
    sim_done_at = None
    last_at = time.monotonic()
    while time.monotonic() < deadline:
        mon.spin(0.05)
        while True:
            try:
                kind, raw = mon.inbox.get_nowait()
            except queue.Empty:
                break
            msg = cdr.decode_joint_state(raw)
            if kind == 'truth':
                truth = msg.as_dict()
            else:
                pending.append((msg, kind == 'est'))
        if truth is None and pending and time.monotonic() - started > 5.0:
            # the simulator's truth topic is late (it is published once, transient local):
            # the simulator reads its true values from the same parameters file
            truth = file_truth
            out(f'{title}: no truth from pwl_sim_node yet: showing the true values of '
                f'{cfg}')
        if truth is not None:
            for msg, trusted in pending:
                est = msg.as_dict()
                se = dict(zip(msg.names, msg.velocity))
                codes = dict(zip(msg.names, msg.effort))
                history.append(est)
                last_at = time.monotonic()
                out(_table(title, n, msg.stamp_ns, est, se, truth, skip_damping, codes,
                           trusted))
                n += 1
            pending = []
        if children is not None:
            for name, proc in list(children.procs.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                if rc != 0:
                    return False, (f'{name} exited with code {rc}:\n{children.tail(name)}')
                if name == 'pwl_sim_node' and sim_done_at is None:
                    sim_done_at = time.monotonic()
                if name == 'pwl_identifier_node':
                    return False, f'{name} stopped early:\n{children.tail(name)}'
            # the simulation is over (or every window is in): give the last window a moment
            if sim_done_at is not None and time.monotonic() - sim_done_at > 1.5:
                break
            if expected and len(history) >= expected:
                break
        elif truth is not None and (len(history) >= args.windows or (
                len(history) >= args.settle and time.monotonic() - last_at > args.idle)):
            break
    else:
        if not history:
            logs = '' if children is None else ''.join(
                f'\n--- {name} (last lines) ---\n{children.tail(name)}'
                for name in children.procs)
            what = (f'{len(pending)} estimate(s) but no truth from pwl_sim_node' if pending
                    else 'no estimate')
            return False, f'{what} within {args.timeout:g} s{logs}'
    if truth is None and not pending:
        logs = '' if children is None else ''.join(
            f'\n--- {name} (last lines) ---\n{children.tail(name)}' for name in children.procs)
        return False, f'neither truth nor estimates received{logs}'
    if truth is None:
        truth = file_truth
    for msg, _ in pending:
        history.append(msg.as_dict())
    return converged(history, truth, args.tolerance, args.settle, skip_damping)


def _run_case(case, args, env, out=print):
    cfg, title, ns = CASES[case]
    path = config_dir() / cfg
    py = sys.executable
    ident = [py, '-m', 'pwl_identifier.ros.identifier_node', '--ros-args', '--params-file',
             str(path), '-r', f'__ns:={ns}', '-p', f'estimator:={args.estimator}']
    sim = [py, '-m', 'pwl_sim.sim_node', '--ros-args', '--params-file', str(path),
           '-r', f'__ns:={ns}', '-p', 'realtime:=true', '-p', 'wait_for_subscribers:=1',
           '-p', 'exit_when_done:=true', '-p', f'noise:={float(args.noise)!r}']
    noise = f', noise {100 * args.noise:g} %' if args.noise > 0 else ''
    out(f'\n=== {title}: {path.name}, estimator {args.estimator}{noise} ===')
    children = _Children(env)
    mon = None
    try:
        mon = _Monitor(ns, args.domain_id)
        children.start('pwl_identifier_node', ident)
        t0 = time.monotonic()
        while not mon.matched():               # estimates are volatile: listen first
            mon.spin(0.05)
            rc = children.procs['pwl_identifier_node'].poll()
            if rc is not None:
                return False, (f'pwl_identifier_node exited with code {rc}:\n'
                               f'{children.tail("pwl_identifier_node")}')
            if time.monotonic() - t0 > 20:
                return False, 'pwl_identifier_node did not come up within 20 s'
        children.start('pwl_sim_node', sim)
        return _watch(case, mon, args, children, out)
    finally:
        children.close()
        if mon is not None:
            mon.close()


def _parser():
    p = ArgumentParser(
        prog='pwl_demo', description='Simulator + identifier nodes on a local ROS graph: the '
        "paper's SDOF case, then its 3DOF case, truth vs estimate as the estimates arrive.")
    p.add_argument('--case', choices=[*CASES, 'all'], default='all',
                   help="'all': sdof and mdof3")
    p.add_argument('--estimator', choices=('exact', 'two_step'), default='exact',
                   help="the identifier's estimate: 'exact' (default, the exact-basis estimate) "
                        "or 'two_step' (the paper's closed form alone)")
    p.add_argument('--noise', type=float, default=0.0, metavar='FRACTION',
                   help="measurement noise of the simulator on all four channels, a fraction "
                        "of each channel's RMS (e.g. 0.05; the identifier's noise-aware path "
                        "handles it; default 0)")
    p.add_argument('--tolerance', type=float, default=None,
                   help='relative error that counts as converged (default 0.01, 0.05 with '
                        '--estimator two_step or --noise)')
    p.add_argument('--settle', type=int, default=3,
                   help='number of newest windows that must all be within the tolerance')
    p.add_argument('--timeout', type=float, default=60.0, help='seconds per case')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS domain id (default: $ROS_DOMAIN_ID, else one derived from the pid; '
                        'with --monitor, else 0)')
    p.add_argument('--monitor', choices=list(CASES), default=None,
                   help='only watch a case started elsewhere (the launch file)')
    p.add_argument('--windows', type=int, default=0,
                   help='with --monitor: stop after this many estimates (default: per case)')
    p.add_argument('--idle', type=float, default=4.0,
                   help='with --monitor: stop when no estimate came for this long, s')
    return p


def main(argv=None) -> int:
    """Console script ``pwl_demo``: 0 when every case converged, 1 when one did not, 2 for bad
    input, 130 when interrupted (an internal error: one line and 1; see `errors`)."""
    return run_cli('pwl_demo', _main, argv)


def _main(argv: list) -> int:
    try:            # launch_ros appends --ros-args ... to every executable it starts
        from rclpy.utilities import remove_ros_args
        argv = remove_ros_args(['pwl_demo', *argv])[1:]
    except ImportError:
        pass
    except Exception as exc:  # noqa: BLE001 - rcl's parser: a malformed --ros-args rule
        print(f'pwl_demo: invalid ROS arguments: {exc}', file=sys.stderr)
        return 2
    args = _parser().parse_args(argv)
    if args.tolerance is None:
        args.tolerance = 0.01 if args.estimator == 'exact' and not args.noise > 0 else 0.05
    if not 0 <= args.noise < 1:
        print(f'pwl_demo: --noise must be in [0, 1), got {args.noise}', file=sys.stderr)
        return 2
    if args.domain_id is None:
        env_id = os.environ.get('ROS_DOMAIN_ID', '')
        if env_id.isdigit():
            args.domain_id = int(env_id)
        else:   # a monitor joins the graph it is started in (ROS' default domain 0)
            args.domain_id = 0 if args.monitor else os.getpid() % 100 + 1
    if not 0 <= args.domain_id <= 232:
        print(f'pwl_demo: --domain-id must be in 0..232, got {args.domain_id}', file=sys.stderr)
        return 2
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    env = dict(os.environ, PYTHONUNBUFFERED='1')

    def on_term(signum, frame):
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGTERM, on_term)
    results = []
    try:
        if args.monitor:
            if not args.windows:
                args.windows = _case_facts(args.monitor)[1]
            mon = _Monitor(CASES[args.monitor][2], args.domain_id)
            try:
                results.append((args.monitor, *_watch(args.monitor, mon, args)))
            finally:
                mon.close()
        else:
            print(f'pwl_demo: ROS domain {args.domain_id}, discovery on loopback only')
            for case in (['sdof', 'mdof3'] if args.case == 'all' else [args.case]):
                results.append((case, *_run_case(case, args, env)))
    except KeyboardInterrupt:
        print('pwl_demo: interrupted', file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
    print()
    for case, ok, why in results:
        print(f'{CASES[case][1]}: {"CONVERGED" if ok else "NOT CONVERGED"}: {why}')
    return 0 if results and all(ok for _, ok, _ in results) else 1


if __name__ == '__main__':
    sys.exit(main())
