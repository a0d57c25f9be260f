"""Identification of systems whose links are linear, symmetric, bilinear or asymmetric springs.

Step 1 (:func:`series_fit`): linear least squares on the equations of motion (Eq. 22) with
every ``bilinear`` or ``asymmetric`` link expanded in the full (odd and even) Legendre series
``P_1 .. P_p`` of ``eta = (delta - xc) / xh`` (:mod:`pwl_identifier.method.asymmetric`), a ``pwl``
link in the odd series of ``delta / xd`` (the paper's), and one constant column per DOF
equation that such a link touches (it takes the series' ``a_0``) or that has a constant force
``f0``. Step 2: the closed forms of :mod:`pwl_identifier.method.asymmetric` (and Eqs. 19-21).

Refinement (:func:`exact_fit`): for fixed knots the exact model is linear in every other
unknown, so the least squares problem reduces to the knots (variable projection, Golub and
Pereyra; Kaufman's Jacobian ``-(I - P) (dA/dtheta) beta``), one knot per ``pwl`` or
``bilinear`` link, two per ``asymmetric`` link, solved by Gauss-Newton with step halving from
the closed-form knots (a one-dimensional knot search on the exact basis where the closed form
gives none). The exact columns of a link (each zero at ``delta = 0``;
``below(x) = min(delta, x) - min(0, x)``, ``above(x) = relu(delta - x) - relu(-x)``) and their
unknowns are::

    linear      delta                                         (k)
    pwl         delta, clip(delta, -xs, xs)                   (k2, k1 - k2)
    bilinear    delta, below(xs)                              (k2, k1 - k2)
    asymmetric  delta, above(xs_pos), below(xs_neg)           (k1, k2_pos - k1, k2_neg - k1)

A knot that fewer than ``max(3, min_beyond n)`` samples pass, or whose jump of slope is not
``z`` standard errors from zero, is dropped, with a status per knot (``'positive knot not
excited'``, ...), and the link is refitted with the knots left.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pwl_identifier.method.asymmetric import (centre_scale, extract_asymmetric, extract_bilinear,
                                              legendre_full_basis)
from pwl_identifier.method.data import IdentificationError, SampleData
from pwl_identifier.method.lsq import Problem, solve_scaled
from pwl_identifier.method.extraction import extract_pwl
from pwl_identifier.method.legendre import legendre_odd_basis

__all__ = ['SpringFit', 'series_fit', 'exact_fit', 'identify_springs', 'KNOT_COUNT']

#: Knots per spring type.
KNOT_COUNT = {'linear': 0, 'pwl': 1, 'bilinear': 1, 'asymmetric': 2}
_KNOT_NAMES = {'pwl': ('xs',), 'bilinear': ('xs',), 'asymmetric': ('xs_neg', 'xs_pos'),
               'bilinear_pos': ('xs_pos',), 'bilinear_neg': ('xs_neg',)}
#: Knots of the internal one-knot remainders of an asymmetric spring (one knot dropped).
_COUNT = {**KNOT_COUNT, 'bilinear_pos': 1, 'bilinear_neg': 1}
_LABELS = {'pwl': ('knot',), 'bilinear': ('knot',), 'asymmetric': ('negative', 'positive'),
           'bilinear_pos': ('positive',), 'bilinear_neg': ('negative',)}


@dataclass
class SpringFit:
    """An estimate of a system with links of any type of :data:`KNOT_COUNT`.

    Attributes
    ----------
    params : dict
        ``<dof>.m``, ``<dof>.f0`` (DOFs with a constant force), ``<link>.c`` and the spring's
        parameters (:data:`pwl_identifier.method.asymmetric.SPRING_TYPES`; a link whose knots were
        all dropped reports ``<link>.k``).
    std : dict
        Standard errors of ``params`` (``s^2 (J^T J)^-1`` of the full Jacobian; ``{}`` for
        the series).
    kinds : dict
        The spring type fitted per link; ``knots`` the status of every knot per link.
    rss : float
        Residual sum of squares, N^2, over ``n_equations`` equations with ``n_unknowns``.
    """

    params: dict
    std: dict
    kinds: dict
    knots: dict
    rss: float
    n_equations: int
    n_unknowns: int
    status: dict = field(default_factory=dict)
    iterations: int = 0
    #: links whose knots were (partly) dropped: the simpler type fitted instead
    reduced: dict = field(default_factory=dict)
    #: residuals of the exact fit, shape (n_dofs, n) (None for the series)
    resid: np.ndarray | None = field(default=None, repr=False)


def _problem(data, desc):
    return data if isinstance(data, Problem) else Problem(data, desc)


def _kinds(desc, kinds):
    out = {lk.name: getattr(lk, 'spring', 'linear') for lk in desc.links}
    out.update(kinds or {})
    for name, kind in out.items():
        if kind not in KNOT_COUNT:
            raise ValueError(f'link {name!r}: unknown spring type {kind!r}')
    return out


def _f0_dofs(desc, f0):
    if f0 is True:
        return tuple(range(desc.n_dofs))
    return tuple(desc.dof_index(d) for d in (f0 or ()))


# ----------------------------------------------------------------------------- Step 1
def series_fit(data, desc, *, kinds=None, order: int = 9, f0=(), z: float = 3.0,
               rtol: float = 1e-6) -> SpringFit:
    """Steps 1 and 2 (closed form) for links of any type, all DOF equations jointly.

    Parameters
    ----------
    data : SampleData or Problem
    desc : SystemDescription
    kinds : dict, optional
        ``{link: type}`` overriding the description's spring types.
    order : int
        Highest Legendre order ``p`` (odd series: the highest odd order up to ``p``).
    f0 : iterable of DOF names, or True
        DOFs with a constant force ``<dof>.f0`` (True: every DOF).

    Returns
    -------
    SpringFit
        The closed-form parameters; ``status`` per link (``'ok'`` or why not); knots per link.
    """
    prob = _problem(data, desc)
    kinds = _kinds(desc, kinds)
    n, D = prob.n, desc.n_dofs
    const = set(_f0_dofs(desc, f0))
    cols, names, blocks = [], [], {}
    for i in range(D):
        c = np.zeros((D, n))
        c[i] = prob.acc[:, i]
        cols.append(c)
        names.append(f'{desc.dofs[i]}.m')
    for lk, link in enumerate(desc.links):
        kind, d = kinds[link.name], prob.delta[:, lk]
        cols.append(_signed(prob, lk, prob.ddelta[:, lk]))
        names.append(f'{link.name}.c')
        if kind == 'linear':
            basis, info = d[:, None], None
        elif kind == 'pwl':
            xd = float(prob.xd[lk])
            basis, info = legendre_odd_basis(d / xd, order), xd
        else:
            xc, xh = centre_scale(d)
            basis, info = legendre_full_basis((d - xc) / xh, order), (xc, xh)
            const.update(i for i in range(D) if prob.B[lk, i] != 0)
        start = len(names)
        for j in range(basis.shape[1]):
            cols.append(_signed(prob, lk, basis[:, j]))
            names.append(f'{link.name}.a{j}')
        blocks[lk] = (slice(start, len(names)), info)
    for i in sorted(const):
        c = np.zeros((D, n))
        c[i] = -1.0
        cols.append(c)
        names.append(f'{desc.dofs[i]}.f0')
    A = np.stack([c.reshape(-1) for c in cols], axis=1)
    Ab = np.asfortranarray(np.column_stack([A, prob.u.T.reshape(-1)]))
    beta, cov_unit, _, rss = solve_scaled(Ab, names, 'full-series fit')
    N, p = A.shape
    s2 = rss / max(N - p, 1)
    se = np.sqrt(np.maximum(np.diag(cov_unit) * s2, 0.0))
    params = {nm: float(b) for nm, b in zip(names, beta) if nm.endswith(('.m', '.c'))}
    status, knots = {}, {}
    for lk, link in enumerate(desc.links):
        kind, (sl, info) = kinds[link.name], blocks[lk]
        a, sa = beta[sl], se[sl]
        if kind == 'linear':
            out, st, kn = {'k': float(a[0])}, 'ok', {}
        elif kind == 'pwl':
            ex = extract_pwl(a[0], a[1], a[2], info, se_a3=sa[1], z=z, rtol=rtol)
            out = ({'k1': ex.k1, 'k2': ex.k2, 'xs': ex.xs} if ex.ok else {'k': ex.k})
            st, kn = ex.status.value, {'knot': 'ok' if ex.ok else ex.status.value}
        elif kind == 'bilinear':
            ex = extract_bilinear(a, *info, se_a2=sa[1], z=z, rtol=rtol)
            out, st, kn = ex.params, ex.status, ex.knots
        else:
            ex = extract_asymmetric(a, *info, se=sa, z=z, rtol=rtol)
            out, st, kn = ex.params, ex.status, ex.knots
        params.update({f'{link.name}.{k}': float(v) for k, v in out.items()})
        status[link.name], knots[link.name] = st, kn
    for i in sorted(const):
        params[f'{desc.dofs[i]}.f0'] = float(beta[names.index(f'{desc.dofs[i]}.f0')])
    return SpringFit(params, {}, kinds, knots, float(rss), N, p, status)


def _signed(prob, lk, col):
    """A link's column on every DOF equation it acts on, shape (n_dofs, n)."""
    out = np.zeros((prob.desc.n_dofs, prob.n))
    for i in range(prob.desc.n_dofs):
        if prob.B[lk, i] != 0:
            out[i] = prob.B[lk, i] * col
    return out


