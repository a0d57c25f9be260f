"""Step 1: direct parameter estimation (DPE) with Legendre-expanded PWL springs (Sec. 4.1).

For every DOF ``i`` (Eqs. 22 and 24, with the sign convention of
:mod:`pwl_identifier.method.system`)

    m_i a_i + sum_l B[l, i] (c_l d(delta_l)/dt + sum_{k odd <= p} a_{l,k} P_k(delta_l / xd_l))
        = u_i

where ``delta = B x`` are the links' relative displacements and ``xd_l = max |delta_l|`` over the
window (Eq. 3), so that ``|eta| <= 1``. A linear link has the single term ``k_l delta_l``. The
unknowns — masses, damping coefficients and Legendre coefficients — enter linearly and are found
by least squares. Two schemes:

``'joint'``
    All DOF equations stacked into one least-squares problem (scale fixed by the measured
    forces).
``'sequential'``
    The paper's scheme for a chain forced at one end: solve the equation of a DOF whose force
    terms are partly known (the forced DOF first), substitute the identified link forces into
    the equations of its neighbours, and so on. Each equation is solved once, for its DOF's
    mass and the links not yet identified.

The least squares is solved by a Householder QR of the augmented design matrix ``[A, u]``
(:func:`solve_scaled`); the reported condition number is that of the design matrix with its
columns scaled to unit norm. Standard errors come from the least-squares covariance
``s^2 (A^T A)^-1``, ``s^2 = RSS / (N - n_unknowns)`` (for the sequential scheme, per equation,
without the uncertainty propagated from earlier steps).

What :func:`identify` gives besides Steps 1 and 2:

Estimators
    ``'two_step'`` is the paper's closed form; ``'exact'`` the exact-basis estimate
    (:func:`pwl_identifier.method.polish.polish_knots`: variable projection on the exact PWL
    basis, seeded by the closed form or, where it gives up, a knot search; ``knot_hint``, e.g.
    a stream's previous window's knots, are extra starts), the default of the node and the
    tools. The two-step numbers are always kept (``result.to_dict()``).
Order check
    ``order_check`` identifies again with order ``p + 2`` and reports, per parameter, the
    relative change (``result.order_sensitivity``). The least-squares standard errors assume
    white residuals; the truncation error of the series is neither white nor small where the
    window is nearly steady state (displacement and acceleration nearly collinear), and then
    the two-step parameters can be biased far beyond their standard errors. The change from
    ``p`` to ``p + 2`` tracks that bias (about the size of the actual error on the paper's
    cases).
Noisy windows
    ``noise='auto'`` estimates every channel's noise level from the data and, when the data
    are noisy (above 0.5 % of a channel's RMS), replaces the best estimate
    (``result.parameters()``) by the noise-aware one of :mod:`pwl_identifier.method.denoise`
    (fused kinematic channels, instrumental-variable fit on the exact basis, standard errors
    that include the regressor noise, knots tested at the noise level). It needs the sample
    times (``data.t``) or ``sample_rate_hz``; without either, ``'auto'`` does nothing.
Verdict
    ``verdict`` judges the estimate (:func:`pwl_identifier.method.adequacy.assess`: per
    parameter ok / warn / not identified with a reason). Off by default in :func:`identify`
    (it costs about one more fit); the node and the tools always ask for it.
"""
from __future__ import annotations

import math
import time
from functools import lru_cache

import numpy as np

from pwl_identifier.contract import ESTIMATORS, NOISE_MODES, SCHEMES
from pwl_identifier.method.adequacy import assess
from pwl_identifier.method.data import IdentificationError, SampleData
from pwl_identifier.method.extraction import (  # noqa: F401 (tests)
    extraction_std_errors as _extraction_std_errors)
from pwl_identifier.method.denoise import is_noisy, noise_aware_estimate, window_noise
from pwl_identifier.method.legendre import _check_order
from pwl_identifier.method.lsq import (Problem, mse_from_ss, residual_ss, sequential_order,
                                       solve_scaled)
