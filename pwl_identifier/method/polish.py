"""Polish of the closed-form knots by variable projection (a refinement beyond the paper).

For given knots the exact PWL model is linear in every other unknown
(:mod:`pwl_identifier.method.exact`), so the least-squares problem reduces to the knots alone:
minimise ``||(I - P(xs)) u||^2`` where ``P`` projects on the columns of the exact design matrix
(Golub and Pereyra's variable projection). Gauss-Newton with Kaufman's Jacobian
``J = -(I - P) (dA/dxs) beta`` and a step-halving safeguard, started at the two-step knots, takes
a few linear solves; no grid. ``d clip(delta, -xs, xs) / dxs = sign(delta) [|delta| > xs]``.

Standard errors: :func:`pwl_identifier.method.exact.exact_std_errors` (a sandwich on the full
Jacobian ``J_f = [A, (dA/dxs) beta]``, robust to correlated residuals, with a rounding floor).

The scheme of the closed form is respected: ``'joint'`` refines one least-squares problem over
all DOF equations; ``'sequential'`` refines the equations in the order of the paper's scheme
(the forced DOF first; each later equation with the link forces identified before it moved to
its right-hand side), so that every problem has a measured scale. On a chain the joint problem
trades the scale of the forced equation against the unforced ones, whose right-hand side is
zero: with noisy regressors it shrinks every estimate (5 % noise on the paper's 3-DOF case:
masses and stiffnesses about 12 % low, joint; within 3 %, sequential).
"""
from __future__ import annotations

import math

import numpy as np

from pwl_identifier.method.data import IdentificationError
from pwl_identifier.method.exact import (ExactDesign, KnotVector, exact_parameters,
                                         exact_std_errors, knot_jacobian, knot_tuple, link_force,
                                         link_spring, link_theta)
from pwl_identifier.method.extraction import LinkStatus
from pwl_identifier.method.knot_search import EquationGroup, knot_search
from pwl_identifier.method.lsq import (Problem, link_models, mse_from_ss, residual_ss,
                                       sequential_order)
from pwl_identifier.method.result import IdentificationResult, PolishResult

__all__ = ['polish_knots', 'knot_jacobian']


def _gauss_newton(prob: Problem, design: ExactDesign, knots: dict, max_iter: int, xtol: float):
    """Variable-projection Gauss-Newton on the knots of ``design.knotted`` from ``knots``.

    Returns ``(fit, knots, iterations, converged)``; ``fit`` holds its own design copy.
    """
    order = sorted(design.knotted)
    kv = KnotVector(prob.desc, order, prob.xd.tolist())
    knots = dict(knots)
    # Two design buffers take turns: the current fit's and the trials'.
    bufs = [design.buffer(), design.buffer()]
    scratch = design.buffer()
    cur = 0
    fit = design.fit(knots, into=bufs[cur])
    it, converged = 0, not order
    while order and it < max_iter:
        it += 1
        if fit.rss == 0:
            converged = True
            break
        step = _gauss_newton_step(fit, knot_jacobian(prob, fit, knots, order))
        if step is None:
            break
        x0 = kv.flat(knots)
        trial, trial_fit = _step_halving(design, kv, x0, step, fit, bufs[1 - cur], scratch, xtol)
        if trial_fit is None:
            converged = True   # no descent direction left: a (local) minimum
            break
        moved = kv.moved(kv.flat(trial), x0)
        knots.update(trial)
        fit, cur = trial_fit, 1 - cur
        if moved < xtol:
            converged = True
            break
    return fit, knots, it, converged


def _gauss_newton_step(fit, G):
    """The variable-projection Gauss-Newton step of the knots (None: no step)."""
    # (I - P) G = G - A (A^T A)^-1 A^T G, with (A^T A)^-1 from the fit's QR.
    PG = G - fit.A @ (fit.cov_unit @ (fit.A.T @ G))
    r = fit.resid.reshape(-1)
    # r = b - A beta; dr/dxs ~ -(I - P) G: the Gauss-Newton step solves (I - P) G step = r
    # in the least-squares sense (normal equations of the few knot unknowns).
    M, v = PG.T @ PG, PG.T @ r
    if M.shape == (1, 1):           # one knot: a scalar normal equation
        return None if M[0, 0] == 0 else v / M[0, 0]
    try:
        return np.linalg.solve(M, v)
    except np.linalg.LinAlgError:
        return None


