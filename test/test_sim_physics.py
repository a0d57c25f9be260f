"""Physics of pwl_sim: equation of motion on the samples, analytic linear response, energy,
step convergence, agreement of the fast integrator with plain RK4."""
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pwl_identifier.method.parameters_file import load_description, load_parameters_file
from pwl_identifier.method.system import SystemDescription
from pwl_sim import Excitation, Model, Simulator, excitation_from_parameters, simulate
from pwl_sim.integrate import RK4Integrator, rk4_reference

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'config' / 'sdof_paper.yaml'
MDOF3 = ROOT / 'config' / 'mdof3_paper.yaml'


def paper(path):
    flat = load_parameters_file(path)
    desc = load_description(flat)
    return flat, desc, excitation_from_parameters(flat, desc)


def eom_residual(desc, sim):
    """m a + sum of link forces (Eq. 1 spring + damper, sign convention of system.py) - u,
    written out link by link, independently of pwl_sim.model."""
    t = desc.truth
    res = np.array([t[f'{d}.m'] for d in desc.dofs]) * sim.acceleration
    for link in desc.links:
        a, b = link.between
        xa = 0.0 if a == 'ground' else sim.displacement[:, desc.dof_index(a)]
        xb = 0.0 if b == 'ground' else sim.displacement[:, desc.dof_index(b)]
        va = 0.0 if a == 'ground' else sim.velocity[:, desc.dof_index(a)]
        vb = 0.0 if b == 'ground' else sim.velocity[:, desc.dof_index(b)]
        d, dd = xb - xa, vb - va
        f = link.type.force(d, {k: t[f'{link.name}.{k}'] for k in link.type.parameters})
        f = f + t[f'{link.name}.c'] * dd
        if a != 'ground':
            res[:, desc.dof_index(a)] -= f
        if b != 'ground':
            res[:, desc.dof_index(b)] += f
    for j, dof in enumerate(desc.forced):
        res[:, desc.dof_index(dof)] -= sim.force[:, j]
    return res


@pytest.mark.parametrize('path', [SDOF, MDOF3], ids=['sdof', 'mdof3'])
def test_equation_of_motion_holds_on_samples(path):
    flat, desc, exc = paper(path)
    sim = simulate(desc, flat['duration'], flat['rate_hz'], exc)
    assert sim.displacement.shape == (int(flat['duration'] * flat['rate_hz']), desc.n_dofs)
    res = eom_residual(desc, sim)
    scale = np.abs(sim.force).max()
    assert np.abs(res).max() / scale < 1e-12
    # and the motion is not trivial: the PWL knots are crossed
    xs = [desc.truth[f'{lk.name}.xs'] for lk in desc.links]
    delta = sim.displacement @ desc.incidence().T
    assert np.all(np.abs(delta).max(axis=0) > xs)


def test_linear_sdof_matches_analytic_solution():
    m, c, k, A, f = 2.0, 40.0, 5000.0, 10.0, 12.0
    desc = SystemDescription.from_parameters({
        'dofs': ['x'], 'links': ['s'], 'forced': ['x'], 'x.m': m,
        's.between': ['ground', 'x'], 's.spring': 'linear', 's.c': c, 's.k': k})
    sim = simulate(desc, 2.0, 1000.0, {'x': Excitation('harmonic', amplitude=A, frequency=f)})
    t = sim.t
    w = 2 * np.pi * f
    # particular solution P sin wt + Q cos wt
    P, Q = np.linalg.solve([[k - m * w * w, -c * w], [c * w, k - m * w * w]], [A, 0.0])
    wn = np.sqrt(k / m)
    zeta = c / (2 * np.sqrt(k * m))
    wd = wn * np.sqrt(1 - zeta ** 2)
    C1 = -Q
    C2 = (zeta * wn * C1 - w * P) / wd
    e = np.exp(-zeta * wn * t)
    x = P * np.sin(w * t) + Q * np.cos(w * t) + e * (C1 * np.cos(wd * t) + C2 * np.sin(wd * t))
    v = (w * P * np.cos(w * t) - w * Q * np.sin(w * t)
         + e * ((-zeta * wn * C1 + wd * C2) * np.cos(wd * t)
                + (-zeta * wn * C2 - wd * C1) * np.sin(wd * t)))
    a = (A * np.sin(w * t) - c * v - k * x) / m
    assert np.abs(sim.displacement[:, 0] - x).max() < 1e-8 * np.abs(x).max()
    assert np.abs(sim.velocity[:, 0] - v).max() < 1e-8 * np.abs(v).max()
    assert np.abs(sim.acceleration[:, 0] - a).max() < 1e-8 * np.abs(a).max()
    # steady state after the transient (zeta wn = 10 /s: e^{-zeta wn t} < 1e-6 by t = 1.5 s)
    late = t > 1.5
    amp = np.hypot(P, Q)
    assert amp == pytest.approx(A / np.hypot(k - m * w * w, c * w), rel=1e-12)
    basis = np.column_stack([np.sin(w * t[late]), np.cos(w * t[late])])
    (Ps, Qs), *_ = np.linalg.lstsq(basis, sim.displacement[late, 0], rcond=None)
    assert np.hypot(Ps - P, Qs - Q) < 1e-6 * amp


