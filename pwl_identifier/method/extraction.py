"""Step 2: the knot and both stiffnesses in closed form from ``a1, a3, a5`` (Sec. 3.2).

From Eqs. (16)-(18) (checked against Eq. 13, see :mod:`pwl_identifier.method.legendre`):

    a3 = -(7/8)  (r1 - r2) eta_s (1 - eta_s^2)^2                        (17)
    a5 = (11/16) (r1 - r2) eta_s (1 - 3 eta_s^2) (1 - eta_s^2)^2         (18)

so ``a5 / a3 = -(11/14) (1 - 3 eta_s^2)`` and

    eta_s = sqrt(1/3 + 14 a5 / (33 a3))                                   (19)
    r1 = a1 - 4 (eta_s + 2) / (7 eta_s (1 + eta_s)^2) a3                  (20)
    r2 = a1 + 4 (3 - eta_s^2) / (7 (1 - eta_s^2)^2) a3                    (21)

all as printed (re-derived here; Eq. 20 uses ``2 - 3e + e^3 = (1 - e)^2 (e + 2)``). Then Eq. (5):
``xs = eta_s xd``, ``k = r / xd``.

Domain. The formulas need ``a3 != 0`` (a PWL nonlinearity shows in ``a3``; a linear spring has
``a3 = a5 = 0``), a positive square-root argument and ``0 < eta_s < 1`` (a knot inside the
window). Outside that domain the knot is not identifiable from the data, and the extraction
returns the linear stiffness ``k = a1 / xd`` with a status that says why: never NaN, never a
knot that the data do not support.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

__all__ = ['LinkStatus', 'PwlExtraction', 'extract_pwl', 'extract_pwl_normalized',
           'extraction_std_errors']


class LinkStatus(str, Enum):
    """What could be identified for a link.

    ``OK``: knot and both stiffnesses identified. ``LINEAR``: the link is described as linear
    (one stiffness by design). All others: a PWL link whose knot is not identifiable from the
    window; only its linear stiffness ``k = a1 / xd`` is reported.
    """

    OK = 'ok'
    LINEAR = 'linear'
    A3_INSIGNIFICANT = 'a3_insignificant'
    SQRT_ARGUMENT_NONPOSITIVE = 'sqrt_argument_nonpositive'
    KNOT_OUTSIDE_WINDOW = 'knot_outside_window'
    KNOT_NOT_EXCITED = 'knot_not_excited'
    NOT_FINITE = 'not_finite'
    NEGATIVE_KNOT_NOT_EXCITED = 'negative_knot_not_excited'
    POSITIVE_KNOT_NOT_EXCITED = 'positive_knot_not_excited'
    KNOTS_NOT_IDENTIFIABLE = 'knots_not_identifiable'

    @property
    def ok(self) -> bool:
        """True when every parameter the link was described with has been identified."""
        return self in (LinkStatus.OK, LinkStatus.LINEAR)

    @property
    def code(self) -> str:
        return self.value

    @property
    def reason(self) -> str:
        return _REASONS[self]

    def __str__(self) -> str:
        return self.reason


_REASONS = {
    LinkStatus.OK: 'knot and stiffnesses identified',
    LinkStatus.LINEAR: 'linear spring',
    LinkStatus.A3_INSIGNIFICANT:
        'knot not excited: a3 is not significantly different from zero (the spring behaves '
        'linearly in this window)',
    LinkStatus.SQRT_ARGUMENT_NONPOSITIVE:
        'knot not identifiable: 1/3 + 14 a5 / (33 a3) <= 0 in Eq. (19)',
    LinkStatus.KNOT_OUTSIDE_WINDOW:
        'knot not excited: the identified knot lies outside the displacement window (eta_s >= 1)',
    LinkStatus.KNOT_NOT_EXCITED:
        'knot not excited: too few samples beyond the identified knot',
    LinkStatus.NOT_FINITE: 'knot not identifiable: non-finite Legendre coefficients',
    LinkStatus.NEGATIVE_KNOT_NOT_EXCITED:
        'negative knot not excited: the series shows one knot only (asymmetric spring)',
    LinkStatus.POSITIVE_KNOT_NOT_EXCITED:
        'positive knot not excited: the series shows one knot only (asymmetric spring)',
    LinkStatus.KNOTS_NOT_IDENTIFIABLE:
        'knots not identifiable: no two-point solution of a2..a5 inside the window',
}


@dataclass(frozen=True)
class PwlExtraction:
    """Result of Step 2 for one link.

    Attributes
    ----------
    xs : float or None
        Knot, m; ``None`` when not identifiable (see :attr:`status`).
    k1, k2 : float
        Primary and secondary stiffness, N/m; both equal :attr:`k` when not identifiable.
    status : LinkStatus
    k : float
        Linear stiffness ``a1 / xd``, N/m (the best linear description of the window).
    eta_s, r1, r2 : float or None
        Normalised knot (-) and stiffnesses (N), ``None`` when not identifiable.
    t_a3 : float
        ``|a3| / se(a3)`` (``inf`` without a standard error).

    Iterating gives ``(xs, k1, k2, status)``, so ``xs, k1, k2, status = extract_pwl(...)``.
    """

    xs: float | None
    k1: float
    k2: float
    status: LinkStatus
    k: float
    eta_s: float | None = None
    r1: float | None = None
    r2: float | None = None
    t_a3: float = math.inf

    def __iter__(self):
        return iter((self.xs, self.k1, self.k2, self.status))

    @property
    def ok(self) -> bool:
        return self.status.ok


def extract_pwl_normalized(a1, a3, a5, *, se_a3=None, z=3.0, rtol=1e-6):
    """Eqs. (19)-(21) with their domain checked.

    Returns
    -------
    (eta_s, r1, r2, status, t_a3)
        ``eta_s, r1, r2`` are ``None`` unless ``status`` is ``LinkStatus.OK``.
    """
    a1, a3, a5 = float(a1), float(a3), float(a5)
    if not (math.isfinite(a1) and math.isfinite(a3) and math.isfinite(a5)):
        _not_finite(a1=a1, a3=a3, a5=a5)
    t = math.inf
    if se_a3 is not None and math.isfinite(se_a3) and se_a3 > 0:
        t = abs(a3) / se_a3
    if a3 == 0 or abs(a3) <= rtol * abs(a1) or t <= z:
        return None, None, None, LinkStatus.A3_INSIGNIFICANT, t
    arg = 1.0 / 3.0 + 14.0 * a5 / (33.0 * a3)                                   # Eq. (19)
    if not arg > 0:
        return None, None, None, LinkStatus.SQRT_ARGUMENT_NONPOSITIVE, t
    eta = math.sqrt(arg)
    if eta >= 1.0:
        return None, None, None, LinkStatus.KNOT_OUTSIDE_WINDOW, t
    r1 = a1 - 4.0 * (eta + 2.0) / (7.0 * eta * (1.0 + eta) ** 2) * a3            # Eq. (20)
    r2 = a1 + 4.0 * (3.0 - eta * eta) / (7.0 * (1.0 - eta * eta) ** 2) * a3      # Eq. (21)
    if not (math.isfinite(r1) and math.isfinite(r2)):
        return None, None, None, LinkStatus.NOT_FINITE, t
    return eta, r1, r2, LinkStatus.OK, t


def _not_finite(**coefficients):
    """Raise the :class:`ValueError` that names the first non-finite coefficient."""
    for name, v in coefficients.items():
        if not math.isfinite(v):
            raise ValueError(f'{name} must be finite, got {v!r}')


def extract_pwl(a1, a3, a5, xd, *, se_a3=None, z=3.0, rtol=1e-6) -> PwlExtraction:
    """Knot and stiffnesses of a symmetric PWL spring from its Legendre coefficients (Step 2).

    Parameters
    ----------
    a1, a3, a5 : float
        Legendre coefficients of the link's restoring force in ``eta = delta / xd``, N.
    xd : float
        The normalising displacement used to compute them, m (> 0).
    se_a3 : float, optional
        Standard error of ``a3``. With it, ``a3`` must exceed ``z`` standard errors to be
        taken as a nonlinearity.
    z : float
        Significance threshold on ``|a3| / se(a3)`` (default 3).
    rtol : float
        ``a3`` must also exceed ``rtol * |a1|`` (default 1e-6: guards noise-free linear data,
        where ``a3`` and its standard error are both rounding noise).

    Raises
    ------
    ValueError
        For a non-finite coefficient or a non-positive ``xd``.

    Returns
    -------
    PwlExtraction
        ``xs`` (m), ``k1``, ``k2`` (N/m) and a :class:`LinkStatus`. When the knot is not
        identifiable, ``xs`` is ``None`` and ``k1 = k2 = k = a1 / xd``.

    Examples
    --------
    >>> from pwl_identifier import theoretical_coefficients
    >>> a = theoretical_coefficients(330e3, 1.5e6, 4e-4, 6e-4, 5)
    >>> xs, k1, k2, status = extract_pwl(a[0], a[1], a[2], 6e-4)
    >>> round(xs, 9), round(k1), round(k2), status.code
    (0.0004, 330000, 1500000, 'ok')
    """
    xd = float(xd)
    if not (math.isfinite(xd) and xd > 0):
        raise ValueError(f'xd must be a positive finite displacement in m, got {xd!r}')
    k = float(a1) / xd
    eta, r1, r2, status, t = extract_pwl_normalized(a1, a3, a5, se_a3=se_a3, z=z, rtol=rtol)
    if status is not LinkStatus.OK:
        return PwlExtraction(None, k, k, status, k, t_a3=t)
    return PwlExtraction(eta * xd, r1 / xd, r2 / xd, status, k, eta, r1, r2, t)     # Eq. (5)


def extraction_std_errors(ex, a, cov):
    """Delta-method standard errors of (xs, k1, k2) from the covariance of (a1, a3, a5).

    Analytic Jacobian of Eqs. (19)-(21) and (5): with ``q = a5 / a3``,
    ``d eta/d a5 = 7 / (33 eta a3)``, ``d eta/d a3 = -q d eta/d a5``; ``r1 = a1 - g1(eta) a3``,
    ``g1' = -(8/7) (eta^2 + 3 eta + 1) / (eta^2 (1 + eta)^3)``; ``r2 = a1 + g2(eta) a3``,
    ``g2' = (8/7) eta (5 - eta^2) / (1 - eta^2)^3``. Scalar arithmetic; ``cov`` is an array
    (its leading 3 x 3 block is used) or a 3 x 3 nested list.
    """
    e, xd = ex.eta_s, ex.xs / ex.eta_s
    a3, a5 = float(a[1]), float(a[2])
    de5 = 7.0 / (33.0 * e * a3)
    de3 = -(a5 / a3) * de5
    g1 = 4.0 * (e + 2.0) / (7.0 * e * (1.0 + e) ** 2)
    g1p = -8.0 / 7.0 * (e * e + 3.0 * e + 1.0) / (e * e * (1.0 + e) ** 3)
    g2 = 4.0 * (3.0 - e * e) / (7.0 * (1.0 - e * e) ** 2)
    g2p = 8.0 / 7.0 * e * (5.0 - e * e) / (1.0 - e * e) ** 3
    J = ((0.0, xd * de3, xd * de5),
         (1.0 / xd, (-g1 - a3 * g1p * de3) / xd, -a3 * g1p * de5 / xd),
         (1.0 / xd, (g2 + a3 * g2p * de3) / xd, a3 * g2p * de5 / xd))
    if not isinstance(cov, list):
        cov = [[float(c) for c in row[:3]] for row in cov[:3]]
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = cov
    out = []
    for j0, j1, j2 in J:                                   # diag(J C J^T)
        v = (j0 * (c00 * j0 + c01 * j1 + c02 * j2) + j1 * (c10 * j0 + c11 * j1 + c12 * j2)
             + j2 * (c20 * j0 + c21 * j1 + c22 * j2))
        out.append(math.sqrt(v) if v >= 0 else math.nan)
    return tuple(out)
