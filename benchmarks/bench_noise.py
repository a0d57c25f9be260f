#!/usr/bin/env python3
"""Accuracy of the identification under measurement noise (issue 9): current best against the
noise-aware path, on independent data.

Cases (``noise_cases.py``: scipy DOP853, not pwl_sim): the paper's SDOF (Sec. 5.1) and 3-DOF
(Sec. 5.2) windows under their harmonic forces, and random-forcing SDOF cases with k2/k1 = 16,
0.2 and a dead zone (k1 = 0), 2- and 4-DOF chains and a linear spring (described as PWL: the
right answer is "no knot"). White Gaussian noise of 1, 2 and 5 % of every channel's RMS on all
four channels, ``--seeds`` runs per case (noise seeds times windows).

Per case and level, for ``base`` (``identify(polish=True)``, the paper's scheme for the chains)
and ``new`` (``identify(noise='auto')``): median and p90 |error| in % per parameter family
(``m``, ``k1``, ``k2``, ``xs``; k1 of the dead zone relative to k2), the share of knots
reported ``ok`` (of a linear spring: false knots), coverage (share of the ``ok`` parameters
within 3 standard errors) and the cost per window relative to ``base`` (interleaved).

``--estimate``: instead, the noise-level estimate against the truth (range of the ratio per
channel over every window and 5 seeds).

Run: ``.venv/bin/python benchmarks/bench_noise.py [--levels 0.01,0.02,0.05] [--seeds 20]
[--cases sdof_paper,...] [--estimate]`` (simulations are cached under $PWL_NOISE_CACHE, default
/tmp/noise).
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from noise_cases import CASES, add_noise, windows  # noqa: E402

from pwl_identifier import identify  # noqa: E402
from pwl_identifier.method.noise import estimate_noise  # noqa: E402

FAMILIES = ('m', 'k1', 'k2', 'xs')


def _truth_scale(truth, key):
    v = truth[key]
    if v == 0 and key.endswith('.k1'):
        return truth[key[:-1] + '2']
    return abs(v)


def evaluate(params, std, status, desc):
    """Per family: list of |error| (%), list of covered flags; knots ok / knots expected."""
    truth = desc.truth
    err = {f: [] for f in FAMILIES}
    cov = []
    knots_ok = knots_true = 0
    for d in desc.dofs:
        key = f'{d}.m'
        e = abs(params[key] - truth[key])
        err['m'].append(100 * e / truth[key])
        cov.append(e <= 3 * std.get(key, np.nan))
    for link in desc.links:
        nm = link.name
        linear_truth = truth[f'{nm}.k1'] == truth[f'{nm}.k2']
        ok = status[nm].ok and f'{nm}.xs' in params
        knots_ok += ok
        knots_true += not linear_truth
        if linear_truth:
            key = f'{nm}.k'
            if key in params:
                e = abs(params[key] - truth[f'{nm}.k1'])
                err['k1'].append(100 * e / truth[f'{nm}.k1'])
                cov.append(e <= 3 * std.get(key, np.nan))
            continue
        if not ok:
            continue
        for f in ('k1', 'k2', 'xs'):
            key = f'{nm}.{f}'
            e = abs(params[key] - truth[key])
            err[f].append(100 * e / _truth_scale(truth, key))
            cov.append(e <= 3 * std.get(key, np.nan))
    return err, cov, knots_ok, knots_true, sum(truth[f'{lk.name}.k1'] == truth[f'{lk.name}.k2']
                                               for lk in desc.links)


def run_case(case, level, n_seeds):
    desc = case.desc
    scheme = 'sequential' if desc.n_dofs > 1 else 'joint'
    ws = windows(case)
    per_window = max(1, int(np.ceil(n_seeds / len(ws))))
    runs = [(w, s) for s in range(per_window) for w in ws][:n_seeds]
    out = {}
    times = {'base': [], 'new': []}
    fns = {
        'base': lambda d: identify(d, desc, scheme=scheme, polish=True, noise='off'),
        'new': lambda d: identify(d, desc, scheme=scheme, noise='auto'),
    }
    for tag in fns:
        out[tag] = {'err': {f: [] for f in FAMILIES}, 'cov': [], 'ok': 0, 'true': 0,
                    'false': 0, 'n': 0, 'lin': 0}
    for i, (w, seed) in enumerate(runs):
        data, _ = add_noise(w, level, seed + 100 * i)
        for tag in (('base', 'new') if i % 2 == 0 else ('new', 'base')):
            t0 = time.perf_counter()
            r = fns[tag](data)
            times[tag].append(time.perf_counter() - t0)
            err, cov, k_ok, k_true, n_lin = evaluate(r.parameters(), r.best_std_errors(),
                                                     r.status, desc)
            o = out[tag]
            for f in FAMILIES:
                o['err'][f].extend(err[f])
            o['cov'].extend(cov)
            o['ok'] += k_ok if k_true else 0
            o['true'] += k_true
            o['false'] += k_ok if n_lin else 0
            o['lin'] += n_lin
            o['n'] += 1
    ratio = np.median(times['new']) / np.median(times['base'])
    return out, ratio, len(runs)


def fmt(o):
    parts = []
    for f in FAMILIES:
        e = o['err'][f]
        if e:
            parts.append(f'{f} {np.median(e):5.2f}/{np.percentile(e, 90):5.2f}')
        else:
            parts.append(f'{f}   -  /  -  ')
    cov = 100 * np.mean(o['cov']) if o['cov'] else float('nan')
    knots = (f"knots ok {o['ok']}/{o['true']}" if o['true'] else
             f"false knots {o['false']}/{o['lin']}")
    return '  '.join(parts) + f'  cover {cov:5.1f} %  {knots}'


def noise_estimate_ranges(case, level, seeds=5):
    """Per channel: (min, max) of estimated / true noise level."""
    rat = {c: [] for c in ('displacement', 'velocity', 'acceleration', 'force')}
    for w in windows(case):
        for seed in range(seeds):
            data, std = add_noise(w, level, seed)
            est = estimate_noise(data.displacement, data.velocity, data.acceleration,
                                 data.force, 1.0 / case.rate_hz)
            for c in rat:
                rat[c].extend(np.asarray(getattr(est, c)) / std[c])
    return {c: (min(v), max(v)) for c, v in rat.items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--levels', default='0.01,0.02,0.05')
    p.add_argument('--seeds', type=int, default=20)
    p.add_argument('--cases', default=','.join(CASES))
    p.add_argument('--estimate', action='store_true',
                   help='the noise-level estimate against the truth instead')
    args = p.parse_args(argv)
    levels = [float(x) for x in args.levels.split(',')]
    if args.estimate:
        print('estimated / true noise level: min-max over windows and 5 seeds')
        for name in args.cases.split(','):
            for level in levels:
                r = noise_estimate_ranges(CASES[name], level)
                print(f'{name:14s} {100 * level:3.0f} %  ' + '  '.join(
                    f'{c} {lo:.2f}-{hi:.2f}' for c, (lo, hi) in r.items()))
        return
    print('median/p90 |error| in % per family; cover: share of ok parameters within 3 s.e.;'
          ' cost: new / base per window')
    for name in args.cases.split(','):
        case = CASES[name]
        for level in levels:
            out, ratio, n = run_case(case, level, args.seeds)
            print(f'{name:14s} {100 * level:3.0f} %  n={n:2d}  base  {fmt(out["base"])}')
            print(f'{"":14s} {"":5s}  cost {ratio:4.1f}x new   {fmt(out["new"])}', flush=True)


if __name__ == '__main__':
    main()
