"""Model adequacy: may the numbers of one window be trusted? (Beyond the paper.)

A verdict per parameter -- ``ok``, ``warn`` or ``not identified`` with a one-line reason --
computed from the window's data alone:

* **the spring model**: the exact-basis estimate must fit at least about as well as the
  order-p Legendre series of Step 1 (the series is the more flexible description of each
  spring; if the exact PWL model fits clearly worse, the spring is not what the description
  says). For the closed-form estimate the same pair says the opposite thing: when the exact
  PWL basis at the closed-form knots fits much better than the series, the series' residual
  is its truncation, and the closed-form numbers carry a truncation bias their standard
  errors do not cover;
* **the knots**: share and number of separate excursions of the samples beyond (and inside)
  every knot;
* **separability**: the standard error of every parameter relative to its scale (masses: the
  mass; stiffnesses: the link's larger stiffness; knots: the largest displacement; damping:
  the coefficient, or the damping that would matter beside the spring force). A window near
  steady state (acceleration nearly proportional to displacement) cannot separate mass from
  stiffness: the standard errors say so, and the reason names it;
* window-level findings of other checks (a data-quality gate, ...) via :meth:`Verdict.add`.

The thresholds: relative standard error above ``warn_rel_se`` (default 3.3 %: an ``ok``
parameter within three standard errors is then within 10 %) warns; above ``fail_rel_se``
(30 %) the parameter is not identified.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pwl_identifier.method.exact import exact_fit, exact_mse, knot_tuple

__all__ = ['OK', 'WARN', 'NOT_IDENTIFIED', 'LEVELS', 'Verdict', 'assess']

OK, WARN, NOT_IDENTIFIED = 'ok', 'warn', 'not_identified'
#: Levels, least severe first; ``code`` of each is its index (0, 1, 2).
LEVELS = (OK, WARN, NOT_IDENTIFIED)


#: MSE (Eq. 26, %) of a residual at rounding level (rms below 1e-9 of the reference): two
#: such residuals are not compared.
ROUNDING_MSE_PERCENT = 1e-16


def _worse(a, b):
    """The more severe of two ``(level, reason)``; on a tie the first one with a reason."""
    ia, ib = LEVELS.index(a[0]), LEVELS.index(b[0])
    if ia == ib:
        return a if a[1] or not b[1] else b
    return a if ia > ib else b


@dataclass
class Verdict:
    """Per-parameter verdicts of one window.

    Attributes
    ----------
    parameters : dict
        ``{name: (level, reason)}`` for every reported parameter and, for a PWL link that
        reports ``k``, its ``k1``, ``k2``, ``xs`` (``not_identified``).
    window : list of (level, reason)
        Findings about the whole window (they apply to every parameter).
    values : dict
        The statistics behind the verdict (for diagnostics).
    """

    parameters: dict = field(default_factory=dict)
    window: list = field(default_factory=list)
    values: dict = field(default_factory=dict)

    def add(self, level: str, reason: str, names=None) -> None:
        """Add a finding: for ``names`` (parameter names), or for the whole window."""
        if level not in LEVELS:
            raise ValueError(f'level must be one of {LEVELS}, got {level!r}')
        if names is None:
            self.window.append((level, reason))
            return
        for n in names:
            self.parameters[n] = _worse(self.parameters.get(n, (OK, '')), (level, reason))

    def of(self, name: str) -> tuple[str, str]:
        """``(level, reason)`` of one parameter, window findings included."""
        out = self.parameters.get(name, (OK, ''))
        for w in self.window:
            out = _worse(out, w)
        return out

    def level_of(self, names) -> tuple[str, str]:
        """The worst ``(level, reason)`` over ``names``."""
        out = (OK, '')
        for n in names:
            out = _worse(out, self.of(n))
        return out

    def links(self, desc) -> dict:
        """``{link: (level, reason)}``: the worst over each link's parameters."""
        return {lk.name: self.level_of([n for n in self.parameters
                                        if n.split('.', 1)[0] == lk.name])
                for lk in desc.links}

    def trusted(self, names) -> bool:
        """True when every parameter of ``names`` is ``ok``."""
        return self.level_of(names)[0] == OK

    def codes(self, names) -> list[int]:
        """Level codes (0 ok, 1 warn, 2 not identified) of ``names``."""
        return [LEVELS.index(self.of(n)[0]) for n in names]

    def summary(self) -> dict:
        """JSON-ready ``{name: {'level': ..., 'reason': ...}}`` (window findings folded in)."""
        return {n: dict(zip(('level', 'reason'), self.of(n))) for n in self.parameters}


