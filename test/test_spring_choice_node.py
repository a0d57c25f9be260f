"""Model choice in the node (issue 13, item 4): which spring type the data support, on one
window per ``compare_springs_period``, on /diagnostics ('spring types'); WARN when the data
contradict the description (a symmetric clearance read by an offset sensor)."""
import threading
import time

import numpy as np
import pytest

from asymmetric_cases import sdof_run
from pwl_identifier.method.data import IdentificationError
from pwl_identifier.method.spring_choice import SpringComparison, nests
from pwl_identifier.ros.diagnostics import OK, WARN, spring_choice_report
from pwl_identifier.stream.choice import PeriodicSpringChoice, SpringChoiceRecord
from pwl_identifier.stream.windows import PendingWindow, WindowEstimate
from pwl_identifier.stream.worker import FitWorker
from ros_helpers import RosProcesses, TestNode, free_domain_id, node_command, publish_samples

PWL_PARAMS = """/**:
  ros__parameters:
    dofs: [x]
    links: [f]
    forced: [x]
    x: {m: 2.0}
    f: {between: [ground, x], spring: pwl, c: 10.0, k1: 20000.0, k2: 200000.0, xs: 0.0005}
"""


def _pw(end=999):
    t = np.arange(end - 9, end + 1, dtype=np.int64)
    z = np.zeros((10, 1))
    return PendingWindow(0, t, z, z, z, z)


class _Windowed:
    def __init__(self, result=None, exc=None):
        self.calls, self.result, self.exc = 0, result, exc

    def compare_springs(self, pw):
        self.calls += 1
        if self.exc is not None:
            raise self.exc
        return self.result


def _est(ok=True):
    return WindowEstimate(0, 0, 999, 10, object() if ok else None)


def test_nests_is_the_candidates_hierarchy():
    assert nests('pwl', 'linear') and nests('asymmetric', 'bilinear') and nests('pwl', 'pwl')
    assert not nests('pwl', 'asymmetric') and not nests('linear', 'pwl')
    assert not nests('pwl', 'bilinear') and not nests('cubic_test_type', 'linear')


def test_periodic_choice_compares_once_per_period_and_forgets_on_clear():
    now = [100.0]
    pc = PeriodicSpringChoice(5.0, clock=lambda: now[0], threaded=False)
    w = _Windowed({'f': 'choice'})
    pc(w, _pw(), _est())
    assert w.calls == 1 and pc.latest().choices == {'f': 'choice'} and pc.latest().at == 100.0
    now[0] = 104.9
    pc(w, _pw(), _est())
    assert w.calls == 1                                  # not due yet
    now[0] = 105.0
    pc(w, _pw(2000), _est(ok=False))
    assert w.calls == 1                                  # a failed window is not compared
    pc(w, _pw(2000), _est())
    assert w.calls == 2 and pc.latest().t_end_ns == 2000
    pc.clear()
    assert pc.latest() is None
    pc(w, _pw(), _est())
    assert w.calls == 3                                  # due at once after a restart
    pc.period_s = 0.0
    now[0] = 1e6
    pc(w, _pw(), _est())
    assert w.calls == 3                                  # 0: never


def test_a_window_that_cannot_be_compared_is_a_record_with_the_reason():
    pc = PeriodicSpringChoice(1.0)
    pc(_Windowed(exc=IdentificationError('no candidate spring type could be fitted')), _pw(),
       _est())
    pc.wait(5)
    rec = pc.latest()
    assert rec.choices == {} and 'no candidate' in rec.error
    r = spring_choice_report(rec, {'f': 'pwl'}, 1.0, rec.at)
    assert r.level == OK and 'could not be' in r.message


def test_the_comparison_runs_beside_the_fitting_thread_and_a_restart_drops_it():
    started, release = threading.Event(), threading.Event()

    class Slow(_Windowed):
        def compare_springs(self, pw):
            self.calls += 1
            started.set()
            release.wait(5)
            return {'f': 'slow'}
    now = [0.0]
    pc = PeriodicSpringChoice(1.0, clock=lambda: now[0])
    w = Slow()
    t0 = time.monotonic()
    pc(w, _pw(), _est())                  # returns at once: the comparison has a thread
    assert time.monotonic() - t0 < 1.0 and started.wait(5)
    now[0] = 10.0
    pc(w, _pw(), _est())                  # busy: this window is not compared
    assert w.calls == 1
    pc.clear()                            # a restart while it runs: its result is dropped
    release.set()
    pc.wait(5)
    assert pc.latest() is None
    pc(w, _pw(3000), _est())
    pc.wait(5)
    assert w.calls == 2 and pc.latest().t_end_ns == 3000


