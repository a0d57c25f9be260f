"""External forces at the forced DOFs: harmonic, band-limited white noise, swept sine, multisine.

Every excitation is a function of time ``u(t)`` in N, defined between samples too (the RK4 stages
need it at ``t + h/2``); :class:`ForceSource` evaluates it on the integrator's fine grid
(``t_i = i / fine_rate``) and is reproducible from its seed, whatever the chunking of the requests.

Kinds and their parameters (YAML ``excitation: {<dof>: {type: <kind>, ...}}``):

``harmonic``
    ``amplitude`` (N), ``frequency`` (Hz), ``phase`` (rad, default 0):
    ``u = amplitude * sin(2 pi frequency t + phase)`` (the paper's excitation).
``white_noise``
    ``amplitude`` (rms, N), ``f_min`` (Hz, default 0), ``f_max`` (Hz, default ``rate_hz / 4``):
    Gaussian white noise, band-limited by an 8th-order Butterworth filter (low-pass when
    ``f_min == 0``, else band-pass), scaled to the given rms in the stationary state (the filter
    starts at rest). It is generated at ``4 * rate_hz`` and linearly interpolated between those
    points, so the force is the same function of time for every ``substeps``.
``swept_sine``
    ``amplitude`` (N), ``f_start``, ``f_stop`` (Hz), ``sweep_time`` (s, default: the duration):
    linear sweep of the instantaneous frequency from ``f_start`` to ``f_stop`` over
    ``sweep_time``, then repeated, the phase continuous.
``multisine``
    ``amplitude`` (N per component), ``frequencies`` (Hz, list), ``phases`` (rad, list; default
    Schroeder phases ``-pi k (k - 1) / K``, a low crest factor):
    ``u = amplitude * sum_k sin(2 pi f_k t + phase_k)``.
``none``
    No force (a forced DOF whose force is measured as zero).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from pwl_identifier.method.system import SystemDescription, flatten_parameters

__all__ = ['KINDS', 'ExcitationError', 'Excitation', 'ForceSource', 'excitation_from_parameters',
           'NOISE_OVERSAMPLING']

#: Excitation kinds and the parameters each accepts (required ones first, then optional).
KINDS = {
    'harmonic': (('amplitude', 'frequency'), ('phase',)),
    'white_noise': (('amplitude',), ('f_min', 'f_max')),
    'swept_sine': (('amplitude', 'f_start', 'f_stop'), ('sweep_time',)),
    'multisine': (('amplitude', 'frequencies'), ('phases',)),
    'none': ((), ()),
}
#: White noise is generated at this multiple of the sample rate, then interpolated linearly.
NOISE_OVERSAMPLING = 4
_NOISE_BLOCK = 4096
_NOISE_ORDER = 8


class ExcitationError(ValueError):
    """An invalid excitation; the message names the parameter (``excitation.<dof>.<key>``)."""


class Excitation:
    """One DOF's external force: a kind and its parameters (SI units, see module docstring).

    Examples
    --------
    >>> Excitation('harmonic', amplitude=600.0, frequency=60.0)
    Excitation('harmonic', amplitude=600.0, frequency=60.0)
    """

    def __init__(self, kind: str, **params: Any):
        self.kind = kind
        self.params = dict(params)

    def __repr__(self):
        args = ''.join(f', {k}={v!r}' for k, v in self.params.items())
        return f'Excitation({self.kind!r}{args})'

    def __eq__(self, other):
        return isinstance(other, Excitation) and (self.kind, self.params) == \
            (other.kind, other.params)

    def max_frequency(self) -> float:
        """The highest frequency in the force, Hz (0 for ``none``)."""
        p = self.params
        if self.kind == 'harmonic':
            return float(p['frequency'])
        if self.kind == 'white_noise':
            return float(p.get('f_max', 0.0))
        if self.kind == 'swept_sine':
            return max(float(p['f_start']), float(p['f_stop']))
        if self.kind == 'multisine':
            return max(float(f) for f in p['frequencies'])
        return 0.0

    def checked(self, prefix: str, rate_hz: float, duration: float) -> 'Excitation':
        """A validated copy with defaults filled in (floats, lists of floats).

        Parameters
        ----------
        prefix : str
            Parameter name prefix for messages, e.g. ``'excitation.x.'``.
        rate_hz, duration : float
            Sample rate (Hz) and duration (s, 0 = unbounded) of the simulation.

        Raises
        ------
        ExcitationError
            Naming the offending parameter.
        """
        self._check_keys(prefix)
        c = _ParameterCheck(self.params, prefix, rate_hz)
        _KIND_CHECKS[self.kind](c, duration)
        return Excitation(self.kind, **c.checked)

    def _check_keys(self, prefix: str) -> None:
        """The kind is known, every parameter is the kind's and the required ones are given."""
        if self.kind not in KINDS:
            raise ExcitationError(f"'{prefix}type' must be one of {sorted(KINDS)}, "
                                  f'got {self.kind!r}')
        required, optional = KINDS[self.kind]
        for key in self.params:
            if key not in required + optional:
                raise ExcitationError(f"'{prefix}{key}' is not a parameter of a {self.kind} "
                                      f'excitation (it takes {list(required + optional)})')
        for key in required:
            if key not in self.params:
                raise ExcitationError(f"'{prefix}{key}' is missing (a {self.kind} excitation "
                                      f'needs {list(required)})')


