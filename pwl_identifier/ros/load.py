"""What the identifier node needs to tell whether it keeps up (no ROS here).

:class:`LoadMonitor` collects, between two reports, the true lags from a sample's stamp to the
publication of its estimate, the largest lag of a message at its callback, the least one (the
clock offset of the stamps), the messages lost (gaps in the writers' publication sequence
numbers, the rmw message-lost event), and makes the ``load`` status of ``/diagnostics`` from
them (:func:`load_report`). Times in ns of the node's clock.
Thread-safe where the fitting thread adds (:meth:`published`).
"""
from __future__ import annotations

import math
import threading
from collections import deque
from typing import Iterable, Mapping

from pwl_identifier.ros.diagnostics import ERROR, OK, WARN, Report, format_value

__all__ = ['LoadMonitor', 'load_report', 'LOAD_CAUSES', 'CLOCK_MISMATCH_S']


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


#: causes of losses for want of speed (``load_report``'s ``losses``): kind -> text
LOAD_CAUSES = {
    'never_received': 'messages never received (rmw message-lost event): the writer gave them '
                      'up before a repair got through (a lossy link, or a writer history '
                      'shorter than the repair takes) or the reader queue overflowed',
    'late_topic': 'late topic: samples dropped waiting for a topic that arrives late',
    'lost_messages': 'lost messages: gaps in the publication sequence (messages that never '
                     'reached the callback: the reader queue overflowed or the transport lost '
                     'them)',
    'skipped_windows': 'windows skipped: the fitting thread fell behind',
}
#: a lag beyond this (s), or a sample stamped this far ahead, is a clock mismatch, not load
CLOCK_MISMATCH_S = 3600.0


def _percentile(sorted_values, q: float) -> float:
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def load_report(lags_s: Iterable[float], *, max_lag_s: float,
                pending_lag_s: float = math.nan, input_lag_s: float = math.nan,
                losses: Mapping[str, tuple] | None = None,
                skipped_by_design: bool = False, clock_offset_s: float = math.nan) -> Report:
    """Whether the node keeps up with its input, over the last period.

    Parameters
    ----------
    lags_s : iterable of float
        True lags of the estimates published since the last report: the node's clock at
        publication minus the stamp of the window's newest sample, s (it includes the wait in
        the DDS reader queue, the alignment and the fit).
    max_lag_s : float
        A lag above this (s) is reported (WARN): the node falls behind its input.
    pending_lag_s : float
        Age (same clock) of the oldest window completed and not yet published, s: a fit slower
        than the input shows here before its estimate comes out.
    input_lag_s : float
        Largest lag of a message's newest sample at its callback since the last report, s (the
        DDS queue wait alone).
    losses : mapping of kind to (count, samples, message), optional
        Losses for want of speed since the last report, kinds of :data:`LOAD_CAUSES`: ERROR.
    skipped_by_design : bool
        Skipped windows were asked for (``latest_only``): WARN, not ERROR.

    clock_offset_s : float
        The smallest (node clock - newest sample stamp) of any message at its callback. Beyond
        :data:`CLOCK_MISMATCH_S` either way the stamps are not in the node's clock (a simulator
        starting at t = 0, a bag replayed without ``/clock``): every lag is then measured from
        that least-delayed message (a lower bound of the true lag), and the values say so.
    """
    lags = sorted(float(v) for v in lags_s if math.isfinite(v))
    values = {'lag_limit_s': format_value(float(max_lag_s)),
              'estimates_since_report': str(len(lags))}
    lags, pending_lag_s, input_lag_s = _lag_reference(values, lags, pending_lag_s, input_lag_s,
                                                      clock_offset_s)
    values.update(_lag_values(lags, pending_lag_s, input_lag_s))
    reasons = _lag_reasons(lags, pending_lag_s, input_lag_s, max_lag_s)
    level = WARN if reasons else OK
    errors = []
    for kind, item in (losses or {}).items():
        loss = _loss(kind, item, skipped_by_design, values)
        if loss is not None:
            lv, text = loss
            level = max(level, lv)
            (errors if lv == ERROR else reasons).append(text)
    reasons = errors + reasons
    msg = '; '.join(reasons) if reasons else 'keeping up' + (
        f' (lag p99 {_percentile(lags, 0.99) * 1e3:.3g} ms)' if lags else '')
    return Report(level, msg, values)


def _lag_reference(values: dict, lags: list, pending_lag_s: float, input_lag_s: float,
                   clock_offset_s: float) -> tuple[list, float, float]:
    """The lags measured from the sample stamps, or, when the stamps are in another time base
    (beyond :data:`CLOCK_MISMATCH_S`), from the least-delayed message; says which in
    ``values``."""
    if math.isfinite(clock_offset_s) and abs(clock_offset_s) > CLOCK_MISMATCH_S:
        values['clock_offset_s'] = f'{clock_offset_s:.9g}'
        values['lag_reference'] = ('the least-delayed message (sample stamps are not in this '
                                   "node's clock)")
        return ([v - clock_offset_s for v in lags], pending_lag_s - clock_offset_s,
                input_lag_s - clock_offset_s)
    values['lag_reference'] = "the sample stamps (this node's clock)"
    return lags, pending_lag_s, input_lag_s


def _lag_values(lags: list, pending_lag_s: float, input_lag_s: float) -> dict:
    """Percentiles of the estimate lags, the oldest unpublished window, the input lag, ms."""
    values = {}
    if lags:
        values.update(lag_ms_p50=f'{_percentile(lags, 0.5) * 1e3:.3f}',
                      lag_ms_p99=f'{_percentile(lags, 0.99) * 1e3:.3f}',
                      lag_ms_max=f'{lags[-1] * 1e3:.3f}')
    for key, v in (('pending_lag_ms', pending_lag_s), ('input_lag_ms_max', input_lag_s)):
        if math.isfinite(v):
            values[key] = f'{v * 1e3:.3f}'
    return values


def _lag_reasons(lags: list, pending_lag_s: float, input_lag_s: float,
                 max_lag_s: float) -> list[str]:
    """One reason (WARN) listing every lag above ``max_lag_s``, or none."""
    over = [(name, v) for name, v in (('estimate lag', lags[-1] if lags else math.nan),
                                      ('oldest unpublished window', pending_lag_s),
                                      ('input lag', input_lag_s))
            if math.isfinite(v) and v > max_lag_s]
    if not over:
        return []
    listed = ', '.join(f'{name} {v:.3g} s' for name, v in over)
    return [f'falling behind the input: {listed} > {max_lag_s:.3g} s (max_lag_windows)']


def _loss(kind: str, item, skipped_by_design: bool, values: dict) -> tuple[int, str] | None:
    """Level and reason of one kind of loss ``(count, samples, message)``; None if none was
    lost. Windows skipped by design (``latest_only``) are a WARN, every other loss an ERROR."""
    item = tuple(item)
    count, samples, message = item + (0, 0, '')[len(item):]
    if not count:
        return None
    text = LOAD_CAUSES.get(kind, kind)
    design = kind == 'skipped_windows' and skipped_by_design
    what = f'{count}x' + (f', {samples} samples' if samples else '')
    values[f'lost_since_report.{kind}'] = str(samples or count)
    return (WARN if design else ERROR,
            f'{text} ({what}' + (f', last: {message}' if message else '')
            + (', latest_only is on' if design else '') + ')')
