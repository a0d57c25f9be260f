"""Asymmetric piecewise-linear springs: forces, full Legendre series and Step 2 in closed form.

Two spring types beyond the paper's symmetric one (Eq. 1), and a constant force per DOF. Each
spring's force is the integral of its piecewise-constant stiffness from ``delta = 0``, so that
``f(0) = 0`` wherever the knots lie:

``bilinear`` (one knot ``xs``, anywhere: a one-sided stop at ``+g`` or ``-g``, a cracked beam
at ``0``): stiffness ``k1`` below the knot, ``k2`` above it::

    f = k2 delta + (k1 - k2) (min(delta, xs) - min(0, xs))

(a stop at ``+g``: ``k1`` free, ``k2`` the stop; a stop at ``-g``: ``k1`` the stop, ``k2``
free).

``asymmetric`` (two knots ``xs_neg < xs_pos``: ``k1`` between them, ``k2_neg`` below,
``k2_pos`` above; a gap whose sides differ, or whose centre ``x0 = (xs_neg + xs_pos) / 2`` is
not at the sensor's zero)::

    f = k1 delta + (k2_pos - k1) (relu(delta - xs_pos) - relu(-xs_pos))
                 + (k2_neg - k1) (min(delta, xs_neg) - min(0, xs_neg)),    relu(z) = max(z, 0)

which, for ``xs_neg < 0 < xs_pos``, is ``k1 delta + (k2_pos - k1) relu(delta - xs_pos)
- (k2_neg - k1) relu(xs_neg - delta)``. A static preload, gravity or a displacement-sensor
offset is the constant force ``f0`` of a DOF equation (``m a + ... = u + f0``: an applied
force, N, positive along the DOF). A symmetric clearance of half-gap ``g`` read by a sensor
offset by ``x0`` (``0 < |x0| < g``) is an ``asymmetric`` spring with ``xs_neg = x0 - g``,
``xs_pos = x0 + g``, ``k2_neg = k2_pos`` and ``f0 = k1 x0`` (SDOF).

Reductions (tested): ``bilinear`` with ``k1 = k2`` or a knot beyond the motion is ``linear``;
``asymmetric`` with ``xs_neg = -xs_pos`` and ``k2_neg = k2_pos`` is ``pwl``
(``xs = xs_pos``, same ``k1``, ``k2``); with one knot beyond the motion it is ``bilinear``.

Hinge form
----------
Every continuous PWL spring is ``f = alpha + beta delta + sum_j D_j relu(delta - d_j)``
(:func:`hinge_form`). The window is normalised about its centre,
``eta = (delta - xc) / xh`` with ``xc = (max + min) / 2``, ``xh = (max - min) / 2``, so that
the samples fill ``[-1, 1]`` even when the motion is lopsided; then
``f = A + B eta + sum_j E_j relu(eta - e_j)`` with ``B = beta xh``, ``E_j = D_j xh``,
``e_j = (d_j - xc) / xh`` (all in N but ``e_j``).

Legendre coefficients of the ramp
---------------------------------
With Eq. (13), ``R_n(e) = (2n + 1)/2 int_e^1 (eta - e) P_n d eta`` for ``|e| < 1``. Integrating
``int P_n = (P_{n+1} - P_{n-1}) / (2n + 1)`` twice (as in :mod:`pwl_identifier.method.legendre`)::

    R_0 = (1 - e)^2 / 4,     R_1 = (1 - e)^2 (2 + e) / 4,
    R_n = [ (P_{n+2}(e) - P_n(e)) / (2n + 3) - (P_n(e) - P_{n-2}(e)) / (2n - 1) ] / 2,  n >= 2

and, factored (a double integral of ``P_n`` vanishes to second order at ``e = +-1``)::

    R_2 = 5/16 w,   R_3 = 7/16 w e,   R_4 = 3/32 w (7 e^2 - 1),   R_5 = 11/32 w e (3 e^2 - 1),
    w = (1 - e^2)^2.

The symmetric clip of Eq. (4) is ``clip(eta, -e, e) = -e + relu(eta + e) - relu(eta - e)``;
its odd coefficients are the ones of
:func:`pwl_identifier.method.legendre.theoretical_coefficients` (tested). The coefficients ``a_n``
of the spring are ``sum_j E_j R_n(e_j)`` for ``n >= 2``, and ``a_1 = B + sum_j E_j R_1(e_j)``.

Step 2, one knot (closed form; :func:`extract_bilinear`)
-------------------------------------------------------
``a_2 = 5/16 E w``, ``a_3 = 7/16 E w e``, so::

    e = 5 a_3 / (7 a_2),    E = 16 a_2 / (5 (1 - e^2)^2),    B = a_1 - E R_1(e),

the slope below the knot is ``B`` (``k1 = B / xh``), above ``B + E`` (``k2``), and the
knot is ``xs = xc + xh e``. The even coefficient ``a_2`` carries the kink: a symmetric spring
has ``a_2 = 0`` and a bilinear spring has ``a_2 != 0`` whenever ``k1 != k2``.

Step 2, two knots (closed form; :func:`extract_asymmetric`)
-----------------------------------------------------------
With ``w_j = E_j (1 - e_j^2)^2``, the factored ``R_2 .. R_5`` make ``a_2 .. a_5`` the first
four power moments ``mu_k = sum_j w_j e_j^k`` of a two-point (signed) measure::

    mu_0 = 16 a_2 / 5,                  mu_1 = 16 a_3 / 7,
    mu_2 = (32 a_4 / 3 + mu_0) / 7,      mu_3 = (32 a_5 / 11 + mu_1) / 3.

The knots are the roots of ``z^2 - s z + p`` (Prony): ``sum_j w_j e_j^k (e_j^2 - s e_j + p)
= 0`` for ``k = 0, 1`` gives ``mu_2 = s mu_1 - p mu_0``, ``mu_3 = s mu_2 - p mu_1``::

    s = (mu_0 mu_3 - mu_1 mu_2) / (mu_0 mu_2 - mu_1^2),
    p = (mu_1 mu_3 - mu_2^2)   / (mu_0 mu_2 - mu_1^2),     e = (s -+ sqrt(s^2 - 4 p)) / 2,

then ``w_pos = (mu_1 - e_neg mu_0) / (e_pos - e_neg)``, ``w_neg = mu_0 - w_pos``,
``E_j = w_j / (1 - e_j^2)^2`` and ``B = a_1 - sum_j E_j R_1(e_j)``: ``r2_neg = B``,
``r1 = B + E_neg``, ``r2_pos = r1 + E_pos``. The symmetric spring (``mu_0 = mu_2 = 0``) is
a regular point (``s = 0``, ``p = -e^2``). When only one knot lies in the window the two-point
measure is degenerate (``mu_0 mu_2 = mu_1^2``) or a root falls outside ``(-1, 1)``: the
one-knot formula then gives that knot, and the other knot's status says it is not excited.

All formulas use the exact coefficients of the infinite series; the identified ``a_n`` of a
truncated series (order ``p``) are biased by the truncation as in the paper (Table 1), so the
closed form is a start for the exact-basis refinement, which is exact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pwl_identifier.method.legendre import _legendre_at

__all__ = ['SPRING_TYPES', 'bilinear_force', 'asymmetric_force', 'hinge_form', 'hinge_force',
           'ramp_coefficients', 'full_coefficients', 'spring_coefficients', 'centre_scale',
           'legendre_full_basis', 'extract_bilinear', 'extract_asymmetric', 'KnotExtraction']

#: Parameter names (after ``<link>.``) of every spring type this module knows.
SPRING_TYPES = {
    'linear': ('k',),
    'pwl': ('k1', 'k2', 'xs'),
    'bilinear': ('k1', 'k2', 'xs'),
    'asymmetric': ('k1', 'k2_neg', 'k2_pos', 'xs_neg', 'xs_pos'),
}


def _relu(z):
    return np.maximum(z, 0.0)


def bilinear_force(x, k1, k2, xs):
    """Force of a one-knot bilinear spring, N (module docstring).

    Parameters
    ----------
    x : array_like
        Relative displacement, m.
    k1, k2 : float or array_like
        Stiffness below and above the knot, N/m.
    xs : float or array_like
        Knot, m (any sign; ``0``: a cracked beam).
    """
    x = np.asarray(x, dtype=float)
    return k2 * x + (k1 - k2) * (np.minimum(x, xs) - np.minimum(0.0, xs))


def asymmetric_force(x, k1, k2_neg, k2_pos, xs_neg, xs_pos):
    """Force of a two-sided asymmetric clearance, N: stiffness ``k1`` for
    ``xs_neg <= x <= xs_pos``, ``k2_neg`` below ``xs_neg`` and ``k2_pos`` above ``xs_pos``
    (N/m, m; ``xs_neg <= xs_pos``); ``f(0) = 0``."""
    x = np.asarray(x, dtype=float)
    return (k1 * x + (k2_pos - k1) * (_relu(x - xs_pos) - _relu(-xs_pos))
            + (k2_neg - k1) * (np.minimum(x, xs_neg) - np.minimum(0.0, xs_neg)))


def hinge_form(kind: str, params: dict):
    """``(alpha, beta, [(d_j, D_j), ...])`` with ``f = alpha + beta delta + sum D_j
    relu(delta - d_j)`` (N, N/m, m), for a spring ``kind`` of :data:`SPRING_TYPES` with the
    parameters ``params`` (keys without the link prefix)."""
    p = params
    if kind == 'linear':
        return 0.0, float(p['k']), []
    if kind == 'pwl':
        d = p['k1'] - p['k2']
        if p['xs'] <= 0:
            return 0.0, float(p['k2']), []
        return -d * p['xs'], float(p['k2']), [(-p['xs'], d), (p['xs'], -d)]
    if kind == 'bilinear':
        D = p['k2'] - p['k1']
        return -D * max(-p['xs'], 0.0), float(p['k1']), [(p['xs'], D)]
    if kind == 'asymmetric':
        if not p['xs_neg'] <= p['xs_pos']:
            raise ValueError('xs_neg must not exceed xs_pos')
        hinges = [(p['xs_neg'], p['k1'] - p['k2_neg']), (p['xs_pos'], p['k2_pos'] - p['k1'])]
        return (-sum(D * max(-d, 0.0) for d, D in hinges), float(p['k2_neg']), hinges)
    raise ValueError(f'unknown spring type {kind!r}; known: {", ".join(SPRING_TYPES)}')


def hinge_force(x, alpha, beta, hinges):
    """Evaluate a hinge form (:func:`hinge_form`) at ``x``, N."""
    x = np.asarray(x, dtype=float)
    f = alpha + beta * x
    for d, D in hinges:
        f = f + D * _relu(x - d)
    return f


def ramp_coefficients(e: float, order: int) -> np.ndarray:
    """Legendre coefficients ``R_0 .. R_order`` of ``relu(eta - e)`` on ``[-1, 1]`` (Eq. 13;
    module docstring). ``e >= 1``: zero; ``e <= -1``: the line ``eta - e``."""
    order = int(order)
    if order < 1:
        raise ValueError(f'order must be >= 1, got {order}')
    e = float(e)
    if not math.isfinite(e):
        raise ValueError(f'knot must be finite, got {e!r}')
    out = np.zeros(order + 1)
    if e >= 1.0:
        return out
    if e <= -1.0:
        out[0], out[1] = -e, 1.0
        return out
    P = _legendre_at(e, order + 2)
    out[0] = (1 - e) ** 2 / 4
    out[1] = (1 - e) ** 2 * (2 + e) / 4
    for n in range(2, order + 1):
        out[n] = 0.5 * ((P[n + 2] - P[n]) / (2 * n + 3) - (P[n] - P[n - 2]) / (2 * n - 1))
    return out


def centre_scale(delta) -> tuple[float, float]:
    """``(xc, xh)``: the centre and half-range of a window's displacement, m (the
    normalisation ``eta = (delta - xc) / xh`` of the full series)."""
    delta = np.asarray(delta, dtype=float)
    lo, hi = float(np.min(delta)), float(np.max(delta))
    return 0.5 * (hi + lo), 0.5 * (hi - lo)


def full_coefficients(alpha, beta, hinges, xc, xh, order: int) -> np.ndarray:
    """Exact Legendre coefficients ``a_0 .. a_order`` (N) of a hinge form in
    ``eta = (delta - xc) / xh``."""
    if not xh > 0:
        raise ValueError(f'xh must be positive, got {xh!r}')
    a = np.zeros(order + 1)
    a[0] = alpha + beta * xc
    a[1] = beta * xh
    for d, D in hinges:
        a += D * xh * ramp_coefficients((d - xc) / xh, order)
    return a


def spring_coefficients(kind: str, params: dict, xc: float, xh: float,
                        order: int) -> np.ndarray:
    """Exact ``a_0 .. a_order`` of a spring of type ``kind`` seen through the window
    normalisation ``(xc, xh)`` (m)."""
    return full_coefficients(*hinge_form(kind, params), xc, xh, order)


def legendre_full_basis(eta, order: int) -> np.ndarray:
    """Columns ``P_1(eta) .. P_order(eta)`` (odd and even; ``P_0`` is the constant, which the
    design holds once per DOF equation), shape (n, order). Bonnet's recurrence."""
    eta = np.asarray(eta, dtype=float).ravel()
    order = int(order)
    if order < 1:
        raise ValueError(f'order must be >= 1, got {order}')
    out = np.empty((eta.size, order))
    p_prev, p_cur = np.ones_like(eta), eta.copy()
    out[:, 0] = p_cur
    for n in range(1, order):
        p_prev, p_cur = p_cur, ((2 * n + 1) * eta * p_cur - n * p_prev) / (n + 1)
        out[:, n] = p_cur
    return out


