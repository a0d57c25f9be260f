"""Knot crossings: RK4 substeps split where the motion crosses a knot (:mod:`pwl_sim.integrate`).

A substep in which the motion leaves its branch region (:mod:`pwl_sim.regions`) is split at the
crossing: its time is found on the cubic Hermite interpolant of the substep (an error ``e`` in
it costs only ``O(e^2)``, the two branches' fields agreeing on the knot), RK4 steps to it on the
old branch's field and on from it on the new one's (the force between the fine-grid points
being the quadratic through the substep's three force values). This keeps RK4's fourth order,
which the kink otherwise cuts to about two.

The work is per crossing, so it is kept to a few small products: an RK4 step of any size
``tau`` from any time ``t`` in the substep, on a region's field with the quadratic force, is a
polynomial in ``(tau, t)`` whose matrices are precomputed per region (one matrix-vector product
and one dot with the 18 powers ``tau^p t^q``; from ``_DIRECT_STEP_DOFS`` DOFs on, RK4's four
stages directly: the same step, to rounding, without a polynomial form to build); the states
come with their PWL links' deltas and rates; the Hermite check is scalar arithmetic per bound,
with the cubic's Bezier control values rejecting most bounds and, otherwise, the exact first
exceedance (the cubic's monotone pieces, safeguarded Newton), so that a brief excursion past a
knot between any two points of the step is seen.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .regions import P_T, P_TAU, RegionMaps

__all__ = ['KnotStepper', 'first_crossing', 'first_exceedance']


class KnotStepper:
    """Located RK4 substeps across knots.

    Parameters
    ----------
    h : float
        The RK4 step, s.
    n_state, n_forced : int
        ``2n`` and the number of forced DOFs.
    P2 : ndarray, shape (2 Lp, 2n)
        The PWL links' deltas and rates from a state (:class:`~pwl_sim.regions.RegionTables`).
    G : ndarray, shape (2n, n_forced)
        The forces' place in the field.
    region_maps : callable
        The tables of a region from its key (the integrator's cache: composite maps, or the
        fields at many DOFs).
    max_crossings : int, optional
        Crossings located in one substep at most; the rest of the substep is then one step on
        the last region's field.
    """

    def __init__(self, h: float, n_state: int, n_forced: int, P2: np.ndarray, G: np.ndarray,
                 region_maps: Callable[[tuple], RegionMaps], max_crossings: int = 8):
        self.h, self.n_state, self.nf = h, n_state, n_forced
        self._P2, self._G = P2, G
        self._next = region_maps
        self._max_crossings = max_crossings
        # the polynomial step's [1, y, u0, uh, u1]
        self._w = np.zeros(1 + n_state + 3 * n_forced)
        self._w[0] = 1.0

    def step(self, y, y1, maps, u):
        """One substep across knots: RK4 on the smooth field of the current branch region up to
        the first knot crossing (located on the cubic Hermite interpolant of the step), then on
        to the next region; returns the state and the region it ends in.

        ``y`` and ``y1`` are the states at the substep's start and (RK4 on this region's
        field) end; ``u`` the substep's forces at its start, middle and end. The crossing time
        needs little precision: both regions' fields agree on the knot, so an error e in it
        costs O(e^2) in the state.
        """
        h, N = self.h, self.n_state
        self._w[1 + N:] = u
        P2 = self._P2
        dl0, dl1 = np.dot(P2, y).tolist(), np.dot(P2, y1).tolist()
        t = 0.0
        for it in range(self._max_crossings):
            rem = h - t
            if it:
                ya = self.poly_step(maps, y, t, rem)
                y1, dl1 = ya[:N], ya[N:].tolist()
            if not maps.nr:
                return y1, maps.region
            hit = first_crossing(maps, dl0, dl1, rem)
            if hit is None:
                return y1, maps.region
            s_star, c = hit
            tau = s_star * rem
            if tau > 0:
                ya = self.poly_step(maps, y, t, tau)
                y, dl0 = ya[:N], ya[N:].tolist()
                t += tau
            region = list(maps.region)
            region[maps.flip_link[c]] = maps.flip_to[c]
            maps = self._next(tuple(region))
        return self.poly_step(maps, y, t, h - t)[:N], maps.region

    def poly_step(self, maps, y, t, tau):
        """RK4 step of size ``tau`` from local time ``t`` of the substep on the region's field
        (the force in ``self._w``), from the polynomial form (see
        :class:`~pwl_sim.regions.RegionMaps`); returns the state and its PWL links' deltas and
        rates. At many DOFs (no polynomial form built), from RK4's four stages directly."""
        if maps.F3 is None:
            return self.stage_step(maps, y, t, tau)
        w = self._w
        w[1:1 + self.n_state] = y
        t2 = t * t
        p2 = tau * tau
        p3 = p2 * tau
        p4 = p3 * tau
        p5 = p4 * tau
        coef = [1.0, t, t2, tau, tau * t, tau * t2, p2, p2 * t, p2 * t2, p3, p3 * t, p3 * t2,
                p4, p4 * t, p4 * t2, p5, p5 * t, p5 * t2]      # tau^p t^q, p < 6, q < 3
        return np.dot(coef, np.dot(maps.F3, w).reshape(P_TAU * P_T, -1))

    def stage_step(self, maps, y, t, tau):
        """:meth:`poly_step` from the stages ``k1 = A y + d(0)``, ``k2,3 = A (y + tau/2
        k1,2) + d(tau/2)``, ``k4 = A (y + tau k3) + d(tau)``, ``d(s) = g + G u(t + s)`` with the
        substep's quadratic force ``u``: the same RK4 step, O(n^2) per call and nothing to
        build per region."""
        N, nf, h = self.n_state, self.nf, self.h
        A = maps.A
        if nf:
            u0, uh, u1 = self._w[1 + N:].reshape(3, nf)
            q1 = (-3.0 * u0 + 4.0 * uh - u1) / h
            q2 = (2.0 * u0 - 4.0 * uh + 2.0 * u1) / (h * h)
            s = np.array([t, t + 0.5 * tau, t + tau])[:, None]
            d = np.dot(u0 + s * (q1 + s * q2), self._G.T) + maps.g
        else:
            d = np.broadcast_to(maps.g, (3, N))
        k1 = np.dot(A, y) + d[0]
        k2 = np.dot(A, y + (0.5 * tau) * k1) + d[1]
        k3 = np.dot(A, y + (0.5 * tau) * k2) + d[1]
        k4 = np.dot(A, y + tau * k3) + d[2]
        y1 = y + (tau / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        return np.concatenate([y1, np.dot(self._P2, y1)])


def first_crossing(maps, dl0, dl1, rem):
    """First time (fraction ``s`` of ``rem``) at which a bound's cubic Hermite interpolant
    over a step of ``rem`` seconds exceeds its slack: ``(s, row)``, the lowest row on ties,
    or None. ``dl0``, ``dl1``: the PWL links' deltas and then their rates at the step's
    start and end (lists)."""
    nl = len(dl0) // 2
    link, sign, bnd, tol, band = maps.flip_link, maps.sign, maps.bnd, maps.tol, maps.band
    best, row = 2.0, -1
    for c in range(maps.nr):
        tc = tol[c]
        j, sg = link[c], sign[c]
        a0 = sg * dl0[j] - bnd[c]
        a1 = sg * dl0[nl + j] * rem
        if a0 > tc:
            # past the bound at the start: crossing now, unless by no more than the
            # interpolation error of the step that just reached a knot, heading inside
            if a1 >= 0.0 or a0 > band[c]:
                return 0.0, c
            a0 = tc
        a2 = sg * dl1[j] - bnd[c]
        a3 = sg * dl1[nl + j] * rem
        # p = a0 h00 + a1 h10 + a2 h01 + a3 h11 is at most its Bezier control values
        if max(a0, a2, a0 + a1 / 3.0, a2 - a3 / 3.0) <= tc:
            continue
        s = first_exceedance(a0 - tc, a1, a2 - tc, a3)
        if s is not None and s < best:
            best, row = s, c
    return None if row < 0 else (best, row)


def first_exceedance(e0, a1, e2, a3):
    """First ``s`` in (0, 1] where ``e0 h00 + a1 h10 + e2 h01 + a3 h11`` (a cubic Hermite, shifted
    by its slack) is positive, given ``e0 <= 0``; None if it stays <= 0.

    The cubic ``e0 + a1 s + g s^2 + d s^3`` is split at its critical points into monotone
    pieces; in the first piece that ends positive, safeguarded Newton finds the root.
    """
    g = 3.0 * (e2 - e0) - 2.0 * a1 - a3
    d = 2.0 * (e0 - e2) + a1 + a3
    piece = _first_rising_piece(e0, a1, e2, g, d)
    if piece is None:
        return None
    return _monotone_root(e0, a1, g, d, *piece)


def _critical_points(a1, g, d):
    """The critical points of ``e0 + a1 s + g s^2 + d s^3`` in (0, 1), ascending."""
    if d != 0.0:
        disc = g * g - 3.0 * d * a1
        if disc > 0.0:
            q = -(g + math.copysign(math.sqrt(disc), g))
            return sorted(x for x in ((q / (3.0 * d)), (a1 / q if q != 0.0 else 2.0))
                          if 0.0 < x < 1.0)
    elif g != 0.0:
        x = -a1 / (2.0 * g)
        if 0.0 < x < 1.0:
            return [x]
    return []


def _first_rising_piece(e0, a1, e2, g, d):
    """``(lo, f_lo, hi, f_hi)`` of the first monotone piece of the cubic that ends positive
    (``f(lo) <= 0 < f(hi)``), or None."""
    lo, f_lo = 0.0, e0
    for hi in _critical_points(a1, g, d) + [1.0]:
        f_hi = e2 if hi == 1.0 else e0 + hi * (a1 + hi * (g + hi * d))
        if f_hi > 0.0:
            return lo, f_lo, hi, f_hi
        lo, f_lo = hi, f_hi
    return None


def _monotone_root(e0, a1, g, d, lo, f_lo, hi, f_hi):
    """The root of the cubic in ``[lo, hi]`` where it is monotone, ``f(lo) <= 0 < f(hi)``:
    safeguarded Newton from the secant's point."""
    s = lo - f_lo * (hi - lo) / (f_hi - f_lo)
    for _ in range(50):
        f = e0 + s * (a1 + s * (g + s * d))
        if f > 0.0:
            hi = s
        else:
            lo = s
        fp = a1 + s * (2.0 * g + 3.0 * d * s)
        s_new = s - f / fp if fp > 0.0 else 0.5 * (lo + hi)
        if not lo <= s_new <= hi:
            s_new = 0.5 * (lo + hi)
        if abs(s_new - s) <= 1e-12:
            return s_new
        s = s_new
    return s
