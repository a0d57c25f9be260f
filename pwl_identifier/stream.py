"""Streaming front end of the identifier: align the four sample channels, slide a window, refit.

No ROS here. The online node (:mod:`pwl_identifier.identifier_node`) and the offline tool
(``pwl_identify``) both use these two classes, so a bag identified offline goes through the same
windows and the same code path as the live graph.

:class:`SampleAligner`
    Takes blocks of samples per channel (``acceleration``, ``velocity``, ``displacement``,
    ``force``; a block is one decoded ``JointTrajectory`` message), maps the joint names to the
    system description *by name*, gives every sample its time ``header.stamp +
    time_from_start`` (int64 ns), and aligns the channels by time with a tolerance of a fraction
    of the sample period. It drops and counts samples missing on any channel, NaN/Inf values,
    points lacking the channel's field, duplicated samples, samples stamped far ahead of their
    topic; it detects time going backwards (a bag looping) and resets, resynchronises a topic
    that goes on from before its newest sample, re-estimates a sample period the stream
    contradicts; it says which topic lost what, and why (:meth:`SampleAligner.take_problems`);
    its memory is bounded.

:class:`WindowedIdentifier`
    A sliding window of aligned samples (every sample is an independent row of the least-squares
    problem of Eqs. 22-24, so gaps do not break a window); refits every ``hop`` new samples,
    optionally after a zero-phase low-pass filter inside the window, by calling
    :func:`pwl_identifier.identify`. :meth:`WindowedIdentifier.push` is incremental (the node);
    :meth:`WindowedIdentifier.windows` runs over whole arrays (a bag) and yields the very same
    windows.

Units: time in ns (int64), displacement m, velocity m/s, acceleration m/s^2, force N.
"""
from __future__ import annotations

import functools
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, NamedTuple, Sequence

import numpy as np

from .system import SystemDescription

__all__ = [
    'CHANNELS', 'CHANNEL_FIELD', 'AlignedSamples', 'AlignerStats', 'SampleAligner',
    'PendingWindow', 'WindowEstimate', 'WindowedIdentifier', 'SettingsError', 'validate_settings',
    'number_of_unknowns', 'Problem', 'ProblemLog', 'short_list', 'DEFAULT_MAX_MSE_RATIO',
]

#: The four sample channels (topic names), in the order the aligner anchors on.
CHANNELS = ('acceleration', 'velocity', 'displacement', 'force')
#: The JointTrajectoryPoint field each channel fills (the sample topics contract).
CHANNEL_FIELD = {'acceleration': 'accelerations', 'velocity': 'velocities',
                 'displacement': 'positions', 'force': 'effort'}
#: Column of each field in the decoder's ``lengths`` array (positions, velocities,
#: accelerations, effort: the order of JointTrajectoryPoint).
_FIELD_COLUMN = {'positions': 0, 'velocities': 1, 'accelerations': 2, 'effort': 3}

_NO_TIME = np.iinfo(np.int64).min
#: The data-quality gate's default: a window's MSE over the median of the recent windows'.
DEFAULT_MAX_MSE_RATIO = 10.0


class SettingsError(ValueError):
    """An invalid identifier setting; ``.parameter`` names it, the message says why."""

    def __init__(self, parameter: str, message: str):
        super().__init__(f"'{parameter}': {message}")
        self.parameter = parameter


def number_of_unknowns(desc: SystemDescription, order: int) -> int:
    """Unknowns of the DPE least squares (Eqs. 22-24): masses, dampers, spring coefficients."""
    n = desc.n_dofs
    for link in desc.links:
        n += 1 + len(link.type.dpe_terms(order))
    return n


#: Estimators of the node and the tools (see :func:`pwl_identifier.identify`); the first is
#: the default.
ESTIMATORS = ('exact', 'two_step')
DEFAULT_ESTIMATOR = ESTIMATORS[0]


