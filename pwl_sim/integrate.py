"""Fixed-step fourth-order Runge-Kutta integration of the PWL equations of motion.

The integrator is classical RK4 (stages at ``t``, ``t + h/2``, ``t + h/2``, ``t + h``) with a
fixed step ``h = 1 / (rate_hz * substeps)``. The external force is given on the *fine grid* of
spacing ``h/2`` (``2 * substeps + 1`` values per sample interval, the first being the force at
the sample), so that every stage uses a defined force value.

Speed without changing the arithmetic's meaning: inside one *branch region* (every PWL link on
one branch of Eq. 1: ``delta < -xs``, ``|delta| <= xs`` or ``delta > xs``) the right-hand side is
affine in the state and the force, so ``substeps`` RK4 steps compose into one affine map of
``z = [1, y, U]`` (state at the sample and the interval's fine-grid forces). The same affine maps
give every stage's link deltas, so one matrix-vector product per sample yields the next state
*and* a check that every stage evaluation stayed in the region (exactly the condition under which
RK4 on the nonlinear equations performs the same arithmetic, up to rounding). When a stage leaves
the region, the substeps up to that one are taken from the composite map, the offending substep
is a plain RK4 step on the nonlinear equations, and the rest of the interval continues from the
new region. :func:`rk4_reference` is the plain implementation (the specification, used in tests).

Accuracy: the PWL kink (a jump in the stiffness) limits RK4's global order to about 2 when the
motion crosses knots (measured: see :data:`pwl_sim.simulation.DEFAULT_SUBSTEPS`).
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .model import Model

__all__ = ['RK4Integrator', 'rk4_reference']


class _RegionMaps:
    """Composite RK4 maps of one branch region (see module docstring)."""

    __slots__ = ('W', 'b', 'n_state', 'Ys', 'C', 'cut', 'row_sub')

    def __init__(self, W, b, n_state, Ys, C, cut, row_sub):
        self.W, self.b, self.n_state = W, b, n_state
        self.Ys, self.C, self.cut, self.row_sub = Ys, C, cut, row_sub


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

    def __init__(self, model: Model, rate_hz: float, substeps: int, max_regions: int = 256):
        self.model = model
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
        sel_rows, sel_sign, bounds = [], [], []
        for j, reg in enumerate(r):
            xs = self._xs_p[j]
            if reg == 0:
                sel_rows += [j, j]
                sel_sign += [1.0, -1.0]
                bounds += [xs, xs]
            elif reg > 0:
                sel_rows.append(j)
                sel_sign.append(-1.0)
                bounds.append(-xs)
            else:
                sel_rows.append(j)
                sel_sign.append(1.0)
                bounds.append(-xs)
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
        rows, row_sub, cut = [], [], []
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
            Y = Y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            Ys.append(Y.copy())
        rows.append(R @ Y[:n])     # the end state: on success the next interval keeps the region
        row_sub += [S] * nr
        cut.append(sum(x.shape[0] for x in rows))
        C = np.vstack(rows) if rows else np.zeros((0, nz))
        b = np.tile(bnd, 4 * S + 1)
        W = np.vstack([Ys[-1], C])
        return _RegionMaps(W, b, 2 * n, np.stack(Ys), C, np.asarray(cut),
                           np.asarray(row_sub, dtype=int))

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
        """Finish one interval after the composite map of ``maps`` failed at row ``viol``."""
        n2, nf, S = self.n_state, self.nf, self.S
        j0 = 0                  # substeps done in this interval
        m = S                   # substeps left
        while True:
            j = int(maps.row_sub[viol])            # first offending substep (m: end state only)
            ncol = 1 + n2 + (2 * min(j, m) + 1) * nf
            z = np.empty(ncol)
            z[0] = 1.0
            z[1:1 + n2] = y
            z[1 + n2:] = useg[2 * j0 * nf:(2 * (j0 + min(j, m)) + 1) * nf]
            y = maps.Ys[min(j, m), :, :ncol] @ z
            if j >= m:
                return y
            base = 2 * (j0 + j) * nf
            y = self._explicit_step(y, useg[base:base + nf], useg[base + nf:base + 2 * nf],
                                    useg[base + 2 * nf:base + 3 * nf])
            j0 += j + 1
            m -= j + 1
            if m == 0:
                return y
            maps = self._region_maps(self.region_of(y[:n2 // 2]))
            ncol = 1 + n2 + (2 * m + 1) * nf
            z = np.empty(ncol)
            z[0] = 1.0
            z[1:1 + n2] = y
            z[1 + n2:] = useg[2 * j0 * nf:(2 * (j0 + m) + 1) * nf]
            ncut = maps.cut[m]
            cons = maps.C[:ncut, :ncol] @ z
            bad = np.flatnonzero(cons > maps.b[:ncut])
            if bad.size == 0:
                return maps.Ys[m, :, :ncol] @ z
            viol = bad[0]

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
                y = self._fallback(y, useg, maps, viol)
                maps = self._region_maps(self.region_of(y[:self.n]))
            out[k] = y
        return out


def rk4_reference(model: Model, y0, u_fine, rate_hz: float, substeps: int, n_samples: int):
    """Plain RK4 on the nonlinear equations (the specification of :class:`RK4Integrator`).

    Same arguments and result as :meth:`RK4Integrator.advance`; slow (a Python loop over
    substeps), for tests and comparisons.
    """
    integ = RK4Integrator(model, rate_hz, substeps)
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