def _step_halving(design, kv, x0, step, fit, buf, scratch, xtol):
    """``(knots, fit)`` of the first halving of ``step`` from ``x0`` that fits no worse;
    ``(None, None)`` once the move is below ``xtol * xd`` (the knot is converged)."""
    for _ in range(50):
        x = kv.clipped([a + s for a, s in zip(x0, step.tolist())])
        if kv.moved(x, x0) < xtol:
            break
        trial = kv.unflat(x)
        # the trial's residual first (one QR); the full fit only for an accepted step
        np.copyto(scratch, design._template)
        if design.rss(trial, scratch) <= fit.rss:
            try:
                trial_fit = design.fit(trial, into=buf)
            except IdentificationError:     # a knot beyond (nearly) every sample
                trial_fit = None
            if trial_fit is not None and trial_fit.rss <= fit.rss:
                return trial, trial_fit
        step = step / 2
    return None, None


def _support(prob: Problem, lk: int, xs: float) -> tuple[int, int]:
    """Samples beyond and inside the knot ``xs`` of link ``lk``."""
    return prob.desc.links[lk].type.knot_support(prob.delta[:, lk], prob.abs_delta[:, lk],
                                                 knot_tuple(xs))


def _knot_significant(fit, lk: int, spring, rtol: float, z: float):
    """Does a link's knot explain the data beyond a linear spring? ``(bool, t)``.

    Wald test of the spring type's knot change (:meth:`~pwl_identifier.method.springs.SpringType.
    knot_change`; PWL: ``dk = k1 - k2 = 0``, no kink: a linear spring) from the fit's
    covariance, ``|dk| > z se(dk)``; and ``|dk| > rtol scale`` (PWL: ``max(|k1|, |k2|)``;
    noise-free linear data, where ``dk`` and its standard error are both rounding noise).
    """
    jt, scale = spring.knot_change(link_theta(fit, lk))
    j = fit.slices[lk].start + jt
    N, p = fit.A.shape
    s2 = fit.rss / max(N - p - 1, 1)
    dk = float(fit.beta[j])
    se = math.sqrt(max(float(fit.cov_unit[j, j]) * s2, 0.0))
    t = abs(dk) / se if se > 0 else math.inf
    return bool(t > z and abs(dk) > rtol * scale), t


