"""Spring types: the base class, the built-in symmetric ones (``pwl``, ``linear``) and the
registry (register them through :mod:`pwl_identifier.method.springs`, which every other module
asks).

A link's spring (``<link>.spring`` in the system description) names a :class:`SpringType`.
The type knows everything that depends on the kind of spring:

* its physical parameters (the true values ``<link>.<parameter>`` in the YAML, and the keys of
  the estimates), their units and ranges, and which of them are knots;
* its force ``f(delta)`` (Eq. 1 for the symmetric PWL spring);
* Step 1: its block of the DPE design matrix (Eq. 24: odd Legendre polynomials of
  ``eta = delta / xd`` for the PWL spring) and its unknowns;
* Step 2: the physical parameters from its Step-1 unknowns (closed form, Eqs. 19-21), with a
  status;
* the exact basis: for given knots the force is linear in the remaining unknowns,
  ``f(delta) = sum_j theta_j phi_j(delta; knots)``; the columns ``phi_j``, which of them depend
  on the knots, their derivatives with respect to the knots (the polish's Gauss-Newton), and
  the physical parameters (with their Jacobian) from ``theta`` and the knots;
* the simulator: the force as a piecewise-affine function of ``delta`` (breakpoints, and per
  piece a slope and an offset), from which :mod:`pwl_sim.regions` builds its branch regions.

Every other module asks the type of a link (``link.type`` or :func:`spring_type`); none
branches on the kind. A new kind of spring is one subclass registered with :func:`register`
(see ``docs/spring_types.md`` for the contract, and
``test/test_spring_registry.py`` for a spring type defined in a test).

Units: displacement m, force N, stiffness N/m. Short parameter keys (``'k1'``) are relative to
the link; :meth:`SpringType.names` gives the full ``<link>.<key>`` names.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Mapping, Sequence

import numpy as np

from pwl_identifier.method.extraction import (LinkStatus, PwlExtraction, extract_pwl,
                                              extraction_std_errors)
from pwl_identifier.method.legendre import _odd_basis, _series_fitness
from pwl_identifier.method.pwl import clip_knot, expected_clip, pwl_force

__all__ = ['SpringType', 'PwlSpring', 'LinearSpring', 'register', 'unregister',
           'spring_type', 'spring_kinds', 'DEFAULT_KIND', 'piecewise_affine_energy']


class SpringType:
    """Base class of a spring type (module docstring); subclasses set the class attributes and
    implement the methods that raise :class:`NotImplementedError`.

    Class attributes
    ----------------
    kind : str
        The ``<link>.spring`` value of the YAML.
    summary : str
        One line for help texts.
    parameters : tuple of str
        Physical parameters besides the damper's ``c``, in the order of the estimates.
    units : dict
        Unit of every parameter (``'N/m'``, ``'m'``, ``'N'`` ...).
    positive, nonnegative : tuple of str
        Parameters whose true value must be > 0, >= 0 (others: any finite number).
    knots : tuple of str
        The parameters that are knots (m), in the order of the exact basis' knot vector.
    reduced : str or None
        The kind a link of this type reports when its knots are not identified in a window
        (``'linear'``: one stiffness ``k``); ``None`` for a type without knots.
    """

    kind: str = ''
    summary: str = ''
    parameters: tuple = ()
    units: dict = {}
    #: A few words per parameter for help texts (``'primary stiffness'``).
    descriptions: dict = {}
    positive: tuple = ()
    nonnegative: tuple = ()
    knots: tuple = ()
    reduced: str | None = None
    #: Role of every parameter for the adequacy checks: ``'stiffness'`` (N/m, compared
    #: with the link's largest stiffness), ``'knot'`` (m, compared with ``xd``) or anything
    #: else (compared with its own value).
    roles: dict = {}
    #: Parameters that only the samples ``'beyond'`` / ``'inside'`` the knots determine
    #: (the adequacy check of a barely excited knot names them).
    sides: dict = {}

    # ------------------------------------------------------------------ names and truth
    @property
    def n_knots(self) -> int:
        return len(self.knots)

    def names(self, link: str) -> list[str]:
        """Full parameter names ``<link>.c, <link>.<parameter> ...``."""
        return [f'{link}.c'] + [f'{link}.{p}' for p in self.parameters]

    def check_value(self, key: str, value: float) -> str | None:
        """Why the true value ``value`` of parameter ``key`` (short) is invalid, or None."""
        if key in self.positive and not value > 0:
            return 'must be positive'
        if key in self.nonnegative and value < 0:
            return 'must not be negative'
        return None

    # ------------------------------------------------------------------ force
    def force(self, delta, p: Mapping):
        """Spring force, N, at relative displacement ``delta`` (m) for the parameters ``p``
        (short keys; values floats or arrays broadcasting with ``delta``)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ Step 1
    def dpe_terms(self, order: int) -> tuple:
        """Names (short) of the link's Step-1 unknowns besides ``c`` (highest odd order
        ``order`` of the series)."""
        raise NotImplementedError

    def dpe_columns(self, delta: np.ndarray, xd: float, order: int, out: np.ndarray):
        """Write the Step-1 regressors of :meth:`dpe_terms` for ``delta`` (n,) into ``out``
        (n, len(dpe_terms)); ``xd`` is the window's normalising displacement (Eq. 3)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ Step 2
    def step2(self, beta: list, se: list, cov: np.ndarray, xd: float, abs_delta: np.ndarray,
              *, z: float, rtol: float, min_beyond: float) -> dict:
        """Step 2 from the Step-1 unknowns ``beta`` (``dpe_terms``), their standard errors
        ``se`` and covariance ``cov`` (lists / array, ``c`` excluded); ``abs_delta`` (n,) is
        ``|delta|`` of the window. Returns the fields of
        :class:`pwl_identifier.method.result.LinkEstimate` besides name, spring, c, c_se, xd:
        at least ``coefficients``, ``coefficient_std_errors`` and either ``extraction`` (an
        object with ``status``, ``ok``) or ``values``, ``value_std_errors`` (short keys)."""
        raise NotImplementedError

    def values(self, est) -> dict:
        """Physical parameters (short keys, without ``c``) a
        :class:`~pwl_identifier.method.result.LinkEstimate` of this type reports."""
        return dict(est.values)

    def std_errors(self, est) -> dict:
        """Standard errors with the keys of :meth:`values`."""
        return dict(est.value_std_errors)

    def closed_form_knots(self, est) -> tuple | None:
        """The knots Step 2 identified (the polish's seed), or None."""
        return None

    def drop_knots(self, est, status) -> None:
        """Make the Step-2 estimate ``est`` report its link without knots (``status`` says
        why: the noise-aware fit found them not significant or not excited)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ exact basis
    def exact_terms(self) -> tuple:
        """Names (short) of the exact-basis unknowns ``theta`` besides ``c`` (knots given)."""
        raise NotImplementedError

    #: Indices into :meth:`exact_terms` of the columns that depend on the knots.
    knot_columns: tuple = ()

    def exact_fixed_columns(self, delta: np.ndarray, out: np.ndarray):
        """Write the columns that do not depend on the knots into ``out`` (n, n_terms)
        (``out[:, j]`` for ``j`` not in :attr:`knot_columns`)."""
        raise NotImplementedError

    def exact_knot_columns(self, delta: np.ndarray, knots: Sequence[float], out: np.ndarray):
        """Write the columns :attr:`knot_columns` at ``knots`` into ``out``
        (n, len(knot_columns))."""
        raise NotImplementedError

    def knot_derivatives(self, delta: np.ndarray, abs_delta: np.ndarray,
                         knots: Sequence[float], theta: Sequence[float]) -> list:
        """``d f / d knot_i = sum_j theta_j d phi_j / d knot_i`` (n,) for every knot: a list
        of arrays, one per knot (the polish's Jacobian)."""
        raise NotImplementedError

    def exact_values(self, theta: Sequence[float], knots: Sequence[float]) -> dict:
        """Physical parameters (short keys, without ``c``) from ``theta`` and the knots."""
        raise NotImplementedError

    def exact_jacobian(self, theta: Sequence[float], knots: Sequence[float]) -> dict:
        """Per physical parameter its gradient with respect to ``[theta, knots]`` (a list of
        ``len(theta) + n_knots`` numbers): standard errors by the delta method."""
        raise NotImplementedError

    def exact_start(self, values: Mapping) -> tuple:
        """``(theta, knots)`` of the exact basis from physical parameters (inverse of
        :meth:`exact_values`)."""
        raise NotImplementedError

    def knot_bounds(self, xd: float) -> list:
        """``(lo, hi)`` of every knot (m) within a window of normalising displacement ``xd``."""
        return [(1e-9 * xd, (1 - 1e-9) * xd)] * self.n_knots

    def beyond(self, delta: np.ndarray, abs_delta: np.ndarray,
               knots: Sequence[float]) -> np.ndarray:
        """True at the samples beyond the knots (where a knot's effect shows; default
        ``|delta| > knots[0]``)."""
        return abs_delta > knots[0]

    def knot_support(self, delta: np.ndarray, abs_delta: np.ndarray,
                     knots: Sequence[float]) -> tuple:
        """``(samples beyond, samples inside)`` the knots (the excitation rule)."""
        beyond = int(np.count_nonzero(self.beyond(delta, abs_delta, knots)))
        return beyond, abs_delta.shape[0] - beyond

    def knot_change(self, theta: Sequence[float]) -> tuple:
        """``(j, scale)``: the index into ``theta`` of the unknown that vanishes when the
        knots do not matter, and the scale it is compared with (the polish's and the
        noise-aware fit's significance test of a knot)."""
        raise NotImplementedError

    def without_knots(self) -> 'SpringType':
        """The type a link of this type is fitted as when its knots are not identified."""
        return self if not self.knots else spring_type(self.reduced)

    def profile_columns(self, delta: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """The knot column (:attr:`knot_columns` must be one column, ``n_knots`` one) at
        every candidate knot, (n, len(candidates)): the polish's knot search."""
        out = np.empty((delta.shape[0], candidates.shape[0]))
        for g, x in enumerate(candidates.tolist()):
            self.exact_knot_columns(delta, (x,), out[:, g:g + 1])
        return out

    def noisy_knot_columns(self, delta, delta_inst, knots, s, out, out_inst):
        """Knot columns of the measured ``delta`` and of the instruments ``delta_inst``
        (noise std ``s`` of ``delta``, m) for the instrumental-variable fit: default the
        plain columns; a type whose columns are nonlinear near a knot corrects the measured
        ones for the expected blur (see :mod:`pwl_identifier.method.eiv`)."""
        self.exact_knot_columns(delta, knots, out)
        self.exact_knot_columns(delta_inst, knots, out_inst)

    # ------------------------------------------------------------------ simulator
    def pieces(self, p: Mapping) -> tuple:
        """The force as a piecewise-affine function for the simulator: ``(breaks, slopes,
        offsets)`` (lists; ``breaks`` ascending, m; ``f = slopes[j] delta + offsets[j]`` on
        piece ``j``, between ``breaks[j - 1]`` and ``breaks[j]``)."""
        raise NotImplementedError

    def energy(self, delta, p: Mapping):
        """Potential energy ``int_0^delta f``, J (default: from :meth:`pieces`)."""
        return piecewise_affine_energy(delta, *self.pieces(p))


def piecewise_affine_energy(delta, breaks, slopes, offsets):
    """``int_0^delta f(x) dx`` of a piecewise-affine force (see :meth:`SpringType.pieces`)."""
    d = np.asarray(delta, dtype=float)
    lo_d, hi_d = np.minimum(d, 0.0), np.maximum(d, 0.0)
    edges = [-math.inf] + list(breaks) + [math.inf]
    out = np.zeros_like(d)
    for j, (s, o) in enumerate(zip(slopes, offsets)):
        a = np.clip(lo_d, edges[j], edges[j + 1])
        b = np.clip(hi_d, edges[j], edges[j + 1])
        out += 0.5 * s * (b * b - a * a) + o * (b - a)
    return np.where(d < 0, -out, out)


class LinearSpring(SpringType):
    """A linear spring, ``f = k delta``."""

    kind = 'linear'
    summary = 'linear spring, f = k delta'
    parameters = ('k',)
    units = {'k': 'N/m'}
    descriptions = {'k': 'stiffness'}
    nonnegative = ('k',)
    roles = {'k': 'stiffness'}

    def force(self, delta, p):
        return p['k'] * np.asarray(delta, dtype=float)

    def dpe_terms(self, order):
        return ('k',)

    def dpe_columns(self, delta, xd, order, out):
        out[:, 0] = delta

    def step2(self, beta, se, cov, xd, abs_delta, *, z, rtol, min_beyond):
        return dict(coefficients=np.array(beta), coefficient_std_errors=np.array(se),
                    extraction=None, k=beta[0], k_se=se[0])

    def values(self, est):
        return {'k': est.k}

    def std_errors(self, est):
        return {'k': est.k_se}

    def exact_terms(self):
        return ('k',)

    def exact_fixed_columns(self, delta, out):
        out[:, 0] = delta

    def exact_values(self, theta, knots):
        return {'k': float(theta[0])}

    def exact_jacobian(self, theta, knots):
        return {'k': [1.0]}

    def exact_start(self, values):
        return (values['k'],), ()

    def pieces(self, p):
        return [], [p['k']], [0.0]

    def energy(self, delta, p):
        delta = np.asarray(delta, dtype=float)
        return 0.5 * p['k'] * delta * delta


class PwlSpring(SpringType):
    """The symmetric piecewise-linear spring of Eq. (1): ``k1`` inside ``|delta| <= xs``,
    ``k2`` outside; Step 1 with odd Legendre polynomials (Eq. 24), Step 2 by Eqs. (19)-(21)."""

    kind = 'pwl'
    summary = 'symmetric piecewise-linear spring (Eq. 1): k1 inside |delta| <= xs, k2 outside'
    parameters = ('k1', 'k2', 'xs')
    units = {'k1': 'N/m', 'k2': 'N/m', 'xs': 'm'}
    descriptions = {'k1': 'primary stiffness', 'k2': 'secondary stiffness', 'xs': 'knot'}
    nonnegative = ('k1', 'k2')
    positive = ('xs',)
    knots = ('xs',)
    reduced = 'linear'
    knot_columns = (1,)
    roles = {'k1': 'stiffness', 'k2': 'stiffness', 'xs': 'knot'}
    sides = {'beyond': ('k2', 'xs'), 'inside': ('k1', 'xs')}

    def force(self, delta, p):
        return pwl_force(delta, p['k1'], p['k2'], p['xs'])

    # Step 1 ---------------------------------------------------------------
    def dpe_terms(self, order):
        return _odd_terms(order)

    def dpe_columns(self, delta, xd, order, out):
        _odd_basis(delta, xd, order, out)                       # P_k(delta / xd)

    # Step 2 ---------------------------------------------------------------
    def step2(self, beta, se, cov, xd, abs_delta, *, z, rtol, min_beyond):
        a, a_se = beta, se
        n_a = len(a)
        ex = extract_pwl(a[0], a[1] if n_a > 1 else 0.0, a[2] if n_a > 2 else 0.0, xd,
                         se_a3=a_se[1] if n_a > 1 else None, z=z, rtol=rtol)
        ok = ex.ok
        if ok:
            beyond = int(np.count_nonzero(abs_delta > ex.xs))
            if beyond < max(3, min_beyond * abs_delta.shape[0]):
                ex = PwlExtraction(None, ex.k, ex.k, LinkStatus.KNOT_NOT_EXCITED, ex.k,
                                   t_a3=ex.t_a3)
                ok = False
        if ok and n_a >= 3:
            se_phys = extraction_std_errors(ex, a, cov[:3, :3].tolist())
            fit = _series_fitness(a, ex.r1, ex.r2, ex.eta_s)
        else:
            se_phys = (math.nan, math.nan, math.nan)
            fit = math.nan
        return dict(coefficients=np.array(a), coefficient_std_errors=np.array(a_se),
                    extraction=ex, xs_se=se_phys[0], k1_se=se_phys[1], k2_se=se_phys[2],
                    k_se=a_se[0] / xd, fitness=fit)

    def values(self, est):
        ex = est.extraction
        if ex is not None and ex.ok:
            return {'k1': ex.k1, 'k2': ex.k2, 'xs': ex.xs}
        return {'k': est.k}

    def std_errors(self, est):
        ex = est.extraction
        if ex is not None and ex.ok:
            return {'k1': est.k1_se, 'k2': est.k2_se, 'xs': est.xs_se}
        return {'k': est.k_se}

    def closed_form_knots(self, est):
        ex = est.extraction
        return (float(ex.xs),) if ex is not None and ex.ok else None

    def drop_knots(self, est, status):
        k = est.k
        est.extraction = PwlExtraction(None, k, k, status, k, t_a3=est.extraction.t_a3)
        est.xs_se = est.k1_se = est.k2_se = math.nan

    # exact basis: f = k2 delta + dk clip(delta, -xs, xs), dk = k1 - k2 ---------------
    def exact_terms(self):
        return ('k2', 'dk')

    def exact_fixed_columns(self, delta, out):
        out[:, 0] = delta

    def exact_knot_columns(self, delta, knots, out):
        clip_knot(delta, knots[0], out=out[:, 0])

    def knot_derivatives(self, delta, abs_delta, knots, theta):
        # d clip(delta, -xs, xs) / dxs = sign(delta) [|delta| > xs]
        return [theta[1] * np.sign(delta) * (abs_delta > knots[0])]

    def exact_values(self, theta, knots):
        k2 = float(theta[0])
        return {'k1': k2 + float(theta[1]), 'k2': k2, 'xs': float(knots[0])}

    def exact_jacobian(self, theta, knots):
        return {'k1': [1.0, 1.0, 0.0], 'k2': [1.0, 0.0, 0.0], 'xs': [0.0, 0.0, 1.0]}

    def exact_start(self, values):
        return (values['k2'], values['k1'] - values['k2']), (values['xs'],)

    def knot_change(self, theta):
        k2, dk = float(theta[0]), float(theta[1])
        return 1, max(abs(k2 + dk), abs(k2))

    def profile_columns(self, delta, candidates):
        return clip_knot(delta[:, None], candidates)

    def noisy_knot_columns(self, delta, delta_inst, knots, s, out, out_inst):
        xs = knots[0]
        cz = clip_knot(delta_inst, xs)
        out[:, 0] = clip_knot(delta, xs) - (expected_clip(delta_inst, xs, s) - cz)
        out_inst[:, 0] = cz

    # simulator ---------------------------------------------------------------
    def pieces(self, p):
        k1, k2, xs = p['k1'], p['k2'], p['xs']
        jump = (k1 - k2) * xs
        return [-xs, xs], [k2, k1, k2], [-jump, 0.0, jump]

    def energy(self, delta, p):
        # k1 delta^2 / 2 inside |delta| <= xs; outside
        # k1 xs^2 / 2 + k1 xs (|delta| - xs) + k2 (|delta| - xs)^2 / 2
        k1, k2, xs = p['k1'], p['k2'], p['xs']
        a = np.abs(np.asarray(delta, float))
        inner = np.minimum(a, xs)
        outer = a - inner
        return 0.5 * k1 * inner ** 2 + k1 * inner * outer + 0.5 * k2 * outer ** 2


@lru_cache(maxsize=None)
def _odd_terms(order: int) -> tuple:
    """``('a1', 'a3', ..., 'a<order>')`` (cached: asked for on every design build)."""
    return tuple(f'a{k}' for k in range(1, order + 1, 2))


#: The kind of a link whose description names none.
DEFAULT_KIND = 'pwl'

_REGISTRY: dict[str, SpringType] = {}


def register(spring, replace: bool = False) -> SpringType:
    """Register a spring type (a :class:`SpringType` subclass or instance) under its
    ``kind``; returns the instance. Also usable as a class decorator."""
    inst = spring() if isinstance(spring, type) else spring
    if not isinstance(inst, SpringType) or not inst.kind or not isinstance(inst.kind, str):
        raise TypeError(f'not a SpringType with a kind: {spring!r}')
    if inst.kind in _REGISTRY and not replace:
        raise ValueError(f'spring type {inst.kind!r} is registered already')
    reserved = {'c', 'between', 'spring'}
    clash = reserved & (set(inst.parameters) | set(inst.exact_terms()))
    if clash or '.' in ''.join(inst.parameters):
        raise ValueError(f'spring type {inst.kind!r}: invalid parameter names {sorted(clash)}')
    inst._parameter_set = frozenset(inst.parameters)
    kc = list(inst.knot_columns)
    inst._knot_slice = slice(kc[0], kc[-1] + 1) \
        if kc and kc == list(range(kc[0], kc[-1] + 1)) else None
    _REGISTRY[inst.kind] = inst
    return spring


def unregister(kind: str) -> None:
    """Remove a spring type (tests); the built-in types cannot be removed."""
    if kind in (LinearSpring.kind, PwlSpring.kind):
        raise ValueError(f'the built-in spring type {kind!r} cannot be removed')
    _REGISTRY.pop(kind, None)


def spring_type(kind: str) -> SpringType:
    """The registered type of ``kind``; ``KeyError`` naming the known kinds."""
    try:
        return _REGISTRY[kind]
    except (KeyError, TypeError):
        raise KeyError(f'unknown spring type {kind!r} (known: {spring_kinds()})') from None


def spring_kinds() -> tuple:
    """The registered kinds, built-in first."""
    return tuple(_REGISTRY)


def resolve(kind: str, keys) -> SpringType:
    """The type whose parameters ``keys`` (a dict, short keys) are: ``kind`` or the type it
    reduces to."""
    spring = _REGISTRY[kind] if kind in _REGISTRY else spring_type(kind)
    if spring.reduced is None or keys.keys() >= spring._parameter_set:
        return spring
    return _REGISTRY[spring.reduced]
