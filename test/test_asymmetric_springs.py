"""The bilinear and asymmetric spring types in the registry: the system description, pwl_sim
(against the independent DOP853 reference with located hinge crossings; fourth order, a knot
at zero included) and identify() (closed form and the exact-basis refinement)."""
import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from pwl_identifier import DescriptionError, SampleData, SystemDescription, identify
from pwl_identifier.method.asymmetric import hinge_form
from pwl_identifier.method.springs import spring_kinds, spring_type
from pwl_sim import Excitation, simulate

from asymmetric_cases import CHAIN, SDOF, chain_run, chain_window, sdof_window
from reference_sim import simulate_hinged


def _sdof_desc(kind, p, m=2.0, c=10.0):
    params = {'dofs': ['x'], 'links': ['f'], 'forced': ['x'], 'x.m': m,
              'f.between': ['ground', 'x'], 'f.spring': kind, 'f.c': c}
    params.update({f'f.{k}': v for k, v in p.items()})
    return SystemDescription.from_parameters(params)


def test_types_are_registered_and_validated():
    assert {'bilinear', 'asymmetric'} <= set(spring_kinds())
    desc = _sdof_desc('asymmetric', SDOF['asymmetric_gap'][1])
    assert desc.parameter_names() == ['x.m', 'f.c', 'f.k1', 'f.k2_neg', 'f.k2_pos',
                                      'f.xs_neg', 'f.xs_pos']
    with pytest.raises(DescriptionError):
        _sdof_desc('bilinear', dict(k1=-1.0, k2=2e5, xs=1e-3))
    with pytest.raises(DescriptionError):
        _sdof_desc('bilinear', dict(k1=2e4, k2=2e5)).require_truth()      # no knot


@pytest.mark.parametrize('kind,p', [
    ('bilinear', dict(k1=2e4, k2=2e5, xs=5e-4)), ('bilinear', dict(k1=2e5, k2=2e4, xs=-3e-4)),
    ('bilinear', dict(k1=2e4, k2=3e4, xs=0.0)),
    ('asymmetric', dict(k1=2e4, k2_neg=1e5, k2_pos=2e5, xs_neg=-8e-4, xs_pos=5e-4))])
def test_pieces_are_the_force(kind, p):
    t = spring_type(kind)
    breaks, slopes, offsets = t.pieces(p)
    x = np.linspace(-5e-3, 5e-3, 1001)
    j = np.searchsorted(breaks, x)
    np.testing.assert_allclose(np.take(slopes, j) * x + np.take(offsets, j), t.force(x, p),
                               rtol=1e-12, atol=1e-12)
    assert t.force(0.0, p) == 0.0


@pytest.mark.parametrize('name', ['one_sided_stop', 'cracked_beam', 'asymmetric_gap'])
def test_pwl_sim_against_the_reference_and_fourth_order(name):
    kind, p, amp, freq, _ = SDOF[name]
    desc = _sdof_desc(kind, p)
    exc = {'x': Excitation('harmonic', amplitude=amp, frequency=freq)}
    _, X, _, _, _ = simulate_hinged(desc, {'f': hinge_form(kind, p)}, 2.0, 1000.0,
                                    {'x': lambda t: amp * np.sin(2 * np.pi * freq * t)})
    x = {S: simulate(desc, 2.0, 1000.0, exc, substeps=S).displacement for S in (1, 2, 4, 8)}
    scale = np.abs(X).max()
    err = {S: np.abs(x[S] - X).max() / scale for S in x}
    assert err[8] < 1e-6
    # fourth order: 16x per halving (a break at zero, the cracked beam, gave ~3.6 before the
    # integrator gave bounds at zero a length scale)
    assert err[1] / err[2] > 10 and err[2] / err[4] > 10


def _chain_desc(with_truth=True):
    params = {'dofs': ['x1', 'x2', 'x3'], 'links': ['f', 'g', 'h'], 'forced': ['x3']}
    if with_truth:
        params.update({'x1.m': 1.0, 'x2.m': 1.5, 'x3.m': 2.0})
    for (name, (kind, p)), ends, c in zip(CHAIN.items(), (['ground', 'x1'], ['x1', 'x2'],
                                                          ['x2', 'x3']), (6.0, 4.0, 3.0)):
        params.update({f'{name}.between': ends, f'{name}.spring': kind})
        if with_truth:
            params[f'{name}.c'] = c
            params.update({f'{name}.{k}': v for k, v in p.items()})
    return SystemDescription.from_parameters(params)


