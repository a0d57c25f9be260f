"""Registry classes of the ``bilinear`` and ``asymmetric`` spring types (issue 13).

The math is in :mod:`pwl_identifier.method.asymmetric` (forces, full Legendre series, Step 2 in
closed form), :mod:`pwl_identifier.method.asymmetric_fit` (Steps 1 and 2 with a constant force
per DOF) and :mod:`pwl_identifier.method.asymmetric_exact` (the exact basis with one or two
knots per link); this module wires them into
:mod:`pwl_identifier.method.springs`, so that the system description (``spring: bilinear`` /
``spring: asymmetric``), Step 1 and 2 of :func:`pwl_identifier.identify` and the simulator
(:meth:`pieces`) know them.

Step 1 of a link of either type is the full series ``a_0, P_1 .. P_p`` of
``eta = (delta - xc) / xh``, centred on the window's motion (``xc``, ``xh``:
:func:`pwl_identifier.method.asymmetric.centre_scale`; ``a_0`` takes the series' constant), and
Step 2 its closed form (the types set ``needs_delta``: Step 2 gets the signed ``delta`` of the
window to compute the same ``xc``, ``xh``). With ``eta = delta / xd`` instead, a lopsided motion
fills only part of ``[-1, 1]`` and the closed form is far off (the one-sided stop case:
``k2`` 4x too high). The registry's own polish keeps one
positive knot per link; the exact-basis refinement of a window with such a link is
:func:`pwl_identifier.method.asymmetric_exact.exact_fit` (knots of any sign, two per asymmetric
link), which :func:`pwl_identifier.method.polish.polish_knots` hands it to.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pwl_identifier.method.asymmetric import (asymmetric_force, bilinear_force, extract_asymmetric,
                                              extract_bilinear)
from pwl_identifier.method.asymmetric import centre_scale, legendre_full_basis
from pwl_identifier.method.extraction import LinkStatus
from pwl_identifier.method.spring_types import PwlSpring, SpringType

__all__ = ['BilinearSpring', 'AsymmetricSpring', 'KnotsExtraction']

_STATUS = {
    'ok': LinkStatus.OK,
    'knot not excited': LinkStatus.KNOT_NOT_EXCITED,
    'knots not excited': LinkStatus.KNOT_NOT_EXCITED,
    'negative knot not excited': LinkStatus.NEGATIVE_KNOT_NOT_EXCITED,
    'positive knot not excited': LinkStatus.POSITIVE_KNOT_NOT_EXCITED,
    'knots not identifiable': LinkStatus.KNOTS_NOT_IDENTIFIABLE,
}


@dataclass
class KnotsExtraction:
    """Step 2 of a bilinear or asymmetric link, in the form :class:`LinkEstimate` expects:
    ``status`` (a :class:`LinkStatus`), ``ok``, ``k`` (``a1 / xd``, N/m), ``params`` (the
    physical parameters when ``ok``), ``knots`` (per knot: ``'ok'`` or why not)."""

    status: LinkStatus
    k: float
    params: dict = field(default_factory=dict)
    knots: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status is LinkStatus.OK

    @property
    def xs(self):
        return self.params.get('xs')


def _delta_method(extract, a, cov, names) -> dict:
    """Standard errors of the closed form's parameters from the covariance of the
    coefficients it uses (central differences of the closed form; NaN where a perturbed
    extraction fails)."""
    a = np.asarray(a, dtype=float)
    J = np.full((len(names), a.shape[0]), np.nan)
    for j in range(a.shape[0]):
        h = 1e-6 * max(abs(a[j]), 1e-3 * float(np.max(np.abs(a))))
        up, dn = a.copy(), a.copy()
        up[j] += h
        dn[j] -= h
        eu, ed = extract(up), extract(dn)
        if eu.ok and ed.ok:
            J[:, j] = [(eu.params[k] - ed.params[k]) / (2 * h) for k in names]
    var = np.einsum('ij,jk,ik->i', J, cov, J)
    return {k: float(math.sqrt(v)) if v >= 0 else math.nan for k, v in zip(names, var)}


def _pieces_of(force, breaks, slopes):
    """Offsets of a continuous piecewise-affine force from the force itself."""
    edges = [-math.inf] + list(breaks) + [math.inf]
    offsets = []
    for j, s in enumerate(slopes):
        lo, hi = edges[j], edges[j + 1]
        x = (lo + hi) / 2 if math.isfinite(lo) and math.isfinite(hi) else (
            hi - 1.0 if math.isfinite(hi) else (lo + 1.0 if math.isfinite(lo) else 0.0))
        offsets.append(float(force(x)) - s * x)
    return list(breaks), list(slopes), offsets


class _FullSeries(SpringType):
    """Shared parts: Step 1 with the full series, the statuses, the reduced type."""

    reduced = 'linear'
    needs_delta = True

    def dpe_terms(self, order):
        return tuple(f'a{k}' for k in range(order + 1))

    def dpe_columns(self, delta, xd, order, out):
        xc, xh = centre_scale(delta)
        out[:, 0] = 1.0
        out[:, 1:] = legendre_full_basis((delta - xc) / xh, order)

    def _fields(self, ex, beta, se, xh, cov=None, extract=None, n_used=0):
        status = _STATUS.get(ex.status, LinkStatus.NOT_FINITE)
        params = dict(ex.params) if status is LinkStatus.OK else {}
        value_se = {}
        if params and extract is not None and cov is not None:
            value_se = _delta_method(extract, beta[1:1 + n_used],
                                     np.asarray(cov)[1:1 + n_used, 1:1 + n_used],
                                     self.parameters)
        return dict(coefficients=np.array(beta), coefficient_std_errors=np.array(se),
                    extraction=KnotsExtraction(status, beta[1] / xh, params, dict(ex.knots)),
                    k_se=se[1] / xh, value_std_errors=value_se)

    def values(self, est):
        ex = est.extraction
        if ex is not None and ex.ok:
            return {k: ex.params[k] for k in self.parameters}
        return {'k': est.k}

    def std_errors(self, est):
        ex = est.extraction
        if ex is not None and ex.ok:
            return {k: est.value_std_errors.get(k, math.nan) for k in self.parameters}
        return {'k': est.k_se}

    def closed_form_knots(self, est):
        ex = est.extraction
        return tuple(ex.params[k] for k in self.knots) if ex is not None and ex.ok else None

    def drop_knots(self, est, status):
        est.extraction = KnotsExtraction(status, est.k, {}, {k: 'dropped' for k in self.knots})

    def knot_bounds(self, xd):
        return [(-(1 - 1e-9) * xd, (1 - 1e-9) * xd)] * self.n_knots


class BilinearSpring(_FullSeries):
    """One knot ``xs`` anywhere; stiffness ``k1`` below it, ``k2`` above,
    ``f = k2 delta + (k1 - k2) (min(delta, xs) - min(0, xs))`` (a one-sided stop, a cracked
    beam; :mod:`pwl_identifier.method.asymmetric`)."""

    kind = 'bilinear'
    summary = ('bilinear spring: one knot xs (any sign), stiffness k1 below it, k2 above, '
               'f(0) = 0')
    parameters = ('k1', 'k2', 'xs')
    units = {'k1': 'N/m', 'k2': 'N/m', 'xs': 'm'}
    nonnegative = ('k1', 'k2')
    knots = ('xs',)
    knot_columns = (1,)
    roles = {'k1': 'stiffness', 'k2': 'stiffness', 'xs': 'knot'}
    sides = {'beyond': ('k2', 'xs'), 'inside': ('k1', 'xs')}

    def force(self, delta, p):
        return bilinear_force(delta, p['k1'], p['k2'], p['xs'])

    def beyond(self, delta, abs_delta, knots):
        return delta > knots[0]             # the k2 side ('inside': the k1 side)

    def step2(self, beta, se, cov, xd, abs_delta, *, z, rtol, min_beyond, delta=None):
        xc, xh = centre_scale(delta)
        n_used = 3

        def extract(a):
            return extract_bilinear(a, xc, xh)
        ex = extract_bilinear(beta[1:], xc, xh, se_a2=se[2] if len(se) > 2 else None, z=z,
                              rtol=rtol)
        if ex.ok:
            x = ex.params['xs']
            n_beyond = min(int(np.count_nonzero(delta > x)), int(np.count_nonzero(delta < x)))
            if n_beyond < max(3, min_beyond * abs_delta.shape[0]):
                ex = type(ex)({'k': beta[1] / xh}, 'knot not excited',
                              {'knot': 'not excited'})
        return self._fields(ex, beta, se, xh, cov, extract, n_used)

    # exact basis: f = k2 delta + dk (min(delta, xs) - min(0, xs)), dk = k1 - k2
    def exact_terms(self):
        return ('k2', 'dk')

    def exact_fixed_columns(self, delta, out):
        out[:, 0] = delta

    def exact_knot_columns(self, delta, knots, out):
        x = knots[0]
        out[:, 0] = np.minimum(delta, x) - min(0.0, x)

    def knot_derivatives(self, delta, abs_delta, knots, theta):
        x = knots[0]
        return [theta[1] * ((delta > x).astype(float) - float(x < 0))]

    # the unknowns (k2, k1 - k2) and the knot as the symmetric spring's
    exact_values = PwlSpring.exact_values
    exact_jacobian = PwlSpring.exact_jacobian
    exact_start = PwlSpring.exact_start
    knot_change = PwlSpring.knot_change

    def pieces(self, p):
        return _pieces_of(lambda x: self.force(x, p), [p['xs']], [p['k1'], p['k2']])


class AsymmetricSpring(_FullSeries):
    """Two knots ``xs_neg < xs_pos``: ``k1`` between, ``k2_neg`` below, ``k2_pos`` above;
    ``f(0) = 0`` (an asymmetric gap, a clearance read by an offset sensor;
    :mod:`pwl_identifier.method.asymmetric`)."""

    kind = 'asymmetric'
    summary = ('asymmetric clearance: knots xs_neg < xs_pos, k1 between them, k2_neg below, '
               'k2_pos above')
    parameters = ('k1', 'k2_neg', 'k2_pos', 'xs_neg', 'xs_pos')
    units = {'k1': 'N/m', 'k2_neg': 'N/m', 'k2_pos': 'N/m', 'xs_neg': 'm', 'xs_pos': 'm'}
    nonnegative = ('k1', 'k2_neg', 'k2_pos')
    knots = ('xs_neg', 'xs_pos')
    knot_columns = (1, 2)
    roles = {'k1': 'stiffness', 'k2_neg': 'stiffness', 'k2_pos': 'stiffness',
             'xs_neg': 'knot', 'xs_pos': 'knot'}
    sides = {'beyond': ('k2_neg', 'k2_pos', 'xs_neg', 'xs_pos'),
             'inside': ('k1', 'xs_neg', 'xs_pos')}

    def beyond(self, delta, abs_delta, knots):
        return (delta < knots[0]) | (delta > knots[1])

    def force(self, delta, p):
        return asymmetric_force(delta, p['k1'], p['k2_neg'], p['k2_pos'], p['xs_neg'],
                                p['xs_pos'])

    def step2(self, beta, se, cov, xd, abs_delta, *, z, rtol, min_beyond, delta=None):
        xc, xh = centre_scale(delta)
        n_used = 5

        def extract(a):
            return extract_asymmetric(a, xc, xh)
        ex = extract_asymmetric(beta[1:], xc, xh, se=se[1:] if len(se) > 5 else None, z=z,
                                rtol=rtol)
        return self._fields(ex, beta, se, xh, cov, extract, n_used)

    # exact basis: k1 delta + dkp above(xs_pos) + dkn below(xs_neg)
    def exact_terms(self):
        return ('k1', 'dkp', 'dkn')

    def exact_fixed_columns(self, delta, out):
        out[:, 0] = delta

    def exact_knot_columns(self, delta, knots, out):
        xn, xp = knots
        out[:, 0] = np.maximum(delta - xp, 0.0) - max(-xp, 0.0)
        out[:, 1] = np.minimum(delta, xn) - min(0.0, xn)

    def knot_derivatives(self, delta, abs_delta, knots, theta):
        xn, xp = knots
        return [theta[2] * ((delta > xn).astype(float) - float(xn < 0)),
                theta[1] * (-(delta > xp).astype(float) + float(xp < 0))]

    def exact_values(self, theta, knots):
        k1 = float(theta[0])
        return {'k1': k1, 'k2_neg': k1 + float(theta[2]), 'k2_pos': k1 + float(theta[1]),
                'xs_neg': float(knots[0]), 'xs_pos': float(knots[1])}

    def exact_jacobian(self, theta, knots):
        return {'k1': [1.0, 0, 0, 0, 0], 'k2_neg': [1.0, 0, 1.0, 0, 0],
                'k2_pos': [1.0, 1.0, 0, 0, 0], 'xs_neg': [0, 0, 0, 1.0, 0],
                'xs_pos': [0, 0, 0, 0, 1.0]}

    def exact_start(self, values):
        k1 = values['k1']
        return ((k1, values['k2_pos'] - k1, values['k2_neg'] - k1),
                (values['xs_neg'], values['xs_pos']))

    def knot_change(self, theta):
        return 1, max(abs(float(theta[0])), abs(float(theta[0]) + float(theta[1])))

    def pieces(self, p):
        if not p['xs_neg'] < p['xs_pos']:
            raise ValueError('asymmetric spring: xs_neg must be below xs_pos')
        return _pieces_of(lambda x: self.force(x, p), [p['xs_neg'], p['xs_pos']],
                          [p['k2_neg'], p['k1'], p['k2_pos']])
