"""Identification of systems whose links are linear, symmetric, bilinear or asymmetric springs.

Step 1 (:func:`series_fit`): linear least squares on the equations of motion (Eq. 22) with
every ``bilinear`` or ``asymmetric`` link expanded in the full (odd and even) Legendre series
``P_1 .. P_p`` of ``eta = (delta - xc) / xh`` (:mod:`pwl_identifier.method.asymmetric`), a ``pwl``
link in the odd series of ``delta / xd`` (the paper's), and one constant column per DOF
equation that such a link touches (it takes the series' ``a_0``) or that has a constant force
``f0``. Step 2: the closed forms of :mod:`pwl_identifier.method.asymmetric` (and Eqs. 19-21).

The refinement on the exact basis is :func:`pwl_identifier.method.asymmetric_exact.exact_fit`
(its design: :mod:`pwl_identifier.method.asymmetric_basis`); both report a :class:`SpringFit`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pwl_identifier.method.asymmetric import (centre_scale, extract_asymmetric, extract_bilinear,
                                              legendre_full_basis)
from pwl_identifier.method.lsq import Problem, solve_scaled
from pwl_identifier.method.extraction import extract_pwl
from pwl_identifier.method.legendre import legendre_odd_basis

__all__ = ['SpringFit', 'series_fit', 'KNOT_COUNT']

#: Knots per spring type.
KNOT_COUNT = {'linear': 0, 'pwl': 1, 'bilinear': 1, 'asymmetric': 2}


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
    cols, names, blocks, const = _series_columns(prob, kinds, order, _f0_dofs(desc, f0))
    A = np.stack([c.reshape(-1) for c in cols], axis=1)
    Ab = np.asfortranarray(np.column_stack([A, prob.u.T.reshape(-1)]))
    beta, cov_unit, _, rss = solve_scaled(Ab, names, 'full-series fit')
    N, p = A.shape
    s2 = rss / max(N - p, 1)
    se = np.sqrt(np.maximum(np.diag(cov_unit) * s2, 0.0))
    params = {nm: float(b) for nm, b in zip(names, beta) if nm.endswith(('.m', '.c'))}
    status, knots = {}, {}
    for lk, link in enumerate(desc.links):
        sl, info = blocks[lk]
        out, status[link.name], knots[link.name] = _closed_form(kinds[link.name], beta[sl],
                                                                se[sl], info, z, rtol)
        params.update({f'{link.name}.{k}': float(v) for k, v in out.items()})
    for i in const:
        params[f'{desc.dofs[i]}.f0'] = float(beta[names.index(f'{desc.dofs[i]}.f0')])
    return SpringFit(params, {}, kinds, knots, float(rss), N, p, status)


def _series_columns(prob, kinds, order, f0):
    """The columns of Step 1, shape (n_dofs, n) each: masses, then per link its damper and its
    series, then the constant forces; ``(cols, names, blocks, const)`` with ``blocks[lk] =
    (slice of the link's series, its normalisation)`` and ``const`` the DOFs with a constant
    column (``f0`` and every DOF a bilinear or asymmetric link acts on), sorted."""
    desc = prob.desc
    n, D = prob.n, desc.n_dofs
    const = set(f0)
    cols, names, blocks = [], [], {}
    for i in range(D):
        c = np.zeros((D, n))
        c[i] = prob.acc[:, i]
        cols.append(c)
        names.append(f'{desc.dofs[i]}.m')
    for lk, link in enumerate(desc.links):
        kind = kinds[link.name]
        cols.append(_signed(prob, lk, prob.ddelta[:, lk]))
        names.append(f'{link.name}.c')
        basis, info = _series_basis(prob, lk, kind, order)
        if kind not in ('linear', 'pwl'):
            const.update(i for i in range(D) if prob.B[lk, i] != 0)
        start = len(names)
        for j in range(basis.shape[1]):
            cols.append(_signed(prob, lk, basis[:, j]))
            names.append(f'{link.name}.a{j}')
        blocks[lk] = (slice(start, len(names)), info)
    const = sorted(const)
    for i in const:
        c = np.zeros((D, n))
        c[i] = -1.0
        cols.append(c)
        names.append(f'{desc.dofs[i]}.f0')
    return cols, names, blocks, const


def _series_basis(prob, lk, kind, order):
    """Link ``lk``'s series columns (n, q) and their normalisation: ``delta`` (linear), the
    odd series of ``delta / xd`` (pwl; ``xd``), the full series of ``(delta - xc) / xh``
    (bilinear, asymmetric; ``(xc, xh)``)."""
    d = prob.delta[:, lk]
    if kind == 'linear':
        return d[:, None], None
    if kind == 'pwl':
        xd = float(prob.xd[lk])
        return legendre_odd_basis(d / xd, order), xd
    xc, xh = centre_scale(d)
    return legendre_full_basis((d - xc) / xh, order), (xc, xh)


def _closed_form(kind, a, sa, info, z, rtol):
    """Step 2 of one link from its series ``a`` (standard errors ``sa``): ``(parameters
    without the link prefix, status, {knot: status})``."""
    if kind == 'linear':
        return {'k': float(a[0])}, 'ok', {}
    if kind == 'pwl':
        ex = extract_pwl(a[0], a[1], a[2], info, se_a3=sa[1], z=z, rtol=rtol)
        out = ({'k1': ex.k1, 'k2': ex.k2, 'xs': ex.xs} if ex.ok else {'k': ex.k})
        return out, ex.status.value, {'knot': 'ok' if ex.ok else ex.status.value}
    if kind == 'bilinear':
        ex = extract_bilinear(a, *info, se_a2=sa[1], z=z, rtol=rtol)
    else:
        ex = extract_asymmetric(a, *info, se=sa, z=z, rtol=rtol)
    return ex.params, ex.status, ex.knots


def _signed(prob, lk, col):
    """A link's column on every DOF equation it acts on, shape (n_dofs, n)."""
    out = np.zeros((prob.desc.n_dofs, prob.n))
    for i in range(prob.desc.n_dofs):
        if prob.B[lk, i] != 0:
            out[i] = prob.B[lk, i] * col
    return out