def _lag1(r: np.ndarray) -> float:
    """Lag-1 autocorrelation of a residual series."""
    r = r - r.mean()
    den = float(r @ r)
    return float(r[1:] @ r[:-1]) / den if den > 0 else 0.0


def _excursions(mask: np.ndarray) -> int:
    """Number of separate runs of True."""
    if mask.shape[0] == 0:
        return 0
    m = mask.astype(np.int8)
    return int(m[0]) + int(np.count_nonzero(np.diff(m) == 1))


def _roles(desc) -> dict:
    """Role of every parameter name (``'mass'``, ``'damping'``, and the roles its link's
    spring type gives, :attr:`pwl_identifier.method.springs.SpringType.roles`)."""
    out = {f'{d}.m': 'mass' for d in desc.dofs}
    for lk in desc.links:
        out[f'{lk.name}.c'] = 'damping'
        for t in (lk.type, lk.type.without_knots()):
            out.update({f'{lk.name}.{p}': r for p, r in t.roles.items()})
    return out


def _stiffnesses(params, link: str, role: dict) -> list:
    return [abs(v) for n, v in params.items()
            if role.get(n) == 'stiffness' and n.rsplit('.', 1)[0] == link]


def _scale_of(name, params, xd, role):
    v = params.get(name, math.nan)
    ln = name.rsplit('.', 1)[0]
    if role.get(name) == 'stiffness':
        return max(_stiffnesses(params, ln, role))
    if role.get(name) == 'knot':
        return xd[ln]
    return abs(v)


def assess(prob, result, estimator: str, *, warn_rel_se: float = 0.033,
           fail_rel_se: float = 0.3, min_share: float = 0.02, min_excursions: int = 2,
           max_model_ratio: float = 1.5, truncation_ratio: float = 0.5,
           max_condition: float = 1e8) -> Verdict:
    """The verdict of one window's estimate.

    Parameters
    ----------
    prob : pwl_identifier.method.dpe.Problem
    result : IdentificationResult
        With ``polish`` (the exact-basis estimate) when ``estimator == 'exact'``.
    estimator : {'exact', 'two_step'}
        Which estimate is judged (``result.parameters()``).
    warn_rel_se, fail_rel_se : float
        Relative standard errors above which a parameter warns / is not identified.
    min_share, min_excursions : float, int
        A knot with fewer than this share of the samples, or fewer separate excursions,
        beyond it (or inside it) is barely excited (warn).
    max_model_ratio : float
        The exact model's MSE above this multiple of the series' MSE: the spring model is
        inadequate (warn every parameter).
    truncation_ratio : float
        Closed form only: the exact basis at the closed-form knots below this fraction of
        the series' MSE: the series is truncated (warn every parameter).
    max_condition : float
        Condition number of the (scaled) least squares above which the window warns.
    """
    desc = prob.desc
    v = Verdict()
    params = result.parameters()
    se = result.best_std_errors()
    xd = {lk.name: float(x) for lk, x in zip(desc.links, prob.xd.tolist())}
    role = _roles(desc)
    v.values['mse_series_percent'] = float(result.mse_percent)
    inflate = 1.0
    if estimator == 'exact' and result.polish is None:
        why = result.extra.get('exact_error', 'not computed')
        v.add(WARN, f'exact-basis estimate failed ({why}): closed form reported')
    if estimator == 'exact' and result.polish is not None:
        cond, knots, dropped = _judge_exact(v, result, max_model_ratio)
    else:
        cond, knots, dropped, inflate = _judge_closed_form(v, prob, result, params,
                                                           truncation_ratio, max_model_ratio)
    v.values['condition_number'] = cond
    if math.isfinite(cond) and cond > max_condition:
        v.add(WARN, f'ill-conditioned: condition number {cond:.3g}')
    _judge_knots(v, prob, knots, dropped, min_share, min_excursions)
    _judge_physical(v, params, se, role)
    _judge_std_errors(v, prob, params, se, inflate, xd, role, warn_rel_se, fail_rel_se)
    _judge_coupling(v, desc, params, role)
    return v


