"""The demo (pwl_demo / scripts/demo.sh) and the launch file doing the same on a real install."""
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from pwl_identifier.cli.demo import converged
from ros_helpers import PYTHON, ROOT, free_domain_id, ros_env

LAUNCH = ROOT / 'launch' / 'demo.launch.py'


def test_converged_rule():
    truth = {'x.m': 25.0, 'f.c': 15.0, 'f.k1': 3e5}
    good = {'x.m': 25.01, 'f.c': 15.0, 'f.k1': 3.001e5}
    bad = {'x.m': 26.0, 'f.c': 15.0, 'f.k1': 3e5}
    assert converged([bad, good, good, good], truth, 0.01, 3)[0]
    ok, why = converged([good, bad, good, good][::-1], truth, 0.01, 3)
    assert not ok and 'x.m' in why and '4 %' in why
    ok, why = converged([good, {'x.m': 25.0, 'f.c': 15.0, 'f.k': 3e5}], truth, 0.01, 1)
    assert not ok and 'f.k1 not identified' in why
    assert not converged([good], truth, 0.01, 3)[0]
    off_c = dict(good, **{'f.c': 30.0})
    assert not converged([off_c] * 3, truth, 0.01, 3)[0]
    assert converged([off_c] * 3, truth, 0.01, 3, skip_damping=True)[0]


def _own_children(domain_id):
    """Processes (other than us) running our node modules on our domain id."""
    found = []
    for pid in os.listdir('/proc'):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
            env = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
        except OSError:
            continue
        if f'ROS_DOMAIN_ID={domain_id}'.encode() in env and \
                any(c in (b'pwl_sim.sim_node', b'pwl_identifier.ros.identifier_node')
                    for c in cmd):
            found.append(int(pid))
    return found


@pytest.mark.ros
def test_demo_sdof_converges_prints_the_table_and_leaves_nothing_behind():
    with free_domain_id() as dom:
        proc = subprocess.run([PYTHON, '-m', 'pwl_identifier.cli.demo', '--case', 'sdof',
                               '--domain-id', str(dom)], env=ros_env(dom), cwd=ROOT,
                              capture_output=True, text=True, timeout=90)
        leftovers = _own_children(dom)
    out = proc.stdout
    assert proc.returncode == 0, out + proc.stderr
    assert 'SDOF, paper Sec. 5.1' in out and 'CONVERGED: every parameter within' in out
    assert out.count('parameter          truth      estimate') == 7      # one per window
    for key in ('x.m', 'f.c', 'f.k1', 'f.k2', 'f.xs'):
        assert f'    {key} ' in out
    assert leftovers == []


