"""Legendre series of the normalised symmetric PWL function (Sec. 3 of Cao et al.).

On ``eta`` in [-1, 1] the normalised PWL function of Eq. (4) is odd, so only odd-order
Legendre coefficients are non-zero. All coefficients are in N (they multiply the dimensionless
``P_n(eta)``).

Notes on the printed formulas
-----------------------------
Eq. (13), ``a_n = (2n + 1)/2 * int_{-1}^{1} y P_n d eta``, is right. Eq. (14) as printed,
``a_{2k+1} = (r1 - r2) int_{eta_s}^{1} (eta_s - eta) P_{2k+1} d eta`` for ``k >= 1``, lacks the
factor ``(2n + 1) = (4k + 3)`` that Eq. (13) puts in front: substituting Eq. (4) into Eq. (13)
gives, for odd ``n >= 3`` (``int_0^1 eta P_n = 0`` there),

    a_n = (2n + 1) (r1 - r2) int_{eta_s}^{1} (eta_s - eta) P_n(eta) d eta .

Eqs. (16)-(18), used for the extraction, do carry the factor (7 for ``a_3``, 11 for ``a_5``)
and agree with Eq. (13); so does Table 1's theoretical row. With ``int P_n = (P_{n+1} -
P_{n-1})/(2n + 1)`` integrated twice, the integral has the closed form used here:

    a_n = -(r1 - r2) [ (P_{n+2}(eta_s) - P_n(eta_s)) / (2n + 3)
                       - (P_n(eta_s) - P_{n-2}(eta_s)) / (2n - 1) ],   n odd, n >= 3,

and ``a_1 = r2 + (r1 - r2) eta_s (3 - eta_s^2) / 2`` (Eq. 16). Tests check both against
numerical quadrature of Eq. (13).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as npleg

from pwl_identifier.method.pwl import normalize

__all__ = ['legendre_odd_basis', 'theoretical_coefficients',
           'theoretical_coefficients_normalized', 'pwl_normalized_energy', 'fitness_indicator',
           'series_fitness', 'odd_orders']


def odd_orders(order: int) -> np.ndarray:
    """The odd orders ``1, 3, ..., order`` used for a PWL link of highest order ``order``."""
    order = _check_order(order)
    return np.arange(1, order + 1, 2)


def _check_order(order) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise TypeError(f'order must be an odd integer >= 1, got {order!r}')
    order = int(order)
    if order < 1 or order % 2 == 0:
        raise ValueError(f'order must be an odd integer >= 1, got {order}')
    return order


@lru_cache(maxsize=None)
def _odd_power_to_legendre(order: int) -> np.ndarray:
    """``C`` with ``P_{2j+1}(eta) = sum_k C[k, j] eta^(2k+1)`` (exact rational constants).

    Cached (a pure function of ``order``, asked for on every design-matrix build: without the
    cache one window's identification takes 4-5x longer); the array is read-only, so no caller
    can change the cached constants."""
    n = (order + 1) // 2
    C = np.zeros((n, n))
    for j in range(n):
        c = np.zeros(2 * j + 2)
        c[-1] = 1.0
        odd = npleg.leg2poly(c)[1::2]
        C[:odd.size, j] = odd
    C.setflags(write=False)
    return C


#: Highest order evaluated through odd powers (cancellation error below 1e-13 on [-1, 1]);
#: higher orders use Bonnet's recurrence.
_POWER_BASIS_MAX_ORDER = 15


def legendre_odd_basis(eta, order: int, out=None) -> np.ndarray:
    """Columns ``P_1(eta), P_3(eta), ..., P_order(eta)`` of the DPE design matrix (Eq. 24).

    Parameters
    ----------
    eta : array_like, shape (n,)
        Normalised displacement, ``|eta| <= 1`` inside the identification window.
    order : int
        Highest (odd) order ``p``.
    out : ndarray, shape (n, (order + 1) // 2), optional
        Where to write the result.

    Returns
    -------
    ndarray, shape (n, (order + 1) // 2)

    Notes
    -----
    Up to order 15 the polynomials are evaluated as ``[eta, eta^3, ...] @ C`` with the exact
    power-series coefficients of ``P_n`` (one matrix product instead of a recurrence over
    the samples); above, by Bonnet's recurrence.
    """
    order = _check_order(order)
    eta = np.asarray(eta, dtype=float).ravel()
    if out is None:
        out = np.empty((eta.size, (order + 1) // 2))
    return _odd_basis(eta, None, order, out)


def _odd_basis(x: np.ndarray, scale, order: int, out: np.ndarray) -> np.ndarray:
    """:func:`legendre_odd_basis` of ``eta = x / scale`` (``scale=None``: ``eta = x``) into
    ``out``, for a checked ``order`` and a 1-D float array ``x``."""
    ncol = (order + 1) // 2
    if order <= _POWER_BASIS_MAX_ORDER:
        powers = np.empty((x.size, ncol), order='F')     # contiguous columns
        eta = powers[:, 0]
        if scale is None:
            eta[:] = x
        else:
            np.divide(x, scale, out=eta)
        if ncol > 1:
            eta2 = eta * eta
            for k in range(1, ncol):
                np.multiply(powers[:, k - 1], eta2, out=powers[:, k])
        np.matmul(powers, _odd_power_to_legendre(order), out=out)
        return out
    eta = x if scale is None else x / scale
    p_prev = np.ones_like(eta)   # P_{n-1}
    p_cur = eta.copy()           # P_n
    out[:, 0] = p_cur
    col = 1
    for n in range(1, order):
        p_next = ((2 * n + 1) * eta * p_cur - n * p_prev) / (n + 1)
        p_prev, p_cur = p_cur, p_next
        if (n + 1) % 2 == 1:
            out[:, col] = p_cur
            col += 1
    return out


def _legendre_at(x: float, n_max: int) -> list:
    """``[P_0(x), ..., P_{n_max}(x)]`` at a scalar, by Bonnet's recurrence (Python floats)."""
    p = [1.0, x]
    for n in range(1, n_max):
        p.append(((2 * n + 1) * x * p[n] - n * p[n - 1]) / (n + 1))
    return p[:n_max + 1]


def theoretical_coefficients_normalized(r1, r2, eta_s, order: int) -> np.ndarray:
    """Exact odd Legendre coefficients ``a_1, a_3, ..., a_order`` of Eq. (4), from Eq. (13).

    Parameters
    ----------
    r1, r2 : float
        Normalised primary and secondary stiffness, N (``r = k xd``).
    eta_s : float
        Normalised knot ``xs / xd``. Values ``>= 1`` (knot outside the window: the function is
        linear, ``r1 eta``) and ``0`` (linear, ``r2 eta``) are allowed.
    order : int
        Highest odd order.

    Returns
    -------
    ndarray, shape ((order + 1) // 2,)
        Coefficients in N.
    """
    return np.array(_theoretical_coefficients_list(r1, r2, eta_s, order))


def _theoretical_coefficients_list(r1, r2, eta_s, order: int) -> list:
    """:func:`theoretical_coefficients_normalized` as a list of floats (scalar arithmetic)."""
    order = _check_order(order)
    if not math.isfinite(eta_s) or eta_s < 0:
        raise ValueError(f'eta_s must be finite and >= 0, got {eta_s!r}')
    e = min(float(eta_s), 1.0)
    d = float(r1 - r2)
    p = _legendre_at(e, order + 2)
    out = [r2 + 0.5 * d * e * (3.0 - e * e)]                          # Eq. (16)
    for m in range(3, order + 1, 2):
        out.append(-d * ((p[m + 2] - p[m]) / (2 * m + 3) - (p[m] - p[m - 2]) / (2 * m - 1)))
    return out


@lru_cache(maxsize=None)
def _orthogonality_weights(order: int) -> tuple:
    """``int_{-1}^{1} P_i^2 d eta = 2 / (2i + 1)`` for ``i = 1, 3, ..., order`` (Eq. 8)."""
    return tuple(2.0 / (2 * i + 1) for i in range(1, order + 1, 2))


def theoretical_coefficients(k1, k2, xs, xd, order: int) -> np.ndarray:
    """Exact Legendre coefficients of a physical PWL spring seen in the window ``[-xd, xd]``.

    Parameters
    ----------
    k1, k2 : float
        Primary and secondary stiffness, N/m.
    xs : float
        Knot, m (``xs >= xd``: the spring is linear in the window).
    xd : float
        Normalising displacement, m (Eq. 3; usually the window's max ``|x|``).
    order : int
        Highest odd order.

    Returns
    -------
    ndarray
        ``a_1, a_3, ..., a_order`` in N (Eq. 13 with Eqs. 4 and 5).

    Examples
    --------
    Table 1's theoretical row (Sec. 5.1 spring, ``xd = 6.0101e-4`` m):

    >>> import numpy as np
    >>> np.round(theoretical_coefficients(330e3, 1.5e6, 4e-4, 6.0101e-4, 11), 2)
    array([303.17, 127.07,  32.83, -32.15, -11.3 ,  17.66])
    """
    eta_s, r1, r2 = normalize(k1, k2, xs, xd)
    return theoretical_coefficients_normalized(r1, r2, eta_s, order)


def pwl_normalized_energy(r1, r2, eta_s) -> float:
    """``int_{-1}^{1} y(eta)^2 d eta`` of Eq. (4), in N^2 (the denominator of Eq. 15)."""
    e = min(float(eta_s), 1.0)
    d = r1 - r2
    half = r1 * r1 * e ** 3 / 3.0 + r2 * r2 * (1 - e ** 3) / 3.0 \
        + r2 * d * e * (1 - e * e) + d * d * e * e * (1 - e)
    return 2.0 * half


def fitness_indicator(r1, r2, eta_s, n: int) -> float:
    """Fitness indicator FI(n) of Eq. (15) of the exact n-th order Legendre series.

    By orthogonality (Eq. 8) ``int (S_n - y)^2 = int y^2 - sum_i 2 a_i^2 / (2i + 1)``, so
    ``FI(n) = sum_{i <= n} 2 a_i^2 / (2i + 1) / int y^2``, with the exact ``a_i`` of Eq. (13).
    """
    order = n if n % 2 == 1 else n - 1
    if order < 1:
        return 0.0
    a = theoretical_coefficients_normalized(r1, r2, eta_s, order)
    w = 2.0 / (2 * odd_orders(order) + 1)
    energy = pwl_normalized_energy(r1, r2, eta_s)
    if energy == 0:
        return 1.0
    return float(np.sum(w * a * a) / energy)


def series_fitness(coefficients, r1, r2, eta_s) -> float:
    """Eq. (15) for an arbitrary odd series (e.g. identified coefficients) against Eq. (4).

    ``int (S - y)^2 = sum 2 a_i^2/(2i+1) - 2 sum 2 a_i b_i/(2i+1) + int y^2`` where ``b_i`` are
    the exact coefficients of ``y``; closed form, no quadrature.

    Parameters
    ----------
    coefficients : array_like
        ``a_1, a_3, ...`` of the series, N.
    r1, r2, eta_s : float
        The normalised PWL function to compare with.
    """
    return _series_fitness(np.asarray(coefficients, dtype=float).ravel().tolist(), r1, r2, eta_s)


def _series_fitness(a: list, r1, r2, eta_s) -> float:
    """:func:`series_fitness` of a list of floats (scalar arithmetic)."""
    order = 2 * len(a) - 1
    b = _theoretical_coefficients_list(r1, r2, eta_s, order)
    saa = sab = 0.0
    for wi, ai, bi in zip(_orthogonality_weights(order), a, b):
        wa = wi * ai
        saa += wa * ai
        sab += wa * bi
    energy = pwl_normalized_energy(r1, r2, eta_s)
    err = saa - 2 * sab + energy
    if energy == 0:
        return 1.0 if err == 0 else -np.inf
    return 1.0 - max(err, 0.0) / energy
