"""Branch regions of the PWL equations of motion and their tables, for :mod:`pwl_sim.integrate`.

A *branch region* is the piece every link with knots is on (between two of its breakpoints: its
spring type's :meth:`~pwl_identifier.method.springs.SpringType.pieces`; a PWL link of Eq. 1 has
three, ``delta < -xs``, ``|delta| <= xs`` and ``delta > xs``). Inside one, the right-hand side
is the affine *field* ``y' = A y + g + G u`` (:meth:`RegionTables.field_of`), and its *bounds*
(``sign * delta <= limit``, :meth:`RegionTables.bounds_of`) are the breakpoints that end it.

Two kinds of tables are built per region (:class:`RegionMaps`):

* the *composite maps* (:meth:`RegionTables.build`): ``substeps`` RK4 steps on the field compose
  into one affine map of ``z = [1, y, U]`` (state at the sample and the interval's fine-grid
  forces), ``Ys[j]`` giving the state after ``j`` substeps; with them, the *check rows*, every
  stage point's distance to the region's bounds (kept ``GRAZE_MARGIN xs`` away from the knots
  when they are located) or, at many DOFs, the Bezier control values of every bound's cubic
  Hermite over every substep; and, below ``_DIRECT_STEP_DOFS`` (:mod:`pwl_sim.integrate`), the
  polynomial form of an RK4 step of any size ``tau`` from any time ``t`` in a substep
  (``F3``: matrices of the 18 powers ``tau^p t^q``, used by :mod:`pwl_sim.knots`);
* the *field* tables (:meth:`RegionTables.build_field`, many DOFs, knots located): one small
  matrix that takes ``[1, y, u0, uh, u1]`` to one substep's end state and its bounds' Bezier
  control values, about a tenth of the composite maps' cost to build.
"""
from __future__ import annotations

from bisect import bisect_left, bisect_right

import numpy as np

from .model import Model

__all__ = ['GRAZE_MARGIN', 'P_T', 'P_TAU', 'RegionMaps', 'RegionTables']

#: Relative distance to a knot within which an RK4 stage point counts as "near" (see
#: RegionTables.build).
GRAZE_MARGIN = 1e-3
#: Relative band about a region bound within which the batch check's verdict is re-taken with
#: the per-interval arithmetic (a matrix product's rounding may depend on the batch size).
_RECHECK_BAND = 1e-8
#: Relative distance past a bound at a substep's start that counts as on it when the motion heads
#: back inside: the error of the Hermite-located step onto a knot (up to 8e-9 in the paper's SDOF
#: at the default step; a larger one flips back and steps on as before, correct but slower).
_START_BAND = 1e-6
#: Powers of the step and of the start time in the polynomial form of an RK4 step.
P_TAU, P_T = 6, 3