class _ParameterCheck:
    """Checks an excitation's parameters one by one, collecting the checked values (floats,
    lists of floats) in :attr:`checked` in the order they are checked."""

    def __init__(self, params: Mapping[str, Any], prefix: str, rate_hz: float):
        self.params, self.prefix, self.rate_hz = params, prefix, rate_hz
        self.checked: dict[str, Any] = {}

    def num(self, key, default=None, lo=None, lo_open=False, hi=None) -> float:
        """A finite number, ``>= lo`` (``> lo`` if ``lo_open``) and ``<= hi`` (a Nyquist
        bound)."""
        prefix = self.prefix
        v = self.params.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ExcitationError(f"'{prefix}{key}' must be a finite number, got {v!r}")
        v = float(v)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise ExcitationError(f"'{prefix}{key}' must be {'>' if lo_open else '>='} "
                                  f'{lo:g}, got {v:g}')
        if hi is not None and v > hi:
            raise ExcitationError(f"'{prefix}{key}' must be <= {hi:g} (half the sample rate "
                                  f'{self.rate_hz:g} Hz), got {v:g}')
        self.checked[key] = v
        return v

    def nums(self, key, default=None) -> list:
        """A non-empty list of finite numbers."""
        prefix = self.prefix
        v = self.params.get(key, default)
        if isinstance(v, (str, bytes)) or not hasattr(v, '__len__') or len(v) == 0:
            raise ExcitationError(f"'{prefix}{key}' must be a non-empty list of numbers, "
                                  f'got {v!r}')
        out = []
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float, np.floating)) \
                    or not math.isfinite(x):
                raise ExcitationError(f"'{prefix}{key}' must hold finite numbers, got {v!r}")
            out.append(float(x))
        self.checked[key] = out
        return out


def _check_harmonic(c: _ParameterCheck, duration: float) -> None:
    c.num('amplitude', lo=0.0)
    c.num('frequency', lo=0.0, lo_open=True)
    c.num('phase', 0.0)


def _check_white_noise(c: _ParameterCheck, duration: float) -> None:
    c.num('amplitude', lo=0.0)
    f_min = c.num('f_min', 0.0, lo=0.0)
    c.num('f_max', c.rate_hz / 4.0, lo=f_min, lo_open=True, hi=0.5 * c.rate_hz)


def _check_swept_sine(c: _ParameterCheck, duration: float) -> None:
    c.num('amplitude', lo=0.0)
    c.num('f_start', lo=0.0)
    c.num('f_stop', lo=0.0)
    if 'sweep_time' not in c.params and not duration > 0:
        raise ExcitationError(f"'{c.prefix}sweep_time' is needed when the duration is 0 "
                              '(run until stopped)')
    c.num('sweep_time', duration, lo=0.0, lo_open=True)


