"""Align the sample topics by time: :class:`SampleAligner` (no ROS here).

Takes blocks of samples per topic (``acceleration``, ``velocity``, ``displacement``, ``force``
of :data:`pwl_identifier.contract.TOPICS`; a block is one decoded ``JointTrajectory``
message), maps the joint names to the system description *by name*, gives every sample its
time ``header.stamp + time_from_start`` (int64 ns), and aligns the topics by time with a
tolerance of a fraction of the sample period. It drops and counts samples missing on any
topic, NaN/Inf values, points lacking the topic's field, duplicated samples, samples stamped
far ahead of their topic; it detects time going backwards (a bag looping) and resets,
resynchronises a topic that goes on from before its newest sample, re-estimates a sample period
the stream contradicts (the intake of one topic: :mod:`pwl_identifier.stream.ingest`); it says
which topic lost what, and why (:meth:`SampleAligner.take_problems`); its memory is bounded.

The online node (:mod:`pwl_identifier.ros.identifier_node`) and the offline tool
(``pwl_identify``) both use it, then :class:`pwl_identifier.stream.windows.WindowedIdentifier`.

Units: time in ns (int64), displacement m, velocity m/s, acceleration m/s^2, force N.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from pwl_identifier.contract import (DEFAULTS, POINT_FIELDS, SAMPLE_TOPICS, TOPIC_FIELD,
                                     SettingsError, check_setting, topics_for)
from pwl_identifier.stream.ingest import NO_TIME, AlignerStats, ChannelIntake, ChannelState
from pwl_identifier.stream.problems import Problem, ProblemLog
from pwl_identifier.method.system import SystemDescription

__all__ = ['AlignedSamples', 'AlignerStats', 'SampleAligner']

#: Column of each field in the decoder's ``lengths`` array (the order of JointTrajectoryPoint).
_FIELD_COLUMN = {f: i for i, f in enumerate(POINT_FIELDS)}


@dataclass
class AlignedSamples:
    """Samples present on every channel at the same time, columns in description order.

    Attributes
    ----------
    t_ns : ndarray of int64, shape (n,)
        Sample times, ns, increasing.
    acceleration, velocity, displacement : ndarray, shape (n, n_dofs)
        m/s^2, m/s, m; columns in ``desc.dofs`` order.
    force : ndarray, shape (n, n_forced)
        N; columns in ``desc.forced`` order.
    reset : bool
        Time went backwards (e.g. a bag looping) before these samples: whatever came before
        belongs to another run and must not share a window with them.
    """

    t_ns: np.ndarray
    acceleration: np.ndarray
    velocity: np.ndarray
    displacement: np.ndarray
    force: np.ndarray
    reset: bool = False

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def empty(cls, n_dofs: int, n_forced: int, reset: bool = False) -> 'AlignedSamples':
        z = np.empty((0, n_dofs))
        return cls(np.empty(0, np.int64), z, z.copy(), z.copy(), np.empty((0, n_forced)), reset)

    @classmethod
    def concatenate(cls, parts: Sequence['AlignedSamples'], n_dofs: int,
                    n_forced: int) -> 'AlignedSamples':
        """Join batches (a reset flag on any part other than the first is lost: use per batch)."""
        if not parts:
            return cls.empty(n_dofs, n_forced)
        return cls(np.concatenate([p.t_ns for p in parts]),
                   np.concatenate([p.acceleration for p in parts]),
                   np.concatenate([p.velocity for p in parts]),
                   np.concatenate([p.displacement for p in parts]),
                   np.concatenate([p.force for p in parts]),
                   parts[0].reset)


class SampleAligner(ChannelIntake):
    """Align the four sample channels by time (bounded memory, vectorised).

    Parameters
    ----------
    desc : SystemDescription
        Columns of ``acceleration``/``velocity``/``displacement`` follow ``desc.dofs``, those of
        ``force`` ``desc.forced`` (no ``force`` channel when nothing is forced); joint names are
        matched by name.
    sample_period_ns : int, optional
        Sample period, ns; ``None`` or 0 = estimate it from the first samples of the stream
        (median spacing of the first channel to deliver 9 sample times).
    tolerance : float
        Alignment tolerance as a fraction of the sample period, in (0, 0.5): two channels'
        samples are the same instant when their times differ by at most ``tolerance * period``.
    history : int
        Sample times remembered per channel to recognise duplicates (>= 1). A jump backwards to
        a time older than that history is taken as time going backwards (reset); a jump back
        inside it repeats remembered samples (duplicates) or is out of order. So a bag must be
        longer than ``history`` samples for its loop to be recognised as one.
    max_pending : int
        Most samples held per channel while waiting for the other channels (bounded memory;
        the oldest beyond it are dropped and counted as ``overflow``).
    max_jump : float
        A channel jumping forward by more than this many sample periods is held until
        ``confirm`` samples go on from there (a real gap: nothing is lost); if the channel goes
        on from before the jump instead, the jump was a stray stamp (e.g. a sample stamped an
        hour ahead): it is dropped and counted as ``outliers``.
    confirm : int
        Samples that confirm a jump forward (see ``max_jump``).
    resync : int
        A channel delivering this many consecutive in-order samples older than its newest one
        (e.g. after a confirmed jump that was a stray block) is resynchronised on them, as if
        time had gone backwards (window reset), instead of dropping its samples for good.

    The sample period is checked against the stream all along: when every channel's recent
    spacing contradicts it by more than 30 % (e.g. a simulator restarted at another rate), an
    estimated period is re-estimated and the alignment reset (``rate_changes``); a given period
    is kept, and the contradiction reported (``rate`` problem).

    Notes
    -----
    Each channel must deliver its samples in time order (one reliable topic); the channels may
    interleave arbitrarily and split their samples into blocks arbitrarily: the aligned output
    does not depend on either (see the tests). A sample of the anchor channel (the first
    required channel) is decided as soon as every other channel either holds a sample within
    the tolerance or has moved past it.
    """

    def __init__(self, desc: SystemDescription, sample_period_ns: int | None = None,
                 tolerance: float = DEFAULTS['align_tolerance'], history: int = 2048,
                 max_pending: int = DEFAULTS['max_pending'],
                 max_jump: float = 1000.0, confirm: int = 16, resync: int = 32):
        check_setting('align_tolerance', tolerance)
        if sample_period_ns is not None and (sample_period_ns < 0):
            raise SettingsError('sample_rate_hz', f'must be >= 0, got period {sample_period_ns}')
        if int(history) < 1:
            raise SettingsError('history', f'must be >= 1, got {history!r}')
        if int(max_pending) < 1:
            raise SettingsError('max_pending', f'must be >= 1, got {max_pending!r}')
        if not max_jump > 1 or int(confirm) < 1 or int(resync) < 1:
            raise SettingsError('max_jump', f'need max_jump > 1, confirm >= 1, resync >= 1, got '
                                            f'{max_jump!r}, {confirm!r}, {resync!r}')
        self.max_jump = float(max_jump)
        self.confirm = int(confirm)
        self.resync = int(resync)
        self.desc = desc
        self.tolerance = float(tolerance)
        self.history = int(history)
        self.max_pending = int(max_pending)
        self._given_period = int(sample_period_ns) if sample_period_ns else 0
        self.channels = topics_for(desc)
        cols = {'acceleration': desc.dofs, 'velocity': desc.dofs, 'displacement': desc.dofs,
                'force': desc.forced}
        self._ch = {c: ChannelState(c, tuple(cols[c]), self.history) for c in self.channels}
        self.stats = AlignerStats()
        #: Problems since the last :meth:`take_problems`, counted per kind.
        self.problems = ProblemLog()
        self._period = self._given_period
        self._gen = 0
        self._lead_max = NO_TIME
        self._jump = 0
        self._last_aligned = NO_TIME
        self._reset_pending = False

    # ------------------------------------------------------------------ properties
    @property
    def period_ns(self) -> int:
        """The sample period in ns (0 while unknown)."""
        return self._period

    @property
    def tolerance_ns(self) -> int:
        return int(self.tolerance * self._period) if self._period else 0

    def pending(self) -> dict[str, int]:
        """Samples waiting per channel."""
        return {c: int(ch.t.shape[0]) for c, ch in self._ch.items()}

    def take_problems(self) -> list[Problem]:
        """Problems since the last call, one :class:`Problem` per kind (count, samples
        dropped, newest message)."""
        return self.problems.take()

    def _problem(self, kind: str, message: str, samples: int = 0):
        self.problems.add(kind, message, samples)

    @property
    def max_jump_ns(self) -> int:
        """Largest forward step taken at once, ns (0 while the period is unknown)."""
        return int(self.max_jump * self._period) if self._period else 0

    # ------------------------------------------------------------------ input
    def push_block(self, channel: str, block: Any) -> AlignedSamples:
        """Add one decoded message (a ``cdr.TrajectoryBlock``) of ``channel``.

        ``block`` needs ``stamp_ns``, ``joint_names``, ``offsets_ns`` and the channel's field
        (``positions``/``velocities``/``accelerations``/``effort``, shape (k, n) with NaN rows
        where a point lacks it); ``lengths`` (k, 4), when present, tells a missing field from a
        NaN value.
        """
        fld = TOPIC_FIELD.get(channel)
        if fld is None:
            raise ValueError(f'unknown channel {channel!r} (channels: {SAMPLE_TOPICS})')
        values = np.asarray(getattr(block, fld), dtype=float)
        t = np.int64(block.stamp_ns) + np.asarray(block.offsets_ns, dtype=np.int64)
        lengths = getattr(block, 'lengths', None)
        wrong_len = None
        if lengths is not None:
            lengths = np.asarray(lengths)
            if lengths.ndim == 2 and lengths.shape[0] == t.shape[0] and lengths.shape[1] == 4:
                wrong_len = lengths[:, _FIELD_COLUMN[fld]] != len(block.joint_names)
        return self.push(channel, t, block.joint_names, values, wrong_len)

    def push(self, channel: str, t_ns, names: Sequence[str], values,
             missing_field=None) -> AlignedSamples:
        """Add samples of one channel.

        Parameters
        ----------
        channel : str
            One of :data:`~pwl_identifier.contract.SAMPLE_TOPICS`.
        t_ns : array_like of int, shape (k,)
            Sample times, ns.
        names : sequence of str
            Joint names of the columns of ``values``.
        values : array_like, shape (k, len(names))
            SI units; NaN/Inf rows are dropped and counted.
        missing_field : array_like of bool, shape (k,), optional
            Rows whose point lacked the field (counted apart from NaN values).

        Returns
        -------
        AlignedSamples
            Newly aligned samples (possibly none); ``reset`` set when time went backwards.
        """
        ch = self._ch.get(channel)
        if ch is None:
            if channel == 'force':
                # nothing is forced in this description: a force message has nothing to say
                self.stats.messages[channel] += 1
                self.stats.unknown_names += 1
                self._problem('unknown_names', 'force: the description forces no DOF; '
                                               'message ignored')
                return self._empty()
            raise ValueError(f'unknown channel {channel!r} (channels: {SAMPLE_TOPICS})')
        self.stats.messages[channel] += 1
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        k = t.shape[0]
        self.stats.samples[channel] += k
        if k == 0:
            return self._empty()
        names = tuple(names)
        cols = self._columns(ch, names, k)
        if cols is None:
            return self._empty()
        vals = np.asarray(values, dtype=float)
        why = _shape_problem(vals, k, len(names))
        if why is not None:
            self.stats.bad_messages += 1
            self.stats.rejected += k
            self._problem('bad_message', f'{channel}: {why}', k)
            return self._empty()
        vals = vals[:, cols]
        bad_field = np.zeros(k, bool) if missing_field is None else \
            np.asarray(missing_field, bool).reshape(k)
        self._estimate_period(ch, t)
        self._ingest(ch, t, vals, bad_field)
        return self._decide()

    def flush(self) -> AlignedSamples:
        """Decide every pending sample (end of data): match what can be matched, drop the rest."""
        if not self._period:                 # jittered stamps, fewer than 32 on every topic
            longest = max(self._ch.values(), key=lambda c: len(c.first_times))
            self._period_from_first_times(longest, final=True)
        for ch in self._ch.values():         # a jump forward nothing contradicted: keep it
            parts, ch.cand = ch.cand, []
            for p in parts:
                self._ingest_checked(ch, *p)
        out = self._decide(final=True)
        return out

    def reset(self):
        """Forget everything pending (counters are kept)."""
        for ch in self._ch.values():
            ch.clear()
            ch.gen = self._gen
        self._last_aligned = NO_TIME

    # ------------------------------------------------------------------ internals
    def _empty(self, reset: bool = False) -> AlignedSamples:
        return AlignedSamples.empty(self.desc.n_dofs, len(self.desc.forced), reset)

    def _nothing(self, reset: bool) -> AlignedSamples:
        return self._take_reset() if reset else self._empty()

    def _decide(self, final: bool = False) -> AlignedSamples:
        """Decide the anchor samples every other topic has matched or moved past (all of them
        when ``final``); emit the matched ones, drop the others' samples nothing can match."""
        reset = self._reset_pending
        if not self._period:
            self._bound_memory()
            if not final:
                return self._nothing(reset)
            # flush with the period still unknown: only exactly equal times align
        tol = self.tolerance_ns
        a = self._ch[self.channels[0]]
        others = [self._ch[c] for c in self.channels[1:]]
        n = a.t.shape[0]
        if n and not final and not self._reachable(int(a.t[0]), others, tol):
            self._bound_memory()            # some topic can neither match nor have passed it
            return self._nothing(reset)
        n_dec, matched, idx = self._match(a.t, others, tol, final) if n else (0, None, None)
        out = self._take_matched(a, others, idx, matched, n_dec, tol) if n_dec else None
        self._prune(a, others, idx, n_dec, tol, final)
        if n_dec:
            a.t, a.v = a.t[n_dec:], a.v[n_dec:]
        self._bound_memory()
        if out is None:
            return self._nothing(reset)
        return self._emit(out[0], out[1], reset)

    def _reachable(self, t0: int, others, tol: int) -> bool:
        """Whether every other topic can still match anchor time ``t0``, or has passed it."""
        for c in others:
            reach = c.last_t - tol if (c.last_t != NO_TIME and c.gen == self._gen) else NO_TIME
            if c.t.shape[0]:
                reach = max(reach, int(c.t[-1]) + tol)
            if reach < t0:
                return False
        return True

    def _match(self, ta: np.ndarray, others, tol: int, final: bool):
        """``(n_decided, matched, [(nearest index, within tol)] per other topic)``: the anchor
        samples decided are the leading ones every other topic matched or moved past."""
        n = ta.shape[0]
        decided = np.ones(n, bool)
        matched = np.ones(n, bool)
        idx = []
        for c in others:
            jj, ok = _nearest(c.t, ta, tol)
            past = (c.last_t != NO_TIME) & (c.last_t >= ta + tol) & (c.gen == self._gen)
            decided &= ok | past | final
            matched &= ok
            idx.append((jj, ok))
        n_dec = n if decided.all() else int(np.argmin(decided))
        return n_dec, matched, idx

    def _take_matched(self, a: ChannelState, others, idx, matched, n_dec: int, tol: int):
        """``(times, {topic: values})`` of the decided anchor samples every topic holds (None:
        none); the others are counted and reported."""
        ta = a.t[:n_dec]
        m = matched[:n_dec]
        rows = np.flatnonzero(m)
        n_un = int(n_dec - rows.size)
        if n_un:
            self.stats.anchor_unmatched += n_un
            self._report_unmatched(a, others, idx, ta, ~m, tol)
        if rows.size == 0:
            return None
        parts = {a.name: a.v[:n_dec][rows]}
        for c, (jj, _ok) in zip(others, idx):
            parts[c.name] = c.v[jj[:n_dec][rows]]
        return ta[rows], parts

    def _prune(self, a: ChannelState, others, idx, n_dec: int, tol: int, final: bool):
        """Drop the other topics' samples no undecided or future anchor sample can match."""
        if n_dec < a.t.shape[0]:
            limit = int(a.t[n_dec]) - tol       # keep s >= t_next - tol
        elif final:
            limit = np.iinfo(np.int64).max
        else:
            # (an anchor still on the run before a reset says nothing about the new run)
            limit = (a.last_t - tol + 1) if (a.last_t != NO_TIME and a.gen == self._gen) \
                else NO_TIME
        for k, c in enumerate(others):
            if not c.t.shape[0]:
                continue
            partner = np.zeros(c.t.shape[0], bool)
            if idx is not None and n_dec:
                jj, ok = idx[k]
                partner[jj[:n_dec][ok[:n_dec]]] = True
            # a sample within tolerance of a decided anchor sample can match no other one
            prune = partner | (c.t < limit)
            if prune.any():
                n_orph = int((prune & ~partner).sum())
                if n_orph:
                    self.stats.orphans[c.name] += n_orph
                    self._problem('orphans', f'{c.name}: {n_orph} sample(s) with no '
                                             f'{a.name} sample at their time dropped', n_orph)
                c.t, c.v = c.t[~prune], c.v[~prune]

    def _emit(self, out_t: np.ndarray, parts: dict, reset: bool) -> AlignedSamples:
        """The aligned samples (gaps counted)."""
        if self._period:
            prev = np.concatenate([[self._last_aligned], out_t]) if \
                self._last_aligned != NO_TIME else out_t
            n_gaps = int((np.diff(prev) > 1.5 * self._period).sum())
            if n_gaps:
                self.stats.gaps += n_gaps
                self._problem('gaps', f'{n_gaps} gap(s) in the aligned samples')
        self._last_aligned = int(out_t[-1])
        self.stats.aligned += int(out_t.shape[0])
        self._reset_pending = False
        U = parts['force'] if 'force' in parts else np.empty((out_t.shape[0], 0))
        return AlignedSamples(out_t, parts['acceleration'], parts['velocity'],
                              parts['displacement'], U, reset)

    def _report_unmatched(self, a: ChannelState, others, idx, ta, miss, tol):
        """Say which channel lacked the anchor samples dropped, and whether its stamps are
        merely offset beyond the tolerance (N3)."""
        n = int(miss.sum())
        lacking, offsets = [], {}
        for c, (jj, ok) in zip(others, idx):
            lack = miss & ~ok[:ta.shape[0]]
            if not lack.any():
                continue
            lacking.append(c.name)
            if not c.t.shape[0] or not self._period:
                continue
            off = c.t[jj[:ta.shape[0]][lack]] - ta[lack]
            near = np.abs(off) < self._period
            if near.sum() * 2 >= off.shape[0]:
                offsets[c.name] = (int(np.median(off[near])), int(lack.sum()))
        if len(offsets) == len(others) > 1 and \
                max(o for o, _ in offsets.values()) - min(o for o, _ in offsets.values()) <= tol:
            # every other topic is off by the same amount: it is the anchor that is offset
            o = -int(np.median([o for o, _ in offsets.values()]))
            offsets = {a.name: (o, n)}
            ref = 'other topics\''
        else:
            ref = f'{a.name}'
        for name, (o, k) in offsets.items():
            self._problem('offset', f'{name}: stamps {o * 1e-9:+.6g} s ({o / self._period:+.2f} '
                                    f'periods) off the {ref} stamps, beyond the tolerance '
                                    f'{tol * 1e-9:.6g} s: {k} sample(s) not aligned')
        self._problem('unmatched', f'{a.name}: {n} sample(s) with no sample at their time on '
                                   f'{", ".join(lacking) or "another topic"} dropped', n)

    def _take_reset(self) -> AlignedSamples:
        self._reset_pending = False
        return self._empty(True)

    def _bound_memory(self):
        for c in self._ch.values():
            extra = c.t.shape[0] - self.max_pending
            if extra > 0:
                c.t, c.v = c.t[extra:], c.v[extra:]
                self.stats.overflow += extra
                self._problem('overflow', f'{c.name}: {extra} sample(s) dropped waiting for '
                                          f'other channels', extra)


def _nearest(t: np.ndarray, ta: np.ndarray, tol: int):
    """Index of the sample of ``t`` (sorted) nearest each time of ``ta``, and whether it lies
    within ``tol``."""
    n = ta.shape[0]
    if not t.shape[0]:
        return np.zeros(n, np.intp), np.zeros(n, bool)
    j = np.searchsorted(t, ta)
    jl = np.maximum(j - 1, 0)
    jh = np.minimum(j, t.shape[0] - 1)
    dl = np.abs(ta - t[jl])
    dh = np.abs(t[jh] - ta)
    return np.where(dh < dl, jh, jl), np.minimum(dl, dh) <= tol


def _shape_problem(vals: np.ndarray, k: int, n_names: int) -> str | None:
    """Why ``vals`` does not fit ``k`` sample times and ``n_names`` joint names (None: fits)."""
    if vals.ndim != 2 or vals.shape[0] != k:
        return f'values of shape {vals.shape} for {k} sample time(s)'
    if vals.shape[1] != n_names:
        # the decoder marks wrong-length points with NaN; a foreign caller may not
        return f'{vals.shape[1]} value columns for {n_names} joint names'
    return None