def _free_3dof():
    flat = load_parameters_file(MDOF3)
    for link in 'fgh':
        flat[f'{link}.c'] = 0.0
    flat['forced'] = []
    return SystemDescription.from_parameters(flat)


def test_energy_is_conserved_without_damping_and_force():
    """c = 0, u = 0, released from x1 = 3 xs_f, x3 = -0.05 m (every knot is crossed).

    Stated RK4 drift bound: |E(t)/E(0) - 1| <= 1e-10 over 10 s at the default step with the
    knots located (RK4's smooth-field energy error per step is about (w h)^6 / 72 ~ 1e-19 here;
    measured 2e-13, rounding). Plain RK4 through the kinks drifts far more (measured 4e-7 at the
    same step): the located crossings must be at least 100x better.
    """
    desc = _free_3dof()
    model = Model.from_description(desc)
    drift = {}
    for locate in (True, False):
        sim = simulate(desc, 10.0, 500.0, {}, x0={'x1': 0.03, 'x3': -0.05},
                       locate_knots=locate)
        delta = sim.displacement @ desc.incidence().T
        assert np.all(np.abs(delta).max(axis=0) > [0.01, 0.02, 0.02])
        E = model.energy(sim.displacement, sim.velocity)
        drift[locate] = np.abs(E / E[0] - 1).max()
    assert drift[True] <= 1e-10
    assert drift[True] * 100 < drift[False]


def test_halving_the_step_changes_3dof_response_less_than_1e_6():
    flat, desc, exc = paper(MDOF3)
    a = simulate(desc, 10.0, 500.0, exc)                       # default substeps
    b = simulate(desc, 10.0, 500.0, exc, substeps=2 * a.substeps)
    for ch in ('displacement', 'velocity', 'acceleration'):
        x, y = getattr(a, ch), getattr(b, ch)
        assert np.abs(x - y).max() / np.abs(y).max() < 1e-6, ch


@pytest.mark.parametrize('path,duration', [(SDOF, 0.6), (MDOF3, 3.0)], ids=['sdof', 'mdof3'])
def test_fast_integrator_is_plain_rk4(path, duration):
    """The composite-map integrator does RK4's arithmetic (up to rounding). The SDOF case is
    kept short: it amplifies rounding differences tenfold every 0.2 s."""
    flat, desc, exc = paper(path)
    rate = flat['rate_hz']
    s = Simulator(desc, rate, exc, substeps=8, duration=duration)
    n = int(duration * rate)
    S = s.substeps
    u = np.column_stack([src.fine(0, 2 * S * n + 1, S) for src in s._sources])
    y0 = np.zeros(2 * desc.n_dofs)
    integ = RK4Integrator(s.model, rate, S, locate_knots=False)
    fast = integ.advance(y0, u, n)
    ref = rk4_reference(s.model, y0, u, rate, S, n)
    assert np.abs(fast - ref).max() / np.abs(ref).max() < 1e-11
    assert integ.regions_built >= 2          # the fast path did meet knot crossings


