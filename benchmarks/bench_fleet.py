#!/usr/bin/env python3
"""A fleet of bags on Dask: a 2-worker LocalCluster against one process, same table.

Makes ``--bags`` bags of the paper's 3DOF case (``--duration`` s each at 500 Hz, 5 % noise, a
seed per bag) with ``pwl_simulate``, then identifies them all with
:func:`pwl_identifier.io.fleet.identify_fleet` (window 1000, hop 500, p = 9, the order check on,
as ``pwl_identify``) in one process and on a ``LocalCluster`` of ``--workers`` single-threaded
worker processes (started, and warmed up with one task per worker, before the timing), in
interleaved rounds. Prints the medians, the ratio (goal >= 1.7 with 2 workers) and whether the
tables are identical. BLAS is limited to one thread everywhere.

Run: ``.venv/bin/python benchmarks/bench_fleet.py [--bags 50] [--workers 2] [--rounds 3]``
"""
from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def make_bags(d: Path, n: int, duration: float):
    from pwl_sim.cli import main as simulate_main
    out = []
    for seed in range(n):
        p = d / f'mdof3_{seed:03d}.mcap'
        with contextlib.redirect_stdout(io.StringIO()):
            simulate_main(['--params', str(ROOT / 'config' / 'mdof3_paper.yaml'), '--duration',
                           str(duration), '--noise', '0.05', '--seed', str(seed), '-o',
                           str(p)])
        out.append(p)
    return out


def _busy(n):
    s = 0
    for i in range(n):
        s += i * i
    return s


def machine_parallelism(workers, n=1_000_000, tasks=8):
    """What the machine gives now: ``tasks`` pure-Python loops in one process against a pool
    of ``workers`` processes (wall-time ratio; ``workers`` on idle cores, about 1 when other
    jobs already use every core)."""
    import multiprocessing as mp
    t0 = time.perf_counter()
    for _ in range(tasks):
        _busy(n)
    t1 = time.perf_counter()
    with mp.get_context('spawn').Pool(workers) as pool:
        t2 = time.perf_counter()
        pool.map(_busy, [n] * tasks)
        t3 = time.perf_counter()
    return (t1 - t0) / (t3 - t2)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--bags', type=int, default=50)
    ap.add_argument('--duration', type=float, default=10.0, help='seconds per bag')
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--rounds', type=int, default=3)
    args = ap.parse_args(argv)
    from distributed import Client, LocalCluster

    from pwl_identifier.io.fleet import fleet_settings, identify_fleet, same_tables
    from pwl_identifier.method.parameters_file import load_description
    from pwl_identifier.threads import limit_blas_threads
    limit_blas_threads(1)
    desc = load_description(ROOT / 'config' / 'mdof3_paper.yaml')
    settings = fleet_settings(desc, scheme='sequential')
    with tempfile.TemporaryDirectory(prefix='bench_fleet_') as tmp:
        bags = make_bags(Path(tmp), args.bags, args.duration)
        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            identify_fleet(bags[:args.workers], desc, settings, scheduler=client)   # warm up
            identify_fleet(bags[:1], desc, settings)
            t_one, t_dask, same, par = [], [], True, []
            for _ in range(args.rounds):
                par.append(machine_parallelism(args.workers))
                t0 = time.perf_counter()
                one = identify_fleet(bags, desc, settings)
                t_one.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                on_dask = identify_fleet(bags, desc, settings, scheduler=client)
                t_dask.append(time.perf_counter() - t0)
                same &= same_tables(one, on_dask)
    m1, md = float(np.median(t_one)), float(np.median(t_dask))
    print(f'{args.bags} bags x {args.duration:g} s (3DOF, 500 Hz), {len(one)} windows; '
          f'medians of {args.rounds} interleaved rounds')
    print(f'  one process          {m1:7.2f} s')
    print(f'  LocalCluster x {args.workers}     {md:7.2f} s')
    print(f'  speed-up {m1 / md:.2f} (goal >= 1.7 with 2 workers); tables identical: {same}')
    print(f'  the machine meanwhile: a pool of {args.workers} processes ran plain Python loops '
          f'{float(np.median(par)):.2f} x faster than one process (load from other jobs)')


if __name__ == '__main__':
    main()