from pwl_identifier.method.polish import polish_knots
from pwl_identifier.method.result import IdentificationResult, LinkEstimate
from pwl_identifier.method.springs import resolve
from pwl_identifier.method.system import SystemDescription

__all__ = ['identify', 'order_sensitivity', 'SCHEMES', 'ESTIMATORS', 'Problem', 'solve_scaled']


class _Columns:
    """Column layout of a DPE design for the masses of ``dofs`` and the unknowns of the links
    ``unknown`` (indices into ``dof_names`` and ``links``)."""

    def __init__(self, dof_names, links, order: int, dofs, unknown):
        self.names = []
        self.slices = {}
        for i in dofs:
            self.slices[('m', i)] = len(self.names)
            self.names.append(f'{dof_names[i]}.m')
        for lk in unknown:
            link = links[lk]
            start = len(self.names)
            self.names.append(f'{link.name}.c')
            self.names.extend(f'{link.name}.{t}' for t in link.type.dpe_terms(order))
            self.slices[('l', lk)] = slice(start, len(self.names))


@lru_cache(maxsize=256)
def _columns(dof_names: tuple, links: tuple, order: int, dofs: tuple, unknown: tuple):
    """Cached :class:`_Columns` (shared: read only)."""
    return _Columns(dof_names, links, order, dofs, unknown)


def _link_block(prob: Problem, lk: int, order: int, out=None) -> np.ndarray:
    """Regressors of link ``l`` (n, ncol): ``[d(delta)/dt, <its spring type's Step-1
    columns>]`` (PWL: ``P_1(eta), P_3(eta), ...``; linear: ``delta``); written into ``out``
    when given."""
    spring = prob.desc.links[lk].type
    ncol = 1 + len(spring.dpe_terms(order))
    block = np.empty((prob.n, ncol), order='F') if out is None else out
    spring.dpe_columns(prob.delta[:, lk], prob.xd[lk], order, block[:, 1:])
    block[:, 0] = prob.ddelta[:, lk]
    return block


def _design(prob: Problem, order: int, dofs, links, blocks, rhs):
    """Augmented design ``[A, b]`` over the equations of ``dofs``, for the masses of ``dofs``
    and the unknowns of ``links``; ``rhs`` (len(dofs) * n,) is the right-hand side.

    ``blocks[l]`` is the regressor block of link ``l`` (:func:`_link_block`); a ``None`` entry
    is computed here and stored back (straight into ``[A, b]`` where the block is one
    contiguous run of columns).
    """
    desc = prob.desc
    cols = _columns(desc.dofs, desc.links, order, tuple(dofs), tuple(links))
    n, p = prob.n, len(cols.names)
    if len(dofs) == 1 and len(links) == 1 and prob.B[links[0], dofs[0]] == 1:
        # The common SDOF case: [a, block, b] side by side, no zero fill.
        lk = links[0]
        Ab = np.empty((n, p + 1), order='F')
        Ab[:, 0] = prob.acc[:, dofs[0]]
        if blocks[lk] is None:
            blocks[lk] = _link_block(prob, lk, order, out=Ab[:, 1:p])
        else:
            Ab[:, 1:p] = blocks[lk]
    else:
        for lk in links:
            if blocks[lk] is None:
                blocks[lk] = _link_block(prob, lk, order)
        Ab = np.zeros((n * len(dofs), p + 1), order='F')
        for r, i in enumerate(dofs):
            rows = slice(r * n, (r + 1) * n)
            Ab[rows, cols.slices[('m', i)]] = prob.acc[:, i]
            for lk in links:
                sign = prob.B[lk, i]
                if sign != 0:
                    Ab[rows, cols.slices[('l', lk)]] = sign * blocks[lk]
    Ab[:, p] = rhs
    return Ab, cols