def validate_settings(desc: SystemDescription, *, window: int, hop: int, order: int,
                      scheme: str, lowpass_hz: float, estimator: str = DEFAULT_ESTIMATOR,
                      sample_rate_hz: float = 0.0, order_check: bool = False,
                      max_mse_ratio: float = DEFAULT_MAX_MSE_RATIO,
                      denoise: str = 'auto', polish: bool | None = None) -> None:
    """Check the identifier settings; raise :class:`SettingsError` naming the first bad one.

    Parameters
    ----------
    window : int
        Samples per window; more than the number of unknowns of the least squares.
    hop : int
        New samples between refits, >= 1.
    order : int
        Odd Legendre order p >= 5 (a1, a3, a5 are needed for the knot, Eqs. 19-21), <= 49.
    scheme : {'joint', 'sequential'}
    estimator : {'exact', 'two_step'}
        The exact-basis estimate (default) or the paper's closed form alone.
    polish : bool, optional
        Older spelling: ``True`` means ``estimator='exact'``.
    lowpass_hz : float
        Cut-off of the zero-phase low-pass filter in Hz, 0 = off; below Nyquist when the
        sample rate is known.
    order_check : bool
        Also fit order p + 2 and report how much each estimate moves (a truncation-bias
        indicator, see :func:`pwl_identifier.identify`); the window must then also exceed the
        unknowns at order p + 2 (the check runs when p + 2 <= 49).
    sample_rate_hz : float
        Sample rate in Hz, 0 = estimate from the stream.
    max_mse_ratio : float
        The data-quality gate (see :class:`WindowedIdentifier`): > 1, or 0 = off.
    denoise : {'auto', 'off'}
        The noise-aware estimate when the data are noisy (``identify(..., noise=)``).
    """
    def is_int(v):
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

    def is_num(v):
        return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)

    if not is_int(order) or order < 5 or order > 49 or order % 2 == 0:
        raise SettingsError('order', f'must be an odd integer in 5..49, got {order!r}')
    if not is_int(window):
        raise SettingsError('window', f'must be an integer, got {window!r}')
    need = number_of_unknowns(desc, order)
    if window <= need:
        raise SettingsError('window', f'must exceed the {need} unknowns of this system at '
                                      f'order {order}, got {window}')
    if isinstance(order_check, (bool, np.bool_)) and order_check and order + 2 <= 49:
        need2 = number_of_unknowns(desc, order + 2)
        if window <= need2:
            raise SettingsError('window', f'must exceed the {need2} unknowns of the order check '
                                          f'at order {order + 2}, got {window} (or set '
                                          f'order_check false)')
    if not is_int(hop) or hop < 1:
        raise SettingsError('hop', f'must be an integer >= 1, got {hop!r}')
    if scheme not in ('joint', 'sequential'):
        raise SettingsError('scheme', f"must be 'joint' or 'sequential', got {scheme!r}")
    if estimator not in ESTIMATORS:
        raise SettingsError('estimator', f"must be one of {', '.join(ESTIMATORS)}, got "
                                         f"{estimator!r}")
    if polish is not None and not isinstance(polish, (bool, np.bool_)):
        raise SettingsError('polish', f'must be true or false, got {polish!r}')
    if not isinstance(order_check, (bool, np.bool_)):
        raise SettingsError('order_check', f'must be true or false, got {order_check!r}')
    if not is_num(sample_rate_hz) or not math.isfinite(sample_rate_hz) or sample_rate_hz < 0:
        raise SettingsError('sample_rate_hz', f'must be >= 0 (0 = estimate), '
                                              f'got {sample_rate_hz!r}')
    if not is_num(max_mse_ratio) or math.isnan(max_mse_ratio) or \
            not (max_mse_ratio == 0 or max_mse_ratio > 1):
        raise SettingsError('max_mse_ratio', f'must be > 1 (0 = off), got {max_mse_ratio!r}')
    if not is_num(lowpass_hz) or not math.isfinite(lowpass_hz) or lowpass_hz < 0:
        raise SettingsError('lowpass_hz', f'must be >= 0 (0 = off), got {lowpass_hz!r}')
    if denoise not in ('auto', 'off'):
        raise SettingsError('denoise', f"must be 'auto' or 'off', got {denoise!r}")
    if lowpass_hz > 0 and sample_rate_hz > 0 and lowpass_hz >= sample_rate_hz / 2:
        raise SettingsError('lowpass_hz', f'must be below the Nyquist frequency '
                                          f'{sample_rate_hz / 2:g} Hz, got {lowpass_hz:g}')


# ====================================================================== problems
def short_list(items: Sequence, limit: int = 8) -> str:
    """``items`` as a list for a message, at most ``limit`` shown: ``['a', 'b', ...] and 19998
    more`` (a hostile message must not blow up a log line or /diagnostics)."""
    items = list(items)
    if len(items) <= limit:
        return repr(items)
    return f'{repr(items[:limit])[:-1]}, ...] and {len(items) - limit} more'


class Problem(NamedTuple):
    """Problems of one kind since the last :meth:`ProblemLog.take`.

    ``message`` is the newest one, ``count`` how many there were, ``samples`` how many samples
    they dropped in total (0 for problems that drop nothing).
    """

    kind: str
    message: str
    count: int = 1
    samples: int = 0


class ProblemLog:
    """Problems counted per kind until taken: however many happen between two reports, each
    kind is reported with its count and its newest message (bounded: one entry per kind).
    Thread-safe (a node adds from its fitting thread and takes from its timer)."""

    MAX_MESSAGE = 400

    def __init__(self):
        self._kinds: dict = {}
        self._lock = threading.Lock()

    def add(self, kind: str, message: str, samples: int = 0):
        if len(message) > self.MAX_MESSAGE:
            message = message[:self.MAX_MESSAGE - 3] + '...'
        with self._lock:
            count, n, _ = self._kinds.get(kind, (0, 0, ''))
            self._kinds[kind] = (count + 1, n + int(samples), message)

    def take(self) -> list[Problem]:
        """The problems since the last take, one per kind (and forget them)."""
        with self._lock:
            kinds, self._kinds = self._kinds, {}
        return [Problem(k, m, c, n) for k, (c, n, m) in kinds.items()]

    def __len__(self) -> int:
        return len(self._kinds)


# ====================================================================== alignment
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


@dataclass
class AlignerStats:
    """Cumulative counters of a :class:`SampleAligner` (samples are rows of one channel).

    ``dropped`` is the number of sample instants lost because a channel lacked them (missing,
    NaN/Inf, lacking the field, or pruned for memory); ``aligned`` those passed on.
    """

    messages: dict = field(default_factory=lambda: {c: 0 for c in CHANNELS})
    samples: dict = field(default_factory=lambda: {c: 0 for c in CHANNELS})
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
    orphans: dict = field(default_factory=lambda: {c: 0 for c in CHANNELS})

    @property
    def dropped(self) -> int:
        return self.anchor_unmatched + max(self.orphans.values()) + self.overflow

    def as_dict(self) -> dict[str, int]:
        out = {k: v for k, v in self.__dict__.items() if isinstance(v, int)}
        for c in CHANNELS:
            out[f'messages.{c}'] = self.messages[c]
            out[f'samples.{c}'] = self.samples[c]
        out['dropped'] = self.dropped
        return out


