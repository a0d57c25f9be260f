"""``pwl_fleet``: identify many bags in parallel on Dask and write one table.

Examples::

    pwl_fleet bags/*.mcap --params config/mdof3_paper.yaml                  # in this process
    pwl_fleet bags/*.mcap --params config/mdof3_paper.yaml --local 2 --csv fleet.csv
    pwl_fleet bags/*.mcap --params desc.yaml --dask tcp://scheduler:8786 --jsonl fleet.jsonl

One row per window of every bag (bag, window, times, status, parameters and standard errors),
in bag order, then window order, whichever worker ran which bag. See :mod:`pwl_identifier.io.fleet`
for running on a real cluster. Exit codes: 0 when every bag gave at least one identified window,
1 otherwise, 2 on bad input.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys

from pwl_identifier.contract import TOOL_SETTINGS, add_options
from pwl_identifier.errors import ArgumentParser, run_cli
from pwl_identifier.io.fleet import FleetError, fleet_settings, identify_fleet, table_columns
from pwl_identifier.method.parameters_file import load_parameters_file
from pwl_identifier.method.system import DescriptionError, SystemDescription
from pwl_identifier.threads import BLAS_THREADS_HELP, DEFAULT_BLAS_THREADS

PROG = 'pwl_fleet'


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description='Identify a fleet of MCAP bags (one system '
                       'description) window by window, in parallel on a Dask cluster, and write '
                       'one table.')
    p.add_argument('bags', nargs='+', metavar='BAG', help='the .mcap bags')
    p.add_argument('--params', required=True, metavar='DESCRIPTION.yaml',
                   help='ROS 2 parameters file with the system description (and optionally '
                        'the identifier settings)')
    where = p.add_mutually_exclusive_group()
    where.add_argument('--dask', metavar='SCHEDULER',
                       help='address of a Dask scheduler (tcp://host:8786)')
    where.add_argument('--local', type=int, metavar='N',
                       help='start a local Dask cluster of N worker processes')
    add_options(p)          # the identifier settings (pwl_identifier.contract.SETTINGS)
    p.add_argument('--namespace', metavar='NS', help='read the topics of this namespace')
    out = p.add_mutually_exclusive_group()
    out.add_argument('--csv', metavar='OUT.csv', help='write CSV here (default: CSV to stdout)')
    out.add_argument('--jsonl', metavar='OUT.jsonl', help='write JSON Lines here')
    p.add_argument('--blas-threads', type=int, default=DEFAULT_BLAS_THREADS, metavar='N',
                   help=BLAS_THREADS_HELP + ', per worker')
    return p


def _clean(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def write_table(rows, csv_path=None, jsonl_path=None, stream=None) -> None:
    """Write the table as CSV (``csv_path`` or ``stream``) or JSON Lines (``jsonl_path``)."""
    if jsonl_path:
        with open(jsonl_path, 'w') as f:
            for r in rows:
                f.write(json.dumps({k: _clean(v) for k, v in r.items()}, allow_nan=False) + '\n')
        return
    f = open(csv_path, 'w', newline='') if csv_path else (stream or sys.stdout)
    try:
        w = csv.DictWriter(f, fieldnames=table_columns(rows), restval='')
        w.writeheader()
        for r in rows:
            w.writerow({k: '' if _clean(v) is None else v for k, v in r.items()})
    finally:
        if csv_path:
            f.close()


def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.local is not None and args.local < 1:
        raise FleetError('--local needs at least 1 worker')
    if args.blas_threads < 0:
        raise FleetError(f'--blas-threads must be >= 0, got {args.blas_threads}')
    desc, settings = _description_and_settings(args)
    rows = _identify(args, desc, settings)
    write_table(rows, args.csv, args.jsonl)
    return _report(rows, len(args.bags))


def _description_and_settings(args):
    """The system description of ``--params`` and the identifier settings (file + options)."""
    try:
        flat = load_parameters_file(args.params, 'pwl_identifier_node')
        desc = SystemDescription.from_parameters(flat)
    except DescriptionError as exc:
        raise FleetError(str(exc)) from None
    settings = fleet_settings(desc, flat, **{k: getattr(args, k) for k in TOOL_SETTINGS
                                             if hasattr(args, k)})
    if args.window is not None and args.hop is None and 'hop' not in flat:
        settings['hop'] = max(1, args.window // 2)
    return desc, settings


def _local_cluster(n_workers: int):
    try:
        from distributed import LocalCluster
    except ImportError:
        raise FleetError('--local needs dask.distributed: '
                         'pip install "dask[distributed]"') from None
    return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                        dashboard_address=None)


def _identify(args, desc, settings) -> list:
    """The table's rows, from the scheduler of ``--dask``, a ``--local`` cluster or here."""
    cluster = _local_cluster(args.local) if args.local else None
    scheduler = cluster.scheduler_address if cluster is not None else args.dask
    try:
        return identify_fleet(args.bags, desc, settings, scheduler=scheduler,
                              namespace=args.namespace, blas_threads=args.blas_threads)
    finally:
        if cluster is not None:
            cluster.close()


def _report(rows, n_bags: int) -> int:
    """Say on stderr which bags gave no identified window; exit status 1 if any."""
    bad = sorted({r['bag'] for r in rows} - {r['bag'] for r in rows if r['ok']})
    for b in bad:
        why = next((r['error'] for r in rows if r['bag'] == b and r['error']), 'no window')
        print(f'{PROG}: {b}: not identified: {why}', file=sys.stderr)
    print(f'{PROG}: {len(rows)} windows of {n_bags} bag(s)'
          + (f', {len(bad)} not identified' if bad else ''), file=sys.stderr)
    return 1 if bad else 0


def main(argv=None) -> int:
    """Console script ``pwl_fleet`` (exit 2: bad input, 1: internal error; see `errors`)."""
    return run_cli(PROG, run, argv, input_errors=(FleetError, OSError))


if __name__ == '__main__':
    sys.exit(main())