# ----------------------------------------------------------------------------- exact basis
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


class _Design:
    """The exact design of a window for given spring types (knots filled in per fit)."""

    def __init__(self, prob, kinds, f0):
        desc = prob.desc
        self.prob, self.kinds, self.f0 = prob, kinds, tuple(f0)
        self.links = [(lk, link.name, kinds[link.name]) for lk, link in enumerate(desc.links)]
        self.knot_index = [(lk, j) for lk, _, kind in self.links
                           for j in range(_COUNT[kind])]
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
            q = _COUNT[kind]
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


def _gauss_newton(design, theta, lo, hi, max_iter=60, xtol=1e-15):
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
        theta, fit = trial, tf
        if moved < xtol:
            break
    return fit, its


def _ordered(design, theta):
    """Keep ``xs_neg < xs_pos`` of every asymmetric link."""
    theta = theta.copy()
    k = 0
    for _, _, kind in design.links:
        q = _COUNT[kind]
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
        As for :func:`series_fit` (which gives the start unless ``start`` is given).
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
        design = _Design(prob, kinds, f0)
        lo, hi = _bounds(prob, design, min_n, margin)
        theta, missing = _seed(prob, design, start, lo, hi)
        fit, it = _gauss_newton(design, theta, lo, hi)
        its += it
        if search and theta.size and (missing or _worse_than_series(fit, start)):
            # a wrong basin (the refined model fits worse than the series): one coordinate
            # sweep of knot searches from the refined knots, refined again
            alt = fit['theta'].copy()
            for k in range(alt.size):
                alt[k] = _search(design, alt, k, lo, hi)
            fit2, it = _gauss_newton(design, alt, lo, hi)
            its += it
            if fit2['rss'] < fit['rss']:
                fit = fit2
        bad = _weak_knot(prob, design, fit, min_n, z, rtol, (lo, hi) if margin else None)
        if bad is None:
            break
        lk, j, why = bad
        name = prob.desc.links[lk].name
        dropped.setdefault(name, {})[_LABELS[kinds[name]][j]] = why
        kinds = dict(kinds)
        kinds[name] = _without_knot(kinds[name], j)
        start = _start_without(start, name, j)
    return _result(prob, design, fit, kinds, dropped, its)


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


