#!/usr/bin/env python3
"""Benchmark of one window's identification: the project against its floor and its rival.

In one process, on the same data (the paper's Sec. 5.1 window, samples 2000..2999 of a pwl_sim
run, and the Sec. 5.2 window, samples 501..1500), it times

* ``identify`` (the two-step method: Step 1 DPE + Step 2 closed form, with standard errors,
  both MSEs of Eq. 26 and the FI of Eq. 15),
* ``identify(..., polish=True)`` (plus the variable-projection knot polish),
* one bare ``numpy.linalg.lstsq`` of the same DPE design matrix (the floor),
* the paper's baseline: exact PWL basis with a 200-knot grid search (Kerschen et al.),

and prints median times, ratios and each method's largest relative parameter error.
Goals (issue 2): two-step <= 3x the bare lstsq; polished <= 20x the bare lstsq and more
accurate than the grid search; grid search >= 50x slower than the two-step.

The floor, the two-step and the polished fit are timed in interleaved rounds (a share of each
method's runs per round), so that a change of the machine's load during the run affects them
alike; the medians are over all runs. The grid search is timed after them.

Run: ``.venv/bin/python benchmarks/bench_identify.py [--repeat N] [--noise 0.05]``
"""
import argparse
import time
from pathlib import Path

import numpy as np

from pwl_identifier import SampleData, grid_search_knot, identify, load_description
from pwl_identifier.method.dpe import Problem, _design, _link_block
from pwl_sim import excitation_from_parameters, simulate
from pwl_identifier.method.parameters_file import load_parameters_file

ROOT = Path(__file__).resolve().parents[1]


def paper_window(name, noise, seed):
    path = ROOT / 'config' / f'{name}.yaml'
    params = load_parameters_file(path)
    desc = load_description(path)
    sim = simulate(desc, duration=params['duration'], rate_hz=params['rate_hz'],
                   excitation=excitation_from_parameters(params, desc), noise=noise, seed=seed)
    window = slice(2000, 3000) if name == 'sdof_paper' else slice(501, 1501)
    data = SampleData(sim.acceleration[window], sim.velocity[window],
                      sim.displacement[window], sim.force[window])
    return desc, data


def median_times(fns, repeats, rounds=10):
    """Median run time of every function of ``fns``, ``repeats[i]`` runs each, in ``rounds``
    interleaved rounds."""
    for fn in fns:
        fn()
    times = [[] for _ in fns]
    for r in range(rounds):
        for fn, n, out in zip(fns, repeats, times):
            for _ in range(n * (r + 1) // rounds - n * r // rounds):
                t0 = time.perf_counter()
                fn()
                out.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]


def max_rel_error(params, truth, keys):
    return max(abs(params[k] - truth[k]) / abs(truth[k]) for k in keys)


def measure(name, scheme, repeat, noise=0.0, seed=1, grid_bounds=None, rounds=10,
            grid_runs=5):
    """Median times (s) of the floor, the two-step, the polished fit and the grid search on
    the paper window ``name``; returns ``(times, desc, data, A)`` with ``times`` a dict with
    keys ``lstsq``, ``two_step``, ``polish``, ``grid``. Used by ``benchmarks/check.py``."""
    desc, data = paper_window(name, noise, seed)
    prob = Problem(data, desc)
    blocks = [_link_block(prob, lk, 9) for lk in range(len(desc.links))]
    Ab, _ = _design(prob, 9, list(range(desc.n_dofs)), list(range(len(desc.links))), blocks,
                    prob.u.T.reshape(-1))
    A, b = np.ascontiguousarray(Ab[:, :-1]), np.ascontiguousarray(Ab[:, -1])

    t_lstsq, t_two, t_pol = median_times(
        [lambda: np.linalg.lstsq(A, b, rcond=None),
         lambda: identify(data, desc, order=9, scheme=scheme),
         lambda: identify(data, desc, order=9, scheme=scheme, polish=True)],
        [repeat, repeat, max(repeat // 4, 5)], rounds=rounds)
    # After them: interleaved with them, its 200 fits per run slowed them (the two-step by
    # about a third, measured: colder caches).
    (t_grid,) = median_times(
        [lambda: grid_search_knot(data, desc, bounds=grid_bounds, n_grid=200)], [grid_runs],
        rounds=1)
    return {'lstsq': t_lstsq, 'two_step': t_two, 'polish': t_pol, 'grid': t_grid}, desc, data, A


def bench(name, scheme, repeat, noise, seed, grid_bounds):
    times, desc, data, A = measure(name, scheme, repeat, noise, seed, grid_bounds)
    t_lstsq, t_two, t_pol, t_grid = (times[k] for k in ('lstsq', 'two_step', 'polish', 'grid'))
    truth = desc.truth
    keys = [k for k in truth if not k.endswith('.c')]
    two = identify(data, desc, order=9, scheme=scheme)
    pol = identify(data, desc, order=9, scheme=scheme, polish=True)
    grid = grid_search_knot(data, desc, bounds=grid_bounds, n_grid=200)

    print(f'\n== {name} (scheme {scheme}, noise {noise:g}, design {A.shape[0]}x{A.shape[1]}) ==')
    print(f'{"method":<28}{"median time":>14}{"x lstsq":>10}{"max rel. error":>18}')
    rows = [('numpy.linalg.lstsq (floor)', t_lstsq, None),
            ('two-step (identify)', t_two, max_rel_error(two.to_dict(), truth, keys)
             if two.ok else float('nan')),
            ('two-step + polish', t_pol, max_rel_error(pol.parameters(), truth, keys)),
            ('grid search, 200 knots', t_grid, max_rel_error(grid.parameters, truth, keys))]
    for label, t, err in rows:
        e = '' if err is None else f'{err:.3e}'
        print(f'{label:<28}{t * 1e6:>11.0f} us{t / t_lstsq:>10.2f}{e:>18}')
    print(f'ratios: two-step/lstsq {t_two / t_lstsq:.2f} (goal <= 3); '
          f'polish/lstsq {t_pol / t_lstsq:.1f} (goal <= 20); '
          f'grid/two-step {t_grid / t_two:.0f} (goal >= 50)')
    print('errors exclude damping (c), which the method identifies poorly by the paper\'s own '
          'account (Table 6); full parameters: two-step', _fmt(two.to_dict()), 'polished',
          _fmt(pol.parameters()), 'grid', _fmt(grid.parameters))


def _fmt(p):
    return '{' + ', '.join(f'{k}: {v:.6g}' for k, v in p.items()) + '}'


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeat', type=int, default=200)
    ap.add_argument('--noise', type=float, default=0.0)
    ap.add_argument('--seed', type=int, default=1)
    args = ap.parse_args()
    bench('sdof_paper', 'joint', args.repeat, args.noise, args.seed, {'f': (3e-4, 5e-4)})
    bench('mdof3_paper', 'sequential', args.repeat, args.noise, args.seed, None)


if __name__ == '__main__':
    main()