def _check_multisine(c: _ParameterCheck, duration: float) -> None:
    c.num('amplitude', lo=0.0)
    freqs = c.nums('frequencies')
    if min(freqs) <= 0:
        raise ExcitationError(f"'{c.prefix}frequencies' must be > 0, got {freqs!r}")
    if 'phases' in c.params:
        ph = c.nums('phases')
        if len(ph) != len(freqs):
            raise ExcitationError(f"'{c.prefix}phases' must have one phase per frequency "
                                  f'({len(freqs)}), got {len(ph)}')
    else:
        K = len(freqs)
        c.checked['phases'] = [-math.pi * k * (k - 1) / K for k in range(1, K + 1)]


#: The checks of every kind's parameters (:meth:`Excitation.checked`), by kind.
_KIND_CHECKS = {'harmonic': _check_harmonic, 'white_noise': _check_white_noise,
                'swept_sine': _check_swept_sine, 'multisine': _check_multisine,
                'none': lambda c, duration: None}


class ForceSource:
    """The force of one checked :class:`Excitation` on a fine time grid, in N.

    Parameters
    ----------
    excitation : Excitation
        A checked excitation (:meth:`Excitation.checked`).
    rate_hz : float
        Sample rate, Hz.
    seed : int
        Seed of the random kinds.
    stream : int
        Index of this source among the simulation's sources (independent random streams).

    Notes
    -----
    :meth:`fine` must be called with non-decreasing start indices (the random kind generates its
    samples in order and keeps only what later requests can still need).
    """

    def __init__(self, excitation: Excitation, rate_hz: float, seed: int, stream: int):
        self.exc = excitation
        self.kind = excitation.kind
        self.rate = float(rate_hz)
        self.seed = int(seed)
        self.stream = int(stream)
        if self.kind == 'white_noise':
            self._init_noise()

    # ------------------------------------------------------------------ analytic
    def at_times(self, t):
        """Force at times ``t`` (s) for the deterministic kinds (not ``white_noise``)."""
        p, t = self.exc.params, np.asarray(t, float)
        if self.kind == 'harmonic':
            return p['amplitude'] * np.sin(2.0 * np.pi * p['frequency'] * t + p['phase'])
        if self.kind == 'swept_sine':
            T, f0, f1 = p['sweep_time'], p['f_start'], p['f_stop']
            k = np.floor(t / T)
            tau = t - k * T
            phase_T = f0 * T + 0.5 * (f1 - f0) * T       # cycles per sweep
            cycles = k * phase_T + f0 * tau + 0.5 * (f1 - f0) * tau * tau / T
            return p['amplitude'] * np.sin(2.0 * np.pi * cycles)
        if self.kind == 'multisine':
            f = np.asarray(p['frequencies'])
            ph = np.asarray(p['phases'])
            return p['amplitude'] * np.sin(2.0 * np.pi * t[..., None] * f + ph).sum(axis=-1)
        if self.kind == 'none':
            return np.zeros_like(t)
        raise ValueError(f'{self.kind} has no closed form; use fine()')

    # ------------------------------------------------------------------ white noise
    def _init_noise(self):
        from scipy import signal

        p = self.exc.params
        fb = NOISE_OVERSAMPLING * self.rate
        if p['f_min'] > 0:
            sos = signal.butter(_NOISE_ORDER // 2, [p['f_min'], p['f_max']], 'bandpass', fs=fb,
                                output='sos')
        else:
            sos = signal.butter(_NOISE_ORDER, p['f_max'], 'lowpass', fs=fb, output='sos')
        # stationary output variance of unit white input: (1/pi) int_0^pi |H|^2 dw
        w, H = signal.sosfreqz(sos, worN=1 << 18)
        gain2 = np.trapezoid(np.abs(H) ** 2, w) / np.pi
        self._sos = sos
        self._scale = p['amplitude'] / math.sqrt(gain2) if gain2 > 0 else 0.0
        self._zi = np.zeros((sos.shape[0], 2))
        self._buf = np.zeros(0)          # base samples _buf0 .. _buf0 + len - 1
        self._buf0 = 0
        self._next_block = 0

    def _base(self, j0: int, j1: int) -> np.ndarray:
        """Base-grid noise samples ``j0 .. j1`` inclusive (``t = j / (4 rate)``)."""
        from scipy import signal

        if j0 < self._buf0:
            raise ValueError('ForceSource.fine: requests must not go back in time')
        while self._buf0 + self._buf.size <= j1:
            ss = np.random.SeedSequence([self.seed, 1, self.stream, self._next_block])
            raw = np.random.default_rng(ss).standard_normal(_NOISE_BLOCK) * self._scale
            y, self._zi = signal.sosfilt(self._sos, raw, zi=self._zi)
            self._buf = np.concatenate([self._buf, y])
            self._next_block += 1
        drop = j0 - self._buf0
        if drop > 0:
            self._buf = self._buf[drop:]
            self._buf0 = j0
        return self._buf[j0 - self._buf0:j1 - self._buf0 + 1]

    # ------------------------------------------------------------------ fine grid
    def fine(self, i0: int, count: int, substeps: int) -> np.ndarray:
        """Force at fine-grid indices ``i0 .. i0 + count - 1``, N.

        The fine grid has ``2 * substeps`` points per sample interval: index ``i`` is at
        ``t = i / (2 * substeps * rate_hz)``; index ``2 * substeps * k`` is sample ``k``.
        """
        i = np.arange(i0, i0 + count, dtype=np.int64)
        S2 = 2 * int(substeps)
        if self.kind != 'white_noise':
            return self.at_times(i / (S2 * self.rate))
        # base index of fine point i: i * OS / S2 = (i * OS) // S2 + frac, exact in integers
        num = i * NOISE_OVERSAMPLING
        j = num // S2
        frac = (num - j * S2) / S2
        base = self._base(int(j[0]), int(j[-1]) + 1)
        lo = base[j - j[0]]
        hi = base[j - j[0] + 1]
        return lo + frac * (hi - lo)


