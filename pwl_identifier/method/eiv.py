"""Errors in variables: an instrumental-variable fit on the exact PWL basis (beyond the paper).

Every regressor of Eq. (22) is measured, so least squares on the measured (or on smoothed)
channels is biased towards a smaller scale. Here the regressors are the *measured* channels
``X`` and the instruments ``Z`` are the same columns built from leave-one-out estimates of the
kinematic channels (:meth:`pwl_identifier.method.fusion.KinematicSmoother.leave_one_out`), which do
not depend on the noise of the sample itself. With white measurement noise the just-identified
IV estimate ``theta = (Z^T X)^-1 Z^T u`` is then consistent whatever the smoother's model.

The knot columns of a link's spring type may be nonlinear in the noise
(:meth:`pwl_identifier.method.springs.SpringType.noisy_knot_columns`); the clip column of a PWL
link is: ``E clip(delta + e) != clip(delta)`` near the knot. The measured clip column is
corrected by the expected blur,
``E[clip(d + e, -xs, xs)] - clip(d, -xs, xs)`` at the leave-one-out ``d`` with ``e ~ N(0,
s_delta^2)`` (closed form below), ``s_delta`` from the estimated displacement noise.

The knots are refined by Gauss-Newton steps of the same IV system: the knot columns
``(dX/dxs) theta`` join the regressors, their leave-one-out counterparts the instruments.

Covariance: the sandwich ``(Z^T X)^-1 (sum_k g_k g_k^T) (X^T Z)^-1`` with ``g_k`` the sum over
the DOF equations of sample ``k`` of ``z r`` (residuals of one sample are correlated across
equations: a displacement's noise enters the equations of both DOFs of a link). The residual
``u - X theta`` holds the noise of every measured regressor, so the standard errors include it.
"""
from __future__ import annotations

import math

import numpy as np

from pwl_identifier.method.data import IdentificationError
from pwl_identifier.method.exact import ExactDesign, KnotVector, knot_tuple, link_spring
from pwl_identifier.method.lsq import Problem
from pwl_identifier.method.pwl import expected_clip

__all__ = ['expected_clip', 'iv_exact_fit', 'IVFit']


class IVFit:
    """Result of :func:`iv_exact_fit`.

    Attributes
    ----------
    parameters, std_errors : dict
        Keys as :meth:`IdentificationResult.to_dict` (``<link>.k1/.k2/.xs`` of knotted links,
        ``<link>.k`` of the others).
    covariance : ndarray
        Sandwich covariance of ``names``.
    names : list of str
        ``<dof>.m``, ``<link>.c``, ``<link>.k2``, ``<link>.dk`` or ``<link>.k``, then
        ``<link>.xs`` of the knotted links.
    knots : dict
        Link index to knot, m.
    iterations : int
        Gauss-Newton knot steps taken.
    """

    def __init__(self, parameters, std_errors, covariance, names, knots, iterations):
        self.parameters = parameters
        self.std_errors = std_errors
        self.covariance = covariance
        self.names = names
        self.knots = knots
        self.iterations = iterations

    def t_value(self, name):
        i = self.names.index(name)
        v = self.covariance[i, i]
        return abs(self._theta[i]) / math.sqrt(v) if v > 0 else math.inf

    def knot_t_value(self, lk: int) -> float:
        """``|t|`` of the knot change of link ``lk`` (its spring type's
        :meth:`~pwl_identifier.method.springs.SpringType.knot_change`; PWL: ``dk = k1 - k2``)."""
        link = self._desc.links[lk]
        terms = link.type.exact_terms()
        theta = [self._theta[self.names.index(f'{link.name}.{t}')] for t in terms]
        return self.t_value(f'{link.name}.{terms[link.type.knot_change(theta)[0]]}')


