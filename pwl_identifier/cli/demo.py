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
(SIGINT, then SIGTERM, then SIGKILL, each by its process id; :mod:`pwl_identifier.cli.demo_nodes`).
SIGINT or SIGTERM interrupts the demo: it stops its children and exits 130, ignoring any
further SIGINT/SIGTERM meanwhile.

``--monitor CASE --namespace NS`` runs only the monitor (the launch file ``demo.launch.py``
starts the nodes itself).
"""
from __future__ import annotations

import contextlib
import math
import os
import queue
import signal
import sys
import time
from pathlib import Path

from pwl_identifier.cli.demo_nodes import Children, Monitor, stop_process_group
from pwl_identifier.contract import DEFAULT_ESTIMATOR, ESTIMATORS
from pwl_identifier.errors import ArgumentParser, InputError, run_cli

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
        lines.append(_table_row(key, truth.get(key), est.get(key), se.get(key, math.nan),
                                codes.get(key), skip_damping and key.endswith('.c')))
    return '\n'.join(lines)


def _table_row(key, t, e, s, code, not_judged) -> str:
    """One parameter: truth ``t``, estimate ``e``, standard error ``s``, verdict ``code``."""
    err = '' if t is None or e is None or t == 0 else f'{(e - t) / t * 100:+9.3f}%'
    if not_judged and err:
        err += ' (not judged)'
    verdict = _VERDICT.get(int(code), '?') if code is not None and math.isfinite(code) else ''
    return (f'    {key:<10} {"" if t is None else f"{t:13.6g}":>13} '
            f'{"-" if e is None else f"{e:13.6g}":>13} '
            f'{"" if not math.isfinite(s) else f"{s:11.3g}":>11} {err:>10}  {verdict}')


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


class _Watch:
    """Watch one case: print every estimate as it arrives (a table per window, once the truth
    is known), and tell when to stop and whether it converged (`run`)."""

    def __init__(self, case, mon, args, children=None, out=print):
        self.cfg, self.title, _ = CASES[case]
        self.mon, self.args, self.children, self.out = mon, args, children, out
        self.file_truth, self.expected = _case_facts(case)
        self.truth = None               # from pwl_sim_node/truth, or the file when it is late
        self.history: list = []         # the estimates shown, oldest first
        self.pending: list = []         # (message, trusted) that came before the truth
        self.started = self.last_at = time.monotonic()
        self.sim_done_at = None
        # damping: no target under noise
        self.skip_damping = args.estimator != 'exact' or args.noise > 0

    def run(self):
        """Watch until done or ``--timeout``; return (ok, message)."""
        deadline = self.started + self.args.timeout
        while time.monotonic() < deadline:
            self.mon.spin(0.05)
            self._receive()
            if self.truth is None and self.pending and time.monotonic() - self.started > 5.0:
                self._truth_from_file()
            if self.truth is not None:
                self._show_pending()
            failure = self._failed_child() if self.children is not None else None
            if failure is not None:
                return failure
            if self._done():
                return self._result()
        if not self.history:
            what = (f'{len(self.pending)} estimate(s) but no truth from pwl_sim_node'
                    if self.pending else 'no estimate')
            return False, f'{what} within {self.args.timeout:g} s{self._logs()}'
        return self._result()

    def _receive(self):
        from pwl_identifier.io import cdr
        while True:
            try:
                kind, raw = self.mon.inbox.get_nowait()
            except queue.Empty:
                return
            msg = cdr.decode_joint_state(raw)
            if kind == 'truth':
                self.truth = msg.as_dict()
            else:
                self.pending.append((msg, kind == 'est'))

    def _truth_from_file(self):
        # the simulator's truth topic is late (it is published once, transient local):
        # the simulator reads its true values from the same parameters file
        self.truth = self.file_truth
        self.out(f'{self.title}: no truth from pwl_sim_node yet: showing the true values of '
                 f'{self.cfg}')

    def _show_pending(self):
        for msg, trusted in self.pending:
            est = msg.as_dict()
            se = dict(zip(msg.names, msg.velocity))
            codes = dict(zip(msg.names, msg.effort))
            self.out(_table(self.title, len(self.history), msg.stamp_ns, est, se, self.truth,
                            self.skip_damping, codes, trusted))
            self.history.append(est)
            self.last_at = time.monotonic()
        self.pending = []

    def _failed_child(self):
        """(False, why) when a node failed or the identifier stopped early, else None; notes
        when the simulator is done."""
        for name, proc in list(self.children.procs.items()):
            rc = proc.poll()
            if rc is None:
                continue
            if rc != 0:
                return False, f'{name} exited with code {rc}:\n{self.children.tail(name)}'
            if name == 'pwl_sim_node' and self.sim_done_at is None:
                self.sim_done_at = time.monotonic()
            if name == 'pwl_identifier_node':
                return False, f'{name} stopped early:\n{self.children.tail(name)}'
        return None

    def _done(self) -> bool:
        n = len(self.history)
        if self.children is not None:
            # the simulation is over (or every window is in): give the last window a moment
            return (self.sim_done_at is not None and time.monotonic() - self.sim_done_at > 1.5
                    or bool(self.expected and n >= self.expected))
        return self.truth is not None and (n >= self.args.windows or (
            n >= self.args.settle and time.monotonic() - self.last_at > self.args.idle))

    def _logs(self) -> str:
        if self.children is None:
            return ''
        return ''.join(f'\n--- {name} (last lines) ---\n{self.children.tail(name)}'
                       for name in self.children.procs)

    def _result(self):
        if self.truth is None and not self.pending:
            return False, f'neither truth nor estimates received{self._logs()}'
        truth = self.file_truth if self.truth is None else self.truth
        history = self.history + [msg.as_dict() for msg, _ in self.pending]
        return converged(history, truth, self.args.tolerance, self.args.settle,
                         self.skip_damping)


def _watch(case, mon, args, children=None, out=print):
    """Print estimates as they arrive; return (ok, message)."""
    return _Watch(case, mon, args, children, out).run()


def _run_case(case, args, env, out=print, shield=None):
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
    children = Children(env, shield)
    mon = None
    try:
        mon = Monitor(ns, args.domain_id)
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
    p.add_argument('--estimator', choices=ESTIMATORS, default=DEFAULT_ESTIMATOR,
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
    input, 130 when interrupted (an internal error: one line and 1; see `errors`).

    SIGINT and SIGTERM interrupt it; once interrupted it stops its children and exits 130,
    and further SIGINT/SIGTERM are ignored (see `_Interrupt`)."""
    return run_cli('pwl_demo', _main, argv)


