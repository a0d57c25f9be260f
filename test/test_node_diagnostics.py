"""The identifier's health reports (ROS-free part of /diagnostics)."""
import math

from pwl_identifier.ros.diagnostics import ERROR, OK, STALE, WARN, estimate_report, input_report
from pwl_identifier.method.extraction import LinkStatus
from pwl_identifier.stream.windows import WindowEstimate

SILENT_OK = {'acceleration': 0.01, 'velocity': 0.01, 'displacement': 0.02, 'force': 0.01}


def test_input_ok_waiting_stale_and_problems():
    r = input_report({'aligned': 10}, [], SILENT_OK, 1.0, period_ns=1_000_000)
    assert r.level == OK and r.message == 'receiving' and r.values['sample_period_s'] == '0.001'
    r = input_report({}, [], dict.fromkeys(SILENT_OK), 1.0)
    assert r.level == WARN and r.message.startswith('waiting for input on acceleration')
    r = input_report({}, [], {**SILENT_OK, 'force': 3.5}, 1.0)
    assert r.level == STALE and 'force silent for 3.5 s' in r.message     # diagnostic_msgs' STALE
    assert 'acceleration silent' not in r.message
    r = input_report({}, [('nonfinite', 'velocity: 2 sample(s) with NaN/Inf dropped'),
                          ('nonfinite', 'velocity: 1 sample(s) with NaN/Inf dropped'),
                          ('reset', 'force: time went backwards by 3 s')], SILENT_OK, 1.0)
    assert r.level == WARN
    assert 'NaN/Inf samples dropped (2x, last: velocity: 1 sample(s)' in r.message
    assert 'time went backwards: window reset' in r.message


class Res:
    def __init__(self, status, cond=10.0, polish=None):
        self.status = status
        self.condition_number = cond
        self.mse_percent = 0.01
        self.mse_pwl_percent = 0.02
        self.fitness = {k: 0.99 for k in status}
        self.polish = polish
        self.std_errors = {}

    def parameters(self):
        return {'x.m': 25.0, 'f.c': 15.0, 'f.k': 3e5}


def est(result=None, error=None):
    return WindowEstimate(3, 0, 999_000_000, 1000, result, error, 0.0021)


KW = dict(filled=1000, window=1000, windows_fitted=4, windows_failed=0, windows_skipped=0,
          max_condition=1e8, settings={'window': 1000, 'order': 9})


def test_estimate_filling_ok_error_knot_and_conditioning():
    r = estimate_report(None, **{**KW, 'filled': 300})
    assert r.level == WARN and r.message == 'window filling: 300 of 1000 samples'
    r = estimate_report(est(Res({'f': LinkStatus.OK})), **KW)
    assert r.level == OK and r.values['condition_number'] == '10' and r.values['FI.f'] == '0.99'
    assert r.values['fit_time_ms'] == '2.100' and r.values['samples_used'] == '1000'
    r = estimate_report(est(error='rank deficient window'), **KW)
    assert r.level == ERROR and 'rank deficient window' in r.message
    r = estimate_report(est(Res({'f': LinkStatus.A3_INSIGNIFICANT})), **KW)
    assert r.level == WARN and 'knot not excited on link f' in r.message
    assert r.values['status.f'] == 'a3_insignificant' and r.values['f.k'] == '300000'
    r = estimate_report(est(Res({'f': LinkStatus.OK}, cond=1e12)), **KW)
    assert r.level == WARN and 'ill-conditioned' in r.message
    assert not math.isnan(float(r.values['condition_number']))


def test_truncation_bias_of_late_3dof_windows_is_reported():
    # The committed 3DOF bag's last window (near steady state): the two-step estimates are
    # tens of % off while their standard errors are tiny; the order check says so, and the
    # polish, which has no truncation, silences it.
    from pathlib import Path

    from pwl_identifier import SampleData, identify, load_description
    from pwl_identifier.io.bag import read_samples
    root = Path(__file__).resolve().parents[1]
    desc = load_description(root / 'config' / 'mdof3_paper.yaml')
    s = read_samples(root / 'bags' / 'mdof3_paper.mcap')
    w = slice(4000, 5000)
    channels = ('acceleration', 'velocity', 'displacement', 'force')
    data = SampleData(*(s[c].values[w] for c in channels))
    settings = dict(window=1000, hop=500, order=9, scheme='sequential', polish=False,
                    lowpass_hz=0.0)

    def report(res):
        est = WindowEstimate(8, 0, 1, 1000)
        est.result = res
        return estimate_report(est, filled=1000, window=1000, windows_fitted=9, windows_failed=0,
                               windows_skipped=0, max_condition=1e8, settings=settings,
                               max_order_sensitivity=0.1)

    def flagged(r):
        return {k for k in desc.truth if f'{k} (' in r.message}

    r = report(identify(data, desc, scheme='sequential', order_check=True))
    assert r.level == WARN and 'truncation bias' in r.message, r.message
    assert float(r.values['order_sensitivity_max']) > 0.1
    assert any(k.endswith('.m') for k in flagged(r)), r.message
    r = report(identify(data, desc, scheme='sequential', order_check=True, polish=True))
    assert 'truncation bias' not in r.message
    # On the paper's window only damping is flagged -- and it is off by tens of % there too
    # (f.c: 6.0 against 10; the paper's Table 6 has 8.33).
    w = slice(501, 1501)
    data = SampleData(*(s[c].values[w] for c in channels))
    res = identify(data, desc, scheme='sequential', order_check=True)
    r = report(res)
    assert flagged(r) and all(k.endswith('.c') for k in flagged(r)), r.message
    for k in flagged(r):
        assert abs(res.to_dict()[k] / desc.truth[k] - 1) > 0.05, k


