"""The exact-basis estimate of systems with linear, symmetric, bilinear or asymmetric links.

For fixed knots the exact model (:mod:`pwl_identifier.method.asymmetric_basis`) is linear in
every other unknown, so the least squares problem reduces to the knots (variable projection,
Golub and Pereyra; Kaufman's Jacobian ``-(I - P) (dA/dtheta) beta``), one knot per ``pwl`` or
``bilinear`` link, two per ``asymmetric`` link, solved by Gauss-Newton with step halving from
the closed-form knots of :func:`pwl_identifier.method.asymmetric_fit.series_fit` (a
one-dimensional knot search on the exact basis where the closed form gives none).

A knot that fewer than ``max(3, min_beyond n)`` samples pass, or whose jump of slope is not
``z`` standard errors from zero, is dropped, with a status per knot (``'positive knot not
excited'``, ...), and the link is refitted with the knots left.
"""
from __future__ import annotations

import math

import numpy as np

from pwl_identifier.method.asymmetric_basis import BLOCK_KNOTS, SpringDesign
from pwl_identifier.method.asymmetric_fit import (KNOT_COUNT, SpringFit, _f0_dofs, _kinds,
                                                  _problem, series_fit)
from pwl_identifier.method.data import IdentificationError, SampleData

__all__ = ['exact_fit', 'identify_springs', 'polish_result']

#: The knots of each exact block, by name and by label (of the per-knot statuses).
_KNOT_NAMES = {'pwl': ('xs',), 'bilinear': ('xs',), 'asymmetric': ('xs_neg', 'xs_pos'),
               'bilinear_pos': ('xs_pos',), 'bilinear_neg': ('xs_neg',)}
_LABELS = {'pwl': ('knot',), 'bilinear': ('knot',), 'asymmetric': ('negative', 'positive'),
           'bilinear_pos': ('positive',), 'bilinear_neg': ('negative',)}


