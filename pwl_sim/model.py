"""Equations of motion of a lumped system with PWL springs, built from a system description.

For DOF displacements ``x`` (m), velocities ``v`` (m/s) and the external forces ``u`` (N, one per
DOF, zero at unforced DOFs), with the signed incidence matrix ``B`` (links x DOFs) of
:meth:`pwl_identifier.method.system.SystemDescription.incidence`::

    delta = B @ x,   delta_dot = B @ v                      (link relative motion, m, m/s)
    f_link = f_spring(delta) + c * delta_dot                (N; f_spring of the link's type)
    M a = u - B.T @ f_link                                  (Eq. 22 / Eq. 27 of Cao et al.)

Every spring is asked of its type (:mod:`pwl_identifier.method.springs`): its force ``f(delta)``
(Eq. 1 for a PWL spring) and its pieces, the force as a piecewise-affine function (breakpoints, and
a slope and an offset per piece), from which the integrator builds its branch regions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwl_identifier.method.system import SystemDescription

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
    c : ndarray, shape (L,)
        Damping of each link, N s/m.
    forced : ndarray of int, shape (n_forced,)
        DOF index of each forced DOF, in ``desc.forced`` order.
    breaks, slopes, offsets : tuple of tuples, one per link
        Each link's force as a piecewise-affine function (its spring type's
        :meth:`~pwl_identifier.method.springs.SpringType.pieces`): ascending breakpoints (m), and
        ``f = slopes[j] delta + offsets[j]`` on piece ``j`` (N/m, N).
    groups : tuple
        ``(spring type, link indices, parameters)`` per spring type: the force of its links,
        vectorised (parameters as arrays over the links).
    """

    m: np.ndarray
    B: np.ndarray
    c: np.ndarray
    forced: np.ndarray
    breaks: tuple
    slopes: tuple
    offsets: tuple
    groups: tuple

    @classmethod
    def from_description(cls, desc: SystemDescription) -> 'Model':
        """Arrays from ``desc`` and its true values (``desc.require_truth()``).

        Raises
        ------
        pwl_identifier.method.system.DescriptionError
            Naming the first missing true value.
        """
        truth = desc.require_truth('the simulator')
        m = np.array([truth[f'{d}.m'] for d in desc.dofs], dtype=float)
        c = np.array([truth[f'{link.name}.c'] for link in desc.links], dtype=float)
        params = [{k: float(truth[f'{link.name}.{k}']) for k in link.type.parameters}
                  for link in desc.links]
        pieces = [tuple(tuple(float(v) for v in part) for part in link.type.pieces(p))
                  for link, p in zip(desc.links, params)]
        forced = np.array([desc.dof_index(d) for d in desc.forced], dtype=int)
        return cls(m, desc.incidence(), c, forced, tuple(p[0] for p in pieces),
                   tuple(p[1] for p in pieces), tuple(p[2] for p in pieces),
                   _groups(desc, params))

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
        delta = np.asarray(delta, float)
        if len(self.groups) == 1:
            spring, _, values = self.groups[0]
            return spring.force(delta, values)
        out = np.empty(delta.shape)
        for spring, idx, values in self.groups:
            out[..., idx] = spring.force(delta[..., idx], values)
        return out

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
        delta = x @ self.B.T
        potential = np.zeros(delta.shape[:-1])
        for spring, idx, values in self.groups:
            for j, lk in enumerate(idx.tolist()):
                p = {k: float(v[j]) for k, v in values.items()}
                potential = potential + spring.energy(delta[..., lk], p)
        return kinetic + potential

    # ------------------------------------------------------------------ frequencies
    def max_natural_frequency(self) -> float:
        """Highest undamped natural frequency over all spring branches, rad/s.

        The stiffness matrix ``B.T diag(k) B`` grows with every ``k``, so the largest eigenvalue of
        ``M^-1 K`` over all branch combinations is the one with the largest slope of every
        link's force (PWL: ``max(k1, k2)``).
        """
        k = np.array([max(s) for s in self.slopes])
        K = self.B.T @ (k[:, None] * self.B)
        s = 1.0 / np.sqrt(self.m)
        lam = np.linalg.eigvalsh(s[:, None] * K * s[None, :])
        return float(np.sqrt(max(lam.max(), 0.0)))


def _groups(desc: SystemDescription, params: list) -> tuple:
    """``(spring type, link indices, parameters as arrays over them)`` per spring type."""
    groups = []
    for kind in dict.fromkeys(link.spring for link in desc.links):
        idx = [j for j, link in enumerate(desc.links) if link.spring == kind]
        spring = desc.links[idx[0]].type
        values = {k: np.array([params[j][k] for j in idx]) for k in spring.parameters}
        groups.append((spring, np.array(idx), values))
    return tuple(groups)


def potential_energy(delta, k1, k2, xs):
    """Potential energy of a symmetric PWL spring (integral of Eq. 1), J (its spring type's
    :meth:`~pwl_identifier.method.springs.PwlSpring.energy`)."""
    from pwl_identifier.method.springs import spring_type
    return spring_type('pwl').energy(delta, {'k1': k1, 'k2': k2, 'xs': xs})
