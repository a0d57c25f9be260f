"""The identifier's health reports (ROS-free part of /diagnostics)."""
import math

from pwl_identifier.diagnostics import ERROR, OK, WARN, estimate_report, input_report
from pwl_identifier.extraction import LinkStatus
from pwl_identifier.stream import WindowEstimate

SILENT_OK = {'acceleration': 0.01, 'velocity': 0.01, 'displacement': 0.02, 'force': 0.01}


def test_input_ok_waiting_stale_and_problems():
    r = input_report({'aligned': 10}, [], SILENT_OK, 1.0, period_ns=1_000_000)
    assert r.level == OK and r.message == 'receiving' and r.values['sample_period_s'] == '0.001'
    r = input_report({}, [], dict.fromkeys(SILENT_OK), 1.0)
    assert r.level == WARN and r.message.startswith('waiting for input on acceleration')
    r = input_report({}, [], {**SILENT_OK, 'force': 3.5}, 1.0)
    assert r.level == WARN and 'force silent for 3.5 s' in r.message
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
    from pwl_identifier.bag import read_samples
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
