"""Measurement-noise levels of the kinematic channels, estimated from the data alone.

Every DOF is measured three times over: displacement ``x``, velocity ``v = dx/dt`` and
acceleration ``a = dv/dt``. With additive white noise ``e_x, e_v, e_a`` (standard deviations
``s_x, s_v, s_a``) on samples ``dt`` apart, the Simpson residual of a channel pair

    r_k = y[k+1] - y[k-1] - dt/3 (z[k-1] + 4 z[k] + z[k+1]),     z = dy/dt,

vanishes for the signal to ``O(dt^5 z'''')`` and its autocovariances at lags 0, 1, 2 are

    g0 = 2 s_y^2 + 2 dt^2 s_z^2,    g1 = (8/9) dt^2 s_z^2,    g2 = -s_y^2 + dt^2 s_z^2 / 9.

So the pair ``(x, v)`` gives ``s_x`` (from ``g0`` and ``g2``) and the pair ``(v, a)`` gives
``s_v`` (``dt^2 s_a^2`` is a small correction there). Nothing in the data constrains ``s_a``
as well (the other channels are noisier than ``a`` at the frequencies where ``a``'s noise
lives), so ``s_a`` comes from ``a`` alone: the median of its sixth differences, whose response
``(2 sin(w dt / 2))^12`` suppresses the signal band; a signal with content near the Nyquist
frequency (knot impacts, broadband forcing at a low sample rate) makes it an over-estimate.

That over-estimate must not make noise-free data look noisy (a stiff knot, k2/k1 = 16, gives
1-2 % from its impacts alone). The lag-1 autocovariance of the ``(v, a)`` residual,
``g1 = (8/9) dt^2 s_a^2``, does not see the velocity's noise at all and vanishes for the signal
to the Simpson rule's order: ``s_a1 = sqrt(9 g1 / 8) / dt`` is a second, noisier but
signal-free estimate (``acceleration_lag1``), which confirms or refutes the first.

The force channel has no redundant partner; its noise level is estimated the same way as
``s_a`` (sixth differences).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ['NoiseLevels', 'estimate_noise', 'simpson_residual', 'difference_noise']

#: Order of the differences of the single-channel estimate.
DIFF_ORDER = 6
_MEDIAN_CHI2_1 = 0.454936423119572      # median of chi-square with one degree of freedom


@dataclass(frozen=True)
class NoiseLevels:
    """Estimated white-noise standard deviations per channel and DOF (SI units).

    Attributes
    ----------
    displacement, velocity, acceleration : ndarray, shape (n_dofs,)
        m, m/s, m/s^2.
    force : ndarray, shape (n_forced,)
        N.
    relative : dict
        The same divided by each channel column's RMS (a fraction: 0.05 is 5 %), plus
        ``'acceleration_lag1'``: the acceleration's level from the lag-1 autocovariance of the
        ``(v, a)`` Simpson residual (module docstring), relative.
    dt : float
        Sample interval the levels were estimated with, s.
    """

    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    force: np.ndarray
    relative: dict
    dt: float = math.nan

    def max_relative(self) -> float:
        """Largest relative level over the kinematic channels; the acceleration's counts as
        the smaller of its two estimates (the sixth differences' over-estimates signal near
        the Nyquist frequency, the lag-1 one does not)."""
        acc = self.relative['acceleration']
        lag1 = self.relative.get('acceleration_lag1')
        if lag1 is not None:
            acc = np.minimum(acc, lag1)
        return max(float(np.max(r)) for r in
                   (self.relative['displacement'], self.relative['velocity'], acc))

    def to_dict(self) -> dict:
        """JSON-ready: per channel the absolute and relative levels as lists."""
        out = {}
        for c in ('displacement', 'velocity', 'acceleration', 'force'):
            out[c] = np.asarray(getattr(self, c)).tolist()
            out[f'{c}_relative'] = np.asarray(self.relative[c]).tolist()
        out['acceleration_lag1_relative'] = np.asarray(
            self.relative.get('acceleration_lag1', [])).tolist()
        out['dt'] = self.dt
        return out


def simpson_residual(y: np.ndarray, z: np.ndarray, dt: float) -> np.ndarray:
    """``y[k+1] - y[k-1] - dt/3 (z[k-1] + 4 z[k] + z[k+1])`` along axis 0 (``z = dy/dt``)."""
    return y[2:] - y[:-2] - (dt / 3.0) * (z[:-2] + 4.0 * z[1:-1] + z[2:])


def _autocov(r: np.ndarray, lag: int) -> np.ndarray:
    r = r - r.mean(axis=0)
    n = r.shape[0]
    return np.einsum('ij,ij->j', r[lag:], r[:n - lag]) / n


def difference_noise(y: np.ndarray, order: int = DIFF_ORDER) -> np.ndarray:
    """White-noise standard deviation of every column of ``y`` from the median of its
    ``order``-th differences (variance ``C(2 order, order) s^2`` for white noise)."""
    d = np.diff(y, order, axis=0)
    med = np.median(d * d, axis=0)
    return np.sqrt(med / _MEDIAN_CHI2_1 / math.comb(2 * order, order))


def estimate_noise(x, v, a, force, dt: float) -> NoiseLevels:
    """Noise standard deviations of every channel (module docstring).

    Parameters
    ----------
    x, v, a : array_like, shape (n, n_dofs)
        Displacement (m), velocity (m/s), acceleration (m/s^2).
    force : array_like, shape (n, n_forced)
        Force, N.
    dt : float
        Sample interval, s (uniform sampling).

    Returns
    -------
    NoiseLevels
    """
    x, v, a = (np.asarray(c, dtype=float).reshape(np.shape(c)[0], -1) for c in (x, v, a))
    force = np.asarray(force, dtype=float).reshape(np.shape(force)[0], -1)
    n = x.shape[0]
    if n < 2 * DIFF_ORDER + 8:
        raise ValueError(f'{n} samples: too few to estimate the noise (need '
                         f'{2 * DIFF_ORDER + 8})')
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f'dt must be positive, got {dt!r}')
    s_a2 = difference_noise(a) ** 2
    h = simpson_residual(v, a, dt)
    h0, h1, h2 = _autocov(h, 0), _autocov(h, 1), _autocov(h, 2)
    s_v2 = 0.5 * ((h0 - 2 * dt * dt * s_a2) / 2 + (dt * dt * s_a2 / 9 - h2))
    s_v2 = np.maximum(s_v2, 0.0)
    g = simpson_residual(x, v, dt)
    g0, g2 = _autocov(g, 0), _autocov(g, 2)
    s_x2 = np.maximum(0.5 * ((g0 - 2 * dt * dt * s_v2) / 2 + (dt * dt * s_v2 / 9 - g2)), 0.0)
    s_f = difference_noise(force) if force.shape[1] else np.zeros(0)
    levels = {'displacement': np.sqrt(s_x2), 'velocity': np.sqrt(s_v2),
              'acceleration': np.sqrt(s_a2), 'force': s_f}
    chans = {'displacement': x, 'velocity': v, 'acceleration': a, 'force': force}
    rel = {}
    for c, s in levels.items():
        rms = np.sqrt(np.mean(chans[c] ** 2, axis=0)) if n else np.zeros_like(s)
        rel[c] = np.divide(s, rms, out=np.zeros_like(s), where=rms > 0)
    s_a1 = np.sqrt(np.maximum(h1, 0.0) * (9.0 / 8.0)) / dt
    a_rms = np.sqrt(np.mean(a ** 2, axis=0))
    rel['acceleration_lag1'] = np.divide(s_a1, a_rms, out=np.zeros_like(s_a1), where=a_rms > 0)
    return NoiseLevels(relative=rel, dt=float(dt), **levels)
