"""The exact design of a window with linear, symmetric, bilinear or asymmetric links.

For fixed knots the exact model of every link is linear in its other unknowns. The exact
columns of a link (each zero at ``delta = 0``; ``below(x) = min(delta, x) - min(0, x)``,
``above(x) = relu(delta - x) - relu(-x)``) and their unknowns are::

    linear      delta                                         (k)
    pwl         delta, clip(delta, -xs, xs)                   (k2, k1 - k2)
    bilinear    delta, below(xs)                              (k2, k1 - k2)
    asymmetric  delta, above(xs_pos), below(xs_neg)           (k1, k2_pos - k1, k2_neg - k1)

with the derivative of each knotted column in its knot, for the variable projection of
:mod:`pwl_identifier.method.asymmetric_exact`. ``bilinear_pos`` / ``bilinear_neg`` are the
one-knot remainders of an asymmetric spring (one knot dropped).
"""
from __future__ import annotations

import numpy as np

from pwl_identifier.method.asymmetric_fit import KNOT_COUNT, _signed
from pwl_identifier.method.lsq import solve_scaled

__all__ = ['SpringDesign', 'BLOCK_KNOTS']

#: Knots per exact block: the spring types', and the internal one-knot remainders of an
#: asymmetric spring (one knot dropped).
BLOCK_KNOTS = {**KNOT_COUNT, 'bilinear_pos': 1, 'bilinear_neg': 1}


def _below(d, x):
    """``min(delta, x) - min(0, x)`` and its derivative in ``x``."""
    return np.minimum(d, x) - min(0.0, x), (d > x).astype(float) - float(x < 0)


def _above(d, x):
    """``relu(delta - x) - relu(-x)`` and its derivative in ``x``."""
    return np.maximum(d - x, 0.0) - max(-x, 0.0), -(d > x).astype(float) + float(x < 0)


def _spring_block(kind, d, knots):
    """Exact columns of one link for its knots: ``(cols (n, q), names, [(col, dcol/dknot)])``.
    ``bilinear_pos`` / ``bilinear_neg``: an asymmetric spring with one knot left."""
    if kind == 'linear':
        return d[:, None], ['k'], []
    if kind == 'pwl':
        (x,) = knots
        clip = np.clip(d, -x, x)
        return (np.column_stack([d, clip]), ['k2', 'dk'],
                [(1, np.sign(d) * (np.abs(d) > x))])
    if kind == 'bilinear':               # k2 delta + (k1 - k2) (min(delta, xs) - min(0, xs))
        col, der = _below(d, knots[0])
        return np.column_stack([d, col]), ['k2', 'dk'], [(1, der)]
    if kind == 'bilinear_pos':           # k1 delta + (k2_pos - k1) (relu(delta - xp) - ...)
        col, der = _above(d, knots[0])
        return np.column_stack([d, col]), ['k1', 'dkp'], [(1, der)]
    if kind == 'bilinear_neg':
        col, der = _below(d, knots[0])
        return np.column_stack([d, col]), ['k1', 'dkn'], [(1, der)]
    xn, xp = knots
    cn, dn = _below(d, xn)
    cp, dp = _above(d, xp)
    return np.column_stack([d, cp, cn]), ['k1', 'dkp', 'dkn'], [(2, dn), (1, dp)]


class SpringDesign:
    """The exact design of a window for given spring types (knots filled in per fit)."""

    def __init__(self, prob, kinds, f0):
        desc = prob.desc
        self.prob, self.kinds, self.f0 = prob, kinds, tuple(f0)
        self.links = [(lk, link.name, kinds[link.name]) for lk, link in enumerate(desc.links)]
        self.knot_index = [(lk, j) for lk, _, kind in self.links
                           for j in range(BLOCK_KNOTS[kind])]
        self.rhs = prob.u.T.reshape(-1)
        n, D = prob.n, desc.n_dofs
        self.fixed = []
        self.names = []
        for i in range(D):
            c = np.zeros((D, n))
            c[i] = prob.acc[:, i]
            self.fixed.append(c.reshape(-1))
            self.names.append(f'{desc.dofs[i]}.m')
        for lk, name, _ in self.links:
            self.fixed.append(_signed(prob, lk, prob.ddelta[:, lk]).reshape(-1))
            self.names.append(f'{name}.c')
        for i in self.f0:
            c = np.zeros((D, n))
            c[i] = -1.0
            self.fixed.append(c.reshape(-1))
            self.names.append(f'{desc.dofs[i]}.f0')

    def build(self, theta):
        """``(Ab, names, knot columns [(column, d column / d knot), ...])`` for ``theta``."""
        prob = self.prob
        cols, names = list(self.fixed), list(self.names)
        dcols = []
        k = 0
        for lk, name, kind in self.links:
            q = BLOCK_KNOTS[kind]
            block, bnames, deriv = _spring_block(kind, prob.delta[:, lk], theta[k:k + q])
            k += q
            base = len(cols)
            for j in range(block.shape[1]):
                cols.append(_signed(prob, lk, block[:, j]).reshape(-1))
                names.append(f'{name}.{bnames[j]}')
            for j, dc in deriv:
                dcols.append((base + j, _signed(prob, lk, dc).reshape(-1)))
        Ab = np.empty((self.rhs.shape[0], len(cols) + 1), order='F')
        for j, c in enumerate(cols):
            Ab[:, j] = c
        Ab[:, -1] = self.rhs
        return Ab, names, dcols

    def solve(self, theta):
        Ab, names, dcols = self.build(theta)
        A = Ab[:, :-1].copy(order='F')
        beta, cov_unit, cond, rss = solve_scaled(Ab, names, 'exact fit', overwrite=True)
        resid = self.rhs - A @ beta
        return dict(beta=beta, cov=cov_unit, A=A, names=names, dcols=dcols, rss=float(
            resid @ resid), resid=resid, theta=np.array(theta, dtype=float), cond=cond)