class _Channel:
    __slots__ = ('name', 'columns', 'column_set', 't', 'v', 'last_t', 'hist', 'gen',
                 'names_cache', 'first_times', 'cand', 'behind_n', 'behind_last', 'raw_last',
                 'rate_d', 'rate_med')

    def __init__(self, name: str, columns: tuple[str, ...], history: int):
        self.name = name
        self.columns = columns
        self.t = np.empty(0, np.int64)
        self.v = np.empty((0, len(columns)))
        self.last_t = _NO_TIME
        self.hist = np.empty(0, np.int64)
        self.gen = 0
        self.column_set = frozenset(columns)
        self.names_cache: dict = {}
        self.first_times: list = []
        self.cand: list = []          # a jump forward awaiting confirmation: [(t, v, bad)]
        self.behind_n = 0             # consecutive in-order rows older than the newest
        self.behind_last = _NO_TIME
        self.raw_last = _NO_TIME      # last time seen (accepted or not), for the rate check
        self.rate_d: list = []        # steps since the last rate check (see _check_rate)
        self.rate_med = 0             # the spacing at the last check, ns (0 = none yet)

    def cand_size(self) -> int:
        return sum(int(c[0].shape[0]) for c in self.cand)

    def clear(self):
        self.t = self.t[:0]
        self.v = self.v[:0]
        self.last_t = _NO_TIME
        self.hist = self.hist[:0]
        self.cand = []
        self.behind_n = 0
        self.behind_last = _NO_TIME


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


