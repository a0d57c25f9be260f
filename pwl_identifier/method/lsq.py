"""Shared least-squares infrastructure of the estimators: the window as a :class:`Problem`,
the scaled QR solve, Eq. (26) and the residual of the physical model.

:mod:`pwl_identifier.method.dpe` (Step 1), :mod:`pwl_identifier.method.exact` (the exact basis),
:mod:`pwl_identifier.method.polish`, :mod:`pwl_identifier.method.baseline` and the noise-aware fit
import it; it imports none of them.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.linalg import lapack

from pwl_identifier.method.data import IdentificationError, SampleData
from pwl_identifier.method.springs import resolve
from pwl_identifier.method.system import SystemDescription

__all__ = ['Problem', 'solve_scaled', 'RCOND', 'mse_percent', 'mse_from_ss', 'residual_ss',
           'link_models', 'sequential_order']

#: Smallest singular value ratio of the scaled design matrix accepted as full rank.
RCOND = 1e-12


class Problem:
    """Validated window data in the form the estimators use.

    The four channels are copied once into one float64 Fortran-order buffer (columns: forces,
    accelerations, velocities, displacements); the attributes are views of it. One
    column-sum pass over the buffer gives both the NaN/Inf test and the means of the variances.

    Attributes
    ----------
    acc, vel, disp : ndarray, shape (n, n_dofs)
    u : ndarray, shape (n, n_dofs)
        External force per DOF (zero at unforced DOFs).
    delta, ddelta : ndarray, shape (n, n_links)
        Relative displacement and velocity of every link.
    abs_delta : ndarray, shape (n, n_links)
        ``|delta|``.
    xd : ndarray, shape (n_links,)
        Normalising displacement of every link, m.
    var_u, var_acc : ndarray, shape (n_dofs,)
        Population variances of the force (zero at unforced DOFs) and acceleration of every
        DOF: the references of Eq. (26).
    sdof : bool
        One DOF on one link to the ground (``delta = x``).
    """

    def __init__(self, data: SampleData, desc: SystemDescription, xd=None):
        # one DOF: scratch columns after [acc, vel, disp] for the residual's exact columns
        scratch = len(desc.links[0].type.exact_terms()) if desc.n_dofs == 1 else 0
        X, sums = _stack_channels(data, desc, scratch)
        D, F, L = desc.n_dofs, len(desc.forced), len(desc.links)
        self.desc = desc
        self.n = n = X.shape[0]
        self.B = B = desc.incidence()
        forced = [desc.dof_index(d) for d in desc.forced]
        force = X[:, :F]
        self.acc, self.vel = X[:, F:F + D], X[:, F + D:F + 2 * D]
        self.disp = X[:, F + 2 * D:F + 3 * D]
        # [acc, vel, disp, scratch] of a single DOF side by side (for the residual)
        self._work = X[:, F:] if scratch else None
        self._forced = [i in forced for i in range(D)]
        var = _variance(X[:, :F + D], sums[:F + D]).tolist()
        self._var_acc = var[F:]
        self._var_u = [0.0] * D
        for j, i in enumerate(forced):
            self._var_u[i] = var[j]
        if forced == list(range(D)):
            self.u = force
        else:
            self.u = np.zeros((n, D), order='F')
            self.u[:, forced] = force
        self.sdof = B.shape == (1, 1) and B[0, 0] == 1
        if self.sdof:
            self.delta, self.ddelta = self.disp, self.vel
        else:
            self.delta, self.ddelta = self.disp @ B.T, self.vel @ B.T
        self.abs_delta = np.abs(self.delta)
        if xd is None:
            self.xd = np.maximum.reduce(self.abs_delta, axis=0) if n else np.zeros(L)
        else:
            self.xd = np.array([xd[lk.name] for lk in desc.links] if isinstance(xd, dict)
                               else np.broadcast_to(xd, (L,)), dtype=float)
        self._check_excitation(forced)

    def _check_excitation(self, forced):
        desc = self.desc
        if not desc.forced:
            raise IdentificationError('no forced DOF: the force scale is not identifiable '
                                      "(list the DOFs with a measured force in 'forced')")
        if self.n < 2:
            raise IdentificationError(f'{self.n} samples: too few samples')
        for dof, i in zip(desc.forced, forced):
            if not self._var_u[i] > 0:
                what = 'zero' if not np.any(self.u[:, i]) else 'constant'
                raise IdentificationError(f'channel force of {dof!r} is {what}: no excitation')
        for link, xd in zip(desc.links, self.xd.tolist()):
            if not xd > 0:
                raise IdentificationError(
                    f'link {link.name!r}: relative displacement is zero (the link is not excited)')
        for dof, v in zip(desc.dofs, self._var_acc):
            if not v > 0:
                raise IdentificationError(
                    f'channel acceleration of {dof!r} is constant: its mass is not identifiable')

    def subsample(self, step: int) -> 'Problem':
        """Every ``step``-th sample (for coarse searches); ``xd`` stays the window's."""
        sub = object.__new__(Problem)
        sub.__dict__.update(self.__dict__)
        sl = slice(None, None, step)
        for name in ('acc', 'vel', 'disp', 'u', 'delta', 'ddelta', 'abs_delta'):
            setattr(sub, name, getattr(self, name)[sl])
        sub.n = sub.acc.shape[0]
        sub._work = None if self._work is None else self._work[sl]
        return sub

    @property
    def forced_mask(self) -> np.ndarray:
        """True at the forced DOFs, shape (n_dofs,)."""
        return np.array(self._forced, dtype=bool)

    @property
    def var_u(self) -> np.ndarray:
        return np.array(self._var_u)

    @property
    def var_acc(self) -> np.ndarray:
        return np.array(self._var_acc)

    def eta(self, lk: int) -> np.ndarray:
        return self.delta[:, lk] / self.xd[lk]


