import math

import pytest
from hypothesis import given, settings, strategies as st

from pwl_identifier import LinkStatus, extract_pwl, theoretical_coefficients

stiff = st.floats(1e2, 1e7)


def check_round_trip(k1, k2, eta_s, xd=2e-3):
    a = theoretical_coefficients(k1, k2, eta_s * xd, xd, 5)
    ex = extract_pwl(a[0], a[1], a[2], xd)
    assert ex.status is LinkStatus.OK, ex
    scale = max(k1, k2)
    assert ex.xs == pytest.approx(eta_s * xd, rel=1e-9)
    assert abs(ex.k1 - k1) <= 1e-9 * scale
    assert abs(ex.k2 - k2) <= 1e-9 * scale


@settings(max_examples=200)
@given(k1=stiff, ratio=st.floats(1.05, 50), eta_s=st.floats(0.05, 0.95))
def test_round_trip_hardening(k1, ratio, eta_s):
    check_round_trip(k1, k1 * ratio, eta_s)


@settings(max_examples=200)
@given(k1=stiff, ratio=st.floats(0.02, 0.95), eta_s=st.floats(0.05, 0.95))
def test_round_trip_softening(k1, ratio, eta_s):
    check_round_trip(k1, k1 * ratio, eta_s)


@given(k2=stiff, eta_s=st.floats(0.05, 0.95))
def test_round_trip_dead_zone(k2, eta_s):
    check_round_trip(0.0, k2, eta_s)


@given(k1=stiff, eta_s=st.floats(0.05, 0.95))
def test_round_trip_saturation(k1, eta_s):
    check_round_trip(k1, 0.0, eta_s)


def test_sec51_spring():
    xs, k1, k2, status = extract_pwl(*theoretical_coefficients(330e3, 1.5e6, 4e-4, 6.0101e-4, 5),
                                     6.0101e-4)
    assert status.ok and status.code == 'ok'
    assert (xs, k1, k2) == pytest.approx((4e-4, 330e3, 1.5e6), rel=1e-12)


def test_table1_identified_rows_reproduce_table2():
    # Eqs. (19)-(21) applied to the printed identified coefficients of Table 1 give Table 2's
    # rows (to the precision the tables print).
    xd = 6.0101e-4
    rows = {9: ((303.28, 126.72, 32.01), (0.000399, 329919, 1489752)),
            11: ((302.96, 126.79, 31.61), (0.000398, 328866, 1485400))}
    for (a1, a3, a5), (xs, k1, k2) in rows.values():
        ex = extract_pwl(a1, a3, a5, xd)
        assert ex.xs == pytest.approx(xs, abs=1e-6)
        assert ex.k1 == pytest.approx(k1, rel=3e-3)
        assert ex.k2 == pytest.approx(k2, rel=3e-3)


@given(a1=st.floats(1, 1e6), xd=st.floats(1e-6, 1.0))
def test_linear_gives_status_and_a1_over_xd_never_nan(a1, xd):
    ex = extract_pwl(a1, 0.0, 0.0, xd)
    assert ex.status is LinkStatus.A3_INSIGNIFICANT and not ex.ok
    assert ex.xs is None
    assert ex.k1 == ex.k2 == ex.k == pytest.approx(a1 / xd)


def test_insignificant_a3_given_standard_error():
    ex = extract_pwl(300.0, 1.0, 0.2, 1e-3, se_a3=0.5)
    assert ex.status is LinkStatus.A3_INSIGNIFICANT and ex.k == pytest.approx(3e5)
    assert extract_pwl(300.0, 10.0, 2.0, 1e-3, se_a3=0.5).ok


def test_nonpositive_sqrt_argument():
    # a5 / a3 < -11/14 makes 1/3 + 14 a5 / (33 a3) <= 0.
    ex = extract_pwl(300.0, 10.0, -10.0, 1e-3)
    assert ex.status is LinkStatus.SQRT_ARGUMENT_NONPOSITIVE and ex.xs is None
    assert math.isfinite(ex.k1) and ex.k1 == ex.k2 == pytest.approx(3e5)


@given(a3=st.floats(1.0, 100.0))
def test_knot_outside_window(a3):
    # 1/3 + 14 a5/(33 a3) >= 1  <=>  a5 >= 22 a3 / 14.
    ex = extract_pwl(300.0, a3, 1.6 * a3, 1e-3)
    assert ex.status is LinkStatus.KNOT_OUTSIDE_WINDOW and ex.xs is None
    assert ex.k == pytest.approx(3e5)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_coefficients_raise(bad):
    with pytest.raises(ValueError, match='a3'):
        extract_pwl(1.0, bad, 1.0, 1.0)


@pytest.mark.parametrize('xd', [0.0, -1.0, math.nan])
def test_invalid_xd_raises(xd):
    with pytest.raises(ValueError, match='xd'):
        extract_pwl(1.0, 1.0, 1.0, xd)


@settings(max_examples=300)
@given(a1=st.floats(-1e6, 1e6), a3=st.floats(-1e6, 1e6), a5=st.floats(-1e6, 1e6),
       xd=st.floats(1e-6, 10))
def test_never_nan_never_unsupported_knot(a1, a3, a5, xd):
    ex = extract_pwl(a1, a3, a5, xd)
    assert all(math.isfinite(v) for v in (ex.k1, ex.k2, ex.k))
    if ex.ok:
        assert 0 < ex.xs < xd
    else:
        assert ex.xs is None and ex.k1 == ex.k2 == ex.k
