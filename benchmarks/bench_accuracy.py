#!/usr/bin/env python3
"""Accuracy benchmark: cases x estimators on independent, noise-free data (issue 8).

The data come from ``test/reference_sim.simulate_located`` (scipy's DOP853 with every knot
crossing located as an event; the acceleration from the equation of motion at each sample),
not from ``pwl_sim``; the cases are ``test/reference_cases.cases()`` (the paper's SDOF over
many windows -- it is chaotic -- and its 3-DOF over all windows including the settling ones;
SDOF springs with k2/k1 = 16, 0.2, a dead zone, a saturation under harmonic and multisine
forcing; knots at 0.1 and 0.95 of the largest displacement; a linear spring described as
``pwl``; 2- and 4-DOF chains under multisine forcing). Simulations are cached in
``$PWL_REFERENCE_CACHE`` (default ``/tmp/pwl_reference_cache``).

Estimators: the closed form at p = 9 and at the best order (p = 5..21 with the smallest MSE
of the extracted PWL model, Eq. 26: chosen from the data), the exact-basis estimate (the
default of the node and the tools), and the paper's grid search (200 knots per link).

Per case and estimator it prints the median and 90th percentile of |error| in % per family
(m; k = k1, k2 or k of a link reporting one, relative to the link's larger stiffness; xs;
damping c apart), the parameters not identified (the link reported ``k``, so ``k1``, ``k2``,
``xs`` are absent), and over the parameters whose verdict is ``ok`` (c included): how many,
the share within 3 standard errors, and how many are more than 10 % off.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_accuracy.py [--case TEXT]
[--estimators exact,two_step_p9,...] [--json]``
"""
import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))

from pwl_identifier import grid_search_knot, identify  # noqa: E402
from pwl_identifier.method.adequacy import OK  # noqa: E402
from reference_cases import case_windows, cases  # noqa: E402

FAMILIES = ('m', 'k', 'xs', 'c')
#: identify()'s noise path: 'off' (default here: the data are noise-free) or 'auto' (--noise)
NOISE = ['off']
ESTIMATORS = ('two_step_p9', 'two_step_best', 'exact', 'grid')
LABEL = {'two_step_p9': 'closed form p=9', 'two_step_best': 'closed form best p',
         'exact': 'exact-basis (default)', 'grid': 'grid search'}


def errors(desc, params):
    """``{name: (family, |error| %)}`` of the reported parameters against the truth."""
    tr = desc.truth
    out = {}
    for name, v in params.items():
        obj, kind = name.rsplit('.', 1)
        if kind == 'm':
            out[name] = ('m', 100 * abs(v - tr[name]) / tr[name])
        elif kind == 'c':
            out[name] = ('c', 100 * abs(v - tr[name]) / tr[name])
        elif kind in ('k1', 'k2', 'k'):
            ks = max(abs(tr[f'{obj}.k1']), abs(tr[f'{obj}.k2'])) if f'{obj}.k1' in tr \
                else abs(tr[f'{obj}.k'])
            true = tr[f'{obj}.k1'] if kind == 'k' and f'{obj}.k1' in tr else tr[name]
            out[name] = ('k', 100 * abs(v - true) / ks)
        elif kind == 'xs':
            out[name] = ('xs', 100 * abs(v - tr[name]) / tr[name])
    return out


def run_estimator(case, data, which):
    """``(params, std_errors or None, verdict or None, seconds)``."""
    t0 = time.perf_counter()
    if which == 'grid':
        g = grid_search_knot(data, case.desc)
        return g.parameters, None, None, time.perf_counter() - t0
    if which == 'two_step_best':
        best = None
        for p in range(5, 23, 2):
            try:
                r = identify(data, case.desc, order=p, scheme=case.scheme,
                             estimator='two_step', verdict=False, noise=NOISE[0])
            except ValueError:
                continue
            if best is None or r.mse_pwl_percent < best[0]:
                best = (r.mse_pwl_percent, p)
        res = identify(data, case.desc, order=best[1], scheme=case.scheme,
                       estimator='two_step', verdict=True, noise=NOISE[0])
    else:
        res = identify(data, case.desc, order=9, scheme=case.scheme,
                       estimator='exact' if which == 'exact' else 'two_step', verdict=True,
                       noise=NOISE[0])
    return res.parameters(), res.best_std_errors(), res.verdict, time.perf_counter() - t0