def test_fast_integrator_random_pwl_chain():
    """A 4-DOF chain with mixed linear / PWL links, forced at two DOFs, small knots."""
    rng = np.random.default_rng(5)
    params = {'dofs': ['a', 'b', 'c', 'd'], 'links': ['p', 'q', 'r', 's', 'w'],
              'forced': ['a', 'd']}
    ends = [['ground', 'a'], ['a', 'b'], ['b', 'c'], ['c', 'd'], ['a', 'c']]
    for name, e in zip(params['links'], ends):
        params[f'{name}.between'] = e
        params[f'{name}.c'] = float(rng.uniform(0.5, 5))
        if name == 's':
            params[f'{name}.spring'] = 'linear'
            params[f'{name}.k'] = float(rng.uniform(500, 3000))
        else:
            params[f'{name}.k1'] = float(rng.uniform(500, 3000))
            params[f'{name}.k2'] = float(rng.uniform(500, 3000))
            params[f'{name}.xs'] = float(rng.uniform(0.001, 0.005))
    for d in params['dofs']:
        params[f'{d}.m'] = float(rng.uniform(1, 5))
    desc = SystemDescription.from_parameters(params)
    exc = {'a': Excitation('multisine', amplitude=5.0, frequencies=[1.0, 3.0, 7.0]),
           'd': Excitation('white_noise', amplitude=8.0, f_max=40.0)}
    s = Simulator(desc, 200.0, exc, substeps=4, seed=3, duration=2.0)
    n = 400
    u = np.column_stack([src.fine(0, 8 * n + 1, 4) for src in s._sources])
    y0 = np.zeros(8)
    fast = RK4Integrator(s.model, 200.0, 4, locate_knots=False).advance(y0, u, n)
    ref = rk4_reference(s.model, y0, u, 200.0, 4, n)
    assert np.abs(fast - ref).max() / np.abs(ref).max() < 1e-11


def test_no_pwl_links_and_no_force():
    desc = SystemDescription.from_parameters({
        'dofs': ['x'], 'links': ['s'], 'x.m': 1.0, 's.between': ['ground', 'x'],
        's.spring': 'linear', 's.c': 0.0, 's.k': 4 * np.pi ** 2})      # 1 Hz
    sim = simulate(desc, 2.0, 100.0, {}, x0={'x': 0.1})
    assert sim.force.shape == (200, 0)
    # RK4 phase error ~ w T (w h)^4 / 120 = 4e-10 relative at 8 substeps
    np.testing.assert_allclose(sim.displacement[:, 0], 0.1 * np.cos(2 * np.pi * sim.t),
                               rtol=0, atol=0.1 * 2e-9)


def event_reference(desc, exc, duration, rate, rtol=1e-12):
    """An independent solution: DOP853 on each branch region's smooth field, restarted at every
    knot crossing (terminal events, steps of at most a quarter sample), evaluated at the sample
    times."""
    from scipy.integrate import solve_ivp

    from pwl_sim.excitation import ForceSource
    model = Model.from_description(desc)
    n, B = desc.n_dofs, model.B
    srcs = [ForceSource(exc[d].checked('', rate, duration), rate, 0, i)
            for i, d in enumerate(desc.forced)]
    knotted = [j for j, b in enumerate(model.breaks) if b]

    def u_full(t):
        return model.full_force(np.array([s.at_times(t) for s in srcs]))

    def make(r):
        # every link on piece r[j] of its force (the spring type's pieces)
        kr = np.array([s[p] for s, p in zip(model.slopes, r)])
        br = np.array([o[p] for o, p in zip(model.offsets, r)])

        def f(t, y):
            fl = kr * (B @ y[:n]) + br + model.c * (B @ y[n:])
            return np.concatenate([y[n:], (u_full(t) - fl @ B) / model.m])
        events, flips = [], []
        for j in knotted:
            b = model.breaks[j]
            bounds = ([(b[r[j]], 1, r[j] + 1)] if r[j] < len(b) else []) \
                + ([(b[r[j] - 1], -1, r[j] - 1)] if r[j] > 0 else [])
            for level, direction, new in bounds:
                def ev(t, y, j=j, level=level):
                    return (B @ y[:n])[j] - level
                ev.terminal, ev.direction = True, direction
                events.append(ev)
                flips.append((j, new))
        return f, events, flips

    t_eval = np.arange(int(round(duration * rate))) / rate
    out = np.zeros((t_eval.size, 2 * n))
    t0, y0 = 0.0, np.zeros(2 * n)
    d0 = B @ y0[:n]
    r = [int(np.searchsorted(b, d, 'left' if d > 0 else 'right'))
         for b, d in zip(model.breaks, d0.tolist())]
    while True:
        f, events, flips = make(r)
        # max_step: events are sign changes between steps, so a brief excursion past a knot
        # (in and out within one step) would go unseen with long steps
        sol = solve_ivp(f, (t0, t_eval[-1]), y0, method='DOP853', rtol=rtol, atol=1e-16,
                        events=events, dense_output=True, max_step=0.25 / rate)
        hit = [i for i, te in enumerate(sol.t_events) if te.size]
        t1 = sol.t[-1]
        sel = (t_eval >= t0) & (t_eval <= t1)
        if sel.any():
            out[sel] = sol.sol(t_eval[sel]).T
        if not hit or t1 >= t_eval[-1]:
            return out
        i = min(hit, key=lambda k: sol.t_events[k][0])
        l, new = flips[i]
        r = r.copy()
        r[l] = new
        t0, y0 = sol.t_events[i][0], sol.y_events[i][0]


