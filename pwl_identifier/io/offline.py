"""Streaming offline identification: a bag read, aligned and identified chunk by chunk.

:class:`BagStream` is what ``pwl_identify`` runs. It reads the bag's sample topics one MCAP
chunk at a time, in log-time order (:meth:`pwl_identifier.io.bag.BagReader.iter_samples`), pushes
them into the node's :class:`~pwl_identifier.stream.align.SampleAligner` and the aligned samples
into a :class:`~pwl_identifier.stream.windows.WindowedIdentifier`, and yields every window's
:class:`~pwl_identifier.stream.windows.WindowEstimate` in window order as soon as it is fitted.
What it holds at any time is bounded: one chunk of samples, the aligner's pending samples, one
window, and with ``jobs > 1`` a bounded number of windows in flight -- not the bag. With
``jobs = 1`` the estimates are those of the whole-bag path
(:func:`pwl_identifier.io.batch.identify_bag`)
bit for bit (``test/test_offline.py``).

``jobs > 1`` fits the windows in worker processes, in batches of consecutive windows (a
bounded number in flight), the results taken in window order. Windows are independent once
aligned but for two things a window takes from the ones before it:

* the exact-basis estimate tries the previous window's knots first (``knot_hint``; it is
  what seeds most windows of a long steady recording: 3446 of 3600 in the benchmark's hour).
  A batch is sent with the window before it, fitted first to seed the hint; the parent checks
  window by window that the hint a window was fitted with is the one the windows before it
  give (to :data:`~pwl_identifier.io.offline_workers.HINT_RTOL`) and refits in process a
  window where it is not. The knots of a refinement started from hints a rounding error
  apart agree to rounding error, not bit for bit, so ``jobs > 1`` gives the windows,
  verdicts and seeds of ``jobs = 1`` with numbers equal to rounding error (benchmark hour:
  largest relative difference of a parameter 7.6e-15), while ``jobs = 1`` and the whole-bag
  path agree bit for bit;
* the data-quality gate compares a window's residual with the recent windows': it runs in the
  parent, in window order, on the workers' results.

Every worker limits its BLAS threads (:func:`pwl_identifier.threads.limit_blas_threads`); the
workers' side is :mod:`pwl_identifier.io.offline_workers`.

:class:`WindowSummary` keeps of a window what the table and the plot's tracks need (from its
JSON record), so a long bag's table does not keep every result; :func:`write_json_document`
writes the JSON document of ``pwl_identify --json`` window by window, the same text as one
``json.dumps(doc, indent=1)``.
"""
from __future__ import annotations

import functools
import json
import math
import sys
import time
from collections import deque
from typing import Iterator

from pwl_identifier.stream.align import AlignedSamples, SampleAligner
from pwl_identifier.io.bag import BagError, open_bag
from pwl_identifier.contract import DEFAULTS, topics_for
from pwl_identifier.method.system import SystemDescription
from pwl_identifier.threads import DEFAULT_BLAS_THREADS
from pwl_identifier.io.offline_workers import (gate, knot_hint, same_hint, set_knot_hint,
                                               worker_pool)
# the task sent to the workers, looked up here when sent (a test replaces it)
from pwl_identifier.io.offline_workers import fit_batch as _fit_batch
from pwl_identifier.stream.windows import WindowedIdentifier

__all__ = ['BagStream', 'WindowSummary', 'write_json_document', 'DEFAULT_BATCH',
           'check_dof_names']

#: Windows per task sent to a worker process (plus the window before them, refitted there to
#: seed the knot hint: about 1/32 more fitting).
DEFAULT_BATCH = 32
#: The aligner's pending samples per channel (the whole-bag path's value,
#: ``identify_cli.align``'s with its block of 20000, so the same samples are dropped when a
#: topic falls silent).
_MAX_PENDING = max(DEFAULTS['max_pending'], 4 * 20000)


