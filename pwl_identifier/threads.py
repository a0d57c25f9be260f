"""How many threads the BLAS/LAPACK libraries (OpenBLAS, MKL ...) under numpy and scipy use.

OpenBLAS starts one thread per core by default. The solves of this package are small (a window
of a few thousand samples, tens of unknowns): threads gain little on them, and several
processes (nodes, tools, Dask workers) that each start a thread per core oversubscribe the cores
and make some solves 10-200x slower (issue 14; ``benchmarks/bench_threads.py`` measures it).
So the nodes and the command-line tools limit BLAS to :data:`DEFAULT_BLAS_THREADS` thread(s),
with a parameter / option to change it: ``blas_threads`` (nodes), ``--blas-threads N``
(tools); 0 leaves the libraries' own default.

The limit is set with threadpoolctl, after numpy's and scipy's BLAS are loaded (a library
loaded later keeps its default); without threadpoolctl it is not set and a warning says so.
"""
from __future__ import annotations

import warnings

__all__ = ['DEFAULT_BLAS_THREADS', 'BLAS_THREADS_HELP', 'limit_blas_threads', 'blas_threads']

#: Threads per process for BLAS/LAPACK in the nodes and tools (0: the library's default).
DEFAULT_BLAS_THREADS = 1
#: One description of the setting, for the nodes' parameter and the tools' option.
BLAS_THREADS_HELP = (f'threads of the BLAS/LAPACK library per process (default '
                     f'{DEFAULT_BLAS_THREADS}; 0: the library default, one per core)')

_LIMITERS: list = []       # the active threadpoolctl limiters (kept so the limit stays)


def limit_blas_threads(n: int = DEFAULT_BLAS_THREADS) -> bool:
    """Limit the BLAS/LAPACK thread pools of this process to ``n`` threads.

    Parameters
    ----------
    n : int
        Threads; 0 (or None) leaves the libraries' defaults.

    Returns
    -------
    bool
        True when a limit is in force, False when none was asked or threadpoolctl is missing.

    Raises
    ------
    ValueError
        For a negative ``n``.
    """
    if n is None or n == 0:
        return False
    n = int(n)
    if n < 0:
        raise ValueError(f'blas threads must be >= 0, got {n}')
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        warnings.warn('threadpoolctl is not installed: BLAS threads are not limited '
                      '(pip install threadpoolctl)', RuntimeWarning, stacklevel=2)
        return False
    import numpy  # noqa: F401 - load the BLAS libraries that the limit must reach
    import scipy.linalg  # noqa: F401
    _LIMITERS.append(threadpool_limits(limits=n, user_api='blas'))
    return True


def blas_threads() -> dict:
    """Threads of every loaded BLAS library, by its file name (empty without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return {}
    return {i['filepath'].rsplit('/', 1)[-1]: i['num_threads'] for i in threadpool_info()
            if i.get('user_api') == 'blas'}