def polish_knots(prob: Problem, start: IdentificationResult, max_iter: int = 50,
                 xtol: float = 1e-15, *, min_beyond: float = 0.01, search: bool = True,
                 rtol: float = 1e-6, z: float = 4.0, hint: dict | None = None) -> PolishResult:
    """The exact-basis estimate: knots refined by variable projection on the exact PWL basis.

    Seeds are the two-step knots. A PWL link whose knot the closed form does not identify is
    seeded by a one-dimensional knot search (:mod:`~pwl_identifier.method.knot_search`); so are
    all links when the refined exact model fits worse than the Legendre series (a wrong basin:
    the closed form was biased). The result with the smaller residual wins. Every refined knot
    then passes the excitation rule of the closed form (at least ``max(3, min_beyond * n)``
    samples beyond it and inside it) and a significance test against a linear spring
    (``k1 - k2`` more than ``z`` standard errors, and more than ``rtol`` of the stiffness, from
    zero: see :func:`_knot_significant`); a knot that fails is dropped (the link reports ``k``) and
    the others are refined again. The scheme of ``start`` is respected (module docstring).

    Parameters
    ----------
    prob : Problem
        The window's data.
    start : IdentificationResult
        Two-step result; its knots are the starting point, its scheme the scheme.
    max_iter : int
        Gauss-Newton iterations at most (per problem).
    xtol : float
        Stop when every knot moves by less than ``xtol * xd`` (m); the linear unknowns are
        far more sensitive to the knot than the knot is to the data (noise-free: a knot off
        by 1e-12 xd moves k1, k2 by up to 1e-9), hence the default near the rounding.
    min_beyond : float
        Fraction of the samples that must lie beyond (and inside) every knot.
    search : bool
        Seed by the knot search where the closed form gives up (default True).
    hint : dict, optional
        ``{link: xs}``, e.g. the previous window's refined knots: tried before the knot
        search when the refinement from the closed form fits worse than the series (a stream
        near steady state: consecutive windows have the same knots). Only a start: the
        result is whichever fits best, checked as every other.

    Returns
    -------
    PolishResult
    """
    desc = prob.desc
    if any(getattr(link.type, 'needs_delta', False) for link in desc.links):
        # bilinear / asymmetric links: knots of any sign, two per link (issue 13)
        from pwl_identifier.method.asymmetric_exact import polish_result
        return polish_result(prob, start, min_beyond=min_beyond, z=z, rtol=rtol)
    closed, quiet = _closed_form_seeds(start)
    opts = dict(max_iter=max_iter, xtol=xtol, min_beyond=min_beyond, search=search,
                rtol=rtol, z=z, quiet=quiet, hints=_hints(prob, hint))
    refine = _refine_joint if start.scheme != 'sequential' or desc.n_dofs == 1 \
        else _refine_sequential
    return _polish_result(prob, *refine(prob, start, closed, opts))


def _refine_joint(prob, start, closed, opts):
    """:func:`_refine_group` on all DOF equations at once; ``(parts, knots, dropped, seeded,
    iterations, converged)`` as :func:`_refine_sequential`."""
    desc = prob.desc
    group = EquationGroup(range(desc.n_dofs), range(len(desc.links)))
    fit, kn, dr, sd, its, converged = _refine_group(prob, group, closed, start.mse_percent,
                                                    **opts)
    return [(group, fit, kn)], dict(kn), dict(dr), dict(sd), its, converged


def _polish_result(prob, parts, knots, dropped, seeded, its, converged) -> PolishResult:
    """The :class:`PolishResult` of the refined ``parts`` (``[(group, fit, knots), ...]``):
    the estimates, Eq. (26) of the exact model, and per knot its seed and support."""
    desc = prob.desc
    params, std, cond = _estimates(prob, parts, knots)
    masses = [params[f'{d}.m'] for d in desc.dofs]
    ss = residual_ss(prob, masses, link_models(desc, params))
    mse, _ = mse_from_ss(prob, ss, masses, by_dof=False)
    n_unknowns = sum(g.A.shape[1] + sum(len(knot_tuple(x)) for x in k.values())
                     for _, g, k in parts)
    names = [link.name for link in desc.links]
    return PolishResult(params, std, its, converged, mse,
                        seeds={names[lk]: seeded.get(lk, 'closed_form') for lk in sorted(knots)},
                        dropped={names[lk]: why for lk, why in dropped.items()},
                        support={names[lk]: _support(prob, lk, knots[lk])
                                 for lk in sorted(knots)},
                        rss=float(sum(ss)), n_equations=desc.n_dofs * prob.n,
                        n_unknowns=n_unknowns, fit=parts[0][1] if len(parts) == 1 else None,
                        knots=dict(knots), condition_number=cond)


def _closed_form_seeds(start):
    """The closed form's knots ``{link index: knots}`` and the links whose series shows no
    nonlinearity (``a3`` insignificant)."""
    closed, quiet = {}, set()
    for lk, link in enumerate(start.description.links):
        est = start.links[link.name]
        seed = link.type.closed_form_knots(est)
        if seed is not None:
            closed[lk] = seed[0] if len(seed) == 1 else seed
        elif est.status is LinkStatus.A3_INSIGNIFICANT:
            quiet.add(lk)
    return closed, quiet