class _Designs:
    """Regressor and instrument designs of one window; the knot-independent columns are
    built once, :meth:`fill` writes the (corrected) clip columns for given knots."""

    def __init__(self, raw: Problem, inst: Problem, order, s_delta):
        self.raw, self.inst, self.s_delta = raw, inst, s_delta
        self.dA, self.dZ = ExactDesign(raw, order), ExactDesign(inst, order)
        self.Ab, self.Zb = self.dA.buffer(), self.dZ.buffer()

    def fill(self, knots):
        raw, inst = self.raw, self.inst
        pairs = zip(self.dA._clip, self.dZ._clip)
        for (lk, cols, rows, spring, *_), (_, zcols, zrows, *_) in pairs:
            c = np.empty((raw.n, len(cols)), order='F')
            cz = np.empty_like(c)
            spring.noisy_knot_columns(raw.delta[:, lk], inst.delta[:, lk],
                                      knot_tuple(knots[lk]), self.s_delta[lk], c, cz)
            for j, (col, zcol) in enumerate(zip(cols, zcols)):
                for r, sign in rows:
                    self.Ab[r, col] = sign * c[:, j]
                for r, sign in zrows:
                    self.Zb[r, zcol] = sign * cz[:, j]
        return self.Ab[:, :-1], self.Ab[:, -1], self.Zb[:, :-1]


def _knot_columns(prob: Problem, theta, index, names, knots, order):
    """``(dX/dxs) theta`` per knot of the knotted links (PWL: ``dk sign(delta) [|delta| >
    xs]``), in the order of :class:`~pwl_identifier.method.exact.KnotVector`."""
    desc, n = prob.desc, prob.n
    cols = [(lk, g) for lk in order
            for g in desc.links[lk].type.knot_derivatives(
                prob.delta[:, lk], prob.abs_delta[:, lk], knot_tuple(knots[lk]),
                [theta[index[f'{desc.links[lk].name}.{t}']]
                 for t in desc.links[lk].type.exact_terms()])]
    G = np.zeros((desc.n_dofs * n, len(cols)))
    for j, (lk, g) in enumerate(cols):
        for i in range(desc.n_dofs):
            sign = prob.B[lk, i]
            if sign != 0:
                G[i * n:(i + 1) * n, j] = sign * g
    return G


def iv_exact_fit(raw: Problem, inst: Problem, knots: dict, noise_disp, max_iter: int = 8,
                 xtol: float = 1e-3) -> IVFit:
    """Instrumental-variable fit of the exact PWL model (module docstring).

    Parameters
    ----------
    raw : Problem
        The measured window (regressors and force).
    inst : Problem
        The same window with leave-one-out kinematic channels (instruments), built with the
        ``xd`` of ``raw``.
    knots : dict
        Starting knots ``{link index: xs}`` (m) of the knotted links (e.g. the polish's).
    noise_disp : array_like, shape (n_dofs,)
        Displacement noise standard deviations, m (the clip correction).
    max_iter : int
        Gauss-Newton knot steps at most.
    xtol : float
        Stop when every knot moves by less than ``xtol * xd`` (the default, 0.1 % of ``xd``, is
        well below the knots' standard errors at noise levels that call for this fit; the IV
        steps are no descent method and hover at that scale).

    Returns
    -------
    IVFit
    """
    desc = raw.desc
    B = raw.B
    s_delta = np.sqrt((B * B) @ (np.asarray(noise_disp, dtype=float) ** 2))
    knots = dict(knots)
    order = sorted(knots)
    designs = _Designs(raw, inst, order, s_delta)
    kv = KnotVector(desc, order, raw.xd.tolist())
    dA = designs.dA
    X, u, Z, theta, it = _iv_knot_steps(designs, kv, knots, max_iter, xtol)
    names = list(dA.names)
    if order:
        G = _knot_columns(raw, theta, dA.index, names, knots, order)
        GZ = _knot_columns(inst, theta, dA.index, names, knots, order)
        Xf, Zf = np.hstack([X, G]), np.hstack([Z, GZ])
    else:
        Xf, Zf = X, Z
    names += [f'{desc.links[lk].name}.{k}' for lk in order for k in desc.links[lk].type.knots]
    r = u - X @ theta
    cov = _sandwich(Xf, Zf, r, desc.n_dofs, raw.n)
    index = {nm: j for j, nm in enumerate(names)}
    full = np.concatenate([theta, kv.flat(knots)])
    params, se = _physical(desc, full, cov, index, knots)
    fit = IVFit(params, se, cov, names, knots, it)
    fit._theta = full
    fit._desc = desc
    return fit


