"""One-dimensional knot search on the exact basis (the seeds of the knot polish).

Where the closed form gives no knot, or its refinement fits worse than the Legendre series (a
wrong basin), :mod:`pwl_identifier.method.polish` starts from the minima of the exact model's
residual over one knot, the other knots held (:func:`knot_profile`, all candidates at
once; :func:`knot_search`, on quantiles of the window's ``|delta|``). An
:class:`EquationGroup` is the set of DOF equations (and link unknowns) that one
least-squares problem of the polish solves.
"""
from __future__ import annotations

import math

import numpy as np

from pwl_identifier.method.exact import ExactDesign
from pwl_identifier.method.lsq import Problem

__all__ = ['EquationGroup', 'knot_profile', 'knot_search']


class EquationGroup:
    """DOF equations solved together, for the unknowns of some links (``rhs``: their
    right-hand side, shape (len(dofs), n); None = the measured forces)."""

    def __init__(self, dofs, links, rhs=None):
        self.dofs, self.links, self.rhs = tuple(dofs), tuple(links), rhs

    def design(self, prob, knotted):
        return ExactDesign(prob, sorted(knotted), self.dofs, self.links, self.rhs)

    def subsample(self, step):
        return EquationGroup(self.dofs, self.links,
                             None if self.rhs is None else self.rhs[:, ::step])

    def mse(self, prob, fit) -> float:
        """Eq. (26) over the group's equations (the references of :func:`mse_from_ss`)."""
        ref = 0.0
        for i in self.dofs:
            if prob._forced[i]:
                ref += prob._var_u[i]
            else:
                m = fit.value(f'{prob.desc.dofs[i]}.m')
                ref += m * m * prob._var_acc[i]
        return 100.0 * fit.rss / (prob.n * ref) if ref > 0 else math.inf


def knot_profile(prob: Problem, knots: dict, lk: int, candidates, group=None) -> np.ndarray:
    """Residual sum of squares of the exact model at every candidate knot of link ``lk``
    (the other knots held at ``knots``), N^2, all candidates at once.

    Only the clip column ``c(xs) = clip(delta, -xs, xs)`` of link ``lk`` depends on the
    candidate: with ``Q`` an orthonormal basis of the other columns and ``r = (I - QQ^T) b``,
    ``rss(xs) = r^T r - (c_perp^T r)^2 / c_perp^T c_perp``, ``c_perp = (I - QQ^T) c(xs)``.
    """
    group = group or EquationGroup(range(prob.desc.n_dofs), range(len(prob.desc.links)))
    fixed = group.design(prob, set(knots) - {lk})
    Ab = fixed.buffer()
    fixed._fill({j: x for j, x in knots.items() if j != lk}, Ab)
    # the link's own knot column is added below; its k column is there already (k2)
    A, b = Ab[:, :-1], Ab[:, -1]
    scale = np.sqrt(np.add.reduce(A * A, axis=0))
    scale[scale == 0] = 1.0
    Q, _ = np.linalg.qr(A / scale)
    r = b - Q @ (Q.T @ b)
    cand = np.asarray(candidates, dtype=float)
    n = prob.n
    C1 = prob.desc.links[lk].type.profile_columns(prob.delta[:, lk], cand)     # (n, G)
    C = np.zeros((len(group.dofs) * n, cand.shape[0]))
    for b, i in enumerate(group.dofs):
        sign = prob.B[lk, i]
        if sign != 0:
            C[b * n:(b + 1) * n] = sign * C1
    Cp = C - Q @ (Q.T @ C)
    cc = np.einsum('ij,ij->j', Cp, Cp)
    cr = Cp.T @ r
    with np.errstate(divide='ignore', invalid='ignore'):
        out = float(r @ r) - np.where(cc > 0, cr * cr / cc, 0.0)
    return out


def knot_search(prob: Problem, knots: dict, lk: int, n_grid: int = 160,
                max_rows: int = 1000, n_best: int = 3, group=None) -> list:
    """One-dimensional search of link ``lk``'s knot on the exact basis, the other knots held.

    The candidates are ``n_grid`` quantiles of ``|delta|`` (0.5th to 99.7th percentile of
    the window's samples: every candidate has samples on both sides; steady-state windows
    have narrow minima, so the grid is dense), scored all at once by :func:`knot_profile` on
    at most ``max_rows`` samples per DOF equation (evenly decimated). Returns the knots (m)
    of up to ``n_best`` local minima of the profile, best first.
    """
    spring = prob.desc.links[lk].type
    if spring.n_knots != 1 or len(spring.knot_columns) != 1:
        return []               # the profile below varies one knot column of one knot
    group = group or EquationGroup(range(prob.desc.n_dofs), range(len(prob.desc.links)))
    step = max(1, -(-prob.n // max_rows))
    sub = prob.subsample(step) if step > 1 else prob
    sub_group = group.subsample(step) if step > 1 else group
    # quantiles (linear interpolation between the sorted samples: candidates fall between
    # samples, where the profile is smooth, not on its kinks at the samples)
    srt = np.sort(sub.abs_delta[:, lk])
    pos = np.linspace(0.005, 0.997, n_grid) * (srt.shape[0] - 1)
    i = np.minimum(pos.astype(np.intp), srt.shape[0] - 2)
    cand = np.unique(srt[i] + (pos - i) * (srt[i + 1] - srt[i]))
    cand = cand[(cand > 0) & (cand < prob.xd[lk])]
    if cand.shape[0] == 0:
        return []
    rss = knot_profile(sub, knots, lk, cand, sub_group)
    if cand.shape[0] < 3:
        return [float(cand[int(np.argmin(rss))])]
    interior = np.flatnonzero((rss[1:-1] <= rss[:-2]) & (rss[1:-1] <= rss[2:])) + 1
    mins = list(interior) + [i for i in (0, cand.shape[0] - 1)
                             if rss[i] <= rss[1 if i == 0 else i - 1]]
    mins = sorted(set(mins), key=lambda i: rss[i])[:n_best]
    return [float(cand[i]) for i in mins]
