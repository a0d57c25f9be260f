"""Accuracy cases on independent data (``reference_sim.simulate_located``), for
``benchmarks/bench_accuracy.py`` and the accuracy tests.

Every case is a system with true values, a forcing, a sample rate and the windows to identify;
:func:`case_windows` simulates it (cached in ``$PWL_REFERENCE_CACHE``, default
``/tmp/pwl_reference_cache``) and cuts the windows. All data are noise-free.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pwl_identifier import Link, SampleData, SystemDescription, load_description
from reference_sim import CONFIG, multisine, simulate_located

CACHE = Path(os.environ.get('PWL_REFERENCE_CACHE', '/tmp/pwl_reference_cache'))


@dataclass
class Case:
    """One accuracy case: ``desc`` (with truth), forcing spec, rate, duration, windows."""

    name: str
    desc: SystemDescription
    forcing: dict                  # {dof: ('harmonic', amplitude, Hz) | ('multisine', rms, f0,
    #                                f1, lines, seed)}
    rate_hz: float
    duration: float
    window: int
    hop: int
    skip: float = 0.0              # s of transient left out before the first window
    scheme: str = 'joint'
    note: str = ''
    family: str = ''
    extra: dict = field(default_factory=dict)


def _force(spec):
    if spec[0] == 'harmonic':
        _, amp, f = spec
        return lambda t: amp * np.sin(2 * np.pi * f * np.asarray(t))
    _, rms, f0, f1, lines, seed = spec
    return multisine(np.linspace(f0, f1, lines), rms, seed)


def sdof(name, k1, k2, xs, forcing, m=25.0, c=150.0, **kw):
    desc = SystemDescription(('x',), (Link('f', ('ground', 'x'), 'pwl'),), ('x',),
                             {'x.m': m, 'f.c': c, 'f.k1': k1, 'f.k2': k2, 'f.xs': xs})
    kw.setdefault('rate_hz', 1000.0)
    kw.setdefault('duration', 11.0)
    kw.setdefault('window', 1000)
    kw.setdefault('hop', 1000)
    kw.setdefault('skip', 1.0)
    return Case(name, desc, {'x': forcing}, **kw)


def chain(name, springs, masses, forced_at, forcing, c=5.0, **kw):
    """ground -l0- x1 -l1- x2 ... forced at ``forced_at``; springs [(k1, k2, xs)]."""
    dofs = tuple(f'x{i + 1}' for i in range(len(masses)))
    links, truth = [], {}
    for i, (k1, k2, xs) in enumerate(springs):
        nm = 'fghijk'[i]
        a = 'ground' if i == 0 else dofs[i - 1]
        links.append(Link(nm, (a, dofs[i]), 'pwl'))
        truth.update({f'{nm}.c': c, f'{nm}.k1': k1, f'{nm}.k2': k2, f'{nm}.xs': xs})
    truth.update({f'{d}.m': m for d, m in zip(dofs, masses)})
    desc = SystemDescription(dofs, tuple(links), (forced_at,), truth)
    kw.setdefault('window', 1000)
    kw.setdefault('hop', 1000)
    return Case(name, desc, {forced_at: forcing}, **kw)


def cases() -> list[Case]:
    """The benchmark's cases (issue 8)."""
    sd = load_description(CONFIG / 'sdof_paper.yaml')
    md = load_description(CONFIG / 'mdof3_paper.yaml')
    ms = ('multisine', 400.0, 5.0, 40.0, 40, 1)
    ms_soft = ('multisine', 40.0, 5.0, 40.0, 40, 1)
    out = [
        Case('paper SDOF (Sec. 5.1)', sd, {'x': ('harmonic', 600.0, 60.0)}, 1000.0, 21.0,
             1000, 500, skip=1.0),
        Case('paper 3-DOF (Sec. 5.2)', md, {'x3': ('harmonic', 40.0, 2.5)}, 500.0, 10.0,
             1000, 500, skip=0.0, scheme='sequential'),
        sdof('SDOF k2/k1 = 16, harmonic', 330e3, 16 * 330e3, 4e-4, ('harmonic', 1500.0, 12.0)),
        sdof('SDOF k2/k1 = 16, multisine', 330e3, 16 * 330e3, 4e-4, ms),
        sdof('SDOF k2/k1 = 0.2, harmonic', 330e3, 0.2 * 330e3, 4e-4, ('harmonic', 80.0, 12.0)),
        sdof('SDOF k2/k1 = 0.2, multisine', 330e3, 0.2 * 330e3, 4e-4, ms_soft),
        sdof('SDOF dead zone k1 = 0, harmonic', 0.0, 330e3, 4e-4, ('harmonic', 100.0, 12.0)),
        sdof('SDOF dead zone k1 = 0, multisine', 0.0, 330e3, 4e-4, ms_soft),
        sdof('SDOF saturation k2 = 0, harmonic', 330e3, 0.0, 4e-4, ('harmonic', 150.0, 12.0)),
        sdof('SDOF saturation k2 = 0, multisine', 330e3, 0.0, 4e-4, ms_soft),
        # knot at ~0.1 and ~0.95 of the window's largest displacement (k2/k1 = 2)
        sdof('SDOF knot at 0.1 xd', 330e3, 660e3, 1.0e-4, ('harmonic', 500.0, 12.0)),
        sdof('SDOF knot at 0.95 xd', 330e3, 660e3, 9.0e-4, ('harmonic', 180.0, 12.0)),
    ]
    out.append(sdof('SDOF linear spring as pwl', 330e3, 330e3, 4e-4, ms))
    out.append(chain('2-DOF chain k2/k1 = 16, multisine',
                     [(5000.0, 80000.0, 0.01), (3000.0, 6000.0, 0.01)], [50.0, 20.0], 'x2',
                     ('multisine', 60.0, 0.2, 8.0, 40, 2), rate_hz=500.0, duration=20.0))
    out.append(chain('4-DOF chain, multisine',
                     [(5000.0, 3000.0, 0.01), (3000.0, 6000.0, 0.01), (2000.0, 4000.0, 0.01),
                      (4000.0, 2000.0, 0.01)], [50.0, 40.0, 30.0, 20.0], 'x4',
                     ('multisine', 60.0, 0.2, 8.0, 40, 3), rate_hz=500.0, duration=20.0))
    return out


def _key(case: Case) -> str:
    spec = json.dumps([case.desc.to_parameters(), case.forcing, case.rate_hz, case.duration],
                      sort_keys=True, default=str)
    return hashlib.sha1(spec.encode()).hexdigest()[:16]


def simulate_case(case: Case):
    """``(t, X, V, A, U)`` of the case (cached)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f'{_key(case)}.npz'
    if path.exists():
        z = np.load(path)
        return tuple(z[k] for k in 'tXVAU')
    forces = {d: _force(s) for d, s in case.forcing.items()}
    out = simulate_located(case.desc, case.duration, case.rate_hz, forces)
    tmp = path.with_suffix('.tmp.npz')
    np.savez(tmp, **dict(zip('tXVAU', out)))
    os.replace(tmp, path)
    return out


def case_windows(case: Case):
    """The case's windows as SampleData (after ``skip``)."""
    t, X, V, A, U = simulate_case(case)
    first = int(round(case.skip * case.rate_hz))
    out = []
    e = first + case.window
    while e <= t.shape[0]:
        w = slice(e - case.window, e)
        out.append(SampleData(A[w], V[w], X[w], U[w], t[w]))
        e += case.hop
    return out