class SampleAligner:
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
                 tolerance: float = 0.25, history: int = 2048, max_pending: int = 20000,
                 max_jump: float = 1000.0, confirm: int = 16, resync: int = 32):
        if not (isinstance(tolerance, (int, float)) and 0 < tolerance < 0.5):
            raise SettingsError('align_tolerance', f'must be in (0, 0.5), got {tolerance!r}')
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
        self.channels = CHANNELS if desc.forced else CHANNELS[:3]
        cols = {'acceleration': desc.dofs, 'velocity': desc.dofs, 'displacement': desc.dofs,
                'force': desc.forced}
        self._ch = {c: _Channel(c, tuple(cols[c]), self.history) for c in self.channels}
        self.stats = AlignerStats()
        #: Problems since the last :meth:`take_problems`, counted per kind.
        self.problems = ProblemLog()
        self._period = self._given_period
        self._gen = 0
        self._lead_max = _NO_TIME
        self._jump = 0
        self._last_aligned = _NO_TIME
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
        fld = CHANNEL_FIELD.get(channel)
        if fld is None:
            raise ValueError(f'unknown channel {channel!r} (channels: {CHANNELS})')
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
            One of :data:`CHANNELS`.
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
            raise ValueError(f'unknown channel {channel!r} (channels: {CHANNELS})')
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
        if vals.ndim != 2 or vals.shape[0] != k:
            self.stats.bad_messages += 1
            self.stats.rejected += k
            self._problem('bad_message', f'{channel}: values of shape {vals.shape} for {k} '
                                         f'sample time(s)', k)
            return self._empty()
        if vals.shape[1] != len(names):
            # the decoder marks wrong-length points with NaN; a foreign caller may not
            self.stats.bad_messages += 1
            self.stats.rejected += k
            self._problem('bad_message', f'{channel}: {vals.shape[1]} value columns for '
                                         f'{len(names)} joint names', k)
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
        self._last_aligned = _NO_TIME

    # ------------------------------------------------------------------ internals
    def _empty(self, reset: bool = False) -> AlignedSamples:
        return AlignedSamples.empty(self.desc.n_dofs, len(self.desc.forced), reset)

    def _columns(self, ch: _Channel, names: tuple, k: int = 0) -> np.ndarray | None:
        hit = ch.names_cache.get(names)
        if hit is None:
            index: dict = {}
            dup: dict = {}                      # O(n): one pass, no names.count per name
            for i, n in enumerate(names):
                if index.setdefault(n, i) != i:
                    dup[n] = None
            missing = [c for c in ch.columns if c not in index]
            unknown = [n for n in index if n not in ch.column_set]
            if dup:
                hit = (None, 'bad_message', f'{ch.name}: joint name(s) '
                                            f'{short_list(sorted(dup))} listed twice')
            elif missing:
                hit = (None, 'missing_names', f'{ch.name}: message lacks joint(s) {missing} of '
                                              f'the description (got {short_list(names)})')
            else:
                cols = np.array([index[c] for c in ch.columns], dtype=np.intp)
                what = 'joint name(s) not forced in the description' if ch.name == 'force' \
                    else 'unknown joint name(s)'
                msg = f'{ch.name}: ignored {what} {short_list(unknown)}' if unknown else None
                hit = (cols, 'unknown_names' if unknown else None, msg)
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

    def _estimate_period(self, ch: _Channel, t: np.ndarray):
        if self._period:
            return
        if len(ch.first_times) < 32:
            ch.first_times.extend(t[:32 - len(ch.first_times)].tolist())
        if len(ch.first_times) >= 9:
            self._period_from_first_times(ch, final=len(ch.first_times) >= 32)

    def _period_from_first_times(self, ch: _Channel, final: bool):
        d = np.diff(np.asarray(ch.first_times, np.int64))
        d = d[d > 0]
        if d.size >= 4:
            period, lined_up = _period_of_steps(d)
            if period > 0 and (final or lined_up >= 0.9):   # jittered: wait for 32 stamps
                self._period = period

    def _ingest(self, ch: _Channel, t: np.ndarray, vals: np.ndarray, bad_field: np.ndarray):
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

    def _check_rate(self, ch: _Channel, t: np.ndarray, d: np.ndarray, dmin: int, dmax: int):
        """Compare the spacing of this channel's samples with the period (N4).

        Steps between 0.7 and 1.3 periods agree with it; longer ones are lost samples unless
        more than 80 % are longer; more than 20 % shorter is a faster rate (the 20 % quantile of
        the steps is outside [0.7, 1.3] periods). Counted per block, cheaply when all agree.
        """
        p = self._period
        last, ch.raw_last = ch.raw_last, int(t[-1])
        if not p:
            return
        lo, hi = 0.7 * p, 1.3 * p
        d0 = int(t[0]) - last if last != _NO_TIME else 0
        head_ok = last == _NO_TIME or lo <= d0 <= hi
        cnt = ch.rate_d                       # [steps, short, agreeing, odd steps (list)]
        if not cnt:
            cnt.extend([0, 0, 0, []])
        if head_ok and (not d.size or (dmin >= lo and dmax <= hi)):
            n = d.size + (last != _NO_TIME)
            cnt[0] += n
            cnt[2] += n
        else:
            dd = d if last == _NO_TIME else np.concatenate([[d0], d])
            dd = dd[(dd > 0) & (dd < 100 * p)]
            short = dd < lo
            agree = (dd >= lo) & (dd <= hi)
            cnt[0] += int(dd.size)
            cnt[1] += int(short.sum())
            cnt[2] += int(agree.sum())
            odd = dd[~agree]
            if odd.size:
                cnt[3].append(odd[-64:])
                if len(cnt[3]) > 8:
                    del cnt[3][0]
        if cnt[0] < 16:
            return
        steps, n_short, n_agree, odd = cnt
        ch.rate_d = []
        odd = np.concatenate(odd) if odd else np.empty(0, np.int64)
        if n_short > 0.2 * steps and odd.size:
            med = int(np.median(odd[odd < lo]))           # a faster rate
        elif n_short + n_agree < 0.2 * steps and odd.size:
            med = int(np.percentile(odd, 20))              # a slower rate
        else:
            ch.rate_med = p
            return
        ch.rate_med = med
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
        # every channel agrees on another rate (a restart at another rate): re-estimate
        new = int(np.median(meds))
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
        self._lead_max = _NO_TIME
        self._jump = 0
        self._last_aligned = _NO_TIME
        self._reset_pending = True

    def _ingest_part(self, ch: _Channel, t, vals, bad_field, dmin=None):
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
        if jump and ch.gen == self._gen and ch.last_t != _NO_TIME and \
                t[0] > ch.last_t + jump and t.shape[0] < self.confirm:
            ch.cand = [(t, vals, bad_field)]
            return
        self._ingest_checked(ch, t, vals, bad_field, dmin)

    def _drop_candidate(self, ch: _Channel):
        n = ch.cand_size()
        if n:
            ahead = int(ch.cand[0][0][0]) - ch.last_t
            self.stats.outliers += n
            self._problem('outliers', f'{ch.name}: {n} sample(s) stamped {ahead * 1e-9:.6g} s '
                                      f'ahead of the stream dropped (the stream went on from '
                                      f'before them)', n)
        ch.cand = []

    def _new_run(self, ch: _Channel, t0: int):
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
        self._last_aligned = _NO_TIME
        self._reset_pending = True
        self.stats.resets += 1
        self._problem('reset', f'{ch.name}: time went backwards by {jump * 1e-9:.6g} s '
                               f'(bag looping?): window reset')

    def _ingest_checked(self, ch: _Channel, t, vals, bad_field, dmin=None):
        """Samples of one non-decreasing part; ``dmin``: their smallest step, if known."""
        tol = self.tolerance_ns
        st = self.stats
        if ch.gen < self._gen:
            # this channel is still on the run before the last reset, unless it has caught up
            if ch.last_t != _NO_TIME and t[0] < ch.last_t - tol and \
                    (ch.hist.size == 0 or t[0] < ch.hist[0] - tol):
                ch.clear()                      # its own backward jump: it joins the new run
                ch.gen = self._gen
            elif ch.last_t == _NO_TIME or t[0] <= self._lead_max + self._jump // 2:
                ch.clear()                      # its times fit the new run (a glitch elsewhere)
                ch.gen = self._gen
            else:
                n = int(t.shape[0])
                st.stale_generation += n
                self._problem('stale_generation', f'{ch.name}: {n} sample(s) of the run before '
                                                  f'the last reset dropped', n)
                return
        elif ch.last_t != _NO_TIME and t[0] < ch.last_t - tol and \
                (ch.hist.size == 0 or t[0] < ch.hist[0] - tol):
            # time went backwards beyond anything remembered: a new run (bag looping)
            self._new_run(ch, int(t[0]))
        if dmin is None and t.shape[0] > 1:
            dmin = int(np.diff(t).min())
        if (ch.last_t == _NO_TIME or t[0] > ch.last_t + tol) and (dmin is None or dmin > tol):
            ch.behind_n = 0
            self._accept(ch, t, vals, bad_field)      # the usual case: all new, in order
            return
        keep = np.ones(t.shape[0], bool)
        # duplicates: of the previous row of this part, or of a remembered time
        if t.shape[0] > 1:
            keep[1:] &= ~(np.abs(np.diff(t)) <= tol)
        if ch.hist.size:
            j = np.searchsorted(ch.hist, t)
            lo = np.abs(t - ch.hist[np.maximum(j - 1, 0)])
            hi = np.abs(ch.hist[np.minimum(j, ch.hist.size - 1)] - t)
            keep &= ~(np.minimum(lo, hi) <= tol)
        # out of order (older than the newest of this channel, inside the remembered history)
        old = keep & (t < ch.last_t - tol) if ch.last_t != _NO_TIME else np.zeros_like(keep)
        n_old = int(old.sum())
        if ch.last_t != _NO_TIME and not (keep & ~old).any():
            # nothing new: in-order samples that keep coming older than (or repeating) the
            # newest mean the newest was a stray (e.g. a block stamped in the future) or the
            # topic started again (a bag replayed): resynchronise on them rather than drop
            # this topic for good (N2)
            distinct = 1 + int((np.diff(t) > tol).sum())
            go_on = ch.behind_n and t[0] > ch.behind_last + tol
            ch.behind_n = ch.behind_n + distinct if go_on else distinct
            ch.behind_last = int(t[-1])
            if ch.behind_n >= self.resync:
                st.resyncs += 1
                self._problem('resync', f'{ch.name}: {ch.behind_n} samples in a row up to '
                                        f'{(ch.last_t - int(t[0])) * 1e-9:.6g} s older than '
                                        f'its newest: resynchronised on them')
                self._new_run(ch, int(t[0]))
                self._ingest_checked(ch, t, vals, bad_field)
                return
        n_dup = int((~keep).sum())
        if n_dup:
            st.duplicates += n_dup
            self._problem('duplicates', f'{ch.name}: {n_dup} duplicated sample(s) dropped', n_dup)
        if n_old:
            st.out_of_order += n_old
            keep &= ~old
            self._problem('out_of_order', f'{ch.name}: {n_old} sample(s) older than the '
                                          f'newest dropped', n_old)
        if not keep.any():
            return
        ch.behind_n = 0
        self._accept(ch, t[keep], vals[keep], bad_field[keep])

    def _accept(self, ch: _Channel, t, vals, bad_field):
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
                                           f'{CHANNEL_FIELD[ch.name]} or of the wrong length',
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

    def _decide(self, final: bool = False) -> AlignedSamples:
        reset = self._reset_pending
        if not self._period:
            self._bound_memory()
            if not final:
                return self._take_reset() if reset else self._empty()
            # flush with the period still unknown: only exactly equal times align
        tol = self.tolerance_ns
        a = self._ch[self.channels[0]]
        others = [self._ch[c] for c in self.channels[1:]]
        ta = a.t
        n = ta.shape[0]
        st = self.stats
        if n and not final:
            # quick exit: some channel can neither match nor have passed the oldest anchor
            t0 = int(ta[0])
            for c in others:
                reach = c.last_t - tol if (c.last_t != _NO_TIME and c.gen == self._gen) \
                    else _NO_TIME
                if c.t.shape[0]:
                    reach = max(reach, int(c.t[-1]) + tol)
                if reach < t0:
                    self._bound_memory()
                    return self._take_reset() if reset else self._empty()
        if n:
            decided = np.ones(n, bool)
            matched = np.ones(n, bool)
            idx = []
            for c in others:
                if c.t.shape[0]:
                    j = np.searchsorted(c.t, ta)
                    last = c.t.shape[0] - 1
                    jl = np.maximum(j - 1, 0)
                    jh = np.minimum(j, last)
                    dl = np.abs(ta - c.t[jl])
                    dh = np.abs(c.t[jh] - ta)
                    jj = np.where(dh < dl, jh, jl)
                    ok = np.minimum(dl, dh) <= tol
                else:
                    jj = np.zeros(n, np.intp)
                    ok = np.zeros(n, bool)
                past = (c.last_t != _NO_TIME) & (c.last_t >= ta + tol) & (c.gen == self._gen)
                decided &= ok | past | final
                matched &= ok
                idx.append((jj, ok))
            n_dec = n if decided.all() else int(np.argmin(decided))
        else:
            n_dec = 0
        if n_dec:
            m = matched[:n_dec]
            rows = np.flatnonzero(m)
            out_t = ta[:n_dec][rows]
            parts = {a.name: a.v[:n_dec][rows]}
            for c, (jj, ok) in zip(others, idx):
                parts[c.name] = c.v[jj[:n_dec][rows]]
            n_un = int(n_dec - rows.size)
            if n_un:
                st.anchor_unmatched += n_un
                self._report_unmatched(a, others, idx, ta[:n_dec], ~m, tol)
        # prune the other channels: samples no undecided or future anchor sample can match
        if n_dec < n:
            t_next = int(ta[n_dec])
            limit = t_next - tol      # keep s >= t_next - tol
        else:
            # (an anchor still on the run before a reset says nothing about the new run)
            limit = (a.last_t - tol + 1) if (a.last_t != _NO_TIME and a.gen == self._gen) \
                else _NO_TIME
            if final:
                limit = np.iinfo(np.int64).max
        for c, pair in zip(others, idx if n else [None] * len(others)):
            if not c.t.shape[0]:
                continue
            partner = np.zeros(c.t.shape[0], bool)
            if pair is not None and n_dec:
                jj, ok = pair
                sel = ok[:n_dec]
                partner[jj[:n_dec][sel]] = True
            # a sample within tolerance of a decided anchor sample can match no other one
            prune = partner | (c.t < limit)
            if prune.any():
                n_orph = int((prune & ~partner).sum())
                if n_orph:
                    st.orphans[c.name] += n_orph
                    self._problem('orphans', f'{c.name}: {n_orph} sample(s) with no '
                                             f'{a.name} sample at their time dropped', n_orph)
                c.t, c.v = c.t[~prune], c.v[~prune]
        if n_dec:
            a.t, a.v = a.t[n_dec:], a.v[n_dec:]
        self._bound_memory()
        if not n_dec or rows.size == 0:
            return self._take_reset() if reset else self._empty()
        if self._period:
            prev = np.concatenate([[self._last_aligned], out_t]) if \
                self._last_aligned != _NO_TIME else out_t
            n_gaps = int((np.diff(prev) > 1.5 * self._period).sum())
            if n_gaps:
                st.gaps += n_gaps
                self._problem('gaps', f'{n_gaps} gap(s) in the aligned samples')
        self._last_aligned = int(out_t[-1])
        st.aligned += int(out_t.shape[0])
        self._reset_pending = False
        U = parts['force'] if 'force' in parts else np.empty((out_t.shape[0], 0))
        return AlignedSamples(out_t, parts['acceleration'], parts['velocity'],
                              parts['displacement'], U, reset)

    def _report_unmatched(self, a: _Channel, others, idx, ta, miss, tol):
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


