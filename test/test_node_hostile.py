"""Hostile input into pwl_identifier_node (a separate process): NaN/Inf, unknown and missing joint
names, points lacking their field, duplicates, undecodable bytes, time going backwards (a bag
looping), a silent topic. The node keeps running, says so on /diagnostics, and every estimate it
publishes is exactly that of the same windows computed offline on the samples that survive."""
import numpy as np
import pytest

from ros_helpers import (RosProcesses, TestNode, free_domain_id, node_command,
                         publish_samples)

pytestmark = pytest.mark.ros

RUN1_BASE = 100 * 10**9      # first run stamped from 100 s ...
RUN2_BASE = 10 * 10**9       # ... then time goes back to 10 s (a bag loop)


def test_hostile_input_is_survived_reported_and_never_corrupts_an_estimate():
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from pwl_identifier.io import cdr

    from pwl_identifier import load_description
    from pwl_identifier.stream.windows import WindowedIdentifier
    from pwl_sim import Excitation, simulate

    desc = load_description('config/sdof_paper.yaml')
    sim = simulate(desc, 5.5, 1000.0, {'x': Excitation('harmonic', amplitude=600.0,
                                                       frequency=60.0)})
    t_rel = np.round(sim.t * 1e9).astype(np.int64)
    A, V, X, U = sim.acceleration, sim.velocity, sim.displacement, sim.force
    n1 = 2500
    lost = set()                    # sample indices of run 1 that no channel can align

    def hostile(ch, k, stamp, names, off, vals):
        s = k * 10
        if ch == 'acceleration' and k == 20:
            vals = vals.copy()
            vals[3:6] = np.nan
            lost.update(range(s + 3, s + 6))
        if ch == 'velocity' and k == 25:
            vals = vals.copy()
            vals[0] = np.inf
            lost.add(s)
        if ch == 'force' and k == 30:                      # an extra, unknown joint
            return [(stamp, names + ['y2'], off, np.hstack([vals, 9e9 + vals]))]
        if ch == 'displacement' and k == 35:               # lacks the DOF 'x'
            lost.update(range(s, s + 10))
            return [(stamp, ['z'], off, vals)]
        if ch == 'velocity' and k == 40:                   # points fill the wrong field
            lost.update(range(s, s + 10))
            return [(stamp, names, off, vals, 'accelerations')]
        if ch == 'acceleration' and k == 45:               # sent twice
            return [(stamp, names, off, vals)] * 2
        if ch == 'force' and k == 50:                      # garbage, then a truncated message
            good = cdr.encode_joint_trajectory(stamp, names, off, 'effort', vals)
            return [b'\x00\x01\x00\x00garbage', good[:len(good) // 2],
                    (stamp, names, off, vals)]
        return [(stamp, names, off, vals)]

    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        est = tn.subscribe(JointState, '/pwl_identifier_node/estimate', raw=True)
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        procs.start('id', node_command('pwl_identifier.ros.identifier_node',
                                       params='config/sdof_paper.yaml', stale_timeout=0.5,
                                       latest_only=False,
                                       diagnostics_period=0.25))
        assert tn.wait_matched('/pwl_identifier_node/estimate', 20), procs.output('id')
        assert tn.wait_matched('/diagnostics', 20)
        publish_samples(tn, desc, RUN1_BASE + t_rel[:n1], A[:n1], V[:n1], X[:n1], U[:n1],
                        mutate=hostile)
        # let run 1 be delivered whole (a sample DDS repairs late would arrive after the loop
        # and, rightly, be discarded as the old run's): its three windows come first
        tn.wait_for(lambda: len(est) >= 3, 30)
        publish_samples(tn, desc, RUN2_BASE + t_rel[:4000], A[:4000], V[:4000], X[:4000],
                        U[:4000])
        # then force falls silent while the other topics go on for 1.2 s
        publish_samples(tn, desc, RUN2_BASE + t_rel[4000:5200], A[4000:5200], V[4000:5200],
                        X[4000:5200], U[4000:5200], pace_s=0.01, skip=('force',))
        tn.wait_for(lambda: len(est) >= 3 + 7, 30)
        alive = procs.procs['id'].poll() is None
        with tn.lock:
            ests = [cdr.decode_joint_state(r) for r in est]
            inputs = [s for d in diag for s in d.status if s.name.endswith(': input')]
        code = procs.stop('id')
        out = procs.output('id')
    assert alive and code == 0, out
    assert 'Traceback' not in out

    # --- every estimate is that of the offline windows on the surviving samples
    keep1 = np.setdiff1d(np.arange(n1), sorted(lost))
    run1 = list(WindowedIdentifier(desc, window=1000, hop=500).windows(
        RUN1_BASE + t_rel[keep1], A[keep1], V[keep1], X[keep1], U[keep1]))
    run2 = list(WindowedIdentifier(desc, window=1000, hop=500).windows(
        RUN2_BASE + t_rel[:4000], A[:4000], V[:4000], X[:4000], U[:4000]))
    assert len(lost) == 24 and len(run1) == 3 and len(run2) == 7
    got1 = [e for e in ests if e.stamp_ns >= RUN1_BASE]
    got2 = [e for e in ests if e.stamp_ns < RUN1_BASE]
    final = {kv.key: kv.value for kv in inputs[-1].values}
    assert [e.stamp_ns for e in got1] == [w.t_end_ns for w in run1], final
    assert [e.stamp_ns for e in got2] == [w.t_end_ns for w in run2]
    for got, ref in zip(got1 + got2, run1 + run2):
        p = ref.parameters()
        assert got.names == list(p)
        np.testing.assert_allclose(got.position, [p[k] for k in got.names], rtol=1e-9)
    # and those windows are accurate (the library's own bounds, after the transient)
    for e in (got1 + got2)[1:]:
        d = e.as_dict()
        if e.stamp_ns == run2[0].t_end_ns:
            continue                               # first window of the new run: transient
        assert abs(d['f.xs'] / desc.truth['f.xs'] - 1) < 0.03
        assert abs(d['x.m'] / desc.truth['x.m'] - 1) < 0.01

    # --- /diagnostics said what happened
    said = ' | '.join(s.message for s in inputs if s.level in (b'\x01', b'\x03'))
    for phrase in ('NaN/Inf', 'lacking joints of the description', 'unknown joint names',
                   'points lacking their field', 'duplicated samples', 'undecodable',
                   'time went backwards', 'force silent for'):
        assert phrase in said, (phrase, said)
    silent = [s.message for s in inputs if 'force silent' in s.message]
    assert all(s.level == b'\x03' for s in inputs if 'force silent' in s.message)   # STALE
    assert any('acceleration silent' not in m for m in silent)    # only force was silent
    assert final['nonfinite'] == '4' and final['missing_field'] == '10'
    assert final['duplicates'] == '10' and final['resets'] == '1'
    assert int(final['bad_messages']) == 3               # missing name + garbage + truncated
    assert int(final['unknown_names']) == 1