def _fit(prob, order, dofs, links, blocks, rhs, est, what='window', keep_blocks=False):
    """Solve one least-squares problem; store estimates in ``est``.

    Returns
    -------
    cond : float
        Condition number of the scaled design matrix.
    ss : list of float
        Residual sum of squares of the equations of every DOF in ``dofs``, N^2 (for a
        single DOF, that of the QR factorisation: no pass over the residuals).
    """
    Ab, cols = _design(prob, order, dofs, links, blocks, rhs)
    single = len(dofs) == 1
    # A single DOF's equation needs neither the residuals nor, once solved, the design matrix
    # (unless ``keep_blocks``: the blocks are views into it).
    beta, cov_unit, cond, rss = solve_scaled(Ab, cols.names, what,
                                             overwrite=single and not keep_blocks)
    if single:
        ss = [rss]
    else:
        resid = (Ab[:, -1] - Ab[:, :-1] @ beta).reshape(len(dofs), prob.n)
        ss = np.einsum('ij,ij->i', resid, resid).tolist()
    s2 = rss / max(Ab.shape[0] - Ab.shape[1] + 1, 1)
    for i in dofs:
        j = cols.slices[('m', i)]
        est.mass[i], est.mass_var[i] = float(beta[j]), float(cov_unit[j, j]) * s2
    for lk in links:
        sl = cols.slices[('l', lk)]
        est.link[lk] = beta[sl]
        est.link_cov[lk] = cov_unit[sl, sl] * s2
    return cond, ss


def _solve_joint(prob, order):
    D, L = prob.desc.n_dofs, len(prob.desc.links)
    est = _Estimates(D, L)
    rhs = prob.u[:, 0] if D == 1 else prob.u.T.reshape(-1)
    cond, ss = _fit(prob, order, range(D), range(L), [None] * L, rhs, est)
    return est, cond, ss


def _solve_sequential(prob, order):
    desc = prob.desc
    D, L = desc.n_dofs, len(desc.links)
    est = _Estimates(D, L)
    blocks = [None] * L
    ss = [0.0] * D
    conds = []
    known_force = {}
    for i, unknown in sequential_order(desc):
        rhs = prob.u[:, i].copy()
        for lk, f in known_force.items():
            if prob.B[lk, i] != 0:
                rhs -= prob.B[lk, i] * f
        cond, (ss[i],) = _fit(prob, order, [i], unknown, blocks, rhs, est,
                              f'equation of {desc.dofs[i]!r}', keep_blocks=True)
        conds.append(cond)
        for lk in unknown:
            # The identified link force, N (a row-major block: the summation order of the
            # matrix-vector product, and so the rounding, is that of a standalone block).
            known_force[lk] = np.ascontiguousarray(blocks[lk]) @ est.link[lk]
    return est, max(conds), ss


class _Estimates:
    """Step-1 estimates: masses and their variances (lists), and per link its unknowns and
    their covariance (arrays)."""

    def __init__(self, D, L):
        self.mass = [0.0] * D
        self.mass_var = [0.0] * D
        self.link = [None] * L
        self.link_cov = [None] * L


