"""Step 1: direct parameter estimation (DPE) with Legendre-expanded PWL springs (Sec. 4.1).

For every DOF ``i`` (Eqs. 22 and 24, with the sign convention of :mod:`pwl_identifier.system`)

    m_i a_i + sum_l B[l, i] (c_l d(delta_l)/dt + sum_{k odd <= p} a_{l,k} P_k(delta_l / xd_l))
        = u_i

where ``delta = B x`` are the links' relative displacements and ``xd_l = max |delta_l|`` over the
window (Eq. 3), so that ``|eta| <= 1``. A linear link has the single term ``k_l delta_l``. The
unknowns — masses, damping coefficients and Legendre coefficients — enter linearly and are found
by least squares. Two schemes:

``'joint'``
    All DOF equations stacked into one least-squares problem (scale fixed by the measured
    forces).
``'sequential'``
    The paper's scheme for a chain forced at one end: solve the equation of a DOF whose force
    terms are partly known (the forced DOF first), substitute the identified link forces into
    the equations of its neighbours, and so on. Each equation is solved once, for its DOF's
    mass and the links not yet identified.

The least squares is solved by a Householder QR of the augmented design matrix ``[A, u]``
(:func:`solve_scaled`); the reported condition number is that of the design matrix with its
columns scaled to unit norm. Standard errors come from the least-squares covariance
``s^2 (A^T A)^-1``, ``s^2 = RSS / (N - n_unknowns)`` (for the sequential scheme, per equation,
without the uncertainty propagated from earlier steps).
"""
from __future__ import annotations

import math
import time
from functools import lru_cache

import numpy as np
from scipy.linalg import lapack

from .data import IdentificationError, SampleData
from .extraction import LinkStatus, PwlExtraction, extract_pwl
from .legendre import _check_order, _odd_basis, _series_fitness
from .pwl import pwl_force
from .result import IdentificationResult, LinkEstimate
from .system import SystemDescription

__all__ = ['identify', 'order_sensitivity', 'SCHEMES', 'ESTIMATORS', 'Problem', 'solve_scaled']

SCHEMES = ('joint', 'sequential')
#: Estimates :func:`identify` can give: ``'exact'`` (the exact-basis estimate, seeded by the
#: closed form) and ``'two_step'`` (the paper's closed form alone).
ESTIMATORS = ('exact', 'two_step')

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
        X, sums = _stack_channels(data, desc)
        D, F, L = desc.n_dofs, len(desc.forced), len(desc.links)
        self.desc = desc
        self.n = n = X.shape[0]
        self.B = B = desc.incidence()
        forced = [desc.dof_index(d) for d in desc.forced]
        force = X[:, :F]
        self.acc, self.vel = X[:, F:F + D], X[:, F + D:F + 2 * D]
        self.disp = X[:, F + 2 * D:F + 3 * D]
        # [acc, vel, disp, scratch] of a single DOF side by side (for the PWL residual)
        self._avdc = X[:, F:] if D == 1 else None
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
        sub._avdc = None if self._avdc is None else self._avdc[sl]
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


