"""Least squares on the exact PWL basis for given knots (shared by the polish and the baseline).

For fixed knots ``xs_l`` the PWL force of Eq. (1) is linear in its stiffnesses:
``f(delta) = k2 delta + (k1 - k2) clip(delta, -xs, xs)``. So the equations of motion (Eq. 22) are
linear in the masses, the damping coefficients, ``k2`` and ``dk = k1 - k2`` of every link with a
knot, and ``k`` of every link without one. All DOF equations are solved jointly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dpe import Problem, _mse_percent, solve_scaled

__all__ = ['ExactFit', 'exact_fit']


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

    def value(self, name):
        return float(self.beta[self.index[name]])


def exact_fit(prob: Problem, knots: dict) -> ExactFit:
    """Fit masses, dampers and stiffnesses for the knots ``{link index: xs or None}`` (m)."""
    desc = prob.desc
    D, n = desc.n_dofs, prob.n
    names = [f'{d}.m' for d in desc.dofs]
    link_cols = []
    for l, link in enumerate(desc.links):
        start = len(names)
        names.append(f'{link.name}.c')
        if knots.get(l) is not None:
            names.extend([f'{link.name}.k2', f'{link.name}.dk'])
        else:
            names.append(f'{link.name}.k')
        link_cols.append(slice(start, len(names)))
    Ab = np.zeros((D * n, len(names) + 1), order='F')
    A = Ab[:, :-1]
    for l in range(len(desc.links)):
        xs = knots.get(l)
        block = np.empty((n, 2 if xs is None else 3))
        block[:, 0] = prob.ddelta[:, l]
        block[:, 1] = prob.delta[:, l]
        if xs is not None:
            np.clip(prob.delta[:, l], -xs, xs, out=block[:, 2])
        for i in range(D):
            sign = prob.B[l, i]
            if sign != 0:
                A[i * n:(i + 1) * n, link_cols[l]] = sign * block
    for i in range(D):
        A[i * n:(i + 1) * n, i] = prob.acc[:, i]
    Ab[:, -1] = prob.u.T.reshape(-1)
    beta, cov_unit, cond, rss = solve_scaled(Ab, names, 'exact PWL fit')
    resid = Ab[:, -1] - A @ beta
    return ExactFit(beta, names, {k: j for j, k in enumerate(names)}, float(resid @ resid),
                    resid.reshape(D, n), A, cov_unit, cond)


def exact_parameters(prob: Problem, fit: ExactFit, knots: dict):
    """Physical parameters (``to_dict`` keys) of an :class:`ExactFit`."""
    desc = prob.desc
    out = {f'{d}.m': fit.value(f'{d}.m') for d in desc.dofs}
    for l, link in enumerate(desc.links):
        out[f'{link.name}.c'] = fit.value(f'{link.name}.c')
        if knots.get(l) is not None:
            k2 = fit.value(f'{link.name}.k2')
            out[f'{link.name}.k1'] = k2 + fit.value(f'{link.name}.dk')
            out[f'{link.name}.k2'] = k2
            out[f'{link.name}.xs'] = float(knots[l])
        else:
            out[f'{link.name}.k'] = fit.value(f'{link.name}.k')
    return out


def exact_mse(prob: Problem, fit: ExactFit) -> float:
    masses = np.array([fit.value(f'{d}.m') for d in prob.desc.dofs])
    return _mse_percent(prob, fit.resid, masses)[0]
