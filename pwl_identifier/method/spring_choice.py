"""Which spring type does a window support? Linear, symmetric, bilinear or asymmetric.

For a link, every candidate type is fitted on the exact basis
(:func:`pwl_identifier.method.asymmetric_exact.exact_fit`; the other links keep their described
types) and scored by the Bayesian information criterion of the Gaussian likelihood of the
equation residuals::

    BIC = N log(RSS_eff / N) + q log N,      RSS_eff = max(RSS, N s_floor^2)

over ``N`` equations with ``q`` unknowns (masses, dampers, stiffnesses, knots, constant
forces). A noisy window is compared twice: on the measured channels and on the fused ones
(:mod:`pwl_identifier.method.fusion`), whose residuals the smoother correlates, so that there ``N``
is the effective number of independent samples of the most general candidate's residuals
(:func:`effective_samples`); an extra knot only one of the two views supports is not
reported, and between ``pwl`` and ``bilinear`` (neither nests the other) the fused view
decides (:func:`_agree`). ``s_floor`` is the residual that rounding alone leaves (``1e-8``
of the RMS of the measured forces) or, where the caller gives one (``noise_rms``), the
residual that the measurement noise alone leaves; without the floor, noise-free windows would
reward the extra unknowns of a larger model for fitting rounding. The lowest BIC wins; a
tie goes to the simpler type. How strongly: ``delta_bic`` to the runner-up (Kass and
Raftery's scale: < 2 weak, 2-6 positive, 6-10 strong, > 10 very strong) and the BIC
weights ``exp(-BIC / 2)``, normalised (approximate posterior probabilities of the types
under equal priors). An F-test of the winner against the best smaller nested type is reported
too (``p_value``: the chance that the extra unknowns reduce the residual as much under the
smaller type; ``None`` when the winner nests no other type).

A constant force per DOF (``f0``) is in every candidate by default, so that a sensor offset
or a preload is not mistaken for a kind of spring. An ``asymmetric`` winner is reported with
its centre ``x0 = (xs_neg + xs_pos) / 2`` and half-gap: a symmetric clearance read by an
offset sensor is "asymmetric (offset x0 = ...)", with ``k2_neg`` and ``k2_pos`` equal within
their standard errors.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy import stats

from pwl_identifier.contract import NOISE_MODES
from pwl_identifier.method.asymmetric_exact import exact_fit
from pwl_identifier.method.asymmetric_fit import series_fit
from pwl_identifier.method.data import IdentificationError
from pwl_identifier.method.data import SampleData
from pwl_identifier.method.dpe import Problem
from pwl_identifier.method.noise import DIFF_ORDER, difference_noise

__all__ = ['CANDIDATES', 'SpringCandidate', 'SpringComparison', 'compare_springs', 'nests']

#: Candidate spring types, simplest first (the tie-break order).
CANDIDATES = ('linear', 'pwl', 'bilinear', 'asymmetric')
#: Types each type nests (a special case of it).
_NESTS = {'linear': (), 'pwl': ('linear',), 'bilinear': ('linear',),
          'asymmetric': ('linear', 'pwl', 'bilinear')}


def nests(kind: str, other: str) -> bool:
    """Whether spring type ``kind`` is ``other`` or has it as a special case (a symmetric
    ``pwl`` nests ``linear``: a window that supports ``linear`` does not contradict a ``pwl``
    description, it only does not reach the knot)."""
    return kind == other or other in _NESTS.get(kind, ())


#: Relative residual that rounding leaves in a noise-free window.
ROUNDING = 1e-8
#: No knot of a candidate closer than this many displacement-noise levels (the median of
#: sixth differences, :func:`pwl_identifier.method.noise.difference_noise`) to the extremes.
EDGE_NOISE = 3.0


@dataclass
class SpringCandidate:
    """One fitted candidate type: ``kind``, ``rss`` (N^2), ``n_unknowns``, ``bic``, ``weight``,
    ``params`` and ``std`` of the link (keys without the link prefix), ``status``."""

    kind: str
    rss: float
    n_unknowns: int
    bic: float
    weight: float
    params: dict
    std: dict
    status: str


@dataclass
class SpringComparison:
    """The model choice for one link.

    Attributes
    ----------
    link : str
    chosen : str
        The type the window supports best.
    delta_bic : float
        BIC of the runner-up minus the winner's (``inf`` with one candidate).
    strength : str
        ``'weak'``, ``'positive'``, ``'strong'`` or ``'very strong'`` (module docstring).
    p_value : float or None
        F-test of the winner against its best nested smaller type.
    candidates : list of SpringCandidate
        Best first.
    offset, half_gap : float or None
        Centre and half-gap of an asymmetric winner, m.
    symmetric_about_offset : bool or None
        ``k2_neg`` and ``k2_pos`` of an asymmetric winner within 3 standard errors.
    """

    link: str
    chosen: str
    delta_bic: float
    strength: str
    p_value: float | None
    candidates: list = field(default_factory=list)
    offset: float | None = None
    half_gap: float | None = None
    symmetric_about_offset: bool | None = None
    #: noisy window: the type the other view of the data (measured or fused channels) chose
    disagreement: str | None = None
    #: candidate types whose knots were all dropped (not excited or not significant), so
    #: that they reduced to the winner: no rival left, and the BIC weighs nothing
    reduced: tuple = ()

    @property
    def summary(self) -> str:
        what = self.chosen
        if self.offset is not None:
            what += f' (offset x0 = {self.offset:.6g} m, half-gap {self.half_gap:.6g} m'
            what += ', symmetric about x0)' if self.symmetric_about_offset else ')'
        if self.disagreement:
            return (f'{self.link}: {what}; weak (measured and fused channels disagree: '
                    f'{self.disagreement} on the other view)')
        if self.reduced and not math.isfinite(self.delta_bic):
            return (f'{self.link}: {what}; weak (no rival: the knots of '
                    f'{", ".join(self.reduced)} were not identified)')
        return (f'{self.link}: {what}; {self.strength} (delta BIC {self.delta_bic:.3g}'
                + (f', F-test p = {self.p_value:.3g}' if self.p_value is not None else '')
                + ')')

    def to_dict(self) -> dict:
        return {'link': self.link, 'chosen': self.chosen, 'delta_bic': self.delta_bic,
                'strength': self.strength, 'p_value': self.p_value, 'offset': self.offset,
                'half_gap': self.half_gap, 'symmetric_about_offset': self.symmetric_about_offset,
                'disagreement': self.disagreement, 'reduced': list(self.reduced),
                'summary': self.summary,
                'candidates': [{'kind': c.kind, 'rss': c.rss, 'n_unknowns': c.n_unknowns,
                                'bic': c.bic, 'weight': c.weight, 'status': c.status,
                                'params': c.params} for c in self.candidates]}


def _strength(d: float) -> str:
    if d > 10:
        return 'very strong'
    if d > 6:
        return 'strong'
    if d > 2:
        return 'positive'
    return 'weak'


def compare_springs(data, desc, links=None, *, candidates=CANDIDATES, f0=True, order: int = 9,
                    noise_rms: float | None = None, kinds=None,
                    min_beyond: float = 0.05, denoise: str = 'auto') -> dict:
    """Compare spring types for each link on the exact basis (module docstring).

    Parameters
    ----------
    data : SampleData or Problem
    desc : SystemDescription
    links : iterable of str, optional
        The links to compare (default all).
    candidates : iterable of str
        Types to compare (:data:`CANDIDATES`).
    f0 : bool or iterable of DOF names
        Constant forces in every candidate (default: every DOF).
    order : int
        Order of the series that seeds the knots.
    noise_rms : float, optional
        RMS (N) of the equation residual that the measurement noise alone would leave; the
        residual floor of the criterion (default: rounding only).
    kinds : dict, optional
        Types of the links not compared (default: the description's).
    denoise : {'auto', 'off'}
        ``'auto'``: when the window's kinematic channels are noisy
        (:func:`pwl_identifier.method.denoise.is_noisy`; needs uniform stamps ``data.t``), the
        candidates are fitted on the fused displacement, velocity and acceleration
        (:func:`pwl_identifier.method.fusion.fuse_kinematics`; the force stays the measured one):
        noisy regressors bias every candidate (errors in variables) and blur the kinks.
    min_beyond : float
        Knots closer than ``EDGE_NOISE`` displacement-noise levels to the extremes of the
        motion are not candidates either. Fraction of the samples that must lie beyond every
        knot of a candidate (default 5 %: a hinge at the very edge of the motion, with a
        handful of samples beyond it, fits noise; the search over its position makes that
        fit look significant).

    Returns
    -------
    dict
        ``{link: SpringComparison}``.
    """
    if denoise not in NOISE_MODES:
        raise ValueError(f"denoise must be 'auto' or 'off', got {denoise!r}")
    prob = data if isinstance(data, Problem) else Problem(data, desc)
    views = _views(prob, data, desc, denoise)
    names = [lk.name for lk in desc.links] if links is None else list(links)
    base = {lk.name: getattr(lk, 'spring', 'linear') for lk in desc.links}
    base.update(kinds or {})
    cands = _candidates(candidates)
    N = prob.n * desc.n_dofs
    floor = _residual_floor(prob, noise_rms)
    fit = dict(order=order, f0=f0, min_beyond=min_beyond, margin=_edge_margin(prob))
    out = {}
    for name in names:
        if name not in base:
            raise ValueError(f'unknown link {name!r}')
        comps = [_choose(name, _fit_candidates(view, desc, name, base, cands, **fit), N, floor,
                         correlated=view is not prob) for view in views]
        out[name] = comps[0] if len(comps) == 1 else _agree(*comps)
    return out


def _views(prob, data, desc, denoise) -> list:
    """The views of the window the candidates are fitted on: the measured channels, and with
    ``denoise='auto'`` the fused ones when the kinematic channels are noisy."""
    views = [prob]
    if denoise == 'auto' and not isinstance(data, Problem):
        fused = _fused(prob, data)
        if fused is not None:
            views.append(Problem(fused, desc))
    return views


def _candidates(candidates) -> list:
    """The candidate types, checked, in the tie-break order of :data:`CANDIDATES`."""
    cands = [c for c in CANDIDATES if c in tuple(candidates)]
    unknown = set(candidates) - set(CANDIDATES)
    if unknown or not cands:
        raise ValueError(f'candidates must be among {CANDIDATES}, got {tuple(candidates)}')
    return cands


def _residual_floor(prob, noise_rms) -> float:
    """``N s_floor^2`` (module docstring): the residual sum of squares that rounding (or the
    measurement noise, ``noise_rms``) alone leaves, N^2."""
    N = prob.n * prob.desc.n_dofs
    scale2 = float(np.mean(prob.u[:, prob.forced_mask] ** 2)) * prob.forced_mask.sum() \
        / prob.desc.n_dofs
    return N * max(ROUNDING * ROUNDING * scale2, (noise_rms or 0.0) ** 2)


def _edge_margin(prob) -> dict:
    """``{link: m}``: knots closer than :data:`EDGE_NOISE` displacement-noise levels to the
    extremes of the motion are not identifiable."""
    links = prob.desc.links
    sd = difference_noise(prob.delta) if prob.n > 2 * DIFF_ORDER + 8 else np.zeros(len(links))
    return {lk.name: EDGE_NOISE * float(s) for lk, s in zip(links, sd)}


def _fit_candidates(view, desc, name, base, cands, *, order, f0, min_beyond, margin) -> list:
    """``[(kind, SpringFit), ...]``: link ``name`` fitted as every candidate type that can be
    fitted on ``view`` (the other links keep their types ``base``), the series as the start."""
    fits = []
    for kind in cands:
        ks = dict(base, **{name: kind})
        try:
            start = series_fit(view, desc, kinds=ks, order=order, f0=f0)
        except IdentificationError:
            start = None
        try:
            fit = exact_fit(view, desc, kinds=ks, f0=f0, order=order, start=start,
                            min_beyond=min_beyond, margin=margin)
        except IdentificationError:
            continue
        fits.append((kind, fit))
    return fits


def _agree(raw: SpringComparison, fused: SpringComparison) -> SpringComparison:
    """Noisy window: the choice on the measured channels, unless the fused channels choose a
    type it nests (an extra knot only one view of the data supports is not reported; the
    strength is then ``weak``) or one that neither nests nor is nested in it (``pwl``
    against ``bilinear``): then the fused channels' choice, ``weak``. Measured regressors
    bias every candidate (errors in variables: a spurious knot in a steady-state window);
    the fused ones blur impacts (a spurious knot beside a stop)."""
    if raw.chosen == fused.chosen:
        return raw
    simpler = None
    if fused.chosen in _NESTS[raw.chosen]:
        simpler = fused.chosen
    elif raw.chosen in _NESTS[fused.chosen]:
        simpler = raw.chosen
    if simpler is None:
        # neither nests the other (pwl against bilinear: as many unknowns, so no Occam
        # factor between them): the fused channels decide, whose regressors carry no
        # errors-in-variables bias (paper 3-DOF at 2 % noise: the measured channels chose
        # bilinear for a symmetric link in 5 of 48 windows; the fused ones never did)
        fused.strength = 'weak'
        fused.disagreement = raw.chosen
        return fused
    if simpler == raw.chosen:
        raw.strength = 'weak'
        raw.disagreement = fused.chosen
        return raw
    # rebuild the report around the simpler type, from the measured channels' candidates
    order = [c for c in raw.candidates if c.kind == simpler] + \
        [c for c in raw.candidates if c.kind != simpler]
    out = SpringComparison(raw.link, simpler, 0.0, 'weak', None, order)
    out.disagreement = raw.chosen
    return out


def _fused(prob, data):
    """The window with fused kinematic channels when they are noisy, else None."""
    from pwl_identifier.method.denoise import is_noisy, sample_interval, window_noise
    from pwl_identifier.method.fusion import fuse_kinematics
    levels = window_noise(prob, data)
    if levels is None or not is_noisy(levels):
        return None
    f = fuse_kinematics(prob.disp, prob.vel, prob.acc, sample_interval(data),
                        levels.displacement, levels.velocity, levels.acceleration,
                        covariance=False)
    return SampleData(f.acceleration, f.velocity, f.displacement, data.force, data.t)


def effective_samples(resid: np.ndarray) -> float:
    """Samples worth of independent information in correlated residuals, per equation:
    ``n / tau`` with the integrated autocorrelation time ``tau = 1 + 2 sum rho_k`` over the
    lags up to the first whose autocorrelation drops below 0.05 (at most ``n / 10``), the
    largest over the DOF equations (an equation without residual counts fully)."""
    resid = np.atleast_2d(resid)
    n = resid.shape[1]
    tau = 1.0
    for r in resid:
        r = r - r.mean()
        f = np.fft.rfft(r, 2 * n)
        acf = np.fft.irfft(f * np.conj(f))[:n]
        if not acf[0] > 0:
            continue
        rho = acf / acf[0]
        t = 1.0
        for k in range(1, max(2, n // 10)):
            if rho[k] < 0.05:
                break
            t += 2 * rho[k]
        tau = max(tau, t)
    return n / tau


class _Scored(NamedTuple):
    """A candidate's fit and its criterion (:func:`_choose`); ``params`` and ``std`` of the
    link without its prefix."""

    kind: str
    fit: object
    bic: float
    rss_eff: float
    params: dict
    std: dict


def _choose(name, fits, N, floor, correlated=False) -> SpringComparison:
    """The comparison of the candidates ``fits`` (``[(kind, SpringFit), ...]``) of link
    ``name`` by their BIC over ``N`` equations (module docstring)."""
    if not fits:
        raise IdentificationError(f'link {name!r}: no candidate spring type could be fitted')
    n_eff = _effective_equations(fits, N) if correlated else float(N)
    scored = [_score(name, kind, fit, N, floor, n_eff) for kind, fit in fits]
    rows = _rivals(name, scored)
    kept = {r.kind for r in rows}
    reduced = tuple(r.kind for r in scored if r.kind not in kept)
    order = {k: i for i, k in enumerate(CANDIDATES)}
    rows.sort(key=lambda r: (round(r.bic, 9), r.fit.n_unknowns, order[r.kind]))
    best = rows[0].bic
    w = np.exp(-0.5 * (np.array([r.bic for r in rows]) - best))
    w = w / w.sum()
    cands = [SpringCandidate(r.kind, float(r.fit.rss), int(r.fit.n_unknowns), float(r.bic),
                             float(wi), r.params, r.std, r.fit.status.get(name, 'ok'))
             for r, wi in zip(rows, w)]
    win = rows[0]
    # a lone survivor of candidates that reduced to it has no measured lead over them
    delta = rows[1].bic - best if len(rows) > 1 else (math.nan if reduced else math.inf)
    comp = SpringComparison(name, win.kind, float(delta), _strength(delta),
                            _nested_p_value(rows, win, N), cands, reduced=reduced)
    if win.kind == 'asymmetric' and 'xs_neg' in win.params and 'xs_pos' in win.params:
        _describe_offset(comp, win.params, win.std)
    return comp


def _effective_equations(fits, N) -> float:
    """Fused channels: the smoother correlates the residuals, which then carry fewer
    independent samples; the likelihood and the penalty count effective samples (those of
    the most general fit's residuals)."""
    general = max(fits, key=lambda kf: kf[1].n_unknowns)[1]
    if general.resid is None:
        return float(N)
    n_eq = max(1, N // max(general.resid.shape[0], 1))
    return max(N * min(effective_samples(general.resid) / n_eq, 1.0), 1.0)


def _score(name, kind, fit, N, floor, n_eff) -> _Scored:
    """The BIC of one candidate, its residual floored at ``floor``."""
    rss_eff = max(fit.rss, floor)
    bic = n_eff * math.log(rss_eff / N) + fit.n_unknowns * math.log(n_eff)
    p = f'{name}.'
    return _Scored(kind, fit, bic, rss_eff,
                   {k[len(p):]: v for k, v in fit.params.items() if k.startswith(p)},
                   {k[len(p):]: v for k, v in fit.std.items() if k.startswith(p)})


def _rivals(name, rows) -> list:
    """``rows`` without the candidates whose knots were all dropped: such a candidate is the
    simpler type it reduced to, not a rival of its own."""
    kept = {r.kind: r for r in rows}
    for r in rows:
        fitted = r.fit.reduced.get(name, r.fit.kinds.get(name))
        if fitted != r.kind and fitted in kept and r.kind != fitted:
            del kept[r.kind]
    return list(kept.values())


def _nested_p_value(rows, win, N):
    """F-test of the winner against the best smaller type it nests (None: it nests none)."""
    nested = [r for r in rows
              if r.kind in _NESTS[win.kind] and r.fit.n_unknowns < win.fit.n_unknowns]
    if not nested:
        return None
    small = min(nested, key=lambda r: r.rss_eff)
    dq = small.fit.n_unknowns - win.fit.n_unknowns
    dof = N - win.fit.n_unknowns
    F = ((small.rss_eff - win.rss_eff) / -dq) / (win.rss_eff / max(dof, 1))
    return float(stats.f.sf(max(F, 0.0), -dq, max(dof, 1)))


def _describe_offset(comp, prm, sd):
    """An asymmetric winner's centre, half-gap, and whether it is symmetric about its centre."""
    comp.offset = 0.5 * (prm['xs_neg'] + prm['xs_pos'])
    comp.half_gap = 0.5 * (prm['xs_pos'] - prm['xs_neg'])
    diff = abs(prm['k2_neg'] - prm['k2_pos'])
    se = math.hypot(sd.get('k2_neg', 0.0), sd.get('k2_pos', 0.0))
    comp.symmetric_about_offset = bool(diff <= 3 * se or diff <= 1e-6 * abs(prm['k2_pos']))
