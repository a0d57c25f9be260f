"""The exact-basis estimate and its verdict on independent data (a subset of
benchmarks/bench_accuracy.py, shortened), and its rules (issue 8). Noise-free data: the
noise-aware path is off (``noise='off'``), as in the benchmark."""
import dataclasses
import math

import numpy as np
import pytest

from pwl_identifier import identify
from pwl_identifier.method.adequacy import NOT_IDENTIFIED, OK, WARN
from pwl_identifier.method.dpe import Problem
from pwl_identifier.method.knot_search import knot_profile
from pwl_identifier.method.polish import polish_knots
from pwl_identifier.method.exact import ExactDesign
from reference_cases import case_windows, cases, sdof

CASES = {c.name: c for c in cases()}


def short(name, duration=3.0):
    c = CASES[name]
    return dataclasses.replace(c, duration=max(duration, c.skip + c.window / c.rate_hz))


def scale_of(desc, name):
    tr = desc.truth
    obj, kind = name.rsplit('.', 1)
    if kind in ('k1', 'k2'):
        return max(abs(tr[f'{obj}.k1']), abs(tr[f'{obj}.k2']))
    return abs(tr[name])


@pytest.mark.parametrize('name', [
    'SDOF knot at 0.1 xd',                 # the closed form gives up: seeded by the search
    'SDOF saturation k2 = 0, harmonic',    # closed form in a wrong basin (steady state)
    'SDOF dead zone k1 = 0, multisine',
    'SDOF k2/k1 = 16, multisine',
    '2-DOF chain k2/k1 = 16, multisine',
])
def test_exact_estimate_recovers_the_truth_and_its_errors_cover_the_error(name):
    case = short(name, 3.0 if 'chain' not in name else 4.0)
    zs = []
    for data in case_windows(case):
        res = identify(data, case.desc, scheme=case.scheme, estimator='exact',
                       verdict=True, noise='off')
        p, se = res.parameters(), res.best_std_errors()
        assert res.estimator == 'exact'
        assert set(p) == set(case.desc.truth), p.keys()
        for k, v in p.items():
            err = abs(v - case.desc.truth[k]) / scale_of(case.desc, k)
            assert err < 1e-6, (k, v, case.desc.truth[k])
            assert res.verdict.of(k)[0] == OK, (k, res.verdict.of(k))
            zs.append(abs(v - case.desc.truth[k]) / se[k])
        # the closed form stays available beside it
        assert res.to_dict() != p
    assert np.mean(np.array(zs) <= 3) >= 0.9


def test_settling_3dof_window_exact_trusted_closed_form_flagged():
    """The paper's 3-DOF case as it settles (its last window): the closed form is tens of %
    off and must not be ok; the exact-basis estimate is exact and ok."""
    case = CASES['paper 3-DOF (Sec. 5.2)']
    data = case_windows(case)[-1]
    tr = case.desc.truth
    two = identify(data, case.desc, scheme='sequential', estimator='two_step',
                   verdict=True, noise='off')
    assert max(abs(two.parameters()[f'{d}.m'] / tr[f'{d}.m'] - 1) for d in case.desc.dofs) > 0.2
    for k, v in two.parameters().items():
        if not k.endswith('.c') and abs(v / tr[k] - 1) > 0.1:
            assert two.verdict.of(k)[0] != OK, (k, v)
    ex = identify(data, case.desc, scheme='sequential', estimator='exact',
                  verdict=True, noise='off')
    for k, v in ex.parameters().items():
        assert v == pytest.approx(tr[k], rel=1e-6), k
        assert ex.verdict.of(k) == (OK, ''), (k, ex.verdict.of(k))


def test_linear_spring_described_as_pwl_reports_k_and_says_why():
    case = short('SDOF linear spring as pwl')
    for data in case_windows(case):
        res = identify(data, case.desc, estimator='exact', verdict=True, noise='off')
        p = res.parameters()
        assert set(p) == {'x.m', 'f.c', 'f.k'}
        assert p['f.k'] == pytest.approx(case.desc.truth['f.k1'], rel=1e-9)
        assert res.verdict.of('f.k')[0] == OK
        level, why = res.verdict.of('f.xs')
        assert level == NOT_IDENTIFIED and 'knot' in why