class _Interrupt:
    """SIGINT and SIGTERM as an interrupt, once.

    The first raises KeyboardInterrupt (the demo then stops its children and exits with status
    130) and from then on both are ignored (``SIG_IGN``), so that a later one can neither cut
    the stopping of the children short nor turn the exit status 130 into a death by that
    signal: Python re-raises an uncaught KeyboardInterrupt as SIGINT, and its finalisation
    resets a Python-level handler, but not ``SIG_IGN``, to the default (death by the signal).
    As a context manager: the handlers from before are restored when the block ends without
    an interrupt; after one they stay ignored for the process's way out (`restore` puts them
    back). ``signal`` is the first signal, or None. In a `deferred` block (a child being
    started) the first signal raises only at the block's end.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signal = None
        self._old: dict = {}
        self._deferring = self._raised = False

    def __enter__(self):
        self._old = {s: signal.signal(s, self._first) for s in self.SIGNALS}
        return self

    def __exit__(self, kind, exc, tb):
        if kind is not None and issubclass(kind, KeyboardInterrupt):
            self._ignore_more()
        else:
            self.restore()
        return False

    def _first(self, signum, frame):
        if self._raised:
            # a signal that came in before SIG_IGN took over: its Python handler runs late,
            # maybe inside the cleanup of the first interrupt, where a second
            # KeyboardInterrupt would escape (and Python would exit by SIGINT)
            return
        if self.signal is None:
            self.signal = signum
        if not self._deferring:     # (deferred: not SIG_IGN yet, a child would inherit it)
            self._interrupt()

    def _interrupt(self):
        self._ignore_more()
        self._raised = True
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self):
        """A block that a first signal does not cut short: its KeyboardInterrupt comes at the
        block's end (a child process being started is then registered, and so stopped)."""
        self._deferring = True
        try:
            yield
        finally:
            self._deferring = False
            if self.signal is not None and not self._raised:
                self._interrupt()

    def _ignore_more(self):
        for s in self.SIGNALS:
            signal.signal(s, signal.SIG_IGN)

    def restore(self):
        """Put back the handlers from before `__enter__`."""
        for s, handler in self._old.items():
            signal.signal(s, handler)