def _iv_knot_steps(designs, kv, knots, max_iter, xtol):
    """IV Gauss-Newton steps of the knots (``knots`` updated in place) from the IV solve at
    the current knots; ``(X, u, Z, theta, iterations)`` at the final knots."""
    raw, inst, dA, order = designs.raw, designs.inst, designs.dA, kv.order
    it = 0
    while True:
        X, u, Z = designs.fill(knots)
        try:
            theta = np.linalg.solve(Z.T @ X, Z.T @ u)
        except np.linalg.LinAlgError:
            raise IdentificationError('instrumental-variable fit: singular at the knots '
                                      f'{kv.flat(knots)}') from None
        if not order or it >= max_iter:
            return X, u, Z, theta, it
        it += 1
        G = _knot_columns(raw, theta, dA.index, dA.names, knots, order)
        GZ = _knot_columns(inst, theta, dA.index, dA.names, knots, order)
        Xf, Zf = np.hstack([X, G]), np.hstack([Z, GZ])
        r = u - X @ theta
        try:
            step = np.linalg.solve(Zf.T @ Xf, Zf.T @ r)[X.shape[1]:]
        except np.linalg.LinAlgError:
            return X, u, Z, theta, it
        # r = u - X(xs) theta: d r / d xs = -G, so the IV Gauss-Newton step is +step
        x0 = kv.flat(knots)
        # within the type's knot bounds, 0.1 % of xd inside them (a knot of either sign:
        # the bilinear and asymmetric types)
        x = [min(max(a + float(s), max(lo, 1e-3 * sc) if lo >= 0 else lo + 1e-3 * sc),
                 min(hi, (1 - 1e-3) * sc))
             for a, s, sc, lo, hi in zip(x0, step, kv.scale, kv.lo, kv.hi)]
        knots.update(kv.unflat(x))
        if kv.moved(x, x0) < xtol:
            X, u, Z = designs.fill(knots)
            return X, u, Z, np.linalg.solve(Z.T @ X, Z.T @ u), it


def _sandwich(X, Z, r, D, n):
    """Cluster-robust (per sample) IV covariance."""
    try:
        bread = np.linalg.inv(Z.T @ X)
    except np.linalg.LinAlgError:
        p = X.shape[1]
        return np.full((p, p), np.nan)
    zr = (Z * r[:, None]).reshape(D, n, -1).sum(axis=0)     # (n, p): per sample over DOFs
    meat = zr.T @ zr
    p = X.shape[1]
    dof = max(D * n - p, 1) / (D * n)
    return bread @ meat @ bread.T / dof


def _physical(desc, theta, cov, index, knots):
    def se(v):
        return math.sqrt(v) if v >= 0 else math.nan

    params, std = {}, {}
    for d in desc.dofs:
        j = index[f'{d}.m']
        params[f'{d}.m'], std[f'{d}.m'] = float(theta[j]), se(cov[j, j])
    for lk, link in enumerate(desc.links):
        nm = link.name
        j = index[f'{nm}.c']
        params[f'{nm}.c'], std[f'{nm}.c'] = float(theta[j]), se(cov[j, j])
        spring = link_spring(link, lk in knots)
        terms = [index[f'{nm}.{t}'] for t in spring.exact_terms()]
        idx = terms + [index[f'{nm}.{k}'] for k in spring.knots]
        th = [theta[i] for i in terms]
        kn = [float(theta[i]) for i in idx[len(terms):]]
        for name, value in spring.exact_values(th, kn).items():
            params[f'{nm}.{name}'] = value
        for name, grad in spring.exact_jacobian(th, kn).items():
            nz = [(i, g) for i, g in zip(idx, grad) if g != 0]
            std[f'{nm}.{name}'] = se(sum(ga * gb * cov[ia, ib] for ia, ga in nz for ib, gb in nz))
    return params, std