def check_dof_names(topics, desc: SystemDescription) -> None:
    """Raise :class:`BagError` unless every sample topic in ``topics`` (``{name:
    TopicSamples}``) names the description's DOFs (``force``: its forced DOFs)."""
    for ch, ts in topics.items():
        want = desc.forced if ch == 'force' else desc.dofs
        missing = [d for d in want if d not in ts.names]
        if missing:
            raise BagError(f"DOF names on {ts.topic} ({', '.join(ts.names) or 'none'}) do not "
                           f"match the description: missing {', '.join(missing)}")


def _identifier_kwargs(settings: dict) -> dict:
    rate = settings['sample_rate_hz']
    return dict(order=settings['order'], scheme=settings['scheme'],
                estimator=settings['estimator'], lowpass_hz=settings['lowpass_hz'],
                sample_rate_hz=rate, order_check=settings['order_check'],
                denoise=settings['denoise'])


# ------------------------------------------------------------------------------ the stream
class BagStream:
    """Identify a bag window by window with bounded memory (iterate for the estimates).

    Parameters
    ----------
    bag : str
        An ``.mcap`` file or a rosbag2 directory.
    desc : SystemDescription
    settings : dict
        ``pwl_identify``'s settings (``window``, ``hop``, ``order``, ``scheme``,
        ``estimator``, ``lowpass_hz``, ``sample_rate_hz``, ``align_tolerance``,
        ``order_check``, ``denoise``), validated.
    start, count : int, optional
        One window of aligned samples ``start .. start + count - 1`` (reading stops there).
    namespace : str, optional
    jobs : int
        Processes fitting windows; 1 = in this process.
    batch : int
        Windows per worker task (``jobs > 1``).
    blas_threads : int
        BLAS threads per worker process.
    timing : dict, optional
        Filled with seconds spent reading, aligning, identifying (and waiting for workers).

    Iterating yields :class:`WindowEstimate` in window order. Afterwards :attr:`stats`
    (the aligner's), :attr:`aligned`, :attr:`truncated` (why part of the bag could not be
    read, or None) and :attr:`last_window` (the samples of the newest identified window, an
    :class:`AlignedSamples`) tell what happened. :attr:`truth` is known before the first
    window.

    Raises
    ------
    BagError
        Missing/unreadable bag, missing topic, wrong type, DOF names not matching; a
        truncated bag is read as far as its complete chunks go (see :attr:`truncated`).
    ValueError
        ``--start/--count`` beyond the aligned samples (after reading them all).
    """

    def __init__(self, bag: str, desc: SystemDescription, settings: dict, *, start=None,
                 count=None, namespace=None, jobs: int = 1, batch: int = DEFAULT_BATCH,
                 blas_threads: int = DEFAULT_BLAS_THREADS, timing: dict | None = None):
        if int(jobs) < 1 or int(batch) < 1:
            raise ValueError(f'jobs and batch must be >= 1, got {jobs!r}, {batch!r}')
        self.bag, self.desc, self.settings = bag, desc, settings
        self.start, self.count, self.namespace = start, count, namespace
        self.jobs, self.batch, self.blas_threads = int(jobs), int(batch), blas_threads
        self.timing = timing if timing is not None else {}
        self.channels = topics_for(desc)
        self.aligned = 0
        self.windows = 0
        self.refits = 0
        self.truncated: str | None = None
        self.last_window: AlignedSamples | None = None
        self._reader = open_bag(bag, allow_truncated=True)
        try:
            t0 = time.perf_counter()
            self.truth = self._reader.read_truth(namespace=namespace)
            self.timing['truth_s'] = time.perf_counter() - t0
        except BaseException:
            self._reader.close()
            raise
        rate = settings['sample_rate_hz']
        self.aligner = SampleAligner(desc, sample_period_ns=int(round(1e9 / rate))
                                     if rate > 0 else None,
                                     tolerance=settings['align_tolerance'],
                                     max_pending=_MAX_PENDING)

    @property
    def stats(self):
        """The aligner's :class:`~pwl_identifier.stream.align.AlignerStats`."""
        return self.aligner.stats

    def close(self):
        self._reader.close()

    # ------------------------------------------------------------------ reading, aligning
    def runs(self) -> Iterator[AlignedSamples]:
        """The aligned samples as they come (batches; ``reset`` where time went backwards)."""
        tm = self.timing
        tm.setdefault('read_s', 0.0)
        tm.setdefault('align_s', 0.0)
        seen: dict = {}
        counts = {c: 0 for c in self.channels}
        it = self._reader.iter_samples(self.channels, namespace=self.namespace)
        while True:
            chunk = self._next_chunk(it)
            if chunk is None:
                break
            t1 = time.perf_counter()
            out = self._align_chunk(chunk, seen, counts)
            del chunk
            tm['align_s'] += time.perf_counter() - t1
            yield from out
        t1 = time.perf_counter()
        got = self.aligner.flush()
        tm['align_s'] += time.perf_counter() - t1
        if len(got) or got.reset:
            self.aligned += len(got)
            yield got
        self._check_read(seen, counts)

    def _next_chunk(self, it):
        """The next :class:`SampleChunk` of the bag, None at its end (time in ``read_s``)."""
        t0 = time.perf_counter()
        try:
            chunk = next(it, None)
        except BagError as e:          # e.g. no topic: none of its chunks is complete
            lost = self._truncation()
            raise BagError(f'{lost}; {e}' if lost else str(e)) from None
        self.timing['read_s'] += time.perf_counter() - t0
        return chunk

    def _align_chunk(self, chunk, seen: dict, counts: dict) -> list:
        """Push a chunk's samples into the aligner (DOF names checked on a topic's first
        samples; ``seen`` its recorded name, ``counts`` its messages); the aligned batches."""
        new = {c: chunk[c] for c in self.channels if c in chunk and c not in seen}
        if new:
            check_dof_names(new, self.desc)
            seen.update({c: ts.topic for c, ts in new.items()})
        out = []
        for c in self.channels:
            if c in chunk:
                ts = chunk[c]
                counts[c] += ts.message_count
                got = self.aligner.push(c, ts.times_ns, ts.names, ts.values)
                if len(got) or got.reset:
                    self.aligned += len(got)
                    out.append(got)
        return out

    def _check_read(self, seen: dict, counts: dict) -> None:
        """After the last chunk: note what a truncated bag lost (:attr:`truncated`); raise
        when a topic had no messages or no sample was aligned."""
        self.truncated = self._truncation()
        lost = f'{self.truncated}; ' if self.truncated else ''
        for c in self.channels:
            if not counts[c]:
                raise BagError(f'{lost}topic {seen.get(c, c)} in {self.bag} has no messages')
        if not self.aligned:
            raise BagError(f'{lost}{self.bag}: no sample is present on every topic at the same '
                           f'time (aligner: {self.aligner.stats.as_dict()})')

    def _truncation(self) -> str | None:
        """What a truncated bag lost, in one sentence (None when it was complete)."""
        lost = []
        for p in getattr(self._reader, 'parts', [self._reader]):
            c = p.contents
            if c.complete and not c.problems:
                continue
            kept = c.chunks[-1].end_time * 1e-9 if c.chunks else None
            what = [f'{p.path} is truncated (the recording was not finished)'] \
                if not c.complete else [f'{p.path}']
            what.append(f'identified its {len(c.chunks)} complete chunk(s)'
                        + (f' (messages logged up to {kept:.3f} s)' if kept is not None else '')
                        if c.chunks else 'none of its chunks is complete')
            if not c.complete:
                what.append(f'the {p.file.size - c.data_end} byte(s) after offset '
                            f'{c.data_end} are lost')
            if c.problems:
                what.append(f'{len(c.problems)} chunk(s) skipped: {c.problems[0]}')
            lost.append(', '.join(what))
        if not lost:
            return None
        return '; '.join(lost) + (' (`pwl_bag recover BAG OUT.mcap` salvages the complete '
                                  'chunks)')

    # ------------------------------------------------------------------ windows
    def __iter__(self) -> Iterator:
        t0 = time.perf_counter()
        tm = self.timing
        try:
            if self.start is not None:
                yield from self._one_window()
            elif self.jobs == 1:
                yield from self._in_process()
            else:
                yield from self._in_pool()
        finally:
            self.close()
            tm['identify_s'] = time.perf_counter() - t0 - tm.get('read_s', 0.0) \
                - tm.get('align_s', 0.0)
            tm['windows'] = self.windows
            tm['aligned_samples'] = self.aligned
            tm['aligner_dropped'] = self.stats.dropped
            if self.jobs > 1:
                tm['jobs'] = self.jobs
                tm['refits'] = self.refits

    def _identifier(self, **kw) -> WindowedIdentifier:
        s = self.settings
        return WindowedIdentifier(self.desc, window=kw.pop('window', s['window']),
                                  hop=kw.pop('hop', s['hop']), **_identifier_kwargs(s), **kw)

    def _done(self, est, pw):
        self.windows += 1
        if est.ok:
            self.last_window = AlignedSamples(pw.t_ns, pw.acceleration, pw.velocity,
                                              pw.displacement, pw.force)
        return est

    def _in_process(self):
        wi = self._identifier()
        for r in self.runs():
            for pw in wi.push(r.t_ns, r.acceleration, r.velocity, r.displacement, r.force,
                              reset=r.reset, fit=False):
                yield self._done(wi.fit(pw), pw)

    def _one_window(self):
        start, count = self.start, self.count
        seen, parts = 0, []
        for r in self.runs():
            n = len(r)
            lo, hi = max(0, start - seen), min(n, start + count - seen)
            if hi > lo:
                parts.append(AlignedSamples(r.t_ns[lo:hi], r.acceleration[lo:hi],
                                            r.velocity[lo:hi], r.displacement[lo:hi],
                                            r.force[lo:hi]))
            seen += n
            if seen >= start + count:
                break
        if seen < start + count:
            raise ValueError(f'--start {start} --count {count} needs {start + count} aligned '
                             f'samples, the bag has {seen}')
        w = AlignedSamples.concatenate(parts, self.desc.n_dofs, len(self.desc.forced))
        wi = self._identifier(window=count, hop=count)
        for pw in wi.push(w.t_ns, w.acceleration, w.velocity, w.displacement, w.force,
                          fit=False):
            yield self._done(wi.fit(pw), pw)

    def _in_pool(self):
        wi = self._identifier()            # windows, the gate, and the rare refit
        inflight: deque = deque()          # (future, [PendingWindow])
        limit = 2 * self.jobs
        state = {'hint': {}}
        pool = None
        try:
            batch, prev, before = [], None, None
            for r in self.runs():
                for pw in wi.push(r.t_ns, r.acceleration, r.velocity, r.displacement,
                                  r.force, reset=r.reset, fit=False):
                    if pool is None:
                        # the first window here: it is the chain's start (no hint), and its
                        # fit loads what the library imports lazily, which the forked
                        # workers then inherit instead of loading it each (~1 s)
                        est = wi.fit(pw)
                        state['hint'] = knot_hint(wi)
                        yield self._done(est, pw)
                        prev = pw
                        pool = self._pool()
                        continue
                    if not batch:
                        before = None if pw.index == 0 else prev
                    batch.append(pw)
                    prev = pw
                    if len(batch) >= self.batch:
                        inflight.append((pool.submit(_fit_batch, before, batch), batch))
                        batch = []
                        while len(inflight) >= limit:
                            yield from self._collect(inflight.popleft(), wi, state)
            if batch:
                inflight.append((pool.submit(_fit_batch, before, batch), batch))
            while inflight:
                yield from self._collect(inflight.popleft(), wi, state)
        finally:
            for f, _b in inflight:
                f.cancel()
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)

    def _pool(self):
        s = self.settings
        return worker_pool(self.jobs, self.desc, s['window'], s['hop'], _identifier_kwargs(s),
                           self.blas_threads)

    def _collect(self, item, wi, state):
        """The estimates of one task, checked against the serial chain of knot hints and
        passed through the data-quality gate in window order."""
        fut, batch = item
        t0 = time.perf_counter()
        results = fut.result()
        self.timing['wait_s'] = self.timing.get('wait_s', 0.0) + time.perf_counter() - t0
        for pw, (est, before, after) in zip(batch, results):
            if pw.index == 0:
                state['hint'] = {}
            if not same_hint(before, state['hint']):
                # fitted with another knot hint than the windows before give: refit
                self.refits += 1
                set_knot_hint(wi, state['hint'])
                est = wi.fit(pw)
                state['hint'] = knot_hint(wi)
            else:
                if est.ok:
                    gate(wi, est)
                state['hint'] = after
            yield self._done(est, pw)


