#!/usr/bin/env python3
"""Asymmetric springs (issue 13): accuracy, model choice and window cost, on data from the
independent DOP853 reference (``test/reference_sim``: every knot or hinge crossing located).

Cases: the SDOF cases of ``test/asymmetric_cases.SDOF`` (one-sided stop, cracked beam,
asymmetric gap, a symmetric clearance read by a sensor offset by 20 % of its half-gap, a
symmetric clearance), the paper's SDOF (Sec. 5.1) and 3-DOF (Sec. 5.2, every link compared),
and the 3-DOF chain mixing types. Windows of 1000 samples every 500 samples after the first
second; noise 0 and 2 % of each channel's RMS (white, two seeds).

Prints per case: the closed form's largest relative error at p = 9 and the refined estimate's
(noise-free; knots at zero relative to the window's half-range), the share of windows whose
model choice (``spring_choice.compare_springs``) is the true type, the offset's error, and the
window cost of an asymmetric link against a symmetric one (interleaved rounds; ratio of
medians) for the closed form and the refined estimate.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_asymmetric.py [--quick]``
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT))

from asymmetric_cases import CHAIN, SDOF, chain_window, sdof_window  # noqa: E402
from pwl_identifier import SampleData, SystemDescription, identify, load_description  # noqa
from pwl_identifier.method.asymmetric import centre_scale  # noqa: E402
from pwl_identifier.method.asymmetric_exact import exact_fit  # noqa: E402
from pwl_identifier.method.asymmetric_fit import series_fit  # noqa: E402
from pwl_identifier.method.spring_choice import compare_springs  # noqa: E402
from reference_sim import simulate_located  # noqa: E402

TRUE = {'one_sided_stop': 'bilinear', 'cracked_beam': 'bilinear', 'asymmetric_gap': 'asymmetric',
        'offset_clearance': 'asymmetric', 'symmetric': 'pwl'}


def _noisy(data, noise, seed):
    if not noise:
        return data
    rng = np.random.default_rng(seed)
    ch = [np.asarray(c, float) for c in (data.acceleration, data.velocity, data.displacement,
                                         data.force)]
    ch = [c + noise * np.std(c, axis=0) * rng.standard_normal(c.shape) for c in ch]
    return SampleData(*ch, data.t)


def _rel(est, truth, scale):
    return max(abs(est[k] - v) / (abs(v) if v else scale) for k, v in truth.items())


def sdof_cases(starts, noises, seeds):
    rows = []
    for name, (kind, p, _, _, f0) in SDOF.items():
        cf, ex, off = [], [], []
        ok, n = dict.fromkeys(noises, 0), dict.fromkeys(noises, 0)
        f0d = ['x'] if f0 else ()
        for start in starts:
            desc, data = sdof_window(name, start=start)
            xh = centre_scale(data.displacement)[1]
            s = series_fit(data, desc, kinds={'f': kind}, f0=f0d)
            cf.append(_rel({k[2:]: v for k, v in s.params.items() if k.startswith('f.')}, p, xh)
                      if s.status['f'] == 'ok' else np.inf)
            e = exact_fit(data, desc, kinds={'f': kind}, f0=f0d)
            ex.append(_rel({k[2:]: v for k, v in e.params.items() if k.startswith('f.')}, p, xh)
                      if e.status['f'] == 'ok' else np.inf)
            for noise in noises:
                for seed in (seeds if noise else (0,)):
                    c = compare_springs(_noisy(data, noise, seed), desc)['f']
                    n[noise] += 1
                    ok[noise] += c.chosen == TRUE[name]
                    if name == 'offset_clearance' and c.offset is not None:
                        off.append((noise, abs(c.offset / 1e-4 - 1)))
        rows.append((name, cf, ex, ok, n, off))
    return rows


def paper_sdof(starts, noises, seeds):
    desc = load_description(ROOT / 'config' / 'sdof_paper.yaml')
    t, X, V, A, U = simulate_located(desc, 6.0, 1000.0,
                                     {'x': lambda t: 600.0 * np.sin(2 * np.pi * 60.0 * t)})
    ok, n = dict.fromkeys(noises, 0), dict.fromkeys(noises, 0)
    for start in starts:
        w = slice(start, start + 1000)
        data = SampleData(A[w], V[w], X[w], U[w], t[w])
        for noise in noises:
            for seed in (seeds if noise else (0,)):
                c = compare_springs(_noisy(data, noise, seed), desc)['f']
                n[noise] += 1
                ok[noise] += c.chosen == 'pwl'
    return ok, n


def paper_mdof3(starts, noises, seeds):
    desc = load_description(ROOT / 'config' / 'mdof3_paper.yaml')
    t, X, V, A, U = simulate_located(desc, 10.0, 500.0,
                                     {'x3': lambda t: 40.0 * np.sin(2 * np.pi * 2.5 * t)})
    ok, n = dict.fromkeys(noises, 0), dict.fromkeys(noises, 0)
    for start in starts:
        w = slice(start, start + 1000)
        if w.stop > t.shape[0]:
            continue
        data = SampleData(A[w], V[w], X[w], U[w], t[w])
        for noise in noises:
            for seed in (seeds if noise else (0,)):
                res = compare_springs(_noisy(data, noise, seed), desc)
                for c in res.values():
                    n[noise] += 1
                    ok[noise] += c.chosen == 'pwl'
    return ok, n


def chain():
    desc, data = chain_window()
    kinds = {k: v[0] for k, v in CHAIN.items()}
    s = series_fit(data, desc, kinds=kinds)
    e = exact_fit(data, desc, kinds=kinds)
    out = {}
    for name, (_, p) in CHAIN.items():
        pre = name + '.'
        out[name] = (_rel({k[len(pre):]: v for k, v in s.params.items() if k.startswith(pre)},
                          p, 1e-3) if s.status[name] == 'ok' else np.inf,
                     _rel({k[len(pre):]: v for k, v in e.params.items() if k.startswith(pre)},
                          p, 1e-3))
    return out


def cost(rounds):
    """Window cost, asymmetric link vs symmetric: identify() through the registry."""
    def desc_of(kind, p):
        params = {'dofs': ['x'], 'links': ['f'], 'forced': ['x'], 'f.between': ['ground', 'x'],
                  'f.spring': kind}
        return SystemDescription.from_parameters(params)
    cases = {k: (desc_of(SDOF[k][0], SDOF[k][1]), sdof_window(k)[1])
             for k in ('asymmetric_gap', 'symmetric')}
    times = {(k, pol): [] for k in cases for pol in (False, True)}
    for _ in range(rounds):
        for pol in (False, True):
            for k, (desc, data) in cases.items():
                t0 = time.perf_counter()
                for _ in range(5):
                    identify(data, desc, order=9, polish=pol, order_check=False)
                times[(k, pol)].append((time.perf_counter() - t0) / 5)
    med = {key: float(np.median(v)) for key, v in times.items()}
    return {pol: (med[('asymmetric_gap', pol)], med[('symmetric', pol)],
                  med[('asymmetric_gap', pol)] / med[('symmetric', pol)]) for pol in (False, True)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='fewer windows and rounds')
    args = ap.parse_args()
    starts = range(1000, 5000, 1500) if args.quick else range(1000, 5000, 500)
    noises, seeds = (0.0, 0.02), (1, 2)
    print('SDOF cases (windows of 1000 samples from', list(starts), ')')
    print(f'{"case":18s} {"closed p=9 max":>14s} {"refined max":>12s} '
          + ' '.join(f'{"choice @" + format(nz, ".0%"):>12s}' for nz in noises))
    total_ok, total_n = dict.fromkeys(noises, 0), dict.fromkeys(noises, 0)

    def add(label, ok, n, cf='', ex=''):
        for nz in noises:
            total_ok[nz] += ok[nz]
            total_n[nz] += n[nz]
        print(f'{label:18s} {cf:>14s} {ex:>12s} '
              + ' '.join(f'{str(ok[nz]) + "/" + str(n[nz]):>12s}' for nz in noises))
    for name, cf, ex, ok, n, off in sdof_cases(starts, noises, seeds):
        add(name, ok, n, f'{max(cf):.2e}', f'{max(ex):.2e}')
        for noise in noises:
            e = [v for nz, v in off if nz == noise]
            if e:
                print(f'{"":18s} offset x0 error at {noise:.0%} noise: median {np.median(e):.2e},'
                      f' max {max(e):.2e} ({len(e)} windows)')
    add('paper SDOF (pwl)', *paper_sdof(starts, noises, seeds))
    add('paper 3-DOF links', *paper_mdof3(range(500, 4500, 500) if not args.quick
                                          else range(500, 4500, 2000), noises, seeds))
    for nz in noises:
        print(f'model choice correct at {nz:.0%} noise: {total_ok[nz]}/{total_n[nz]} = '
              f'{total_ok[nz] / total_n[nz]:.1%}')
    print('3-DOF chain mixing types (closed form p = 9, refined; max relative error):')
    for name, (c, e) in chain().items():
        print(f'  {name} ({CHAIN[name][0]}): closed {c:.2e}, refined {e:.2e}')
    res = cost(3 if args.quick else 7)
    for pol, (a, s, r) in res.items():
        what = 'refined (exact)' if pol else 'closed form'
        print(f'window cost, {what}: asymmetric {a * 1e3:.2f} ms, symmetric {s * 1e3:.2f} ms, '
              f'ratio {r:.2f}')


if __name__ == '__main__':
    main()
