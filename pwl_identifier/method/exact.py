"""Least squares on the exact basis for given knots (shared by the polish and the baseline).

For fixed knots every spring's force is linear in its remaining unknowns (its type's exact
basis, :meth:`pwl_identifier.method.springs.SpringType.exact_terms`): the PWL force of Eq. (1) is
``f(delta) = k2 delta + (k1 - k2) clip(delta, -xs, xs)``. So the equations of motion (Eq. 22) are
linear in the masses, the damping coefficients and the exact-basis unknowns of every link
(``k2`` and ``dk = k1 - k2`` of a PWL link with a knot, ``k`` of a link without one).
By default all DOF equations are solved jointly; a design may also hold some DOF equations
only, for the unknowns of some links, with its own right-hand side (a step of the sequential
scheme, :mod:`pwl_identifier.method.dpe`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from pwl_identifier.method.data import IdentificationError
from pwl_identifier.method.lsq import Problem, mse_percent, solve_scaled

__all__ = ['ExactFit', 'ExactDesign', 'exact_fit', 'exact_parameters', 'exact_mse', 'knot_tuple',
           'link_spring', 'link_theta', 'link_force', 'KnotVector', 'knot_jacobian',
           'long_run_covariance', 'exact_std_errors']


def knot_tuple(x) -> tuple:
    """A link's knots as a tuple (the estimators keep a one-knot link's knot as a float)."""
    return x if type(x) is tuple else (x,)


def knot_variables(desc, order) -> list:
    """``(link index, j)`` of every knot of the links ``order``, in order."""
    return [(lk, j) for lk in order for j in range(desc.links[lk].type.n_knots)]


class KnotVector:
    """The knots of the links ``order`` (indices) as one flat vector, the unknowns of the
    Gauss-Newton steps: a link of a type with ``n`` knots has ``n`` entries (its knots, float
    for one knot, else a tuple, in the estimators' ``{link index: knots}``)."""

    def __init__(self, desc, order, xd=None):
        self.order = list(order)
        self.var = knot_variables(desc, self.order)
        #: one knot per link: the flat vector is the knots in link order (the common case)
        self.simple = len(self.var) == len(self.order)
        if xd is not None:
            self.scale = [xd[lk] for lk, _ in self.var]
            bounds = {lk: desc.links[lk].type.knot_bounds(xd[lk]) for lk in self.order}
            self.lo = [bounds[lk][j][0] for lk, j in self.var]
            self.hi = [bounds[lk][j][1] for lk, j in self.var]

    def __len__(self):
        return len(self.var)

    def flat(self, knots: dict) -> list:
        if self.simple:
            return [knots[lk] for lk in self.order]
        return [knot_tuple(knots[lk])[j] for lk, j in self.var]

    def unflat(self, x) -> dict:
        if self.simple:
            return dict(zip(self.order, x))
        out: dict = {}
        for (lk, _), v in zip(self.var, x):
            out.setdefault(lk, []).append(v)
        return {lk: v[0] if len(v) == 1 else tuple(v) for lk, v in out.items()}

    def clipped(self, x) -> list:
        """``x`` within the knots' bounds."""
        return [min(max(v, lo), hi) for v, lo, hi in zip(x, self.lo, self.hi)]

    def moved(self, a, b) -> float:
        """Largest move from ``a`` to ``b`` (flat), relative to each link's ``xd``."""
        return max(abs(p - q) / s for p, q, s in zip(a, b, self.scale))


def link_spring(link, knotted: bool):
    """The spring type a link is fitted as: its own with its knots, else without them."""
    return link.type if knotted else link.type.without_knots()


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
    #: per link index: the slice of ``beta`` of its exact-basis unknowns (``c`` excluded)
    slices: dict = None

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
        springs = {lk: link_spring(desc.links[lk], lk in self.knotted) for lk in self.links}
        starts, self.slices = {}, {}
        for lk in self.links:
            starts[lk] = len(names)
            names.append(f'{desc.links[lk].name}.c')
            names.extend(f'{desc.links[lk].name}.{t}' for t in springs[lk].exact_terms())
            self.slices[lk] = slice(starts[lk] + 1, len(names))
        self.names = names
        self.index = {k: j for j, k in enumerate(names)}
        #: per knotted link: its spring type, its knot-dependent columns and the (row block,
        #: sign) of every DOF it acts on
        self._clip = []
        Ab = np.zeros((D * n, len(names) + 1), order='F')
        for lk in self.links:
            self._link_columns(Ab, lk, springs[lk], starts[lk])
        for b, i in enumerate(self.dofs):
            Ab[b * n:(b + 1) * n, b] = prob.acc[:, i]
        if rhs is None:
            Ab[:, -1] = prob.u[:, list(self.dofs)].T.reshape(-1)
        else:
            Ab[:, -1] = np.asarray(rhs, dtype=float).reshape(-1)
        self._template = Ab

    def _link_columns(self, Ab, lk, spring, start) -> int:
        """Write link ``lk``'s damper and knot-independent columns into the template ``Ab``
        (columns from ``start``); note its knot-dependent ones. Returns their number."""
        prob, n = self.prob, self.prob.n
        nt = len(spring.exact_terms())
        rows = []
        for b, i in enumerate(self.dofs):
            sign = prob.B[lk, i]
            if sign != 0:
                r = slice(b * n, (b + 1) * n)
                Ab[r, start] = sign * prob.ddelta[:, lk]
                rows.append((r, sign))
        kcols = spring.knot_columns if lk in self.knotted else ()
        if len(rows) == 1 and rows[0][1] == 1:
            # one equation with a plus sign: the columns go straight into the design (the
            # knot-dependent ones are filled in later)
            spring.exact_fixed_columns(prob.delta[:, lk], Ab[rows[0][0], start + 1:start + 1 + nt])
        else:
            cols = np.empty((n, nt), order='F')
            spring.exact_fixed_columns(prob.delta[:, lk], cols)
            for j in range(nt):
                if j not in kcols:
                    for r, sign in rows:
                        Ab[r, start + 1 + j] = sign * cols[:, j]
        if kcols:
            buf = np.empty((n, len(kcols)), order='F')
            self._clip.append((lk, [start + 1 + j for j in kcols], rows, spring, buf,
                               [buf[:, j] for j in range(len(kcols))], prob.delta[:, lk]))
        return len(kcols)

    def buffer(self) -> np.ndarray:
        """A copy of the design with its knot-independent columns, for :meth:`fit`."""
        return self._template.copy(order='F')

    def _fill(self, knots, Ab):
        for lk, cols, rows, spring, buf, bcols, delta in self._clip:
            kn = knots[lk]
            spring.exact_knot_columns(delta, kn if type(kn) is tuple else knot_tuple(kn), buf)
            for col, bc in zip(cols, bcols):
                for r, sign in rows:
                    np.multiply(bc, sign, out=Ab[r, col])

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
        beta, cov_unit, cond, rss = solve_scaled(Ab, self.names, 'exact-basis fit')
        resid = Ab[:, -1] - A @ beta
        return ExactFit(beta, list(self.names), self.index, float(resid @ resid),
                        resid.reshape(len(self.dofs), prob.n), A, cov_unit, cond, self.dofs,
                        self.links, self.slices)


def exact_fit(prob: Problem, knots: dict) -> ExactFit:
    """Fit masses, dampers and stiffnesses for the knots ``{link index: xs or None}`` (m)."""
    design = ExactDesign(prob, [lk for lk, xs in knots.items() if xs is not None])
    return design.fit(knots, into=design._template)


def link_theta(fit, lk: int) -> list:
    """The exact-basis unknowns of link ``lk`` in an :class:`ExactFit` (floats)."""
    return fit.beta[fit.slices[lk]].tolist()


def link_force(prob: Problem, lk: int, fit, knots: dict) -> np.ndarray:
    """The force of link ``lk`` (spring and damper, N) of an :class:`ExactFit`."""
    link = prob.desc.links[lk]
    spring = link_spring(link, lk in knots)
    delta = prob.delta[:, lk]
    cols = np.empty((prob.n, len(spring.exact_terms())), order='F')
    spring.exact_fixed_columns(delta, cols)
    if lk in knots:
        kc = np.empty((prob.n, len(spring.knot_columns)), order='F')
        spring.exact_knot_columns(delta, knot_tuple(knots[lk]), kc)
        for j, col in enumerate(spring.knot_columns):
            cols[:, col] = kc[:, j]
    force = fit.value(f'{link.name}.c') * prob.ddelta[:, lk]
    for j, theta in enumerate(link_theta(fit, lk)):
        force = force + theta * cols[:, j]
    return force


def exact_parameters(prob: Problem, fit: ExactFit, knots: dict):
    """Physical parameters (``to_dict`` keys) of the DOFs and links of an :class:`ExactFit`."""
    desc = prob.desc
    dofs = fit.dofs or range(desc.n_dofs)
    out = {f'{desc.dofs[i]}.m': fit.value(f'{desc.dofs[i]}.m') for i in dofs}
    for lk in fit.links or range(len(desc.links)):
        link = desc.links[lk]
        knotted = knots.get(lk) is not None
        spring = link_spring(link, knotted)
        out[f'{link.name}.c'] = fit.value(f'{link.name}.c')
        values = spring.exact_values(link_theta(fit, lk),
                                     knot_tuple(knots[lk]) if knotted else ())
        out.update({f'{link.name}.{k}': v for k, v in values.items()})
    return out


def exact_mse(prob: Problem, fit: ExactFit) -> float:
    masses = [fit.value(f'{d}.m') for d in prob.desc.dofs]
    return mse_percent(prob, fit.resid, masses)[0]


def knot_jacobian(prob: Problem, fit, knots: dict, order: list) -> np.ndarray:
    """``(dA/dxs) beta`` for every knot of the knotted links ``order``: shape (rows, knots)
    (the spring types' :meth:`~pwl_identifier.method.springs.SpringType.knot_derivatives`, in the
    order of :class:`~pwl_identifier.method.exact.KnotVector`)."""
    desc, n = prob.desc, prob.n
    dofs = fit.dofs or tuple(range(desc.n_dofs))
    cols = [(lk, g) for lk in order
            for g in desc.links[lk].type.knot_derivatives(
                prob.delta[:, lk], prob.abs_delta[:, lk], knot_tuple(knots[lk]),
                link_theta(fit, lk))]
    G = np.empty((n, len(cols))) if prob.sdof else np.zeros((len(dofs) * n, len(cols)))
    for j, (lk, g) in enumerate(cols):
        for b, i in enumerate(dofs):
            sign = prob.B[lk, i]
            if sign != 0:
                np.multiply(g, sign, out=G[b * n:(b + 1) * n, j])
    return G


def long_run_covariance(H: np.ndarray, n_blocks: int, n_batches: int = 32) -> np.ndarray:
    """``sum_t sum_s h_t h_s^T`` over correlated rows, by batch means.

    ``H`` (n_blocks * n, p) are the score rows ``r_t J_t`` of ``n_blocks`` stacked equations
    (each a time series of ``n`` samples). Each block is cut into ``n_batches`` batches of
    consecutive samples; the sums of the scores over the batches are nearly independent when
    the residual's correlation is shorter than a batch, so ``S = sum_k g_k g_k^T``. For white
    residuals this is the usual ``sum_t h_t h_t^T`` on average.
    """
    N, p = H.shape
    n = N // n_blocks
    b = max(1, n // n_batches)
    nb = n // b
    Hb = H.reshape(n_blocks, n, p)
    g = np.add.reduce(Hb[:, :nb * b].reshape(n_blocks, nb, b, p), axis=2).reshape(-1, p)
    S = g.T @ g
    if nb * b < n:
        rest = np.add.reduce(Hb[:, nb * b:], axis=1)
        S += rest.T @ rest
    return S


def exact_std_errors(prob, fit, knots, order):
    """Standard errors of the exact estimate (``to_dict`` keys) and the condition number.

    The covariance is the sandwich ``C S C`` with ``C = (J^T J)^-1`` of the full Jacobian
    ``J = [A, (dA/dxs) beta]`` and ``S`` the batch-means long-run covariance of the scores
    (:func:`long_run_covariance`): it stays honest when the residual is not white (a model
    error, coloured noise). A floor from rounding is added in quadrature: a backward-stable
    least-squares solution is exact for data perturbed by ``eps`` (relative), so its error
    in the column-scaled unknowns ``s_j beta_j`` is up to ``eps cond ||s beta||`` (Golub and
    Van Loan, Sec. 5.3.7); per unknown ``eps cond ||s beta|| / s_j``. On noise-free data the
    residual is rounding and this floor is the honest standard error.
    """
    desc = prob.desc
    N, pA = fit.A.shape
    kv = KnotVector(desc, order)
    p = pA + len(kv)
    # [J_f, 0] with J_f = [A, (dA/dxs) beta]; a zero right-hand side (only the covariance).
    Jb = np.empty((N, p + 1), order='F')
    Jb[:, :pA] = fit.A
    if order:
        Jb[:, pA:p] = knot_jacobian(prob, fit, knots, order)
    Jb[:, p] = 0.0
    scale = np.sqrt(np.add.reduce(Jb[:, :p] * Jb[:, :p], axis=0))
    H = Jb[:, :p] * fit.resid.reshape(-1)[:, None]
    cond = math.nan
    try:
        _, cov_unit, cond, _ = solve_scaled(Jb, fit.names + [f'xs{j}' for j in range(len(kv))],
                                            'polish', overwrite=True)
        S = long_run_covariance(H, len(fit.dofs) or desc.n_dofs)
        cov = cov_unit @ S @ cov_unit * (N / max(N - p, 1))
        theta = np.concatenate([fit.beta, kv.flat(knots)])
        floor = np.finfo(float).eps * cond * float(np.linalg.norm(theta * scale)) / scale
        cov[np.diag_indices(p)] += floor * floor
    except IdentificationError:
        cov = np.full((p, p), np.nan)
    return _physical_std_errors(desc, fit, knots, order, cov), cond


def _physical_std_errors(desc, fit, knots, order, cov):
    """Standard errors (``to_dict`` keys) from the covariance ``cov`` of ``[theta, knots]``
    (the knots of the links ``order`` last), by the delta method of every spring type's
    :meth:`~pwl_identifier.method.springs.SpringType.exact_jacobian`."""
    def se(v):
        return float(math.sqrt(v)) if v >= 0 else math.nan

    knot_col: dict = {}
    for j, (lk, _) in enumerate(knot_variables(desc, order)):
        knot_col.setdefault(lk, []).append(fit.A.shape[1] + j)
    dofs = fit.dofs or tuple(range(desc.n_dofs))
    links = fit.links or tuple(range(len(desc.links)))
    out = {}
    for i in dofs:
        j = fit.index[f'{desc.dofs[i]}.m']
        out[f'{desc.dofs[i]}.m'] = se(cov[j, j])
    for lk in links:
        link = desc.links[lk]
        spring = link_spring(link, lk in knots)
        j = fit.index[f'{link.name}.c']
        out[f'{link.name}.c'] = se(cov[j, j])
        idx = [fit.index[f'{link.name}.{t}'] for t in spring.exact_terms()]
        kn = knot_tuple(knots[lk]) if lk in knots else ()
        if kn:
            idx.extend(knot_col[lk])
        for name, grad in spring.exact_jacobian(link_theta(fit, lk), kn).items():
            nz = [(i, g) for i, g in zip(idx, grad) if g != 0]
            v = sum(ga * gb * cov[ia, ib] for ia, ga in nz for ib, gb in nz)
            out[f'{link.name}.{name}'] = se(v)
    return out
