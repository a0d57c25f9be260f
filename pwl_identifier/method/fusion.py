"""Model-free fusion of the redundant kinematic channels: a steady-state Rauch-Tung-Striebel
smoother on a constant-jerk model.

Per DOF the state is ``s = (x, v, a, j)`` (m, m/s, m/s^2, m/s^3) with ``j' = w``, ``w`` white
snap of intensity ``q`` (m^2/s^7); the measurements are ``y = (x, v, a) + e`` with white noise
of the estimated levels (:mod:`pwl_identifier.method.noise`). The discrete model, ``dt`` apart, is

    s[k+1] = F s[k] + w[k],   F = exp(dt [[0,1,0,0],[0,0,1,0],[0,0,0,1],[0,0,0,0]]),
    Q_ij = q dt^(7-i-j) / ((3-i)! (3-j)! (7-i-j)),      y[k] = H s[k] + e[k].

It knows nothing of the system: only that acceleration is the derivative of velocity, which is
the derivative of displacement. The gains are the steady-state ones (discrete algebraic Riccati
equation), so both passes are linear time-invariant recursions; each runs as four scalar
first-order recursions in the eigenbasis of its transition matrix (``scipy.signal.lfilter``).
The forward filter starts from a filtered state of the time-reversed first samples (a
steady-state start instead of a transient), the backward pass from the last filtered state.

``q`` is chosen per DOF by the method of moments: under the model the second difference of
the measured acceleration has the variance ``(2/3) q dt^3 + 6 s_a^2``. (On the benchmark cases
this lands within half a decade of the maximum of the innovations likelihood, at a fraction of
the cost; :meth:`KinematicSmoother.innovations_loglik` is kept for such checks.) The Riccati
equation is solved by the structured doubling algorithm (:func:`solve_dare`).

Time is scaled to samples and every channel to its noise level inside, so the Riccati equation
is well conditioned whatever the units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_lyapunov
from scipy.signal import lfilter

__all__ = ['KinematicSmoother', 'fuse_kinematics', 'FusionResult', 'solve_dare']

_H = np.eye(3, 4)
#: Samples of the reversed warm-up of the forward filter.
_WARMUP = 200


def _transition():
    F = np.eye(4)
    F[0, 1:] = (1.0, 0.5, 1.0 / 6.0)
    F[1, 2:] = (1.0, 0.5)
    F[2, 3] = 1.0
    Q = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            p = 7 - i - j
            Q[i, j] = 1.0 / (math.factorial(3 - i) * math.factorial(3 - j) * p)
    return F, Q


_F, _Q1 = _transition()


class KinematicSmoother:
    """Steady-state filter and smoother gains for one DOF in scaled units.

    Parameters
    ----------
    r : array_like, shape (3,)
        Measurement noise variances of the scaled ``(x, v, a)``.
    q : float
        Snap intensity in scaled units.
    """

    def __init__(self, r, q):
        R = np.diag(np.asarray(r, dtype=float))
        F, Q = _F, q * _Q1
        P = solve_dare(F, _H, Q, R)                             # prior covariance
        S = _H @ P @ _H.T + R
        K = P @ _H.T @ np.linalg.inv(S)
        Pf = (np.eye(4) - K @ _H) @ P                           # filtered covariance
        Pf = 0.5 * (Pf + Pf.T)
        G = Pf @ F.T @ np.linalg.inv(P)
        self.K, self.S, self.P, self.Pf, self.G = K, S, P, Pf, G
        self.M = (np.eye(4) - K @ _H) @ F                       # s_f[k] = M s_f[k-1] + K y[k]
        self.N = np.eye(4) - G @ F                              # s[k] = N s_f[k] + G s[k+1]
        self._Ps = None
        self._modes_M = _modes(self.M)
        self._modes_G = _modes(G)

    @property
    def Ps(self):
        """Steady-state covariance of the smoothed states (a discrete Lyapunov equation,
        ``Ps = Pf + G (Ps - P) G^T``; solved when first asked for)."""
        if self._Ps is None:
            G = self.G
            Ps = solve_discrete_lyapunov(G, self.Pf - G @ self.P @ G.T)
            self._Ps = 0.5 * (Ps + Ps.T)
        return self._Ps

    def filter(self, Y, s0):
        """Filtered states ``s_f[k]`` (n, 4) for measurements ``Y`` (n, 3) from ``s_f[0] = s0``."""
        return _recursion(self._modes_M, Y @ self.K.T, s0)

    def smooth(self, Sf):
        """Smoothed states from the filtered ones (backward pass)."""
        inp = (Sf @ self.N.T)[::-1]
        return _recursion(self._modes_G, inp, Sf[-1])[::-1]

    def leave_one_out(self, Y, Sf):
        """States at every sample from all the other samples: the forward prediction
        ``F s_f[k-1]`` and the time-reversed filter's prediction, combined with their
        steady-state covariances (the two-filter smoother without the sample itself).
        Independent of the noise of sample ``k``: the instruments of the IV estimate."""
        D = np.array([1.0, -1.0, 1.0, -1.0])
        pf = np.empty_like(Sf)
        pf[1:] = Sf[:-1] @ _F.T
        Yr = Y[::-1] * D[:3]
        m = min(_WARMUP, Y.shape[0] - 1)
        s0 = self.filter(Yr[m::-1] * D[:3], np.append(Yr[m] * D[:3], 0.0))[-1] * D
        Sb = self.filter(Yr, s0)
        pb = np.empty_like(Sb)
        pb[1:] = Sb[:-1] @ _F.T
        pb = (pb * D)[::-1]
        pf[0], pb[-1] = pb[0], pf[-1]
        Pi = np.linalg.inv(self.P)
        Pbi = np.linalg.inv(self.P * np.outer(D, D))
        C = np.linalg.inv(Pi + Pbi)
        return pf @ (C @ Pi).T + pb @ (C @ Pbi).T

    def innovations_loglik(self, Y, Sf):
        """Log-likelihood of ``Y`` under the model (steady-state innovations)."""
        pred = Sf[:-1] @ (_H @ _F).T
        e = Y[1:] - pred
        Sinv = np.linalg.inv(self.S)
        n = e.shape[0]
        _, logdet = np.linalg.slogdet(self.S)
        return -0.5 * n * logdet - 0.5 * float(np.einsum('ij,jk,ik->', e, Sinv, e))


def solve_dare(F, H, Q, R, tol=1e-13, max_iter=60):
    """Prior covariance ``P = F P F^T - F P H^T (H P H^T + R)^-1 H P F^T + Q`` of the
    steady-state Kalman filter, by the structured doubling algorithm (Chu, Fan and Lin 2005),
    quadratically convergent: ``A0 = F^T, G0 = H^T R^-1 H, X0 = Q``,
    ``A' = A (I + G X)^-1 A``, ``G' = G + A (I + G X)^-1 G A^T``,
    ``X' = X + A^T X (I + G X)^-1 A``; ``X -> P``."""
    A = F.T.copy()
    G = H.T @ np.linalg.solve(R, H)
    X = Q.copy()
    eye = np.eye(F.shape[0])
    for _ in range(max_iter):
        W = np.linalg.inv(eye + G @ X)
        AW = A @ W
        X_new = X + A.T @ X @ W @ A
        G = G + AW @ G @ A.T
        A = AW @ A
        if np.max(np.abs(X_new - X)) <= tol * np.max(np.abs(X_new)):
            X = X_new
            break
        X = X_new
    return 0.5 * (X + X.T)


