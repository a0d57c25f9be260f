"""Polish of the closed-form knots by variable projection (a refinement beyond the paper).

For given knots the exact PWL model is linear in every other unknown
(:mod:`pwl_identifier.exact`), so the least-squares problem reduces to the knots alone: minimise
``||(I - P(xs)) u||^2`` where ``P`` projects on the columns of the exact design matrix
(Golub and Pereyra's variable projection). Gauss-Newton with Kaufman's Jacobian
``J = -(I - P) (dA/dxs) beta`` and a step-halving safeguard, started at the two-step knots, takes
a few linear solves; no grid. ``d clip(delta, -xs, xs) / dxs = sign(delta) [|delta| > xs]``.

Standard errors come from the Gauss-Newton covariance ``s^2 (J_f^T J_f)^-1`` of the full
Jacobian ``J_f = [A, (dA/dxs) beta]``. The polish always solves the DOF equations jointly.
"""
from __future__ import annotations

import math

import numpy as np

from .data import IdentificationError
from .dpe import Problem, solve_scaled
from .exact import ExactDesign, exact_mse, exact_parameters
from .result import IdentificationResult, PolishResult

__all__ = ['polish_knots', 'knot_jacobian']


def knot_jacobian(prob: Problem, fit, knots: dict, order: list) -> np.ndarray:
    """``(dA/dxs_l) beta`` for each knotted link ``l`` in ``order``: shape (n_dofs * n, len)."""
    desc, n = prob.desc, prob.n
    G = np.empty((n, len(order))) if prob.sdof else np.zeros((desc.n_dofs * n, len(order)))
    for j, lk in enumerate(order):
        dk = fit.value(f'{desc.links[lk].name}.dk')
        g = dk * np.sign(prob.delta[:, lk]) * (prob.abs_delta[:, lk] > knots[lk])
        for i in range(desc.n_dofs):
            sign = prob.B[lk, i]
            if sign != 0:
                np.multiply(g, sign, out=G[i * n:(i + 1) * n, j])
    return G


def polish_knots(prob: Problem, start: IdentificationResult, max_iter: int = 50,
                 xtol: float = 1e-12) -> PolishResult:
    """Refine the knots of the links whose knot the two-step method identified.

    Parameters
    ----------
    prob : Problem
        The window's data.
    start : IdentificationResult
        Two-step result; its knots are the starting point. Links without an identified knot
        keep a single stiffness ``k``.
    max_iter : int
        Gauss-Newton iterations at most.
    xtol : float
        Stop when every knot moves by less than ``xtol * xd`` (m).

    Returns
    -------
    PolishResult
    """
    desc = prob.desc
    knots = {}
    for lk, link in enumerate(desc.links):
        est = start.links[link.name]
        if est.extraction is not None and est.extraction.ok:
            knots[lk] = float(est.extraction.xs)
    order = sorted(knots)
    xd = prob.xd.tolist()
    lo = {lk: 1e-9 * xd[lk] for lk in order}
    hi = {lk: (1 - 1e-9) * xd[lk] for lk in order}
    # The knot-independent columns are built once; two design buffers take turns: the
    # current fit's and the trials'.
    design = ExactDesign(prob, order)
    bufs = [design.buffer(), design.buffer()]
    cur = 0
    fit = design.fit(knots, into=bufs[cur])
    it, converged = 0, not order
    while order and it < max_iter:
        it += 1
        if fit.rss == 0:
            converged = True
            break
        G = knot_jacobian(prob, fit, knots, order)
        # (I - P) G = G - A (A^T A)^-1 A^T G, with (A^T A)^-1 from the fit's QR.
        PG = G - fit.A @ (fit.cov_unit @ (fit.A.T @ G))
        r = fit.resid.reshape(-1)
        # r = b - A beta; dr/dxs ~ -(I - P) G: the Gauss-Newton step solves (I - P) G step = r
        # in the least-squares sense (normal equations of the few knot unknowns).
        M, v = PG.T @ PG, PG.T @ r
        if M.shape == (1, 1):           # one knot: a scalar normal equation
            if M[0, 0] == 0:
                break
            step = v / M[0, 0]
        else:
            try:
                step = np.linalg.solve(M, v)
            except np.linalg.LinAlgError:
                break
        accepted = False
        for _ in range(40):
            trial = {lk: min(max(knots[lk] + s, lo[lk]), hi[lk])
                     for lk, s in zip(order, step.tolist())}
            trial_fit = design.fit(trial, into=bufs[1 - cur])
            if trial_fit.rss <= fit.rss:
                accepted = True
                break
            step = step / 2
        if not accepted:
            converged = True   # no descent direction left: a (local) minimum
            break
        moved = max(abs(trial[lk] - knots[lk]) / xd[lk] for lk in order)
        knots.update(trial)
        fit, cur = trial_fit, 1 - cur
        if moved < xtol:
            converged = True
            break
    params = exact_parameters(prob, fit, knots)
    std = _std_errors(prob, fit, knots, order)
    return PolishResult(params, std, it, converged, exact_mse(prob, fit))


def _std_errors(prob, fit, knots, order):
    desc = prob.desc
    N, pA = fit.A.shape
    p = pA + len(order)
    s2 = fit.rss / max(N - p, 1)
    # [J_f, 0] with J_f = [A, (dA/dxs) beta]; a zero right-hand side (only the covariance).
    Jb = np.empty((N, p + 1), order='F')
    Jb[:, :pA] = fit.A
    if order:
        Jb[:, pA:p] = knot_jacobian(prob, fit, knots, order)
    Jb[:, p] = 0.0
    try:
        _, cov_unit, _, _ = solve_scaled(Jb, fit.names + [f'xs{j}' for j in order], 'polish',
                                         overwrite=True)
        cov = cov_unit * s2
    except IdentificationError:
        cov = np.full((p, p), np.nan)
    idx = dict(fit.index)
    for j, lk in enumerate(order):
        idx[f'{desc.links[lk].name}.xs'] = fit.A.shape[1] + j
    var = np.diag(cov)

    def se(name):
        v = var[idx[name]]
        return float(math.sqrt(v)) if v >= 0 else math.nan

    out = {f'{d}.m': se(f'{d}.m') for d in desc.dofs}
    for lk, link in enumerate(desc.links):
        out[f'{link.name}.c'] = se(f'{link.name}.c')
        if lk in knots:
            i2, idk = idx[f'{link.name}.k2'], idx[f'{link.name}.dk']
            v1 = cov[i2, i2] + cov[idk, idk] + 2 * cov[i2, idk]
            out[f'{link.name}.k1'] = float(math.sqrt(v1)) if v1 >= 0 else math.nan
            out[f'{link.name}.k2'] = se(f'{link.name}.k2')
            out[f'{link.name}.xs'] = se(f'{link.name}.xs')
        else:
            out[f'{link.name}.k'] = se(f'{link.name}.k')
    return out