def identify(data: SampleData, desc: SystemDescription, order: int = 9, scheme: str = 'joint',
             polish: bool = False, *, estimator: str | None = None, order_check: bool = False,
             xd=None, z: float = 3.0, rtol: float = 1e-6, min_beyond: float = 0.01,
             noise: str = 'auto', sample_rate_hz: float | None = None, verdict: bool = False,
             knot_hint: dict | None = None):
    """Identify masses, dampers and springs of ``desc`` from one window (module docstring).

    Parameters
    ----------
    data : SampleData
        Accelerations, velocities, displacements per DOF and the forces at the forced DOFs.
    desc : SystemDescription
    order : int
        Highest odd Legendre order ``p`` of every PWL link (the paper uses 9).
    scheme : {'joint', 'sequential'}
        How the DOF equations are solved (module docstring).
    polish : bool
        Shorthand for ``estimator='exact'`` (kept for older callers).
    estimator : {'two_step', 'exact'}, optional
        Which estimate ``result.parameters()`` gives: the paper's closed form (the default
        here) or the exact-basis estimate (the node's and the tools'; module docstring).
    order_check : bool
        Also identify with order ``p + 2``: ``result.order_sensitivity`` (module docstring).
    xd : float or dict, optional
        Normalising displacement per link, m; default ``max |delta|`` of the window.
    z, rtol : float
        Significance tests of ``a3`` (see :func:`pwl_identifier.extract_pwl`).
    min_beyond : float
        A knot is excited if this fraction of the samples (at least 3) lie beyond it.
    noise : {'auto', 'off'}
        ``'auto'``: the noise-aware estimate of noisy data (module docstring; the levels in
        ``result.extra['noise']``). ``'off'``: the plain estimate.
    sample_rate_hz : float, optional
        Sample rate for the noise estimate, Hz (default: from ``data.t``).
    knot_hint : dict, optional
        ``{link: xs}``, m: extra starting knots of the exact-basis estimate (module docstring).
    verdict : bool
        Also judge the estimate: ``result.verdict`` (module docstring).

    Returns
    -------
    IdentificationResult

    Raises
    ------
    IdentificationError
        Bad input (NaN/Inf, mismatched lengths, too few samples, zero excitation) or a
        rank deficient design matrix; the message names the channel or the problem.
    """
    t0 = time.perf_counter()
    order, estimator = _checked_arguments(data, order, scheme, noise, estimator, polish)
    prob = Problem(data, desc, xd)
    result = _best_estimate(prob, data, noise, sample_rate_hz, order=order, scheme=scheme, z=z,
                            rtol=rtol, min_beyond=min_beyond, order_check=order_check, xd=xd,
                            estimator=estimator, knot_hint=knot_hint)
    if verdict:
        result.verdict = assess(prob, result, result.estimator)
    result.fit_time = time.perf_counter() - t0
    return result


def _best_estimate(prob, data, noise, sample_rate_hz, *, order, scheme, z, rtol, min_beyond,
                   order_check, xd, estimator, knot_hint):
    """The estimate of the window: noise-aware when ``noise='auto'`` finds the data noisy,
    else the plain one (with the noise levels, when measured, in ``extra['noise']``)."""
    levels = window_noise(prob, data, sample_rate_hz) if noise == 'auto' else None
    if levels is not None and is_noisy(levels):
        return _noisy_estimate(prob, data, levels, order=order, scheme=scheme, z=z, rtol=rtol,
                               order_check=order_check, xd=xd)
    return _estimate(prob, order, scheme, z, rtol, min_beyond, order_check, estimator,
                     knot_hint, levels)


def _noisy_estimate(prob, data, levels, **kw):
    """The noise-aware estimate of a noisy window (:mod:`pwl_identifier.method.denoise`)."""
    result = noise_aware_estimate(prob, data, prob.desc, levels, identify=identify,
                                  noise='off', **kw)
    # the IV fit on the exact basis is the exact-basis estimate of noisy data, and
    # the best estimate there whichever estimator was asked for (issue 9)
    result.estimator = 'exact'
    pol = result.polish
    if pol is not None and not pol.knots:
        pol.knots = _knots_of(prob.desc, pol.parameters)
    return result


def _checked_arguments(data, order, scheme, noise, estimator, polish):
    """The checked ``(order, estimator)``; :class:`IdentificationError` naming a bad one."""
    try:
        order = _check_order(order)
    except (TypeError, ValueError) as exc:
        raise IdentificationError(str(exc)) from None
    if scheme not in SCHEMES:
        raise IdentificationError(f'scheme must be one of {SCHEMES}, got {scheme!r}')
    if noise not in NOISE_MODES:
        raise IdentificationError(f"noise must be 'auto' or 'off', got {noise!r}")
    if estimator is None:
        estimator = 'exact' if polish else 'two_step'
    if estimator not in ESTIMATORS:
        raise IdentificationError(f'estimator must be one of {ESTIMATORS}, got {estimator!r}')
    if not isinstance(data, SampleData):
        raise IdentificationError(f'data must be a SampleData, got {type(data).__name__}')
    return order, estimator