# ====================================================================== windows
@dataclass
class WindowEstimate:
    """The identification of one window.

    Attributes
    ----------
    index : int
        Window number since the last reset (0 = the first full window).
    t_start_ns, t_end_ns : int
        Times of the oldest and newest sample in the window, ns.
    n_samples : int
        Rows given to the least squares (after the low-pass filter dropped short segments).
    result : object or None
        The library's result (``parameters()``, ``std_errors``, ``status`` ...), None on error.
    error : str or None
        Why there is no result (bad window, rank deficient, ...).
    fit_time_s : float
        Wall time of filtering plus identification, s.
    suspect : str or None
        Why this window is not to be trusted although it was identified (the data-quality
        gate: a residual far above the recent windows', e.g. a sensor whose gain changed);
        None = nothing against it.
    mse_ratio : float
        The window's MSE (Eq. 26) over the median of the recent windows' (NaN until known).
    """

    index: int
    t_start_ns: int
    t_end_ns: int
    n_samples: int
    result: Any = None
    error: str | None = None
    fit_time_s: float = 0.0
    filter_dropped: int = 0
    suspect: str | None = None
    mse_ratio: float = math.nan

    @property
    def ok(self) -> bool:
        return self.result is not None

    def parameters(self) -> dict[str, float]:
        """The estimates by name (of the result's estimator), {} on error."""
        if self.result is None:
            return {}
        return dict(self.result.parameters())

    @property
    def verdict(self):
        """The result's :class:`pwl_identifier.adequacy.Verdict` (None without one)."""
        return getattr(self.result, 'verdict', None)

    @property
    def trusted(self) -> bool:
        """Identified, the data-quality gate has nothing against it, and every parameter's
        verdict is ``ok`` (a result without a verdict -- an injected ``identify`` -- is judged
        by the gate alone)."""
        if self.result is None or self.suspect is not None:
            return False
        v = self.verdict
        return v is None or v.trusted(self.parameters())

    def std_errors(self) -> dict[str, float]:
        """Standard errors by the names of :meth:`parameters` (NaN where none)."""
        if self.result is None:
            return {}
        best = getattr(self.result, 'best_std_errors', None)
        se = best() if callable(best) else (getattr(self.result, 'std_errors', {}) or {})
        return {k: float(se.get(k, math.nan)) for k in self.parameters()}