def excitation_from_parameters(flat_params: Mapping[str, Any],
                               desc: SystemDescription) -> dict[str, Excitation]:
    """The excitation of every forced DOF from ROS-style parameters.

    Reads ``excitation.<dof>.type`` and that kind's parameters (``excitation.<dof>.amplitude``,
    ...); nested mappings are accepted too. Values are checked only for presence and names here;
    :meth:`Excitation.checked` (called by the simulator) checks them against the sample rate.

    Raises
    ------
    ExcitationError
        For a forced DOF without excitation, an excitation of an unforced or unknown DOF, an
        unknown kind or parameter; the message names the parameter.
    """
    flat = flatten_parameters(flat_params)
    by_dof: dict[str, dict[str, Any]] = {}
    for key, value in flat.items():
        if not key.startswith('excitation.'):
            continue
        parts = key.split('.')
        if len(parts) != 3:
            raise ExcitationError(f"'{key}': expected excitation.<dof>.<parameter>")
        _, dof, name = parts
        if dof not in desc.dofs:
            raise ExcitationError(f"'{key}': unknown DOF {dof!r} (DOFs: {list(desc.dofs)})")
        if dof not in desc.forced:
            raise ExcitationError(f"'{key}': DOF {dof!r} is not in 'forced' {list(desc.forced)}")
        by_dof.setdefault(dof, {})[name] = value
    out = {}
    for dof in desc.forced:
        prefix = f'excitation.{dof}.'
        params = by_dof.get(dof)
        if params is None or 'type' not in params:
            raise ExcitationError(f"'{prefix}type' is missing (every forced DOF needs an "
                                  'excitation; use type: none for no force)')
        kind = params.pop('type')
        if kind not in KINDS:
            raise ExcitationError(f"'{prefix}type' must be one of {sorted(KINDS)}, got {kind!r}")
        required, optional = KINDS[kind]
        for name in params:
            if name not in required + optional:
                raise ExcitationError(f"'{prefix}{name}' is not a parameter of a {kind} "
                                      f'excitation (it takes {list(required + optional)})')
        out[dof] = Excitation(kind, **params)
    return out