# ---------------------------------------------------------------- issue 10
def test_n3_an_offset_topic_is_an_error_with_topic_and_offset_not_receiving():
    """N3: force stamped 0.4 periods late lost 100 % of its samples while the input status
    said OK 'receiving'."""
    import numpy as np
    from pwl_identifier.stream.align import SampleAligner
    from pwl_identifier.contract import SAMPLE_TOPICS
    from pwl_identifier.method.system import Link, SystemDescription
    desc = SystemDescription(('x',), (Link('f', ('ground', 'x'), 'pwl'),), ('x',))
    al = SampleAligner(desc, sample_period_ns=1_000_000)
    prev = al.stats.as_dict()
    for s in range(0, 200, 10):
        for ch in SAMPLE_TOPICS:
            t = 10**9 + np.arange(s, s + 10) * 1_000_000 + (400_000 if ch == 'force' else 0)
            al.push(ch, t, ['x'], np.ones((10, 1)))
    r = input_report(al.stats.as_dict(), al.take_problems(), SILENT_OK, 1.0, al.pending(),
                     al.period_ns, previous=prev)
    assert r.level == ERROR, r.message
    assert r.message.startswith('no sample aligned since the last report')
    assert 'force: stamps +0.0004 s (+0.40 periods) off the acceleration stamps' in r.message
    assert int(r.values['since_report.unmatched']) == al.stats.anchor_unmatched > 150


def test_history_counts_every_problem_between_two_reports():
    """/diagnostics used to show a bounded list of the newest problems only: now every kind
    since the last report, with its count and the samples it dropped."""
    from pwl_identifier.stream.problems import ProblemLog
    log = ProblemLog()
    for i in range(1000):
        log.add('nonfinite', f'velocity: {i} sample(s) with NaN/Inf dropped', 1)
    log.add('reset', 'force: time went backwards')
    for i in range(200):
        log.add('duplicates', 'acceleration: 2 duplicated sample(s) dropped', 2)
    r = input_report({}, log.take(), SILENT_OK, 1.0)
    assert r.level == WARN
    assert 'NaN/Inf samples dropped (1000x, last: velocity: 999 sample(s)' in r.message
    assert 'time went backwards' in r.message and 'duplicated samples dropped (200x' in r.message
    assert r.values['since_report.nonfinite'] == '1000'
    assert r.values['since_report.duplicates'] == '400'
    assert log.take() == []                              # taken: the next report starts afresh


def test_n7_a_suspect_window_warns_and_one_between_two_ticks_is_still_reported():
    from pwl_identifier.stream.problems import ProblemLog
    bad = est(Res({'f': LinkStatus.OK}))
    bad.suspect = 'residual (MSE) 40 % is 2e+03 x the median 0.02 % of the last 8 windows'
    bad.mse_ratio = 2000.0
    r = estimate_report(bad, **KW)
    assert r.level == WARN and 'window 3 not trusted: residual (MSE) 40 %' in r.message
    assert r.values['mse_ratio'] == '2000'
    # window 3 was bad, window 4 (the newest at the tick) is fine: still WARN
    log = ProblemLog()
    log.add('suspect', f'window 3: {bad.suspect}')
    good = WindowEstimate(4, 0, 999_000_000, 1000, Res({'f': LinkStatus.OK}), None, 0.002)
    r = estimate_report(good, **KW, history=log.take())
    assert r.level == WARN and 'window(s) not trusted (1x, last: window 3: residual' in r.message
    log.add('failed', 'window 5: rank deficient')
    r = estimate_report(good, **KW, history=log.take())
    assert r.level == WARN and 'not identified (1x, last: window 5: rank deficient' in r.message
    assert estimate_report(good, **KW, history=log.take()).level == OK


def test_n2_a_stale_estimate_is_not_ok():
    """N2: the estimate status stayed OK 'identified window 2' while nothing was fitted."""
    good = est(Res({'f': LinkStatus.OK}))
    assert estimate_report(good, **KW, age_s=0.5, stale_after_s=2.0).level == OK
    r = estimate_report(good, **KW, age_s=30.0, stale_after_s=2.0)
    assert r.level == WARN and 'stale estimate: window 3 was identified 30.0 s ago' in r.message


def test_n3_a_node_falling_behind_says_so():
    good = est(Res({'f': LinkStatus.OK}))
    r = estimate_report(good, **KW, skipped_since=5)
    assert r.level == WARN and 'falling behind: 5 window(s) skipped' in r.message
    r = estimate_report(good, **KW, queued=40, queued_before=12)
    assert r.level == WARN and '40 windows waiting to be fitted (was 12)' in r.message
    assert estimate_report(good, **KW, queued=3, queued_before=3).level == OK