def _stack_channels(data: SampleData, desc: SystemDescription, scratch: int = 0):
    """The channels side by side, ``[force, acceleration, velocity, displacement, scratch]``
    (``scratch`` columns), and the column sums (without the scratch columns).

    Regular input (arrays of the right shapes, all finite) costs one copy and one summation
    pass; anything else goes through :meth:`SampleData.validated`, which names the problem.
    """
    D, F = desc.n_dofs, len(desc.forced)
    widths = (F, D, D, D)
    arrays = _regular_channels(data, widths)
    checked = arrays is None
    if checked:
        v = data.validated(desc)
        arrays = (v.force, v.acceleration, v.velocity, v.displacement)
    n = arrays[1].shape[0]
    X = np.empty((n, 3 * D + F + scratch), order='F')
    col = 0
    for arr, w in zip(arrays, widths):
        X[:, col:col + w] = arr
        col += w
    sums = np.add.reduce(X[:, :col], axis=0)
    # A NaN or Inf anywhere makes the sum of all samples non-finite (so may an overflow of
    # finite values: then validated() finds nothing wrong and the window goes on).
    if not checked and not math.isfinite(sum(sums.tolist())):
        data.validated(desc)
    return X, sums


def _regular_channels(data: SampleData, widths):
    """Force, acceleration, velocity and displacement as float arrays of shape (n, width),
    or None if any is missing or irregular."""
    out = []
    n = None
    for raw, w in zip((data.force, data.acceleration, data.velocity, data.displacement), widths):
        if raw is None:
            return None
        try:
            arr = np.asarray(raw, dtype=float)
        except (TypeError, ValueError):
            return None
        if arr.ndim == 1 and w == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[1] != w or (n is not None and arr.shape[0] != n):
            return None
        n = arr.shape[0]
        out.append(arr)
    return out