def _stack_channels(data: SampleData, desc: SystemDescription):
    """The channels side by side, ``[force, acceleration, velocity, displacement, scratch]``,
    and the column sums (without the scratch column).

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
    X = np.empty((n, 3 * D + F + 1), order='F')       # + a scratch column, left out below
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
        j = int(np.flatnonzero(~(scale > 0))[0])
        raise IdentificationError(f'{what}: the regressor of {names[j]!r} is identically zero')
    Rs = R / scale
    S = lapack.dgesdd(Rs, compute_uv=0)[1]
    s_max, s_min = float(S[0]), float(S[-1])
    if not s_min > RCOND * s_max:
        null = np.abs(np.linalg.svd(Rs)[2][-1])
        involved = [names[j] for j in np.argsort(null)[::-1][:3] if null[j] > 0.1]
        raise IdentificationError(
            f'{what}: design matrix is rank deficient (condition number '
            f'{s_max / max(s_min, 1e-300):.3g}); linearly dependent: {", ".join(involved)}')
    Rinv = lapack.dtrtri(Rs)[0]
    beta = (Rinv @ qtb) / scale
    cov_unit = (Rinv @ Rinv.T) / (scale[:, None] * scale)
    return beta, cov_unit, s_max / s_min, rss


@lru_cache(maxsize=64)
def _upper_mask(p: int) -> np.ndarray:
    mask = np.triu(np.ones((p, p)))
    mask.setflags(write=False)
    return mask


class _Columns:
    """Column layout of a DPE design for the masses of ``dofs`` and the unknowns of the links
    ``unknown`` (indices into ``dof_names`` and ``links``)."""

    def __init__(self, dof_names, links, order: int, dofs, unknown):
        self.names = []
        self.slices = {}
        for i in dofs:
            self.slices[('m', i)] = len(self.names)
            self.names.append(f'{dof_names[i]}.m')
        for lk in unknown:
            link = links[lk]
            start = len(self.names)
            self.names.append(f'{link.name}.c')
            if link.is_pwl:
                self.names.extend(f'{link.name}.a{k}' for k in range(1, order + 1, 2))
            else:
                self.names.append(f'{link.name}.k')
            self.slices[('l', lk)] = slice(start, len(self.names))


@lru_cache(maxsize=256)
def _columns(dof_names: tuple, links: tuple, order: int, dofs: tuple, unknown: tuple):
    """Cached :class:`_Columns` (shared: read only)."""
    return _Columns(dof_names, links, order, dofs, unknown)


def _link_block(prob: Problem, lk: int, order: int, out=None) -> np.ndarray:
    """Regressors of link ``l`` (n, ncol): ``[d(delta)/dt, P_1(eta), P_3(eta), ...]`` or
    ``[d(delta)/dt, delta]``; written into ``out`` when given."""
    link = prob.desc.links[lk]
    ncol = 1 + (order + 1) // 2 if link.is_pwl else 2
    block = np.empty((prob.n, ncol), order='F') if out is None else out
    if link.is_pwl:
        _odd_basis(prob.delta[:, lk], prob.xd[lk], order, block[:, 1:])     # P_k(delta / xd)
    else:
        block[:, 1] = prob.delta[:, lk]
    block[:, 0] = prob.ddelta[:, lk]
    return block


def _design(prob: Problem, order: int, dofs, links, blocks, rhs):
    """Augmented design ``[A, b]`` over the equations of ``dofs``, for the masses of ``dofs``
    and the unknowns of ``links``; ``rhs`` (len(dofs) * n,) is the right-hand side.

    ``blocks[l]`` is the regressor block of link ``l`` (:func:`_link_block`); a ``None`` entry
    is computed here and stored back (straight into ``[A, b]`` where the block is one
    contiguous run of columns).
    """
    desc = prob.desc
    cols = _columns(desc.dofs, desc.links, order, tuple(dofs), tuple(links))
    n, p = prob.n, len(cols.names)
    if len(dofs) == 1 and len(links) == 1 and prob.B[links[0], dofs[0]] == 1:
        # The common SDOF case: [a, block, b] side by side, no zero fill.
        lk = links[0]
        Ab = np.empty((n, p + 1), order='F')
        Ab[:, 0] = prob.acc[:, dofs[0]]
        if blocks[lk] is None:
            blocks[lk] = _link_block(prob, lk, order, out=Ab[:, 1:p])
        else:
            Ab[:, 1:p] = blocks[lk]
    else:
        for lk in links:
            if blocks[lk] is None:
                blocks[lk] = _link_block(prob, lk, order)
        Ab = np.zeros((n * len(dofs), p + 1), order='F')
        for r, i in enumerate(dofs):
            rows = slice(r * n, (r + 1) * n)
            Ab[rows, cols.slices[('m', i)]] = prob.acc[:, i]
            for lk in links:
                sign = prob.B[lk, i]
                if sign != 0:
                    Ab[rows, cols.slices[('l', lk)]] = sign * blocks[lk]
    Ab[:, p] = rhs
    return Ab, cols


def _fit(prob, order, dofs, links, blocks, rhs, est, what='window', keep_blocks=False):
    """Solve one least-squares problem; store estimates in ``est``.

    Returns
    -------
    cond : float
        Condition number of the scaled design matrix.
    ss : list of float
        Residual sum of squares of the equations of every DOF in ``dofs``, N^2 (for a
        single DOF, that of the QR factorisation: no pass over the residuals).
    """
    Ab, cols = _design(prob, order, dofs, links, blocks, rhs)
    single = len(dofs) == 1
    # A single DOF's equation needs neither the residuals nor, once solved, the design matrix
    # (unless ``keep_blocks``: the blocks are views into it).
    beta, cov_unit, cond, rss = solve_scaled(Ab, cols.names, what,
                                             overwrite=single and not keep_blocks)
    if single:
        ss = [rss]
    else:
        resid = (Ab[:, -1] - Ab[:, :-1] @ beta).reshape(len(dofs), prob.n)
        ss = np.einsum('ij,ij->i', resid, resid).tolist()
    s2 = rss / max(Ab.shape[0] - Ab.shape[1] + 1, 1)
    for i in dofs:
        j = cols.slices[('m', i)]
        est.mass[i], est.mass_var[i] = float(beta[j]), float(cov_unit[j, j]) * s2
    for lk in links:
        sl = cols.slices[('l', lk)]
        est.link[lk] = beta[sl]
        est.link_cov[lk] = cov_unit[sl, sl] * s2
    return cond, ss


def _solve_joint(prob, order):
    D, L = prob.desc.n_dofs, len(prob.desc.links)
    est = _Estimates(D, L)
    rhs = prob.u[:, 0] if D == 1 else prob.u.T.reshape(-1)
    cond, ss = _fit(prob, order, range(D), range(L), [None] * L, rhs, est)
    return est, cond, ss


def _sequential_order(desc: SystemDescription):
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


def _solve_sequential(prob, order):
    desc = prob.desc
    D, L = desc.n_dofs, len(desc.links)
    est = _Estimates(D, L)
    blocks = [None] * L
    ss = [0.0] * D
    conds = []
    known_force = {}
    for i, unknown in _sequential_order(desc):
        rhs = prob.u[:, i].copy()
        for lk, f in known_force.items():
            if prob.B[lk, i] != 0:
                rhs -= prob.B[lk, i] * f
        cond, (ss[i],) = _fit(prob, order, [i], unknown, blocks, rhs, est,
                              f'equation of {desc.dofs[i]!r}', keep_blocks=True)
        conds.append(cond)
        for lk in unknown:
            # The identified link force, N (a row-major block: the summation order of the
            # matrix-vector product, and so the rounding, is that of a standalone block).
            known_force[lk] = np.ascontiguousarray(blocks[lk]) @ est.link[lk]
    return est, max(conds), ss


class _Estimates:
    """Step-1 estimates: masses and their variances (lists), and per link its unknowns and
    their covariance (arrays)."""

    def __init__(self, D, L):
        self.mass = [0.0] * D
        self.mass_var = [0.0] * D
        self.link = [None] * L
        self.link_cov = [None] * L


def _variance(x: np.ndarray, sums=None) -> np.ndarray:
    """Population variance of every column (``sums``: the column sums, if known)."""
    n = max(x.shape[0], 1)
    d = x - (np.add.reduce(x, axis=0) if sums is None else sums) / n
    d *= d
    return np.add.reduce(d, axis=0) / n


def _mse_percent(prob: Problem, dof_resid: np.ndarray, masses):
    """Eq. (26) per DOF equation and over all equations, in %, from the residuals
    ``dof_resid`` (n_dofs, n) and the identified masses; see :func:`_mse_from_ss`."""
    ss = np.einsum('ij,ij->i', dof_resid, dof_resid).tolist()
    return _mse_from_ss(prob, ss, np.asarray(masses, dtype=float).tolist())


def _mse_from_ss(prob: Problem, ss, masses, by_dof=True):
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


def _pwl_residual_ss(prob: Problem, masses, link_params) -> list:
    """Residual sum of squares of every DOF equation (Eq. 22) with each link's force from its
    physical parameters ``(c, k1, k2, xs)`` (Eq. 1 written as ``k2 delta + (k1 - k2)
    clip(delta, -xs, xs)``; ``xs = None``: linear, stiffness ``k2``), N^2."""
    if prob.sdof:
        # r = u - [a, v, x, clip(x, -xs, xs)] @ (m, c, k2, k1 - k2)
        ((c, k1, k2, xs),) = link_params
        avdc = prob._avdc
        if xs is None:
            r = prob.u[:, 0] - avdc[:, :3] @ np.array((masses[0], c, k2))
        else:
            np.maximum(prob.delta[:, 0], -xs, out=avdc[:, 3])
            np.minimum(avdc[:, 3], xs, out=avdc[:, 3])
            r = prob.u[:, 0] - avdc @ np.array((masses[0], c, k2, k1 - k2))
        return [float(r @ r)]
    f = np.empty_like(prob.delta)
    for lk, (c, k1, k2, xs) in enumerate(link_params):
        spring = k2 * prob.delta[:, lk] if xs is None else pwl_force(prob.delta[:, lk], k1, k2, xs)
        f[:, lk] = c * prob.ddelta[:, lk] + spring
    r = prob.u - prob.acc * masses - f @ prob.B
    return np.einsum('ij,ij->j', r, r).tolist()


def _extraction_std_errors(ex, a, cov):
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
        cov = np.asarray(cov, dtype=float)[:3, :3].tolist()
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = cov
    out = []
    for j0, j1, j2 in J:                                   # diag(J C J^T)
        v = (j0 * (c00 * j0 + c01 * j1 + c02 * j2) + j1 * (c10 * j0 + c11 * j1 + c12 * j2)
             + j2 * (c20 * j0 + c21 * j1 + c22 * j2))
        out.append(math.sqrt(v) if v >= 0 else math.nan)
    return tuple(out)


def identify(data: SampleData, desc: SystemDescription, order: int = 9, scheme: str = 'joint',
             polish: bool = False, *, estimator: str | None = None, order_check: bool = False,
             xd=None, z: float = 3.0, rtol: float = 1e-6, min_beyond: float = 0.01,
             noise: str = 'auto', sample_rate_hz: float | None = None, verdict: bool = False,
             knot_hint: dict | None = None):
    """Identify masses, dampers and PWL springs of ``desc`` from one window of samples.

    Step 1 is the direct parameter estimation of Eq. (24) (see the module docstring); Step 2
    extracts ``xs, k1, k2`` of every PWL link from its ``a1, a3, a5`` (Eqs. 19-21, 5).

    Parameters
    ----------
    data : SampleData
        Accelerations (m/s^2), velocities (m/s), displacements (m) per DOF and the forces (N)
        at the forced DOFs.
    desc : SystemDescription
    order : int
        Highest odd Legendre order ``p`` of every PWL link (the paper uses 9).
    scheme : {'joint', 'sequential'}
        How the DOF equations are solved (module docstring).
    polish : bool
        Shorthand for ``estimator='exact'`` (kept for older callers).
    estimator : {'two_step', 'exact'}, optional
        Which estimate ``result.parameters()`` gives (``result.estimator`` says it again):
        ``'two_step'``, the paper's closed form (the default of this function), or
        ``'exact'``, the exact-basis estimate (:func:`pwl_identifier.polish.polish_knots`:
        variable projection on the exact PWL basis, seeded by the closed form or, where it
        gives up, a knot search), the default of the node and the tools. The two-step
        numbers are always kept (``result.to_dict()``).
    order_check : bool
        Also identify with order ``p + 2`` and report, per parameter, the relative change
        (``result.order_sensitivity``). The least-squares standard errors assume white
        residuals; the truncation error of the series is neither white nor small where the
        window is nearly steady state (displacement and acceleration nearly collinear), and
        then the two-step parameters can be biased far beyond their standard errors. The
        change from ``p`` to ``p + 2`` tracks that bias (about the size of the actual error on
        the paper's cases).
    xd : float or dict, optional
        Normalising displacement per link, m; default ``max |delta|`` of the window.
    z, rtol : float
        Significance tests of ``a3`` (see :func:`pwl_identifier.extract_pwl`).
    min_beyond : float
        A knot counts as excited only if at least this fraction of the samples (and at least
        3 samples) lie beyond it (``|delta| > xs``).
    noise : {'auto', 'off'}
        ``'auto'``: estimate every channel's noise level from the data and, when the data are
        noisy (above 0.5 % of a channel's RMS), replace the best estimate
        (``result.parameters()``) by the noise-aware one of :mod:`pwl_identifier.denoise`
        (fused kinematic channels, instrumental-variable fit on the exact basis, standard
        errors that include the regressor noise, knots tested at the noise level); the levels
        are in ``result.extra['noise']``. Needs the sample times (``data.t``) or
        ``sample_rate_hz``; without either, ``'auto'`` does nothing. ``'off'``: the plain
        estimate.
    sample_rate_hz : float, optional
        Sample rate for the noise estimate, Hz (default: from ``data.t``).
    knot_hint : dict, optional
        ``{link: xs}``, m: extra starting knots for the exact-basis estimate (a stream passes
        the previous window's; see :func:`pwl_identifier.polish.polish_knots`).
    verdict : bool
        Also judge the estimate (:func:`pwl_identifier.adequacy.assess`: ``result.verdict``,
        per parameter ok / warn / not identified with a reason). Off by default here (it costs
        about one more fit); the node and the tools always ask for it.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    IdentificationError
        Bad input: NaN/Inf, mismatched lengths, too few samples, zero excitation, or a rank
        deficient design matrix; the message names the channel or the problem.
    """
    t0 = time.perf_counter()
    try:
        order = _check_order(order)
    except (TypeError, ValueError) as exc:
        raise IdentificationError(str(exc)) from None
    if scheme not in SCHEMES:
        raise IdentificationError(f'scheme must be one of {SCHEMES}, got {scheme!r}')
    if noise not in ('auto', 'off'):
        raise IdentificationError(f"noise must be 'auto' or 'off', got {noise!r}")
    if estimator is None:
        estimator = 'exact' if polish else 'two_step'
    if estimator not in ESTIMATORS:
        raise IdentificationError(f'estimator must be one of {ESTIMATORS}, got {estimator!r}')
    if not isinstance(data, SampleData):
        raise IdentificationError(f'data must be a SampleData, got {type(data).__name__}')
    prob = Problem(data, desc, xd)
    levels = None
    if noise == 'auto':
        from . import denoise
        levels = denoise.window_noise(prob, data, sample_rate_hz)
        if levels is not None and denoise.is_noisy(levels):
            result = denoise.noise_aware_estimate(
                prob, data, desc, levels, identify=identify, order=order, scheme=scheme, z=z,
                rtol=rtol, order_check=order_check, xd=xd, noise='off')
            # the IV fit on the exact basis is the exact-basis estimate of noisy data, and
            # the best estimate there whichever estimator was asked for (issue 9)
            result.estimator = 'exact'
            estimator = 'exact'
            pol = result.polish
            if pol is not None and not pol.knots:
                pol.knots = {lk: pol.parameters[f'{lnk.name}.xs']
                             for lk, lnk in enumerate(desc.links)
                             if f'{lnk.name}.xs' in pol.parameters}
            if verdict:
                from .adequacy import assess
                result.verdict = assess(prob, result, estimator)
            result.fit_time = time.perf_counter() - t0
            return result
    result = _two_step(prob, order, scheme, z, rtol, min_beyond)
    if order_check:
        result.order_sensitivity = order_sensitivity(
            result, _two_step(prob, order + 2, scheme, z, rtol, min_beyond))
    result.estimator = estimator
    if estimator == 'exact':
        from .polish import polish_knots
        try:
            result.polish = polish_knots(prob, result, min_beyond=min_beyond,
                                         hint=knot_hint)
        except IdentificationError as exc:
            # never worse than the closed form: report it, and the verdict says why
            result.extra['exact_error'] = str(exc)
    if levels is not None:
        result.extra['noise'] = dict(levels.to_dict(), applied=False)
    if verdict:
        from .adequacy import assess
        result.verdict = assess(prob, result, estimator)
    result.fit_time = time.perf_counter() - t0
    return result


def order_sensitivity(base, higher) -> dict:
    """Relative change of every parameter of ``base`` in ``higher`` (inf where it vanished).

    ``base`` and ``higher`` are :class:`IdentificationResult` of one window at orders ``p``
    and ``p + 2`` (what ``identify(..., order_check=True)`` stores as ``order_sensitivity``).
    """
    hp = higher.to_dict()
    out = {}
    for name, v in base.to_dict().items():
        w = hp.get(name)
        out[name] = math.inf if w is None else (abs(w - v) / abs(v) if v != 0 else abs(w - v))
    return out


def _two_step(prob: Problem, order: int, scheme: str, z: float, rtol: float,
              min_beyond: float) -> IdentificationResult:
    """Steps 1 and 2 on validated data."""
    desc = prob.desc
    solver = _solve_joint if scheme == 'joint' else _solve_sequential
    est, cond, ss = solver(prob, order)
    mass, mass_var = est.mass, est.mass_var
    mse_total, mse_by_dof = _mse_from_ss(prob, ss, mass)

    links = {}
    link_params = []
    xd = prob.xd.tolist()
    for lk, link in enumerate(desc.links):
        beta, cov = est.link[lk], est.link_cov[lk]
        b = beta.tolist()
        # sqrt(max(v, 0)) of every variance (NaN stays NaN)
        se = [math.sqrt(v) if v > 0 else (0.0 if v <= 0 else math.nan)
              for v in cov.diagonal().tolist()]
        xd_l = xd[lk]
        if link.is_pwl:
            a, a_se = b[1:], se[1:]
            n_a = len(a)
            ex = extract_pwl(a[0], a[1] if n_a > 1 else 0.0, a[2] if n_a > 2 else 0.0, xd_l,
                             se_a3=a_se[1] if n_a > 1 else None, z=z, rtol=rtol)
            ok = ex.ok
            if ok:
                beyond = int(np.count_nonzero(prob.abs_delta[:, lk] > ex.xs))
                if beyond < max(3, min_beyond * prob.n):
                    ex = PwlExtraction(None, ex.k, ex.k, LinkStatus.KNOT_NOT_EXCITED, ex.k,
                                       t_a3=ex.t_a3)
                    ok = False
            if ok and n_a >= 3:
                se_phys = _extraction_std_errors(ex, a, cov[1:4, 1:4].tolist())
                fit = _series_fitness(a, ex.r1, ex.r2, ex.eta_s)
            else:
                se_phys = (math.nan, math.nan, math.nan)
                fit = math.nan
            links[link.name] = LinkEstimate(
                name=link.name, spring=link.spring, c=b[0], c_se=se[0], xd=xd_l,
                coefficients=np.array(a), coefficient_std_errors=np.array(a_se),
                extraction=ex, xs_se=se_phys[0], k1_se=se_phys[1], k2_se=se_phys[2],
                k_se=a_se[0] / xd_l, fitness=fit)
            link_params.append((b[0], ex.k1, ex.k2, ex.xs))
        else:
            links[link.name] = LinkEstimate(
                name=link.name, spring=link.spring, c=b[0], c_se=se[0], xd=xd_l,
                coefficients=beta[1:].copy(), coefficient_std_errors=np.array(se[1:]),
                extraction=None, k=b[1], k_se=se[1])
            link_params.append((b[0], b[1], b[1], None))
    mse_pwl, _ = _mse_from_ss(prob, _pwl_residual_ss(prob, est.mass, link_params), mass,
                              by_dof=False)
    return IdentificationResult(
        description=desc, order=order, scheme=scheme, n_samples=prob.n,
        masses=dict(zip(desc.dofs, mass)),
        mass_std_errors={d: math.sqrt(max(v, 0.0)) for d, v in zip(desc.dofs, mass_var)},
        links=links, mse_percent=mse_total, mse_by_dof=mse_by_dof, mse_pwl_percent=mse_pwl,
        condition_number=cond)
