"""Fault injection into the identifier's input path (issue 10).

Random faults -- stamps in the future, in the past, duplicated, jittered; topics offset beyond
the tolerance; rate changes; wrong, duplicated and huge joint-name lists; NaN/Inf; empty and
huge messages -- are injected into a stream of good samples. The invariants:

- nothing raises (the node never dies);
- memory stays bounded;
- identification resumes within two windows of good data after any fault;
- every dropped sample is reported with its reason, at WARN or above.

Most of it runs at the level of the node's input path without ROS (SampleAligner ->
WindowedIdentifier, and the /diagnostics reports), with many examples; a few cases go through
a real node on a ROS graph (marked ``ros``).
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pwl_identifier.ros.diagnostics import WARN, input_report
from pwl_identifier.stream.align import SampleAligner
from pwl_identifier.contract import SAMPLE_TOPICS
from pwl_identifier.stream.windows import PendingWindow, WindowedIdentifier
from pwl_identifier.method.system import Link, SystemDescription

P = 1_000_000                     # 1 kHz
T0 = 50 * 10**9
W, HOP, BLOCK = 60, 30, 10        # window, hop, samples per message
DESC = SystemDescription(('x1', 'x2'), (Link('f', ('ground', 'x1'), 'pwl'),
                                        Link('g', ('x1', 'x2'), 'linear')), ('x2',))
NAMES = {'acceleration': list(DESC.dofs), 'velocity': list(DESC.dofs),
         'displacement': list(DESC.dofs), 'force': list(DESC.forced)}
#: counters of dropped samples -> the problem kinds that report them
DROP_COUNTERS = ('nonfinite', 'missing_field', 'duplicates', 'out_of_order', 'stale_generation',
                 'overflow', 'outliers', 'anchor_unmatched', 'rejected')
DROP_KINDS = ('nonfinite', 'missing_field', 'duplicates', 'out_of_order', 'stale_generation',
              'overflow', 'outliers', 'unmatched', 'orphans', 'bad_message', 'missing_names')
SILENT_OK = dict.fromkeys(SAMPLE_TOPICS, 0.01)


def values(ch, t):
    """A traceable value per column at time ``t`` (ns)."""
    x = (np.asarray(t, np.int64) - T0).astype(float) * 1e-9
    return np.stack([np.sin(7.0 * x + j + SAMPLE_TOPICS.index(ch)) for j in range(len(NAMES[ch]))],
                    axis=1)


def dropped(stats):
    return sum(getattr(stats, k) for k in DROP_COUNTERS) + sum(stats.orphans.values())


class Harness:
    """The node's input path without ROS: aligner -> windowed identifier, a report per tick."""

    def __init__(self, **aligner_kw):
        self.al = SampleAligner(DESC, max_pending=2000, **aligner_kw)
        self.wi = WindowedIdentifier(DESC, window=W, hop=HOP, order=5)
        self.windows: list[PendingWindow] = []
        self.reported = 0                      # dropped samples reported so far
        self._dropped_before = 0
        self._stats_before = self.al.stats.as_dict()
        self.pushes = 0

    def push(self, ch, t, names, vals):
        out = self.al.push(ch, t, names, vals)
        if len(out) or out.reset:
            self.windows += self.wi.push(out.t_ns, out.acceleration, out.velocity,
                                         out.displacement, out.force, reset=out.reset,
                                         fit=False)
        self.pushes += 1
        self.check_memory()
        if self.pushes % 7 == 0:
            self.tick()

    def tick(self):
        """A /diagnostics report: every sample dropped since the last one is in it, by reason,
        at WARN or above."""
        problems = self.al.take_problems()
        stats = self.al.stats.as_dict()
        rep = input_report(stats, problems, SILENT_OK, 1.0, self.al.pending(),
                           self.al.period_ns, previous=self._stats_before)
        now = dropped(self.al.stats)
        lost = now - self._dropped_before
        said = sum(p.samples for p in problems if p.kind in DROP_KINDS)
        assert said == lost, (lost, problems)
        if lost:
            assert rep.level >= WARN, rep
            for p in problems:
                if p.samples:
                    assert f'since_report.{p.kind}' in rep.values
        self.reported += said
        self._dropped_before = now
        self._stats_before = stats

    def check_memory(self):
        al = self.al
        for c in al._ch.values():
            assert c.t.shape[0] <= al.max_pending
            assert c.hist.shape[0] <= al.history
            assert c.cand_size() < al.confirm
            assert len(c.names_cache) <= 65
            assert not c.rate_d or (c.rate_d[0] < 16 + 5000 and len(c.rate_d[3]) <= 8)
        assert len(al.problems) <= 32
        assert self.wi.filled <= W
        for v in al.problems._kinds.values():
            assert len(v[2]) <= al.problems.MAX_MESSAGE


