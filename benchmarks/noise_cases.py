"""Cases of the noise benchmark (issue 9): independent reference data, cached.

Every case is integrated by the tests' independent reference, ``test/reference_sim.py`` (scipy's
DOP853, tight tolerances; not pwl_sim); the acceleration is computed from the equation of motion
at each sample.
The paper's cases use their harmonic forces and windows (Sec. 5.1 and 5.2); the other cases are
forced by band-limited random noise (a multisine: every multiple of ``1 / duration`` from
2 Hz to ``f_max`` with equal amplitude and a random phase, smooth so that the integrator's
steps stay long) and cut into windows of ``window`` samples after a settling time.

Simulations are cached as ``.npz`` files under ``$PWL_NOISE_CACHE`` (default ``/tmp/noise``).
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pwl_identifier import Link, SampleData, SystemDescription, load_description

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))
from reference_sim import simulate_reference  # noqa: E402

CACHE = Path(os.environ.get('PWL_NOISE_CACHE', '/tmp/noise'))

__all__ = ['CASES', 'Case', 'windows', 'add_noise']


@dataclass(frozen=True)
class Case:
    name: str
    desc: SystemDescription
    rate_hz: float
    duration: float
    force: str                 # 'harmonic' or 'random'
    amplitude: float
    frequency: float = 0.0     # harmonic
    f_max: float = 0.0         # random: upper band edge, Hz
    starts: tuple = ()         # window starts (sample index)
    window: int = 1000
    family: str = 'strict'     # 'strict' (2 %/5 % goals), 'loose' (5 % median), 'linear'


def _chain(n, m, k1, k2, xs, c, forced_last=True, spring='pwl'):
    dofs = [f'x{i + 1}' for i in range(n)]
    links, truth = [], {}
    ends = ['ground'] + dofs
    for i in range(n):
        name = 'fghij'[i]
        links.append(Link(name, (ends[i], ends[i + 1]), spring))
        truth[f'{dofs[i]}.m'] = m[i]
        truth[f'{name}.c'] = c
        if spring == 'pwl':
            truth.update({f'{name}.k1': k1[i], f'{name}.k2': k2[i], f'{name}.xs': xs[i]})
        else:
            truth[f'{name}.k'] = k1[i]
    return SystemDescription(dofs, links, [dofs[-1]], truth)


def _sdof(k1, k2, xs, m=2.0, c=20.0):
    return _chain(1, [m], [k1], [k2], [xs], c)


def _cases():
    sdof_paper = load_description(ROOT / 'config' / 'sdof_paper.yaml')
    mdof3 = load_description(ROOT / 'config' / 'mdof3_paper.yaml')
    rnd = dict(rate_hz=1000.0, duration=4.5, force='random', f_max=80.0,
               starts=(500, 1500, 2500, 3500))
    cases = [
        Case('sdof_paper', sdof_paper, 1000.0, 4.0, 'harmonic', 600.0, 60.0,
             starts=(2000,)),
        Case('mdof3_paper', mdof3, 500.0, 10.0, 'harmonic', 40.0, 2.5, starts=(501,)),
        Case('sdof_k16', _sdof(2e4, 3.2e5, 1e-3), amplitude=20.0, **rnd),
        Case('sdof_soft', _sdof(2e4, 4e3, 1e-3), amplitude=10.0, **rnd),
        Case('sdof_deadzone', _sdof(0.0, 2e4, 1e-3), amplitude=7.0, family='loose', **rnd),
        Case('chain2', _chain(2, [2.0, 1.0], [2e4, 1e4], [6e4, 3e4], [1e-3, 1e-3], 10.0),
             amplitude=12.0, family='loose', **rnd),
        Case('chain4', _chain(4, [2.0, 1.5, 1.0, 1.0], [3e4, 2e4, 1.5e4, 1e4],
                              [9e4, 6e4, 4.5e4, 3e4], [1e-3, 1e-3, 1e-3, 1e-3], 10.0),
             amplitude=15.0, family='loose', **rnd),
        Case('sdof_linear', _sdof(2e4, 2e4, 1e-3), amplitude=20.0, family='linear', **rnd),
    ]
    return {c.name: c for c in cases}


CASES = _cases()


def _random_force(case, seed=0):
    rng = np.random.default_rng([seed, 9])
    f = np.arange(2.0, case.f_max, 1.0 / case.duration)
    w = 2 * np.pi * f
    ph = rng.uniform(0, 2 * np.pi, f.size)
    amp = case.amplitude * np.sqrt(2.0 / f.size)       # RMS = amplitude

    def force(t):
        t = np.asarray(t, dtype=float)
        return (amp * np.sin(np.multiply.outer(t, w) + ph)).sum(axis=-1)
    return force


def simulate_case(case: Case, seed: int = 0):
    """(t, X, V, A, U) of a case, cached."""
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f'{case.name}_{seed}.npz'
    if path.exists():
        z = np.load(path)
        return z['t'], z['X'], z['V'], z['A'], z['U']
    force = None if case.force == 'harmonic' else _random_force(case, seed)
    t, X, V, A, U = simulate_reference(
        case.desc, case.duration, case.rate_hz, case.amplitude, case.frequency, rtol=1e-10,
        atol=1e-13, max_step=(0.25 if case.force == 'harmonic' else 1.0) / case.rate_hz,
        force=force)
    np.savez(path, t=t, X=X, V=V, A=A, U=U)
    return t, X, V, A, U


def windows(case: Case, seed: int = 0):
    """Noise-free SampleData of every window of a case."""
    t, X, V, A, U = simulate_case(case, seed)
    out = []
    for s in case.starts:
        w = slice(s, s + case.window)
        out.append(SampleData(A[w], V[w], X[w], U[w], t[w]))
    return out


def add_noise(data: SampleData, level: float, seed: int):
    """``data`` plus white Gaussian noise of ``level`` times each channel column's RMS (over
    the window) on all four channels; also the true standard deviations per channel."""
    rng = np.random.default_rng([seed, 5])
    out, std = {}, {}
    for name in ('acceleration', 'velocity', 'displacement', 'force'):
        x = np.asarray(getattr(data, name), dtype=float)
        s = level * np.sqrt(np.mean(x * x, axis=0))
        out[name] = x + s * rng.standard_normal(x.shape)
        std[name] = s
    return SampleData(out['acceleration'], out['velocity'], out['displacement'], out['force'],
                      data.t), std
