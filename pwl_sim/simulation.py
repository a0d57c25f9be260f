"""Simulations of a described system: the streaming :class:`Simulator` and :func:`simulate`.

Sample ``k`` is at ``t = k / rate_hz`` (``k = 0`` is the initial state). Displacement, velocity
and acceleration come from the noise-free dynamics (RK4, :mod:`pwl_sim.integrate`); the
acceleration is evaluated from the equation of motion at each sample (what an accelerometer
measures), so ``m a + c v + f(x) - u = 0`` holds on the clean samples to rounding. Measurement
noise, when asked for, is added to the reported samples of all four channels afterwards.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np

from pwl_identifier.contract import SAMPLE_TOPICS
from pwl_identifier.method.system import SystemDescription

from .excitation import Excitation, ExcitationError, ForceSource
from .integrate import RK4Integrator
from .model import Model
from .noise import GaussianNoise

__all__ = ['DEFAULT_SUBSTEPS', 'DEFAULT_NOISE_WINDOW', 'SimulationError', 'Simulation',
           'Simulator', 'simulate']

#: Default RK4 substeps per sample.
#:
#: Measured (``benchmarks/bench_sim.py --convergence``: RK4 at ``substeps`` vs ``2 * substeps``,
#: max |difference| / max |response|, displacement), with the knot crossings located
#: (:mod:`pwl_sim.integrate`): the paper's 3DOF case (10 s at 500 Hz) changes by 1.7e-7 (1),
#: 1.1e-8 (2), 6.7e-10 (4), 4.2e-11 (8), 2.6e-12 (16): fourth order, and 8 leaves four decades
#: under the 1e-6 the tests ask. Without locating the knots, RK4's order drops to about 2 at the
#: kinks (6.5e-5, 1.2e-5, 4.0e-6, 8.7e-7, 1.6e-7). The paper's SDOF case (60 Hz forcing, damping
#: ratio 0.26 %) is sensitive to initial errors: two integrations that differ by rounding or by
#: the step part after about 1.5 s, for any step (differences grow about tenfold every 0.2 s), so
#: no step makes its whole 4 s record converge; over its first 0.3 s the default changes by 9e-8
#: (1.5e-4 for plain RK4). The samples satisfy the equation of motion either way, which is what
#: identification needs.
DEFAULT_SUBSTEPS = 8
#: Seconds of clean response whose RMS sets the noise level when the duration is unbounded.
DEFAULT_NOISE_WINDOW = 10.0
#: The default noise window of a bounded run is its whole duration, up to this many seconds.
MAX_DEFAULT_NOISE_WINDOW = 60.0
_CAL_CHUNK = 8192


class SimulationError(ValueError):
    """Invalid simulation settings; the message names the parameter."""


@dataclass
class Simulation:
    """Sampled response of a simulation (or of one chunk of a streaming one).

    Attributes
    ----------
    t : ndarray, shape (k,)
        Sample times, s (``k0 / rate_hz`` onwards).
    displacement, velocity, acceleration : ndarray, shape (k, n_dofs)
        m, m/s, m/s^2, columns in ``dofs`` order.
    force : ndarray, shape (k, n_forced)
        N, columns in ``forced`` order.
    dofs, forced : tuple of str
        Column names.
    truth : dict
        True parameter values by name (``x.m``, ``f.k1`` ...).
    rate_hz : float
        Sample rate, Hz.
    substeps : int
        RK4 steps per sample interval.
    noise : float
        Measurement noise as a fraction of each channel's RMS (0: noise-free).
    seed : int
        Seed.
    k0 : int
        Index of the first sample.
    noise_std : dict or None
        Standard deviation (SI units) of the added noise per channel name
        (``displacement`` ...), arrays over the channel's columns; None when noise-free.
    """

    t: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    force: np.ndarray
    dofs: tuple
    forced: tuple
    truth: dict
    rate_hz: float
    substeps: int
    noise: float = 0.0
    seed: int = 0
    k0: int = 0
    noise_std: dict | None = None
    _clean: 'Simulation | None' = field(default=None, repr=False)

    CHANNELS = SAMPLE_TOPICS     # the sample topics, one channel each

    @property
    def clean(self) -> 'Simulation':
        """The noise-free samples (``self`` when noise-free)."""
        return self if self._clean is None else self._clean

    @property
    def n_samples(self) -> int:
        return self.t.size

    def channel(self, name: str) -> np.ndarray:
        """One of :attr:`CHANNELS` by name."""
        if name not in self.CHANNELS:
            raise KeyError(f'unknown channel {name!r} (channels: {self.CHANNELS})')
        return getattr(self, name)

    def save_npz(self, path) -> None:
        """Write the samples (and the clean ones, when noisy) to a ``.npz`` file."""
        data = dict(t=self.t, displacement=self.displacement, velocity=self.velocity,
                    acceleration=self.acceleration, force=self.force,
                    dofs=np.array(self.dofs, dtype=str), forced=np.array(self.forced, dtype=str),
                    truth_names=np.array(list(self.truth), dtype=str),
                    truth_values=np.array(list(self.truth.values()), dtype=float),
                    rate_hz=self.rate_hz, substeps=self.substeps, noise=self.noise,
                    seed=self.seed)
        if self._clean is not None:
            for ch in self.CHANNELS:
                data[f'clean_{ch}'] = getattr(self._clean, ch)
        np.savez(path, **data)


def _initial(values, desc: SystemDescription, what: str) -> np.ndarray:
    n = desc.n_dofs
    if values is None:
        return np.zeros(n)
    if isinstance(values, Mapping):
        out = np.zeros(n)
        for dof, v in values.items():
            if dof not in desc.dofs:
                raise SimulationError(f"{what}: unknown DOF {dof!r} (DOFs: {list(desc.dofs)})")
            out[desc.dof_index(dof)] = v
    else:
        out = np.asarray(values, dtype=float).reshape(-1)
        if out.size != n:
            raise SimulationError(f'{what} must have one value per DOF ({n}), got {out.size}')
    if not np.all(np.isfinite(out)):
        raise SimulationError(f'{what} must be finite, got {out.tolist()}')
    return out


def _checked_rate(rate_hz) -> float:
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) \
            or not math.isfinite(rate_hz) or rate_hz <= 0:
        raise SimulationError(f"'rate_hz' must be a positive number, got {rate_hz!r}")
    return float(rate_hz)


def _checked_substeps(substeps) -> int:
    """``substeps`` as an int (None or 0: :data:`DEFAULT_SUBSTEPS`)."""
    if substeps is None or substeps == 0:
        substeps = DEFAULT_SUBSTEPS
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) \
            or substeps < 1:
        raise SimulationError(f"'substeps' must be a positive integer, got {substeps!r}")
    return int(substeps)


def _checked_non_negative(name: str, v, lo: float = 0.0) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or v < lo:
        raise SimulationError(f"'{name}' must be a number >= {lo:g}, got {v!r}")
    return float(v)


def _checked_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SimulationError(f"'seed' must be a non-negative integer, got {seed!r}")
    return int(seed)


def _checked_excitation(desc: SystemDescription, excitation, rate_hz: float,
                        duration: float) -> dict:
    """Every forced DOF's :meth:`Excitation.checked` (and no other DOF's), by DOF."""
    excitation = dict(excitation or {})
    for dof in excitation:
        if dof not in desc.forced:
            raise ExcitationError(f"'excitation.{dof}': DOF {dof!r} is not in 'forced' "
                                  f'{list(desc.forced)}')
    checked = {}
    for dof in desc.forced:
        if dof not in excitation:
            raise ExcitationError(f"'excitation.{dof}.type' is missing (every forced DOF "
                                  'needs an excitation; use type: none for no force)')
        exc = excitation[dof]
        if not isinstance(exc, Excitation):
            raise ExcitationError(f"'excitation.{dof}' must be an Excitation, got {exc!r}")
        checked[dof] = exc.checked(f'excitation.{dof}.', rate_hz, duration)
    return checked


def _channels_rms(chunks) -> np.ndarray:
    """RMS per column of the concatenated ``chunks`` (each (k, c)), accumulated chunk by chunk."""
    total = None
    count = 0
    for c in chunks:
        s = np.sum(c * c, axis=0)
        total = s if total is None else total + s
        count += c.shape[0]
    return np.sqrt(total / count)


class Simulator:
    """A streaming simulation: :meth:`step` returns the next ``n`` samples.

    Parameters
    ----------
    desc : SystemDescription
        The system, with every true value (``desc.require_truth()``).
    rate_hz : float
        Sample rate, Hz.
    excitation : mapping of str to Excitation
        The force of every forced DOF (``desc.forced``).
    substeps : int, optional
        RK4 steps per sample interval; default :data:`DEFAULT_SUBSTEPS`.
    noise : float, optional
        Measurement noise standard deviation as a fraction of each channel's RMS (0.05 = the
        paper's 5 %); per channel, added to displacement, velocity, acceleration and force.
    seed : int, optional
        Seed of the random excitation and of the measurement noise.
    x0, v0 : mapping of DOF to float or array_like, optional
        Initial displacement (m) and velocity (m/s); default at rest.
    duration : float, optional
        Length of the whole simulation, s (0: unbounded); the default ``sweep_time`` of a swept
        sine and the default noise window.
    noise_window : float, optional
        Seconds of clean response (from t = 0) whose RMS sets the noise level; 0: the whole
        ``duration`` (the paper's definition) up to :data:`MAX_DEFAULT_NOISE_WINDOW` s, or
        :data:`DEFAULT_NOISE_WINDOW` s if unbounded.
    locate_knots : bool, optional
        Step exactly to every knot crossing (default; RK4 keeps its fourth order), or plain RK4
        on the kinked equations (second order at the kinks; about as fast as the default on the
        paper's cases, ``benchmarks/bench_sim.py``).

    Notes
    -----
    The samples depend only on the arguments, not on how the requests are chunked: the same
    seed gives bit-identical samples from one ``step(n)`` or many smaller ones. With noise, the
    first :meth:`step` first simulates the noise window once (noise-free) to get the RMS.
    """

    def __init__(self, desc: SystemDescription, rate_hz: float,
                 excitation: Mapping[str, Excitation] | None = None,
                 substeps: int | None = None, noise: float = 0.0, seed: int = 0,
                 x0=None, v0=None, duration: float = 0.0, noise_window: float = 0.0,
                 locate_knots: bool = True):
        self.desc = desc
        self.locate_knots = bool(locate_knots)
        self.model = Model.from_description(desc)
        self.truth = desc.require_truth('the simulator')
        self.rate_hz = _checked_rate(rate_hz)
        self.substeps = _checked_substeps(substeps)
        self.noise, self.duration, self.noise_window = (
            _checked_non_negative(name, v) for name, v in (
                ('noise', noise), ('duration', duration), ('noise_window', noise_window)))
        self.seed = _checked_seed(seed)
        self.excitation = _checked_excitation(desc, excitation, self.rate_hz, self.duration)
        self._x0 = _initial(x0, desc, 'x0')
        self._v0 = _initial(v0, desc, 'v0')
        self._std = None
        self.noise_std = None
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the initial state at sample 0."""
        self._integ = RK4Integrator(self.model, self.rate_hz, self.substeps,
                                    locate_knots=self.locate_knots)
        self._sources = [ForceSource(self.excitation[d], self.rate_hz, self.seed, i)
                         for i, d in enumerate(self.desc.forced)]
        self._y = np.concatenate([self._x0, self._v0])
        self.k = 0
        self._noise = GaussianNoise(3 * self.desc.n_dofs + len(self.desc.forced), self.seed) \
            if self.noise > 0 else None

    def clone_clean(self) -> 'Simulator':
        """A new noise-free simulator with the same settings, at sample 0."""
        return Simulator(self.desc, self.rate_hz, self.excitation, self.substeps, 0.0, self.seed,
                         self._x0, self._v0, self.duration, self.noise_window, self.locate_knots)

    @property
    def noise_window_samples(self) -> int:
        """Number of samples (from 0) whose RMS sets the noise level."""
        if self.noise_window > 0:
            w = self.noise_window
        elif self.duration > 0:
            w = min(self.duration, MAX_DEFAULT_NOISE_WINDOW)
        else:
            w = DEFAULT_NOISE_WINDOW
        return max(1, int(round(w * self.rate_hz)))

    def _set_noise_std(self, rms: np.ndarray) -> None:
        n = self.desc.n_dofs
        std = self.noise * rms
        self._std = std
        self.noise_std = {'displacement': std[:n], 'velocity': std[n:2 * n],
                          'acceleration': std[2 * n:3 * n], 'force': std[3 * n:]}

    def _calibrate(self) -> None:
        sim = self.clone_clean()
        W = self.noise_window_samples

        def gen():
            left = W
            while left > 0:
                c = sim._step_clean(min(_CAL_CHUNK, left))
                left -= c.n_samples
                yield np.hstack([c.displacement, c.velocity, c.acceleration, c.force])
        self._set_noise_std(_channels_rms(gen()))

    # ------------------------------------------------------------------ stepping
    def _step_clean(self, n: int) -> Simulation:
        S = self.substeps
        k0 = self.k
        fine_n = 2 * S * n + 1
        if self._sources:
            u_fine = np.column_stack([s.fine(2 * S * k0, fine_n, S) for s in self._sources])
        else:
            u_fine = np.zeros((fine_n, 0))
        states = self._integ.advance(self._y, u_fine, n)
        n_dofs = self.desc.n_dofs
        y_all = np.vstack([self._y[None, :], states[:-1]])
        self._y = states[-1].copy()
        self.k = k0 + n
        x, v = y_all[:, :n_dofs], y_all[:, n_dofs:]
        u = u_fine[:-1:2 * S]
        a = self.model.acceleration(x, v, u)
        t = np.arange(k0, k0 + n) / self.rate_hz
        return Simulation(t, x.copy(), v.copy(), a, u.copy(), self.desc.dofs, self.desc.forced,
                          dict(self.truth), self.rate_hz, self.substeps, 0.0, self.seed, k0)

    def step(self, n: int) -> Simulation:
        """The next ``n`` samples (``n >= 1``), noise added if asked for."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f'step(n) needs a positive integer n, got {n!r}')
        if self.noise > 0 and self._std is None:
            self._calibrate()
        clean = self._step_clean(int(n))
        if self.noise == 0:
            return clean
        return self._add_noise(clean)

    def _add_noise(self, clean: Simulation) -> Simulation:
        n = self.desc.n_dofs
        e = self._noise.standard(clean.k0, clean.n_samples) * self._std
        noisy = replace(clean, displacement=clean.displacement + e[:, :n],
                        velocity=clean.velocity + e[:, n:2 * n],
                        acceleration=clean.acceleration + e[:, 2 * n:3 * n],
                        force=clean.force + e[:, 3 * n:], noise=self.noise,
                        noise_std=self.noise_std, _clean=clean)
        return noisy


def simulate(desc: SystemDescription, duration: float = 4.0, rate_hz: float = 1000.0,
             excitation: Mapping[str, Excitation] | None = None, substeps: int | None = None,
             noise: float = 0.0, seed: int = 0, x0=None, v0=None,
             noise_window: float = 0.0, locate_knots: bool = True) -> Simulation:
    """Simulate ``duration`` seconds: ``round(duration * rate_hz)`` samples from ``t = 0``.

    Parameters are those of :class:`Simulator`; with noise, its standard deviation per channel
    is ``noise`` times the RMS of that clean channel over the whole record (up to
    :data:`MAX_DEFAULT_NOISE_WINDOW` s, unless ``noise_window`` says otherwise). The result is
    identical to the samples of ``Simulator(..., duration=duration).step(...)`` in any
    chunking.

    Returns
    -------
    Simulation
        ``sim.clean`` is the noise-free one (``sim`` itself when ``noise == 0``).
    """
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) \
            or not math.isfinite(duration) or duration <= 0:
        raise SimulationError(f"'duration' must be a positive number of seconds, got {duration!r}")
    sim = Simulator(desc, rate_hz, excitation, substeps, noise, seed, x0, v0, duration,
                    noise_window, locate_knots)
    n = max(1, int(round(duration * sim.rate_hz)))
    if noise == 0 or sim.noise_window_samples > n:
        return sim.step(n)
    sim.noise = 0.0
    clean = sim.step(n)
    sim.noise = float(noise)
    sim._noise = GaussianNoise(3 * desc.n_dofs + len(desc.forced), sim.seed)
    W = sim.noise_window_samples
    allc = np.hstack([clean.displacement, clean.velocity, clean.acceleration, clean.force])
    sim._set_noise_std(_channels_rms(allc[i:min(i + _CAL_CHUNK, W)]
                                     for i in range(0, W, _CAL_CHUNK)))
    return sim._add_noise(clean)
