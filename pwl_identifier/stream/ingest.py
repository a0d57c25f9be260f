"""Per-topic intake of the sample aligner: joint names, the sample period, time order.

The half of :class:`pwl_identifier.stream.align.SampleAligner` that takes one topic's samples in
(:class:`ChannelIntake`, a base class): it maps joint names to the description's columns,
estimates the sample period from the first stamps and checks it against the stream all along,
splits a block at backward steps and jumps forward, holds a jump until samples confirm it,
drops duplicates and out-of-order samples, recognises time going backwards (a new run) and
resynchronises a topic that goes on from before its newest sample; :class:`AlignerStats`
counts all of it.

Units: time in ns (int64).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pwl_identifier.contract import SAMPLE_TOPICS, TOPIC_FIELD
from pwl_identifier.stream.problems import short_list

__all__ = ['AlignerStats', 'ChannelIntake', 'ChannelState', 'NO_TIME']

#: "No time yet" (older than any sample time).
NO_TIME = np.iinfo(np.int64).min


@dataclass
class AlignerStats:
    """Cumulative counters of a :class:`SampleAligner` (samples are rows of one channel).

    ``dropped`` is the number of sample instants lost because a channel lacked them (missing,
    NaN/Inf, lacking the field, or pruned for memory); ``aligned`` those passed on.
    """

    messages: dict = field(default_factory=lambda: {c: 0 for c in SAMPLE_TOPICS})
    samples: dict = field(default_factory=lambda: {c: 0 for c in SAMPLE_TOPICS})
    bad_messages: int = 0        # rejected whole: missing/duplicated joint names, undecodable
    rejected: int = 0            # rows of the messages rejected whole
    unknown_names: int = 0       # messages carrying names the description does not know
    nonfinite: int = 0           # rows with NaN/Inf on a used column
    missing_field: int = 0       # rows whose field is absent or of the wrong length
    duplicates: int = 0          # rows repeating an earlier sample time
    out_of_order: int = 0        # rows older than the newest on their channel (not a loop)
    stale_generation: int = 0    # rows of a channel still on the run before a reset
    overflow: int = 0            # rows pruned to bound memory (a channel far behind/silent)
    outliers: int = 0            # rows of a jump forward the channel did not go on with
    resyncs: int = 0             # a channel went on older than its newest: resynchronised
    rate_changes: int = 0        # the stream contradicted the sample period: re-estimated
    resets: int = 0              # time went backwards: window and pending samples reset
    gaps: int = 0                # holes of more than 1.5 periods in the aligned stream
    aligned: int = 0
    anchor_unmatched: int = 0
    orphans: dict = field(default_factory=lambda: {c: 0 for c in SAMPLE_TOPICS})

    @property
    def dropped(self) -> int:
        return self.anchor_unmatched + max(self.orphans.values()) + self.overflow

    def as_dict(self) -> dict[str, int]:
        out = {k: v for k, v in self.__dict__.items() if isinstance(v, int)}
        for c in SAMPLE_TOPICS:
            out[f'messages.{c}'] = self.messages[c]
            out[f'samples.{c}'] = self.samples[c]
        out['dropped'] = self.dropped
        return out


class ChannelState:
    __slots__ = ('name', 'columns', 'column_set', 't', 'v', 'last_t', 'hist', 'gen',
                 'names_cache', 'first_times', 'cand', 'behind_n', 'behind_last', 'raw_last',
                 'rate_d', 'rate_med')

    def __init__(self, name: str, columns: tuple[str, ...], history: int):
        self.name = name
        self.columns = columns
        self.t = np.empty(0, np.int64)
        self.v = np.empty((0, len(columns)))
        self.last_t = NO_TIME
        self.hist = np.empty(0, np.int64)
        self.gen = 0
        self.column_set = frozenset(columns)
        self.names_cache: dict = {}
        self.first_times: list = []
        self.cand: list = []          # a jump forward awaiting confirmation: [(t, v, bad)]
        self.behind_n = 0             # consecutive in-order rows older than the newest
        self.behind_last = NO_TIME
        self.raw_last = NO_TIME      # last time seen (accepted or not), for the rate check
        self.rate_d: list = []        # steps since the last rate check (see _check_rate)
        self.rate_med = 0             # the spacing at the last check, ns (0 = none yet)

    def cand_size(self) -> int:
        return sum(int(c[0].shape[0]) for c in self.cand)

    def clear(self):
        self.t = self.t[:0]
        self.v = self.v[:0]
        self.last_t = NO_TIME
        self.hist = self.hist[:0]
        self.cand = []
        self.behind_n = 0
        self.behind_last = NO_TIME


def _period_of_steps(d: np.ndarray) -> tuple[int, float]:
    """Sample period, ns, of positive steps ``d`` between a topic's first stamps, and how well
    it lines the stamps up (1: exactly on a grid; about 0.75 under jitter of +-0.2 periods).

    Lost samples lengthen steps to whole multiples of the period and jitter spreads every stamp
    around its place, so neither the median step (1, 1, 2, 2 periods: 1.5) nor the shortest is
    the period. The period is the longest trial period that lines the stamps up within 80 % as
    well as the best one, by the Rayleigh statistic ``R = |mean exp(2 pi i t / p)|``, over
    trials from 0.9 to 1.8 times the 10 % quantile of the steps (above half and below twice a
    single step, even under jitter of 0.4 periods); then the least-squares slope of the stamps
    against their whole multiples. With few jittered stamps a shorter trial can line them up
    by chance: the caller waits for more stamps unless ``R`` is high.
    """
    cut = np.flatnonzero(d > 50 * np.median(d))      # a stray stamp or a long gap: the
    if cut.size:                                      # longest stretch between them counts
        parts = np.split(d, cut)
        parts = [q[1:] if i else q for i, q in enumerate(parts)]
        d = max(parts, key=len)
        if d.size == 0:
            return 0, 0.0
    t = np.concatenate([[0.0], np.cumsum(d, dtype=float)])
    low = float(np.percentile(d, 10))
    trial = low * np.arange(0.9, 1.8, 0.0025)
    ph = np.exp(2j * np.pi * t[None, :] / trial[:, None])
    r = np.abs(ph.mean(axis=1))
    best = int(np.flatnonzero(r >= 0.8 * r.max())[-1])     # not an alias of a shorter one
    guess = period = float(trial[best])
    t0 = np.angle(ph[best].mean()) / (2 * np.pi) * period
    for _ in range(3):                  # whole multiples, then the slope through them
        k = np.rint((t - t0) / period)
        kc = k - k.mean()
        den = float(np.dot(kc, kc))
        if den <= 0:
            break
        slope = float(np.dot(kc, t - t.mean())) / den
        if abs(slope / guess - 1) > 0.1:        # multiples miscounted: keep the trial
            break
        period, t0 = slope, float(t.mean() - slope * k.mean())
    return int(round(period)), float(r.max())


def _count_steps(ch: ChannelState, t, d, dmin: int, dmax: int, last: int, p: int) -> list:
    """Add the steps of a block (and the one from the previous block, ``last``) to the rate
    counters of ``ch``: ``[steps, short, agreeing, odd steps (list of arrays)]``."""
    lo, hi = 0.7 * p, 1.3 * p
    d0 = int(t[0]) - last if last != NO_TIME else 0
    head_ok = last == NO_TIME or lo <= d0 <= hi
    cnt = ch.rate_d
    if not cnt:
        cnt.extend([0, 0, 0, []])
    if head_ok and (not d.size or (dmin >= lo and dmax <= hi)):
        n = d.size + (last != NO_TIME)
        cnt[0] += n
        cnt[2] += n
        return cnt
    dd = d if last == NO_TIME else np.concatenate([[d0], d])
    dd = dd[(dd > 0) & (dd < 100 * p)]
    agree = (dd >= lo) & (dd <= hi)
    cnt[0] += int(dd.size)
    cnt[1] += int((dd < lo).sum())
    cnt[2] += int(agree.sum())
    odd = dd[~agree]
    if odd.size:
        cnt[3].append(odd[-64:])
        if len(cnt[3]) > 8:
            del cnt[3][0]
    return cnt


def _other_rate(cnt: list, p: int) -> int | None:
    """The spacing, ns, that the counted steps show instead of the period ``p`` (a faster or a
    slower rate), or None when they agree with it."""
    steps, n_short, n_agree, odd = cnt
    odd = np.concatenate(odd) if odd else np.empty(0, np.int64)
    if n_short > 0.2 * steps and odd.size:
        return int(np.median(odd[odd < 0.7 * p]))        # a faster rate
    if n_short + n_agree < 0.2 * steps and odd.size:
        return int(np.percentile(odd, 20))               # a slower rate
    return None


def _column_map(ch: ChannelState, names: tuple) -> tuple:
    """``(columns of the description's joints in names, problem kind, message)``: columns
    None when the message is to be rejected (joint names listed twice, or missing)."""
    index: dict = {}
    dup: dict = {}                      # O(n): one pass, no names.count per name
    for i, n in enumerate(names):
        if index.setdefault(n, i) != i:
            dup[n] = None
    missing = [c for c in ch.columns if c not in index]
    unknown = [n for n in index if n not in ch.column_set]
    if dup:
        return (None, 'bad_message', f'{ch.name}: joint name(s) {short_list(sorted(dup))} '
                                     f'listed twice')
    if missing:
        return (None, 'missing_names', f'{ch.name}: message lacks joint(s) {missing} of the '
                                       f'description (got {short_list(names)})')
    cols = np.array([index[c] for c in ch.columns], dtype=np.intp)
    what = 'joint name(s) not forced in the description' if ch.name == 'force' \
        else 'unknown joint name(s)'
    msg = f'{ch.name}: ignored {what} {short_list(unknown)}' if unknown else None
    return (cols, 'unknown_names' if unknown else None, msg)


class ChannelIntake:
    """Base class of :class:`~pwl_identifier.stream.align.SampleAligner`: the intake of one topic's
    samples (see the module docstring). Uses the aligner's state: ``_ch``, ``_period``,
    ``_given_period``, ``_gen``, ``_lead_max``, ``_jump``, ``_last_aligned``, ``_reset_pending``,
    ``stats``, ``_problem``, ``tolerance_ns``, ``max_jump_ns``, ``confirm``, ``resync``,
    ``history``."""

    def _columns(self, ch: ChannelState, names: tuple, k: int = 0) -> np.ndarray | None:
        hit = ch.names_cache.get(names)
        if hit is None:
            hit = _column_map(ch, names)
            if len(ch.names_cache) > 64:
                ch.names_cache.clear()
            ch.names_cache[names] = hit
        cols, kind, msg = hit
        if cols is None:
            self.stats.bad_messages += 1
            self.stats.rejected += k
            self._problem(kind, msg, k)
            return None
        if kind is not None:
            self.stats.unknown_names += 1
            self._problem(kind, msg)
        return cols

    def _estimate_period(self, ch: ChannelState, t: np.ndarray):
        if self._period:
            return
        if len(ch.first_times) < 32:
            ch.first_times.extend(t[:32 - len(ch.first_times)].tolist())
        if len(ch.first_times) >= 9:
            self._period_from_first_times(ch, final=len(ch.first_times) >= 32)

    def _period_from_first_times(self, ch: ChannelState, final: bool):
        d = np.diff(np.asarray(ch.first_times, np.int64))
        d = d[d > 0]
        if d.size >= 4:
            period, lined_up = _period_of_steps(d)
            if period > 0 and (final or lined_up >= 0.9):   # jittered: wait for 32 stamps
                self._period = period

    def _ingest(self, ch: ChannelState, t: np.ndarray, vals: np.ndarray, bad_field: np.ndarray):
        """Split a block at backward steps and at jumps forward; process each part."""
        d = np.diff(t)
        dmin, dmax = (int(d.min()), int(d.max())) if d.size else (0, 0)
        self._check_rate(ch, t, d, dmin, dmax)
        tol = self.tolerance_ns
        jump = self.max_jump_ns
        if dmin >= -tol and (not jump or dmax <= jump):          # the usual case: one part
            self._ingest_part(ch, t, vals, bad_field, dmin if d.size else None)
            return
        cut = d < -tol
        if jump:
            cut |= d > jump
        start = 0
        for stop in list(np.flatnonzero(cut) + 1) + [t.shape[0]]:
            self._ingest_part(ch, t[start:stop], vals[start:stop], bad_field[start:stop])
            start = stop

    def _check_rate(self, ch: ChannelState, t: np.ndarray, d: np.ndarray, dmin: int, dmax: int):
        """Compare the spacing of this channel's samples with the period (N4).

        Steps between 0.7 and 1.3 periods agree with it; longer ones are lost samples unless
        more than 80 % are longer; more than 20 % shorter is a faster rate (the 20 % quantile of
        the steps is outside [0.7, 1.3] periods). Counted per block, cheaply when all agree.
        """
        p = self._period
        last, ch.raw_last = ch.raw_last, int(t[-1])
        if not p:
            return
        cnt = _count_steps(ch, t, d, dmin, dmax, last, p)
        if cnt[0] < 16:
            return
        ch.rate_d = []
        med = _other_rate(cnt, p)
        ch.rate_med = p if med is None else med
        if med is None:
            return
        if self._given_period:
            self._problem('rate', f'{ch.name}: samples {med * 1e-9:.6g} s apart contradict '
                                  f'sample_rate_hz {1e9 / self._given_period:.6g} (period '
                                  f'{self._given_period * 1e-9:.6g} s)')
            return
        meds = [c.rate_med for c in self._ch.values()]
        if not all(meds) or max(meds) > 1.3 * min(meds) or \
                not all(abs(m / p - 1) > 0.3 for m in meds):
            self._problem('rate', f'{ch.name}: samples {med * 1e-9:.6g} s apart, the sample '
                                  f'period is {self._period * 1e-9:.6g} s (other topics: '
                                  f'{", ".join(f"{m * 1e-9:.3g} s" for m in meds)})')
            return
        self._rate_changed(int(np.median(meds)))

    def _rate_changed(self, new: int):
        """Every channel agrees on another rate (a restart at another rate): re-estimated, and
        everything pending dropped."""
        old = self._period
        self._period = new
        self.stats.rate_changes += 1
        self._problem('rate', f'the stream\'s sample period changed from {old * 1e-9:.6g} s '
                              f'to {new * 1e-9:.6g} s: re-estimated, window reset')
        self._gen += 1
        for c in self._ch.values():
            lost = int(c.t.shape[0]) + c.cand_size()
            if lost:
                self.stats.stale_generation += lost
                self._problem('stale_generation', f'{c.name}: {lost} sample(s) at the old rate '
                                                  f'dropped', lost)
            c.clear()
            c.gen = self._gen
            c.rate_med = 0
            c.rate_d = []
        self._lead_max = NO_TIME
        self._jump = 0
        self._last_aligned = NO_TIME
        self._reset_pending = True

    def _ingest_part(self, ch: ChannelState, t, vals, bad_field, dmin=None):
        """A jump forward waits for ``confirm`` samples going on from it (N2)."""
        jump = self.max_jump_ns
        if ch.cand:
            last = int(ch.cand[-1][0][-1])
            if ch.gen == self._gen and t[0] > last + self.tolerance_ns and \
                    t[0] - last <= jump:
                ch.cand.append((t, vals, bad_field))
                if ch.cand_size() >= self.confirm:
                    parts, ch.cand = ch.cand, []
                    for p in parts:
                        self._ingest_checked(ch, *p)
                return
            self._drop_candidate(ch)
        if jump and ch.gen == self._gen and ch.last_t != NO_TIME and \
                t[0] > ch.last_t + jump and t.shape[0] < self.confirm:
            ch.cand = [(t, vals, bad_field)]
            return
        self._ingest_checked(ch, t, vals, bad_field, dmin)

    def _drop_candidate(self, ch: ChannelState):
        n = ch.cand_size()
        if n:
            ahead = int(ch.cand[0][0][0]) - ch.last_t
            self.stats.outliers += n
            self._problem('outliers', f'{ch.name}: {n} sample(s) stamped {ahead * 1e-9:.6g} s '
                                      f'ahead of the stream dropped (the stream went on from '
                                      f'before them)', n)
        ch.cand = []

    def _new_run(self, ch: ChannelState, t0: int):
        """Time went backwards on ``ch``: whatever is pending belongs to the old run."""
        jump = int(ch.last_t - t0)
        self._gen += 1
        ch.gen = self._gen
        for other in self._ch.values():   # pending samples belong to the old run
            lost = int(other.t.shape[0])
            if lost:
                self.stats.stale_generation += lost
                self._problem('stale_generation', f'{other.name}: {lost} pending sample(s) '
                                                  f'of the old run dropped', lost)
            other.t, other.v = other.t[:0], other.v[:0]
            if other is not ch:
                self._drop_candidate(other)
        ch.clear()
        self._jump = jump
        self._lead_max = int(t0)
        self._last_aligned = NO_TIME
        self._reset_pending = True
        self.stats.resets += 1
        self._problem('reset', f'{ch.name}: time went backwards by {jump * 1e-9:.6g} s '
                               f'(bag looping?): window reset')

    def _ingest_checked(self, ch: ChannelState, t, vals, bad_field, dmin=None):
        """Samples of one non-decreasing part; ``dmin``: their smallest step, if known."""
        tol = self.tolerance_ns
        if not self._join_run(ch, t, tol):
            return
        if dmin is None and t.shape[0] > 1:
            dmin = int(np.diff(t).min())
        if (ch.last_t == NO_TIME or t[0] > ch.last_t + tol) and (dmin is None or dmin > tol):
            ch.behind_n = 0
            self._accept(ch, t, vals, bad_field)      # the usual case: all new, in order
            return
        keep, old = self._new_rows(ch, t, tol)
        if ch.last_t != NO_TIME and not (keep & ~old).any() and self._resync(ch, t, tol):
            self._ingest_checked(ch, t, vals, bad_field)
            return
        keep = self._drop_old_rows(ch, keep, old)
        if keep.any():
            ch.behind_n = 0
            self._accept(ch, t[keep], vals[keep], bad_field[keep])

    @staticmethod
    def _went_back(ch: ChannelState, t0, tol: int) -> bool:
        """Whether ``t0`` is older than the newest sample of ``ch`` and than anything it
        remembers (time went backwards, not a sample out of order)."""
        return ch.last_t != NO_TIME and t0 < ch.last_t - tol and \
            (ch.hist.size == 0 or t0 < ch.hist[0] - tol)

    def _join_run(self, ch: ChannelState, t, tol: int) -> bool:
        """Put ``ch`` on the current run (a new one when its time went backwards); False when
        its samples belong to the run before the last reset (dropped and counted)."""
        if ch.gen < self._gen:
            # this channel is still on the run before the last reset, unless it has caught up:
            # its own backward jump, or times that fit the new run (a glitch elsewhere)
            if self._went_back(ch, t[0], tol) or ch.last_t == NO_TIME or \
                    t[0] <= self._lead_max + self._jump // 2:
                ch.clear()
                ch.gen = self._gen
                return True
            n = int(t.shape[0])
            self.stats.stale_generation += n
            self._problem('stale_generation', f'{ch.name}: {n} sample(s) of the run before '
                                              f'the last reset dropped', n)
            return False
        if self._went_back(ch, t[0], tol):
            # time went backwards beyond anything remembered: a new run (bag looping)
            self._new_run(ch, int(t[0]))
        return True

    @staticmethod
    def _new_rows(ch: ChannelState, t, tol: int):
        """``(keep, old)``: the rows repeating no earlier sample time (of this part, or
        remembered), and those of them older than the newest of ``ch`` (out of order)."""
        keep = np.ones(t.shape[0], bool)
        if t.shape[0] > 1:
            keep[1:] &= ~(np.abs(np.diff(t)) <= tol)
        if ch.hist.size:
            j = np.searchsorted(ch.hist, t)
            lo = np.abs(t - ch.hist[np.maximum(j - 1, 0)])
            hi = np.abs(ch.hist[np.minimum(j, ch.hist.size - 1)] - t)
            keep &= ~(np.minimum(lo, hi) <= tol)
        old = keep & (t < ch.last_t - tol) if ch.last_t != NO_TIME else np.zeros_like(keep)
        return keep, old

    def _resync(self, ch: ChannelState, t, tol: int) -> bool:
        """Nothing new: in-order samples that keep coming older than (or repeating) the newest
        mean the newest was a stray (e.g. a block stamped in the future) or the topic started
        again (a bag replayed). After ``resync`` of them in a row, resynchronise on them (a new
        run; True) rather than drop this topic for good (N2)."""
        distinct = 1 + int((np.diff(t) > tol).sum())
        go_on = ch.behind_n and t[0] > ch.behind_last + tol
        ch.behind_n = ch.behind_n + distinct if go_on else distinct
        ch.behind_last = int(t[-1])
        if ch.behind_n < self.resync:
            return False
        self.stats.resyncs += 1
        self._problem('resync', f'{ch.name}: {ch.behind_n} samples in a row up to '
                                f'{(ch.last_t - int(t[0])) * 1e-9:.6g} s older than '
                                f'its newest: resynchronised on them')
        self._new_run(ch, int(t[0]))
        return True

    def _drop_old_rows(self, ch: ChannelState, keep, old):
        """Count and report the duplicated and the out-of-order rows; the rows to keep."""
        n_dup, n_old = int((~keep).sum()), int(old.sum())
        if n_dup:
            self.stats.duplicates += n_dup
            self._problem('duplicates', f'{ch.name}: {n_dup} duplicated sample(s) dropped', n_dup)
        if n_old:
            self.stats.out_of_order += n_old
            self._problem('out_of_order', f'{ch.name}: {n_old} sample(s) older than the '
                                          f'newest dropped', n_old)
        return keep & ~old

    def _accept(self, ch: ChannelState, t, vals, bad_field):
        """Remember new in-order sample times; queue the rows with finite values."""
        st = self.stats
        ch.hist = np.concatenate([ch.hist, t])[-self.history:]
        ch.last_t = int(t[-1])
        if ch.gen == self._gen:
            self._lead_max = max(self._lead_max, ch.last_t)
        nonfinite = ~np.isfinite(vals).all(axis=1)
        n_field = int(bad_field.sum())
        n_nan = int((nonfinite & ~bad_field).sum())
        if n_field:
            st.missing_field += n_field
            self._problem('missing_field', f'{ch.name}: {n_field} point(s) lacking '
                                           f'{TOPIC_FIELD[ch.name]} or of the wrong length',
                          n_field)
        if n_nan:
            st.nonfinite += n_nan
            self._problem('nonfinite', f'{ch.name}: {n_nan} sample(s) with NaN/Inf dropped',
                          n_nan)
        good = ~(nonfinite | bad_field)
        if good.all():
            ch.t = np.concatenate([ch.t, t])
            ch.v = np.concatenate([ch.v, vals])
        elif good.any():
            ch.t = np.concatenate([ch.t, t[good]])
            ch.v = np.concatenate([ch.v, vals[good]])
