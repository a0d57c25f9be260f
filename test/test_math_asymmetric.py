"""Bilinear and asymmetric springs: coefficients, closed forms (round trip), reductions,
identification on the independent DOP853 reference, per-knot statuses and the model choice."""
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from numpy.polynomial import legendre as npleg
from scipy.integrate import quad

from pwl_identifier import pwl_force, theoretical_coefficients
from pwl_identifier.method.asymmetric import (
    asymmetric_force, bilinear_force, centre_scale, extract_asymmetric, extract_bilinear,
    hinge_force, hinge_form, legendre_full_basis, ramp_coefficients, spring_coefficients)
from pwl_identifier.method.asymmetric_exact import exact_fit
from pwl_identifier.method.asymmetric_fit import series_fit
from pwl_identifier.method.data import SampleData
from pwl_identifier.method.spring_choice import compare_springs

from asymmetric_cases import CHAIN, SDOF, chain_window, sdof_window


@pytest.mark.parametrize('e', [-0.8, -0.3, 0.0, 0.25, 0.9])
def test_ramp_coefficients_match_quadrature_of_eq13(e):
    R = ramp_coefficients(e, 8)
    for n in range(9):
        q = quad(lambda x: max(x - e, 0.0) * npleg.legval(x, [0] * n + [1]), -1, 1,
                 points=[e], epsabs=1e-14)[0]
        assert R[n] == pytest.approx((2 * n + 1) / 2 * q, abs=1e-13)


def test_ramp_outside_window():
    assert not np.any(ramp_coefficients(1.2, 5))
    np.testing.assert_array_equal(ramp_coefficients(-1.5, 3), [1.5, 1.0, 0.0, 0.0])


def test_pwl_through_the_hinge_form_is_eq13():
    a = spring_coefficients('pwl', dict(k1=330e3, k2=1.5e6, xs=4e-4), 0.0, 6.0101e-4, 11)
    exact = theoretical_coefficients(330e3, 1.5e6, 4e-4, 6.0101e-4, 11)
    np.testing.assert_allclose(a[1::2], exact, rtol=1e-12)
    assert np.max(np.abs(a[0::2])) < 1e-12


def test_full_basis_is_legendre():
    eta = np.linspace(-1, 1, 7)
    B = legendre_full_basis(eta, 6)
    for n in range(1, 7):
        np.testing.assert_allclose(B[:, n - 1], npleg.legval(eta, [0] * n + [1]), atol=1e-14)


# ----------------------------------------------------------------------------- forces
finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(k1=st.floats(1.0, 1e6), k2=st.floats(1.0, 1e6), kn=st.floats(1.0, 1e6),
       g1=st.floats(1e-4, 1e-2), g2=st.floats(1e-4, 1e-2), off=st.floats(-1e-2, 1e-2))
def test_hinge_form_equals_the_forces(k1, k2, kn, g1, g2, off):
    x = np.linspace(-3e-2, 3e-2, 301)
    p = dict(k1=k1, k2_neg=kn, k2_pos=k2, xs_neg=off - g1, xs_pos=off + g2)
    np.testing.assert_allclose(hinge_force(x, *hinge_form('asymmetric', p)),
                               asymmetric_force(x, **p), rtol=1e-9, atol=1e-9 * k1)
    b = dict(k1=k1, k2=k2, xs=off)
    np.testing.assert_allclose(hinge_force(x, *hinge_form('bilinear', b)), bilinear_force(x, **b),
                               rtol=1e-9, atol=1e-9 * k1)
    assert bilinear_force(0.0, **b) == 0.0 and asymmetric_force(0.0, **p) == 0.0


