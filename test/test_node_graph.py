"""pwl_sim_node -> pwl_identifier_node on a real ROS graph (separate processes, own domain):
accuracy on the paper's cases, the trusted / untrusted topics, the closed form beside the
exact-basis estimate, and a spring whose knot is never reached."""
import math
import statistics

import pytest

from ros_helpers import RosProcesses, TestNode, free_domain_id, node_command

pytestmark = pytest.mark.ros


def run_graph(config, n_windows, sim=None, idents=None, timeout=60.0):
    """Run the simulator (loss-free, as fast as possible) and one identifier node per entry
    of ``idents`` ({node name: parameter overrides}, default one plain node); collect truth,
    estimates (``~/estimate`` and ``~/estimate_untrusted`` merged in time order) and
    diagnostics. Returns (truth, {name: [(stamp_ns, {name: value}, {name: se})]},
    {name: [DiagnosticStatus of its estimate report]}, {name: {stamp_ns: (trusted, {name:
    verdict code})}})."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from pwl_identifier.io import cdr

    idents = idents or {'pwl_identifier_node': {}}
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        est = {n: tn.subscribe(JointState, f'/{n}/estimate', raw=True) for n in idents}
        unt = {n: tn.subscribe(JointState, f'/{n}/estimate_untrusted', raw=True)
               for n in idents}
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        truth = tn.subscribe(JointState, '/pwl_sim_node/truth', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL), raw=True)
        for n, over in idents.items():
            procs.start(n, node_command('pwl_identifier.ros.identifier_node', params=config,
                                        name=n, **over))
        for n in idents:
            assert tn.wait_matched(f'/{n}/estimate', 20), procs.output(n)
            assert tn.wait_matched(f'/{n}/estimate_untrusted', 20), procs.output(n)
        assert tn.wait_matched('/diagnostics', 20)
        # as fast as the identifiers take it, without loss
        # (the simulator stays up when done, so that its transient-local truth is received)
        procs.start('sim', node_command('pwl_sim.sim_node', params=config, realtime=False,
                                        wait_for_subscribers=len(idents), exit_when_done=False,
                                        **(sim or {})))
        ok = tn.wait_for(lambda: all(len(est[n]) + len(unt[n]) >= n_windows for n in idents),
                         timeout)
        got_truth = tn.wait_for(lambda: len(truth) > 0, 10)
        assert got_truth, 'no truth from pwl_sim_node'

        def reported_all():   # a /diagnostics of every identifier after its last window
            with tn.lock:
                done = {s.name for d in diag for s in d.status if s.name.endswith(': estimate')
                        and any(kv.key == 'windows_fitted' and int(kv.value) >= n_windows
                                for kv in s.values)}
            return all(f'{n}: estimate' in done for n in idents)
        tn.wait_for(reported_all, 5)
        rc = procs.stop('sim')
        outs = {n: procs.output(n) for n in list(idents) + ['sim']}
        alive = {n: procs.procs[n].poll() is None for n in idents}
        codes = {n: procs.stop(n) for n in idents}
        with tn.lock:
            last = {s.name: (s.message, {kv.key: kv.value for kv in s.values})
                    for d in diag[-2 * len(idents):] for s in d.status}
        assert ok, f'{[len(e) for e in est.values()]} + {[len(e) for e in unt.values()]} of ' \
            f'{n_windows} estimates\n{outs}\n{last}'
        assert rc == 0, outs['sim']
        for n in idents:
            assert alive[n] and codes[n] == 0, outs[n]
            assert 'Traceback' not in outs[n]
        with tn.lock:
            t = cdr.decode_joint_state(truth[0]).as_dict()
            trusted = {n: [cdr.decode_joint_state(r) for r in e] for n, e in est.items()}
            untrusted = {n: [cdr.decode_joint_state(r) for r in e] for n, e in unt.items()}
            ests = {n: sorted(trusted[n] + untrusted[n], key=lambda m: m.stamp_ns)
                    for n in idents}
            trust = {n: {**{m.stamp_ns: (True, dict(zip(m.names, m.effort)))
                            for m in trusted[n]},
                         **{m.stamp_ns: (False, dict(zip(m.names, m.effort)))
                            for m in untrusted[n]}} for n in idents}
            diags = {n: [s for d in diag for s in d.status if s.name == f'{n}: estimate']
                     for n in idents}
    return t, {n: [(e.stamp_ns, e.as_dict(), dict(zip(e.names, e.velocity))) for e in es]
               for n, es in ests.items()}, diags, trust


def rel(est, truth, key):
    return abs(est[key] / truth[key] - 1)


def test_sdof_paper_case_median_and_two_step():
    """Noise-free Sec. 5.1: 4 s at 1 kHz, window 1000, hop 500 -> 7 windows; the default
    (exact-basis) node and a closed-form node listen to the same simulator."""
    truth, runs, diags, trust = run_graph('config/sdof_paper.yaml', 7, idents={
        'pwl_identifier_node': {}, 'pwl_identifier_two_step': {'estimator': 'two_step'}})
    ests = runs['pwl_identifier_two_step']
    assert len(ests) == 7
    stamps = [s for s, _, _ in ests]
    assert stamps == sorted(stamps)
    later = [p for _, p, _ in ests[1:]]
    for key, tol in (('f.xs', 0.02), ('f.k1', 0.02), ('f.k2', 0.05), ('x.m', 0.05)):
        med = statistics.median(p[key] for p in later)
        assert abs(med / truth[key] - 1) < tol, (key, med, truth[key])
    for _, p, se in ests:
        assert set(p) == {'x.m', 'f.c', 'f.k1', 'f.k2', 'f.xs'}
        assert all(math.isfinite(v) for v in p.values())
        assert all(math.isfinite(v) and v > 0 for v in se.values())

    exact = runs['pwl_identifier_node']
    assert len(exact) == 7
    for stamp, p, _ in exact:                   # every window, the first included
        assert trust['pwl_identifier_node'][stamp][0], stamp      # on ~/estimate
        assert set(trust['pwl_identifier_node'][stamp][1].values()) == {0.0}
        for key in ('f.xs', 'f.k1', 'f.k2', 'x.m', 'f.c'):
            assert rel(p, truth, key) < 1e-6, (key, p[key], truth[key])
    est_status = diags['pwl_identifier_node']
    assert est_status and est_status[-1].level == b'\x00', est_status[-1].message
    values = {kv.key: kv.value for kv in est_status[-1].values}
    for key in ('mse_percent', 'condition_number', 'FI.f', 'samples_used', 'fit_time_ms',
                'estimator', 'trusted', 'verdict.f.k2', 'two_step.f.k2'):
        assert key in values, key
    assert values['estimator'] == 'exact' and values['trusted'] == 'True'


def test_mdof3_paper_case_settling_windows_are_untrusted_in_closed_form():
    """Noise-free Sec. 5.2, sequential scheme: 10 s at 500 Hz, window 1000, hop 500 -> 9
    windows. The window on the paper's samples (500..1499) has every mass and every link's
    xs, k1, k2 within 5 % in closed form. As the response settles the closed form drifts
    (masses tens of % off): those windows must not come on ~/estimate. The exact-basis node
    has every window trusted and every parameter within 1e-6."""
    truth, runs, _, trust = run_graph('config/mdof3_paper.yaml', 9, idents={
        'pwl_identifier_two_step': {'estimator': 'two_step'}, 'pwl_identifier_node': {}})
    ests = runs['pwl_identifier_two_step']
    assert len(ests) == 9
    stamp, paper, _ = ests[1]
    assert stamp == int(round(2.998e9))          # samples 500..1499 at 500 Hz
    for key in truth:
        if key.endswith('.c'):
            continue
        assert rel(paper, truth, key) < 0.05, (key, paper[key], truth[key])
    far = 0
    for stamp, p, _ in ests:
        trusted, codes = trust['pwl_identifier_two_step'][stamp]
        worst = max(rel(p, truth, k) for k in truth if k in p and not k.endswith('.c'))
        if worst > 0.1:
            far += 1
            assert not trusted and max(codes.values()) >= 1, (stamp, worst, codes)
        for k, code in codes.items():     # no parameter verdict ok and more than 10 % off
            if code == 0 and not k.endswith('.c'):
                assert rel(p, truth, k) < 0.1, (stamp, k, p[k])
    assert far >= 3                          # the settling windows are there
    for stamp, p, _ in runs['pwl_identifier_node']:
        assert trust['pwl_identifier_node'][stamp][0]
        for key in truth:
            assert rel(p, truth, key) < 1e-6, (key, p[key], truth[key])


def test_knot_never_reached_reports_linear_stiffness_and_says_why():
    """xs = 10 mm, far beyond the response (< 1 mm): a linear spring in practice."""
    truth, runs, diags, _ = run_graph('config/sdof_paper.yaml', 4,
                                      sim={'f.xs': 0.01, 'duration': 2.5})
    ests = runs['pwl_identifier_node']
    assert truth['f.xs'] == 0.01 and len(ests) == 4
    for _, p, se in ests:
        assert set(p) == {'x.m', 'f.c', 'f.k'}
        assert rel(p, {'f.k': truth['f.k1']}, 'f.k') < 0.01
        assert rel(p, truth, 'x.m') < 0.01
        assert math.isfinite(se['f.k'])
    last = diags['pwl_identifier_node'][-1]
    assert last.level == b'\x01'
    assert 'knot not excited on link f' in last.message
    values = {kv.key: kv.value for kv in last.values}
    assert values['status.f'] != 'ok' and 'f.k' in values