# ----------------------------------------------------------------------------- Step 2
@dataclass(frozen=True)
class KnotExtraction:
    """Step 2 of a ``bilinear`` or ``asymmetric`` link.

    Attributes
    ----------
    params : dict
        Physical parameters (keys of :data:`SPRING_TYPES`), or, when no knot is identified,
        ``{'k': a1 / xh}`` (the linear stiffness).
    status : str
        ``'ok'``, or why not: ``'knot not excited'`` (bilinear), ``'knots not excited'``,
        ``'negative knot not excited'``, ``'positive knot not excited'``,
        ``'knots not identifiable'``.
    knots : dict
        Per knot (``'knot'``; or ``'negative'``, ``'positive'``): ``'ok'`` or why not.
    eta : tuple
        The normalised knots found.
    """

    params: dict
    status: str
    knots: dict = field(default_factory=dict)
    eta: tuple = ()

    @property
    def ok(self) -> bool:
        return self.status == 'ok'


def _one_knot(a1, a2, a3, rtol, se_a2, z):
    """``(e, B, E)`` of the one-knot formula, or ``None`` (not excited)."""
    t = abs(a2) / se_a2 if se_a2 else math.inf
    if a2 == 0 or abs(a2) <= rtol * abs(a1) or t <= z:
        return None
    e = 5.0 * a3 / (7.0 * a2)
    if not -1.0 < e < 1.0:
        return None
    E = 16.0 * a2 / (5.0 * (1.0 - e * e) ** 2)
    B = a1 - E * (1 - e) ** 2 * (2 + e) / 4
    return e, B, E


