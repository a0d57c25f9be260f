"""Fixed-step fourth-order Runge-Kutta integration of the PWL equations of motion.

The integrator is classical RK4 (stages at ``t``, ``t + h/2``, ``t + h/2``, ``t + h``) with a
fixed step ``h = 1 / (rate_hz * substeps)``. The external force is given on the *fine grid* of
spacing ``h/2`` (``2 * substeps + 1`` values per sample interval, the first being the force at
the sample), so that every stage uses a defined force value.

Knots (default ``locate_knots=True``): inside one *branch region* (every PWL link on one branch
of Eq. 1: ``delta < -xs``, ``|delta| <= xs`` or ``delta > xs``) the right-hand side is a smooth
(affine) field, and RK4 is applied to that field. A substep in which the motion crosses a knot is
split there: the crossing time is found on the cubic Hermite interpolant of the substep (an error
``e`` in it costs only ``O(e^2)``, the two branches' fields agreeing on the knot), RK4 steps to
it on the old branch's field and on from it on the new one's (the force between the fine-grid
points being the quadratic through the substep's three force values). This keeps RK4's fourth
order, which the kink otherwise cuts to about two (``locate_knots=False``: plain RK4 on the
kinked equations, :func:`rk4_reference`).

Speed: in one branch region, ``substeps`` RK4 steps compose into one affine map of
``z = [1, y, U]`` (state at the sample and the interval's fine-grid forces). The same affine maps
give every stage's link deltas, so one matrix-vector product per sample yields the next state
*and* a check that every stage stayed in the region. When a stage leaves it, the substeps before
are taken from the composite map, the offending substep is stepped across the knot (or, plain, is
one RK4 step on the nonlinear equations), and the rest of the interval continues from the new
region.
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .model import Model

__all__ = ['RK4Integrator', 'rk4_reference', 'GRAZE_MARGIN']

#: Relative distance to a knot within which an RK4 stage point counts as "near" (see _build).
GRAZE_MARGIN = 1e-3


class _RegionMaps:
    """Composite RK4 maps of one branch region (see module docstring)."""

    __slots__ = ('W', 'b', 'n_state', 'Ys', 'C', 'cut', 'row_sub', 'row_first', 'A', 'g',
                 'R', 'RR', 'bnd', 'flip_link', 'flip_to', 'region', 'tol')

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
        How many branch regions' composite maps to keep (least recently used are dropped).
    """

    def __init__(self, model: Model, rate_hz: float, substeps: int, max_regions: int = 256,
                 locate_knots: bool = True):
        self.model = model
        self.locate_knots = bool(locate_knots)
        self._max_crossings = 8
        sg = np.linspace(0.0, 1.0, 17)
        self._s_grid = sg
        # cubic Hermite basis at the grid: rows s, columns (h00, h10, h01, h11)
        self._hermite = np.column_stack([2 * sg**3 - 3 * sg**2 + 1, sg**3 - 2 * sg**2 + sg,
                                         -2 * sg**3 + 3 * sg**2, sg**3 - sg**2])
        self.S = int(substeps)
        self.h = 1.0 / (float(rate_hz) * self.S)
        n, nf = model.n_dofs, model.n_forced
        self.n, self.nf = n, nf
        self.n_state = 2 * n
        self.nz = 1 + 2 * n + (2 * self.S + 1) * nf
        self._max_regions = int(max_regions)
        self._maps: OrderedDict[bytes, _RegionMaps] = OrderedDict()
        self._pwl_idx = np.flatnonzero(model.pwl)
        self._Bp = model.B[self._pwl_idx]
        self._xs_p = model.xs[self._pwl_idx]
        self._dk_p = (model.k1 - model.k2)[self._pwl_idx]
        self._minv = 1.0 / model.m
        self._B, self._nB = model.B, -model.B
        self._k2, self._dk, self._c = model.k2, model.k1 - model.k2, model.c
        self._xs, self._nxs = model.xs, -model.xs
        self._forced = model.forced
        self._z = np.zeros(self.nz)
        # affine pieces shared by every region
        self._C_mat = model.B.T @ (model.c[:, None] * model.B)
        G = np.zeros((2 * n, max(nf, 0)))
        for j, i in enumerate(model.forced):
            G[n + i, j] = self._minv[i]
        self._G = G
        self.regions_built = 0

    # ------------------------------------------------------------------ regions
    def region_of(self, x) -> np.ndarray:
        """Branch of every PWL link at displacement ``x``: -1, 0 (``|delta| <= xs``) or +1."""
        d = self._Bp @ x
        return ((d > self._xs_p).astype(np.int8) - (d < -self._xs_p).astype(np.int8))

    def _region_maps(self, r: np.ndarray) -> _RegionMaps:
        key = r.tobytes()
        maps = self._maps.get(key)
        if maps is not None:
            self._maps.move_to_end(key)
            return maps
        maps = self._build(r)
        self._maps[key] = maps
        self.regions_built += 1
        if len(self._maps) > self._max_regions:
            self._maps.popitem(last=False)
        return maps

    def _build(self, r: np.ndarray) -> _RegionMaps:
        mdl, n, nf, S, h, nz = self.model, self.n, self.nf, self.S, self.h, self.nz
        # spring of every link in this region: f = kr * delta + br
        kr = mdl.k1.copy()
        br = np.zeros(mdl.n_links)
        out = r != 0
        idx = self._pwl_idx[out]
        kr[idx] = mdl.k2[idx]
        br[idx] = r[out] * (mdl.k1 - mdl.k2)[idx] * mdl.xs[idx]
        K = mdl.B.T @ (kr[:, None] * mdl.B)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -self._minv[:, None] * K
        A[n:, n:] = -self._minv[:, None] * self._C_mat
        g = np.zeros(2 * n)
        g[n:] = -self._minv * (mdl.B.T @ br)

        # constraint rows of one stage point P (2n x nz): rows @ P[:n] <= bounds
        # crossing a row's bound moves link sel_rows[i] to branch flip_to[i]
        sel_rows, sel_sign, bounds, flip_to = [], [], [], []
        for j, reg in enumerate(r):
            xs = self._xs_p[j]
            if reg == 0:
                sel_rows += [j, j]
                sel_sign += [1.0, -1.0]
                bounds += [xs, xs]
                flip_to += [1, -1]
            elif reg > 0:
                sel_rows.append(j)
                sel_sign.append(-1.0)
                bounds.append(-xs)
                flip_to.append(0)
            else:
                sel_rows.append(j)
                sel_sign.append(1.0)
                bounds.append(-xs)
                flip_to.append(0)
        R = np.asarray(sel_sign)[:, None] * self._Bp[np.asarray(sel_rows, dtype=int)] \
            if sel_rows else np.zeros((0, n))
        bnd = np.asarray(bounds, float)
        nr = R.shape[0]

        def rhs(P, i):
            F = A @ P
            F[:, 0] += g
            if nf:
                c0 = 1 + 2 * n + i * nf
                F[:, c0:c0 + nf] += self._G
            return F

        Y = np.zeros((2 * n, nz))
        Y[:, 1:1 + 2 * n] = np.eye(2 * n)
        Ys = [Y.copy()]
        rows, row_sub, row_first, cut = [], [], [], []
        for j in range(S):
            k1 = rhs(Y, 2 * j)
            Y2 = Y + 0.5 * h * k1
            k2 = rhs(Y2, 2 * j + 1)
            Y3 = Y + 0.5 * h * k2
            k3 = rhs(Y3, 2 * j + 1)
            Y4 = Y + h * k3
            k4 = rhs(Y4, 2 * j + 2)
            # stage 1 (the substep's start) first, so that a prefix of rows covers whole substeps
            rows.append(R @ Y[:n])
            cut.append(sum(x.shape[0] for x in rows))
            for P in (Y2, Y3, Y4):
                rows.append(R @ P[:n])
            row_sub += [j] * (4 * nr)
            row_first += [True] * nr + [False] * (3 * nr)
            Y = Y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            Ys.append(Y.copy())
        rows.append(R @ Y[:n])     # the end state: on success the next interval keeps the region
        row_sub += [S] * nr
        row_first += [True] * nr
        cut.append(sum(x.shape[0] for x in rows))
        C = np.vstack(rows) if rows else np.zeros((0, nz))
        # the composite check keeps a margin (GRAZE_MARGIN xs) from the knots: a stage point that
        # close sends the interval to the substep-wise path, whose Hermite check also sees
        # excursions past a knot *between* stage points (a graze), which RK4's stages can miss
        margin = GRAZE_MARGIN * np.abs(bnd) if self.locate_knots else 0.0
        b = np.tile(bnd - margin, 4 * S + 1)
        W = np.vstack([Ys[-1], C])
        # [x0, v0, x1, v1] -> [R x0, R v0, R x1, R v1]
        RR = np.zeros((4 * nr, 4 * n))
        for i in range(4):
            RR[i * nr:(i + 1) * nr, i * n:(i + 1) * n] = R
        return _RegionMaps(RR=RR, W=W, b=b, n_state=2 * n, Ys=np.stack(Ys), C=C,
                           cut=np.asarray(cut),
                           row_sub=np.asarray(row_sub, dtype=int),
                           row_first=np.asarray(row_first, dtype=bool), A=A, g=g, R=R, bnd=bnd,
                           flip_link=np.asarray(sel_rows, dtype=int),
                           flip_to=np.asarray(flip_to, dtype=np.int8), region=r.copy(),
                           # slack of each bound: crossings by less than this are none (m)
                           tol=1e-10 * np.maximum(np.abs(bnd), 1e-300))

    # ------------------------------------------------------------------ explicit step
    def _accel(self, x, v, u):
        d = self._B @ x
        f = self._k2 * d + self._dk * np.minimum(np.maximum(d, self._nxs), self._xs) \
            + self._c * (self._B @ v)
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

    # ------------------------------------------------------------------ stepping
    def _fallback(self, y, useg, maps, viol):
        """Finish one interval after the composite map of ``maps`` failed at row ``viol``.

        Returns the state at the end of the interval and the branch region it is in (None:
        classify from the state).
        """
        n2, nf, S = self.n_state, self.nf, self.S
        j0 = 0                  # substeps done in this interval
        m = S                   # substeps left
        while True:
            j = int(maps.row_sub[viol])            # first offending substep (m: end state only)
            if self.locate_knots:
                # a substep's start (or the end state) outside: the crossing was in the one before
                js = j - 1 if maps.row_first[viol] and j > 0 else j
            else:
                js = min(j, m)
            if js >= m:
                ncol = 1 + n2 + (2 * m + 1) * nf
                z = np.empty(ncol)
                z[0] = 1.0
                z[1:1 + n2] = y
                z[1 + n2:] = useg[2 * j0 * nf:(2 * (j0 + m) + 1) * nf]
                return maps.Ys[m, :, :ncol] @ z, None
            # the states at the start and (in this region) the end of substep js
            ncol = 1 + n2 + (2 * js + 3) * nf
            z = np.empty(ncol)
            z[0] = 1.0
            z[1:1 + n2] = y
            z[1 + n2:] = useg[2 * j0 * nf:(2 * (j0 + js) + 3) * nf]
            pair = maps.Ys[js:js + 2, :, :ncol] @ z
            y = pair[0]
            base = 2 * (j0 + js) * nf
            u0, uh, u1 = (useg[base:base + nf], useg[base + nf:base + 2 * nf],
                          useg[base + 2 * nf:base + 3 * nf])
            if self.locate_knots:
                y, region = self._located_step(y, maps, u0, uh, u1, pair[1])
            else:
                y, region = self._explicit_step(y, u0, uh, u1), None
            j0 += js + 1
            m -= js + 1
            if m == 0:
                return y, region
            if region is None:
                region = self.region_of(y[:n2 // 2])
            maps = self._region_maps(region)
            ncol = 1 + n2 + (2 * m + 1) * nf
            z = np.empty(ncol)
            z[0] = 1.0
            z[1:1 + n2] = y
            z[1 + n2:] = useg[2 * j0 * nf:(2 * (j0 + m) + 1) * nf]
            ncut = maps.cut[m]
            cons = maps.C[:ncut, :ncol] @ z
            bad = np.flatnonzero(cons > maps.b[:ncut])
            if bad.size == 0:
                return maps.Ys[m, :, :ncol] @ z, maps.region
            viol = bad[0]

    # ------------------------------------------------------------------ knot location
    @staticmethod
    def _affine_step(A, c0, c1, c2, y, t, tau):
        """RK4 step of size ``tau`` from local time ``t`` on the affine field
        ``A y + c0 + c1 t + c2 t^2`` (a branch region's smooth field with a quadratic force)."""
        th = t + 0.5 * tau
        t1 = t + tau
        k1 = A @ y + (c0 + t * (c1 + t * c2))
        ch = c0 + th * (c1 + th * c2)
        k2 = A @ (y + (0.5 * tau) * k1) + ch
        k3 = A @ (y + (0.5 * tau) * k2) + ch
        k4 = A @ (y + tau * k3) + (c0 + t1 * (c1 + t1 * c2))
        return y + (tau / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def _located_step(self, y, maps, u0, uh, u1, y1_trial=None):
        """One substep across knots: RK4 on the smooth field of the current branch region up to
        the first knot crossing (located on the cubic Hermite interpolant of the step), then on
        to the next region; returns the state and the region it ends in.

        The crossing time needs little precision: both regions' fields agree on the knot, so an
        error e in it costs O(e^2) in the state.
        """
        h, n = self.h, self.n
        G = self._G
        if self.nf:
            c1 = G @ ((-3.0 * u0 + 4.0 * uh - u1) / h)
            c2 = G @ ((2.0 * u0 - 4.0 * uh + 2.0 * u1) / (h * h))
            gq0 = G @ u0
        else:
            c1 = c2 = gq0 = np.zeros(2 * n)
        t = 0.0
        s_grid = self._s_grid
        H = self._hermite
        for it in range(self._max_crossings):
            rem = h - t
            A, c0 = maps.A, maps.g + gq0
            if it == 0 and y1_trial is not None:
                y1 = y1_trial
            else:
                y1 = self._affine_step(A, c0, c1, c2, y, t, rem)
            nr = maps.R.shape[0]
            if nr == 0:
                return y1, maps.region
            # rows: R x0, R v0, R x1, R v1 -> Hermite data of every bound's margin
            cf = (maps.RR @ np.concatenate([y, y1])).reshape(4, nr)
            cf[0] -= maps.bnd
            cf[2] -= maps.bnd
            cf[1] *= rem
            cf[3] *= rem
            P = H @ cf                                        # (len(s_grid), rows)
            tol = maps.tol
            if (P.max(axis=0) <= tol).all():
                return y1, maps.region
            pos = P > tol
            first = np.where(pos.any(axis=0), pos.argmax(axis=0), len(s_grid))
            k = int(first.min())
            if k == 0:
                s_star, c = 0.0, int(np.argmin(first))
            else:
                # every bound first exceeded in that grid cell: the earliest refined root wins
                s_star, c = 2.0, -1
                for cand in np.flatnonzero(first == k):
                    sc = _first_root(cf[:, cand], float(tol[cand]), s_grid[k - 1], s_grid[k],
                                     float(P[k - 1, cand]), float(P[k, cand]))
                    if sc < s_star:
                        s_star, c = sc, int(cand)
            tau = s_star * rem
            if tau > 0:
                y = self._affine_step(A, c0, c1, c2, y, t, tau)
                t += tau
            region = maps.region.copy()
            region[maps.flip_link[c]] = maps.flip_to[c]
            maps = self._region_maps(region)
        return self._affine_step(maps.A, maps.g + gq0, c1, c2, y, t, h - t), maps.region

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
        flat = u_fine.reshape(-1)
        out = np.empty((n_samples, n2))
        y = np.array(y0, dtype=float)
        z = self._z
        z[0] = 1.0
        step = 2 * S * nf
        width = (2 * S + 1) * nf
        maps = self._region_maps(self.region_of(y[:self.n]))
        for k in range(n_samples):
            useg = flat[k * step:k * step + width]
            z[1:1 + n2] = y
            z[1 + n2:] = useg
            w = maps.W @ z
            cons = w[n2:]
            if (cons <= maps.b).all():
                y = w[:n2]
            else:
                viol = int(np.argmax(cons > maps.b))
                y, region = self._fallback(y, useg, maps, viol)
                maps = self._region_maps(self.region_of(y[:self.n]) if region is None
                                         else region)
            out[k] = y
        return out


def _first_root(a, tol, lo, hi, p_lo, p_hi):
    """Where the cubic Hermite ``a0 h00 + a1 h10 + a2 h01 + a3 h11`` first exceeds ``tol`` in
    ``[lo, hi]`` (``p(lo) <= tol < p(hi)``): safeguarded regula falsi (Illinois), to 1e-9."""
    a0, a1, a2, a3 = (float(x) for x in a)
    f_lo, f_hi = p_lo - tol, p_hi - tol
    side = 0
    for _ in range(60):
        s = hi - f_hi * (hi - lo) / (f_hi - f_lo) if f_hi != f_lo else 0.5 * (lo + hi)
        if not lo < s < hi:
            s = 0.5 * (lo + hi)
        s2 = s * s
        s3 = s2 * s
        f = (a0 * (2 * s3 - 3 * s2 + 1) + a1 * (s3 - 2 * s2 + s) + a2 * (-2 * s3 + 3 * s2)
             + a3 * (s3 - s2)) - tol
        if f > 0:
            hi, f_hi = s, f
            if side == 1:
                f_lo *= 0.5
            side = 1
        else:
            lo, f_lo = s, f
            if side == -1:
                f_hi *= 0.5
            side = -1
        if hi - lo < 1e-9:
            break
    return hi


def rk4_reference(model: Model, y0, u_fine, rate_hz: float, substeps: int, n_samples: int):
    """Plain RK4 on the nonlinear equations (the specification of :class:`RK4Integrator`).

    Same arguments and result as :meth:`RK4Integrator.advance`; slow (a Python loop over
    substeps), for tests and comparisons.
    """
    integ = RK4Integrator(model, rate_hz, substeps, locate_knots=False)
    S, nf = integ.S, integ.nf
    u = np.asarray(u_fine, float)
    y = np.array(y0, dtype=float)
    out = np.empty((n_samples, 2 * model.n_dofs))
    for k in range(n_samples):
        for j in range(S):
            i = 2 * (k * S + j)
            y = integ._explicit_step(y, u[i], u[i + 1], u[i + 2])
        out[k] = y
    return out
