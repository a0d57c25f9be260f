"""The noise-aware estimate of one window (issue 9): estimate, fuse, fit without EIV bias.

1. The noise level of every channel is estimated from the data
   (:func:`pwl_identifier.method.noise.estimate_noise`). Below :data:`NOISE_THRESHOLD` (relative to
   each channel's RMS) the data count as noise-free and nothing here runs: the exact answers
   of the two-step method and the polish stay as they are.
2. Displacement, velocity and acceleration of every DOF are fused by the steady-state
   kinematic smoother (:mod:`pwl_identifier.method.fusion`); the force stays the measured target.
3. The two-step method runs on the fused channels: the link statuses and the starting knots.
4. Masses, dampers, stiffnesses and knots come from the instrumental-variable fit on the exact
   basis (:mod:`pwl_identifier.method.eiv`): measured regressors, leave-one-out instruments; its
   sandwich standard errors include the regressor noise.
5. No false knots: a knot whose stiffness change ``k1 - k2`` is within ``z`` standard errors
   of zero, or with fewer than ``min_beyond`` of the samples beyond it, is dropped (status
   ``a3_insignificant`` / ``knot_not_excited``) and the link refitted with one stiffness.
"""
from __future__ import annotations

import math

import numpy as np

from pwl_identifier.method.data import SampleData
from pwl_identifier.method.lsq import Problem, link_models, mse_from_ss, residual_ss
from pwl_identifier.method.eiv import iv_exact_fit
from pwl_identifier.method.exact import knot_tuple
from pwl_identifier.method.extraction import LinkStatus
from pwl_identifier.method.fusion import fuse_kinematics
from pwl_identifier.method.noise import DIFF_ORDER, NoiseLevels, estimate_noise
from pwl_identifier.method.result import PolishResult

__all__ = ['NOISE_THRESHOLD', 'is_noisy', 'noise_aware_estimate',
           'sample_interval', 'window_noise']

#: Largest relative noise level of the kinematic channels treated as noise-free (0.5 %; the
#: estimate of noise-free windows with knot impacts reaches 0.3 %, from their harmonics).
NOISE_THRESHOLD = 5e-3
#: Knots with fewer than this fraction of the samples beyond them are dropped under noise.
MIN_BEYOND_NOISY = 0.03


def sample_interval(data: SampleData, sample_rate_hz=None) -> float | None:
    """Sample interval, s: ``1 / sample_rate_hz``, else the spacing of ``data.t`` when the
    samples are consecutive and uniformly spaced (every step within 1 % of the median); None
    otherwise (rows need not be a time series: then there is no noise estimate)."""
    if sample_rate_hz:
        return 1.0 / float(sample_rate_hz)
    if data.t is None or np.size(data.t) < 3:
        return None
    d = np.diff(np.asarray(data.t, dtype=float).ravel())
    dt = float(np.median(d))
    if not (math.isfinite(dt) and dt > 0) or not np.all(np.abs(d - dt) <= 0.01 * dt):
        return None
    return dt


def window_noise(prob: Problem, data: SampleData, sample_rate_hz=None) -> NoiseLevels | None:
    """Noise levels of a validated window, or None when its sample interval is unknown."""
    dt = sample_interval(data, sample_rate_hz)
    if dt is None or prob.n < 2 * DIFF_ORDER + 8:
        return None
    force = np.asarray(data.force, dtype=float).reshape(prob.n, -1)
    return estimate_noise(prob.disp, prob.vel, prob.acc, force, dt)


def is_noisy(levels: NoiseLevels) -> bool:
    """True when a kinematic channel's relative noise reaches :data:`NOISE_THRESHOLD`."""
    return levels.max_relative() >= NOISE_THRESHOLD


def noise_aware_estimate(prob: Problem, data: SampleData, desc, levels: NoiseLevels, *,
                         identify, order: int, scheme: str, z: float = 3.0,
                         min_beyond: float = MIN_BEYOND_NOISY, polish: bool = False, **kw):
    """The noise-aware identification of a noisy window (module docstring).

    ``identify`` is called on the fused channels (``**kw`` passed on); with ``polish``, the
    knot polish there gives the IV fit's starting knots, else the closed-form knots do (the
    IV Gauss-Newton steps reach the same knots; the polish costs more). The result's
    :attr:`polish` holds the IV estimate; its link statuses are those of the fused data after
    the knot tests; ``extra['noise']`` the levels.
    """
    nl, dt = levels, levels.dt
    info = dict(nl.to_dict(), applied=True, estimator='iv')
    fr = fuse_kinematics(prob.disp, prob.vel, prob.acc, dt, nl.displacement, nl.velocity,
                         nl.acceleration, leave_one_out=True, covariance=False)
    fused = SampleData(fr.acceleration, fr.velocity, fr.displacement, data.force, data.t)
    loo = SampleData(fr.loo_acceleration, fr.loo_velocity, fr.loo_displacement, data.force,
                     data.t)
    res = identify(fused, desc, order=order, scheme=scheme, polish=polish, z=z, **kw)
    inst = Problem(loo, desc, xd=prob.xd)
    knots = {}
    for lk, link in enumerate(desc.links):
        seed = link.type.closed_form_knots(res.links[link.name])
        if seed is not None:
            pol = res.polish.knots if res.polish is not None else {}
            knots[lk] = pol[lk] if lk in pol else (seed[0] if len(seed) == 1 else seed)
    fit = iv_exact_fit(prob, inst, knots, nl.displacement)
    fused_delta = fr.displacement @ prob.B.T
    abs_fused = np.abs(fused_delta)
    for _ in range(len(knots)):
        drop = {}
        for lk in sorted(fit.knots):
            t = fit.knot_t_value(lk)
            beyond = desc.links[lk].type.knot_support(
                fused_delta[:, lk], abs_fused[:, lk], knot_tuple(fit.knots[lk]))[0] / prob.n
            if beyond < min_beyond:
                drop[lk] = LinkStatus.KNOT_NOT_EXCITED
            elif not t > z:
                drop[lk] = LinkStatus.A3_INSIGNIFICANT
        if not drop:
            break
        for lk, status in drop.items():
            desc.links[lk].type.drop_knots(res.links[desc.links[lk].name], status)
            knots.pop(lk)
        fit = iv_exact_fit(prob, inst, knots, nl.displacement)
    res.extra['noise'] = info
    res.polish = PolishResult(dict(fit.parameters), dict(fit.std_errors), fit.iterations, True,
                              _mse(prob, fit))
    return res


def _mse(prob, fit):
    params = fit.parameters
    masses = [params[f'{d}.m'] for d in prob.desc.dofs]
    return mse_from_ss(prob, residual_ss(prob, masses, link_models(prob.desc, params)), masses,
                       by_dof=False)[0]