@dataclass
class PendingWindow:
    """The samples of one window, not yet identified (see ``WindowedIdentifier.push``)."""

    index: int
    t_ns: np.ndarray
    acceleration: np.ndarray
    velocity: np.ndarray
    displacement: np.ndarray
    force: np.ndarray

    @property
    def t_end_ns(self) -> int:
        return int(self.t_ns[-1])


class WindowedIdentifier:
    """Sliding-window identification over a stream of aligned samples.

    Not thread-safe as a whole: :meth:`push` in one thread and :meth:`fit` in another (one
    each) is fine.

    Windows hold the newest ``window`` samples; the first is fitted when ``window`` samples
    have arrived (since construction or the last reset), then every ``hop`` new samples. Window
    ``i`` therefore holds samples ``i * hop .. i * hop + window - 1`` of the stream; offline
    (:meth:`windows`) and online (:meth:`push`) give the same windows.

    Parameters
    ----------
    desc : SystemDescription
    window : int
        Samples per window (default 1000).
    hop : int, optional
        New samples between refits (default ``window // 2``).
    order : int
        Odd Legendre order p of Eqs. 22-24 (default 9).
    scheme : {'joint', 'sequential'}
    estimator : {'exact', 'two_step'}
        Which estimate ``WindowEstimate.parameters()`` gives: the exact-basis estimate
        seeded by the closed form (default) or the paper's closed form alone.
    polish : bool, optional
        Older spelling: ``True`` means ``estimator='exact'``, ``False`` ``'two_step'``.
    lowpass_hz : float
        Zero-phase low-pass cut-off applied to every channel inside the window, Hz; 0 = off.
        Segments of the window split by gaps are filtered separately; segments too short to
        filter are left out (``WindowEstimate.filter_dropped``).
    sample_rate_hz : float
        Sample rate for the filter and gap detection, Hz; 0 = median spacing in the window.
    order_check : bool
        Also fit order p + 2 (``IdentificationResult.order_sensitivity``).
    max_mse_ratio : float
        The data-quality gate: a window whose MSE (Eq. 26) exceeds this many times the median
        of the last :attr:`MSE_HISTORY` identified windows' (at least 3) is marked
        ``WindowEstimate.suspect``; 0 = off.
    denoise : {'auto', 'off'}
        ``identify``'s noise-aware estimate on noisy windows (``'auto'``, the default) or not
        (``identify(..., noise=denoise)``).
    identify : callable, optional
        ``identify(SampleData, desc, order=, scheme=, estimator=)`` (and
        ``order_check=True`` when asked for); default
        :func:`pwl_identifier.identify` (injectable for tests).
    """

    #: Identified windows the data-quality gate compares a window's MSE with.
    MSE_HISTORY = 8

    def __init__(self, desc: SystemDescription, window: int = 1000, hop: int | None = None,
                 order: int = 9, scheme: str = 'joint', polish: bool | None = None,
                 lowpass_hz: float = 0.0, sample_rate_hz: float = 0.0,
                 identify: Callable | None = None, sample_data: Callable | None = None,
                 order_check: bool = False, max_mse_ratio: float = DEFAULT_MAX_MSE_RATIO,
                 denoise: str = 'auto', estimator: str | None = None):
        if hop is None:
            hop = max(1, int(window) // 2) if isinstance(window, int) else window
        if estimator is None:
            estimator = DEFAULT_ESTIMATOR if polish is None else \
                ('exact' if polish else 'two_step')
        validate_settings(desc, window=window, hop=hop, order=order, scheme=scheme,
                          estimator=estimator, polish=polish, lowpass_hz=lowpass_hz,
                          sample_rate_hz=sample_rate_hz, order_check=order_check,
                          max_mse_ratio=max_mse_ratio, denoise=denoise)
        self.desc = desc
        self.denoise = denoise
        self.max_mse_ratio = float(max_mse_ratio)
        self._mse_recent: deque = deque(maxlen=self.MSE_HISTORY)
        self.window, self.hop, self.order = int(window), int(hop), int(order)
        self.scheme, self.estimator = scheme, estimator
        self.order_check = bool(order_check)
        self.lowpass_hz, self.sample_rate_hz = float(lowpass_hz), float(sample_rate_hz)
        self._identify = identify
        self._own_identify = False      # True once the library's identify is in use
        #: ``{link: xs}`` of the newest window's exact-basis estimate (the next one's hint)
        self._knot_hint: dict = {}
        self._sample_data = sample_data
        self.skipped = 0
        self.suspects = 0
        #: Shortest gap-free segment the low-pass filter keeps (samples).
        self.min_filter_segment = 64
        self.reset()

    def reset(self):
        """Empty the window (time went backwards, or settings changed)."""
        self._knot_hint = {}
        nd, nf = self.desc.n_dofs, len(self.desc.forced)
        self._t = np.empty(0, np.int64)
        self._A = np.empty((0, nd))
        self._V = np.empty((0, nd))
        self._X = np.empty((0, nd))
        self._U = np.empty((0, nf))
        self._count = 0          # samples since the last reset
        self._next_end = self.window
        self._index = 0

    @property
    def filled(self) -> int:
        """Samples in the window now (<= window)."""
        return int(self._t.shape[0])

    @property
    def count(self) -> int:
        """Samples pushed since the last reset."""
        return self._count

    # ------------------------------------------------------------------ online
    def push(self, t_ns, A, V, X, U, reset: bool = False, latest_only: bool = False,
             fit: bool = True) -> list:
        """Add aligned samples; return the estimates of the windows they complete.

        With ``fit=False`` the windows are returned unfitted (:class:`PendingWindow`), for a
        caller that fits them elsewhere (:meth:`fit`, e.g. in a worker thread).

        Parameters
        ----------
        t_ns : array_like of int64, shape (n,)
        A, V, X : array_like, shape (n, n_dofs)
        U : array_like, shape (n, n_forced)
        reset : bool
            Empty the window before adding (time went backwards).
        latest_only : bool
            When these samples complete several windows, fit only the newest (the others are
            counted in :attr:`skipped`): for a node that fell behind.
        """
        if reset:
            self.reset()
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        n = t.shape[0]
        if n == 0:
            return []
        bt = np.concatenate([self._t, t])
        bA = np.concatenate([self._A, np.asarray(A, float).reshape(n, -1)])
        bV = np.concatenate([self._V, np.asarray(V, float).reshape(n, -1)])
        bX = np.concatenate([self._X, np.asarray(X, float).reshape(n, -1)])
        bU = np.concatenate([self._U, np.asarray(U, float).reshape(n, -1)])
        base = self._count - self._t.shape[0]      # stream index of bt[0]
        self._count += n
        ends = []
        while self._next_end <= self._count:
            ends.append(self._next_end)
            self._next_end += self.hop
        if latest_only and len(ends) > 1:
            self.skipped += len(ends) - 1
            self._index += len(ends) - 1
            ends = ends[-1:]
        out = []
        for e in ends:
            lo, hi = e - self.window - base, e - base
            pw = PendingWindow(self._index, bt[lo:hi], bA[lo:hi], bV[lo:hi], bX[lo:hi],
                               bU[lo:hi])
            self._index += 1
            out.append(self.fit(pw) if fit else pw)
        keep = self.window
        self._t, self._A, self._V, self._X, self._U = \
            bt[-keep:], bA[-keep:], bV[-keep:], bX[-keep:], bU[-keep:]
        return out

    # ------------------------------------------------------------------ offline
    def windows(self, t_ns, A, V, X, U) -> Iterator[WindowEstimate]:
        """Identify every window of whole arrays (e.g. read from a bag): the same windows as
        :meth:`push` would produce for the same samples. Resets first.

        Rows with NaN/Inf on any channel are dropped first (as the aligner would).
        """
        self.reset()
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        n = t.shape[0]
        A, V, X = (np.asarray(a, float).reshape(n, -1) for a in (A, V, X))
        U = np.asarray(U, float).reshape(n, -1)
        good = np.isfinite(A).all(1) & np.isfinite(V).all(1) & np.isfinite(X).all(1) & \
            np.isfinite(U).all(1)
        if not good.all():
            t, A, V, X, U = t[good], A[good], V[good], X[good], U[good]
            n = t.shape[0]
        e = self.window
        while e <= n:
            w = slice(e - self.window, e)
            pw = PendingWindow(self._index, t[w], A[w], V[w], X[w], U[w])
            self._index += 1
            yield self.fit(pw)
            e += self.hop
        self._count = n

    # ------------------------------------------------------------------ the fit
    def fit(self, pw: 'PendingWindow') -> WindowEstimate:
        """Identify one window (filter, ``identify``); never raises: errors become
        ``WindowEstimate.error``. Safe to call from another thread than :meth:`push`."""
        t0 = time.perf_counter()
        t, A, V, X, U = pw.t_ns, pw.acceleration, pw.velocity, pw.displacement, pw.force
        est = WindowEstimate(pw.index, int(t[0]), int(t[-1]), int(t.shape[0]))
        try:
            dropped = 0
            if self.lowpass_hz > 0:
                t, A, V, X, U, dropped = self._filter(t, A, V, X, U)
                est.filter_dropped = dropped
                est.n_samples = int(t.shape[0])
            identify, SampleData = self._library()
            data = SampleData(acceleration=A, velocity=V, displacement=X, force=U,
                              t=t * 1e-9)
            extra = {'order_check': True} if self.order_check else {}
            if self.denoise != 'auto':                 # identify's default is 'auto'
                extra['noise'] = self.denoise
            if self._own_identify and self.estimator == 'exact' and self._knot_hint:
                extra['knot_hint'] = dict(self._knot_hint)
            res = identify(data, self.desc, order=self.order, scheme=self.scheme,
                           estimator=self.estimator, **extra)
            params = dict(res.parameters())
            bad = [k for k, v in params.items()
                   if not isinstance(v, (int, float, np.floating)) or not math.isfinite(v)]
            if bad:
                est.error = f'non-finite estimate of {", ".join(bad)}'
            elif not params:
                est.error = 'the identification returned no parameters'
            else:
                est.result = res
                pol = getattr(res, 'polish', None)
                if self._own_identify and pol is not None:
                    self._knot_hint = {self.desc.links[lk].name: x
                                       for lk, x in pol.knots.items()}
                self._gate(est)
        except ValueError as exc:               # IdentificationError is a ValueError
            est.error = str(exc) or exc.__class__.__name__
        except Exception as exc:  # noqa: BLE001 - a window must never take the caller down
            est.error = f'internal error: {exc.__class__.__name__}: {exc}'
        est.fit_time_s = time.perf_counter() - t0
        return est

    def _gate(self, est: WindowEstimate):
        """The data-quality gate (N7): a residual far above the recent windows' is suspect."""
        mse = getattr(est.result, 'mse_percent', None)
        if not isinstance(mse, (int, float, np.floating)) or not math.isfinite(mse):
            return
        recent = self._mse_recent
        if len(recent) >= 3:
            med = float(np.median(recent))
            est.mse_ratio = float(mse) / med if med > 0 else math.inf
            if self.max_mse_ratio > 0 and est.mse_ratio > self.max_mse_ratio:
                est.suspect = (f'residual (MSE) {float(mse):.3g} % is {est.mse_ratio:.3g} x the '
                               f'median {med:.3g} % of the last {len(recent)} windows (a sensor '
                               f'fault, or the system changed?)')
                self.suspects += 1
                verdict = getattr(est.result, 'verdict', None)
                if verdict is not None:         # every surface tells the same truth
                    verdict.add('warn', f'data quality: {est.suspect}')
        recent.append(float(mse))

    def _library(self):
        if self._identify is None or self._sample_data is None:
            from . import SampleData, identify   # the lead's library (lazy: no cycle)
            if self._identify is None:          # with the verdict, which the tools publish
                self._identify = functools.partial(identify, verdict=True)
                self._own_identify = True
            if self._sample_data is None:
                self._sample_data = SampleData
        return self._identify, self._sample_data

    def _filter(self, t, A, V, X, U):
        from . import lowpass
        if self.sample_rate_hz > 0:
            fs = self.sample_rate_hz
        else:
            d = np.diff(t)
            d = d[d > 0]
            if d.size == 0:
                raise ValueError('cannot estimate the sample rate of this window')
            fs = 1e9 / float(np.median(d))
        if self.lowpass_hz >= fs / 2:
            raise ValueError(f'lowpass_hz {self.lowpass_hz:g} is not below the Nyquist '
                             f'frequency {fs / 2:g} Hz of this stream')
        nd = A.shape[1]
        Y = np.concatenate([A, V, X, U], axis=1)
        cuts = np.flatnonzero(np.diff(t) > 1.5e9 / fs) + 1
        segs = np.split(np.arange(t.shape[0]), cuts)
        keep, out = [], []
        for s in segs:
            if s.shape[0] < self.min_filter_segment:
                continue                          # too short to filter well: leave it out
            out.append(lowpass(Y[s], self.lowpass_hz, fs))
            keep.append(s)
        if not keep:
            raise ValueError('every gap-free segment of the window is too short to filter')
        idx = np.concatenate(keep)
        Yf = np.concatenate(out)
        dropped = int(t.shape[0] - idx.shape[0])
        return (t[idx], Yf[:, :nd], Yf[:, nd:2 * nd], Yf[:, 2 * nd:3 * nd], Yf[:, 3 * nd:],
                dropped)