def _check(a, n, xc, xh):
    a = [float(v) for v in np.asarray(a, dtype=float).ravel()[:n]]
    if len(a) < n:
        raise ValueError(f'need the coefficients a_1 .. a_{n}, got {len(a)}')
    if not all(math.isfinite(v) for v in a):
        raise ValueError('coefficients must be finite')
    if not (math.isfinite(xh) and xh > 0 and math.isfinite(xc)):
        raise ValueError(f'the normalisation needs a finite xc and xh > 0, got {xc!r}, {xh!r}')
    return a


def extract_bilinear(a, xc: float, xh: float, *, se_a2=None, z=3.0,
                     rtol=1e-6) -> KnotExtraction:
    """Knot and both stiffnesses of a ``bilinear`` spring from ``a_1, a_2, a_3`` (N) of the
    full series in ``eta = (delta - xc) / xh`` (module docstring, "one knot").

    ``a`` holds ``a_1, a_2, a_3, ...`` (``a_0`` excluded). ``se_a2``: standard error of
    ``a_2``; with it the kink must exceed ``z`` standard errors. Returns ``k1`` (below the
    knot), ``k2`` (above) and ``xs``.
    """
    a1, a2, a3 = _check(a, 3, xc, xh)
    one = _one_knot(a1, a2, a3, rtol, se_a2, z)
    if one is None:
        return KnotExtraction({'k': a1 / xh}, 'knot not excited', {'knot': 'not excited'})
    e, B, E = one
    return KnotExtraction({'k1': B / xh, 'k2': (B + E) / xh, 'xs': xc + xh * e}, 'ok',
                          {'knot': 'ok'}, (e,))


