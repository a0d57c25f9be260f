"""The spring-type registry (pwl_identifier.method.springs): a spring type defined here, in the
test, is simulated by pwl_sim and identified by the estimators with no change outside its class.

``GapSpring`` is a spring with a clearance (backlash): no force inside ``|delta| <= gap``,
stiffness ``k`` beyond, ``f = k (delta - clip(delta, -gap, gap))``. Its exact basis has a single,
knot-dependent column (the PWL spring's has two, one knot-independent), its parameter names
differ (``k``, ``gap``), and its Step 2 maps the closed form's ``(xs, k2)`` to ``(gap, k)``.
"""
import math

import numpy as np
import pytest

from pwl_identifier import SampleData, identify, load_description
from pwl_identifier.method.extraction import LinkStatus, PwlExtraction, extract_pwl
from pwl_identifier.method.legendre import legendre_odd_basis
from pwl_identifier.method.pwl import clip_knot
from pwl_identifier.method.springs import (SpringType, piecewise_affine_energy, register,
                                           spring_kinds, spring_type, unregister)
from pwl_identifier.method.system import DescriptionError
from pwl_sim.excitation import excitation_from_parameters
from pwl_sim.model import Model
from pwl_sim.simulation import simulate
from reference_sim import simulate_located


class GapSpring(SpringType):
    """A spring with a clearance: ``f = k (delta - clip(delta, -gap, gap))`` (test only)."""

    kind = 'gap_test'
    summary = 'spring with a clearance: no force inside |delta| <= gap, stiffness k beyond'
    parameters = ('k', 'gap')
    units = {'k': 'N/m', 'gap': 'm'}
    nonnegative = ('k',)
    positive = ('gap',)
    knots = ('gap',)
    reduced = 'linear'
    knot_columns = (0,)
    roles = {'k': 'stiffness', 'gap': 'knot'}
    sides = {'beyond': ('k', 'gap'), 'inside': ('gap',)}

    def force(self, delta, p):
        delta = np.asarray(delta, float)
        return p['k'] * (delta - clip_knot(delta, p['gap']))

    # Step 1: the odd Legendre series of the paper; Step 2: its closed form, k1 = 0
    def dpe_terms(self, order):
        return tuple(f'a{k}' for k in range(1, order + 1, 2))

    def dpe_columns(self, delta, xd, order, out):
        out[:] = legendre_odd_basis(delta / xd, order)

    def step2(self, beta, se, cov, xd, abs_delta, *, z, rtol, min_beyond):
        ex = extract_pwl(beta[0], beta[1], beta[2], xd, se_a3=se[1], z=z, rtol=rtol)
        if ex.ok and np.count_nonzero(abs_delta > ex.xs) < max(3, min_beyond * abs_delta.size):
            ex = PwlExtraction(None, ex.k, ex.k, LinkStatus.KNOT_NOT_EXCITED, ex.k, t_a3=ex.t_a3)
        return dict(coefficients=np.array(beta), coefficient_std_errors=np.array(se),
                    extraction=ex, k_se=se[0] / xd)

    def values(self, est):
        ex = est.extraction
        return {'k': ex.k2, 'gap': ex.xs} if ex.ok else {'k': est.k}

    def std_errors(self, est):
        return {'k': math.nan, 'gap': math.nan} if est.extraction.ok else {'k': est.k_se}

    def closed_form_knots(self, est):
        return (est.extraction.xs,) if est.extraction.ok else None

    def drop_knots(self, est, status):
        est.extraction = PwlExtraction(None, est.k, est.k, status, est.k)

    # exact basis: theta = (k,), one knot-dependent column
    def exact_terms(self):
        return ('k',)

    def exact_fixed_columns(self, delta, out):
        pass

    def exact_knot_columns(self, delta, knots, out):
        out[:, 0] = delta - clip_knot(delta, knots[0])

    def knot_derivatives(self, delta, abs_delta, knots, theta):
        return [-theta[0] * np.sign(delta) * (abs_delta > knots[0])]

    def exact_values(self, theta, knots):
        return {'k': float(theta[0]), 'gap': float(knots[0])}

    def exact_jacobian(self, theta, knots):
        return {'k': [1.0, 0.0], 'gap': [0.0, 1.0]}

    def exact_start(self, values):
        return (values['k'],), (values['gap'],)

    def knot_change(self, theta):
        return 0, abs(float(theta[0]))

    def pieces(self, p):
        k, g = p['k'], p['gap']
        return [-g, g], [k, 0.0, k], [k * g, 0.0, -k * g]


TRUTH = {'m': 25.0, 'c': 15.0, 'k': 1.5e6, 'gap': 4e-4}


@pytest.fixture
def gap_type():
    register(GapSpring)
    try:
        yield spring_type('gap_test')
    finally:
        unregister('gap_test')