class Stream:
    """Good samples: a cursor in time at a period, blocks of BLOCK samples on every topic."""

    def __init__(self, h: Harness, t=T0, period=P):
        self.h, self.t, self.period = h, t, period

    def block_times(self, n=BLOCK):
        t = self.t + np.arange(n, dtype=np.int64) * self.period
        self.t = int(t[-1]) + self.period
        return t

    def good(self, n_blocks, order=None):
        for _ in range(n_blocks):
            t = self.block_times()
            for ch in (order or SAMPLE_TOPICS):
                self.h.push(ch, t, NAMES[ch], values(ch, t))


@st.composite
def faults(draw):
    kinds = st.sampled_from(['future', 'past', 'duplicate', 'jitter', 'offset', 'rate', 'names',
                             'huge_names', 'nan', 'empty', 'huge', 'loop', 'stuck', 'silence'])
    out = []
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(kinds)
        ch = draw(st.sampled_from(SAMPLE_TOPICS))
        out.append((kind, ch, draw(st.integers(0, 2**31 - 1)), draw(st.integers(0, 12))))
    return out


def inject(stream: Stream, kind, ch, seed, before):
    """One fault on topic ``ch``; ``before`` good blocks precede it."""
    rng = np.random.default_rng(seed)
    h = stream.h
    stream.good(before)
    names = NAMES[ch]
    if kind == 'future':
        k = int(rng.choice([1, 3, 40]))
        ahead = int(rng.choice([3600 * 10**9, 10**6 * P, 1001 * P]))
        base = int(rng.choice([stream.t + ahead, (2**31 - 1) * 10**9]))
        t = base + np.arange(k, dtype=np.int64) * stream.period
        h.push(ch, t, names, values(ch, t))
    elif kind == 'past':
        k = int(rng.choice([1, 5, 40]))
        back = int(rng.choice([3600 * 10**9, 5 * P, 3000 * P, stream.t + 2**31 * 10**9]))
        t = stream.t - back + np.arange(k, dtype=np.int64) * stream.period
        h.push(ch, t, names, values(ch, t))
    elif kind == 'duplicate':
        t = stream.t - BLOCK * stream.period + np.arange(BLOCK, dtype=np.int64) * stream.period
        h.push(ch, t, names, values(ch, t))
    elif kind == 'jitter':
        for _ in range(3):
            t = stream.block_times()
            for c in SAMPLE_TOPICS:
                j = rng.integers(-stream.period // 5, stream.period // 5, BLOCK) \
                    if c == ch else 0
                h.push(c, t + j, NAMES[c], values(c, t))
    elif kind == 'offset':
        off = int(rng.uniform(0.3, 0.49) * stream.period) * int(rng.choice([-1, 1]))
        for _ in range(int(rng.integers(1, 8))):
            t = stream.block_times()
            for c in SAMPLE_TOPICS:
                h.push(c, t + (off if c == ch else 0), NAMES[c], values(c, t))
    elif kind == 'rate':
        stream.period = int(rng.choice([P // 4, P // 2, 2 * P, P]))
        stream.t += int(rng.choice([0, 10**9]))
    elif kind == 'loop':
        stream.t = T0 - int(rng.integers(0, 10)) * 10**9
    elif kind in ('names', 'huge_names'):
        t = stream.block_times()
        if kind == 'names':
            bad = [names[:-1] or ['nobody'], names + names[:1], [], names[::-1] + ['x9']]
            nm = bad[int(rng.integers(len(bad)))]
        else:
            nm = [f'j{i}' for i in range(20000)] + (names if rng.integers(2) else [])
        for c in SAMPLE_TOPICS:          # the other topics are fine; this one's message is wrong
            if c == ch:
                h.push(c, t, nm, np.ones((BLOCK, len(nm))))
            else:
                h.push(c, t, NAMES[c], values(c, t))
    elif kind == 'nan':
        t = stream.block_times()
        for c in SAMPLE_TOPICS:
            v = values(c, t)
            if c == ch:
                v[rng.integers(0, BLOCK, 3), 0] = [np.nan, np.inf, -np.inf]
            h.push(c, t, NAMES[c], v)
    elif kind == 'empty':
        h.push(ch, np.empty(0, np.int64), names, np.empty((0, len(names))))
    elif kind == 'huge':
        k = 5000
        t = np.full(k, stream.t - stream.period, np.int64)       # one stamp, 5000 times
        h.push(ch, t, names, np.zeros((k, len(names))))
    elif kind == 'stuck':                 # a topic whose stamps stop advancing
        for _ in range(3):
            t = stream.block_times()
            for c in SAMPLE_TOPICS:
                h.push(c, np.full(BLOCK, t[0]) if c == ch else t, NAMES[c], values(c, t))
    elif kind == 'silence':               # a topic silent for a while
        for _ in range(int(rng.integers(1, 30))):
            t = stream.block_times()
            for c in SAMPLE_TOPICS:
                if c != ch:
                    h.push(c, t, NAMES[c], values(c, t))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(faults(), st.booleans())
def test_any_faults_are_survived_reported_and_estimation_resumes(fault_list, given_rate):
    h = Harness(sample_period_ns=P if given_rate else None)
    s = Stream(h)
    s.good(12)                                     # a period and two windows first
    assert len(h.windows) >= 2
    for kind, ch, seed, before in fault_list:
        if given_rate and kind == 'rate':
            continue                               # a given rate is not re-estimated
        inject(s, kind, ch, seed, before)
    h.tick()
    # identification resumes within two windows of good data
    n_before = len(h.windows)
    t_good = s.t
    s.good(2 * W // BLOCK)
    fresh = [w for w in h.windows[n_before:] if w.t_ns[0] >= t_good]
    assert fresh, (fault_list, h.al.stats, h.al.period_ns)
    # the fresh windows hold good data only: consecutive samples of the good stream
    w = fresh[-1]
    assert np.all(np.diff(w.t_ns) == s.period)
    np.testing.assert_array_equal(w.acceleration, values('acceleration', w.t_ns))
    np.testing.assert_array_equal(w.force, values('force', w.t_ns))
    h.tick()


@pytest.mark.parametrize('kind', ['future', 'past', 'duplicate', 'offset', 'rate', 'names',
                                  'huge_names', 'nan', 'huge', 'loop', 'stuck', 'silence'])
@pytest.mark.parametrize('ch', SAMPLE_TOPICS)
def test_each_fault_alone(kind, ch):
    """Every fault on every topic, deterministically (the hypothesis test mixes them)."""
    for seed in range(4):
        h = Harness()
        s = Stream(h)
        s.good(12)
        inject(s, kind, ch, seed, 2)
        h.tick()
        n_before, t_good = len(h.windows), s.t
        s.good(2 * W // BLOCK)
        assert [w for w in h.windows[n_before:] if w.t_ns[0] >= t_good], (seed, h.al.stats)
        h.tick()


@pytest.mark.parametrize('ahead', [3600 * 10**9, -3600 * 10**9])
@pytest.mark.parametrize('ch', SAMPLE_TOPICS)
def test_a_stray_stamp_before_the_period_is_known(ch, ahead):
    """The very first message of a topic stamped an hour off (no period to judge it by yet)."""
    h = Harness()
    s = Stream(h)
    t = np.array([T0 + ahead])
    h.push(ch, t, NAMES[ch], values(ch, t))
    s.good(2 * W // BLOCK)
    h.tick()
    assert h.windows and h.al.period_ns == P
    w = h.windows[-1]
    np.testing.assert_array_equal(w.acceleration, values('acceleration', w.t_ns))


def test_faults_keep_memory_bounded_over_a_long_run():
    """A thousand random faults in a row: memory stays bounded (checked after every push), and
    the stream still resumes."""
    rng = np.random.default_rng(1)
    h = Harness()
    s = Stream(h)
    s.good(12)
    kinds = ['future', 'past', 'duplicate', 'jitter', 'offset', 'names', 'nan', 'empty',
             'huge', 'stuck', 'silence', 'huge_names']
    for i in range(1000):
        inject(s, kinds[i % len(kinds)], SAMPLE_TOPICS[int(rng.integers(4))],
               int(rng.integers(2**31)), int(rng.integers(0, 3)))
    h.tick()
    n_before, t_good = len(h.windows), s.t
    s.good(2 * W // BLOCK)
    assert [w for w in h.windows[n_before:] if w.t_ns[0] >= t_good]
    assert h.reported > 0 and h.reported == dropped(h.al.stats)


# ---------------------------------------------------------------- through a real node
def _statuses(tn, diag, suffix):
    with tn.lock:
        return [s for d in diag for s in d.status if s.name.endswith(suffix)]


@pytest.mark.ros
def test_node_stray_stamps_huge_names_rate_restart_and_stale_estimate():
    """N2, N4, N5 on a real graph: a sample stamped +1 h, one at int32-max seconds and a
    20 000-name message change nothing (every window is that of the good data offline); a
    restart at 4 kHz is re-estimated and identification resumes; when the input stops, the
    estimate is reported stale, not OK."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from pwl_identifier.io import cdr

    from pwl_identifier import load_description
    from pwl_sim import Excitation, simulate
    from ros_helpers import RosProcesses, TestNode, free_domain_id, node_command, \
        publish_samples

    desc = load_description('config/sdof_paper.yaml')
    exc = {'x': Excitation('harmonic', amplitude=600.0, frequency=60.0)}
    s1 = simulate(desc, 1.5, 1000.0, exc)
    s2 = simulate(desc, 1.0, 4000.0, exc)
    t1 = 100 * 10**9 + np.round(s1.t * 1e9).astype(np.int64)
    t2 = int(t1[-1]) + 10**9 + np.round(s2.t * 1e9).astype(np.int64)
    many = [f'j{i}' for i in range(20000)]

    def hostile(ch, k, stamp, names, off, vals):
        good = (stamp, names, off, vals)
        if ch == 'acceleration' and k == 20:
            return [(stamp + 3600 * 10**9, names, off[:1], vals[:1]), good]
        if ch == 'force' and k == 40:
            return [((2**31 - 1) * 10**9, names, off[:1], vals[:1]), good]
        if ch == 'velocity' and k == 60:
            return [(stamp, many, off, np.zeros((len(off), len(many)))), good]
        return [good]

    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        est = tn.subscribe(JointState, '/pwl_identifier_node/estimate', raw=True)
        # untrusted windows come on their own topic (issue 8): both count here
        unt = tn.subscribe(JointState, '/pwl_identifier_node/estimate_untrusted', raw=True)
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        procs.start('id', node_command('pwl_identifier.ros.identifier_node',
                                       params='config/sdof_paper.yaml', window=300, hop=150,
                                       stale_timeout=0.5, diagnostics_period=0.25))
        assert tn.wait_matched('/pwl_identifier_node/estimate', 20), procs.output('id')
        assert tn.wait_matched('/diagnostics', 20)
        publish_samples(tn, desc, t1, s1.acceleration, s1.velocity, s1.displacement, s1.force,
                        mutate=hostile)
        n1 = (1500 - 300) // 150 + 1
        assert tn.wait_for(lambda: len(est) + len(unt) >= n1, 20), \
            (len(est), len(unt), procs.output('id'))
        publish_samples(tn, desc, t2, s2.acceleration, s2.velocity, s2.displacement, s2.force)
        tn.wait_for(lambda: len(est) + len(unt) >= n1 + 20, 20)
        n_est = len(est) + len(unt)
        # then nothing: the estimate goes stale
        stale = tn.wait_for(lambda: any('stale estimate' in s.message for s in
                                        _statuses(tn, diag, ': estimate')), 10)
        alive = procs.procs['id'].poll() is None
        code = procs.stop('id')
        out = procs.output('id')
        with tn.lock:
            ests = sorted((cdr.decode_joint_state(r) for r in list(est) + list(unt)),
                          key=lambda m: m.stamp_ns)
    assert alive and code == 0 and 'Traceback' not in out, out
    from pwl_identifier.stream.windows import WindowedIdentifier
    ref = list(WindowedIdentifier(desc, window=300, hop=150).windows(
        t1, s1.acceleration, s1.velocity, s1.displacement, s1.force))
    got1 = [e for e in ests if e.stamp_ns <= t1[-1]]
    assert [e.stamp_ns for e in got1] == [w.t_end_ns for w in ref if w.ok]   # nothing lost
    got2 = [e for e in ests if e.stamp_ns > t1[-1]]
    assert n_est - len(got1) >= 20 and len(got2) >= 20       # resumed at 4 kHz
    inputs = _statuses(tn, diag, ': input')
    said = ' | '.join(s.message for s in inputs if s.level >= b'\x01')
    for phrase in ('samples stamped far ahead of their topic dropped',
                   'lacking joints of the description', 'and 19992 more',
                   'sample period changed from 0.001 s to 0.00025 s'):
        assert phrase in said, (phrase, said[:3000])
    assert max(len(s.message) for s in inputs) < 4000
    assert max(sum(len(kv.value) for kv in s.values) for s in inputs) < 4000
    assert stale
    assert inputs[-1].values and {kv.key: kv.value for kv in inputs[-1].values}[
        'sample_period_s'] == '0.00025'


@pytest.mark.ros
def test_node_offset_topic_duplicate_names_and_falling_behind():
    """N3, N6 on a real graph: a force topic 0.4 periods late is an ERROR naming it and the
    offset; two identifiers of one name warn about it; one that cannot keep up says so."""
    from diagnostic_msgs.msg import DiagnosticArray

    from pwl_identifier import load_description
    from pwl_sim import Excitation, simulate
    from ros_helpers import RosProcesses, TestNode, free_domain_id, node_command, \
        publish_samples

    desc = load_description('config/sdof_paper.yaml')
    sim = simulate(desc, 3.0, 1000.0, {'x': Excitation('harmonic', amplitude=600.0,
                                                       frequency=60.0)})
    t = 100 * 10**9 + np.round(sim.t * 1e9).astype(np.int64)

    def late_force(ch, k, stamp, names, off, vals):
        return [(stamp + 400_000 if ch == 'force' else stamp, names, off, vals)]

    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        common = dict(params='config/sdof_paper.yaml', diagnostics_period=0.25)
        procs.start('a', node_command('pwl_identifier.ros.identifier_node', **common))
        procs.start('b', node_command('pwl_identifier.ros.identifier_node', window=100, hop=1,
                                      latest_only=True, **common))
        assert tn.wait_for(lambda: tn.node.count_publishers(
            '/pwl_identifier_node/estimate') >= 2, 20), procs.output('a') + procs.output('b')
        publish_samples(tn, desc, t[:1500], sim.acceleration[:1500], sim.velocity[:1500],
                        sim.displacement[:1500], sim.force[:1500], mutate=late_force)

        def offset_error():
            return any(s.level == b'\x02' and 'force: stamps +0.0004 s (+0.40 periods)' in
                       s.message for s in _statuses(tn, diag, ': input'))
        assert tn.wait_for(offset_error, 10), [s.message for s in _statuses(tn, diag, 'input')]
        # good data: node b (hop 1) cannot keep up
        publish_samples(tn, desc, t[1500:], sim.acceleration[1500:], sim.velocity[1500:],
                        sim.displacement[1500:], sim.force[1500:])

        def said(phrase):
            return any(s.level >= b'\x01' and phrase in s.message
                       for s in _statuses(tn, diag, ': estimate'))
        assert tn.wait_for(lambda: said('2 nodes named /pwl_identifier_node'), 10)
        assert tn.wait_for(lambda: said('falling behind'), 10), \
            [s.message for s in _statuses(tn, diag, ': estimate')][-5:]
        alive = [procs.procs[n].poll() is None for n in 'ab']
        codes = [procs.stop(n) for n in 'ab']
        outs = procs.output('a') + procs.output('b')
    assert all(alive) and codes == [0, 0] and 'Traceback' not in outs, outs


@pytest.mark.ros
def test_node_force_gain_halving_is_flagged_even_between_two_ticks():
    """N7 on a real graph: a force-sensor gain that halves mid-stream; /diagnostics ticks only
    every 3 s, yet the windows straddling the change are reported not trusted."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from pwl_identifier import load_description
    from pwl_sim import Excitation, simulate
    from ros_helpers import RosProcesses, TestNode, free_domain_id, node_command, \
        publish_samples

    desc = load_description('config/sdof_paper.yaml')
    sim = simulate(desc, 7.0, 1000.0, {'x': Excitation('harmonic', amplitude=600.0,
                                                       frequency=60.0)})
    t = 100 * 10**9 + np.round(sim.t * 1e9).astype(np.int64)
    U = sim.force.copy()
    U[4200:] *= 0.5
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        est = tn.subscribe(JointState, '/pwl_identifier_node/estimate', raw=True)
        unt = tn.subscribe(JointState, '/pwl_identifier_node/estimate_untrusted', raw=True)
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        procs.start('id', node_command('pwl_identifier.ros.identifier_node',
                                       params='config/sdof_paper.yaml', diagnostics_period=3.0))
        assert tn.wait_matched('/pwl_identifier_node/estimate', 20), procs.output('id')
        assert tn.wait_matched('/pwl_identifier_node/estimate_untrusted', 20)
        publish_samples(tn, desc, t, sim.acceleration, sim.velocity, sim.displacement, U)
        assert tn.wait_for(lambda: len(est) + len(unt) >= 13, 20), (len(est), len(unt))
        # the windows the gate flags never come on ~/estimate
        assert len(unt) >= 1

        def flagged():
            return [s for s in _statuses(tn, diag, ': estimate')
                    if s.level == b'\x01' and 'not trusted' in s.message]
        assert tn.wait_for(flagged, 8), [s.message for s in _statuses(tn, diag, 'estimate')]
        code = procs.stop('id')
    assert code == 0
    msg = flagged()[0].message
    assert 'residual (MSE)' in msg and 'x the median' in msg
