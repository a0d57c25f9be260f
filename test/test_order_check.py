"""The order check: one public function online and offline, and no published estimate is
changed afterwards (issue 12, item 5)."""
import math
import threading
import time

import numpy as np
import pytest

from pwl_identifier import SampleData, identify
from pwl_identifier.method.parameters_file import load_description, load_parameters_file
from pwl_identifier.stream.windows import PendingWindow, WindowedIdentifier
from pwl_identifier.stream.worker import FitWorker

from reference_sim import CONFIG, simulate_reference

DESC = load_description(CONFIG / 'sdof_paper.yaml')


@pytest.fixture(scope='module')
def window():
    t, X, V, A, U = simulate_reference(DESC, 1.2, 1000.0, 600.0, 60.0)
    t_ns = np.round(t * 1e9).astype(np.int64)
    return PendingWindow(0, t_ns[:1000], A[:1000], V[:1000], X[:1000], U[:1000])


def test_deferred_check_gives_what_the_offline_fit_gives(window):
    """The node's path (fit, publish, check_order) and the offline one (fit with the check)
    go through check_order and agree with identify(order_check=True) on the same window."""
    kw = dict(window=1000, hop=1000, order=9, order_check=True)
    offline = WindowedIdentifier(DESC, **kw).fit(window)
    node = WindowedIdentifier(DESC, defer_order_check=True, **kw)
    est = node.fit(window)
    assert est.ok and est.result.order_sensitivity is None
    checked = node.check_order(window, est)
    assert checked is not est and checked.result is not est.result
    assert est.result.order_sensitivity is None            # the published one is untouched
    assert checked.parameters() == est.parameters() == offline.parameters()
    assert checked.result.order_sensitivity == offline.result.order_sensitivity
    direct = identify(SampleData(window.acceleration, window.velocity, window.displacement,
                                 window.force), DESC, order=9, order_check=True)
    assert checked.result.order_sensitivity.keys() == direct.order_sensitivity.keys()
    for k, v in direct.order_sensitivity.items():
        assert math.isclose(checked.result.order_sensitivity[k], v, rel_tol=1e-9, abs_tol=1e-12)


def test_no_check_beyond_order_49_or_without_a_result(window):
    w = WindowedIdentifier(DESC, window=1000, hop=1000, order=49, order_check=True)
    est = w.fit(window)
    assert est.ok and est.result.order_sensitivity is None
    bad = PendingWindow(0, window.t_ns, window.acceleration * np.nan, window.velocity,
                        window.displacement, window.force)
    w9 = WindowedIdentifier(DESC, window=1000, hop=1000, order_check=True,
                            defer_order_check=True)
    failed = w9.fit(bad)
    assert not failed.ok and w9.check_order(bad, failed) is failed


def test_fit_worker_publishes_then_hands_over_a_new_checked_estimate(window):
    published, checked, errors = [], [], []
    done = threading.Event()
    w = WindowedIdentifier(DESC, window=1000, hop=1000, order_check=True,
                           defer_order_check=True)

    def on_checked(est, new):
        checked.append((est, new))
        done.set()

    worker = FitWorker(lambda est, rx: published.append((est, est.result.order_sensitivity)),
                       lambda: w, on_checked, errors.append)
    try:
        worker.hand_over(w, [window], rx=0.0)
        assert done.wait(60)
    finally:
        worker.stop()
    assert not errors
    (est, at_publication), = published
    assert at_publication is None and est.result.order_sensitivity is None
    (old, new), = checked
    assert old is est and new.result.order_sensitivity and new.parameters() == est.parameters()


@pytest.mark.ros
def test_node_never_edits_a_published_estimate(window, monkeypatch):
    """The race of issue 12: the node used to set ``order_sensitivity`` on the result it had
    just published, from its fitting thread, while /diagnostics read it."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from pwl_identifier.ros import identifier_node
    from ros_helpers import free_domain_id

    seen = []
    original = identifier_node.PwlIdentifierNode._on_estimate

    def spy(self, est, rx):
        seen.append((est, est.result.order_sensitivity if est.ok else None))
        original(self, est, rx)

    monkeypatch.setattr(identifier_node.PwlIdentifierNode, '_on_estimate', spy)
    flat = load_parameters_file(CONFIG / 'sdof_paper.yaml', identifier_node.NODE_NAME)
    keep = ('dofs', 'links', 'forced', 'f.between', 'f.spring')
    overrides = [Parameter(k, value=flat[k]) for k in keep if k in flat]
    overrides += [Parameter('window', value=1000), Parameter('hop', value=1000)]
    with free_domain_id() as dom:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=dom)
        node = identifier_node.PwlIdentifierNode(context=ctx, parameter_overrides=overrides)
        try:
            node._hand_over(node.windowed, [window], time.monotonic())
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                last = node._last_estimate
                if last is not None and last.result.order_sensitivity is not None:
                    break
                time.sleep(0.05)
        finally:
            node.destroy_node()
            ctx.try_shutdown()
    (est, at_publication), = seen
    assert est.ok and at_publication is None
    assert est.result.order_sensitivity is None, 'a published estimate was changed'
    assert last is not est and last.result.order_sensitivity


def test_load_monitor_counts_what_was_lost_for_want_of_speed():
    from pwl_identifier.ros.diagnostics import ERROR, OK
    from pwl_identifier.ros.load import LoadMonitor
    mon = LoadMonitor()
    for seq in (1, 2, 5):                           # 3 and 4 never reached the callback
        mon.sequence('force', seq, received_ns=90, now_ns=100)
    for seq in (1, 7):                              # two writers: their numbers interleave
        mon.sequence('velocity', seq, received_ns=None, now_ns=100)
    mon.arrived(now_ns=1_000, newest_stamp_ns=900)
    mon.published(now_ns=2_000_000_000, t_end_ns=1_000_000_000)
    mon.latency(0.004)
    rep = mon.report(2_000_000_000, [], [], 0, several_publishers={'velocity'}, max_lag_s=5.0,
                     latest_only=False)
    assert rep.level == ERROR and 'force: 2 message(s)' in rep.message
    assert 'velocity' not in rep.message
    assert mon.latency_values()['node_latency_ms_max'] == '4.000'
    rep = mon.report(2_000_000_000, [], [], 0, max_lag_s=5.0, latest_only=False)
    assert rep.level == OK                          # reported once, then forgotten