def solve_scaled(Ab: np.ndarray, names, what='window', overwrite=False):
    """Least squares by Householder QR of the augmented matrix ``[A, b]``.

    The QR factorisation is invariant to column scaling (``A S^-1 = Q (R S^-1)``), so the
    column norms ``s`` come from ``R`` and the scaled triangle ``R S^-1`` gives the condition
    number of the unit-norm-column design matrix, the rank test and the covariance, with no
    pass over ``A`` beyond the factorisation.

    Parameters
    ----------
    Ab : ndarray, shape (N, p + 1)
        Design matrix with the right-hand side as its last column.
    names : list of str
        Names of the ``p`` unknowns (for error messages).
    what : str
        What is solved (for error messages).
    overwrite : bool
        Let the factorisation overwrite ``Ab`` (Fortran-ordered: no copy).

    Returns
    -------
    beta : ndarray
        The solution.
    cov_unit : ndarray
        ``(A^T A)^-1``; times ``s^2 = RSS / (N - p)`` it is the covariance of ``beta``.
    cond : float
        2-norm condition number of the column-scaled design matrix.
    rss : float
        Residual sum of squares.

    Raises
    ------
    IdentificationError
        Too few equations, an all-zero regressor, or a rank-deficient design matrix (naming
        the columns of the null space).
    """
    N, p = Ab.shape[0], Ab.shape[1] - 1
    if N < p + 1:
        raise IdentificationError(
            f'{what}: {N} equations for {p} unknowns: too few samples (need more than {p})')
    # LAPACK directly: the wrappers cost more here.
    qr, _, _, info = lapack.dgeqrf(Ab, overwrite_a=overwrite)
    if info != 0:
        raise IdentificationError(f'{what}: QR factorisation failed (LAPACK info {info})')
    R = qr[:p, :p] * _upper_mask(p)
    qtb = qr[:p, p]
    rss = float(qr[p, p] ** 2)
    scale = np.sqrt(np.add.reduce(R * R, axis=0))
    if not all(s > 0 for s in scale.tolist()):
        _zero_regressor(scale, names, what)
    Rs = R / scale
    S = lapack.dgesdd(Rs, compute_uv=0)[1]
    s_max, s_min = float(S[0]), float(S[-1])
    if not s_min > RCOND * s_max:
        _rank_deficient(Rs, s_max, s_min, names, what)
    Rinv = lapack.dtrtri(Rs)[0]
    beta = (Rinv @ qtb) / scale
    cov_unit = (Rinv @ Rinv.T) / (scale[:, None] * scale)
    return beta, cov_unit, s_max / s_min, rss


def _zero_regressor(scale, names, what):
    """Raise the :class:`IdentificationError` naming the first all-zero column."""
    j = int(np.flatnonzero(~(scale > 0))[0])
    raise IdentificationError(f'{what}: the regressor of {names[j]!r} is identically zero')


def _rank_deficient(Rs, s_max, s_min, names, what):
    """Raise the :class:`IdentificationError` naming the columns of the null space of the
    column-scaled triangle ``Rs`` (at most three)."""
    null = np.abs(np.linalg.svd(Rs)[2][-1])
    involved = [names[j] for j in np.argsort(null)[::-1][:3] if null[j] > 0.1]
    raise IdentificationError(
        f'{what}: design matrix is rank deficient (condition number '
        f'{s_max / max(s_min, 1e-300):.3g}); linearly dependent: {", ".join(involved)}')


@lru_cache(maxsize=64)
def _upper_mask(p: int) -> np.ndarray:
    mask = np.triu(np.ones((p, p)))
    mask.setflags(write=False)
    return mask


def _variance(x: np.ndarray, sums=None) -> np.ndarray:
    """Population variance of every column (``sums``: the column sums, if known)."""
    n = max(x.shape[0], 1)
    d = x - (np.add.reduce(x, axis=0) if sums is None else sums) / n
    d *= d
    return np.add.reduce(d, axis=0) / n


def mse_percent(prob: Problem, dof_resid: np.ndarray, masses):
    """Eq. (26) per DOF equation and over all equations, in %, from the residuals
    ``dof_resid`` (n_dofs, n) and the identified masses; see :func:`mse_from_ss`."""
    ss = np.einsum('ij,ij->i', dof_resid, dof_resid).tolist()
    return mse_from_ss(prob, ss, np.asarray(masses, dtype=float).tolist())


