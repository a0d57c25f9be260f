"""Fit completed windows in a thread of their own, so that the receive path never waits (no
ROS here).

:class:`FitWorker` takes the windows :meth:`~pwl_identifier.stream.windows.WindowedIdentifier.push`
returns unfitted, fits them in order, hands each estimate to ``publish`` and then -- after the
estimate is out, so that it adds nothing to its latency -- runs the window's order check
(:meth:`~pwl_identifier.stream.windows.WindowedIdentifier.check_order`) and hands the checked
estimate, a new object, to ``checked``: an estimate handed to ``publish`` is never changed
afterwards. Last, when no other window waits, ``idle(windowed, window, estimate)`` (optional):
the node's periodic model choice (:class:`pwl_identifier.stream.choice.PeriodicSpringChoice`).
"""
from __future__ import annotations

import threading
from collections import deque
from typing import Callable

__all__ = ['FitWorker']


class FitWorker:
    """One fitting thread and its queue.

    Parameters
    ----------
    publish : callable
        ``publish(estimate, rx)`` for every window fitted by the current windowed identifier
        (``rx``: what :meth:`hand_over` was given with it, e.g. the receipt time).
    current : callable
        ``current()`` is the windowed identifier in use: windows of an older one (before a
        settings change) are fitted and dropped.
    checked : callable
        ``checked(estimate, checked_estimate)`` after the order check of a published estimate.
    on_error : callable
        ``on_error(exc)`` for anything a fit raised (the thread survives it).
    max_queued : int
        Windows waiting beyond this many are skipped, the oldest first.
    idle : callable, optional
        ``idle(windowed, pending_window, estimate)`` after a window's estimate (and its order
        check) when no other window waits: work that must never delay an estimate.
    """

    def __init__(self, publish: Callable, current: Callable, checked: Callable,
                 on_error: Callable, max_queued: int = 100, idle: Callable | None = None):
        self._publish, self._current, self._checked = publish, current, checked
        self._idle = idle
        self._on_error = on_error
        self.max_queued = int(max_queued)
        self.skipped = 0
        self.busy = False
        #: Stamp of the newest sample of the window being fitted (None: idle).
        self.fitting_t_end = None
        self._queue: deque = deque()
        self._stopping = False
        self._work = threading.Condition()
        self._thread = threading.Thread(target=self._loop, name='pwl_fit', daemon=True)
        self._thread.start()

    def hand_over(self, windowed, pending, rx, latest_only: bool = False) -> None:
        """Queue the windows ``pending`` of ``windowed``; with ``latest_only`` only the newest
        unfitted window is kept (the others skipped)."""
        with self._work:
            for pw in pending:
                self._queue.append((windowed, pw, rx))
            limit = 1 if latest_only else self.max_queued
            while len(self._queue) > limit:
                self._queue.popleft()
                self.skipped += 1
            self._work.notify()

    @property
    def queued(self) -> int:
        """Windows waiting or being fitted."""
        return len(self._queue) + (1 if self.busy else 0)

    def pending_ends(self) -> list:
        """Stamps of the newest samples of the windows waiting or being fitted."""
        with self._work:
            ends = [pw.t_end_ns for _w, pw, _rx in self._queue]
        t = self.fitting_t_end
        return ends + ([t] if t is not None else [])

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the thread (the window being fitted is finished first)."""
        with self._work:
            self._stopping = True
            self._work.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=timeout)

    def _loop(self):
        while True:
            with self._work:
                while not self._queue and not self._stopping:
                    self._work.wait()
                if self._stopping:
                    return
                windowed, pw, rx = self._queue.popleft()
                self.busy = True
                self.fitting_t_end = pw.t_end_ns
            try:
                self._fit(windowed, pw, rx)
            except Exception as exc:  # noqa: BLE001 - the worker must survive anything
                self._on_error(exc)
            finally:
                self.busy = False
                self.fitting_t_end = None

    def _fit(self, windowed, pw, rx):
        est = windowed.fit(pw)
        if windowed is not self._current():         # from before a settings change
            return
        self._publish(est, rx)
        if windowed.order_check and windowed.defer_order_check and est.ok:
            self._checked(est, windowed.check_order(pw, est))
        if self._idle is not None and not self._queue:
            self._idle(windowed, pw, est)
