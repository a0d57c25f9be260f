"""What the identifier node needs to tell whether it keeps up (no ROS here).

:class:`LoadMonitor` collects, between two reports, the true lags from a sample's stamp to the
publication of its estimate, the largest lag of a message at its callback, the least one (the
clock offset of the stamps), the messages lost (gaps in the writers' publication sequence
numbers, the rmw message-lost event), and makes the ``load`` status of ``/diagnostics`` from
them (:func:`pwl_identifier.ros.diagnostics.load_report`). Times in ns of the node's clock.
Thread-safe where the fitting thread adds (:meth:`published`).
"""
from __future__ import annotations

import math
import threading
from collections import deque

from pwl_identifier.ros.diagnostics import Report, load_report

__all__ = ['LoadMonitor']


class LoadMonitor:
    """The ``load`` bookkeeping of one node (see the module docstring)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._lags: list = []
        self.input_lag_max_ns = None
        self.clock_offset_ns = None       # least (clock - newest stamp) of any message
        self._lost: dict = {}             # topic -> messages lost (rmw message-lost event)
        self._lost_reported: dict = {}
        self._seq: dict = {}              # topic -> last publication sequence number
        self._seq_gaps: dict = {}         # topic -> messages missing since the last report
        self._gap_wait_ns = 0             # longest reader-queue wait of a message after a gap
        self._latency: deque = deque(maxlen=1000)    # callback -> estimate published, s

    def sequence(self, topic: str, seq, received_ns, now_ns: int) -> None:
        """A message's publication sequence number (None: unknown) and reception time (wall
        clock, ns, or None): count the messages missing before it."""
        if seq is None:
            return
        last = self._seq.get(topic)
        if last is not None and seq > last + 1:
            self._seq_gaps[topic] = self._seq_gaps.get(topic, 0) + seq - last - 1
            if received_ns:
                self._gap_wait_ns = max(self._gap_wait_ns, now_ns - received_ns)
        self._seq[topic] = seq

    def arrived(self, now_ns: int, newest_stamp_ns: int) -> None:
        """A message whose newest sample is stamped ``newest_stamp_ns`` reached its callback."""
        lag = now_ns - newest_stamp_ns
        if self.input_lag_max_ns is None or lag > self.input_lag_max_ns:
            self.input_lag_max_ns = lag
        if self.clock_offset_ns is None or lag < self.clock_offset_ns:
            self.clock_offset_ns = lag

    def new_run(self) -> None:
        """Time went backwards (or the node restarted): the stamps have a new time base."""
        self.clock_offset_ns = None

    def message_lost(self, topic: str, total: int) -> None:
        self._lost[topic] = int(total)

    def published(self, now_ns: int, t_end_ns: int) -> None:
        """An estimate of a window whose newest sample is stamped ``t_end_ns`` went out."""
        with self._lock:
            self._lags.append((now_ns - t_end_ns) * 1e-9)

    def latency(self, seconds: float) -> None:
        """From the receipt of the message completing a window to its estimate published."""
        self._latency.append(seconds)

    def latency_values(self) -> dict:
        """``node_latency_ms_p50/p99/max`` over the last 1000 estimates ({} before one)."""
        if not self._latency:
            return {}
        lat = sorted(self._latency)
        return {'node_latency_ms_p50': f'{lat[len(lat) // 2] * 1e3:.3f}',
                'node_latency_ms_p99': f'{lat[min(len(lat) - 1, int(0.99 * len(lat)))] * 1e3:.3f}',
                'node_latency_ms_max': f'{lat[-1] * 1e3:.3f}'}

    def _losses(self, problems, skipped_since: int, several: set) -> dict:
        """Losses for want of speed since the last report, by cause."""
        losses = self._lost_messages(several)
        p = next((p for p in problems if p[0] == 'overflow'), None)
        if p is not None:
            losses['late_topic'] = (p[2], p[3], p[1]) if len(p) > 3 else (1, 0, p[1])
        if skipped_since > 0:
            losses['skipped_windows'] = (skipped_since, 0, '')
        return losses

    def _lost_messages(self, several: set) -> dict:
        """Messages lost before the callback: the rmw event, and publication sequence gaps
        (not on a topic with several writers: their numbers interleave)."""
        losses = {}
        lost = {c: n - self._lost_reported.get(c, 0) for c, n in self._lost.items()}
        self._lost_reported.update(self._lost)
        if any(lost.values()):
            losses['never_received'] = (sum(lost.values()), 0, ', '.join(
                f'{c}: {n} message(s)' for c, n in lost.items() if n))
        gaps, self._seq_gaps = self._seq_gaps, {}
        wait, self._gap_wait_ns = self._gap_wait_ns, 0
        gaps = {c: n for c, n in gaps.items() if n and c not in several}
        if gaps:
            losses['lost_messages'] = (sum(gaps.values()), 0, ', '.join(
                f'{c}: {n} message(s)' for c, n in gaps.items()) + (
                f'; a message after a gap had waited up to {wait * 1e-6:.0f} ms in the reader '
                f'queue' if wait > 0 else ''))
        return losses

    def report(self, now_ns: int, pending_ends, problems, skipped_since: int, *,
               several_publishers=(), max_lag_s: float, latest_only: bool) -> Report:
        """The ``load`` status since the last report.

        ``pending_ends``: stamps of the windows completed and not yet published;
        ``problems``: the input problems of the period (an ``overflow`` is a late topic);
        ``several_publishers``: topics with more than one writer (their sequence numbers
        interleave).
        """
        with self._lock:
            lags, self._lags = self._lags, []
        ends = list(pending_ends)
        pending = (now_ns - min(ends)) * 1e-9 if ends else math.nan
        inp, self.input_lag_max_ns = self.input_lag_max_ns, None
        losses = self._losses(problems, skipped_since, set(several_publishers))
        return load_report(lags, max_lag_s=max_lag_s, pending_lag_s=pending,
                           input_lag_s=math.nan if inp is None else inp * 1e-9,
                           losses=losses, skipped_by_design=latest_only,
                           clock_offset_s=math.nan if self.clock_offset_ns is None
                           else self.clock_offset_ns * 1e-9)
