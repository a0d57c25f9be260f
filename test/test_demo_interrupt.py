"""pwl_demo interrupted: the first SIGINT/SIGTERM stops it (its children stopped, exit 130);
more signals while it stops its children, or on its way out, change neither."""
import os
import signal
import subprocess
import time

import pytest

from ros_helpers import PYTHON, ROOT, free_domain_id, ros_env
from test_demo import _own_children

#: the demo's _main with its cases replaced by one that is interrupted and then, while it
#: cleans up and after main() returned, receives more signals
_SECOND_SIGNALS = '''
import os, signal, sys, time
from pwl_identifier.cli import demo

done = []


def interrupted_case(args, env):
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


def test_without_an_interrupt_the_handlers_are_restored():
    from pwl_identifier.cli.demo import _Interrupt
    before = [signal.getsignal(s) for s in _Interrupt.SIGNALS]
    with _Interrupt() as guard:
        assert [signal.getsignal(s) for s in _Interrupt.SIGNALS] != before
    assert [signal.getsignal(s) for s in _Interrupt.SIGNALS] == before
    assert guard.signal is None


@pytest.mark.ros
def test_demo_signalled_again_and_again_while_it_stops_its_children_exits_130():
    """SIGTERM, then SIGINT and SIGTERM every 50 ms until it is gone: the children are still
    stopped, and the status is 130 (not a death by SIGINT: CI once saw -2)."""
    with free_domain_id() as dom:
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
            sigs = (signal.SIGINT, signal.SIGTERM)
            k = 0
            while proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
                proc.send_signal(sigs[k % 2])
                k += 1
            out, err = proc.communicate(timeout=5)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        leftovers = _own_children(dom)
        for pid in leftovers:
            os.kill(pid, signal.SIGKILL)
    assert proc.returncode == 130, (proc.returncode, out, err)
    assert 'pwl_demo: interrupted' in err
    assert leftovers == []