def test_pwl_sim_chain_mixing_types_against_the_reference():
    _, (t, X, V, A, U) = chain_run()
    # the reference's multisine (asymmetric_cases.chain_run) as pwl_sim's excitation
    f = np.arange(3.0, 40.0, 1.0)
    phases = np.random.default_rng(3).uniform(0, 2 * np.pi, f.shape[0])
    exc = {'x3': Excitation('multisine', amplitude=30.0 * np.sqrt(2.0 / f.shape[0]),
                            frequencies=f.tolist(), phases=phases.tolist())}
    err = {}
    for S in (8, 16):
        sim = simulate(_chain_desc(), 4.0, 1000.0, exc, substeps=S)
        np.testing.assert_allclose(sim.force[:, 0], U[:, 0], rtol=0, atol=1e-9)
        err[S] = np.abs(sim.displacement - X).max() / np.abs(X).max()
    # (measured: 4.1e-6 at 8 substeps, the stiff chain's step error; 2.7e-7 at 16)
    assert err[8] < 1e-5 and err[16] < 1e-6 and err[8] / err[16] > 10


@pytest.mark.parametrize('name', ['one_sided_stop', 'cracked_beam', 'asymmetric_gap',
                                  'symmetric'])
def test_identify_through_the_registry_on_reference_data(name):
    kind, p, _, _, _ = SDOF[name]
    desc = _sdof_desc(kind, p)
    _, data = sdof_window(name)
    r = identify(data, desc, order=9, polish=False)
    assert r.ok, r.status
    est = r.to_dict()
    for k, v in p.items():
        assert abs(est[f'f.{k}'] - v) <= 0.03 * (abs(v) if v else 1e-3), (k, est)
    r = identify(data, desc, order=9, polish=True)
    pol = r.polish.parameters
    for k, v in p.items():
        assert abs(pol[f'f.{k}'] - v) <= 1e-6 * (abs(v) if v else 1e-3), (k, pol)
    assert pol['x.m'] == pytest.approx(2.0, rel=1e-6) and not r.polish.dropped


def test_identify_chain_mixing_types_refined():
    _, data = chain_window()
    r = identify(data, _chain_desc(with_truth=False), order=9, polish=True)
    pol = r.polish.parameters
    for name, (_, p) in CHAIN.items():
        for k, v in p.items():
            assert pol[f'{name}.{k}'] == pytest.approx(v, rel=1e-6), (name, k)


def test_partially_excited_asymmetric_link_reports_which_knot():
    _, data = sdof_window('one_sided_stop')
    truth = dict(k1=2e4, k2_neg=2e5, k2_pos=2e5, xs_neg=-5e-3, xs_pos=5e-4)
    desc = _sdof_desc('asymmetric', truth)
    r = identify(SampleData(data.acceleration, data.velocity, data.displacement, data.force),
                 desc, order=9, polish=True)
    pol = r.polish.parameters
    assert 'negative knot not' in r.polish.dropped['f']
    assert pol['f.xs_pos'] == pytest.approx(5e-4, rel=1e-6)
    assert pol['f.k2_pos'] == pytest.approx(2e5, rel=1e-6)
    assert np.isnan(r.polish.std_errors['f.xs_neg'])


