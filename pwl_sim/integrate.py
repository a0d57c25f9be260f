"""Fixed-step fourth-order Runge-Kutta integration of the PWL equations of motion.

The integrator is classical RK4 (stages at ``t``, ``t + h/2``, ``t + h/2``, ``t + h``) with a
fixed step ``h = 1 / (rate_hz * substeps)``. The external force is given on the *fine grid* of
spacing ``h/2`` (``2 * substeps + 1`` values per sample interval, the first being the force at
the sample), so that every stage uses a defined force value.

Knots (default ``locate_knots=True``): inside one *branch region* (every link with knots on one
piece of its force, between two of its breakpoints: its spring type's
:meth:`~pwl_identifier.method.springs.SpringType.pieces`; a PWL link of Eq. 1 has three,
``delta < -xs``, ``|delta| <= xs`` and ``delta > xs``) the right-hand side is a smooth
(affine) field, and RK4 is applied to that field. A substep in which the motion crosses a knot is
split there: the crossing time is found on the cubic Hermite interpolant of the substep (an error
``e`` in it costs only ``O(e^2)``, the two branches' fields agreeing on the knot), RK4 steps to
it on the old branch's field and on from it on the new one's (the force between the fine-grid
points being the quadratic through the substep's three force values). This keeps RK4's fourth
order, which the kink otherwise cuts to about two (``locate_knots=False``: plain RK4 on the
kinked equations, :func:`rk4_reference`).

Speed: in one branch region, ``substeps`` RK4 steps compose into one affine map of
``z = [1, y, U]`` (state at the sample and the interval's fine-grid forces). The same affine maps
give every stage's link deltas. Sample intervals are advanced in batches: one matrix-vector
product per interval gives the next state, then one matrix product per batch gives every stage
point's distance to the region's bounds (kept ``GRAZE_MARGIN xs`` away from the knots when they
are located). The verdict is that of the per-interval arithmetic whatever the batch size (within
a rounding band of a bound it is re-taken per interval), so chunked runs stay bit-identical to
one-go runs. When a stage leaves the region, the substeps before are taken from the composite
map, the offending substep is stepped across the knot (or, plain, is one RK4 step on the
nonlinear equations), and the rest of the interval continues from the new region.

Across a knot the work is per crossing, so it is kept to a few small products: an RK4 step of
any size ``tau`` from any time ``t`` in the substep, on a region's field with the quadratic
force, is a polynomial in ``(tau, t)`` whose matrices are precomputed per region (one
matrix-vector product and one dot with the 18 powers ``tau^p t^q``); the states come with their
PWL links' deltas and rates; the Hermite check is scalar arithmetic per bound, with the cubic's
Bezier control values rejecting most bounds and, otherwise, the exact first exceedance (the
cubic's monotone pieces, safeguarded Newton), so that a brief excursion past a knot between any
two points of the step is seen.

Many DOFs: every link crosses its knots on its own, so the motion enters a new branch region
hundreds of times per simulated second (about 350 at 20 DOFs), and building a region's maps,
not stepping, dominates. From ``_DIRECT_STEP_DOFS`` DOFs on (knots located):

* the steps across a knot take RK4's four stages directly (the same step, to rounding, without
  a polynomial form to build);
* a region is first stepped substep by substep on its *field*: one product of a small matrix
  (built per region in about a tenth of the composite maps' time) with ``[1, y, u0, uh, u1]``
  gives the substep's end state and the Bezier control values of every bound's cubic Hermite
  over it, which enclose the cubic; a substep whose values are all clear of the bounds (by
  ``GRAZE_MARGIN xs``) has no located crossing, the others are located steps. Only once the
  motion has spent ``_COMPOSITE_AFTER_PER_DOF2 n^2`` intervals in a region are its composite
  maps built;
* their check rows are the same Bezier control values over every substep (no stage points),
  and the maps kept are bounded by memory (``max_cache_bytes``), not only by their number (the
  fields by ``_MAX_FIELD_BYTES``; which path an interval takes depends on the fields alone, so
  the maps' cache is speed only).

The results agree with the composite path to rounding (a 20-DOF chain: 6e-14 of its range over
1 s) and keep fourth order (test_sim_many_dofs).

Measured (``benchmarks/bench_sim.py``, medians of 7 runs on this 2-core machine while other jobs
ran): the paper's SDOF case (4 s at 1 kHz, about 400 knot crossings) in 17-29 ms, 140-230x real
time (the previous scheme, about 0.1 ms per crossing: 40-63x; 3.6-3.9x slower side by side); the
3DOF case (10 s at 500 Hz) in 22-40 ms, 250-440x (previously 107-195x; 1.9-2.3x). Plain RK4
(``locate_knots=False``) takes about as long.
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections import OrderedDict

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .model import Model

__all__ = ['RK4Integrator', 'rk4_reference', 'GRAZE_MARGIN']

#: Relative distance to a knot within which an RK4 stage point counts as "near" (see _build).
GRAZE_MARGIN = 1e-3
#: Sample intervals per batch (speed only, not results): after a crossing, _MIN_BATCH or two more
#: than the batch's intervals before it, doubled while no interval leaves its region, never more
#: than _MAX_BATCH (the size of the work buffers).
_MIN_BATCH = 8
_MAX_BATCH = 256
#: Relative band about a region bound within which the batch check's verdict is re-taken with
#: the per-interval arithmetic (a matrix product's rounding may depend on the batch size).
_RECHECK_BAND = 1e-8
#: Relative distance past a bound at a substep's start that counts as on it when the motion heads
#: back inside: the error of the Hermite-located step onto a knot (up to 8e-9 in the paper's SDOF
#: at the default step; a larger one flips back and steps on as before, correct but slower).
_START_BAND = 1e-6
#: Powers of the step and of the start time in the polynomial form of an RK4 step.
_P_TAU, _P_T = 6, 3
#: From this many DOFs on, knot-located steps use RK4's stages instead of a polynomial form.
_DIRECT_STEP_DOFS = 6
#: From _DIRECT_STEP_DOFS DOFs on, a region's composite maps are built only once the motion has
#: spent ``_COMPOSITE_AFTER_PER_DOF2 * n**2`` sample intervals in it (rounded up), stepped
#: substep by substep until then (see _step_fields). On the benchmark's chain the best of the
#: counts 0, 3, 10, 30 and 100 was about 3 at 6 DOFs, 10-30 at 10 and 30-100 at 20: this gives
#: 3, 8 and 30.
_COMPOSITE_AFTER_PER_DOF2 = 0.075
#: Memory the kept regions' maps may hold together (see RK4Integrator, max_cache_bytes).
_MAX_CACHE_BYTES = 64 * 2**20
#: Memory the kept regions' fields (see _field) may hold together: fixed, since which path an
#: interval takes depends on them (the composite maps' cache is speed only).
_MAX_FIELD_BYTES = 32 * 2**20


class _RegionMaps:
    """Composite RK4 maps and per-region constants of one branch region (see module docstring).

    Attributes
    ----------
    Wst : (2n, nz) the interval's end state from ``z``;  Ys : (S + 1, 2n, nz) the state after
    ``j`` substeps;
    C, Ct : (rows, nz) and its transpose, the stage points' bound values; b : their limits;
    b_lo, b_hi : the re-check band's edges (b_hi a list);  cut, row_sub, row_first : lists
    over rows;  sign, bnd, tol, band : lists per bound (``sign * delta <= bnd``, m);
    F3 : (18 (2n + 2 Lp), 1 + 2n + 3 nf) the polynomial RK4 step (state and ``P2 @ state``),
    None from _DIRECT_STEP_DOFS on;
    flip_link, flip_to : lists;  region : tuple of the links' branches;  nr : number of bounds;
    A, g : the region's field ``y' = A y + g + G u``;  nbytes : memory held (the cache's budget).
    A region's *field* (_build_field) has the bounds' lists, A, g, nbytes and instead of the maps
    Wh : (2n + 4 nr, 1 + 2n + 3 nf) one substep's end state and Bezier values from
    ``[1, y, u0, uh, u1]``;  lim : their limits;  stepped : intervals stepped in the region.
    """

    __slots__ = ('Wst', 'Ys', 'C', 'Ct', 'b', 'b_lo', 'b_hi', 'cut', 'row_sub',
                 'row_first', 'sign', 'bnd', 'tol', 'band', 'F3', 'flip_link', 'flip_to',
                 'region', 'nr', 'A', 'g', 'nbytes', 'Wh', 'lim', 'stepped')

    def __init__(self, **kw):
        for k, v in kw.items():
            setattr(self, k, v)


class RK4Integrator:
    """Advance the state over sample intervals with ``substeps`` RK4 steps each.

    Parameters
    ----------
    model : Model
        The equations of motion.
    rate_hz : float
        Sample rate, Hz.
    substeps : int
        RK4 steps per sample interval (``h = 1 / (rate_hz * substeps)``).
    max_regions : int, optional
        How many branch regions' composite maps to keep at most (least recently used are
        dropped first).
    locate_knots : bool, optional
        Step to every knot crossing (default) or plain RK4 through the kinks.
    max_cache_bytes : int, optional
        Memory the kept maps may hold together (default 64 MiB; a region's maps grow as
        ``n^2``: about 1.3 MB at 20 DOFs, so this bound, not ``max_regions``, then decides).
    """

    def __init__(self, model: Model, rate_hz: float, substeps: int, max_regions: int = 256,
                 locate_knots: bool = True, max_cache_bytes: int | None = None):
        self.model = model
        self.locate_knots = bool(locate_knots)
        self._max_crossings = 8
        self.S = int(substeps)
        self.h = 1.0 / (float(rate_hz) * self.S)
        n, nf = model.n_dofs, model.n_forced
        self.n, self.nf = n, nf
        self.n_state = n2 = 2 * n
        self.nz = nz = 1 + 2 * n + (2 * self.S + 1) * nf
        self._max_regions = int(max_regions)
        self._max_bytes = _MAX_CACHE_BYTES if max_cache_bytes is None else int(max_cache_bytes)
        self._cache_bytes = 0
        self._maps: OrderedDict[tuple, _RegionMaps] = OrderedDict()
        self._fields: OrderedDict[tuple, _RegionMaps] = OrderedDict()
        self._field_bytes = 0
        # many DOFs: a located step's RK4 stages are computed directly rather than from a
        # per-region polynomial form, whose build then dominates (regions change too often)
        self._direct = n >= _DIRECT_STEP_DOFS
        # ... and the composite check uses the Hermite cubics' control values (see _hull_rows)
        self._hull = self._direct and self.locate_knots
        self._composite_after = math.ceil(_COMPOSITE_AFTER_PER_DOF2 * n * n)
        # the links with breakpoints (knots), their breakpoints and pieces
        self._pwl_idx = np.array([j for j, b in enumerate(model.breaks) if b], dtype=int)
        self._Bp = model.B[self._pwl_idx]
        self._breaks = [model.breaks[j] for j in self._pwl_idx.tolist()]
        # the length that scales the slack and band of a break at zero (a cracked beam's
        # knot), where |break| gives none: 1e-3 of the largest break, or 1 um
        nonzero = [abs(b) for bs in self._breaks for b in bs if b != 0]
        self._zero_scale = 1e-3 * max(nonzero) if nonzero else 1e-6
        self._kr0 = np.array([s[0] for s in model.slopes])
        self._br0 = np.array([o[0] for o in model.offsets])
        Lp = self._pwl_idx.size
        # the PWL links' deltas and their rates from a state: [Bp x; Bp v]
        self._P2 = np.zeros((2 * Lp, 2 * n))
        self._P2[:Lp, :n] = self._Bp
        self._P2[Lp:, n:] = self._Bp
        self._minv = 1.0 / model.m
        self._B, self._nB = model.B, -model.B
        self._c = model.c
        self._forced = model.forced
        # affine pieces shared by every region
        self._C_mat = model.B.T @ (model.c[:, None] * model.B)
        G = np.zeros((2 * n, max(nf, 0)))
        for j, i in enumerate(model.forced):
            G[n + i, j] = self._minv[i]
        self._G = G
        # _build_field's w -> y (identity) and its stages' force terms (v rows)
        M = 1 + 2 * n + 3 * nf
        W = np.zeros((2 * n, M))
        W[:, 1:1 + 2 * n] = np.eye(2 * n)
        ev = np.zeros((3, n, M))
        for i in range(3):
            ev[i, :, 1 + 2 * n + i * nf:1 + 2 * n + (i + 1) * nf] = G[n:]
        self._field_tmpl = (W, ev)
        self._row_info = {}     # nr -> (cut, row_sub, row_first) of a region's check rows
        # the force's place in every substep's stages 1 and 2-3 (fine-grid points 2j, 2j + 1)
        S = self.S
        self._Gpat = np.zeros((2, S, 2 * n, nz))
        for j in range(S):
            for i in range(2):
                c = 1 + 2 * n + (2 * j + i) * nf
                self._Gpat[i, j, :, c:c + nf] = G
        # work buffers: a batch's rows z_k = [1, y_k, U_k] (row k + 1's y written from row k),
        # a re-based z inside an interval, and the polynomial step's [1, y, u0, uh, u1]
        self._Zb = np.zeros((_MAX_BATCH + 1, nz))
        self._Zb[:, 0] = 1.0
        self._rows = list(self._Zb)
        self._outs = [self._Zb[i + 1, 1:1 + n2] for i in range(_MAX_BATCH)]
        self._zr = np.zeros(nz)
        self._zr[0] = 1.0
        self._w = np.zeros(1 + n2 + 3 * nf)
        self._w[0] = 1.0
        self._ws = self._w.copy()           # the substep-wise path's [1, y, u0, uh, u1]
        self.regions_built = 0
        self.fields_built = 0

    def _scale_of(self, bound: float) -> float:
        """Length scale of a bound's slack and band: ``|bound|``, or for a bound at zero
        ``_zero_scale`` (without it a crossing of zero is never "on" the knot)."""
        return abs(bound) if bound != 0 else self._zero_scale

    # ------------------------------------------------------------------ regions
    def region_of(self, x) -> np.ndarray:
        """Piece of every link with knots at displacement ``x`` (index between its
        breakpoints; PWL: 0 below ``-xs``, 1 for ``|delta| <= xs``, 2 above ``xs``)."""
        return np.array(self._region_key(x), dtype=np.int8)

    def _region_key(self, x) -> tuple:
        # on a breakpoint: the piece nearer to zero (PWL: |delta| <= xs is inside)
        return tuple(bisect_left(b, d) if d > 0 else bisect_right(b, d)
                     for d, b in zip((self._Bp @ x).tolist(), self._breaks))

    def _region_maps(self, key: tuple) -> _RegionMaps:
        maps = self._maps.get(key)
        if maps is not None:
            self._maps.move_to_end(key)
            return maps
        maps = self._build(key)
        self._maps[key] = maps
        self._cache_bytes += maps.nbytes
        self.regions_built += 1
        while len(self._maps) > 1 and (len(self._maps) > self._max_regions
                                       or self._cache_bytes > self._max_bytes):
            self._cache_bytes -= self._maps.popitem(last=False)[1].nbytes
        return maps

    def _field(self, key: tuple) -> _RegionMaps:
        """A region's field and one-substep map (many DOFs, knots located): cheap to build, no
        composite maps (see _step_fields); least recently used dropped past
        ``_MAX_FIELD_BYTES``. Its ``stepped`` counts the intervals stepped in the region."""
        fld = self._fields.get(key)
        if fld is not None:
            self._fields.move_to_end(key)
            return fld
        fld = self._build_field(key)
        self.fields_built += 1
        self._fields[key] = fld
        self._field_bytes += fld.nbytes
        while len(self._fields) > 1 and self._field_bytes > _MAX_FIELD_BYTES:
            self._field_bytes -= self._fields.popitem(last=False)[1].nbytes
        return fld

    def _build_field(self, key: tuple) -> _RegionMaps:
        """The region's field ``A, g``, its bounds (as _build) and ``Wh``: from ``w = [1, y, u0,
        uh, u1]``, one RK4 substep's end state ``y1`` and the Bezier control values of every
        bound's cubic Hermite over the substep (``R x0``, ``R (x0 + h/3 v0)``, ``R (x1 - h/3
        v1)``, ``R x1``), to compare with ``lim`` (the bounds less GRAZE_MARGIN, as in the
        composite check)."""
        n, nf, h, N = self.n, self.nf, self.h, self.n_state
        A, g = self._field_of(key)
        sel_rows, sel_sign, bounds, flip_to = self._bounds_of(key)
        nr = len(bounds)
        R = np.asarray(sel_sign)[:, None] * self._Bp[np.asarray(sel_rows, dtype=int)] \
            if nr else np.zeros((0, n))
        bnd = np.asarray(bounds, float)
        M = 1 + N + 3 * nf
        # RK4's stages on w: k = A P + e, whose x rows are P's v rows (g and the force act on
        # the v rows only), so only the v rows take a product
        Av = A[n:]
        W, ev = self._field_tmpl
        ev = ev.copy()
        ev[:, :, 0] = g[n:]
        inc = np.zeros((N, M))
        P = W
        for c, i, f in ((0.5, 0, 1.0), (0.5, 1, 2.0), (1.0, 1, 2.0), (None, 2, 1.0)):
            k = np.empty((N, M))
            k[:n] = P[n:]
            np.dot(Av, P, out=k[n:])
            k[n:] += ev[i]
            inc += f * k
            if c is not None:
                P = W + (c * h) * k
        W1 = W + (h / 6.0) * inc
        Wh = np.empty((N + 4 * nr, M))
        Wh[:N] = W1
        # the start's values act on w's y alone
        Wh[N:N + 2 * nr] = 0.0
        Wh[N:N + nr, 1:1 + n] = R
        Wh[N + nr:N + 2 * nr, 1:1 + n] = R
        Wh[N + nr:N + 2 * nr, 1 + n:1 + N] = (h / 3.0) * R
        Rx1 = R @ W1[:n]
        Wh[N + 3 * nr:] = Rx1
        Wh[N + 2 * nr:N + 3 * nr] = Rx1 - (h / 3.0) * (R @ W1[n:])
        lim = np.concatenate((bnd - GRAZE_MARGIN * np.abs(bnd),) * 4)
        return _RegionMaps(Wh=Wh, lim=lim, stepped=0, sign=sel_sign, bnd=bounds,
                           tol=[1e-10 * self._scale_of(x) for x in bounds],
                           band=[_START_BAND * self._scale_of(x) for x in bounds],
                           F3=None, flip_link=sel_rows, flip_to=flip_to, region=tuple(key),
                           nr=nr, A=A, g=g, nbytes=Wh.nbytes + A.nbytes + lim.nbytes)

    def _field_of(self, key):
        """The region's field ``y' = A y + g + G u`` (A, g)."""
        mdl, n = self.model, self.n
        N = 2 * n
        # spring of every link in this region: f = kr * delta + br (its piece's)
        kr = self._kr0.copy()
        br = self._br0.copy()
        for lk, r in zip(self._pwl_idx.tolist(), key):
            kr[lk] = mdl.slopes[lk][r]
            br[lk] = mdl.offsets[lk][r]
        K = mdl.B.T @ (kr[:, None] * mdl.B)
        A = np.zeros((N, N))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -self._minv[:, None] * K
        A[n:, n:] = -self._minv[:, None] * self._C_mat
        g = np.zeros(N)
        g[n:] = -self._minv * (mdl.B.T @ br)
        return A, g

    def _bounds_of(self, key):
        """The region's bounds: link, sign, limit and the piece a crossing leads to (lists;
        ``sign * delta <= limit`` inside): the breakpoint above the link's piece first, then
        the one below."""
        sel_rows, sel_sign, bounds, flip_to = [], [], [], []
        for j, reg in enumerate(key):
            breaks = self._breaks[j]
            if reg < len(breaks):
                sel_rows.append(j)
                sel_sign.append(1.0)
                bounds.append(breaks[reg])
                flip_to.append(reg + 1)
            if reg > 0:
                sel_rows.append(j)
                sel_sign.append(-1.0)
                bounds.append(-breaks[reg - 1])
                flip_to.append(reg - 1)
        return sel_rows, sel_sign, bounds, flip_to

    def _build(self, key: tuple) -> _RegionMaps:
        n, nf, S, h, nz = self.n, self.nf, self.S, self.h, self.nz
        N = 2 * n
        A, g = self._field_of(key)
        # constraint rows of one stage point P (2n x nz): rows @ P[:n] <= bounds
        # crossing a row's bound moves link sel_rows[i] to branch flip_to[i]
        sel_rows, sel_sign, bounds, flip_to = self._bounds_of(key)
        R = np.asarray(sel_sign)[:, None] * self._Bp[np.asarray(sel_rows, dtype=int)] \
            if sel_rows else np.zeros((0, n))
        bnd = np.asarray(bounds, float)
        nr = R.shape[0]

        M = 1 + N + 3 * nf
        eye = np.eye(N)
        Gm = self._G
        F3 = None
        if not self._direct:
            # one RK4 step of size tau on y' = A y + d0 + d1 s + d2 s^2 (s from the step's start),
            # y1 = sum_p tau^p (Qy_p y + Q0_p d0 + Q1_p d1 + Q2_p d2), from the stages
            # k1 = A y + d0, k2,3 = A (y + tau/2 k1,2) + d(tau/2), k4 = A (y + tau k3) + d(tau)
            A2 = A @ A
            A3 = A2 @ A
            Qy, Q0, Q1, Q2 = np.zeros((4, _P_TAU, N, N))
            for P, terms in ((Qy, ((0, eye), (1, A), (2, A2 / 2.0), (3, A3 / 6.0),
                                   (4, (A3 @ A) / 24.0))),
                             (Q0, ((1, eye), (2, A / 2.0), (3, A2 / 6.0), (4, A3 / 24.0))),
                             (Q1, ((2, eye / 2.0), (3, A / 6.0), (4, A2 / 24.0))),
                             (Q2, ((3, eye / 3.0), (4, A / 12.0), (5, A2 / 48.0)))):
                for p, T in terms:
                    P[p] = T
            # in a substep with the force u(s) = u0 + q1 s + q2 s^2 through (u0, uh, u1) at
            # s = 0, h/2, h, a step from local time t has d0 = g + G u(t), d1 = G u'(t), d2 = G q2:
            # coefficient (p, q) of tau^p t^q acting on w = [1, y, u0, uh, u1]
            Zf = np.zeros_like(Gm)
            Gu0 = np.hstack([Gm, Zf, Zf])
            Gq1 = np.hstack([-3.0 * Gm, 4.0 * Gm, -Gm]) / h
            Gq2 = np.hstack([2.0 * Gm, -4.0 * Gm, 2.0 * Gm]) / (h * h)
            F = np.zeros((_P_TAU, _P_T, N, M))
            F[:, 0, :, 0] = Q0 @ g
            F[:, 0, :, 1:1 + N] = Qy
            F[:, 0, :, 1 + N:] = Q0 @ Gu0 + Q1 @ Gq1 + Q2 @ Gq2
            F[:, 1, :, 1 + N:] = Q0 @ Gq1 + 2.0 * (Q1 @ Gq2)
            F[:, 2, :, 1 + N:] = Q0 @ Gq2
            Fa = np.concatenate([F, self._P2 @ F], axis=2)
            F3 = Fa.reshape(-1, M)

        # composite maps: Ys[j] takes z = [1, y, U] to the state after j substeps
        # (from one substep's increment y1 - y on w = [1, y, u0, uh, u1], by RK4's stages)
        W = np.zeros((N, M))
        W[:, 1:1 + N] = eye
        E = np.zeros((3, N, M))
        E[:, :, 0] = g
        for i in range(3):
            E[i, :, 1 + N + i * nf:1 + N + (i + 1) * nf] = Gm
        k1 = A @ W + E[0]
        k2 = A @ (W + (0.5 * h) * k1) + E[1]
        k3 = A @ (W + (0.5 * h) * k2) + E[1]
        k4 = A @ (W + h * k3) + E[2]
        inc = (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        D, c1, Gam = inc[:, 1:1 + N], inc[:, 0], inc[:, 1 + N:]
        Ys = np.zeros((S + 1, N, nz))
        Ys[0, :, 1:1 + N] = eye
        for j in range(S):
            Y = Ys[j + 1]
            np.dot(D, Ys[j], out=Y)
            Y[:, 0] += c1
            Y[:, 1 + N + 2 * j * nf:1 + N + (2 * j + 3) * nf] += Gam
            Y += Ys[j]
        if self._hull:
            C, cut, row_sub, row_first = self._hull_rows(Ys, R, nr)
        else:
            C, (cut, row_sub, row_first) = self._stage_rows(Ys, A, g, R, nr)
        # the composite check keeps a margin (GRAZE_MARGIN xs) from the knots: a stage point that
        # close sends the interval to the substep-wise path, whose Hermite check also sees
        # excursions past a knot *between* stage points (a graze), which RK4's stages can miss
        margin = GRAZE_MARGIN * np.abs(bnd) if self.locate_knots else 0.0
        reps = C.shape[0] // max(nr, 1)
        b = np.broadcast_to(bnd - margin, (reps, nr)).ravel()
        band = np.broadcast_to(_RECHECK_BAND * np.abs(bnd), (reps, nr)).ravel()
        return _RegionMaps(Wst=np.ascontiguousarray(Ys[S]), Ys=Ys,
                           C=C, Ct=np.ascontiguousarray(C.T), b=b, b_lo=b - band,
                           b_hi=(b + band).tolist(), cut=cut,
                           row_sub=row_sub, row_first=row_first, sign=sel_sign, bnd=bounds,
                           # slack of each bound: crossings by less than this are none (m)
                           tol=[1e-10 * self._scale_of(x) for x in bounds],
                           band=[_START_BAND * self._scale_of(x) for x in bounds],
                           F3=F3, flip_link=sel_rows,
                           flip_to=flip_to, region=tuple(key), nr=nr, A=A, g=g,
                           nbytes=Ys.nbytes + 2 * C.nbytes + 3 * b.nbytes
                           + (0 if F3 is None else F3.nbytes))

    def _hull_rows(self, Ys, R, nr):
        """Check rows from the Hermite cubics' Bezier control values (many DOFs, knots
        located): per substep ``j`` and bound, ``R x_j``, ``R (x_j + h/3 v_j)`` and
        ``R (x_{j+1} - h/3 v_{j+1})`` (``x`` and ``v`` the substep states' halves), then the
        end state's ``R x_S``. The cubic of every bound over every substep lies within its
        control values, so a clear check means that :meth:`_first_crossing` finds no crossing
        in any substep (the only test a located step applies): no stage points to build."""
        S, n, nz, h = self.S, self.n, self.nz, self.h
        X = np.empty((3 * S + 1, n, nz))
        Z = X[:3 * S].reshape(S, 3, n, nz)
        Z[:, 0] = Ys[:S, :n]
        np.multiply(Ys[:S, n:], h / 3.0, out=Z[:, 1])
        Z[:, 1] += Ys[:S, :n]
        np.multiply(Ys[1:, n:], -h / 3.0, out=Z[:, 2])
        Z[:, 2] += Ys[1:, :n]
        X[3 * S] = Ys[S, :n]
        # one product: (nr, n) @ (n, (3S + 1) nz), rows back in the order substep, value, bound
        C = np.dot(R, X.transpose(1, 0, 2).reshape(n, -1)).reshape(nr, 3 * S + 1, nz)
        return np.ascontiguousarray(C.transpose(1, 0, 2)).reshape(-1, nz), *self._rows_of(3, nr)

    def _rows_of(self, per, nr):
        """``cut, row_sub, row_first`` of check rows laid out as ``per`` values of ``nr`` bounds
        per substep, the substep's start first (so that a prefix of rows covers whole
        substeps), then the end state's ``nr``."""
        S = self.S
        rows = self._row_info.get((per, nr))
        if rows is None:
            rows = self._row_info[per, nr] = (
                [per * nr * j + nr for j in range(S + 1)],
                [j for j in range(S) for _ in range(per * nr)] + [S] * nr,
                ([True] * nr + [False] * ((per - 1) * nr)) * S + [True] * nr)
        return rows

    def _stage_rows(self, Ys, A, g, R, nr):
        """Check rows from every substep's four RK4 stage points (the default)."""
        S, n, nz, h = self.S, self.n, self.nz, self.h
        # every substep's stage points (x rows only: the x rows of A P are P's v rows, and the
        # force and g act on the v rows only)
        Y0 = Ys[:S]
        Av, gv = A[n:], g[n:, None]
        X = np.empty((S, 4, n, nz))
        X[:, 0] = Y0[:, :n]
        K1v = Av @ Y0 + self._Gpat[0, :, n:]
        K1v[:, :, :1] += gv
        Y2 = np.concatenate([Y0[:, :n] + (0.5 * h) * Y0[:, n:], Y0[:, n:] + (0.5 * h) * K1v],
                            axis=1)
        X[:, 1] = Y2[:, :n]
        K2v = Av @ Y2 + self._Gpat[1, :, n:]
        K2v[:, :, :1] += gv
        X[:, 2] = Y0[:, :n] + (0.5 * h) * Y2[:, n:]
        X[:, 3] = Y0[:, :n] + h * (Y0[:, n:] + (0.5 * h) * K2v)
        # rows per substep: stage 1 (the substep's start) first, so that a prefix of rows covers
        # whole substeps; then the end state (on success the next interval keeps the region)
        C = np.concatenate([(R @ X).reshape(4 * S * nr, nz), R @ Ys[S, :n]])
        return C, self._rows_of(4, nr)

    # ------------------------------------------------------------------ explicit step
    def _accel(self, x, v, u):
        d = self._B @ x
        f = self.model.spring_force(d) + self._c * (self._B @ v)
        a = f @ self._nB
        if self.nf:
            a[self._forced] += u
        return a * self._minv

    def _explicit_step(self, y, u0, uh, u1):
        n, h = self.n, self.h
        x, v = y[:n], y[n:]
        a1 = self._accel(x, v, u0)
        x2, v2 = x + 0.5 * h * v, v + 0.5 * h * a1
        a2 = self._accel(x2, v2, uh)
        x3, v3 = x + 0.5 * h * v2, v + 0.5 * h * a2
        a3 = self._accel(x3, v3, uh)
        x4, v4 = x + h * v3, v + h * a3
        a4 = self._accel(x4, v4, u1)
        out = np.empty(2 * n)
        out[:n] = x + (h / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
        out[n:] = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return out

    def _kinked_step(self, y, u):
        """One plain RK4 substep on the kinked equations (``locate_knots=False``): every stage
        on the field of the branch region its point is in (the arithmetic of
        :meth:`_explicit_step` up to rounding, about 2x faster); ``u`` = ``[u0, uh, u1]``."""
        n, h = self.n, self.h
        fu = np.dot(u.reshape(3, self.nf), self._G.T)          # the force term at 0, h/2, h
        key, maps = self._region_key, self._region_maps
        m = maps(key(y[:n]))
        k1 = np.dot(m.A, y) + (m.g + fu[0])
        P = y + (0.5 * h) * k1
        m = maps(key(P[:n]))
        k2 = np.dot(m.A, P) + (m.g + fu[1])
        P = y + (0.5 * h) * k2
        m = maps(key(P[:n]))
        k3 = np.dot(m.A, P) + (m.g + fu[1])
        P = y + h * k3
        m = maps(key(P[:n]))
        k4 = np.dot(m.A, P) + (m.g + fu[2])
        return y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)

    # ------------------------------------------------------------------ stepping
    def _step_fields(self, key, y, U, m):
        """``m`` substeps one by one on the regions' fields (many DOFs, knots located; see
        _build_field), from ``y`` in region ``key`` with the forces ``U`` (the first substep's
        ``u0, uh, u1`` first, fine-grid points shared): one product per substep gives its end
        state and its bounds' Bezier control values; where one is near or past its bound, the
        substep is a located step. Returns the state and the region it ends in."""
        N, nf = self.n_state, self.nf
        w, dot = self._ws, np.dot
        fld = self._field(key)
        for i in range(m):
            w[1:1 + N] = y
            u = U[2 * i * nf:(2 * i + 3) * nf]
            w[1 + N:] = u
            o = dot(fld.Wh, w)
            if fld.nr and (o[N:] > fld.lim).any():
                y, key = self._located_step(y, o[:N], fld, u)
                if key != fld.region:
                    fld = self._field(key)
            else:
                y = o[:N]
        return y, fld.region

    def _fallback(self, z, maps, viol):
        """Finish one interval after the composite check of ``maps`` failed at row ``viol``.

        ``z`` is the interval's ``[1, y, U]`` (read only). Returns the state at the end of the
        interval and the branch region it is in (None: classify from the state).
        """
        n2, nf, S = self.n_state, self.nf, self.S
        locate = self.locate_knots
        dot = np.dot
        zc = z                  # [1, y, forces] re-based at the current substep
        j0 = 0                  # substeps done in this interval
        m = S                   # substeps left
        while True:
            j = maps.row_sub[viol]                 # first offending substep (m: end state only)
            if locate:
                # a substep's start (or the end state) outside: the crossing was in the one before
                js = j - 1 if maps.row_first[viol] and j > 0 else j
            else:
                js = min(j, m)
            if js >= m:
                return dot(maps.Ys[m], zc), None
            # the states at the start and (in this region) the end of substep js
            y0 = dot(maps.Ys[js], zc)
            base = 1 + n2 + 2 * js * nf
            u = zc[base:base + 3 * nf]             # u0, uh, u1 of the substep
            if locate:
                y, key = self._located_step(y0, dot(maps.Ys[js + 1], zc), maps, u)
            else:
                y, key = self._kinked_step(y0, u), None
            j0 += js + 1
            m -= js + 1
            if m == 0:
                return y, key
            if key is None:
                key = self._region_key(y[:n2 // 2])
            if self._hull and self._field(key).stepped < self._composite_after:
                return self._step_fields(key, y, z[1 + n2 + 2 * j0 * nf:], m)
            maps = self._region_maps(key)
            zr = self._zr
            zr[1:1 + n2] = y
            zr[1 + n2:1 + n2 + (2 * m + 1) * nf] = z[1 + n2 + 2 * j0 * nf:]
            zr[1 + n2 + (2 * m + 1) * nf:] = 0.0
            ncut = maps.cut[m]
            bad = dot(maps.C[:ncut], zr) > maps.b[:ncut]
            if not bad.any():
                return dot(maps.Ys[m], zr), key
            viol = int(bad.argmax())
            zc = zr

    # ------------------------------------------------------------------ knot location
    def _poly_step(self, maps, y, t, tau):
        """RK4 step of size ``tau`` from local time ``t`` of the substep on the region's field
        (the force in ``self._w``), from the polynomial form (see _build); returns the state
        and its PWL links' deltas and rates. At many DOFs (no polynomial form built), from
        RK4's four stages directly."""
        if maps.F3 is None:
            return self._stage_step(maps, y, t, tau)
        w = self._w
        w[1:1 + self.n_state] = y
        t2 = t * t
        p2 = tau * tau
        p3 = p2 * tau
        p4 = p3 * tau
        p5 = p4 * tau
        coef = [1.0, t, t2, tau, tau * t, tau * t2, p2, p2 * t, p2 * t2, p3, p3 * t, p3 * t2,
                p4, p4 * t, p4 * t2, p5, p5 * t, p5 * t2]      # tau^p t^q, p < 6, q < 3
        return np.dot(coef, np.dot(maps.F3, w).reshape(_P_TAU * _P_T, -1))

    def _stage_step(self, maps, y, t, tau):
        """:meth:`_poly_step` from the stages ``k1 = A y + d(0)``, ``k2,3 = A (y + tau/2
        k1,2) + d(tau/2)``, ``k4 = A (y + tau k3) + d(tau)``, ``d(s) = g + G u(t + s)`` with the
        substep's quadratic force ``u``: the same RK4 step, O(n^2) per call and nothing to
        build per region."""
        N, nf, h = self.n_state, self.nf, self.h
        A = maps.A
        if nf:
            u0, uh, u1 = self._w[1 + N:].reshape(3, nf)
            q1 = (-3.0 * u0 + 4.0 * uh - u1) / h
            q2 = (2.0 * u0 - 4.0 * uh + 2.0 * u1) / (h * h)
            s = np.array([t, t + 0.5 * tau, t + tau])[:, None]
            d = np.dot(u0 + s * (q1 + s * q2), self._G.T) + maps.g
        else:
            d = np.broadcast_to(maps.g, (3, N))
        k1 = np.dot(A, y) + d[0]
        k2 = np.dot(A, y + (0.5 * tau) * k1) + d[1]
        k3 = np.dot(A, y + (0.5 * tau) * k2) + d[1]
        k4 = np.dot(A, y + tau * k3) + d[2]
        y1 = y + (tau / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        return np.concatenate([y1, np.dot(self._P2, y1)])

    def _located_step(self, y, y1, maps, u):
        """One substep across knots: RK4 on the smooth field of the current branch region up to
        the first knot crossing (located on the cubic Hermite interpolant of the step), then on
        to the next region; returns the state and the region it ends in.

        ``y`` and ``y1`` are the states at the substep's start and (RK4 on this region's
        field) end; ``u`` the substep's forces at its start, middle and end. The crossing time
        needs little precision: both regions' fields agree on the knot, so an error e in it
        costs O(e^2) in the state.
        """
        h, N = self.h, self.n_state
        self._w[1 + N:] = u
        P2 = self._P2
        dl0, dl1 = np.dot(P2, y).tolist(), np.dot(P2, y1).tolist()
        t = 0.0
        for it in range(self._max_crossings):
            rem = h - t
            if it:
                ya = self._poly_step(maps, y, t, rem)
                y1, dl1 = ya[:N], ya[N:].tolist()
            if not maps.nr:
                return y1, maps.region
            hit = self._first_crossing(maps, dl0, dl1, rem)
            if hit is None:
                return y1, maps.region
            s_star, c = hit
            tau = s_star * rem
            if tau > 0:
                ya = self._poly_step(maps, y, t, tau)
                y, dl0 = ya[:N], ya[N:].tolist()
                t += tau
            region = list(maps.region)
            region[maps.flip_link[c]] = maps.flip_to[c]
            maps = self._field(tuple(region)) if self._hull else self._region_maps(tuple(region))
        return self._poly_step(maps, y, t, h - t)[:N], maps.region

    @staticmethod
    def _first_crossing(maps, dl0, dl1, rem):
        """First time (fraction ``s`` of ``rem``) at which a bound's cubic Hermite interpolant
        over a step of ``rem`` seconds exceeds its slack: ``(s, row)``, the lowest row on ties,
        or None. ``dl0``, ``dl1``: the PWL links' deltas and then their rates at the step's
        start and end (lists)."""
        nl = len(dl0) // 2
        link, sign, bnd, tol, band = maps.flip_link, maps.sign, maps.bnd, maps.tol, maps.band
        best, row = 2.0, -1
        for c in range(maps.nr):
            tc = tol[c]
            j, sg = link[c], sign[c]
            a0 = sg * dl0[j] - bnd[c]
            a1 = sg * dl0[nl + j] * rem
            if a0 > tc:
                # past the bound at the start: crossing now, unless by no more than the
                # interpolation error of the step that just reached a knot, heading inside
                if a1 >= 0.0 or a0 > band[c]:
                    return 0.0, c
                a0 = tc
            a2 = sg * dl1[j] - bnd[c]
            a3 = sg * dl1[nl + j] * rem
            # p = a0 h00 + a1 h10 + a2 h01 + a3 h11 is at most its Bezier control values
            if max(a0, a2, a0 + a1 / 3.0, a2 - a3 / 3.0) <= tc:
                continue
            s = _first_exceedance(a0 - tc, a1, a2 - tc, a3)
            if s is not None and s < best:
                best, row = s, c
        return None if row < 0 else (best, row)

    def _recheck(self, maps, flagged, i):
        """The first interval of the batch (from ``i`` on, among the ``flagged``) whose check,
        with the per-interval arithmetic, fails, and its first failing row; ``(K, -1)`` if
        none."""
        K = flagged.size
        while True:
            bad = np.dot(maps.C, self._rows[i]) > maps.b
            if bad.any():
                return i, int(bad.argmax())
            later = np.flatnonzero(flagged[i + 1:])
            if not later.size:
                return K, -1
            i += 1 + int(later[0])

    def advance(self, y0, u_fine, n_samples: int):
        """Integrate over ``n_samples`` sample intervals.

        Parameters
        ----------
        y0 : ndarray, shape (2n,)
            ``[x, v]`` at the first sample (m, m/s).
        u_fine : ndarray, shape (2 * substeps * n_samples + 1, n_forced)
            Forced DOFs' force on the fine grid (spacing ``h/2``), N; row ``2 * substeps * k`` is
            the force at sample ``k``.
        n_samples : int
            Number of intervals.

        Returns
        -------
        ndarray, shape (n_samples, 2n)
            The state at samples ``1 .. n_samples`` (the end of each interval).
        """
        S, nf, n2 = self.S, self.nf, self.n_state
        u_fine = np.ascontiguousarray(u_fine, dtype=float)
        if u_fine.shape != (2 * S * n_samples + 1, nf):
            raise ValueError(f'u_fine must have shape {(2 * S * n_samples + 1, nf)}, '
                             f'got {u_fine.shape}')
        out = np.empty((n_samples, n2))
        if n_samples == 0:
            return out
        # the forces of interval k: row k of a (n_samples, (2S + 1) nf) view
        U = sliding_window_view(u_fine.reshape(-1), (2 * S + 1) * nf)[::2 * S * nf] \
            if nf else None
        Zb, rows, outs, dot = self._Zb, self._rows, self._outs, np.dot
        y = np.array(y0, dtype=float)
        key = self._region_key(y[:self.n])
        # many DOFs: maps None while stepping substep-wise on the regions' fields
        maps = None if self._hull else self._region_maps(key)
        no_force = np.zeros(0)
        Zb[0, 1:1 + n2] = y
        k, K = 0, _MIN_BATCH
        while k < n_samples:
            if maps is None:
                # a region's composite maps are used once the motion has spent
                # _composite_after intervals in it (see _COMPOSITE_AFTER_PER_DOF2): a
                # decision from the fields alone, so that the maps' cache is speed only
                fld = self._field(key)
                if fld.stepped < self._composite_after:
                    fld.stepped += 1
                    y, key = self._step_fields(key, y, U[k] if nf else no_force, S)
                    out[k] = y
                    k += 1
                    continue
                maps = self._region_maps(key)
                Zb[0, 1:1 + n2] = y
                K = _MIN_BATCH
            K = min(K, n_samples - k)
            if nf:
                Zb[:K, 1 + n2:] = U[k:k + K]
            W = maps.Wst
            for i in range(K):
                dot(W, rows[i], outs[i])
            good = K            # intervals of the batch that stayed in the region
            if maps.nr:
                cons = dot(Zb[:K], maps.Ct)
                flag = cons > maps.b_lo
                i, c = divmod(int(flag.argmax()), cons.shape[1])
                if flag[i, c]:
                    # interval i is the first with a stage point near or past a bound, c its
                    # first such row; the verdict (and the row) must not depend on the batch's
                    # rounding: clear beyond the band, else re-taken per interval
                    if cons[i, c] > maps.b_hi[c]:
                        good, viol = i, c
                    else:
                        good, viol = self._recheck(maps, flag.any(axis=1), i)
            out[k:k + good] = Zb[1:good + 1, 1:1 + n2]
            k += good
            if good == K:
                Zb[0, 1:1 + n2] = Zb[K, 1:1 + n2]
                K = min(2 * K, _MAX_BATCH)
                continue
            y, key = self._fallback(rows[good], maps, viol)
            out[k] = y
            k += 1
            if key is None:
                key = self._region_key(y[:self.n])
            maps = None if self._hull else self._region_maps(key)
            Zb[0, 1:1 + n2] = y
            # the buffers hold _MAX_BATCH intervals: a crossing in the last interval of a full
            # batch (good = _MAX_BATCH - 1) must not ask for more
            K = min(max(_MIN_BATCH, good + 2), _MAX_BATCH)
        return out


def _first_exceedance(e0, a1, e2, a3):
    """First ``s`` in (0, 1] where ``e0 h00 + a1 h10 + e2 h01 + a3 h11`` (a cubic Hermite, shifted
    by its slack) is positive, given ``e0 <= 0``; None if it stays <= 0.

    The cubic ``e0 + a1 s + g s^2 + d s^3`` is split at its critical points into monotone
    pieces; in the first piece that ends positive, safeguarded Newton finds the root.
    """
    g = 3.0 * (e2 - e0) - 2.0 * a1 - a3
    d = 2.0 * (e0 - e2) + a1 + a3
    crit = []
    if d != 0.0:
        disc = g * g - 3.0 * d * a1
        if disc > 0.0:
            q = -(g + math.copysign(math.sqrt(disc), g))
            crit = sorted(x for x in ((q / (3.0 * d)), (a1 / q if q != 0.0 else 2.0))
                          if 0.0 < x < 1.0)
    elif g != 0.0:
        x = -a1 / (2.0 * g)
        if 0.0 < x < 1.0:
            crit = [x]
    lo, f_lo = 0.0, e0
    for hi in crit + [1.0]:
        f_hi = e2 if hi == 1.0 else e0 + hi * (a1 + hi * (g + hi * d))
        if f_hi > 0.0:
            break
        lo, f_lo = hi, f_hi
    else:
        return None
    # safeguarded Newton in [lo, hi], f(lo) <= 0 < f(hi), f monotone
    s = lo - f_lo * (hi - lo) / (f_hi - f_lo)
    for _ in range(50):
        f = e0 + s * (a1 + s * (g + s * d))
        if f > 0.0:
            hi = s
        else:
            lo = s
        fp = a1 + s * (2.0 * g + 3.0 * d * s)
        s_new = s - f / fp if fp > 0.0 else 0.5 * (lo + hi)
        if not lo <= s_new <= hi:
            s_new = 0.5 * (lo + hi)
        if abs(s_new - s) <= 1e-12:
            return s_new
        s = s_new
    return s


def rk4_reference(model: Model, y0, u_fine, rate_hz: float, substeps: int, n_samples: int):
    """Plain RK4 on the nonlinear equations (the specification of :class:`RK4Integrator`).

    Same arguments and result as :meth:`RK4Integrator.advance`; slow (a Python loop over
    substeps), for tests and comparisons.
    """
    integ = RK4Integrator(model, rate_hz, substeps, locate_knots=False)
    S = integ.S
    u = np.asarray(u_fine, float)
    y = np.array(y0, dtype=float)
    out = np.empty((n_samples, 2 * model.n_dofs))
    for k in range(n_samples):
        for j in range(S):
            i = 2 * (k * S + j)
            y = integ._explicit_step(y, u[i], u[i + 1], u[i + 2])
        out[k] = y
    return out
