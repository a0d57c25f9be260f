"""Steps 1 and 2 on the paper's cases (Secs. 5.1, 5.2), linear data and bad input."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pwl_identifier import (IdentificationError, LinkStatus, SampleData, SystemDescription,
                            grid_search_knot, identify, load_description)
from reference_sim import CONFIG, paper_case, simulate_reference


def rel(a, b):
    return abs(a - b) / abs(b)


@pytest.fixture(scope='module')
def sdof():
    return paper_case('sdof')


@pytest.fixture(scope='module')
def mdof3():
    return paper_case('mdof3')


def test_sdof_two_step_p9(sdof):
    desc, data = sdof
    res = identify(data, desc, order=9)
    p, t = res.to_dict(), desc.truth
    assert res.status == {'f': LinkStatus.OK}
    assert rel(p['f.xs'], t['f.xs']) < 0.01
    assert rel(p['f.k1'], t['f.k1']) < 0.015
    assert rel(p['f.k2'], t['f.k2']) < 0.03
    assert rel(p['x.m'], t['x.m']) < 0.005
    assert 0 < res.mse_percent < 0.1 and res.mse_pwl_percent < res.mse_percent
    assert res.condition_number > 1 and res.n_samples == 1000
    # standard errors are present, positive and finite for every reported parameter
    assert set(res.std_errors) == set(p)
    assert all(0 < v < math.inf for v in res.std_errors.values())
    assert 0.99 < res.fitness['f'] <= 1.0


def test_sdof_polish_exact(sdof):
    desc, data = sdof
    res = identify(data, desc, order=9, polish=True)
    assert res.polish.converged
    for name in ('f.xs', 'f.k1', 'f.k2', 'x.m', 'f.c'):
        assert rel(res.polished[name], desc.truth[name]) < 1e-4, name
    assert res.parameters() == res.polished
    # the two-step values are still reported beside the polished ones
    assert res.to_dict()['f.k1'] != res.polished['f.k1']


def test_sdof_order_dependence_like_table1(sdof):
    # Table 1 / 2: identified coefficients change with p; p >= 9 agrees with the theory.
    desc, data = sdof
    errs = {p: rel(identify(data, desc, order=p).to_dict()['f.k2'], 1.5e6) for p in (5, 9)}
    assert errs[9] < errs[5]


def test_mdof3_sequential(mdof3):
    desc, data = mdof3
    res = identify(data, desc, order=9, scheme='sequential')
    p, t = res.to_dict(), desc.truth
    assert all(s is LinkStatus.OK for s in res.status.values())
    for d in desc.dofs:
        assert rel(p[f'{d}.m'], t[f'{d}.m']) < 0.02, d
    for link in 'fgh':
        for k in ('xs', 'k1', 'k2'):
            assert rel(p[f'{link}.{k}'], t[f'{link}.{k}']) < 0.05, f'{link}.{k}'


def test_mdof3_sequential_reproduces_tables_5_6(mdof3):
    # The paper solved the chain sequentially from the forced end (x3, link h first) with
    # c = 10 N s/m: the first step of that scheme reproduces Tables 5-6's h and m3 closely,
    # and the joint scheme does not.
    desc, data = mdof3
    table = {'h.xs': 0.0196, 'h.k1': 1986, 'h.k2': 4051, 'x3.m': 20.27, 'h.c': 9.44}
    seq = identify(data, desc, scheme='sequential').to_dict()
    joint = identify(data, desc, scheme='joint').to_dict()
    for k, v in table.items():
        assert rel(seq[k], v) < 0.01, k
    assert max(rel(joint[k], v) for k, v in table.items()) > 0.02


def test_mdof3_damping_of_sec52_is_10_not_20():
    # Eq. (27) prints 20 N s/m, Table 6 lists 10. Simulating both: only c = 10 reproduces the
    # paper's identified damping (Table 6: 8.33, 10.91, 9.44) and h's stiffnesses.
    table = {'x3.m': 20.27, 'h.c': 9.44, 'h.k2': 4051}
    err = {}
    for c in (10.0, 20.0):
        desc, data = paper_case('mdof3', c)
        p = identify(data, desc, scheme='sequential').to_dict()
        err[c] = max(rel(p[k], v) for k, v in table.items())
    assert err[10.0] < 0.01 < 0.5 < err[20.0]


def test_mdof3_polish(mdof3):
    desc, data = mdof3
    res = identify(data, desc, order=9, scheme='sequential', polish=True)
    assert res.polish.converged
    for name, v in desc.truth.items():
        assert rel(res.polished[name], v) < 0.005, name


def test_mdof3_joint_scheme_also_identifies(mdof3):
    desc, data = mdof3
    p = identify(data, desc, scheme='joint').to_dict()
    for name in ('x1.m', 'x2.m', 'x3.m', 'h.k1', 'h.k2', 'g.k1', 'f.k1'):
        assert rel(p[name], desc.truth[name]) < 0.05, name


def linear_sdof(k1, k2, xs, amplitude=100.0):
    desc = SystemDescription.from_parameters({
        'dofs': ['x'], 'links': ['f'], 'forced': ['x'], 'x.m': 2.0,
        'f.between': ['ground', 'x'], 'f.spring': 'pwl', 'f.c': 3.0, 'f.k1': k1, 'f.k2': k2,
        'f.xs': xs})
    t, X, V, A, U = simulate_reference(desc, 3.0, 500.0, amplitude, 3.0)
    return desc, SampleData(A[200:1200], V[200:1200], X[200:1200], U[200:1200])


@pytest.mark.parametrize('k1,k2,xs', [(4e3, 4e3, 0.01), (4e3, 9e3, 10.0)],
                         ids=['k1_equals_k2', 'knot_outside_window'])
def test_linear_data_not_identifiable_status(k1, k2, xs):
    desc, data = linear_sdof(k1, k2, xs)
    res = identify(data, desc, order=9)
    st = res.status['f']
    assert not st.ok and st.code in ('a3_insignificant', 'knot_outside_window',
                                     'sqrt_argument_nonpositive', 'knot_not_excited')
    p = res.to_dict()
    assert set(p) == {'x.m', 'f.c', 'f.k'}
    assert rel(p['f.k'], k1) < 0.01
    assert all(math.isfinite(v) for v in p.values())
    assert 'not' in str(st)


def test_linear_link_description():
    desc = SystemDescription.from_parameters({
        'dofs': ['x'], 'links': ['s'], 'forced': ['x'], 'x.m': 2.0,
        's.between': ['ground', 'x'], 's.spring': 'linear', 's.c': 3.0, 's.k': 5e3})
    t, X, V, A, U = simulate_reference(desc, 3.0, 500.0, 100.0, 3.0)
    res = identify(SampleData(A[200:1200], V[200:1200], X[200:1200], U[200:1200]), desc)
    assert res.status['s'] is LinkStatus.LINEAR and res.status['s'].ok
    assert res.to_dict() == pytest.approx({'x.m': 2.0, 's.c': 3.0, 's.k': 5e3}, rel=1e-6)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_rows_are_independent_permutation_invariant(seed):
    desc, data = paper_case('sdof')
    perm = np.random.default_rng(seed).permutation(data.n_samples)
    a = identify(data, desc).to_dict()
    b = identify(data.select(perm), desc).to_dict()
    assert b == pytest.approx(a, rel=1e-9)


def test_grid_search_baseline(sdof):
    desc, data = sdof
    g = grid_search_knot(data, desc, bounds={'f': (3e-4, 5e-4)}, n_grid=200)
    step = 2e-4 / 199
    assert abs(g.parameters['f.xs'] - 4e-4) <= step
    assert g.n_fits == 200 and g.mse_curves['f'].shape == (200,)
    assert g.mse_percent == pytest.approx(g.mse_curves['f'].min())


# ----------------------------------------------------------------------- bad input
def bad(data, **change):
    fields = dict(acceleration=data.acceleration, velocity=data.velocity,
                  displacement=data.displacement, force=data.force)
    fields.update(change)
    return SampleData(**fields)


@pytest.mark.parametrize('channel', ['acceleration', 'velocity', 'displacement', 'force'])
@pytest.mark.parametrize('value', [np.nan, np.inf])
def test_non_finite_names_channel(sdof, channel, value):
    desc, data = sdof
    arr = np.array(getattr(data, channel), dtype=float)
    arr[17, 0] = value
    with pytest.raises(IdentificationError, match=rf"{channel}.*sample 17"):
        identify(bad(data, **{channel: arr}), desc)


def test_mismatched_lengths(sdof):
    desc, data = sdof
    with pytest.raises(IdentificationError, match='velocity.*999'):
        identify(bad(data, velocity=data.velocity[:-1]), desc)


def test_wrong_width_and_type(sdof):
    desc, data = sdof
    with pytest.raises(IdentificationError, match='displacement'):
        identify(bad(data, displacement=np.zeros((1000, 2))), desc)
    with pytest.raises(IdentificationError, match='force'):
        identify(bad(data, force='abc'), desc)
    with pytest.raises(IdentificationError, match='SampleData'):
        identify({'acceleration': data.acceleration}, desc)
    with pytest.raises(IdentificationError, match='order'):
        identify(data, desc, order=8)
    with pytest.raises(IdentificationError, match='scheme'):
        identify(data, desc, scheme='magic')


def test_too_few_samples(sdof):
    desc, data = sdof
    with pytest.raises(IdentificationError, match='too few samples'):
        identify(data.select(slice(0, 5)), desc, order=9)


def test_zero_excitation(sdof):
    desc, data = sdof
    with pytest.raises(IdentificationError, match='force.*zero'):
        identify(bad(data, force=np.zeros_like(data.force)), desc)
    with pytest.raises(IdentificationError, match='not excited'):
        identify(bad(data, displacement=np.zeros_like(data.displacement)), desc)


def test_rank_deficient_window():
    # Steady-state harmonic response of a linear system: x, v, a span only two directions,
    # so m, c, k are not separable -> rank-deficient design, reported as such.
    desc = load_description(CONFIG / 'sdof_paper.yaml')
    t = np.arange(1000) / 1000.0
    w = 2 * np.pi * 5
    x = 1e-4 * np.sin(w * t)
    data = SampleData(-w * w * x[:, None], (1e-4 * w * np.cos(w * t))[:, None], x[:, None],
                      (3.0 * np.cos(w * t) + 1.0 * np.sin(w * t))[:, None])
    with pytest.raises(IdentificationError, match='rank deficient'):
        identify(data, desc, order=9)


def test_sequential_needs_a_known_force():
    desc = SystemDescription.from_parameters({
        'dofs': ['a', 'b'], 'links': ['f', 'g'], 'forced': ['b'],
        'f.between': ['ground', 'a'], 'g.between': ['ground', 'b']})
    n = 200
    rng = np.random.default_rng(0)
    X = rng.normal(size=(n, 2))
    data = SampleData(rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), X, rng.normal(size=(n, 1)))
    with pytest.raises(IdentificationError, match='sequential scheme cannot proceed.*a'):
        identify(data, desc, scheme='sequential')


# ----------------------------------------------------------------------- noise and errors
def test_sdof_5_percent_noise_low_passed_like_table4():
    # Sec. 5.1's noisy case: 5 % of each channel's RMS as white Gaussian noise on all four
    # channels, low-passed before identification (the paper does not give its filter; a
    # zero-phase 200 Hz Butterworth on the whole record). Median over 10 noise draws; the
    # paper's Table 4 (p = 9) is off by 1.5 % (xs), 0.7 % (k1), 6.6 % (k2).
    from pwl_identifier import lowpass
    desc = load_description(CONFIG / 'sdof_paper.yaml')
    t, X, V, A, U = simulate_reference(desc, 4.0, 1000.0, 600.0, 60.0)
    rng = np.random.default_rng(2008)
    w = slice(2000, 3000)
    est = []
    for _ in range(10):
        ch = [lowpass(z + 0.05 * np.sqrt(np.mean(z ** 2)) * rng.standard_normal(z.shape), 200.0,
                      1000.0) for z in (A, V, X, U)]
        res = identify(SampleData(*(c[w] for c in ch)), desc, order=9)
        assert res.status['f'].ok
        p = res.to_dict()
        est.append([p['f.xs'], p['f.k1'], p['f.k2'], p['x.m']])
        assert 0.1 < res.mse_percent < 2.0
    med = np.median(est, axis=0)
    err = np.abs(med / [4e-4, 330e3, 1.5e6, 25.0] - 1)
    assert err[0] < 0.03 and err[1] < 0.03 and err[3] < 0.03
    assert err[2] < 0.07


def test_standard_errors_match_the_spread_of_estimates():
    # With noise on the measured force only, ordinary least squares is unbiased and its
    # covariance exact: the reported standard errors must match the spread over noise draws.
    desc, clean = paper_case('sdof')
    rng = np.random.default_rng(7)
    sigma = 0.05 * np.sqrt(np.mean(clean.force ** 2))
    draws, ses = [], []
    for _ in range(300):
        data = bad(clean, force=clean.force + sigma * rng.standard_normal(clean.force.shape))
        res = identify(data, desc, order=9)
        p, s = res.to_dict(), res.std_errors
        draws.append([p['x.m'], p['f.c'], p['f.k1'], p['f.k2'], p['f.xs']])
        ses.append([s['x.m'], s['f.c'], s['f.k1'], s['f.k2'], s['f.xs']])
    spread = np.std(draws, axis=0, ddof=1)
    reported = np.median(ses, axis=0)
    # 300 draws: the sample std is within ~12 % of the truth at 3 sigma.
    assert np.all(np.abs(spread / reported - 1) < 0.15), (spread, reported)


def test_analytic_step2_jacobian_matches_finite_differences():
    from pwl_identifier.method.dpe import _extraction_std_errors
    from pwl_identifier.method.extraction import extract_pwl
    from pwl_identifier.method.legendre import theoretical_coefficients
    xd = 6e-4
    a = theoretical_coefficients(330e3, 1.5e6, 4e-4, xd, 5)
    cov = np.diag([0.3, 0.2, 0.1]) ** 2 + 0.01
    ex = extract_pwl(*a, xd)
    se = _extraction_std_errors(ex, a, cov)
    J = np.zeros((3, 3))
    for j in range(3):
        h = 1e-6 * abs(a[j])
        ap, am = a.copy(), a.copy()
        ap[j] += h
        am[j] -= h
        p, m = extract_pwl(*ap, xd), extract_pwl(*am, xd)
        J[:, j] = (np.array([p.xs, p.k1, p.k2]) - np.array([m.xs, m.k1, m.k2])) / (2 * h)
    assert np.allclose(se, np.sqrt(np.diag(J @ cov @ J.T)), rtol=1e-5)