def _estimate(prob, order, scheme, z, rtol, min_beyond, order_check, estimator, knot_hint,
              levels=None):
    """Steps 1 and 2, the order check and the exact-basis estimate of a plain window (with
    its noise ``levels``, when measured, in ``extra['noise']``)."""
    result = _two_step(prob, order, scheme, z, rtol, min_beyond)
    if order_check:
        result.order_sensitivity = order_sensitivity(
            result, _two_step(prob, order + 2, scheme, z, rtol, min_beyond))
    result.estimator = estimator
    if estimator == 'exact':
        try:
            result.polish = polish_knots(prob, result, min_beyond=min_beyond, hint=knot_hint)
        except IdentificationError as exc:
            # never worse than the closed form: report it, and the verdict says why
            result.extra['exact_error'] = str(exc)
    if levels is not None:
        result.extra['noise'] = dict(levels.to_dict(), applied=False)
    return result


def _knots_of(desc: SystemDescription, params: dict) -> dict:
    """``{link index: knots}`` (a float for one knot, else a tuple) of the links whose
    parameters ``params`` include their knots."""
    out = {}
    for lk, link in enumerate(desc.links):
        names = [f'{link.name}.{k}' for k in link.type.knots]
        if names and all(n in params for n in names):
            out[lk] = params[names[0]] if len(names) == 1 else tuple(params[n] for n in names)
    return out


def order_sensitivity(base, higher) -> dict:
    """Relative change of every parameter of ``base`` in ``higher`` (inf where it vanished).

    ``base`` and ``higher`` are :class:`IdentificationResult` of one window at orders ``p``
    and ``p + 2`` (what ``identify(..., order_check=True)`` stores as ``order_sensitivity``).
    """
    hp = higher.to_dict()
    out = {}
    for name, v in base.to_dict().items():
        w = hp.get(name)
        out[name] = math.inf if w is None else (abs(w - v) / abs(v) if v != 0 else abs(w - v))
    return out


def _two_step(prob: Problem, order: int, scheme: str, z: float, rtol: float,
              min_beyond: float) -> IdentificationResult:
    """Steps 1 and 2 on validated data."""
    desc = prob.desc
    solver = _solve_joint if scheme == 'joint' else _solve_sequential
    est, cond, ss = solver(prob, order)
    mass, mass_var = est.mass, est.mass_var
    mse_total, mse_by_dof = mse_from_ss(prob, ss, mass)

    links, models = {}, []
    xd = prob.xd.tolist()
    for lk, link in enumerate(desc.links):
        beta, cov = est.link[lk], est.link_cov[lk]
        b = beta.tolist()
        # sqrt(max(v, 0)) of every variance (NaN stays NaN)
        se = [math.sqrt(v) if v > 0 else (0.0 if v <= 0 else math.nan)
              for v in cov.diagonal().tolist()]
        # (a type whose series is centred on the window's motion also needs the signed delta)
        extra = {'delta': prob.delta[:, lk]} if getattr(link.type, 'needs_delta', False) else {}
        fields = link.type.step2(b[1:], se[1:], cov[1:, 1:], xd[lk], prob.abs_delta[:, lk],
                                 z=z, rtol=rtol, min_beyond=min_beyond, **extra)    # Step 2
        links[link.name] = est_l = LinkEstimate(name=link.name, spring=link.spring, c=b[0],
                                                c_se=se[0], xd=xd[lk], **fields)
        values = link.type.values(est_l)
        models.append((b[0], resolve(link.spring, values), values))
    mse_pwl, _ = mse_from_ss(prob, residual_ss(prob, est.mass, models), mass, by_dof=False)
    return IdentificationResult(
        description=desc, order=order, scheme=scheme, n_samples=prob.n,
        masses=dict(zip(desc.dofs, mass)),
        mass_std_errors={d: math.sqrt(max(v, 0.0)) for d, v in zip(desc.dofs, mass_var)},
        links=links, mse_percent=mse_total, mse_by_dof=mse_by_dof, mse_pwl_percent=mse_pwl,
        condition_number=cond)