def _modes(M):
    """Eigen-decomposition of ``M`` keeping one mode of every complex-conjugate pair (its
    contribution counted twice: the states are real)."""
    lam, V = np.linalg.eig(M)
    Vinv = np.linalg.inv(V)
    keep = np.flatnonzero(lam.imag >= 0)
    weight = np.where(lam.imag[keep] > 0, 2.0, 1.0)
    return lam[keep], V[:, keep] * weight, Vinv[keep]


def _recursion(modes, inp, s0):
    """``s[0] = s0``, ``s[k] = M s[k-1] + inp[k]`` for ``k >= 1``, in the eigenbasis of ``M``:
    one first-order recursion per mode."""
    lam, V, Vinv = modes
    z_in = inp[1:] @ Vinv.T
    z0 = Vinv @ s0
    Z = np.empty((inp.shape[0], lam.size), dtype=complex)
    Z[0] = z0
    for i in range(lam.size):
        Z[1:, i], _ = lfilter([1.0], [1.0, -lam[i]], z_in[:, i], zi=[lam[i] * z0[i]])
    return (Z @ V.T).real


@dataclass
class FusionResult:
    """Fused kinematic channels.

    Attributes
    ----------
    displacement, velocity, acceleration : ndarray, shape (n, n_dofs)
    covariance : ndarray, shape (n_dofs, 3, 3), or None
        Steady-state covariance of the fused ``(x, v, a)`` errors per DOF (SI units), under
        the smoother's model.
    snap_intensity : ndarray, shape (n_dofs,)
        The chosen ``q`` per DOF, m^2/s^7.
    loo_displacement, loo_velocity, loo_acceleration : ndarray or None
        Leave-one-out estimates (:meth:`KinematicSmoother.leave_one_out`), when asked for.
    """

    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    covariance: np.ndarray
    snap_intensity: np.ndarray
    loo_displacement: np.ndarray | None = None
    loo_velocity: np.ndarray | None = None
    loo_acceleration: np.ndarray | None = None