def _result(prob, design, fit, kinds, dropped, its):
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
        # one QR and one small SVD of the column-scaled Jacobian: covariance and condition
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
    idx = {nm: j for j, nm in enumerate(fit['names'])}
    val = dict(zip(fit['names'], fit['beta'].tolist()))
    params, std = {}, {}

    def put(name, value, var):
        params[name] = float(value)
        std[name] = float(math.sqrt(var)) if var >= 0 else math.nan

    def var(*terms):
        js = [idx[t] for t in terms]
        return float(sum(cov[a, b] for a in js for b in js))

    for nm in design.names:
        put(nm, val[nm], var(nm))
    knots = {}
    k = 0
    out_kinds = {}
    for lk, name, kind in design.links:
        q = _COUNT[kind]
        th = theta[k:k + q]
        kv = [cov[pA + k + j, pA + k + j] for j in range(q)]
        k += q
        p = f'{name}.'
        st = {}
        if kind == 'linear':
            put(p + 'k', val[p + 'k'], var(p + 'k'))
            out_kinds[name] = 'linear'
        elif kind == 'pwl':
            put(p + 'k1', val[p + 'k2'] + val[p + 'dk'], var(p + 'k2', p + 'dk'))
            put(p + 'k2', val[p + 'k2'], var(p + 'k2'))
            put(p + 'xs', th[0], kv[0])
            out_kinds[name], st = 'pwl', {'knot': 'ok'}
        elif kind == 'bilinear':
            put(p + 'k1', val[p + 'k2'] + val[p + 'dk'], var(p + 'k2', p + 'dk'))
            put(p + 'k2', val[p + 'k2'], var(p + 'k2'))
            put(p + 'xs', th[0], kv[0])
            out_kinds[name], st = 'bilinear', {'knot': 'ok'}
        else:       # asymmetric, or an asymmetric spring with one knot left
            put(p + 'k1', val[p + 'k1'], var(p + 'k1'))
            for side, label, j in (('neg', 'negative', 'dkn'), ('pos', 'positive', 'dkp')):
                if p + j in val:
                    put(p + f'k2_{side}', val[p + 'k1'] + val[p + j], var(p + 'k1', p + j))
            names_ = _KNOT_NAMES[kind]
            for j, kn in enumerate(names_):
                put(p + kn, th[j], kv[j])
            out_kinds[name] = 'asymmetric'
            st = {'negative' if kn == 'xs_neg' else 'positive': 'ok' for kn in names_}
        st.update(dropped.get(name, {}))
        knots[name] = st
    status = {}
    for name, st in knots.items():
        bad = [f'{w} knot {why}' if w != 'knot' else f'knot {why}' for w, why in st.items()
               if why != 'ok']
        status[name] = '; '.join(bad) if bad else 'ok'
    reduced = {}
    for lk, name, kind in design.links:
        if kind.startswith('bilinear_'):
            reduced[name] = 'bilinear'
        elif name in dropped and kind == 'linear':
            reduced[name] = 'linear'
    return SpringFit(params, std, out_kinds, knots, fit['rss'], N, pA + K, status, its, reduced,
                     fit['resid'].reshape(prob.desc.n_dofs, prob.n))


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
    # the series' residual (Eq. 26 undone) and unknowns: the wrong-basin test of exact_fit
    masses = [start.masses[d] for d in desc.dofs]
    vsum = sum(vu if f else m * m * va for f, vu, m, va in
               zip(prob._forced, prob._var_u, masses, prob._var_acc))
    n_series = desc.n_dofs + sum(1 + len(link.type.dpe_terms(start.order))
                                 for link in desc.links)
    seed = SpringFit(start.to_dict(), {}, {}, {}, start.mse_percent / 100 * prob.n * vsum,
                     desc.n_dofs * prob.n, n_series)
    fit = exact_fit(prob, desc, start=seed, min_beyond=min_beyond, z=z, rtol=rtol)
    params, std = {}, {}
    for d in desc.dofs:
        params[f'{d}.m'], std[f'{d}.m'] = fit.params[f'{d}.m'], fit.std[f'{d}.m']
    knots, dropped, support = {}, {}, {}
    for lk, link in enumerate(desc.links):
        name, p = link.name, f'{link.name}.'
        got = {k[len(p):]: v for k, v in fit.params.items() if k.startswith(p)}
        se = {k[len(p):]: v for k, v in fit.std.items() if k.startswith(p)}
        kind = link.spring
        if kind == 'asymmetric' and 'k' not in got and len(got) < 6:
            side = 'neg' if 'xs_neg' not in got else 'pos'
            d = prob.delta[:, lk]
            got[f'k2_{side}'] = got['k1']
            got[f'xs_{side}'] = float(d.min() if side == 'neg' else d.max())
            se[f'k2_{side}'] = se[f'xs_{side}'] = math.nan
        names = ['c'] + (['k'] if 'k' in got else list(link.type.parameters))
        for k in names:
            params[p + k], std[p + k] = float(got[k]), float(se.get(k, math.nan))
        kn = tuple(got[k] for k in link.type.knots) if 'k' not in got else ()
        if kn:
            knots[lk] = kn[0] if len(kn) == 1 else kn
            d = prob.delta[:, lk] if kind != 'pwl' else prob.abs_delta[:, lk]
            beyond = min(min(int(np.count_nonzero(d > x)), int(np.count_nonzero(d < x)))
                         for x in kn)
            support[name] = (beyond, prob.n - beyond)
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
