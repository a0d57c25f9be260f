"""Reference cases of the asymmetric spring types (data from the independent DOP853 reference
with every hinge crossing located, ``reference_sim.simulate_hinged``)."""
from functools import lru_cache

import numpy as np

from pwl_identifier import Link, SampleData, SystemDescription
from pwl_identifier.method.asymmetric import hinge_form

from reference_sim import multisine, simulate_hinged

#: SDOF cases: (spring type, parameters, harmonic amplitude N, frequency Hz, f0 N)
SDOF = {
    'one_sided_stop': ('bilinear', dict(k1=2e4, k2=2e5, xs=5e-4), 40.0, 12.0, 0.0),
    'cracked_beam': ('bilinear', dict(k1=2e4, k2=3e4, xs=0.0), 20.0, 10.0, 0.0),
    'asymmetric_gap': ('asymmetric', dict(k1=2e4, k2_neg=1e5, k2_pos=2e5, xs_neg=-8e-4,
                                          xs_pos=5e-4), 40.0, 12.0, 0.0),
    # a symmetric clearance (half-gap 5e-4 m) read by a sensor offset by 1e-4 m (20 %)
    'offset_clearance': ('asymmetric', dict(k1=2e4, k2_neg=2e5, k2_pos=2e5, xs_neg=-4e-4,
                                            xs_pos=6e-4), 20.0, 10.0, 2e4 * 1e-4),
    'symmetric': ('pwl', dict(k1=2e4, k2=2e5, xs=5e-4), 40.0, 12.0, 0.0),
}
M, C = 2.0, 10.0
RATE = 1000.0


def sdof_desc():
    return SystemDescription(['x'], [Link('f', ('ground', 'x'), 'linear')], ['x'],
                             {'x.m': M, 'f.c': C, 'f.k': 0.0})


@lru_cache(maxsize=None)
def sdof_run(name, duration=6.0):
    kind, p, amp, freq, f0 = SDOF[name]
    desc = sdof_desc()
    t, X, V, A, U = simulate_hinged(
        desc, {'f': hinge_form(kind, p)}, duration, RATE,
        {'x': lambda t: amp * np.sin(2 * np.pi * freq * t)}, f0={'x': f0} if f0 else None)
    return desc, (t, X, V, A, U)


def sdof_window(name, start=2000, n=1000, noise=0.0, seed=0):
    desc, (t, X, V, A, U) = sdof_run(name)
    w = slice(start, start + n)
    ch = [A[w], V[w], X[w], U[w]]
    if noise:
        rng = np.random.default_rng(seed)
        ch = [c + noise * np.std(c, axis=0) * rng.standard_normal(c.shape) for c in ch]
    return desc, SampleData(*ch, t[w])


#: 3-DOF chain mixing types: ground -f- x1 -g- x2 -h- x3, forced at x3.
CHAIN = {
    'f': ('bilinear', dict(k1=3e4, k2=1.2e5, xs=4e-4)),
    'g': ('asymmetric', dict(k1=2e4, k2_neg=6e4, k2_pos=1e5, xs_neg=-5e-4, xs_pos=3e-4)),
    'h': ('pwl', dict(k1=1.5e4, k2=5e4, xs=4e-4)),
}


@lru_cache(maxsize=None)
def chain_run(duration=4.0):
    links = [Link('f', ('ground', 'x1'), 'linear'), Link('g', ('x1', 'x2'), 'linear'),
             Link('h', ('x2', 'x3'), 'linear')]
    truth = {'x1.m': 1.0, 'x2.m': 1.5, 'x3.m': 2.0, 'f.c': 6.0, 'g.c': 4.0, 'h.c': 3.0,
             'f.k': 0.0, 'g.k': 0.0, 'h.k': 0.0}
    desc = SystemDescription(['x1', 'x2', 'x3'], links, ['x3'], truth)
    springs = {name: hinge_form(kind, p) for name, (kind, p) in CHAIN.items()}
    t, X, V, A, U = simulate_hinged(desc, springs, duration, RATE,
                                    {'x3': multisine(np.arange(3.0, 40.0, 1.0), 30.0, seed=3)})
    return desc, (t, X, V, A, U)


def chain_window(start=1000, n=2000):
    desc, (t, X, V, A, U) = chain_run()
    w = slice(start, start + n)
    return desc, SampleData(A[w], V[w], X[w], U[w], t[w])