def _bounds(prob, design, min_n, margin=None):
    """Per knot, the range that leaves ``min_n`` samples on either side, and ``margin`` (m,
    per link name) to the extremes of the motion."""
    lo, hi = [], []
    for lk, j in design.knot_index:
        name = prob.desc.links[lk].name
        kind = design.kinds[name]
        d = np.sort(prob.delta[:, lk] if kind != 'pwl' else prob.abs_delta[:, lk])
        m = min(int(min_n), max(d.shape[0] // 2 - 1, 0))
        e = float((margin or {}).get(name, 0.0))
        lo.append(max(d[m], d[0] + e) if kind != 'pwl' else max(d[m], 1e-12 * d[-1]))
        hi.append(min(d[-1 - m], d[-1] - e))
    lo, hi = np.array(lo), np.array(hi)
    return lo, np.maximum(hi, lo)


def _gauss_newton(design, theta, lo, hi, max_iter=60, xtol=1e-15, rtol=1e-10):
    theta = np.clip(np.asarray(theta, dtype=float), lo, hi)
    fit = design.solve(theta)
    its = 0
    scale = np.maximum(hi - lo, 1e-300)
    while theta.size and its < max_iter and fit['rss'] > 0:
        its += 1
        G = np.column_stack([fit['beta'][c] * dc for c, dc in fit['dcols']])
        A = fit['A']
        PG = G - A @ (fit['cov'] @ (A.T @ G))
        step = np.linalg.lstsq(PG, fit['resid'], rcond=None)[0]
        accepted = False
        for _ in range(40):
            trial = np.clip(theta + step, lo, hi)
            trial = _ordered(design, trial)
            if np.max(np.abs(trial - theta) / scale) < xtol:
                break
            try:
                tf = design.solve(trial)
            except IdentificationError:
                tf = None
            if tf is not None and tf['rss'] <= fit['rss']:
                accepted = True
                break
            step = step / 2
        if not accepted:
            break
        moved = np.max(np.abs(trial - theta) / scale)
        gain = fit['rss'] - tf['rss']
        theta, fit = trial, tf
        # converged: the knots stand still, or the residual no longer falls (noisy data: the
        # last digits of a flat minimum cost tens of step halvings per iteration)
        if moved < xtol or gain <= rtol * fit['rss']:
            break
    return fit, its


def _ordered(design, theta):
    """Keep ``xs_neg < xs_pos`` of every asymmetric link."""
    theta = theta.copy()
    k = 0
    for _, _, kind in design.links:
        q = BLOCK_KNOTS[kind]
        if kind == 'asymmetric' and theta[k] >= theta[k + 1]:
            mid = 0.5 * (theta[k] + theta[k + 1])
            theta[k], theta[k + 1] = mid * (1 - 1e-9) - 1e-15, mid * (1 + 1e-9) + 1e-15
        k += q
    return theta


def _search(design, theta, k, lo, hi, n_grid=48):
    """One-dimensional search of knot ``k`` on the exact basis, the others held: best start."""
    best, best_rss = theta[k], math.inf
    for x in np.linspace(lo[k], hi[k], n_grid + 2)[1:-1]:
        trial = theta.copy()
        trial[k] = x
        trial = _ordered(design, trial)
        try:
            r = design.solve(trial)['rss']
        except IdentificationError:
            continue
        if r < best_rss:
            best, best_rss = x, r
    return best


def _seed(prob, design, series, lo, hi):
    """Start knots: the closed form where it identified them, else a knot search."""
    theta = np.empty(len(design.knot_index))
    missing = []
    for k, (lk, j) in enumerate(design.knot_index):
        link = prob.desc.links[lk]
        name = _KNOT_NAMES[design.kinds[link.name]][j]
        x = (series.params if series else {}).get(f'{link.name}.{name}')
        if x is None or not lo[k] <= x <= hi[k]:
            kind = design.kinds[link.name]
            if kind == 'asymmetric':
                x = lo[k] + (hi[k] - lo[k]) * (0.25 if j == 0 else 0.75)
            else:
                x = 0.5 * (lo[k] + hi[k])
            missing.append(k)
        theta[k] = x
    theta = _ordered(design, np.clip(theta, lo, hi))
    for k in missing:
        theta[k] = _search(design, theta, k, lo, hi)
    return theta, missing


def exact_fit(data, desc, *, kinds=None, f0=(), order: int = 9, start: SpringFit | None = None,
              min_beyond: float = 0.01, z: float = 4.0, rtol: float = 1e-6,
              search: bool = True, margin: dict | None = None) -> SpringFit:
    """The exact-basis estimate (variable projection on the knots; module docstring).

    Parameters
    ----------
    data : SampleData or Problem
    desc : SystemDescription
    kinds, f0, order
        As for :func:`~pwl_identifier.method.asymmetric_fit.series_fit` (which gives the start
        unless ``start`` is given).
    min_beyond : float
        Fraction of the samples that must lie beyond every knot.
    z, rtol : float
        A knot's jump of slope must exceed ``z`` standard errors and ``rtol`` of the
        stiffness.
    search : bool
        Also start from a one-dimensional knot search of every knot (coordinate sweep) and
        keep the better fit.
    margin : dict, optional
        ``{link: m}``: no knot closer than this to the extremes of the link's motion (with
        noisy displacements a hinge at the extreme fits the displacement noise itself).

    Returns
    -------
    SpringFit
    """
    prob = _problem(data, desc)
    kinds = _kinds(desc, kinds)
    f0 = _f0_dofs(desc, f0)
    if start is None and any(KNOT_COUNT[k] for k in kinds.values()):
        try:
            start = series_fit(prob, desc, kinds=kinds, order=order,
                               f0=[desc.dofs[i] for i in f0])
        except IdentificationError:
            start = None
    min_n = max(3, min_beyond * prob.n)
    dropped = {}
    its = 0
    while True:
        design = SpringDesign(prob, kinds, f0)
        lo, hi = _bounds(prob, design, min_n, margin)
        fit, it = _refine(prob, design, start, lo, hi, search)
        its += it
        bad = _weak_knot(prob, design, fit, min_n, z, rtol, (lo, hi) if margin else None)
        if bad is None:
            return _result(prob, design, fit, dropped, its)
        lk, j, why = bad
        name = prob.desc.links[lk].name
        dropped.setdefault(name, {})[_LABELS[kinds[name]][j]] = why
        kinds = dict(kinds)
        kinds[name] = _without_knot(kinds[name], j)
        start = _start_without(start, name, j)


def _refine(prob, design, start, lo, hi, search):
    """Gauss-Newton on the knots from the seeds of ``start`` and, with ``search``, where a seed
    was missing or the refined model fits worse than the series (a wrong basin), again from
    one coordinate sweep of knot searches: the better fit and the iterations."""
    theta, missing = _seed(prob, design, start, lo, hi)
    fit, its = _gauss_newton(design, theta, lo, hi)
    if search and theta.size and (missing or _worse_than_series(fit, start)):
        alt = fit['theta'].copy()
        for k in range(alt.size):
            alt[k] = _search(design, alt, k, lo, hi)
        fit2, it = _gauss_newton(design, alt, lo, hi)
        its += it
        if fit2['rss'] < fit['rss']:
            fit = fit2
    return fit, its


def _worse_than_series(fit, start) -> bool:
    """The residual variance (per degree of freedom) of the exact fit above the series'."""
    if start is None or not start.n_equations or not math.isfinite(start.rss):
        return True
    N, p = fit['A'].shape
    s2 = fit['rss'] / max(N - p - fit['theta'].size, 1)
    return s2 > start.rss / max(start.n_equations - start.n_unknowns, 1)


def _weak_knot(prob, design, fit, min_n, z, rtol, bounds=None):
    """The first knot that fails the excitation or significance rule, or (with ``bounds``)
    that the fit pushes onto a bound of its range: ``(lk, j, why)``."""
    N, p = fit['A'].shape
    s2 = fit['rss'] / max(N - p - len(fit['theta']), 1)
    for k, (lk, j) in enumerate(design.knot_index):
        x = fit['theta'][k]
        kind = design.kinds[prob.desc.links[lk].name]
        d = prob.abs_delta[:, lk] if kind == 'pwl' else prob.delta[:, lk]
        beyond = min(int(np.count_nonzero(d < x)), int(np.count_nonzero(d > x)))
        col = fit['dcols'][k][0]
        if beyond < min_n:
            return lk, j, f'not excited ({beyond} samples beyond)'
        if bounds is not None:
            lo, hi = bounds[0][k], bounds[1][k]
            tol = 1e-6 * max(hi - lo, 1e-300)
            if x <= lo + tol or x >= hi - tol:
                return lk, j, 'not excited (the fit pushes it to the edge of the motion)'
        dk = fit['beta'][col]
        se = math.sqrt(max(fit['cov'][col, col] * s2, 0.0))
        k1 = fit['beta'][col - 1 if kind != 'asymmetric' else col - 1 - (j == 0)]
        if not (abs(dk) > z * se and abs(dk) > rtol * max(abs(k1), abs(k1 + dk))):
            t = abs(dk) / se if se > 0 else math.inf
            return lk, j, f'not significant ({t:.3g} standard errors)'
    return None


def _without_knot(kind, j):
    if kind != 'asymmetric':
        return 'linear'
    return 'bilinear_pos' if j == 0 else 'bilinear_neg'


def _start_without(start, name, j):
    return None if start is None else SpringFit(
        {k: v for k, v in start.params.items() if not k.startswith(f'{name}.')},
        {}, start.kinds, start.knots, start.rss, start.n_equations, start.n_unknowns)


class _Estimates:
    """Parameters and standard errors of an exact fit, named (the linear unknowns ``val`` and
    the covariance ``cov`` of ``[beta, theta]``)."""

    def __init__(self, fit, cov):
        self.idx = {nm: j for j, nm in enumerate(fit['names'])}
        self.val = dict(zip(fit['names'], fit['beta'].tolist()))
        self.cov = cov
        self.params, self.std = {}, {}

    def put(self, name, value, var):
        self.params[name] = float(value)
        self.std[name] = float(math.sqrt(var)) if var >= 0 else math.nan

    def var(self, *terms):
        """The variance of the sum of the linear unknowns ``terms``."""
        js = [self.idx[t] for t in terms]
        return float(sum(self.cov[a, b] for a in js for b in js))


def _result(prob, design, fit, dropped, its):
    N, pA = fit['A'].shape
    theta = fit['theta']
    K = theta.size
    est = _Estimates(fit, _covariance(fit))
    for nm in design.names:
        est.put(nm, est.val[nm], est.var(nm))
    knots, out_kinds = {}, {}
    k = 0
    for lk, name, kind in design.links:
        q = BLOCK_KNOTS[kind]
        kv = [est.cov[pA + k + j, pA + k + j] for j in range(q)]
        out_kinds[name], st = _link_estimates(est, name, kind, theta[k:k + q], kv)
        k += q
        st.update(dropped.get(name, {}))
        knots[name] = st
    return SpringFit(est.params, est.std, out_kinds, knots, fit['rss'], N, pA + K,
                     _link_status(knots), its, _reduced(design, dropped),
                     fit['resid'].reshape(prob.desc.n_dofs, prob.n))


def _covariance(fit):
    """``s^2 (J^T J)^-1`` of the full Jacobian ``J = [A, (dA/dtheta) beta]`` (one QR and one
    small SVD of the column-scaled ``J``), with a rounding floor; NaN if it fails."""
    N, pA = fit['A'].shape
    theta = fit['theta']
    K = theta.size
    J = fit['A']
    if K:
        G = np.column_stack([fit['beta'][c] * dc for c, dc in fit['dcols']])
        J = np.column_stack([J, G])
    s2 = fit['rss'] / max(N - pA - K, 1)
    try:
        scale = np.sqrt(np.einsum('ij,ij->j', J, J))
        scale[scale == 0] = 1
        R = np.linalg.qr(J / scale, mode='r')
        _, S, Vt = np.linalg.svd(R)
        inv = np.where(S > S[0] * 1e-14, 1.0 / np.maximum(S, 1e-300), 0.0)
        cov = (Vt.T * inv * inv) @ Vt / np.outer(scale, scale) * s2
        # rounding floor (noise-free data): eps times the condition number
        cond = S[0] / S[-1] if S[-1] > 0 else np.inf
        theta_all = np.concatenate([fit['beta'], theta])
        floor = np.finfo(float).eps * cond * np.linalg.norm(theta_all * scale) / scale
        cov[np.diag_indices_from(cov)] += floor * floor
    except np.linalg.LinAlgError:
        cov = np.full((pA + K, pA + K), np.nan)
    return cov


def _link_estimates(est, name, kind, th, kv):
    """The spring parameters of link ``name`` (its knots ``th``, their variances ``kv``) into
    ``est``: ``(the type reported, {knot: 'ok'})``."""
    p = f'{name}.'
    val, put, var = est.val, est.put, est.var
    if kind == 'linear':
        put(p + 'k', val[p + 'k'], var(p + 'k'))
        return 'linear', {}
    if kind in ('pwl', 'bilinear'):
        put(p + 'k1', val[p + 'k2'] + val[p + 'dk'], var(p + 'k2', p + 'dk'))
        put(p + 'k2', val[p + 'k2'], var(p + 'k2'))
        put(p + 'xs', th[0], kv[0])
        return kind, {'knot': 'ok'}
    # asymmetric, or an asymmetric spring with one knot left
    put(p + 'k1', val[p + 'k1'], var(p + 'k1'))
    for side, j in (('neg', 'dkn'), ('pos', 'dkp')):
        if p + j in val:
            put(p + f'k2_{side}', val[p + 'k1'] + val[p + j], var(p + 'k1', p + j))
    names = _KNOT_NAMES[kind]
    for j, kn in enumerate(names):
        put(p + kn, th[j], kv[j])
    return 'asymmetric', {'negative' if kn == 'xs_neg' else 'positive': 'ok' for kn in names}


def _link_status(knots) -> dict:
    """Per link ``'ok'`` or why its knots were dropped (``'positive knot not excited ...'``)."""
    status = {}
    for name, st in knots.items():
        bad = [f'{w} knot {why}' if w != 'knot' else f'knot {why}' for w, why in st.items()
               if why != 'ok']
        status[name] = '; '.join(bad) if bad else 'ok'
    return status


def _reduced(design, dropped) -> dict:
    """The links fitted as a simpler type than described, and that type."""
    reduced = {}
    for lk, name, kind in design.links:
        if kind.startswith('bilinear_'):
            reduced[name] = 'bilinear'
        elif name in dropped and kind == 'linear':
            reduced[name] = 'linear'
    return reduced


def identify_springs(data: SampleData, desc, *, kinds=None, f0=(), order: int = 9,
                     refine: bool = True) -> SpringFit:
    """One window: the closed form (``refine=False``) or the exact-basis estimate."""
    if refine:
        return exact_fit(data, desc, kinds=kinds, f0=f0, order=order)
    return series_fit(data, desc, kinds=kinds, f0=f0, order=order)


def polish_result(prob, start, *, min_beyond: float = 0.01, z: float = 4.0,
                  rtol: float = 1e-6):
    """:func:`exact_fit` in the form of :func:`pwl_identifier.method.polish.polish_knots`
    (:class:`~pwl_identifier.method.result.PolishResult`), for a window with a ``bilinear`` or
    ``asymmetric`` link (the registry's polish keeps one positive knot per link).

    Seeds are the knots of ``start`` (an :class:`IdentificationResult`). The parameters keep
    the keys of the described types: a link whose knots were all dropped reports ``k``; an
    asymmetric link with one knot dropped reports the window's equivalent, its unexcited side's
    ``k2_*`` equal to ``k1`` and its knot at the edge of the motion (with NaN standard errors;
    ``dropped`` says which knot and why).
    """
    from pwl_identifier.method.lsq import link_models, mse_from_ss, residual_ss
    from pwl_identifier.method.result import PolishResult
    desc = prob.desc
    fit = exact_fit(prob, desc, start=_series_seed(prob, start), min_beyond=min_beyond, z=z,
                    rtol=rtol)
    params, std = {}, {}
    for d in desc.dofs:
        params[f'{d}.m'], std[f'{d}.m'] = fit.params[f'{d}.m'], fit.std[f'{d}.m']
    knots, dropped, support = {}, {}, {}
    for lk, link in enumerate(desc.links):
        name, p = link.name, f'{link.name}.'
        got, se = _described_values(prob, lk, fit)
        names = ['c'] + (['k'] if 'k' in got else list(link.type.parameters))
        for k in names:
            params[p + k], std[p + k] = float(got[k]), float(se.get(k, math.nan))
        kn = tuple(got[k] for k in link.type.knots) if 'k' not in got else ()
        if kn:
            knots[lk] = kn[0] if len(kn) == 1 else kn
            support[name] = _support(prob, lk, kn)
        if fit.status.get(name, 'ok') != 'ok':
            dropped[name] = fit.status[name]
    masses = [params[f'{d}.m'] for d in desc.dofs]
    ss = residual_ss(prob, masses, link_models(desc, params))
    mse, _ = mse_from_ss(prob, ss, masses, by_dof=False)
    return PolishResult(params, std, fit.iterations, True, mse,
                        seeds={desc.links[lk].name: 'closed_form' for lk in knots},
                        dropped=dropped, support=support, rss=float(sum(ss)),
                        n_equations=fit.n_equations, n_unknowns=fit.n_unknowns, fit=None,
                        knots=knots)


def _series_seed(prob, start) -> SpringFit:
    """The two-step result ``start`` as the start of :func:`exact_fit`: its parameters, and the
    series' residual (Eq. 26 undone) and unknowns for the wrong-basin test."""
    desc = prob.desc
    masses = [start.masses[d] for d in desc.dofs]
    vsum = sum(vu if f else m * m * va for f, vu, m, va in
               zip(prob._forced, prob._var_u, masses, prob._var_acc))
    n_series = desc.n_dofs + sum(1 + len(link.type.dpe_terms(start.order))
                                 for link in desc.links)
    return SpringFit(start.to_dict(), {}, {}, {}, start.mse_percent / 100 * prob.n * vsum,
                     desc.n_dofs * prob.n, n_series)


def _described_values(prob, lk, fit):
    """Link ``lk``'s fitted parameters and standard errors (without its prefix), with the
    unexcited side of an asymmetric link that kept one knot filled in (see
    :func:`polish_result`)."""
    link = prob.desc.links[lk]
    p = f'{link.name}.'
    got = {k[len(p):]: v for k, v in fit.params.items() if k.startswith(p)}
    se = {k[len(p):]: v for k, v in fit.std.items() if k.startswith(p)}
    if link.spring == 'asymmetric' and 'k' not in got and len(got) < 6:
        side = 'neg' if 'xs_neg' not in got else 'pos'
        d = prob.delta[:, lk]
        got[f'k2_{side}'] = got['k1']
        got[f'xs_{side}'] = float(d.min() if side == 'neg' else d.max())
        se[f'k2_{side}'] = se[f'xs_{side}'] = math.nan
    return got, se


def _support(prob, lk, kn) -> tuple:
    """``(samples beyond, samples inside)`` the knots ``kn`` of link ``lk`` (the fewer beyond
    any of them)."""
    d = prob.delta[:, lk] if prob.desc.links[lk].spring != 'pwl' else prob.abs_delta[:, lk]
    beyond = min(min(int(np.count_nonzero(d > x)), int(np.count_nonzero(d < x))) for x in kn)
    return beyond, prob.n - beyond