def test_excitation_rule_applies_to_the_refined_knot():
    """A refined knot needs samples beyond it (issue 8: the polish once kept a knot that one
    sample supported): with min_beyond = 0.6 no knot of this window passes."""
    case = short('SDOF k2/k1 = 16, harmonic')
    data = case_windows(case)[0]
    start = identify(data, case.desc, estimator='two_step',
                     verdict=True, noise='off', min_beyond=0.0)
    assert start.status['f'].ok
    prob = Problem(data, case.desc)
    pol = polish_knots(prob, start, min_beyond=0.6)
    assert 'f.xs' not in pol.parameters and 'f.k' in pol.parameters
    assert pol.dropped['f'].startswith('knot not') and 'refined knot' in pol.dropped['f']
    res = identify(data, case.desc, estimator='exact', verdict=True, noise='off', min_beyond=0.6)
    assert res.verdict.of('f.k2')[0] == NOT_IDENTIFIED


def test_knot_profile_equals_the_fits_it_replaces():
    case = short('SDOF k2/k1 = 16, multisine')
    data = case_windows(case)[0]
    prob = Problem(data, case.desc)
    cand = np.array([1e-4, 3e-4, 4e-4, 6e-4])
    rss = knot_profile(prob, {}, 0, cand)
    design = ExactDesign(prob, [0])
    direct = [design.fit({0: float(x)}).rss for x in cand]
    np.testing.assert_allclose(rss, direct, rtol=1e-6, atol=1e-9 * max(direct))


def test_noise_free_standard_error_has_a_rounding_floor():
    """Noise-free, the exact model's residual is rounding: the standard errors are the
    rounding floor (tiny, positive, and they cover the error)."""
    case = short('SDOF k2/k1 = 16, multisine')
    res = identify(case_windows(case)[0], case.desc, estimator='exact', noise='off')
    for k, s in res.best_std_errors().items():
        v = res.parameters()[k]
        assert 0 < s < 1e-9 * scale_of(case.desc, k), (k, s)
        assert abs(v - case.desc.truth[k]) <= 3 * s, k


def test_near_steady_state_closed_form_is_not_ok():
    """Harmonic steady state with the knot near the top (0.95 xd): acceleration and
    displacement nearly collinear; the closed form is far off and says so."""
    case = short('SDOF knot at 0.95 xd')
    data = case_windows(case)[-1]
    res = identify(data, case.desc, estimator='two_step', verdict=True, noise='off')
    tr = case.desc.truth
    for k, v in res.parameters().items():
        if not k.endswith('.c') and abs(v - tr[k]) / scale_of(case.desc, k) > 0.1:
            assert res.verdict.of(k)[0] in (WARN, NOT_IDENTIFIED), (k, res.verdict.of(k))
    assert any('steady state' in res.verdict.of(k)[1] for k in res.parameters())


def test_verdict_takes_findings_of_other_checks():
    case = short('SDOF k2/k1 = 16, multisine')
    res = identify(case_windows(case)[0], case.desc, estimator='exact', verdict=True, noise='off')
    assert res.verdict.trusted(res.parameters())
    res.verdict.add(WARN, 'data quality: MSE jump')
    assert not res.verdict.trusted(res.parameters())
    assert res.verdict.of('x.m') == (WARN, 'data quality: MSE jump')
    with pytest.raises(ValueError):
        res.verdict.add('fine', 'no such level')


def test_reference_integration_with_located_knots_satisfies_the_model():
    c = sdof('x', 330e3, 660e3, 4e-4, ('harmonic', 400.0, 12.0), duration=1.5, skip=0.0)
    (data,) = case_windows(dataclasses.replace(c, hop=1000))[:1]
    res = identify(data, c.desc, estimator='exact', verdict=True, noise='off')
    assert res.polish.mse_percent < 1e-20
    assert math.isfinite(res.polish.condition_number)


def test_a_seed_beyond_every_sample_does_not_fail_the_window():
    """A closed-form knot that (nearly) no sample passes makes the exact design rank
    deficient; the refinement must go on without it, never fail where the closed form did not
    (it once raised 'rank deficient: f.k2, f.dk' on ~1 % of the windows of an hour-long 3-DOF
    recording)."""
    from pwl_identifier import PwlExtraction
    case = short('SDOF k2/k1 = 16, multisine')
    data = case_windows(case)[0]
    start = identify(data, case.desc, estimator='two_step', verdict=True, noise='off')
    prob = Problem(data, case.desc)
    ex = start.links['f'].extraction
    xd = float(prob.xd[0])
    start.links['f'].extraction = PwlExtraction(xd * (1 - 1e-13), ex.k1, ex.k2, ex.status, ex.k,
                                                ex.eta_s, ex.r1, ex.r2, ex.t_a3)
    pol = polish_knots(prob, start)
    for k, v in pol.parameters.items():
        assert v == pytest.approx(case.desc.truth[k], rel=1e-6, abs=1e-9), k