def test_reductions_to_pwl_and_linear():
    x = np.linspace(-2e-3, 2e-3, 401)
    np.testing.assert_allclose(asymmetric_force(x, 3e4, 1e5, 1e5, -5e-4, 5e-4),
                               pwl_force(x, 3e4, 1e5, 5e-4), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(bilinear_force(x, 3e4, 3e4, 7e-4), 3e4 * x, rtol=1e-13)
    # a knot beyond the motion: linear in the window
    np.testing.assert_allclose(bilinear_force(x, 3e4, 9e4, 5e-3), 3e4 * x, rtol=1e-13)
    np.testing.assert_allclose(asymmetric_force(x, 3e4, 1e5, 2e5, -5e-3, 5e-4),
                               bilinear_force(x, 3e4, 2e5, 5e-4), rtol=1e-13, atol=1e-12)


# ----------------------------------------------------------------------------- Step 2
@pytest.mark.parametrize('xs', [-1.5e-3, -2e-4, 0.0, 7e-4, 2.1e-3])
@pytest.mark.parametrize('xc', [0.0, 3e-4])
def test_bilinear_closed_form_round_trip(xs, xc):
    p = dict(k1=2e4, k2=1.7e5, xs=xs)
    a = spring_coefficients('bilinear', p, xc, 2.5e-3, 5)
    ex = extract_bilinear(a[1:], xc, 2.5e-3)
    assert ex.ok
    for k, v in p.items():
        assert ex.params[k] == pytest.approx(v, rel=1e-11, abs=1e-15)


@pytest.mark.parametrize('p', [
    dict(k1=2e4, k2_neg=8e4, k2_pos=2e5, xs_neg=-1.5e-3, xs_pos=1e-3),
    dict(k1=5e4, k2_neg=1e4, k2_pos=3e5, xs_neg=-2e-4, xs_pos=1.9e-3),
    dict(k1=2e4, k2_neg=2e5, k2_pos=2e5, xs_neg=-4e-4, xs_pos=6e-4),       # offset clearance
    dict(k1=2e4, k2_neg=2e5, k2_pos=2e5, xs_neg=3e-4, xs_pos=1.2e-3),      # both knots > 0
])
@pytest.mark.parametrize('xc', [0.0, -2e-4])
def test_asymmetric_closed_form_round_trip(p, xc):
    a = spring_coefficients('asymmetric', p, xc, 2.5e-3, 5)
    ex = extract_asymmetric(a[1:], xc, 2.5e-3)
    assert ex.ok and ex.knots == {'negative': 'ok', 'positive': 'ok'}
    for k, v in p.items():
        assert ex.params[k] == pytest.approx(v, rel=1e-9)


def test_asymmetric_closed_form_of_a_symmetric_spring_is_pwl():
    a = spring_coefficients('pwl', dict(k1=330e3, k2=1.5e6, xs=4e-4), 0.0, 6e-4, 5)
    ex = extract_asymmetric(a[1:], 0.0, 6e-4)
    assert ex.params['xs_pos'] == pytest.approx(4e-4, rel=1e-12)
    assert ex.params['xs_neg'] == pytest.approx(-4e-4, rel=1e-12)
    assert ex.params['k2_neg'] == pytest.approx(1.5e6, rel=1e-12)
    assert ex.params['k2_pos'] == pytest.approx(1.5e6, rel=1e-12)
    assert ex.params['k1'] == pytest.approx(330e3, rel=1e-12)


@pytest.mark.parametrize('neg, status, left', [
    (True, 'negative knot not excited', {'k1': 2e4, 'k2_pos': 2e5, 'xs_pos': 5e-4}),
    (False, 'positive knot not excited', {'k1': 2e4, 'k2_neg': 1e5, 'xs_neg': -5e-4})])
def test_asymmetric_closed_form_one_knot_in_the_window(neg, status, left):
    p = dict(k1=2e4, k2_neg=1e5, k2_pos=2e5, xs_neg=-5e-4, xs_pos=5e-4)
    p['xs_neg' if neg else 'xs_pos'] = -9e-3 if neg else 9e-3           # beyond the motion
    a = spring_coefficients('asymmetric', p, 0.0, 2e-3, 5)
    ex = extract_asymmetric(a[1:], 0.0, 2e-3)
    assert ex.status == status and not ex.ok
    assert set(ex.params) == set(left)
    for k, v in left.items():
        assert ex.params[k] == pytest.approx(v, rel=1e-9)


def test_linear_spring_reports_knots_not_excited():
    a = spring_coefficients('linear', dict(k=3e4), 0.0, 2e-3, 5)
    assert extract_asymmetric(a[1:], 0.0, 2e-3).status == 'knots not excited'
    assert extract_bilinear(a[1:], 0.0, 2e-3).status == 'knot not excited'
    with pytest.raises(ValueError):
        extract_bilinear([1.0, math.nan, 0.0], 0.0, 1e-3)
    with pytest.raises(ValueError):
        extract_asymmetric([1.0, 0.0, 0.0, 0.0, 0.0], 0.0, 0.0)


# ----------------------------------------------------------------------------- windows
def _rel(est, truth, scale):
    return max(abs(est[k] - v) / (abs(v) if v else scale) for k, v in truth.items())


@pytest.mark.parametrize('name', sorted(SDOF))
def test_sdof_refined_recovers_every_parameter_noise_free(name):
    kind, p, _, _, f0 = SDOF[name]
    desc, data = sdof_window(name)
    fit = exact_fit(data, desc, kinds={'f': kind}, f0=['x'] if f0 else ())
    xh = centre_scale(data.displacement)[1]
    est = {k[2:]: v for k, v in fit.params.items() if k.startswith('f.')}
    assert fit.status['f'] == 'ok'
    assert _rel(est, p, xh) <= 1e-6
    assert fit.params['x.m'] == pytest.approx(2.0, rel=1e-6)
    assert fit.params['f.c'] == pytest.approx(10.0, rel=1e-6)
    if f0:
        assert fit.params['x.f0'] == pytest.approx(f0, rel=1e-6)


@pytest.mark.parametrize('name', sorted(SDOF))
def test_sdof_closed_form_within_3_percent_at_p9(name):
    kind, p, _, _, f0 = SDOF[name]
    desc, data = sdof_window(name)
    s = series_fit(data, desc, kinds={'f': kind}, order=9, f0=['x'] if f0 else ())
    xh = centre_scale(data.displacement)[1]
    est = {k[2:]: v for k, v in s.params.items() if k.startswith('f.')}
    assert s.status['f'] == 'ok'
    assert _rel(est, p, xh) <= 0.03


def test_chain_mixing_types_refined_noise_free():
    desc, data = chain_window()
    fit = exact_fit(data, desc, kinds={n: k for n, (k, _) in CHAIN.items()})
    for name, (_, p) in CHAIN.items():
        assert fit.status[name] == 'ok'
        est = {k[len(name) + 1:]: v for k, v in fit.params.items() if k.startswith(name + '.')}
        assert _rel(est, p, 1e-3) <= 1e-6, name
    for d, m in (('x1', 1.0), ('x2', 1.5), ('x3', 2.0)):
        assert fit.params[f'{d}.m'] == pytest.approx(m, rel=1e-6)


def test_unreached_knot_is_dropped_with_its_status():
    # the stop case's motion never reaches a negative knot at -5 mm
    desc, data = sdof_window('one_sided_stop')
    assert data.displacement.min() > -5e-3
    fit = exact_fit(data, desc, kinds={'f': 'asymmetric'})
    assert fit.status['f'].startswith('negative knot not ')     # excited / significant
    assert fit.knots['f']['positive'] == 'ok'
    assert fit.params['f.xs_pos'] == pytest.approx(5e-4, rel=1e-6)
    assert fit.params['f.k2_pos'] == pytest.approx(2e5, rel=1e-6)
    assert 'f.xs_neg' not in fit.params


# ----------------------------------------------------------------------------- model choice
TRUE_KIND = {'one_sided_stop': 'bilinear', 'cracked_beam': 'bilinear',
             'asymmetric_gap': 'asymmetric', 'offset_clearance': 'asymmetric',
             'symmetric': 'pwl'}


@pytest.mark.parametrize('noise', [0.0, 0.02])
@pytest.mark.parametrize('name', sorted(SDOF))
def test_model_choice_picks_the_true_type(name, noise):
    for start, seed in ((2000, 1), (3500, 2)):
        desc, data = sdof_window(name, start=start, noise=noise, seed=seed)
        c = compare_springs(data, desc)['f']
        assert c.chosen == TRUE_KIND[name], c.summary
        assert c.candidates[0].kind == c.chosen and c.candidates[0].weight > 0.5


@pytest.mark.parametrize('noise', [0.0, 0.02])
def test_offset_clearance_is_reported_asymmetric_with_its_offset(noise):
    desc, data = sdof_window('offset_clearance', noise=noise, seed=5)
    c = compare_springs(data, desc)['f']
    assert c.chosen == 'asymmetric'
    assert c.offset == pytest.approx(1e-4, rel=0.02)
    assert c.half_gap == pytest.approx(5e-4, rel=0.02)
    assert c.symmetric_about_offset
    assert 'offset x0 = ' in c.summary


def test_model_choice_rejects_bad_candidates():
    desc, data = sdof_window('symmetric')
    with pytest.raises(ValueError):
        compare_springs(data, desc, candidates=('cubic',))
    with pytest.raises(ValueError):
        compare_springs(data, desc, links=['nope'])


def test_views_that_disagree_without_nesting_follow_the_fused_channels():
    from pwl_identifier.method.spring_choice import SpringComparison, _agree
    raw = SpringComparison('f', 'bilinear', 100.0, 'very strong', None)
    fused = SpringComparison('f', 'pwl', 12.0, 'very strong', None)
    c = _agree(raw, fused)
    assert (c.chosen, c.strength, c.disagreement) == ('pwl', 'weak', 'bilinear')
    # an extra knot only one view supports is not reported, whichever view it is
    c = _agree(SpringComparison('f', 'asymmetric', 9.0, 'strong', None),
               SpringComparison('f', 'pwl', 9.0, 'strong', None))
    assert (c.chosen, c.strength, c.disagreement) == ('pwl', 'weak', 'asymmetric')
    c = _agree(SpringComparison('f', 'linear', 9.0, 'strong', None),
               SpringComparison('f', 'bilinear', 9.0, 'strong', None))
    assert (c.chosen, c.strength, c.disagreement) == ('linear', 'weak', 'bilinear')


def test_noisy_settled_paper_3dof_window_is_symmetric():
    """The paper's 3-DOF case near steady state at 2 % noise (window 3000..3999 at 500 Hz):
    the measured channels' errors-in-variables bias made link f look bilinear (``bilinear``
    on the measured channels, ``pwl`` on the fused ones); every link is the symmetric pwl it
    is. (pwl_sim's data, for speed: on the DOP853 reference the benchmark
    ``benchmarks/bench_asymmetric.py`` measures the same, 43 -> 47 of 48 link-windows.)"""
    from pwl_identifier import load_description
    from pwl_sim import Excitation, simulate
    desc = load_description(Path(__file__).resolve().parents[1] / 'config' / 'mdof3_paper.yaml')
    sim = simulate(desc, 8.0, 500.0, {'x3': Excitation('harmonic', amplitude=40.0,
                                                       frequency=2.5)})
    w = slice(3000, 4000)
    rng = np.random.default_rng(1)
    ch = [sim.acceleration[w], sim.velocity[w], sim.displacement[w], sim.force[w]]
    ch = [c + 0.02 * np.std(c, axis=0) * rng.standard_normal(c.shape) for c in ch]
    res = compare_springs(SampleData(*ch, sim.t[w]), desc)
    assert {k: c.chosen for k, c in res.items()} == dict.fromkeys('fgh', 'pwl'), \
        [c.summary for c in res.values()]


def test_a_lone_survivor_of_reduced_candidates_is_weak_not_very_strong():
    """A knot that is not excited drops the other types' knots, so they reduce to linear: no
    rival is left, which is no evidence for linear (was 'very strong', delta BIC inf)."""
    from pwl_identifier.method.spring_choice import SpringComparison
    from pwl_identifier import SystemDescription
    from pwl_sim import Excitation, simulate
    desc = SystemDescription.from_parameters(
        {'dofs': ['x'], 'links': ['f'], 'forced': ['x'], 'x.m': 2.0, 'f.between': ['ground', 'x'],
         'f.spring': 'linear', 'f.c': 10.0, 'f.k': 2e4})
    sim = simulate(desc, 2.0, 1000.0, {'x': Excitation('harmonic', amplitude=40.0,
                                                       frequency=12.0)})
    w = slice(1000, 2000)
    small = SampleData(sim.acceleration[w], sim.velocity[w], sim.displacement[w], sim.force[w],
                       sim.t[w])
    c = compare_springs(small, desc)['f']         # a linear spring: every knot drops
    assert c.chosen == 'linear'
    assert set(c.reduced) == {'pwl', 'bilinear', 'asymmetric'}, c.summary
    assert c.strength == 'weak' and math.isnan(c.delta_bic)
    assert 'no rival' in c.summary and 'very strong' not in c.summary
    assert c.to_dict()['reduced'] == list(c.reduced)
    one = compare_springs(small, desc, candidates=('linear',))['f']
    assert one.delta_bic == math.inf and one.reduced == ()   # asked for one type only
    assert isinstance(one, SpringComparison)