def _params():
    return {'dofs': ['x'], 'links': ['f'], 'forced': ['x'], 'x': {'m': TRUTH['m']},
            'f': {'between': ['ground', 'x'], 'spring': 'gap_test', 'c': TRUTH['c'],
                  'k': TRUTH['k'], 'gap': TRUTH['gap']},
            'excitation': {'x': {'type': 'harmonic', 'amplitude': 600.0, 'frequency': 60.0}}}


def test_registry_lists_and_refuses(gap_type):
    assert spring_kinds()[:2] == ('pwl', 'linear') and 'gap_test' in spring_kinds()
    with pytest.raises(ValueError, match='registered already'):
        register(GapSpring)
    with pytest.raises(ValueError, match='built-in'):
        unregister('pwl')
    desc = load_description(_params())
    assert desc.parameter_names() == ['x.m', 'f.c', 'f.k', 'f.gap']
    assert [desc.unit(n) for n in desc.parameter_names()] == ['kg', 'N s/m', 'N/m', 'm']
    pwl = load_description({'dofs': ['x'], 'links': ['f'], 'forced': ['x'],
                            'f': {'between': ['ground', 'x']}})
    assert (pwl.unit('f.xs'), pwl.unit('f.k'), pwl.unit('f.k1')) == ('m', 'N/m', 'N/m')
    bad = _params()
    bad['f']['gap'] = -1e-4
    with pytest.raises(DescriptionError, match="'f.gap' must be positive"):
        load_description(bad)
    bad = _params()
    bad['f']['xs'] = 1e-4
    with pytest.raises(DescriptionError, match="'f.xs' given for a gap_test link"):
        load_description(bad)


def test_unregistered_kind_is_a_description_error():
    with pytest.raises(DescriptionError, match="must be one of"):
        load_description(_params())


def test_pieces_are_the_force_and_the_energy_its_integral(gap_type):
    p = {'k': TRUTH['k'], 'gap': TRUTH['gap']}
    d = np.linspace(-1e-3, 1e-3, 2001)
    breaks, slopes, offsets = gap_type.pieces(p)
    piece = np.searchsorted(breaks, d)
    np.testing.assert_allclose(np.take(slopes, piece) * d + np.take(offsets, piece),
                               gap_type.force(d, p), rtol=0, atol=1e-9)
    e = piecewise_affine_energy(d, breaks, slopes, offsets)
    np.testing.assert_allclose(np.gradient(e, d)[1:-1], gap_type.force(d, p)[1:-1],
                               rtol=0, atol=2.0)       # N; the kinks smear one grid step


def test_simulated_by_pwl_sim_against_an_independent_reference(gap_type):
    flat = _params()
    desc = load_description(flat)
    exc = excitation_from_parameters(flat, desc)
    # kept short: the motion through the gap amplifies any difference (1e-8 at 0.02 s grows
    # to 1e-5 at 0.5 s and to the size of the motion by 1 s, in both integrators)
    sim = simulate(desc, duration=0.25, rate_hz=1000.0, excitation=exc)
    t, X, V, A, U = simulate_located(desc, 0.25, 1000.0,
                                     {'x': lambda t: 600.0 * np.sin(2 * np.pi * 60.0 * t)})
    assert np.abs(sim.displacement).max() > 1.2 * TRUTH['gap']       # the gap is crossed
    err = np.abs(sim.displacement - X).max() / np.abs(X).max()
    assert err < 1e-6, err
    model = Model.from_description(desc)
    assert model.breaks == ((-TRUTH['gap'], TRUTH['gap']),)
    np.testing.assert_allclose(model.residual(sim.displacement, sim.velocity,
                                              sim.acceleration, sim.force), 0.0,
                               atol=1e-9 * 600.0)


@pytest.mark.parametrize('estimator', ['exact', 'two_step'])
def test_identified_noise_free(gap_type, estimator):
    flat = _params()
    desc = load_description(flat)
    sim = simulate(desc, duration=2.0, rate_hz=1000.0,
                   excitation=excitation_from_parameters(flat, desc))
    w = slice(1000, 2000)
    data = SampleData(sim.acceleration[w], sim.velocity[w], sim.displacement[w],
                      sim.force[w], sim.t[w])
    res = identify(data, desc, order=9, estimator=estimator, noise='off')
    assert res.links['f'].status is LinkStatus.OK
    p = res.parameters()
    assert set(p) == {'x.m', 'f.c', 'f.k', 'f.gap'}
    truth = {'x.m': TRUTH['m'], 'f.c': TRUTH['c'], 'f.k': TRUTH['k'], 'f.gap': TRUTH['gap']}
    tol = {'exact': 1e-6, 'two_step': 0.05}[estimator]
    for name, value in truth.items():
        if estimator == 'two_step' and name == 'f.c':
            continue                                  # the series' damping is biased
        assert abs(p[name] / value - 1) < tol, (name, p[name], value)
    if estimator == 'exact':
        se = res.best_std_errors()
        assert all(math.isfinite(se[n]) for n in truth)
        assert res.polish.knots == {0: p['f.gap']}