def _main(argv: list) -> int:
    args = _options(_without_ros_args(argv))
    env = _confine_to_loopback(args.domain_id)
    try:
        with _Interrupt() as interrupt:
            results = _run(args, env, interrupt)
    except KeyboardInterrupt:
        print('pwl_demo: interrupted', file=sys.stderr)
        return 130
    print()
    for case, ok, why in results:
        print(f'{CASES[case][1]}: {"CONVERGED" if ok else "NOT CONVERGED"}: {why}')
    return 0 if results and all(ok for _, ok, _ in results) else 1


def _without_ros_args(argv: list) -> list:
    """``argv`` without the ``--ros-args ...`` launch_ros appends to every executable."""
    try:
        from rclpy.utilities import remove_ros_args
    except ImportError:
        return argv
    try:
        return remove_ros_args(['pwl_demo', *argv])[1:]
    except Exception as exc:  # noqa: BLE001 - rcl's parser: a malformed --ros-args rule
        raise InputError(f'invalid ROS arguments: {exc}') from None


def _options(argv: list):
    """The parsed options, with the defaults that depend on others, checked."""
    args = _parser().parse_args(argv)
    if args.tolerance is None:
        args.tolerance = 0.01 if args.estimator == 'exact' and not args.noise > 0 else 0.05
    if not 0 <= args.noise < 1:
        raise InputError(f'--noise must be in [0, 1), got {args.noise}')
    if args.domain_id is None:
        env_id = os.environ.get('ROS_DOMAIN_ID', '')
        if env_id.isdigit():
            args.domain_id = int(env_id)
        else:   # a monitor joins the graph it is started in (ROS' default domain 0)
            args.domain_id = 0 if args.monitor else os.getpid() % 100 + 1
    if not 0 <= args.domain_id <= 232:
        raise InputError(f'--domain-id must be in 0..232, got {args.domain_id}')
    return args


def _confine_to_loopback(domain_id: int) -> dict:
    """Discovery on loopback only, in ``domain_id``: for this process and (the environment
    returned) its children."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    return dict(os.environ, PYTHONUNBUFFERED='1')


def _run(args, env, interrupt) -> list:
    """(case, converged, why) of every case: started here, or only watched (``--monitor``)."""
    if args.monitor:
        if not args.windows:
            args.windows = _case_facts(args.monitor)[1]
        mon = Monitor(CASES[args.monitor][2], args.domain_id)
        try:
            return [(args.monitor, *_watch(args.monitor, mon, args))]
        finally:
            mon.close()
    print(f'pwl_demo: ROS domain {args.domain_id}, discovery on loopback only')
    return [(case, *_run_case(case, args, env, shield=interrupt.deferred))
            for case in (['sdof', 'mdof3'] if args.case == 'all' else [args.case])]


if __name__ == '__main__':
    sys.exit(main())