@settings(max_examples=5, deadline=None)
@given(st.sampled_from(['bilinear', 'asymmetric']), st.integers(0, 2**32 - 1))
@example('asymmetric', 383)     # stiff and chaotic: k2/k1 = 60, impacts
def test_located_rk4_converges_on_random_asymmetric_springs(kind, seed):
    """Random SDOF bilinear / asymmetric springs (knots of either sign inside the motion), a
    harmonic force, a sample rate 40x the stiffest piece's natural frequency: against the
    DOP853 reference (quarter-sample steps: a brief excursion past a hinge within one step
    was missed with whole-sample steps) the default integrator is fourth order (16x smaller
    error at half the step) and within 0.1 % of the motion. Over 120 random cases
    (seeds 0..59 of each kind) the default's error was at most 6.7e-6 of the
    motion; hypothesis found one (seed 383: k2/k1 = 60, impacts, chaotic over the four
    periods) at 3.3e-4, converging at fourth order all the same (4.7e-3, 3.3e-4, 2.2e-5,
    1.5e-6 at 4, 8, 16, 32 substeps): the step error grows with the chaos, the order does
    not change."""
    rng = np.random.default_rng(seed)
    k1 = float(rng.uniform(5e3, 5e4))
    if kind == 'bilinear':
        p = dict(k1=k1, k2=float(rng.uniform(5e3, 5e5)), xs=float(rng.uniform(-5e-4, 5e-4)))
    else:
        p = dict(k1=k1, k2_neg=float(rng.uniform(5e3, 5e5)), k2_pos=float(rng.uniform(5e3, 5e5)),
                 xs_neg=float(rng.uniform(-8e-4, -1e-4)), xs_pos=float(rng.uniform(1e-4, 8e-4)))
    desc = _sdof_desc(kind, p)
    amp = float(rng.uniform(1.5, 4.0)) * k1 * 1e-3
    freq = float(rng.uniform(0.5, 1.2)) * np.sqrt(k1 / 2.0) / (2 * np.pi)
    # a sample rate 40x the stiffest piece's natural frequency (as for the pwl chains)
    rate = float(np.ceil(40 * np.sqrt(max(v for k, v in p.items() if k.startswith('k')) / 2.0)
                         / (2 * np.pi)))
    exc = {'x': Excitation('harmonic', amplitude=amp, frequency=freq)}
    # a few forcing periods: impacts with k2 / k1 up to 100 make the motion chaotic, and over
    # a second the step error grows by orders of magnitude (fourth order still)
    duration = 4.0 / freq
    _, X, _, _, _ = simulate_hinged(desc, {'f': hinge_form(kind, p)}, duration, rate,
                                    {'x': lambda t: amp * np.sin(2 * np.pi * freq * t)})
    scale = np.abs(X).max()
    err = {S: np.abs(simulate(desc, duration, rate, exc, substeps=S).displacement - X).max()
           / scale for S in (4, 8)}
    assert err[8] < 1e-3
    assert err[8] < max(err[4] / 8, 1e-11)


@pytest.mark.parametrize('name', ['one_sided_stop', 'asymmetric_gap'])
def test_noise_aware_estimate_of_the_new_types_at_5_percent(name):
    """The noise-aware path (fused channels, IV fit) with knots of either sign: it crashed on
    the asymmetric gap (its negative knot clamped positive: a singular IV system)."""
    kind, p, *_ = SDOF[name]
    desc = _sdof_desc(kind, p)
    _, data = sdof_window(name, noise=0.05, seed=0)
    r = identify(data, desc, order=9, polish=True)
    assert r.extra['noise']['applied']
    pol = r.polish.parameters
    for k, v in p.items():
        assert pol[f'f.{k}'] == pytest.approx(v, rel=0.06), k


def test_reference_takes_the_springs_it_is_not_given_from_the_description():
    """``simulate_hinged`` for links outside ``springs`` (their hinge form from the
    description's truth; that branch asked a ``Link.is_pwl`` that no longer exists) is the
    knot-located reference of the same system."""
    from reference_sim import CONFIG, simulate_located
    from pwl_identifier import load_description
    desc = load_description(CONFIG / 'sdof_paper.yaml')
    force = {'x': lambda t: 600.0 * np.sin(120 * np.pi * np.asarray(t))}
    _, X, V, _, _ = simulate_hinged(desc, {}, 0.3, 1000.0, force)
    _, X0, V0, _, _ = simulate_located(desc, 0.3, 1000.0, force)
    assert np.abs(X - X0).max() <= 1e-9 * np.abs(X0).max()
    assert np.abs(V - V0).max() <= 1e-9 * np.abs(V0).max()