def _interrupted_demo(dom, again=()):
    """Run the mdof3 demo until both its nodes run, SIGTERM it, then send ``again`` (signals,
    in turn, every 50 ms) until it is gone; (return code, stdout, stderr)."""
    proc = subprocess.Popen([PYTHON, '-m', 'pwl_identifier.cli.demo', '--case', 'mdof3',
                             '--domain-id', str(dom)], env=ros_env(dom), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(_own_children(dom)) < 2:
            time.sleep(0.2)
        assert len(_own_children(dom)) == 2
        proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 30
        k = 0
        while again and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
            proc.send_signal(again[k % len(again)])
            k += 1
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, out, err


@pytest.mark.ros
def test_demo_interrupted_stops_its_children():
    with free_domain_id() as dom:
        rc, out, err = _interrupted_demo(dom)
        assert rc == 130, out + err
        assert 'interrupted' in err
        assert _own_children(dom) == []


@pytest.mark.ros
def test_demo_signalled_again_and_again_while_it_stops_its_children_exits_130():
    """SIGTERM, then SIGINT and SIGTERM every 50 ms until it is gone: the children are still
    stopped, and the status is 130 (not a death by SIGINT: CI once saw -2, which a second
    signal during the stop or the interpreter's finalisation gave)."""
    with free_domain_id() as dom:
        rc, out, err = _interrupted_demo(dom, again=(signal.SIGINT, signal.SIGTERM))
        leftovers = _own_children(dom)
        for pid in leftovers:
            os.kill(pid, signal.SIGKILL)
    assert rc == 130, (rc, out, err)
    assert 'pwl_demo: interrupted' in err
    assert leftovers == []


#: the demo's _main with its cases replaced by one that is interrupted and then, while it
#: cleans up and after main() returned, receives more signals
_SECOND_SIGNALS = '''
import os, signal, sys, time
from pwl_identifier.cli import demo

done = []


def interrupted_case(args, env, interrupt):
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(10)
        done.append('not interrupted')
    finally:            # as while the children are stopped: more signals come
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
            os.kill(os.getpid(), sig)
            time.sleep(0.05)
        done.append('cleanup finished')


demo._run = interrupted_case
rc = demo.main(['--case', 'sdof', '--domain-id', '7'])
print(*done, flush=True)
os.kill(os.getpid(), signal.SIGINT)         # one more on the way out
time.sleep(0.05)
sys.exit(rc)
'''


def test_signals_after_the_interrupt_neither_cut_the_cleanup_nor_change_the_exit_status():
    r = subprocess.run([PYTHON, '-c', _SECOND_SIGNALS], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 130, (r.returncode, r.stdout, r.stderr)
    assert r.stdout.strip() == 'cleanup finished', r.stdout + r.stderr
    assert r.stderr == 'pwl_demo: interrupted\n', r.stderr


def test_an_interrupt_while_a_child_starts_still_registers_and_stops_it(monkeypatch):
    """A signal while `subprocess.Popen` waits for the child's exec raised KeyboardInterrupt
    inside Popen: the child ran on, registered nowhere, never stopped."""
    from pwl_identifier.cli import demo_nodes
    from pwl_identifier.cli.demo import _Interrupt
    real = subprocess.Popen

    def popen(*args, **kwargs):
        proc = real(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)        # as if it came before Popen returned
        time.sleep(0.2)
        return proc
    monkeypatch.setattr(demo_nodes.subprocess, 'Popen', popen)
    interrupt = _Interrupt()
    children = demo_nodes.Children(dict(os.environ), shield=interrupt.deferred)
    try:
        with pytest.raises(KeyboardInterrupt), interrupt:
            children.start('sleeper', [PYTHON, '-c', 'import time; time.sleep(30)'])
        assert interrupt.signal == signal.SIGTERM
        proc = children.procs.get('sleeper')
        assert proc is not None, 'the child started when the interrupt came is not registered'
    finally:
        interrupt.restore()
        children.close()
    assert proc.returncode is not None


def test_without_an_interrupt_the_signal_handlers_are_restored():
    from pwl_identifier.cli.demo import _Interrupt
    before = [signal.getsignal(s) for s in _Interrupt.SIGNALS]
    with _Interrupt() as guard:
        assert [signal.getsignal(s) for s in _Interrupt.SIGNALS] != before
    assert [signal.getsignal(s) for s in _Interrupt.SIGNALS] == before
    assert guard.signal is None


def test_launch_file_compiles():
    compile(LAUNCH.read_text(), str(LAUNCH), 'exec')


def test_launch_file_describes_the_demo():
    pytest.importorskip('launch_ros')
    launch = pytest.importorskip('launch')
    if not hasattr(launch, 'LaunchDescription'):
        pytest.skip('launch is not installed (only a namespace package)')
    import importlib.util
    spec = importlib.util.spec_from_file_location('demo_launch', LAUNCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    assert isinstance(ld, launch.LaunchDescription)
    ctx = launch.LaunchContext()
    for entity in ld.entities:
        entity.visit(ctx)
    actions = mod._setup(ctx)
    names = [getattr(a, 'node_executable', None) for a in actions]
    assert {'pwl_identifier_node', 'pwl_sim_node', 'pwl_demo'} <= set(filter(None, names))


@pytest.mark.ros
def test_monitor_mode_watches_nodes_started_elsewhere_as_the_launch_file_does():
    """What demo.launch.py starts, without launch: the nodes in the case's namespace with its
    parameters file, and ``pwl_demo --monitor`` (with the --ros-args launch_ros appends)."""
    from ros_helpers import RosProcesses, TestNode, node_command
    cfg = 'config/sdof_paper.yaml'
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        procs.start('id', node_command('pwl_identifier.ros.identifier_node', params=cfg,
                                       estimator='exact') + ['-r', '__ns:=/sdof'])
        procs.start('mon', [PYTHON, '-m', 'pwl_identifier.cli.demo', '--monitor', 'sdof',
                            '--windows', '7', '--ros-args', '-r', '__node:=pwl_demo_monitor'])
        # the fast simulator is done within a second: the monitor must hear the identifier
        # first (under load it once matched too late and saw no estimate at all)
        topic = '/sdof/pwl_identifier_node/estimate'
        assert tn.wait_for(lambda: tn.node.count_subscribers(topic) >= 1
                           and tn.node.count_publishers(topic) >= 1, 30)
        time.sleep(1.0)
        procs.start('sim', node_command('pwl_sim.sim_node', params=cfg, realtime=False,
                                        wait_for_subscribers=1) + ['-r', '__ns:=/sdof'])
        rc = procs.wait('mon', 60)
        out = procs.output('mon')
    assert rc == 0, out
    assert 'CONVERGED: every parameter within' in out


def test_a_signal_whose_handler_runs_after_the_first_interrupt_raises_no_second_one():
    """A second signal that arrives before SIG_IGN takes over has its Python handler run late,
    possibly inside the cleanup of the first KeyboardInterrupt: it must not raise another
    (which would escape the cleanup, and Python would exit by SIGINT: the -2 CI saw)."""
    from pwl_identifier.cli.demo import _Interrupt
    interrupt = _Interrupt()
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupt:
                interrupt._first(signal.SIGTERM, None)
        try:
            interrupt._first(signal.SIGINT, None)      # the late handler
        except KeyboardInterrupt:
            pytest.fail('a second KeyboardInterrupt from a late signal handler')
        assert interrupt.signal == signal.SIGTERM
        assert all(signal.getsignal(s) == signal.SIG_IGN for s in _Interrupt.SIGNALS)
    finally:
        interrupt.restore()