def _comparison(chosen, strength='very strong', offset=None):
    c = SpringComparison('f', chosen, 30.0 if strength != 'weak' else 1.0, strength, None)
    if offset is not None:
        c.offset, c.half_gap = offset, 5e-4
    return c


def test_report_warns_only_when_the_data_contradict_the_description():
    def rep(c, kind='pwl', period=10.0):
        rec = SpringChoiceRecord(2_000_000_000, {'f': c}, None, 50.0)
        return spring_choice_report(rec, {'f': kind}, period, 51.0)
    r = rep(_comparison('asymmetric', offset=1e-4))
    assert r.level == WARN and 'asymmetric (offset x0 = 0.0001 m' in r.message
    assert 'described as pwl' in r.message
    assert r.values['f.supported'] == 'asymmetric' and r.values['f.offset'] == '0.0001'
    assert r.values['compared_window_end_s'] == '2' and r.values['age_s'] == '1'
    assert rep(_comparison('bilinear', 'positive')).level == WARN
    assert rep(_comparison('pwl')).level == OK                       # as described
    assert rep(_comparison('linear')).level == OK                    # knot not reached
    assert rep(_comparison('asymmetric', 'weak')).level == OK        # weak evidence
    assert rep(_comparison('pwl'), kind='linear').level == WARN      # a knot not described
    assert spring_choice_report(None, {'f': 'pwl'}, 10.0, 0.0).message == \
        'no window compared yet'
    assert 'off' in spring_choice_report(None, {'f': 'pwl'}, 0.0, 0.0).message


def test_worker_runs_the_idle_hook_after_publishing_and_only_when_no_window_waits():
    order, gate = [], threading.Event()

    class W:
        order_check = False
        defer_order_check = True

        def fit(self, pw):
            gate.wait(5)
            return WindowEstimate(pw.index, 0, pw.t_end_ns, 10, object())
    w = W()
    worker = FitWorker(lambda est, rx: order.append(('publish', est.index)), lambda: w,
                       lambda *a: None, lambda exc: order.append(('error', exc)),
                       idle=lambda windowed, pw, est: order.append(('idle', est.index)))
    try:
        pws = []
        for i in range(3):
            pw = _pw(1000 + i)
            pw.index = i
            pws.append(pw)
        worker.hand_over(w, pws, 0.0)
        gate.set()
        deadline = time.monotonic() + 5
        while worker.queued and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)
    finally:
        worker.stop()
    assert order == [('publish', 0), ('publish', 1), ('publish', 2), ('idle', 2)], order


@pytest.mark.parametrize('case,level,supported',
                         [('offset_clearance', WARN, 'asymmetric'), ('symmetric', OK, 'pwl')])
def test_node_reports_the_spring_type_the_data_support(tmp_path, case, level, supported):
    """Independent data (DOP853, every hinge crossing located): a symmetric clearance read by
    a sensor offset by 20 % of its half-gap, and a symmetric one, both described as 'pwl'."""
    from diagnostic_msgs.msg import DiagnosticArray
    params = tmp_path / 'pwl.yaml'
    params.write_text(PWL_PARAMS)
    desc, (t, X, V, A, U) = sdof_run(case)
    t_ns = np.round(t * 1e9).astype(np.int64)
    n = 3000
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        procs.start('id', node_command('pwl_identifier.ros.identifier_node', params=params,
                                       compare_springs_period=0.5, diagnostics_period=0.25))
        assert tn.wait_matched('/diagnostics', 20), procs.output('id')
        publish_samples(tn, desc, t_ns[:n], A[:n], V[:n], X[:n], U[:n])

        def choice():
            with tn.lock:
                sts = [s for d in diag for s in d.status if s.name.endswith(': spring types')]
            done = [s for s in sts if any(kv.key == 'f.supported' for kv in s.values)]
            return done[-1] if done else None
        assert tn.wait_for(lambda: choice() is not None, 30), procs.output('id')
        st = choice()
    values = {kv.key: kv.value for kv in st.values}
    assert values['f.supported'] == supported, (st.message, values)
    assert values['f.described'] == 'pwl'
    assert st.level == bytes([level]), st.message
    if case == 'offset_clearance':
        assert 'asymmetric (offset x0 = ' in st.message
        assert abs(float(values['f.offset']) / 1e-4 - 1) < 0.02, values   # true x0 = 1e-4 m
