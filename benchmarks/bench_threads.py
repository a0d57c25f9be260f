#!/usr/bin/env python3
"""BLAS threads: the library default (one per core) against one thread, side by side.

The nodes and tools limit BLAS/LAPACK to one thread (``blas_threads``, ``--blas-threads``;
:mod:`pwl_identifier.threads`). This measures why, on the paper's 3-DOF case (joint scheme):

* ``lstsq``: one bare ``numpy.linalg.lstsq`` of the joint design matrix at N = 1000;
* ``identify``: ``identify(..., scheme='joint')`` on N = 20 000 samples;

each in one process with the default threads and with one thread (interleaved rounds), and with
``--procs P`` in P processes at once (as P nodes on one machine would run), each either with
the default threads or limited to one. Printed: medians and the ratio default / one thread.

Run: ``.venv/bin/python benchmarks/bench_threads.py [--repeat N] [--procs 2]``
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _problem(n):
    from pwl_identifier import SampleData, load_description
    from pwl_identifier.method.dpe import Problem, _design, _link_block
    from pwl_identifier.method.parameters_file import load_parameters_file
    from pwl_sim import excitation_from_parameters, simulate
    path = ROOT / 'config' / 'mdof3_paper.yaml'
    params = load_parameters_file(path)
    desc = load_description(path)
    sim = simulate(desc, duration=(n + 600) / params['rate_hz'], rate_hz=params['rate_hz'],
                   excitation=excitation_from_parameters(params, desc))
    w = slice(500, 500 + n)
    data = SampleData(sim.acceleration[w], sim.velocity[w], sim.displacement[w], sim.force[w])
    prob = Problem(data, desc)
    blocks = [_link_block(prob, lk, 9) for lk in range(len(desc.links))]
    Ab, _ = _design(prob, 9, list(range(desc.n_dofs)), list(range(len(desc.links))), blocks,
                    prob.u.T.reshape(-1))
    return desc, data, np.ascontiguousarray(Ab[:, :-1]), np.ascontiguousarray(Ab[:, -1])


def _cases():
    from pwl_identifier import identify
    _, _, A, b = _problem(1000)
    desc, data, _, _ = _problem(20000)
    return {'lstsq 3-DOF joint N=1000': lambda: np.linalg.lstsq(A, b, rcond=None),
            'identify 3-DOF joint N=20000': lambda: identify(data, desc, order=9,
                                                             scheme='joint')}


def _time(fn, n):
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def one_process(repeat, rounds=5):
    """Medians (s) per case and thread setting, in interleaved rounds in this process."""
    from threadpoolctl import threadpool_limits
    import scipy.linalg  # noqa: F401 - load scipy's BLAS too
    cases = _cases()
    times = {(c, t): [] for c in cases for t in ('default', '1')}
    for fn in cases.values():
        fn()
    for _ in range(rounds):
        for name, fn in cases.items():
            times[(name, 'default')] += _time(fn, max(1, repeat // rounds))
            with threadpool_limits(limits=1, user_api='blas'):
                times[(name, '1')] += _time(fn, max(1, repeat // rounds))
    return {k: float(np.median(v)) for k, v in times.items()}


def _worker(args):
    threads, repeat, start = args
    from pwl_identifier.threads import limit_blas_threads
    limit_blas_threads(threads)
    cases = _cases()
    for fn in cases.values():
        fn()
    start.wait()
    return {name: float(np.median(_time(fn, repeat))) for name, fn in cases.items()}


def many_processes(procs, repeat):
    """Per thread setting: the medians of ``procs`` processes running the cases at once."""
    out = {}
    for threads in (0, 1):              # 0: the library default
        ctx = mp.get_context('spawn')
        with ctx.Manager() as mgr:
            start = mgr.Barrier(procs)
            with ctx.Pool(procs) as pool:
                res = pool.map(_worker, [(threads, repeat, start)] * procs)
        for name in res[0]:
            out[(name, 'default' if threads == 0 else '1')] = float(
                np.median([r[name] for r in res]))
    return out


def report(title, med):
    print(title)
    print(f'{"case":<32}{"default threads":>17}{"1 thread":>12}{"default / 1":>13}')
    for name in dict.fromkeys(k[0] for k in med):
        d, one = med[(name, 'default')], med[(name, '1')]
        print(f'{name:<32}{d * 1e3:>14.2f} ms{one * 1e3:>9.2f} ms{d / one:>13.2f}')


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeat', type=int, default=40, help='runs per case and setting')
    ap.add_argument('--procs', type=int, default=2,
                    help='processes at once for the second table (0: skip it)')
    args = ap.parse_args(argv)
    from threadpoolctl import threadpool_info
    import scipy.linalg  # noqa: F401
    libs = ', '.join(f"{i['internal_api']} {i['num_threads']} threads"
                     for i in threadpool_info() if i['user_api'] == 'blas')
    print(f'BLAS libraries (default threads): {libs}; {mp.cpu_count()} CPUs')
    report('one process, interleaved rounds (median):', one_process(args.repeat))
    if args.procs > 1:
        report(f'{args.procs} processes at once (median of their medians):',
               many_processes(args.procs, args.repeat))


if __name__ == '__main__':
    main()
