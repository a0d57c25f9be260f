"""The node's model choice: which spring type the data support, on one window per period (no
ROS here).

:class:`PeriodicSpringChoice` runs
:meth:`pwl_identifier.stream.windows.WindowedIdentifier.compare_springs` (linear, symmetric,
bilinear or asymmetric, by the BIC on the exact basis) on a window at most once per
``period_s`` of wall time, from the fitting thread once the window's estimate is published and
no other window waits (:class:`pwl_identifier.stream.worker.FitWorker`'s ``idle``), so that it
never delays an estimate; it keeps the newest comparison for ``/diagnostics``.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

from pwl_identifier.method.data import IdentificationError

__all__ = ['SpringChoiceRecord', 'PeriodicSpringChoice']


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

    Thread-safe: :meth:`__call__` runs in the fitting thread, :meth:`latest` in the node's.
    """

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic):
        self.period_s = float(period_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: SpringChoiceRecord | None = None
        self._last_at = -math.inf

    def __call__(self, windowed, pw, est) -> None:
        """The ``idle`` hook of the fitting thread: compare on window ``pw`` when due."""
        now = self._clock()
        if not self.period_s > 0 or not est.ok or now - self._last_at < self.period_s:
            return
        self._last_at = now
        try:
            choices, error = windowed.compare_springs(pw), None
        except (IdentificationError, ValueError, ArithmeticError) as exc:
            choices, error = {}, str(exc)
        with self._lock:
            self._latest = SpringChoiceRecord(int(pw.t_end_ns), choices, error, self._clock())

    def latest(self) -> SpringChoiceRecord | None:
        """The newest comparison (None before the first)."""
        with self._lock:
            return self._latest

    def clear(self) -> None:
        """Forget the comparisons (a restarted window: the next one is due at once)."""
        with self._lock:
            self._latest = None
            self._last_at = -math.inf
