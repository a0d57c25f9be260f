"""Replay of the committed bags on a real ROS graph: ``pwl_bag play --fast`` ->
``pwl_identifier_node`` -> estimates.

The node must give, window by window, what ``pwl_identify`` gives offline on the same bag (the
same windows, the same code path), and the paper's window must be within the accuracy of the
library issue (noise-free Sec. 5.1, p = 9: xs 1 %, k1 1.5 %, k2 3 %, m 0.5 %; Sec. 5.2,
sequential: masses 2 %, xs, k1, k2 5 %).
"""
import json
import subprocess

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

from pwl_identifier.io import cdr
from ros_helpers import PYTHON, ROOT, RosProcesses, TestNode, free_domain_id, node_command

pytestmark = pytest.mark.ros

CASES = {
    # bag: (config, t_end of the paper's window, {parameter kind: tolerance})
    'sdof_paper': ('sdof_paper.yaml', 2.999, {'xs': 0.01, 'k1': 0.015, 'k2': 0.03, 'm': 0.005}),
    # hop 500 from sample 0: the window 500..1499, one sample before the paper's 501..1500
    'mdof3_paper': ('mdof3_paper.yaml', 2.998, {'xs': 0.05, 'k1': 0.05, 'k2': 0.05, 'm': 0.02}),
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_replay_into_the_identifier_node_matches_offline(case):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    cfg, t_paper, tolerances = CASES[case]
    SDOF = ROOT / 'config' / cfg
    bag = ROOT / 'bags' / f'{case}.mcap'
    offline = subprocess.run([PYTHON, '-m', 'pwl_identifier.cli.identify', str(bag), '--params',
                              str(SDOF), '--json'], capture_output=True, text=True, timeout=60,
                             cwd=ROOT)
    assert offline.returncode == 0, offline.stderr
    windows = json.loads(offline.stdout)['windows']
    assert len(windows) >= 7
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        got = tn.subscribe(JointState, '/pwl_identifier_node/estimate',
                           QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
                           raw=True)
        diags = tn.subscribe(DiagnosticArray, '/diagnostics')
        procs.start('node', node_command('pwl_identifier.ros.identifier_node', params=SDOF))
        assert TestNode.wait_for(
            lambda: tn.node.count_publishers('/pwl_identifier_node/estimate') > 0, 30), \
            procs.output('node')
        procs.start('play', [PYTHON, '-m', 'pwl_identifier.cli.bag', 'play', str(bag), '--fast'])
        assert procs.wait('play', 60) == 0, procs.output('play')
        assert TestNode.wait_for(lambda: len(got) >= len(windows), 20), \
            (len(got), procs.output('node'))
        # the order check (on by default) reaches /diagnostics, after the estimates

        def order_checked():
            with tn.lock:
                return any(kv.key == 'order_sensitivity_max' for d in diags for s in d.status
                           for kv in s.values)
        assert TestNode.wait_for(order_checked, 10), procs.output('node')
        with tn.lock:
            online = [cdr.decode_joint_state(bytes(m)) for m in got]
    assert len(online) == len(windows)
    for est, w in zip(online, windows):
        assert est.stamp_ns * 1e-9 == pytest.approx(w['t_end'], abs=1e-9)
        values = dict(zip(est.names, est.position))
        assert values == pytest.approx(w['parameters'], rel=1e-9)
        se = dict(zip(est.names, est.velocity))
        for k, v in w['std_errors'].items():
            assert (v is None and np.isnan(se[k])) or se[k] == pytest.approx(v, rel=1e-6)
    # the paper's window (SDOF: samples 2000..2999, 3DOF: 501..1500) within the library
    # issue's accuracy
    from pwl_identifier import load_description
    truth = load_description(SDOF).truth
    paper = next(dict(zip(e.names, e.position)) for e in online
                 if abs(e.stamp_ns * 1e-9 - t_paper) < 1e-6)
    for name, value in truth.items():
        tol = tolerances.get(name.rsplit('.', 1)[1])
        if tol is not None:
            assert paper[name] == pytest.approx(value, rel=tol), name
