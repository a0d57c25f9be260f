"""Model choice over a stream: which spring type the data support, on one window per period
in the node, and on the windows of aligned runs offline (no ROS here).

:class:`PeriodicSpringChoice` runs
:meth:`pwl_identifier.stream.windows.WindowedIdentifier.compare_springs` (linear, symmetric,
bilinear or asymmetric, by the BIC on the exact basis) on a window at most once per
``period_s`` of wall time. The fitting thread offers it each window once that window's
estimate is published and no other window waits
(:class:`pwl_identifier.stream.worker.FitWorker`'s ``idle``); the comparison itself (0.02 s
for an SDOF window, 0.5-3 s for the paper's 3-DOF one) runs in a thread of its own, so that it
never holds up an estimate; a window offered while one is being compared is not compared. The
newest comparison is kept for ``/diagnostics``.

:func:`compare_runs` compares the windows of aligned runs (``pwl_identify --compare-springs``);
:func:`choice_json` and :func:`choice_table` write its result.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pwl_identifier.method.data import IdentificationError, SampleData
from pwl_identifier.method.spring_choice import compare_springs

__all__ = ['SpringChoiceRecord', 'PeriodicSpringChoice', 'compare_runs', 'choice_json',
           'choice_table']


@dataclass(frozen=True)
class SpringChoiceRecord:
    """One comparison: the window's newest stamp (ns), ``{link: SpringComparison}`` or, when
    the window could not be compared, ``error``; ``at`` is the wall clock (s) it was made."""

    t_end_ns: int
    choices: dict
    error: str | None
    at: float


class PeriodicSpringChoice:
    """Compare spring types on at most one window per ``period_s`` (0: never).

    Thread-safe: :meth:`__call__` runs in the fitting thread, the comparison in a thread of
    its own (``threaded``; else in the caller's), :meth:`latest` in the node's.
    """

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic,
                 threaded: bool = True):
        self.period_s = float(period_s)
        self._clock = clock
        self._threaded = threaded
        self._lock = threading.Lock()
        self._latest: SpringChoiceRecord | None = None
        self._last_at = -math.inf
        self._generation = 0
        self._busy: threading.Thread | None = None

    def __call__(self, windowed, pw, est) -> None:
        """The ``idle`` hook of the fitting thread: compare on window ``pw`` when due."""
        now = self._clock()
        with self._lock:
            if not self.period_s > 0 or not est.ok or now - self._last_at < self.period_s:
                return
            if self._busy is not None and self._busy.is_alive():
                return
            self._last_at = now
            job = (windowed, pw, self._generation)
            if self._threaded:
                self._busy = threading.Thread(target=self._compare, args=job,
                                              name='pwl_spring_choice', daemon=True)
                self._busy.start()
                return
        self._compare(*job)

    def _compare(self, windowed, pw, generation) -> None:
        try:
            choices, error = windowed.compare_springs(pw), None
        except (IdentificationError, ValueError, ArithmeticError) as exc:
            choices, error = {}, str(exc)
        with self._lock:
            if generation == self._generation:        # not from before a restart
                self._latest = SpringChoiceRecord(int(pw.t_end_ns), choices, error,
                                                  self._clock())

    def wait(self, timeout: float | None = None) -> None:
        """Wait for a comparison in progress (tests, shutdown)."""
        with self._lock:
            thread = self._busy
        if thread is not None:
            thread.join(timeout)

    def latest(self) -> SpringChoiceRecord | None:
        """The newest comparison (None before the first)."""
        with self._lock:
            return self._latest

    def clear(self) -> None:
        """Forget the comparisons (a restarted window: the next one is due at once; one in
        progress is dropped when it ends)."""
        with self._lock:
            self._latest = None
            self._last_at = -math.inf
            self._generation += 1


def compare_runs(runs, desc, window: int, hop: int, *, start=None, count=None,
                 order: int = 9, max_windows: int = 50) -> list:
    """:func:`compare_springs` on the windows of aligned runs (``pwl_identify
    --compare-springs``): ``[(window index, t_end_ns, {link: SpringComparison} or error
    string), ...]``; ``start``/``count``: one window of the concatenated runs. At most
    ``max_windows`` windows, evenly spread."""
    fields = ('acceleration', 'velocity', 'displacement', 'force')
    spans = []
    if start is not None:
        cat = [r for r in runs if len(r)]
        arr = [np.concatenate([getattr(r, f) for r in cat]) for f in fields]
        t = np.concatenate([r.t_ns for r in cat])
        spans.append((arr, t, slice(start, start + count)))
    else:
        for r in runs:
            arr = [getattr(r, f) for f in fields]
            for i in range(0, len(r) - window + 1, hop):
                spans.append((arr, r.t_ns, slice(i, i + window)))
    if len(spans) > max_windows:
        spans = [spans[int(j)] for j in np.linspace(0, len(spans) - 1, max_windows)]
    out = []
    for k, (arr, t, sl) in enumerate(spans):
        data = SampleData(*(a[sl] for a in arr), t[sl] * 1e-9)
        try:
            res = compare_springs(data, desc, order=order)
        except (IdentificationError, ValueError) as e:
            res = str(e)
        out.append((k, int(t[sl][-1]), res))
    return out


def _finite(v):
    return v if isinstance(v, (int, float)) and math.isfinite(v) else None


def choice_json(choice) -> list:
    """JSON-safe form of :func:`compare_runs`'s result."""
    out = []
    for k, t_end, res in choice:
        if isinstance(res, str):
            out.append({'window': k, 't_end_ns': t_end, 'error': res})
            continue
        links = {}
        for name, c in res.items():
            d = c.to_dict()
            d['delta_bic'] = _finite(d['delta_bic'])
            for cand in d['candidates']:
                cand['bic'] = _finite(cand['bic'])
                cand['params'] = {p: _finite(v) for p, v in cand['params'].items()}
            links[name] = d
        out.append({'window': k, 't_end_ns': t_end, 'links': links})
    return out


def choice_table(choice) -> str:
    """One line per window and link: the type the window supports, how strongly."""
    lines = ['spring type supported by each window (BIC on the exact basis):']
    for k, t_end, res in choice:
        if isinstance(res, str):
            lines.append(f'  window {k} (ends {t_end * 1e-9:.3f} s): not compared: {res}')
            continue
        for c in res.values():
            lines.append(f'  window {k} (ends {t_end * 1e-9:.3f} s): {c.summary}')
    return '\n'.join(lines)