def evaluate(case, which):
    fam = {f: [] for f in FAMILIES}
    ok_n = ok_cov = ok_far = n_ni = n_warn = 0
    secs = 0.0
    n_pw = len([n for n in case.desc.parameter_names()])
    windows = case_windows(case)
    for data in windows:
        try:
            params, se, verdict, dt = run_estimator(case, data, which)
        except ValueError:
            n_ni += n_pw
            continue
        secs += dt
        err = errors(case.desc, params)
        for name, (f, e) in err.items():
            fam[f].append(e)
        reported = {n.rsplit('.', 1)[0] for n in params if n.endswith('.k')}
        n_ni += sum(1 for n in case.desc.parameter_names()
                    if n.rsplit('.', 1)[0] in reported and n.endswith(('.k1', '.k2', '.xs')))
        if verdict is None:
            continue
        for name, (f, e) in err.items():
            level = verdict.of(name)[0]
            if level != OK:
                n_warn += 1
                continue
            ok_n += 1
            true_abs = e / 100 * _err_scale(case.desc, name)
            if true_abs <= 3 * se[name]:
                ok_cov += 1
            if e > 10:
                ok_far += 1
    return dict(fam=fam, ok=ok_n, cover=(ok_cov / ok_n if ok_n else math.nan), far=ok_far,
                not_identified=n_ni, flagged=n_warn, windows=len(windows),
                ms=1e3 * secs / max(len(windows), 1))


def _err_scale(desc, name):
    tr = desc.truth
    obj, kind = name.rsplit('.', 1)
    if kind in ('k1', 'k2', 'k'):
        return max(abs(tr[f'{obj}.k1']), abs(tr[f'{obj}.k2'])) if f'{obj}.k1' in tr \
            else abs(tr[f'{obj}.k'])
    return abs(tr[name])


def _q(v, q):
    return f'{np.quantile(v, q):.2g}' if v else '-'


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--case', action='append', help='only cases whose name contains this')
    ap.add_argument('--estimators', default=','.join(ESTIMATORS))
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--noise', choices=('off', 'auto'), default='off',
                    help="identify()'s noise-aware path (default off: noise-free data)")
    a = ap.parse_args(argv)
    NOISE[0] = a.noise
    which = a.estimators.split(',')
    t0 = time.perf_counter()
    rows, doc = [], []
    for case in cases():
        if a.case and not any(s in case.name for s in a.case):
            continue
        for w in which:
            r = evaluate(case, w)
            scalars = {k: v for k, v in r.items() if k != 'fam'}
            doc.append({'case': case.name, 'estimator': w, **scalars,
                        **{f'{f}_median': (float(np.median(v)) if v else None)
                           for f, v in r['fam'].items()},
                        **{f'{f}_p90': (float(np.quantile(v, 0.9)) if v else None)
                           for f, v in r['fam'].items()}})
            rows.append([case.name if w == which[0] else '', LABEL[w], str(r['windows'])]
                        + [f"{_q(r['fam'][f], 0.5)} / {_q(r['fam'][f], 0.9)}"
                           for f in FAMILIES]
                        + [str(r['not_identified']), str(r['flagged']) if w != 'grid' else '-',
                           str(r['ok']) if w != 'grid' else '-',
                           f"{100 * r['cover']:.0f} %" if r['ok'] else '-',
                           str(r['far']) if w != 'grid' else '-', f"{r['ms']:.1f}"])
    if a.json:
        print(json.dumps(doc, indent=1))
        return 0
    head = ['case', 'estimator', 'win'] + [f'{f} med/p90 %' for f in FAMILIES] + \
        ['n.i.', 'flagged', 'ok', 'ok<=3se', 'ok>10%', 'ms/win']
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print('  '.join(h.ljust(w) for h, w in zip(head, widths)))
    for r in rows:
        print('  '.join(c.ljust(w) for c, w in zip(r, widths)))
    print(f'\n|error| in % (k: of the link\'s larger stiffness); n.i.: parameters not '
          f'identified (the link reported k); flagged: parameters with verdict warn or not '
          f'identified; ok<=3se: share of ok parameters within 3 standard errors; '
          f'{time.perf_counter() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