class RegionMaps:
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
    A region's *field* (:meth:`RegionTables.build_field`) has the bounds' lists, A, g, nbytes
    and instead of the maps Wh : (2n + 4 nr, 1 + 2n + 3 nf) one substep's end state and Bezier
    values from ``[1, y, u0, uh, u1]``;  lim : their limits;  stepped : intervals stepped in
    the region.
    """

    __slots__ = ('Wst', 'Ys', 'C', 'Ct', 'b', 'b_lo', 'b_hi', 'cut', 'row_sub',
                 'row_first', 'sign', 'bnd', 'tol', 'band', 'F3', 'flip_link', 'flip_to',
                 'region', 'nr', 'A', 'g', 'nbytes', 'Wh', 'lim', 'stepped')

    def __init__(self, **kw):
        for k, v in kw.items():
            setattr(self, k, v)


class RegionTables:
    """The branch regions of one model at one step, and the builders of their tables.

    Parameters
    ----------
    model : Model
        The equations of motion.
    h : float
        The RK4 step, s.
    substeps : int
        RK4 steps per sample interval.
    locate_knots : bool
        Whether the knot crossings are located (the check rows then keep ``GRAZE_MARGIN``).
    poly_form : bool
        Build the polynomial form of a located step (``F3``; else None: RK4's stages are
        taken directly, :mod:`pwl_sim.knots`).
    hull : bool
        Check rows from the Hermite cubics' Bezier control values instead of the stage points.

    Attributes
    ----------
    Bp : ndarray, shape (Lp, n)
        The links with knots: their deltas from the displacement.
    breaks : list of lists
        Their breakpoints (m), ascending.
    P2 : ndarray, shape (2 Lp, 2n)
        Their deltas and rates from a state, ``[Bp x; Bp v]``.
    G : ndarray, shape (2n, n_forced)
        The forces' place in the field ``y' = A y + g + G u``.
    minv : ndarray, shape (n,)
        ``1 / m``, 1/kg.
    """

    def __init__(self, model: Model, h: float, substeps: int, locate_knots: bool,
                 poly_form: bool, hull: bool):
        self.model = model
        self.h, self.S = h, int(substeps)
        n, nf = model.n_dofs, model.n_forced
        self.n, self.nf = n, nf
        self.nz = 1 + 2 * n + (2 * self.S + 1) * nf
        self.locate_knots, self.poly_form, self.hull = locate_knots, poly_form, hull
        # the links with breakpoints (knots), their breakpoints and pieces
        self.pwl_idx = np.array([j for j, b in enumerate(model.breaks) if b], dtype=int)
        self.Bp = model.B[self.pwl_idx]
        self.breaks = [model.breaks[j] for j in self.pwl_idx.tolist()]
        # the length that scales the slack and band of a break at zero (a cracked beam's
        # knot), where |break| gives none: 1e-3 of the largest break, or 1 um
        nonzero = [abs(b) for bs in self.breaks for b in bs if b != 0]
        self._zero_scale = 1e-3 * max(nonzero) if nonzero else 1e-6
        self._kr0 = np.array([s[0] for s in model.slopes])
        self._br0 = np.array([o[0] for o in model.offsets])
        Lp = self.pwl_idx.size
        # the PWL links' deltas and their rates from a state: [Bp x; Bp v]
        self.P2 = np.zeros((2 * Lp, 2 * n))
        self.P2[:Lp, :n] = self.Bp
        self.P2[Lp:, n:] = self.Bp
        self.minv = 1.0 / model.m
        # affine pieces shared by every region
        self._C_mat = model.B.T @ (model.c[:, None] * model.B)
        G = np.zeros((2 * n, max(nf, 0)))
        for j, i in enumerate(model.forced):
            G[n + i, j] = self.minv[i]
        self.G = G
        self._field_tmpl = self._field_template()
        self._row_info = {}     # nr -> (cut, row_sub, row_first) of a region's check rows
        self._Gpat = self._force_pattern()

    def _field_template(self):
        """build_field's ``w -> y`` (identity) and its stages' force terms (v rows)."""
        n, nf = self.n, self.nf
        M = 1 + 2 * n + 3 * nf
        W = np.zeros((2 * n, M))
        W[:, 1:1 + 2 * n] = np.eye(2 * n)
        ev = np.zeros((3, n, M))
        for i in range(3):
            ev[i, :, 1 + 2 * n + i * nf:1 + 2 * n + (i + 1) * nf] = self.G[n:]
        return W, ev

    def _force_pattern(self):
        """The force's place in every substep's stages 1 and 2-3 (fine-grid points 2j, 2j + 1)
        of ``z = [1, y, U]``."""
        n, nf, S = self.n, self.nf, self.S
        Gpat = np.zeros((2, S, 2 * n, self.nz))
        for j in range(S):
            for i in range(2):
                c = 1 + 2 * n + (2 * j + i) * nf
                Gpat[i, j, :, c:c + nf] = self.G
        return Gpat

    def _scale_of(self, bound: float) -> float:
        """Length scale of a bound's slack and band: ``|bound|``, or for a bound at zero
        ``_zero_scale`` (without it a crossing of zero is never "on" the knot)."""
        return abs(bound) if bound != 0 else self._zero_scale

    # ------------------------------------------------------------------ regions
    def key(self, x) -> tuple:
        """Piece of every link with knots at displacement ``x`` (index between its
        breakpoints; PWL: 0 below ``-xs``, 1 for ``|delta| <= xs``, 2 above ``xs``)."""
        # on a breakpoint: the piece nearer to zero (PWL: |delta| <= xs is inside)
        return tuple(bisect_left(b, d) if d > 0 else bisect_right(b, d)
                     for d, b in zip((self.Bp @ x).tolist(), self.breaks))

    def field_of(self, key):
        """The region's field ``y' = A y + g + G u`` (A, g)."""
        mdl, n = self.model, self.n
        N = 2 * n
        # spring of every link in this region: f = kr * delta + br (its piece's)
        kr = self._kr0.copy()
        br = self._br0.copy()
        for lk, r in zip(self.pwl_idx.tolist(), key):
            kr[lk] = mdl.slopes[lk][r]
            br[lk] = mdl.offsets[lk][r]
        K = mdl.B.T @ (kr[:, None] * mdl.B)
        A = np.zeros((N, N))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -self.minv[:, None] * K
        A[n:, n:] = -self.minv[:, None] * self._C_mat
        g = np.zeros(N)
        g[n:] = -self.minv * (mdl.B.T @ br)
        return A, g

    def bounds_of(self, key):
        """The region's bounds: link, sign, limit and the piece a crossing leads to (lists;
        ``sign * delta <= limit`` inside): the breakpoint above the link's piece first, then
        the one below."""
        sel_rows, sel_sign, bounds, flip_to = [], [], [], []
        for j, reg in enumerate(key):
            breaks = self.breaks[j]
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

    def _bound_matrix(self, sel_rows, sel_sign):
        """``R`` (nr, n): ``R @ x`` is every bound's ``sign * delta``."""
        return np.asarray(sel_sign)[:, None] * self.Bp[np.asarray(sel_rows, dtype=int)] \
            if sel_rows else np.zeros((0, self.n))

    def _slacks(self, bounds):
        """Every bound's slack (crossings by less than this are none, m) and start band."""
        return dict(tol=[1e-10 * self._scale_of(x) for x in bounds],
                    band=[_START_BAND * self._scale_of(x) for x in bounds])

    # ------------------------------------------------------------------ field tables
    def build_field(self, key: tuple) -> RegionMaps:
        """The region's field ``A, g``, its bounds (as :meth:`build`) and ``Wh``: from ``w = [1,
        y, u0, uh, u1]``, one RK4 substep's end state ``y1`` and the Bezier control values of
        every bound's cubic Hermite over the substep (``R x0``, ``R (x0 + h/3 v0)``, ``R (x1 -
        h/3 v1)``, ``R x1``), to compare with ``lim`` (the bounds less GRAZE_MARGIN, as in the
        composite check)."""
        n, h, N = self.n, self.h, 2 * self.n
        A, g = self.field_of(key)
        sel_rows, sel_sign, bounds, flip_to = self.bounds_of(key)
        nr = len(bounds)
        R = self._bound_matrix(sel_rows, sel_sign)
        bnd = np.asarray(bounds, float)
        W1 = self._substep_map(A, g)
        Wh = np.empty((N + 4 * nr, W1.shape[1]))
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
        return RegionMaps(Wh=Wh, lim=lim, stepped=0, sign=sel_sign, bnd=bounds,
                          **self._slacks(bounds),
                          F3=None, flip_link=sel_rows, flip_to=flip_to, region=tuple(key),
                          nr=nr, A=A, g=g, nbytes=Wh.nbytes + A.nbytes + lim.nbytes)

    def _substep_map(self, A, g):
        """One RK4 substep on the field as a matrix on ``w = [1, y, u0, uh, u1]``."""
        n, nf, h, N = self.n, self.nf, self.h, 2 * self.n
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
        return W + (h / 6.0) * inc

    # ------------------------------------------------------------------ composite maps
    def build(self, key: tuple) -> RegionMaps:
        """The region's composite maps, check rows and (below _DIRECT_STEP_DOFS) the
        polynomial form of a located step."""
        A, g = self.field_of(key)
        # constraint rows of one stage point P (2n x nz): rows @ P[:n] <= bounds
        # crossing a row's bound moves link sel_rows[i] to branch flip_to[i]
        sel_rows, sel_sign, bounds, flip_to = self.bounds_of(key)
        R = self._bound_matrix(sel_rows, sel_sign)
        bnd = np.asarray(bounds, float)
        nr = R.shape[0]
        F3 = self._poly_form(A, g) if self.poly_form else None
        Ys = self._composite(A, g)
        if self.hull:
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
        return RegionMaps(Wst=np.ascontiguousarray(Ys[self.S]), Ys=Ys,
                          C=C, Ct=np.ascontiguousarray(C.T), b=b, b_lo=b - band,
                          b_hi=(b + band).tolist(), cut=cut,
                          row_sub=row_sub, row_first=row_first, sign=sel_sign, bnd=bounds,
                          **self._slacks(bounds),
                          F3=F3, flip_link=sel_rows,
                          flip_to=flip_to, region=tuple(key), nr=nr, A=A, g=g,
                          nbytes=Ys.nbytes + 2 * C.nbytes + 3 * b.nbytes
                          + (0 if F3 is None else F3.nbytes))

    def _poly_form(self, A, g):
        """The polynomial form of an RK4 step on the field: ``F3`` (see :class:`RegionMaps`)."""
        n, nf, h = self.n, self.nf, self.h
        N = 2 * n
        M = 1 + N + 3 * nf
        eye = np.eye(N)
        Gm = self.G
        # one RK4 step of size tau on y' = A y + d0 + d1 s + d2 s^2 (s from the step's start),
        # y1 = sum_p tau^p (Qy_p y + Q0_p d0 + Q1_p d1 + Q2_p d2), from the stages
        # k1 = A y + d0, k2,3 = A (y + tau/2 k1,2) + d(tau/2), k4 = A (y + tau k3) + d(tau)
        A2 = A @ A
        A3 = A2 @ A
        Qy, Q0, Q1, Q2 = np.zeros((4, P_TAU, N, N))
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
        F = np.zeros((P_TAU, P_T, N, M))
        F[:, 0, :, 0] = Q0 @ g
        F[:, 0, :, 1:1 + N] = Qy
        F[:, 0, :, 1 + N:] = Q0 @ Gu0 + Q1 @ Gq1 + Q2 @ Gq2
        F[:, 1, :, 1 + N:] = Q0 @ Gq1 + 2.0 * (Q1 @ Gq2)
        F[:, 2, :, 1 + N:] = Q0 @ Gq2
        Fa = np.concatenate([F, self.P2 @ F], axis=2)
        return Fa.reshape(-1, M)

    def _composite(self, A, g):
        """``Ys[j]`` (S + 1, 2n, nz): takes ``z = [1, y, U]`` to the state after ``j`` substeps
        (from one substep's increment ``y1 - y`` on ``w = [1, y, u0, uh, u1]``, by RK4's
        stages)."""
        n, nf, S, h, nz = self.n, self.nf, self.S, self.h, self.nz
        N = 2 * n
        M = 1 + N + 3 * nf
        eye = np.eye(N)
        Gm = self.G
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
        return Ys

    # ------------------------------------------------------------------ check rows
    def _hull_rows(self, Ys, R, nr):
        """Check rows from the Hermite cubics' Bezier control values (many DOFs, knots
        located): per substep ``j`` and bound, ``R x_j``, ``R (x_j + h/3 v_j)`` and
        ``R (x_{j+1} - h/3 v_{j+1})`` (``x`` and ``v`` the substep states' halves), then the
        end state's ``R x_S``. The cubic of every bound over every substep lies within its
        control values, so a clear check means that :func:`pwl_sim.knots.first_crossing` finds
        no crossing in any substep (the only test a located step applies): no stage points to
        build."""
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