def _hints(prob, hint) -> dict:
    """``{link index: knots}`` of the hints (``{link name: knots}``) inside the window."""
    hints = {}
    for lk, link in enumerate(prob.desc.links):
        x = (hint or {}).get(link.name)
        if not link.type.n_knots or x is None:
            continue
        kt = knot_tuple(x)
        if len(kt) == link.type.n_knots and all(0 < v < prob.xd[lk] for v in kt):
            hints[lk] = float(kt[0]) if len(kt) == 1 else tuple(float(v) for v in kt)
    return hints


def _estimates(prob, parts, knots):
    """Parameters and standard errors (``to_dict`` order) of the refined ``parts``, and the
    largest condition number."""
    params, std, conds = {}, {}, []
    for group, gfit, kn in parts:
        params.update(exact_parameters(prob, gfit, kn))
        se, cond = exact_std_errors(prob, gfit, kn, sorted(kn))
        std.update(se)
        conds.append(cond)
    # order of to_dict(): masses, then per link
    keys = [f'{d}.m' for d in prob.desc.dofs]
    for lk, link in enumerate(prob.desc.links):
        keys += link_spring(link, lk in knots).names(link.name)
    return ({k: params[k] for k in keys}, {k: std[k] for k in keys},
            max(conds) if conds else math.nan)


def _refine_sequential(prob, start, closed, opts):
    """:func:`_refine_group` on the equations in the order of the sequential scheme, each
    with the link forces refined before it moved to its right-hand side; ``(parts, knots,
    dropped, seeded, iterations, converged)``."""
    desc = prob.desc
    parts, knots, dropped, seeded = [], {}, {}, {}
    its, converged = 0, True
    known = {}
    for i, unknown in sequential_order(desc):
        rhs = prob.u[:, i].copy()
        for lk, f in known.items():
            if prob.B[lk, i] != 0:
                rhs -= prob.B[lk, i] * f
        group = EquationGroup([i], unknown, rhs[None, :])
        series = (start.mse_by_dof or {}).get(desc.dofs[i], math.inf)
        fit, kn, dr, sd, it, conv = _refine_group(
            prob, group, {lk: x for lk, x in closed.items() if lk in unknown}, series, **opts)
        parts.append((group, fit, kn))
        knots.update(kn)
        dropped.update(dr)
        seeded.update(sd)
        its += it
        converged = converged and conv
        for lk in unknown:
            known[lk] = link_force(prob, lk, fit, kn)
    return parts, knots, dropped, seeded, its, converged


def _refine_group(prob, group, seeds, series_mse, *, max_iter, xtol, min_beyond, search,
                  rtol, z, quiet=(), hints=None):
    """Seed, refine, check one group's knots; ``(fit, knots, dropped, seeded, iterations,
    converged)`` (``dropped``: {link index: why})."""
    pwl = [lk for lk in group.links if prob.desc.links[lk].type.n_knots]
    seeds, seeded = _seed(prob, group, seeds, pwl if search else [], quiet)
    min_n = max(3, min_beyond * prob.n)
    r = _Refinement(prob, group, max_iter, xtol)
    r.first(seeds, seeded, min_n)
    hinted = {lk: x for lk, x in (hints or {}).items() if lk in pwl}
    if hinted and group.mse(prob, r.fit) > series_mse:
        r.try_hint(hinted)      # worse than the series: first the previous window's knots
    if search and pwl and group.mse(prob, r.fit) > series_mse:
        # worse than the series: a wrong basin; search every knot again
        for st in _search_starts(prob, group, r.knots, pwl):
            r.try_start(st, lambda kn: {lk: 'knot_search' for lk in kn})
    dropped = r.drop_bad_knots(min_n, rtol, z)
    return r.fit, r.knots, dropped, r.seeded, r.its, r.converged


