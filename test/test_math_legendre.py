import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from numpy.polynomial import legendre as npleg
from scipy.integrate import quad

from pwl_identifier import (fitness_indicator, legendre_odd_basis, pwl_force, series_fitness,
                            theoretical_coefficients)
from pwl_identifier.method.legendre import theoretical_coefficients_normalized


def quad_coefficient(k1, k2, xs, xd, n):
    """Eq. (13) by numerical quadrature, split at the knots."""
    c = np.zeros(n + 1)
    c[n] = 1.0
    e = min(xs / xd, 1.0)
    f = lambda eta: pwl_force(eta * xd, k1, k2, xs) * npleg.legval(eta, c)  # noqa: E731
    edges = [-1.0, -e, e, 1.0]
    return (2 * n + 1) / 2 * sum(quad(f, a, b, epsabs=1e-15, epsrel=1e-12, limit=200)[0]
                                 for a, b in zip(edges[:-1], edges[1:]) if b > a)


def test_table1_theoretical_row():
    # Table 1, Sec. 5.1 spring seen in [-xd, xd], xd = 6.0101e-4 m.
    a = theoretical_coefficients(330e3, 1.5e6, 4e-4, 6.0101e-4, 11)
    assert np.round(a, 2).tolist() == [303.17, 127.07, 32.83, -32.15, -11.30, 17.66]


def test_table3_theoretical_row_matches_its_xd():
    # Table 3's theoretical row differs from Table 1's only through xd; find the xd it implies
    # from a1 and check the other coefficients follow (a consistency check of Eq. 13).
    from scipy.optimize import brentq
    xd = brentq(lambda x: theoretical_coefficients(330e3, 1.5e6, 4e-4, x, 1)[0] - 303.26,
                5.9e-4, 6.1e-4)
    a = theoretical_coefficients(330e3, 1.5e6, 4e-4, xd, 11)
    assert np.allclose(a, [303.26, 127.12, 32.81, -32.17, -11.28, 17.67], atol=0.011)


# quad may warn that rounding limits its own error estimate; the comparison below is the check
@pytest.mark.filterwarnings('ignore::scipy.integrate.IntegrationWarning')
@settings(max_examples=40, deadline=None)
@given(k1=st.floats(0, 5e6), k2=st.floats(0, 5e6), eta_s=st.floats(0.02, 1.3),
       n=st.sampled_from([1, 3, 5, 7, 9, 11, 13]))
def test_closed_form_matches_quadrature_of_eq13(k1, k2, eta_s, n):
    xd = 1e-3
    a = theoretical_coefficients(k1, k2, eta_s * xd, xd, n)[-1]
    ref = quad_coefficient(k1, k2, eta_s * xd, xd, n)
    assert a == pytest.approx(ref, rel=1e-9, abs=1e-9 * max(k1, k2, 1.0) * xd)


@given(eta_s=st.floats(0.01, 0.99), d=st.floats(-1e3, 1e3))
def test_eqs_17_18_as_printed(eta_s, d):
    r2 = 100.0
    a = theoretical_coefficients_normalized(r2 + d, r2, eta_s, 5)
    assert a[1] == pytest.approx(-7 / 8 * d * eta_s * (1 - eta_s ** 2) ** 2, abs=1e-9)
    a5 = 11 / 16 * d * eta_s * (1 - 3 * eta_s ** 2) * (1 - eta_s ** 2) ** 2
    assert a[2] == pytest.approx(a5,
                                 abs=1e-9)


def test_eq14_as_printed_lacks_the_2n_plus_1_factor():
    # Eq. (14) as printed: a_{2k+1} = (r1 - r2) int_{eta_s}^1 (eta_s - eta) P_{2k+1}; it is off by
    # exactly (2n + 1) from Eq. (13).
    r1, r2, e = 198.0, 900.0, 0.6
    for n in (3, 5, 7, 9):
        c = np.zeros(n + 1)
        c[n] = 1.0
        printed = (r1 - r2) * quad(lambda x: (e - x) * npleg.legval(x, c), e, 1)[0]
        exact = theoretical_coefficients_normalized(r1, r2, e, n)[-1]
        assert exact == pytest.approx((2 * n + 1) * printed, rel=1e-10)
        assert exact != pytest.approx(printed, rel=0.1)


def test_linear_spring_has_only_a1():
    a = theoretical_coefficients(1e3, 1e3, 0.3, 1.0, 9)
    assert a[0] == pytest.approx(1e3)
    assert np.allclose(a[1:], 0, atol=1e-10)
    # Knot outside the window: linear with k1.
    a = theoretical_coefficients(1e3, 5e3, 2.0, 1.0, 9)
    assert a[0] == pytest.approx(1e3) and np.allclose(a[1:], 0, atol=1e-10)


@pytest.mark.parametrize('order', [1, 9, 15, 17, 21])
def test_basis_matches_numpy_legendre(order):
    eta = np.linspace(-1, 1, 101)
    P = legendre_odd_basis(eta, order)
    assert P.shape == (101, (order + 1) // 2)
    for j, n in enumerate(range(1, order + 1, 2)):
        c = np.zeros(n + 1)
        c[n] = 1
        assert np.allclose(P[:, j], npleg.legval(eta, c), atol=1e-13)


def test_fitness_indicator_increases_to_one_fig3():
    r1, r2, e = 330e3 * 6e-4, 1.5e6 * 6e-4, 4e-4 / 6e-4
    fi = [fitness_indicator(r1, r2, e, n) for n in range(1, 40, 2)]
    assert all(b >= a - 1e-15 for a, b in zip(fi, fi[1:]))
    assert 0.9 < fi[0] < fi[4] < 1.0 and fi[-1] > 0.9999
    # The exact series' FI equals the closed-form FI of any series with those coefficients.
    a = theoretical_coefficients_normalized(r1, r2, e, 9)
    fi9 = fitness_indicator(r1, r2, e, 9)
    assert series_fitness(a, r1, r2, e) == pytest.approx(fi9, rel=1e-12)
    assert series_fitness(a * 1.1, r1, r2, e) < fitness_indicator(r1, r2, e, 9)


@pytest.mark.parametrize('order', [0, 2, -1, 1.5, True, 'nine'])
def test_invalid_order(order):
    with pytest.raises((ValueError, TypeError)):
        theoretical_coefficients(1.0, 2.0, 0.5, 1.0, order)


def test_odd_power_to_legendre_is_cached_and_read_only(monkeypatch):
    # Issue 10 P1: without the cache every design-matrix build re-derived the constants with
    # numpy's leg2poly (one SDOF window 4-5x slower). Count the derivations over many builds.
    from pwl_identifier.method import legendre as leg
    calls = []
    real = leg.npleg.leg2poly
    monkeypatch.setattr(leg.npleg, 'leg2poly', lambda c: calls.append(1) or real(c))
    leg._odd_power_to_legendre.cache_clear()
    eta = np.linspace(-1, 1, 50)
    first = legendre_odd_basis(eta, 9)
    n_first = len(calls)
    for _ in range(20):
        np.testing.assert_array_equal(legendre_odd_basis(eta, 9), first)
    assert len(calls) == n_first == 5
    C = leg._odd_power_to_legendre(9)
    assert C is leg._odd_power_to_legendre(9)
    assert not C.flags.writeable
    with pytest.raises(ValueError):
        C[0, 0] = 2.0
    np.testing.assert_array_equal(legendre_odd_basis(eta, 9), first)
