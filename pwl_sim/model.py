"""Equations of motion of a lumped system with PWL springs, built from a system description.

For DOF displacements ``x`` (m), velocities ``v`` (m/s) and the external forces ``u`` (N, one per
DOF, zero at unforced DOFs), with the signed incidence matrix ``B`` (links x DOFs) of
:meth:`pwl_identifier.system.SystemDescription.incidence`::

    delta = B @ x,   delta_dot = B @ v                      (link relative motion, m, m/s)
    f_link = f_spring(delta) + c * delta_dot                (N; f_spring from Eq. 1 or k * delta)
    M a = u - B.T @ f_link                                  (Eq. 22 / Eq. 27 of Cao et al.)

A linear link of stiffness ``k`` is stored as a PWL link with ``k1 = k2 = k`` (and ``xs = 0``),
for which Eq. (1) reduces to ``k * delta``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwl_identifier.pwl import pwl_force
from pwl_identifier.system import SystemDescription

__all__ = ['Model', 'potential_energy']


@dataclass(frozen=True)
class Model:
    """The numeric equations of motion (arrays in description order, SI units).

    Attributes
    ----------
    m : ndarray, shape (n,)
        Masses, kg.
    B : ndarray, shape (L, n)
        Signed incidence matrix (``delta = B @ x``).
    c, k1, k2, xs : ndarray, shape (L,)
        Damping (N s/m), primary / secondary stiffness (N/m) and knot (m) of each link
        (linear links: ``k1 = k2 = k``, ``xs = 0``).
    pwl : ndarray of bool, shape (L,)
        Which links are piecewise linear (the others are linear).
    forced : ndarray of int, shape (n_forced,)
        DOF index of each forced DOF, in ``desc.forced`` order.
    """

    m: np.ndarray
    B: np.ndarray
    c: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    xs: np.ndarray
    pwl: np.ndarray
    forced: np.ndarray

    @classmethod
    def from_description(cls, desc: SystemDescription) -> 'Model':
        """Arrays from ``desc`` and its true values (``desc.require_truth()``).

        Raises
        ------
        pwl_identifier.system.DescriptionError
            Naming the first missing true value.
        """
        truth = desc.require_truth('the simulator')
        m = np.array([truth[f'{d}.m'] for d in desc.dofs], dtype=float)
        c, k1, k2, xs, pwl = [], [], [], [], []
        for link in desc.links:
            c.append(truth[f'{link.name}.c'])
            if link.is_pwl:
                k1.append(truth[f'{link.name}.k1'])
                k2.append(truth[f'{link.name}.k2'])
                xs.append(truth[f'{link.name}.xs'])
            else:
                k1.append(truth[f'{link.name}.k'])
                k2.append(truth[f'{link.name}.k'])
                xs.append(0.0)
            pwl.append(link.is_pwl)
        forced = np.array([desc.dof_index(d) for d in desc.forced], dtype=int)
        return cls(m, desc.incidence(), np.array(c, float), np.array(k1, float),
                   np.array(k2, float), np.array(xs, float), np.array(pwl, bool), forced)

    # ------------------------------------------------------------------ sizes
    @property
    def n_dofs(self) -> int:
        return self.m.size

    @property
    def n_links(self) -> int:
        return self.c.size

    @property
    def n_forced(self) -> int:
        return self.forced.size

    # ------------------------------------------------------------------ forces
    def spring_force(self, delta):
        """Spring force of every link, N, for relative displacements ``delta`` (..., L)."""
        return pwl_force(delta, self.k1, self.k2, self.xs)

    def link_force(self, x, v):
        """Spring plus damper force of every link, N, shape (..., L)."""
        x = np.asarray(x, float)
        v = np.asarray(v, float)
        return self.spring_force(x @ self.B.T) + self.c * (v @ self.B.T)

    def full_force(self, u_forced):
        """External force on every DOF (..., n) from the forced DOFs' forces (..., n_forced)."""
        u_forced = np.asarray(u_forced, float)
        out = np.zeros(u_forced.shape[:-1] + (self.n_dofs,))
        out[..., self.forced] = u_forced
        return out

    def acceleration(self, x, v, u_forced):
        """Acceleration from the equation of motion, m/s^2, shape (..., n).

        ``a = (u - B.T @ (f(B x) + c B v)) / m``: what an accelerometer on each mass measures.
        """
        return (self.full_force(u_forced) - self.link_force(x, v) @ self.B) / self.m

    def residual(self, x, v, a, u_forced):
        """``m a + B.T (f(Bx) + c Bv) - u`` per DOF, N, shape (..., n): zero on exact data."""
        return self.m * np.asarray(a, float) + self.link_force(x, v) @ self.B \
            - self.full_force(u_forced)

    def energy(self, x, v):
        """Kinetic plus spring potential energy, J, shape (...,)."""
        x = np.asarray(x, float)
        v = np.asarray(v, float)
        kinetic = 0.5 * np.sum(self.m * v * v, axis=-1)
        return kinetic + np.sum(potential_energy(x @ self.B.T, self.k1, self.k2, self.xs), axis=-1)

    # ------------------------------------------------------------------ frequencies
    def max_natural_frequency(self) -> float:
        """Highest undamped natural frequency over all spring branches, rad/s.

        The stiffness matrix ``B.T diag(k) B`` grows with every ``k``, so the largest eigenvalue of
        ``M^-1 K`` over all branch combinations is the one with ``k = max(k1, k2)`` per link.
        """
        k = np.maximum(self.k1, self.k2)
        K = self.B.T @ (k[:, None] * self.B)
        s = 1.0 / np.sqrt(self.m)
        lam = np.linalg.eigvalsh(s[:, None] * K * s[None, :])
        return float(np.sqrt(max(lam.max(), 0.0)))


def potential_energy(delta, k1, k2, xs):
    """Potential energy of a symmetric PWL spring (integral of Eq. 1), J.

    ``k1 delta^2 / 2`` inside ``|delta| <= xs``; outside
    ``k1 xs^2 / 2 + k1 xs (|delta| - xs) + k2 (|delta| - xs)^2 / 2``.
    """
    delta = np.asarray(delta, float)
    a = np.abs(delta)
    inner = np.minimum(a, xs)
    outer = a - inner
    return 0.5 * k1 * inner ** 2 + k1 * inner * outer + 0.5 * k2 * outer ** 2