def snap_intensity(a_scaled, r_a):
    """Method-of-moments ``q`` (scaled units) from the scaled acceleration and its noise
    variance: ``var(diff2(a)) = (2/3) q + 6 r_a``."""
    d2 = np.diff(a_scaled, 2)
    return 1.5 * max(float(np.var(d2)) - 6.0 * r_a, 1e-3 * r_a, 1e-300)


def _fuse_one(Y, r, q=None):
    """Smooth one DOF's scaled measurements; returns (states, smoother, q)."""
    n = Y.shape[0]
    if q is None:
        q = snap_intensity(Y[:, 2], r[2])
    m = min(_WARMUP, n - 1)
    Yr = Y[m::-1] * np.array([1.0, -1.0, 1.0])             # time-reversed start
    ks = KinematicSmoother(r, q)
    s0 = ks.filter(Yr, np.append(Yr[0], 0.0))[-1] * np.array([1.0, -1.0, 1.0, -1.0])
    Sf = ks.filter(Y, s0)
    return ks.smooth(Sf), ks, q, Sf


def fuse_kinematics(x, v, a, dt: float, noise_x, noise_v, noise_a,
                    leave_one_out: bool = False, covariance: bool = True) -> FusionResult:
    """Fuse measured displacement, velocity and acceleration into consistent smoothed ones.

    Parameters
    ----------
    x, v, a : array_like, shape (n, n_dofs)
        Measured channels, m, m/s, m/s^2.
    dt : float
        Sample interval, s.
    noise_x, noise_v, noise_a : array_like, shape (n_dofs,)
        Noise standard deviations (e.g. from :func:`pwl_identifier.method.noise.estimate_noise`).
        A zero level is replaced by a tiny one (the measurement is then followed).
    leave_one_out : bool
        Also return the leave-one-out estimates (instruments, one more filter pass).
    covariance : bool
        Also return the smoothed covariance (a Lyapunov equation per DOF); else it is None.

    Returns
    -------
    FusionResult
    """
    x, v, a = (np.asarray(c, dtype=float).reshape(np.shape(c)[0], -1) for c in (x, v, a))
    n, D = x.shape
    out = [np.empty((n, D)) for _ in range(6 if leave_one_out else 3)]
    cov = np.empty((D, 3, 3)) if covariance else None
    qs = np.empty(D)
    for d in range(D):
        sx, sv, sa = (float(np.ravel(s)[d]) for s in (noise_x, noise_v, noise_a))
        # scaled units: time in samples, displacement in units of its noise level
        unit = sx if sx > 0 else max(np.std(x[:, d]), 1e-300) * 1e-9
        scale = np.array([unit, unit / dt, unit / dt ** 2])
        Y = np.column_stack((x[:, d], v[:, d], a[:, d])) / scale
        r = np.maximum(np.array([sx, sv, sa]) / scale, 1e-9) ** 2
        S, ks, q, Sf = _fuse_one(Y, r)
        for c in range(3):
            out[c][:, d] = S[:, c] * scale[c]
        if leave_one_out:
            L = ks.leave_one_out(Y, Sf)
            for c in range(3):
                out[3 + c][:, d] = L[:, c] * scale[c]
        if covariance:
            cov[d] = ks.Ps[:3, :3] * np.outer(scale, scale)
        qs[d] = q * unit ** 2 / dt ** 7
    return FusionResult(out[0], out[1], out[2], cov, qs, *out[3:])