def _judge_exact(v, result, max_model_ratio):
    """The exact-basis estimate's model checks; ``(condition number, knots by link name,
    dropped knots by link name)``."""
    pol, series = result.polish, float(result.mse_percent)
    ratio = pol.mse_percent / series if series > 0 else math.inf
    v.values['mse_exact_percent'] = pol.mse_percent
    v.values['model_ratio'] = ratio
    if ratio > max_model_ratio and pol.mse_percent > ROUNDING_MSE_PERCENT:
        v.add(WARN, f'model inadequate: the exact PWL model fits {ratio:.3g} x worse '
                    f'than the order-{result.order} series')
    if not pol.converged:
        v.add(WARN, 'knot refinement did not converge')
    desc = result.description
    knots = {desc.links[lk].name: xs for lk, xs in pol.knots.items()}
    return pol.condition_number, knots, dict(pol.dropped)


def _judge_closed_form(v, prob, result, params, truncation_ratio, max_model_ratio):
    """The closed form's model checks against the exact basis at its knots; ``(condition
    number, knots, dropped, standard-error inflation)``."""
    desc = prob.desc
    knots = {}
    for lk in desc.links:
        seed = lk.type.closed_form_knots(result.links[lk.name])
        if seed is not None:
            knots[lk.name] = seed[0] if len(seed) == 1 else seed
    dropped = {name: est.status.reason for name, est in result.links.items()
               if est.extraction is not None and not est.extraction.ok}
    inflate = 1.0
    try:
        idx = {lk.name: j for j, lk in enumerate(desc.links)}
        ef = exact_fit(prob, {idx[n]: x for n, x in knots.items()})
        e_mse = exact_mse(prob, ef)
        # The series' least-squares standard errors assume white residuals; a
        # truncation residual is smooth. Inflate them by the effective-sample-size
        # factor sqrt((1 + rho) / (1 - rho)) of the residual's lag-1 autocorrelation.
        if e_mse > ROUNDING_MSE_PERCENT:
            rho = max(_lag1(r) for r in ef.resid)
            inflate = math.sqrt((1 + rho) / max(1 - rho, 1e-12)) if rho > 0 else 1.0
            v.values['residual_lag1_autocorrelation'] = rho
            v.values['standard_error_inflation'] = inflate
        v.values['mse_exact_at_closed_form_knots_percent'] = e_mse
        _compare_with_series(v, result, list(params), e_mse, truncation_ratio,
                             max_model_ratio)
    except ValueError:
        pass
    return float(result.condition_number), knots, dropped, inflate


def _compare_with_series(v, result, names, e_mse, truncation_ratio, max_model_ratio):
    """The exact basis at the closed-form knots (MSE ``e_mse``) against the series: the
    series truncated, or the closed form inconsistent (warns ``names``; damping too: the
    truncation error leaks into it)."""
    series = float(result.mse_percent)
    if series <= ROUNDING_MSE_PERCENT:
        return                          # both at rounding: nothing to compare
    if e_mse < truncation_ratio * series:
        v.add(WARN, f'series truncation: the exact PWL basis at these knots fits '
                    f'{series / max(e_mse, 1e-300):.3g} x better than the '
                    f'order-{result.order} series (bias beyond the standard errors)', names)
    elif e_mse > max_model_ratio * series:
        v.add(WARN, f'closed form inconsistent: the exact PWL model at these knots '
                    f'fits {e_mse / series:.3g} x worse than the order-'
                    f'{result.order} series', names)


def _judge_knots(v, prob, knots, dropped, min_share, min_excursions):
    """Knots: their support, or why a link with knots reports its reduced parameters."""
    for lk_i, lk in enumerate(prob.desc.links):
        if not lk.type.n_knots:
            continue
        name = lk.name
        if name not in knots:
            why = dropped.get(name, 'knot not identified')
            v.add(NOT_IDENTIFIED, why, lk.type.names(name)[1:])
            v.add(OK, f'linear stiffness in this window ({why})',
                  lk.type.without_knots().names(name)[1:])
            continue
        out = lk.type.beyond(prob.delta[:, lk_i], prob.abs_delta[:, lk_i],
                             knot_tuple(knots[name]))
        for side, mask in (('beyond', out), ('inside', ~out)):
            share = float(np.count_nonzero(mask)) / prob.n
            exc = _excursions(mask)
            v.values[f'{name}.share_{side}'] = share
            v.values[f'{name}.excursions_{side}'] = exc
            if share < min_share or exc < min_excursions:
                which = [f'{name}.{p}' for p in lk.type.sides.get(side, ())]
                v.add(WARN, f'knot barely excited: {100 * share:.2g} % of the samples '
                            f'in {exc} excursion(s) {side} the knot', which)


