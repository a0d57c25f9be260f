"""The worker processes of :class:`pwl_identifier.io.offline.BagStream` with ``jobs > 1``:
their initialiser, a task (consecutive windows fitted after the window before them), and the
knot-hint chain the parent checks window by window (see :mod:`pwl_identifier.io.offline`).

Every worker limits its BLAS threads (:func:`pwl_identifier.threads.limit_blas_threads`) and
ignores SIGINT (Ctrl-C is the parent's to handle).
"""
from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing
import signal

from pwl_identifier.threads import limit_blas_threads
from pwl_identifier.stream.windows import WindowedIdentifier

__all__ = ['HINT_RTOL', 'knot_hint', 'set_knot_hint', 'gate', 'same_hint', 'fit_batch',
           'worker_pool']

#: Knot hints this close (relative) are the same knots: a window fitted in a worker with a
#: hint that close to the one the windows before it give is kept, else refitted in process.
HINT_RTOL = 1e-9


# The WindowedIdentifier's two pieces of state a window takes from the ones before it. They
# are private to windows.py; this module reads and sets them here only.
def knot_hint(wi: WindowedIdentifier) -> dict:
    """A copy of the knot hint ``wi`` fits its next window with."""
    return dict(wi._knot_hint)


def set_knot_hint(wi: WindowedIdentifier, hint: dict) -> None:
    """Make ``hint`` the knot hint ``wi`` fits its next window with."""
    wi._knot_hint = dict(hint)


def gate(wi: WindowedIdentifier, est) -> None:
    """Pass ``est`` (fitted in a worker, gate off) through ``wi``'s data-quality gate."""
    est.mse_ratio, est.suspect = math.nan, None
    wi._gate(est)


def same_hint(a: dict, b: dict, rtol: float = HINT_RTOL) -> bool:
    """Whether two knot hints are the same knots (to ``rtol``)."""
    return a.keys() == b.keys() and all(abs(a[k] - b[k]) <= rtol * abs(b[k]) for k in a)


_WORKER: dict = {}


def _die_with_parent() -> None:
    """Linux: SIGTERM this process when its parent dies (a worker must not outlive a parent
    killed hard; forked workers hold the task pipe open themselves, so they would wait on it
    forever)."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)     # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _worker_init(desc, window, hop, kwargs, blas_threads):
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # Ctrl-C is the parent's to handle
    _die_with_parent()
    limit_blas_threads(blas_threads)
    # the gate is the parent's (it needs every window before): off here
    _WORKER['wi'] = WindowedIdentifier(desc, window=window, hop=hop, max_mse_ratio=0.0,
                                       **kwargs)


def fit_batch(prev, windows):
    """Fit ``windows`` (consecutive :class:`PendingWindow`) in order after ``prev`` (the window
    before them, or None); per window ``(estimate, hint before, hint after)``."""
    wi = _WORKER['wi']
    wi.reset()
    if prev is not None:
        wi.fit(prev)                    # seeds the knot hint as the window before would
    out = []
    for pw in windows:
        if pw.index == 0:               # a run's first window (the stream reset before it)
            wi.reset()
        before = knot_hint(wi)
        est = wi.fit(pw)
        out.append((est, before, knot_hint(wi)))
    return out


def worker_pool(jobs: int, desc, window: int, hop: int, kwargs: dict,
                blas_threads: int) -> cf.ProcessPoolExecutor:
    """``jobs`` worker processes (forked where the platform can), each with a
    :class:`WindowedIdentifier` of ``desc`` (``window``, ``hop``, ``kwargs``) and its gate off
    (the gate is the parent's)."""
    ctx = multiprocessing.get_context(
        'fork' if 'fork' in multiprocessing.get_all_start_methods() else 'spawn')
    return cf.ProcessPoolExecutor(
        jobs, mp_context=ctx, initializer=_worker_init,
        initargs=(desc, window, hop, kwargs, blas_threads))