def mse_from_ss(prob: Problem, ss, masses, by_dof=True):
    """Eq. (26) per DOF equation and over all equations, in %.

    ``ss`` are the residual sums of squares of the DOF equations (N^2), ``masses`` the
    identified masses (lists). The reference variance of a forced DOF's equation is that of its
    measured force (Eq. 26); an unforced DOF's equation balances no measured force, so its
    inertia force ``m_i a_i`` (with the identified mass) takes that place. Without ``by_dof``
    the per-DOF dict is None.
    """
    n = prob.n
    var = [vu if f else m * m * va
           for f, vu, m, va in zip(prob._forced, prob._var_u, masses, prob._var_acc)]
    vsum = sum(var)
    total = 100.0 * sum(ss) / (n * vsum) if vsum > 0 else math.inf
    if not by_dof:
        return total, None
    per = {d: (100.0 * e / (n * v) if v > 0 else math.inf)
           for d, e, v in zip(prob.desc.dofs, ss, var)}
    return total, per


def residual_ss(prob: Problem, masses, links) -> list:
    """Residual sum of squares of every DOF equation (Eq. 22) of the physical model, N^2.

    ``links`` holds per link ``(c, spring type, values)``: its damping and its spring's
    parameters (short keys, see :func:`link_models`); the force is the type's ``f(delta)``.
    """
    if prob.sdof:
        ((c, spring, values),) = links
        work = prob._work
        theta, knots = spring.exact_start(values)
        if work is not None and work.shape[1] == 3 + len(theta):
            # r = u - [a, v, x, exact columns] @ (m, c, 0, theta): one product
            _exact_columns(spring, prob.delta[:, 0], knots, work[:, 3:])
            r = prob.u[:, 0] - work @ np.array((masses[0], c, 0.0, *theta))
        else:
            r = prob.u[:, 0] - masses[0] * prob.acc[:, 0] - c * prob.ddelta[:, 0] \
                - spring.force(prob.delta[:, 0], values)
        return [float(r @ r)]
    f = np.empty_like(prob.delta)
    for lk, (c, spring, values) in enumerate(links):
        f[:, lk] = c * prob.ddelta[:, lk] + spring.force(prob.delta[:, lk], values)
    r = prob.u - prob.acc * masses - f @ prob.B
    return np.einsum('ij,ij->j', r, r).tolist()


def _exact_columns(spring, delta, knots, out):
    """A spring type's exact-basis columns at ``knots`` into ``out`` (n, n_terms)."""
    spring.exact_fixed_columns(delta, out)
    kc = spring.knot_columns if knots else ()
    if kc and spring._knot_slice is not None:
        spring.exact_knot_columns(delta, knots, out[:, spring._knot_slice])
    elif kc:
        buf = np.empty((delta.shape[0], len(kc)), order='F')
        spring.exact_knot_columns(delta, knots, buf)
        out[:, list(kc)] = buf


def link_models(desc: SystemDescription, params) -> list:
    """``(c, spring type, values)`` of every link from physical parameters ``params`` (the
    keys of ``IdentificationResult.to_dict``): a link that reports only the parameters of the
    type its own reduces to (a PWL link without a knot: ``k``) is modelled as that type."""
    out = []
    for link in desc.links:
        prefix = link.name + '.'
        values = {k[len(prefix):]: v for k, v in params.items() if k.startswith(prefix)}
        c = values.pop('c')
        out.append((c, resolve(link.spring, values), values))
    return out


def sequential_order(desc: SystemDescription):
    """Plan of the sequential scheme: [(dof index, [unknown link indices])...]."""
    known_links: set[int] = set()
    done: set[int] = set()
    plan = []
    B = desc.incidence()
    forced = {desc.dof_index(d) for d in desc.forced}
    while len(done) < desc.n_dofs:
        progress = False
        for i in range(desc.n_dofs):
            if i in done:
                continue
            touching = [lk for lk in range(len(desc.links)) if B[lk, i] != 0]
            has_known = i in forced or any(lk in known_links for lk in touching)
            if not has_known:
                continue
            unknown = [lk for lk in touching if lk not in known_links]
            plan.append((i, unknown))
            known_links.update(unknown)
            done.add(i)
            progress = True
            break
        if not progress:
            rest = [desc.dofs[i] for i in range(desc.n_dofs) if i not in done]
            raise IdentificationError(
                'sequential scheme cannot proceed: the equations of '
                f'{", ".join(rest)} have no measured force and no identified link (use '
                "scheme='joint')")
    return plan