def _steady_dofs(v, prob) -> list:
    """DOFs whose acceleration and displacement are nearly collinear (steady state)."""
    acc, disp = prob.acc, prob.disp
    steady = []
    for i, d in enumerate(prob.desc.dofs):
        a, x = acc[:, i] - acc[:, i].mean(), disp[:, i] - disp[:, i].mean()
        den = math.sqrt(float(a @ a) * float(x @ x))
        corr = abs(float(a @ x)) / den if den > 0 else 1.0
        v.values[f'{d}.acc_disp_correlation'] = corr
        if corr > 0.99:
            steady.append(d)
    return steady


def _damping_scales(prob, params, role) -> dict:
    """Per link the damping that matters beside its spring (its scale for the checks)."""
    c_ref = {}
    for lk_i, lk in enumerate(prob.desc.links):
        ks = _stiffnesses(params, lk.name, role)
        dd = prob.ddelta[:, lk_i]
        de = prob.delta[:, lk_i]
        rv, rx = math.sqrt(float(dd @ dd)), math.sqrt(float(de @ de))
        c_ref[lk.name] = 1e-3 * max(ks) * rx / rv if rv > 0 else 0.0
    return c_ref


def _judge_physical(v, params, se, role):
    """Physically impossible values: negative mass, stiffness or damping beyond 3 s.e."""
    bad = [n for n, val in params.items() if role.get(n) in ('mass', 'stiffness', 'damping')
           and val < -3 * se.get(n, 0.0)]
    if bad:
        v.add(NOT_IDENTIFIED, 'non-physical: negative ' + ', '.join(bad), bad)
        if any(not n.endswith('.c') for n in bad):
            v.add(WARN, f'non-physical estimate in this window ({", ".join(bad)})',
                  [n for n in params if not n.endswith('.c')])


def _judge_std_errors(v, prob, params, se, inflate, xd, role, warn_rel_se, fail_rel_se):
    """Separability: every standard error against its parameter's scale."""
    steady = _steady_dofs(v, prob)
    c_ref = _damping_scales(prob, params, role)
    for name, val in params.items():
        s = se.get(name, math.nan) * inflate
        kind = role.get(name)
        scale = _scale_of(name, params, xd, role)
        if kind == 'damping':
            scale = max(scale, c_ref[name.rsplit('.', 1)[0]])
        if not (math.isfinite(s) and math.isfinite(val)):
            v.add(NOT_IDENTIFIED, 'no standard error', [name])
            continue
        rel = s / scale if scale > 0 else math.inf
        if rel <= warn_rel_se:
            v.add(OK, '', [name])
            continue
        level = NOT_IDENTIFIED if rel > fail_rel_se else WARN
        why = f'standard error {100 * rel:.2g} % of its scale'
        if steady and kind in ('mass', 'stiffness'):
            why = (f'near steady state ({", ".join(steady)}): mass and stiffness not '
                   f'separable; {why}')
        v.add(level, why, [name])


def _judge_coupling(v, desc, params, role):
    """Mass and stiffness are separated by the same data (the inertia and spring terms):
    one not identified makes the other at the same DOF suspect."""
    coupled = []
    for lk in desc.links:
        ends = [e for e in lk.between if e in desc.dofs]
        springs = [n for n in params if n.rsplit('.', 1)[0] == lk.name
                   and role.get(n) in ('stiffness', 'knot')]
        for d in ends:
            m = f'{d}.m'
            if v.of(m)[0] != OK:
                coupled.append((springs, f'coupled to the mass {m}, which is not identified'))
            bad_k = [n for n in springs if v.of(n)[0] != OK]
            if bad_k:
                coupled.append(([m], f'coupled to {bad_k[0]}, which is not identified'))
    for names, why in coupled:
        v.add(WARN, why, names)