@pytest.mark.parametrize('path,duration,bound', [(MDOF3, 10.0, 1e-9), (SDOF, 0.3, 1e-6)],
                         ids=['mdof3', 'sdof'])
def test_accuracy_against_an_event_located_reference(path, duration, bound):
    """Default settings vs DOP853 restarted at every knot (rtol 1e-12). Bounds: 25x the measured
    step-halving differences (4e-11 for the 3DOF, 9e-8 for the SDOF's first 0.3 s); plain RK4
    through the kinks must be at least 50x worse."""
    flat, desc, exc = paper(path)
    rate = flat['rate_hz']
    ref = event_reference(desc, exc, duration, rate)
    n = desc.n_dofs
    err = {}
    for locate in (True, False):
        sim = simulate(desc, duration, rate, exc, locate_knots=locate)
        err[locate] = np.abs(sim.displacement - ref[:, :n]).max() / np.abs(ref[:, :n]).max()
    assert err[True] < bound
    assert err[True] * 50 < err[False]


def test_located_rk4_converges_at_fourth_order():
    flat, desc, exc = paper(MDOF3)
    x = {S: simulate(desc, 10.0, 500.0, exc, substeps=S).displacement for S in (1, 2, 4)}
    d1 = np.abs(x[1] - x[2]).max()
    d2 = np.abs(x[2] - x[4]).max()
    assert d1 / d2 > 10          # 2^4 = 16 for fourth order; plain RK4 at the kinks gives ~3-5


@settings(max_examples=6, deadline=None)
@given(st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_located_rk4_converges_on_random_chains(n_dofs, seed):
    """Random chains (ground - x1 - ... - xn, an extra link to ground), random PWL springs with
    knots well inside the motion, a harmonic force at the last DOF, a sample rate 40x the
    highest natural frequency: against the event-restarted reference, the default integrator is
    accurate and fourth order (16x smaller error at half the step; plain RK4 through the kinks
    gets about 2-4x)."""
    rng = np.random.default_rng(seed)
    dofs = [f'x{i + 1}' for i in range(n_dofs)]
    params = {'dofs': dofs, 'links': [], 'forced': [dofs[-1]]}
    ends = [['ground', dofs[0]]] + [[dofs[i], dofs[i + 1]] for i in range(n_dofs - 1)]
    if n_dofs > 1:
        ends.append(['ground', dofs[-1]])
    for i, e in enumerate(ends):
        name = f'l{i}'
        params['links'].append(name)
        params[f'{name}.between'] = e
        params[f'{name}.c'] = float(rng.uniform(0.0, 3.0))
        params[f'{name}.k1'] = float(rng.uniform(200, 4000))
        params[f'{name}.k2'] = float(rng.uniform(200, 4000))
        params[f'{name}.xs'] = float(rng.uniform(0.002, 0.02))
    for d in dofs:
        params[f'{d}.m'] = float(rng.uniform(0.5, 5.0))
    desc = SystemDescription.from_parameters(params)
    wmax = Model.from_description(desc).max_natural_frequency()
    f = float(rng.uniform(0.3, 1.2)) * wmax / (2 * np.pi)
    rate = float(np.ceil(40 * wmax / (2 * np.pi)))
    amp = float(rng.uniform(1, 4)) * max(params[f'l{i}.k1'] * params[f'l{i}.xs']
                                         for i in range(len(ends)))
    exc = {dofs[-1]: Excitation('harmonic', amplitude=amp, frequency=f)}
    duration = max(min(20 / f, 1.5), 200 / rate)
    ref = event_reference(desc, exc, duration, rate)[:, :n_dofs]
    scale = np.abs(ref).max()
    err = {S: np.abs(simulate(desc, duration, rate, exc, substeps=S).displacement - ref).max()
           / scale for S in (8, 16)}
    assert err[8] < 1e-5
    assert err[16] < max(err[8] / 8, 1e-11)