class _Refinement:
    """The best Gauss-Newton refinement of one group's knots so far (:func:`_refine_group`):
    ``fit``, ``knots``, ``seeded`` (where each knot's start came from), ``its``, ``converged``."""

    def __init__(self, prob, group, max_iter, xtol):
        self.prob, self.group, self.max_iter, self.xtol = prob, group, max_iter, xtol
        self.its = 0

    def run(self, start):
        """Refine from ``start``: ``(fit, knots, converged)``; the iterations are counted."""
        fit, knots, it, conv = _gauss_newton(self.prob, self.group.design(self.prob, start),
                                             start, self.max_iter, self.xtol)
        self.its += it
        return fit, knots, conv

    def start(self, seeds, seeded):
        self.fit, self.knots, self.converged = self.run(seeds)
        self.seeded = seeded

    def first(self, seeds, seeded, min_n):
        """The first refinement, from ``seeds``."""
        try:
            self.start(seeds, seeded)
        except IdentificationError:
            # a seed the data barely support makes the design rank deficient: start without
            # the seeds that fail the excitation rule
            seeds = {lk: x for lk, x in seeds.items()
                     if min(_support(self.prob, lk, x)) >= min_n}
            self.start(seeds, {lk: v for lk, v in seeded.items() if lk in seeds})

    def drop_bad_knots(self, min_n, rtol, z) -> dict:
        """Drop, one at a time, every knot that fails the excitation rule or the significance
        test, refining the others again; ``{link index: why}``."""
        dropped = {}
        while self.knots:
            bad = _bad_knot(self.prob, self.fit, self.knots, min_n, rtol, z)
            if bad is None:
                break
            lk, why = bad
            dropped[lk] = why
            self.knots.pop(lk)
            self.seeded.pop(lk, None)
            fit, knots, conv = self.run(self.knots)
            self.fit, self.knots, self.converged = fit, knots, self.converged and conv
        return dropped

    def try_hint(self, hinted):
        """Try the refined knots with the ``hinted`` ones in their place."""
        old = self.seeded
        self.try_start({**self.knots, **hinted},
                       lambda kn: {lk: 'previous_window' if lk in hinted else old.get(lk)
                                   for lk in kn})

    def try_start(self, start, seeded):
        """Refine from ``start`` and keep the result if it fits better (``seeded(knots)``
        then says where the starts came from)."""
        try:
            fit, knots, conv = self.run(start)
        except IdentificationError:
            return
        if fit.rss < self.fit.rss:
            self.fit, self.knots, self.converged = fit, knots, conv
            self.seeded = seeded(knots)


def _seed(prob, group, seeds, links, quiet):
    """The starting knots: ``seeds`` (the closed form's), and a knot search for every link of
    ``links`` without one; ``(seeds, seeded)``."""
    seeds = dict(seeds)
    seeded = {lk: 'closed_form' for lk in seeds}
    for lk in links:
        # (a link whose series shows no nonlinearity starts linear; the search in
        # _refine_group still runs if the exact model then fits worse than the series)
        if lk not in seeds and lk not in quiet:
            found = knot_search(prob, seeds, lk, n_best=1, group=group)
            if found:
                seeds[lk], seeded[lk] = found[0], 'knot_search'
    return seeds, seeded


def _search_starts(prob, group, knots, links) -> list:
    """Starts for a second try (coordinate search, one sweep from the refined knots; the best
    few minima of the last link's profile each start a refinement)."""
    alt = dict(knots)
    starts = []
    for lk in links:
        found = knot_search(prob, alt, lk, group=group)
        if found:
            alt[lk] = found[0]
            starts = [{**alt, lk: xs} for xs in found]
    return starts


def _bad_knot(prob, fit, knots, min_n, rtol, z):
    """The first knot that fails the excitation rule or the significance test, ``(link
    index, why)``, or None."""
    for lk in sorted(knots):
        beyond, inside = _support(prob, lk, knots[lk])
        if beyond < min_n:
            return lk, f'knot not excited: {beyond} sample(s) beyond the refined knot'
        if inside < min_n:
            return lk, f'knot not identified: {inside} sample(s) inside the refined knot'
        sig, t = _knot_significant(fit, lk, prob.desc.links[lk].type, rtol, z)
        if not sig:
            return lk, f'knot not significant: k1 - k2 is {t:.3g} standard errors from zero'
    return None
