"""WindowedIdentifier: window placement, online == offline, errors never escape, settings."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pwl_identifier import IdentificationError, SampleData, identify
from pwl_identifier.contract import SettingsError, number_of_unknowns, validate_settings
from pwl_identifier.stream.windows import WindowedIdentifier
from pwl_identifier.method.parameters_file import load_description
from pwl_identifier.method.system import Link, SystemDescription

from reference_sim import CONFIG, simulate_reference

DESC = SystemDescription(('x',), (Link('f', ('ground', 'x'), 'pwl'),), ('x',))


class FakeResult:
    def __init__(self, data):
        self.data = data
        self.std_errors = {'x.m': 0.1}

    def parameters(self):
        return {'x.m': float(self.data.displacement.sum()), 'f.c': 1.0}


class Recorder:
    def __init__(self, fail_when=None):
        self.calls = []
        self.fail_when = fail_when

    def __call__(self, data, desc, order, scheme, estimator):
        self.calls.append((data, order, scheme, estimator))
        if self.fail_when is not None:
            self.fail_when(data)
        return FakeResult(data)


def make(n, seed=0):
    rng = np.random.default_rng(seed)
    t = (np.arange(n) * 1_000_000).astype(np.int64)
    A, V, X, U = (rng.standard_normal((n, 1)) for _ in range(4))
    return t, A, V, X, U


def wid(rec, **kw):
    kw.setdefault('window', 50)
    kw.setdefault('hop', 20)
    kw.setdefault('order', 9)
    return WindowedIdentifier(DESC, identify=rec, sample_data=SampleData, **kw)


def test_window_placement_and_time_stamps():
    rec = Recorder()
    t, A, V, X, U = make(200)
    out = list(wid(rec).windows(t, A, V, X, U))
    # windows end after 50, 70, 90, ..., 190 samples
    assert [e.t_end_ns for e in out] == [int(t[k - 1]) for k in range(50, 201, 20)]
    assert [e.t_start_ns for e in out] == [int(t[k - 50]) for k in range(50, 201, 20)]
    assert [e.index for e in out] == list(range(len(out)))
    assert all(e.n_samples == 50 and e.ok for e in out)
    np.testing.assert_array_equal(rec.calls[2][0].displacement, X[40:90])
    assert rec.calls[0][1:] == (9, 'joint', 'exact')


@settings(max_examples=40, deadline=None)
@given(st.integers(50, 260), st.lists(st.integers(1, 40), min_size=1, max_size=80),
       st.integers(1, 70))
def test_push_in_any_chunks_gives_the_offline_windows(n, chunks, hop):
    t, A, V, X, U = make(n, seed=n)
    off_rec, on_rec = Recorder(), Recorder()
    offline = list(wid(off_rec, hop=hop).windows(t, A, V, X, U))
    w = wid(on_rec, hop=hop)
    online, s = [], 0
    for k in chunks * (n // max(1, sum(chunks)) + 1):
        if s >= n:
            break
        online += w.push(t[s:s + k], A[s:s + k], V[s:s + k], X[s:s + k], U[s:s + k])
        s += k
    assert [e.t_end_ns for e in online] == [e.t_end_ns for e in offline]
    for a, b in zip(on_rec.calls, off_rec.calls):
        for name in ('acceleration', 'velocity', 'displacement', 'force'):
            np.testing.assert_array_equal(getattr(a[0], name), getattr(b[0], name))
    assert w.filled == min(n, 50)


def test_reset_starts_a_new_first_window():
    rec = Recorder()
    w = wid(rec)
    t, A, V, X, U = make(120)
    assert len(w.push(t[:40], A[:40], V[:40], X[:40], U[:40])) == 0
    out = w.push(t[40:120], A[40:120], V[40:120], X[40:120], U[40:120], reset=True)
    # after the reset only 80 samples: windows end at the 50th and 70th of them
    assert [e.t_end_ns for e in out] == [int(t[40 + 49]), int(t[40 + 69])]
    assert out[0].index == 0


def test_latest_only_skips_and_counts():
    rec = Recorder()
    w = wid(rec)
    t, A, V, X, U = make(200)
    out = w.push(t, A, V, X, U, latest_only=True)
    assert len(out) == 1 and out[0].t_end_ns == int(t[189]) and w.skipped == 7


def test_errors_become_statuses_never_exceptions():
    def bad(data):
        raise IdentificationError("channel 'displacement' has zero excitation")
    out = list(wid(Recorder(bad)).windows(*make(60)))
    assert not out[0].ok and 'zero excitation' in out[0].error
    assert out[0].parameters() == {} and out[0].std_errors() == {}

    def crash(data):
        raise ZeroDivisionError('boom')
    out = list(wid(Recorder(crash)).windows(*make(60)))
    assert out[0].error.startswith('internal error: ZeroDivisionError')

    class NanResult(FakeResult):
        def parameters(self):
            return {'x.m': math.nan, 'f.c': 1.0}
    out = list(WindowedIdentifier(DESC, window=50, identify=lambda *a, **k: NanResult(None),
                                  sample_data=SampleData).windows(*make(60)))
    assert not out[0].ok and 'non-finite estimate of x.m' in out[0].error


def test_offline_windows_drop_nonfinite_rows_like_the_aligner():
    rec = Recorder()
    t, A, V, X, U = make(120)
    V[10] = np.nan
    U[30] = np.inf
    out = list(wid(rec).windows(t, A, V, X, U))
    assert out[0].t_end_ns == int(t[51])
    assert np.isfinite(rec.calls[0][0].velocity).all()


def test_lowpass_filters_each_gap_free_segment_and_drops_short_ones():
    rec = Recorder()
    n = 400
    t, A, V, X, U = make(n)
    keep = np.ones(n, bool)
    keep[300:302] = True
    keep[330:332] = False      # a gap: segment 302..329 (28 samples) shorter than 64
    keep[300:302] = False
    w = WindowedIdentifier(DESC, window=300, hop=500, lowpass_hz=100.0, identify=rec,
                           sample_data=SampleData)
    out = list(w.windows(t[keep], A[keep], V[keep], X[keep], U[keep]))
    assert len(out) == 1
    # window = the first 300 kept samples: 0..299 (one segment), so nothing dropped
    assert out[0].filter_dropped == 0 and out[0].n_samples == 300
    w2 = WindowedIdentifier(DESC, window=320, hop=500, lowpass_hz=100.0, identify=rec,
                            sample_data=SampleData)
    out = list(w2.windows(t[keep], A[keep], V[keep], X[keep], U[keep]))
    # window 0..299 + 302..321 (20 samples): the short segment is left out
    assert out[0].filter_dropped == 20 and out[0].n_samples == 300
    assert out[0].ok
    from pwl_identifier import lowpass
    np.testing.assert_allclose(rec.calls[-1][0].displacement, lowpass(X[:300], 100.0, 1000.0))


def test_settings_are_validated_naming_the_parameter():
    good = dict(window=1000, hop=500, order=9, scheme='joint', estimator='exact',
                lowpass_hz=0.0, sample_rate_hz=0.0)
    validate_settings(DESC, **good)
    for key, bad in [('order', 8), ('order', 3), ('order', 51), ('order', 9.0),
                     ('window', number_of_unknowns(DESC, 9)), ('hop', 0), ('scheme', 'both'),
                     ('estimator', 'polish'), ('polish', 'yes'), ('lowpass_hz', -1.0),
                     ('lowpass_hz', math.nan),
                     ('sample_rate_hz', -5.0)]:
        with pytest.raises(SettingsError, match=f"'{key}'") as err:
            validate_settings(DESC, **{**good, key: bad})
        assert err.value.parameter == key
    with pytest.raises(SettingsError, match="'lowpass_hz'.*Nyquist"):
        validate_settings(DESC, **{**good, 'lowpass_hz': 600.0, 'sample_rate_hz': 1000.0})
    assert number_of_unknowns(DESC, 9) == 1 + 1 + 5


def test_real_library_same_code_path_as_a_direct_call():
    """The windows of the paper's SDOF run give exactly what identify() gives on that slice;
    the window holding the paper's samples 2000..2999 is accurate (library issue's bounds)."""
    desc = load_description(CONFIG / 'sdof_paper.yaml')
    t, X, V, A, U = simulate_reference(desc, 4.0, 1000.0, 600.0, 60.0)
    t_ns = np.round(t * 1e9).astype(np.int64)
    w = WindowedIdentifier(desc, window=1000, hop=500, order=9, scheme='joint')
    out = list(w.windows(t_ns, A, V, X, U))
    assert len(out) == 7
    paper = out[4]                      # samples 2000..2999
    assert paper.t_start_ns == t_ns[2000] and paper.t_end_ns == t_ns[2999]
    direct = identify(SampleData(A[2000:3000], V[2000:3000], X[2000:3000], U[2000:3000]),
                      desc, order=9, scheme='joint', estimator='exact')
    assert paper.parameters() == direct.parameters()
    tr = desc.truth
    p = paper.parameters()
    assert abs(p['f.xs'] / tr['f.xs'] - 1) < 0.01
    assert abs(p['f.k1'] / tr['f.k1'] - 1) < 0.015
    assert abs(p['f.k2'] / tr['f.k2'] - 1) < 0.03
    assert abs(p['x.m'] / tr['x.m'] - 1) < 0.005
    assert set(paper.std_errors()) == set(p)


def test_n1_a_window_the_order_check_cannot_solve_is_rejected():
    """N1: settings were checked at order p only; the order check's p + 2 fit then raised
    (3-DOF: window 22 > 21 unknowns at p = 9 but <= 24 at p = 11) and the node died."""
    desc = load_description(CONFIG / 'mdof3_paper.yaml')
    good = dict(hop=10, order=9, scheme='sequential', polish=False, lowpass_hz=0.0)
    assert number_of_unknowns(desc, 9) == 21 and number_of_unknowns(desc, 11) == 24
    for window in (22, 24):
        with pytest.raises(SettingsError, match="'window'.*24 unknowns of the order check"):
            validate_settings(desc, window=window, order_check=True, **good)
        validate_settings(desc, window=window, order_check=False, **good)  # no check: fine
        with pytest.raises(SettingsError, match="'window'"):
            WindowedIdentifier(desc, window=window, order_check=True, **good)
    validate_settings(desc, window=25, order_check=True, **good)
    # at p = 49 there is no p + 2 check: only p counts
    validate_settings(desc, window=number_of_unknowns(desc, 49) + 1, order_check=True,
                      **{**good, 'order': 49})


class MseResult(FakeResult):
    def __init__(self, data, mse):
        super().__init__(data)
        self.mse_percent = mse


def test_n7_a_window_with_a_residual_far_above_the_recent_ones_is_suspect():
    """N7: a force gain halving mid-stream gave windows 43 % off with 2000 x the normal MSE,
    reported like any other. The gate marks them (``suspect``, not ``trusted``)."""
    mses = iter([0.02, 0.03, 0.025, 0.02, 40.0, 0.02, 0.021, 0.15])

    def ident(data, desc, order, scheme, estimator):
        return MseResult(data, next(mses))
    w = WindowedIdentifier(DESC, window=50, hop=50, identify=ident, sample_data=SampleData)
    out = list(w.windows(*make(400)))
    assert [e.trusted for e in out] == [True] * 4 + [False] + [True] * 3
    assert out[4].ok and 'residual (MSE) 40 % is 1.78e+03 x the median' in out[4].suspect
    assert math.isnan(out[0].mse_ratio) and out[3].mse_ratio < 2 and out[7].mse_ratio < 10
    assert w.suspects == 1
    off = WindowedIdentifier(DESC, window=50, hop=50, identify=ident, sample_data=SampleData,
                             max_mse_ratio=0)
    mses = iter([0.02, 0.03, 0.025, 0.02, 40.0, 0.02, 0.021, 0.15])
    assert all(e.trusted for e in off.windows(*make(400)))
    with pytest.raises(SettingsError, match='max_mse_ratio'):
        WindowedIdentifier(DESC, window=50, max_mse_ratio=0.5)


def test_n7_force_gain_halving_mid_stream_is_flagged_on_the_real_library():
    from pwl_sim import Excitation, simulate
    desc = load_description(CONFIG / 'sdof_paper.yaml')
    sim = simulate(desc, 6.0, 1000.0, {'x': Excitation('harmonic', amplitude=600.0,
                                                       frequency=60.0)})
    t = np.round(sim.t * 1e9).astype(np.int64)
    U = sim.force.copy()
    U[4200:] *= 0.5                                   # the sensor's gain halves at 4.2 s
    out = list(WindowedIdentifier(desc, window=1000, hop=500).windows(
        t, sim.acceleration, sim.velocity, sim.displacement, U))
    straddle = [e for e in out if e.t_start_ns < t[4200] <= e.t_end_ns]
    clean = [e for e in out if e.t_end_ns < t[4200]]
    assert straddle and all(not e.trusted and e.ok for e in straddle)
    assert all(e.trusted for e in clean)
    assert min(e.mse_ratio for e in straddle) > 100