def extract_asymmetric(a, xc: float, xh: float, *, se=None, z=3.0,
                       rtol=1e-6) -> KnotExtraction:
    """Both knots and all three stiffnesses of an ``asymmetric`` spring from ``a_1 .. a_5``
    (N) of the full series in ``eta = (delta - xc) / xh`` (module docstring, "two knots").

    ``se``: standard errors of ``a_1 .. a_5`` (optional): with them, ``a_2 .. a_5`` must not
    all lie within ``z`` standard errors of zero. A knot the window does not reach is reported
    in ``knots`` (``'not excited'``) and its secondary stiffness is not identified: the
    parameters then hold ``k1`` and the other side's ``k2_*`` and knot only.
    """
    a1, a2, a3, a4, a5 = _check(a, 5, xc, xh)
    higher = [a2, a3, a4, a5]
    scale = max(abs(v) for v in higher)
    if scale <= rtol * abs(a1) or (se is not None and all(
            abs(v) <= z * float(s) for v, s in zip(higher, list(se)[1:5]))):
        return KnotExtraction({'k': a1 / xh}, 'knots not excited',
                              {'negative': 'not excited', 'positive': 'not excited'})
    mu0, mu1 = 16 * a2 / 5, 16 * a3 / 7
    mu2, mu3 = (32 * a4 / 3 + mu0) / 7, (32 * a5 / 11 + mu1) / 3
    det = mu0 * mu2 - mu1 * mu1
    roots = None
    m = max(abs(mu0), abs(mu1), abs(mu2), abs(mu3))
    if abs(det) > 1e-12 * m * m:
        s = (mu0 * mu3 - mu1 * mu2) / det
        p = (mu1 * mu3 - mu2 * mu2) / det
        disc = s * s - 4 * p
        if disc > 0:
            q = math.sqrt(disc)
            roots = ((s - q) / 2, (s + q) / 2)
    if roots is not None and all(-1 < r < 1 for r in roots):
        en, ep = roots
        wp = (mu1 - en * mu0) / (ep - en)
        wn = mu0 - wp
        En, Ep = wn / (1 - en * en) ** 2, wp / (1 - ep * ep) ** 2
        B = a1 - En * (1 - en) ** 2 * (2 + en) / 4 - Ep * (1 - ep) ** 2 * (2 + ep) / 4
        r1 = B + En
        params = {'k1': r1 / xh, 'k2_neg': B / xh, 'k2_pos': (r1 + Ep) / xh,
                  'xs_neg': xc + xh * en, 'xs_pos': xc + xh * ep}
        return KnotExtraction(params, 'ok', {'negative': 'ok', 'positive': 'ok'}, (en, ep))
    # one knot in the window: the one-knot formula; which knot by the side of zero force
    one = _one_knot(a1, a2, a3, rtol, None, z)
    if one is None:
        return KnotExtraction({'k': a1 / xh}, 'knots not identifiable',
                              {'negative': 'not identifiable', 'positive': 'not identifiable'})
    e, B, E = one
    xs = xc + xh * e
    if xs >= 0:     # the positive knot: k1 below it
        params = {'k1': B / xh, 'k2_pos': (B + E) / xh, 'xs_pos': xs}
        return KnotExtraction(params, 'negative knot not excited',
                              {'negative': 'not excited', 'positive': 'ok'}, (e,))
    params = {'k1': (B + E) / xh, 'k2_neg': B / xh, 'xs_neg': xs}
    return KnotExtraction(params, 'positive knot not excited',
                          {'negative': 'ok', 'positive': 'not excited'}, (e,))
