"""Least squares on the exact PWL basis for given knots (shared by the polish and the baseline).

For fixed knots ``xs_l`` the PWL force of Eq. (1) is linear in its stiffnesses:
``f(delta) = k2 delta + (k1 - k2) clip(delta, -xs, xs)``. So the equations of motion (Eq. 22) are
linear in the masses, the damping coefficients, ``k2`` and ``dk = k1 - k2`` of every link with a
knot, and ``k`` of every link without one. By default all DOF equations are solved jointly; a
design may also hold some DOF equations only, for the unknowns of some links, with its own
right-hand side (a step of the sequential scheme, :mod:`pwl_identifier.dpe`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from .dpe import Problem, _mse_percent, solve_scaled

__all__ = ['ExactFit', 'ExactDesign', 'exact_fit']


@dataclass
class ExactFit:
    """Joint least-squares fit of the exact PWL model for given knots.

    Attributes
    ----------
    beta : ndarray
        Unknowns in the order of ``names``.
    names : list of str
        ``<dof>.m``, then per link ``<link>.c`` and ``<link>.k2``, ``<link>.dk`` (with a knot)
        or ``<link>.k`` (without).
    rss : float
        Residual sum of squares, N^2.
    resid : ndarray, shape (n_dofs, n)
    A : ndarray
        The design matrix.
    cov_unit : ndarray
        ``(A^T A)^-1`` (multiply by ``s^2``).
    """

    beta: np.ndarray
    names: list
    index: dict
    rss: float
    resid: np.ndarray
    A: np.ndarray
    cov_unit: np.ndarray
    cond: float
    dofs: tuple = ()
    links: tuple = ()

    def value(self, name):
        return float(self.beta[self.index[name]])


class ExactDesign:
    """The exact-basis design of a window for a fixed set of knotted links.

    Everything but the clip columns ``clip(delta_l, -xs_l, xs_l)`` is independent of the knot
    values, so it is built once; :meth:`fit` fills in the clip columns of a copy and solves.
    The fits are the same, to the last bit, as building the design from scratch.

    Parameters
    ----------
    prob : Problem
    knotted : iterable of int
        Indices of the links with a knot (the others have one stiffness ``k``).
    """

    def __init__(self, prob: Problem, knotted, dofs=None, links=None, rhs=None):
        desc = prob.desc
        n = prob.n
        self.prob = prob
        self.dofs = tuple(range(desc.n_dofs)) if dofs is None else tuple(dofs)
        self.links = tuple(range(len(desc.links))) if links is None else tuple(links)
        self.rhs = rhs
        D = len(self.dofs)
        self.knotted = frozenset(knotted)
        names = [f'{desc.dofs[i]}.m' for i in self.dofs]
        link_cols = {}
        for lk in self.links:
            link = desc.links[lk]
            start = len(names)
            names.append(f'{link.name}.c')
            if lk in self.knotted:
                names.extend([f'{link.name}.k2', f'{link.name}.dk'])
            else:
                names.append(f'{link.name}.k')
            link_cols[lk] = slice(start, len(names))
        self.names = names
        self.index = {k: j for j, k in enumerate(names)}
        #: per knotted link: its clip column and the (row block, sign) of every DOF it acts on
        self._clip = []
        Ab = np.zeros((D * n, len(names) + 1), order='F')
        for lk in self.links:
            cols = link_cols[lk]
            rows = []
            for b, i in enumerate(self.dofs):
                sign = prob.B[lk, i]
                if sign != 0:
                    r = slice(b * n, (b + 1) * n)
                    Ab[r, cols.start] = sign * prob.ddelta[:, lk]
                    Ab[r, cols.start + 1] = sign * prob.delta[:, lk]
                    rows.append((r, sign))
            if lk in self.knotted:
                self._clip.append((lk, cols.start + 2, rows))
        for b, i in enumerate(self.dofs):
            Ab[b * n:(b + 1) * n, b] = prob.acc[:, i]
        if rhs is None:
            Ab[:, -1] = prob.u[:, list(self.dofs)].T.reshape(-1)
        else:
            Ab[:, -1] = np.asarray(rhs, dtype=float).reshape(-1)
        self._template = Ab
        self._buf = np.empty(n)

    def buffer(self) -> np.ndarray:
        """A copy of the design with its knot-independent columns, for :meth:`fit`."""
        return self._template.copy(order='F')

    def _fill(self, knots, Ab):
        prob = self.prob
        clip = self._buf
        for lk, col, rows in self._clip:
            xs = knots[lk]
            np.maximum(prob.delta[:, lk], -xs, out=clip)
            np.minimum(clip, xs, out=clip)                        # clip(delta, -xs, xs)
            for r, sign in rows:
                np.multiply(clip, sign, out=Ab[r, col])

    def rss(self, knots: dict, into: np.ndarray) -> float:
        """The residual sum of squares only (one QR of ``into``, which it overwrites; N^2):
        for trial knots. NaN if the QR fails."""
        self._fill(knots, into)
        qr, _, _, info = lapack.dgeqrf(into, overwrite_a=True)
        p = into.shape[1] - 1
        return float(qr[p, p] ** 2) if info == 0 else math.nan

    def fit(self, knots: dict, into: np.ndarray | None = None) -> ExactFit:
        """Fit for the knots ``{link index: xs}`` (m) of the knotted links.

        ``into`` is the design array to fill in (from :meth:`buffer`; the fit's ``A`` is a
        view of it, valid until it is filled in again); default a new copy.
        """
        prob = self.prob
        Ab = self.buffer() if into is None else into
        self._fill(knots, Ab)
        A = Ab[:, :-1]
        beta, cov_unit, cond, rss = solve_scaled(Ab, self.names, 'exact PWL fit')
        resid = Ab[:, -1] - A @ beta
        return ExactFit(beta, list(self.names), self.index, float(resid @ resid),
                        resid.reshape(len(self.dofs), prob.n), A, cov_unit, cond, self.dofs,
                        self.links)


def exact_fit(prob: Problem, knots: dict) -> ExactFit:
    """Fit masses, dampers and stiffnesses for the knots ``{link index: xs or None}`` (m)."""
    design = ExactDesign(prob, [lk for lk, xs in knots.items() if xs is not None])
    return design.fit(knots, into=design._template)


def exact_parameters(prob: Problem, fit: ExactFit, knots: dict):
    """Physical parameters (``to_dict`` keys) of the DOFs and links of an :class:`ExactFit`."""
    desc = prob.desc
    dofs = fit.dofs or range(desc.n_dofs)
    out = {f'{desc.dofs[i]}.m': fit.value(f'{desc.dofs[i]}.m') for i in dofs}
    for lk in fit.links or range(len(desc.links)):
        name = desc.links[lk].name
        out[f'{name}.c'] = fit.value(f'{name}.c')
        if knots.get(lk) is not None:
            k2 = fit.value(f'{name}.k2')
            out[f'{name}.k1'] = k2 + fit.value(f'{name}.dk')
            out[f'{name}.k2'] = k2
            out[f'{name}.xs'] = float(knots[lk])
        else:
            out[f'{name}.k'] = fit.value(f'{name}.k')
    return out


def exact_mse(prob: Problem, fit: ExactFit) -> float:
    masses = [fit.value(f'{d}.m') for d in prob.desc.dofs]
    return _mse_percent(prob, fit.resid, masses)[0]
