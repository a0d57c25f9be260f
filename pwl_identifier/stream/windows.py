"""Sliding-window identification of aligned samples: :class:`WindowedIdentifier` (no ROS here).

A sliding window of aligned samples (:class:`pwl_identifier.stream.align.SampleAligner`'s output;
every sample is an independent row of the least-squares problem of Eqs. 22-24, so gaps do not
break a window); refits every ``hop`` new samples, optionally after a zero-phase low-pass
filter inside the window, by calling :func:`pwl_identifier.method.dpe.identify`.
:meth:`WindowedIdentifier.push` is incremental (the node); :meth:`WindowedIdentifier.windows`
runs over whole arrays (a bag) and yields the very same windows. The order check (a fit at
p + 2, :meth:`WindowedIdentifier.check_order`) is the same function in the node, which runs it
after publishing the window's estimate, and offline.

Units: time in ns (int64), displacement m, velocity m/s, acceleration m/s^2, force N.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import numpy as np

from pwl_identifier.contract import (DEFAULT_ESTIMATOR, DEFAULT_MAX_MSE_RATIO, DEFAULTS,
                                     validate_settings)
from pwl_identifier.method.data import SampleData
from pwl_identifier.method.dpe import identify as _identify, order_sensitivity
from pwl_identifier.method.filtering import lowpass
from pwl_identifier.method.spring_choice import CANDIDATES, compare_springs
from pwl_identifier.method.system import SystemDescription

__all__ = ['PendingWindow', 'WindowEstimate', 'WindowedIdentifier']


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
        """The result's :class:`pwl_identifier.method.adequacy.Verdict` (None without one)."""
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
        ``identify(SampleData, desc, order=, scheme=, estimator=)``; default
        :func:`pwl_identifier.identify` with the verdict (injectable for tests).
    defer_order_check : bool
        With ``order_check``, :meth:`fit` leaves the order check out: the caller runs
        :meth:`check_order` itself (the node, after publishing the estimate).
    """

    #: Identified windows the data-quality gate compares a window's MSE with.
    MSE_HISTORY = 8

    def __init__(self, desc: SystemDescription, window: int = DEFAULTS['window'],
                 hop: int | None = None, order: int = DEFAULTS['order'],
                 scheme: str = DEFAULTS['scheme'], polish: bool | None = None,
                 lowpass_hz: float = DEFAULTS['lowpass_hz'],
                 sample_rate_hz: float = DEFAULTS['sample_rate_hz'],
                 identify: Callable | None = None, sample_data: Callable | None = None,
                 order_check: bool = False, max_mse_ratio: float = DEFAULT_MAX_MSE_RATIO,
                 denoise: str = DEFAULTS['denoise'], estimator: str | None = None,
                 defer_order_check: bool = False):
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
        #: True when the library's identify is in use (not an injected one)
        self._own_identify = identify is None
        self._identify = functools.partial(_identify, verdict=True) if identify is None \
            else identify
        self.defer_order_check = bool(defer_order_check)
        #: ``{link: xs}`` of the newest window's exact-basis estimate (the next one's hint)
        self._knot_hint: dict = {}
        self._sample_data = SampleData if sample_data is None else sample_data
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
    def fit(self, pw: PendingWindow) -> WindowEstimate:
        """Identify one window (filter, ``identify``, and the order check unless
        ``defer_order_check``); never raises: errors become ``WindowEstimate.error``. Safe to
        call from another thread than :meth:`push`."""
        est = self._fit(pw)
        if self.order_check and not self.defer_order_check:
            est = self.check_order(pw, est)
        return est

    def check_order(self, pw: PendingWindow, est: WindowEstimate) -> WindowEstimate:
        """The order check of window ``pw``, whose estimate is ``est``: fit order p + 2 (the
        closed form) and report how much every parameter moves
        (:func:`pwl_identifier.method.dpe.order_sensitivity`, the truncation bias the standard
        errors miss).

        Returns a new :class:`WindowEstimate` whose result (a copy) carries
        ``order_sensitivity``; ``est`` itself is not changed (it may be published already).
        Returns ``est`` when it has no result, when p + 2 > 49 or when the fit at p + 2 fails.
        """
        if not est.ok or self.order + 2 > 49:
            return est
        t0 = time.perf_counter()
        try:
            data = self._window_data(pw)[0]
            identify = _identify if self._own_identify else self._identify
            # the window's noise is known: a clean one needs no second noise estimate
            noisy = (getattr(est.result, 'extra', None) or {}).get('noise', {}).get('applied')
            higher = identify(data, self.desc, order=self.order + 2, scheme=self.scheme,
                              estimator='two_step', noise=self.denoise if noisy else 'off')
            sensitivity = order_sensitivity(est.result, higher)
        except Exception:  # noqa: BLE001 - the check is a courtesy: the estimate stands
            return est
        result = copy.copy(est.result)          # shallow: only this attribute differs
        result.order_sensitivity = sensitivity
        return dataclasses.replace(est, result=result,
                                   fit_time_s=est.fit_time_s + time.perf_counter() - t0)

    def compare_springs(self, pw: PendingWindow) -> dict:
        """Which spring type each link of window ``pw`` supports: linear, symmetric (pwl),
        bilinear or asymmetric, by :func:`pwl_identifier.method.spring_choice.compare_springs`
        on the window's data at the window's order, fused channels only when ``denoise`` is
        ``'auto'`` (links of other types are not compared).

        Returns
        -------
        dict
            ``{link: SpringComparison}``.

        Raises
        ------
        IdentificationError, ValueError
            When the window cannot be compared.
        """
        data = self._window_data(pw)[0]
        links = [lk.name for lk in self.desc.links if lk.spring in CANDIDATES]
        if not links:
            return {}
        return compare_springs(data, self.desc, links, order=self.order, denoise=self.denoise)

    def _window_data(self, pw: PendingWindow):
        """``(SampleData, rows dropped by the filter)`` of a window."""
        t, A, V, X, U = pw.t_ns, pw.acceleration, pw.velocity, pw.displacement, pw.force
        dropped = 0
        if self.lowpass_hz > 0:
            t, A, V, X, U, dropped = self._filter(t, A, V, X, U)
        return self._sample_data(acceleration=A, velocity=V, displacement=X, force=U,
                                 t=t * 1e-9), dropped

    def _fit(self, pw: PendingWindow) -> WindowEstimate:
        t0 = time.perf_counter()
        t = pw.t_ns
        est = WindowEstimate(pw.index, int(t[0]), int(t[-1]), int(t.shape[0]))
        try:
            data, dropped = self._window_data(pw)
            if self.lowpass_hz > 0:
                est.filter_dropped = dropped
                est.n_samples = int(t.shape[0]) - dropped
            extra = {}
            if self.denoise != 'auto':                 # identify's default is 'auto'
                extra['noise'] = self.denoise
            if self._own_identify and self.estimator == 'exact' and self._knot_hint:
                extra['knot_hint'] = dict(self._knot_hint)
            res = self._identify(data, self.desc, order=self.order, scheme=self.scheme,
                                 estimator=self.estimator, **extra)
            self._accept(est, res)
        except ValueError as exc:               # IdentificationError is a ValueError
            est.error = str(exc) or exc.__class__.__name__
        except Exception as exc:  # noqa: BLE001 - a window must never take the caller down
            est.error = f'internal error: {exc.__class__.__name__}: {exc}'
        est.fit_time_s = time.perf_counter() - t0
        return est

    def _accept(self, est: WindowEstimate, res):
        """Keep ``res`` in ``est`` unless its estimates are not finite; gate it."""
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

    def _filter(self, t, A, V, X, U):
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