# ------------------------------------------------------------------------------ output
class _Verdict:
    __slots__ = ('_names', '_v')

    def __init__(self, names: tuple, v: tuple):
        self._names, self._v = names, v

    def of(self, name):
        try:
            return self._v[self._names.index(name)]
        except ValueError:
            return ('ok', '')


class _Mse:
    """What the table reads of a result: the reported estimate's MSE (Eq. 26)."""
    __slots__ = ('mse_percent',)
    estimator = 'two_step'
    polish = None

    def __init__(self, mse):
        self.mse_percent = math.nan if mse is None else mse


@functools.lru_cache(maxsize=256)
def _shared(names: tuple) -> tuple:
    """One tuple object (of interned names) for equal tuples of names."""
    return tuple(sys.intern(n) for n in names)


class WindowSummary:
    """A window as the table and the plot's parameter tracks see it, from its JSON record
    (``pwl_identify --json``'s window): about 1 kB instead of the whole result (20 kB).

    Attributes ``index``, ``t_start_ns``, ``t_end_ns``, ``n_samples``, ``error``, ``ok``,
    ``trusted``, ``verdict`` (``.of(name)``), ``result`` (its MSE only); methods
    ``parameters()`` and ``std_errors()`` as
    :class:`~pwl_identifier.stream.windows.WindowEstimate`.
    """

    __slots__ = ('index', 't_start_ns', 't_end_ns', 'n_samples', 'error', 'ok', 'trusted',
                 'verdict', 'result', '_names', '_p', '_se')

    def __init__(self, est, record: dict):
        self.index, self.t_start_ns, self.t_end_ns = est.index, est.t_start_ns, est.t_end_ns
        self.n_samples, self.error, self.ok = est.n_samples, est.error, est.ok
        self.trusted = bool(record.get('trusted', False))
        p, se = record['parameters'], record['std_errors']
        self._names = names = _shared(tuple(p))
        self._p = tuple(p[k] for k in names)
        self._se = tuple(math.nan if se.get(k) is None else se[k] for k in names)
        v = record.get('verdict')
        self.verdict = None if v is None else _Verdict(_shared(tuple(v)), tuple(
            (sys.intern(x['level']), x['reason']) for x in v.values()))
        self.result = _Mse(record.get('mse_percent')) if est.ok else None

    def parameters(self) -> dict:
        return dict(zip(self._names, self._p))

    def std_errors(self) -> dict:
        return dict(zip(self._names, self._se))


def write_json_document(out, head: dict, windows) -> None:
    """Write ``{**head, 'windows': [...]}`` as ``print(json.dumps(doc, indent=1))`` would, one
    window (a dict) at a time as they come (``windows`` is any iterable). Nothing is written
    before the first window or the end of ``windows`` (an error before then leaves no partial
    document)."""
    text = json.dumps(head, indent=1, allow_nan=False)
    lead = ((text[:-2] + ',\n') if head else '{\n') + ' "windows": ['
    first = True
    for w in windows:
        body = json.dumps(w, indent=1, allow_nan=False).replace('\n', '\n  ')
        out.write((lead + '\n  ' if first else ',\n  ') + body)
        first = False
    out.write(lead + ']\n}\n' if first else '\n ]\n}\n')
    out.flush()