class AsymmetricGapSpring(GapSpring):
    """A clearance with two knots: ``f = k (delta - clip(delta, -gn, gp))`` (test only): the
    estimators' knot vector with two knots on one link. Step 2 is the symmetric closed form
    (both knots start at its ``xs``); the exact-basis estimate refines each knot."""

    kind = 'asym_gap_test'
    parameters = ('k', 'gn', 'gp')
    units = {'k': 'N/m', 'gn': 'm', 'gp': 'm'}
    positive = ('gn', 'gp')
    knots = ('gn', 'gp')
    roles = {'k': 'stiffness', 'gn': 'knot', 'gp': 'knot'}
    sides = {'beyond': ('k', 'gn', 'gp'), 'inside': ('gn', 'gp')}

    def force(self, delta, p):
        delta = np.asarray(delta, float)
        return p['k'] * (delta - np.minimum(np.maximum(delta, -p['gn']), p['gp']))

    def values(self, est):
        ex = est.extraction
        return {'k': ex.k2, 'gn': ex.xs, 'gp': ex.xs} if ex.ok else {'k': est.k}

    def std_errors(self, est):
        return dict.fromkeys(self.parameters, math.nan) if est.extraction.ok \
            else {'k': est.k_se}

    def closed_form_knots(self, est):
        return (est.extraction.xs,) * 2 if est.extraction.ok else None

    def exact_knot_columns(self, delta, knots, out):
        out[:, 0] = delta - np.minimum(np.maximum(delta, -knots[0]), knots[1])

    def knot_derivatives(self, delta, abs_delta, knots, theta):
        return [theta[0] * (delta < -knots[0]), -theta[0] * (delta > knots[1])]

    def beyond(self, delta, abs_delta, knots):
        return (delta < -knots[0]) | (delta > knots[1])

    def exact_values(self, theta, knots):
        return {'k': float(theta[0]), 'gn': float(knots[0]), 'gp': float(knots[1])}

    def exact_jacobian(self, theta, knots):
        return {'k': [1.0, 0.0, 0.0], 'gn': [0.0, 1.0, 0.0], 'gp': [0.0, 0.0, 1.0]}

    def exact_start(self, values):
        return (values['k'],), (values['gn'], values['gp'])

    def pieces(self, p):
        k, gn, gp = p['k'], p['gn'], p['gp']
        return [-gn, gp], [k, 0.0, k], [k * gn, 0.0, -k * gp]


def test_two_knots_on_one_link_simulated_and_identified():
    register(AsymmetricGapSpring)
    try:
        flat = _params()
        flat['f'] = {'between': ['ground', 'x'], 'spring': 'asym_gap_test', 'c': TRUTH['c'],
                     'k': TRUTH['k'], 'gn': 3e-4, 'gp': 5e-4}
        desc = load_description(flat)
        exc = excitation_from_parameters(flat, desc)
        # (this motion amplifies differences faster than the symmetric gap's: 0.1 s)
        sim = simulate(desc, duration=0.1, rate_hz=1000.0, excitation=exc)
        t, X, V, A, U = simulate_located(
            desc, 0.1, 1000.0, {'x': lambda t: 600.0 * np.sin(2 * np.pi * 60.0 * t)})
        assert X.min() < -1.2 * 3e-4 and X.max() > 1.2 * 5e-4      # both knots crossed
        assert np.abs(sim.displacement - X).max() / np.abs(X).max() < 1e-6
        sim = simulate(desc, duration=2.0, rate_hz=1000.0, excitation=exc)
        w = slice(1000, 2000)
        data = SampleData(sim.acceleration[w], sim.velocity[w], sim.displacement[w],
                          sim.force[w], sim.t[w])
        res = identify(data, desc, order=9, estimator='exact', noise='off', verdict=True)
        p = res.parameters()
        truth = {'x.m': TRUTH['m'], 'f.c': TRUTH['c'], 'f.k': TRUTH['k'], 'f.gn': 3e-4,
                 'f.gp': 5e-4}
        assert set(p) == set(truth), p
        for name, value in truth.items():
            assert abs(p[name] / value - 1) < 1e-6, (name, p[name], value)
        assert res.polish.knots == {0: (p['f.gn'], p['f.gp'])}
        se = res.best_std_errors()
        assert all(math.isfinite(se[n]) for n in truth)
    finally:
        unregister('asym_gap_test')
