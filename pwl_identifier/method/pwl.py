"""The symmetric piecewise-linear spring and its normalisation (Sec. 2 of Cao et al.).

Units: displacement in m, force in N, stiffness in N/m. Normalised quantities
(``eta``, ``r1``, ``r2``) follow Eqs. (3)-(5): ``x = eta * xd``, ``r = k * xd`` (N).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['pwl_force', 'clip_knot', 'expected_clip', 'normalize', 'denormalize']


def pwl_force(x, k1, k2, xs):
    """Restoring force of a symmetric PWL spring, Eq. (1).

    ``y = k1 x`` for ``|x| <= xs``, ``y = k2 x + (k1 - k2) xs sign(x)`` outside, written
    branch-free as ``k2 x + (k1 - k2) clip(x, -xs, xs)``.

    Parameters
    ----------
    x : array_like
        Displacement (relative displacement of the link), m.
    k1, k2 : float or array_like
        Primary stiffness (``|x| <= xs``) and secondary stiffness, N/m.
    xs : float or array_like
        Knot, m; ``xs >= 0`` (``xs = 0`` is a linear spring of stiffness ``k2``).

    Returns
    -------
    ndarray
        Force, N, broadcast over the inputs.
    """
    x = np.asarray(x, dtype=float)
    return k2 * x + (k1 - k2) * clip_knot(x, np.asarray(xs, dtype=float))


def clip_knot(x, xs, out=None):
    """``clip(x, -xs, xs)``, the knot term of Eq. (1) (the one place it is written).

    ``x`` and ``xs`` broadcast (arrays or floats); ``out`` receives the result when given.
    """
    if out is None:
        return np.minimum(np.maximum(x, -xs), xs)
    np.maximum(x, -xs, out=out)
    return np.minimum(out, xs, out=out)


def normalize(k1, k2, xs, xd):
    """Physical PWL parameters to normalised ones, the inverse of Eq. (5).

    Returns
    -------
    eta_s, r1, r2 : float
        ``xs / xd`` (dimensionless), ``k1 xd`` and ``k2 xd`` (N).
    """
    if not xd > 0:
        raise ValueError(f'xd must be positive, got {xd!r}')
    return xs / xd, k1 * xd, k2 * xd


def denormalize(eta_s, r1, r2, xd):
    """Normalised PWL parameters to physical ones, Eq. (5): ``k = r / xd``, ``xs = eta_s xd``.

    Returns
    -------
    xs, k1, k2 : float
        Knot (m), primary and secondary stiffness (N/m).
    """
    if not xd > 0:
        raise ValueError(f'xd must be positive, got {xd!r}')
    return eta_s * xd, r1 / xd, r2 / xd


def expected_clip(d, xs, s):
    """``E[clip(d + e, -xs, xs)]`` for ``e ~ N(0, s^2)``, elementwise (m).

    With ``alpha = (-xs - d)/s``, ``beta = (xs - d)/s``:
    ``xs (1 - Phi(beta)) - xs Phi(alpha) + d (Phi(beta) - Phi(alpha))
    + s (phi(alpha) - phi(beta))``.
    """
    from scipy.special import ndtr

    d = np.asarray(d, dtype=float)
    if not s > 0:
        return clip_knot(d, xs)
    al, be = (-xs - d) / s, (xs - d) / s
    Pa, Pb = ndtr(al), ndtr(be)
    root2pi = math.sqrt(2.0 * math.pi)
    pa, pb = np.exp(-0.5 * al * al) / root2pi, np.exp(-0.5 * be * be) / root2pi
    return xs * (1.0 - Pb) - xs * Pa + d * (Pb - Pa) + s * (pa - pb)
