"""Identify a fleet of bags in parallel, on a Dask cluster (``dask.distributed``) or in-process.

:func:`identify_fleet` maps the offline identification of ``pwl_identify`` (the node's windows
and code path, :class:`pwl_identifier.io.offline.BagStream`) over bags, one task per bag,
and gathers one table: a row per window of every bag (:data:`COLUMNS` first, then one column
per parameter and ``<parameter>.se`` per standard error). Rows come in the order of the bags,
then of the windows, whatever the workers' order: a run on a cluster gives the table of a run
in one process, value for value.

The scheduler is an address (``tcp://host:8786``), a ``distributed.Client``, or ``None`` (in
this process, no Dask needed). Dask is an optional extra: ``pip install "dask[distributed]"``.
Every task limits its worker's BLAS threads (``blas_threads``, default 1, see
:mod:`pwl_identifier.threads`): a worker process per core is the parallelism.

Running on a real cluster (the bags on storage that every worker sees, under the same path)::

    dask scheduler                                   # on one host: prints tcp://HOST:8786
    dask worker tcp://HOST:8786 --nworkers 8 --nthreads 1    # on every worker host
    pwl_fleet /data/run*/*.mcap --params desc.yaml --dask tcp://HOST:8786 --csv fleet.csv

Each worker host needs this package (and numpy, scipy, mcap) installed in the Python the worker
runs. The command-line tool is ``pwl_fleet`` (:mod:`pwl_identifier.cli.fleet`).
"""
from __future__ import annotations

import math
import os
from typing import Iterable, Mapping

from pwl_identifier.contract import TOOL_DEFAULTS, SettingsError, validate_settings
from pwl_identifier.io.batch import windows_json
from pwl_identifier.errors import InputError
from pwl_identifier.io.offline import BagStream
from pwl_identifier.method.system import SystemDescription

__all__ = ['COLUMNS', 'identify_fleet', 'fleet_settings', 'identify_one', 'FleetError']

#: Leading columns of the table (then parameters and their standard errors, ``<name>.se``).
COLUMNS = ('bag', 'window', 't_start', 't_end', 'n_samples', 'ok', 'trusted', 'mse_percent',
           'error')


class FleetError(ValueError):
    """Invalid fleet settings (the message names the setting)."""


def fleet_settings(desc: SystemDescription, flat: Mapping | None = None, **overrides) -> dict:
    """The identification settings of ``pwl_identify`` from a parameters file's values
    (``flat``) and keyword overrides (None ignored), validated."""
    s = {k: (flat or {}).get(k, v) for k, v in TOOL_DEFAULTS.items()}
    s.update({k: v for k, v in overrides.items() if v is not None})
    unknown = set(s) - set(TOOL_DEFAULTS)
    if unknown:
        raise FleetError(f'unknown setting(s) {sorted(unknown)} (settings: '
                         f'{sorted(TOOL_DEFAULTS)})')
    try:
        validate_settings(desc, s)
    except SettingsError as exc:
        raise FleetError(f'invalid setting {exc}') from None
    return s


def _rows(bag: str, windows: list) -> list[dict]:
    rows = []
    for w in windows:
        row = {'bag': bag, 'window': w['index'], 't_start': w['t_start'], 't_end': w['t_end'],
               'n_samples': w['n_samples'], 'ok': 'error' not in w,
               'trusted': bool(w.get('trusted', False)),
               'mse_percent': w.get('mse_percent'), 'error': w.get('error')}
        for k, v in w['parameters'].items():
            row[k] = v
        for k, v in w['std_errors'].items():
            row[f'{k}.se'] = v
        rows.append(row)
    return rows


def identify_one(bag: str, desc: SystemDescription, settings: dict, namespace=None,
                 blas_threads: int = 1) -> list[dict]:
    """One task: the table rows of one bag (a row with ``error`` when the bag is unusable)."""
    from pwl_identifier.threads import limit_blas_threads
    limit_blas_threads(blas_threads)
    try:
        stream = BagStream(os.fspath(bag), desc, settings, namespace=namespace)
        rows = _rows(os.fspath(bag), windows_json(list(stream)))
    except Exception as exc:  # noqa: BLE001 - one bad bag must not stop the fleet
        from pwl_identifier.io.bag import BagError
        what = str(exc) if isinstance(exc, (InputError, BagError, OSError, ValueError)) \
            else f'{exc.__class__.__name__}: {exc}'
        return [_error_row(bag, what)]
    if stream.truncated:        # its complete chunks identified; what was lost, said
        rows.append(_error_row(bag, stream.truncated))
    return rows


def _error_row(bag, what: str) -> dict:
    return {'bag': os.fspath(bag), 'window': None, 't_start': None, 't_end': None,
            'n_samples': 0, 'ok': False, 'trusted': False, 'mse_percent': None, 'error': what}


def identify_fleet(bags: Iterable, desc: SystemDescription, settings: dict | None = None, *,
                   scheduler=None, namespace=None, blas_threads: int = 1) -> list[dict]:
    """Identify every bag, window by window; one table (a list of rows, one dict per window).

    Parameters
    ----------
    bags : iterable of path
        The ``.mcap`` bags (each the four sample topics of one system of ``desc``).
    desc : SystemDescription
        The system (the same for every bag).
    settings : dict, optional
        Identification settings (:func:`fleet_settings`; default: ``pwl_identify``'s).
    scheduler : str or distributed.Client, optional
        Where to run: a Dask scheduler's address, a client, or None (in this process).
    namespace : str, optional
        Read the sample topics of this namespace.
    blas_threads : int
        BLAS threads per worker process (0: the library default).

    Returns
    -------
    list of dict
        Rows in bag order, then window order: :data:`COLUMNS`, the parameters (SI units) and
        their standard errors (``<name>.se``); a bag that could not be identified gives one row
        with ``ok`` False and its ``error``.
    """
    bags = [os.fspath(b) for b in bags]
    if settings is None:
        settings = fleet_settings(desc)
    if scheduler is None:
        parts = [identify_one(b, desc, settings, namespace, blas_threads) for b in bags]
    else:
        try:
            from distributed import Client
        except ImportError:
            raise FleetError('running on Dask needs dask.distributed: '
                             'pip install "dask[distributed]"') from None
        own = not isinstance(scheduler, Client)
        client = Client(scheduler) if own else scheduler
        try:
            futures = client.map(identify_one, bags, desc=desc, settings=settings,
                                 namespace=namespace, blas_threads=blas_threads, pure=False)
            parts = client.gather(futures)
        finally:
            if own:
                client.close()
    return [row for part in parts for row in part]


def table_columns(rows: list[dict]) -> list[str]:
    """Column names of a table: :data:`COLUMNS`, then every other key in order of appearance."""
    cols = list(COLUMNS)
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def same_tables(a: list[dict], b: list[dict]) -> bool:
    """True when two tables hold the same rows and values (NaN equal to NaN)."""
    def eq(x, y):
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            return True
        return x == y
    return len(a) == len(b) and all(
        r.keys() == s.keys() and all(eq(r[k], s[k]) for k in r) for r, s in zip(a, b))
