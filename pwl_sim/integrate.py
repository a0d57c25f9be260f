"""Fixed-step fourth-order Runge-Kutta integration of the PWL equations of motion.

The integrator is classical RK4 (stages at ``t``, ``t + h/2``, ``t + h/2``, ``t + h``) with a
fixed step ``h = 1 / (rate_hz * substeps)``. The external force is given on the *fine grid* of
spacing ``h/2`` (``2 * substeps + 1`` values per sample interval, the first being the force at
the sample), so that every stage uses a defined force value.

Knots (default ``locate_knots=True``): inside one *branch region* (every link with knots on one
piece of its force, :mod:`pwl_sim.regions`) the right-hand side is a smooth (affine) field, and
RK4 is applied to that field. A substep in which the motion crosses a knot is split there
(:mod:`pwl_sim.knots`), which keeps RK4's fourth order; the kink otherwise cuts it to about two
(``locate_knots=False``: plain RK4 on the kinked equations, :func:`rk4_reference`).

Speed: in one branch region, ``substeps`` RK4 steps compose into one affine map of
``z = [1, y, U]`` (state at the sample and the interval's fine-grid forces), and the same
affine maps give every stage's link deltas (:meth:`pwl_sim.regions.RegionTables.build`). Sample
intervals are advanced in batches: one matrix-vector product per interval gives the next state,
then one matrix product per batch gives every stage point's distance to the region's bounds.
The verdict is that of the per-interval arithmetic whatever the batch size (within a rounding
band of a bound it is re-taken per interval), so chunked runs stay bit-identical to one-go runs.
When a stage leaves the region, the substeps before are taken from the composite map, the
offending substep is stepped across the knot (or, plain, is one RK4 step on the nonlinear
equations), and the rest of the interval continues from the new region.

Many DOFs: every link crosses its knots on its own, so the motion enters a new branch region
hundreds of times per simulated second (about 350 at 20 DOFs), and building a region's maps,
not stepping, dominates. From ``_DIRECT_STEP_DOFS`` DOFs on (knots located):

* the steps across a knot take RK4's four stages directly (the same step, to rounding, without
  a polynomial form to build);
* a region is first stepped substep by substep on its *field*: one product of a small matrix
  (:meth:`pwl_sim.regions.RegionTables.build_field`) with ``[1, y, u0, uh, u1]`` gives the
  substep's end state and the Bezier control values of every bound's cubic Hermite over it,
  which enclose the cubic; a substep whose values are all clear of the bounds (by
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
from collections import OrderedDict

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .knots import KnotStepper, first_crossing
from .model import Model
from .regions import GRAZE_MARGIN, RegionMaps, RegionTables

__all__ = ['RK4Integrator', 'rk4_reference', 'GRAZE_MARGIN']

#: Sample intervals per batch (speed only, not results): after a crossing, _MIN_BATCH or two more
#: than the batch's intervals before it, doubled while no interval leaves its region, never more
#: than _MAX_BATCH (the size of the work buffers).
_MIN_BATCH = 8
_MAX_BATCH = 256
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

    _first_crossing = staticmethod(first_crossing)

    def __init__(self, model: Model, rate_hz: float, substeps: int, max_regions: int = 256,
                 locate_knots: bool = True, max_cache_bytes: int | None = None):
        self.model = model
        self.locate_knots = bool(locate_knots)
        self.S = int(substeps)
        self.h = 1.0 / (float(rate_hz) * self.S)
        n, nf = model.n_dofs, model.n_forced
        self.n, self.nf = n, nf
        self.n_state = 2 * n
        self.nz = 1 + 2 * n + (2 * self.S + 1) * nf
        self._max_regions = int(max_regions)
        self._max_bytes = _MAX_CACHE_BYTES if max_cache_bytes is None else int(max_cache_bytes)
        self._cache_bytes = 0
        self._maps: OrderedDict[tuple, RegionMaps] = OrderedDict()
        self._fields: OrderedDict[tuple, RegionMaps] = OrderedDict()
        self._field_bytes = 0
        # many DOFs: a located step's RK4 stages are computed directly rather than from a
        # per-region polynomial form, whose build then dominates (regions change too often)
        self._direct = n >= _DIRECT_STEP_DOFS
        # ... and the composite check uses the Hermite cubics' control values (RegionTables)
        self._hull = self._direct and self.locate_knots
        self._composite_after = math.ceil(_COMPOSITE_AFTER_PER_DOF2 * n * n)
        self._tables = tables = RegionTables(model, self.h, self.S, self.locate_knots,
                                             poly_form=not self._direct, hull=self._hull)
        self._region_key = tables.key
        self._Bp, self._breaks, self._P2, self._G = tables.Bp, tables.breaks, tables.P2, tables.G
        self._minv = tables.minv
        self._B, self._nB = model.B, -model.B
        self._c = model.c
        self._forced = model.forced
        self._located_step = KnotStepper(
            self.h, self.n_state, nf, tables.P2, tables.G,
            self._field if self._hull else self._region_maps).step
        self._allocate_buffers()
        self.regions_built = 0
        self.fields_built = 0

    def _allocate_buffers(self):
        """The work buffers: a batch's rows z_k = [1, y_k, U_k] (row k + 1's y written from row
        k), a re-based z inside an interval, and the substep-wise path's [1, y, u0, uh, u1]."""
        n2, nz = self.n_state, self.nz
        self._Zb = np.zeros((_MAX_BATCH + 1, nz))
        self._Zb[:, 0] = 1.0
        self._rows = list(self._Zb)
        self._outs = [self._Zb[i + 1, 1:1 + n2] for i in range(_MAX_BATCH)]
        self._zr = np.zeros(nz)
        self._zr[0] = 1.0
        self._ws = np.zeros(1 + n2 + 3 * self.nf)
        self._ws[0] = 1.0

    # ------------------------------------------------------------------ regions
    def region_of(self, x) -> np.ndarray:
        """Piece of every link with knots at displacement ``x`` (index between its
        breakpoints; PWL: 0 below ``-xs``, 1 for ``|delta| <= xs``, 2 above ``xs``)."""
        return np.array(self._region_key(x), dtype=np.int8)

    def _region_maps(self, key: tuple) -> RegionMaps:
        """A region's composite maps (:meth:`pwl_sim.regions.RegionTables.build`), least
        recently used dropped past ``max_regions`` or ``max_cache_bytes``."""
        maps = self._maps.get(key)
        if maps is not None:
            self._maps.move_to_end(key)
            return maps
        maps = self._tables.build(key)
        self._maps[key] = maps
        self._cache_bytes += maps.nbytes
        self.regions_built += 1
        while len(self._maps) > 1 and (len(self._maps) > self._max_regions
                                       or self._cache_bytes > self._max_bytes):
            self._cache_bytes -= self._maps.popitem(last=False)[1].nbytes
        return maps

    def _field(self, key: tuple) -> RegionMaps:
        """A region's field and one-substep map (many DOFs, knots located): cheap to build, no
        composite maps (see _step_fields); least recently used dropped past
        ``_MAX_FIELD_BYTES``. Its ``stepped`` counts the intervals stepped in the region."""
        fld = self._fields.get(key)
        if fld is not None:
            self._fields.move_to_end(key)
            return fld
        fld = self._tables.build_field(key)
        self.fields_built += 1
        self._fields[key] = fld
        self._field_bytes += fld.nbytes
        while len(self._fields) > 1 and self._field_bytes > _MAX_FIELD_BYTES:
            self._field_bytes -= self._fields.popitem(last=False)[1].nbytes
        return fld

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
        :meth:`~pwl_sim.regions.RegionTables.build_field`), from ``y`` in region ``key`` with
        the forces ``U`` (the first substep's ``u0, uh, u1`` first, fine-grid points shared):
        one product per substep gives its end state and its bounds' Bezier control values;
        where one is near or past its bound, the substep is a located step. Returns the state
        and the region it ends in."""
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
        U = self._interval_forces(u_fine, n_samples)
        out = np.empty((n_samples, n2))
        if n_samples == 0:
            return out
        Zb = self._Zb
        y = np.array(y0, dtype=float)
        key = self._region_key(y[:self.n])
        # many DOFs: maps None while stepping substep-wise on the regions' fields
        maps = None if self._hull else self._region_maps(key)
        no_force = np.zeros(0)
        Zb[0, 1:1 + n2] = y
        k, K = 0, _MIN_BATCH
        while k < n_samples:
            if maps is None:
                maps = self._composite_if_due(key)
                if maps is None:
                    y, key = self._step_fields(key, y, U[k] if nf else no_force, S)
                    out[k] = y
                    k += 1
                    continue
                Zb[0, 1:1 + n2] = y
                K = _MIN_BATCH
            K = min(K, n_samples - k)
            if nf:
                Zb[:K, 1 + n2:] = U[k:k + K]
            good, viol = self._batch(maps, K)
            out[k:k + good] = Zb[1:good + 1, 1:1 + n2]
            k += good
            if good == K:
                Zb[0, 1:1 + n2] = Zb[K, 1:1 + n2]
                K = min(2 * K, _MAX_BATCH)
                continue
            y, key, maps = self._cross(self._rows[good], maps, viol)
            out[k] = y
            k += 1
            Zb[0, 1:1 + n2] = y
            # the buffers hold _MAX_BATCH intervals: a crossing in the last interval of a full
            # batch (good = _MAX_BATCH - 1) must not ask for more
            K = min(max(_MIN_BATCH, good + 2), _MAX_BATCH)
        return out

    def _cross(self, z, maps, viol):
        """The interval ``z`` that left the region of ``maps`` (at check row ``viol``), finished
        by :meth:`_fallback`: its end state, the region it is in and that region's composite
        maps (None while stepped on the fields)."""
        y, key = self._fallback(z, maps, viol)
        if key is None:
            key = self._region_key(y[:self.n])
        return y, key, None if self._hull else self._region_maps(key)

    def _interval_forces(self, u_fine, n_samples):
        """The forces of interval k as row k of a (n_samples, (2S + 1) nf) view of ``u_fine``
        (checked; None when nothing is forced)."""
        S, nf = self.S, self.nf
        u_fine = np.ascontiguousarray(u_fine, dtype=float)
        if u_fine.shape != (2 * S * n_samples + 1, nf):
            raise ValueError(f'u_fine must have shape {(2 * S * n_samples + 1, nf)}, '
                             f'got {u_fine.shape}')
        return sliding_window_view(u_fine.reshape(-1), (2 * S + 1) * nf)[::2 * S * nf] \
            if nf else None

    def _composite_if_due(self, key):
        """The region's composite maps once the motion has spent ``_composite_after``
        intervals in it (see _COMPOSITE_AFTER_PER_DOF2), else None, counting this interval as
        stepped on its field: a decision from the fields alone, so that the maps' cache is
        speed only."""
        fld = self._field(key)
        if fld.stepped < self._composite_after:
            fld.stepped += 1
            return None
        return self._region_maps(key)

    def _batch(self, maps, K):
        """Advance the batch's ``K`` intervals in ``self._Zb`` by the region's composite map
        and check them: ``(good, viol)``, the intervals that stayed in the region and the first
        failing check row of the next one (undefined when ``good == K``)."""
        Zb, rows, outs, dot = self._Zb, self._rows, self._outs, np.dot
        W = maps.Wst
        for i in range(K):
            dot(W, rows[i], outs[i])
        if not maps.nr:
            return K, -1
        cons = dot(Zb[:K], maps.Ct)
        flag = cons > maps.b_lo
        i, c = divmod(int(flag.argmax()), cons.shape[1])
        if not flag[i, c]:
            return K, -1
        # interval i is the first with a stage point near or past a bound, c its first such
        # row; the verdict (and the row) must not depend on the batch's rounding: clear beyond
        # the band, else re-taken per interval
        if cons[i, c] > maps.b_hi[c]:
            return i, c
        return self._recheck(maps, flag.any(axis=1), i)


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
