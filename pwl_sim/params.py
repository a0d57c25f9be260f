"""The simulator's settings in the shared parameters YAML (block ``# --- pwl_sim_node ---``).

One table, :data:`SETTINGS` (of :class:`pwl_identifier.contract.Setting`), serves the node
(parameter declarations with descriptors and ranges, :mod:`pwl_identifier.ros.parameters`) and
the command-line tool (the same checks on the YAML values). Initial conditions are per DOF:
``initial.<dof>.x`` (m) and ``initial.<dof>.v`` (m/s), default 0 (at rest).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from pwl_identifier.contract import Setting
from pwl_identifier.method.system import SystemDescription, flatten_parameters
from pwl_identifier.threads import BLAS_THREADS_HELP, DEFAULT_BLAS_THREADS

from .excitation import excitation_from_parameters
from .simulation import SimulationError, Simulator

__all__ = ['Setting', 'SETTINGS', 'SimSettings', 'check_setting', 'settings_from_parameters',
           'simulator_from_parameters', 'INITIAL_LIMIT']

#: Bound on |initial displacement| (m) and |initial velocity| (m/s).
INITIAL_LIMIT = 1e6


WRITER_HISTORY_S = 5.0
"""Default writer history of the sample publishers, s: a reliable link repairs a lost message
only while the writer still holds it (between two hosts at 5 % packet loss a one-second
history lost a window in about one run of seven; five seconds none in eight)."""

SETTINGS = (
    Setting('rate_hz', float, 1000.0, 'sample rate of the four sample topics, Hz', 1e-3, 1e6),
    Setting('duration', float, 10.0, 'simulated time, s; 0 = run until stopped', 0.0, 1e9),
    Setting('substeps', int, 0, 'RK4 steps per sample interval; 0 = the default (8, chosen by '
            'a convergence study)', 0, 4096),
    Setting('locate_knots', bool, True, 'true: RK4 steps exactly to every knot crossing (fourth '
            'order); false: plain RK4 through the kinks (about second order, about as fast)'),
    Setting('noise', float, 0.0, 'measurement noise std as a fraction of each channel RMS '
            '(0.05 = 5 %); 0 = none', 0.0, 10.0),
    Setting('noise_window', float, 0.0, 'seconds of clean response whose RMS sets the noise; '
            '0 = the whole duration up to 60 s (10 s when the duration is 0)', 0.0, 1e9),
    Setting('seed', int, 0, 'seed of the random excitation and of the noise', 0, 2**31 - 1),
    Setting('samples_per_message', int, 10, 'consecutive samples per message on the sample '
            'topics', 1, 100000),
    Setting('realtime', bool, True, 'true: pace to the wall clock; false: as fast as the '
            'subscribers take it, without loss'),
    Setting('wait_for_subscribers', int, -1, 'start publishing once this many subscribers '
            'match every sample topic; -1 = 0 when realtime, 1 otherwise', -1, 1000),
    Setting('exit_when_done', bool, True, 'exit (code 0) once the duration is published'),
    Setting('start_time', float, 0.0, 'header.stamp of sample 0, s (the simulation time base)',
            0.0, 2.0**31 - 1),
    Setting('blas_threads', int, DEFAULT_BLAS_THREADS, BLAS_THREADS_HELP, 0, 1024),
    Setting('depth', int, 0, 'keep-last depth (writer history) of the sample publishers, '
            'messages; a deeper history lets a reliable link repair longer outages; 0 = '
            f'{WRITER_HISTORY_S:g} seconds of messages', 0, 1_000_000),
)
_BY_NAME = {s.name: s for s in SETTINGS}


def check_setting(name: str, value: Any) -> Any:
    """``value`` checked against :data:`SETTINGS` (ints accepted for floats); raises
    :class:`SimulationError` naming ``name``."""
    s = _BY_NAME[name]
    if s.type is bool:
        if not isinstance(value, bool):
            raise SimulationError(f"'{name}' must be true or false, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SimulationError(f"'{name}' must be a number, got {value!r}")
    if s.type is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise SimulationError(f"'{name}' must be an integer, got {value!r}")
            value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise SimulationError(f"'{name}' must be finite, got {value!r}")
    if (s.low is not None and value < s.low) or (s.high is not None and value > s.high):
        raise SimulationError(f"'{name}' must be in [{s.low:g}, {s.high:g}], got {value!r}")
    if name == 'rate_hz' and value <= 0:
        raise SimulationError(f"'{name}' must be positive, got {value!r}")
    return value


@dataclass(frozen=True)
class SimSettings:
    """The checked settings (see :data:`SETTINGS` for meaning and units)."""

    rate_hz: float = 1000.0
    duration: float = 10.0
    substeps: int = 0
    locate_knots: bool = True
    noise: float = 0.0
    noise_window: float = 0.0
    seed: int = 0
    samples_per_message: int = 10
    realtime: bool = True
    wait_for_subscribers: int = -1
    exit_when_done: bool = True
    start_time: float = 0.0
    blas_threads: int = DEFAULT_BLAS_THREADS
    depth: int = 0

    @property
    def subscribers_needed(self) -> int:
        if self.wait_for_subscribers >= 0:
            return self.wait_for_subscribers
        return 0 if self.realtime else 1

    @property
    def n_samples(self) -> int | None:
        """Samples in the whole run (None when unbounded)."""
        if self.duration == 0:
            return None
        return max(1, int(round(self.duration * self.rate_hz)))

    @property
    def qos_depth(self) -> int:
        """Keep-last depth of the sample publishers: ``depth``, or (0) one that holds at
        least `WRITER_HISTORY_S` seconds of messages."""
        if self.depth > 0:
            return self.depth
        return max(1, math.ceil(WRITER_HISTORY_S * self.rate_hz / self.samples_per_message))


def settings_from_parameters(flat_params: Mapping[str, Any], **overrides) -> SimSettings:
    """Checked :class:`SimSettings` from flat (or nested) parameters; ``overrides`` win."""
    flat = flatten_parameters(flat_params)
    values = {}
    for s in SETTINGS:
        v = overrides.get(s.name)
        if v is None:
            v = flat.get(s.name, s.default)
        values[s.name] = check_setting(s.name, v)
    return SimSettings(**values)


def initial_conditions(flat_params: Mapping[str, Any], desc: SystemDescription):
    """``(x0, v0)`` dicts from ``initial.<dof>.x`` / ``initial.<dof>.v`` (default 0)."""
    flat = flatten_parameters(flat_params)
    x0, v0 = {}, {}
    for key, value in flat.items():
        if not key.startswith('initial.'):
            continue
        parts = key.split('.')
        if len(parts) != 3 or parts[1] not in desc.dofs or parts[2] not in ('x', 'v'):
            raise SimulationError(f"'{key}': expected initial.<dof>.x or initial.<dof>.v with a "
                                  f'DOF of {list(desc.dofs)}')
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or abs(value) > INITIAL_LIMIT:
            raise SimulationError(f"'{key}' must be a finite number of magnitude <= "
                                  f'{INITIAL_LIMIT:g}, got {value!r}')
        (x0 if parts[2] == 'x' else v0)[parts[1]] = float(value)
    return x0, v0


def simulator_from_parameters(flat_params: Mapping[str, Any], desc: SystemDescription,
                              settings: SimSettings | None = None) -> Simulator:
    """A :class:`Simulator` from the parameters (description given, settings read if None)."""
    if settings is None:
        settings = settings_from_parameters(flat_params)
    excitation = excitation_from_parameters(flat_params, desc)
    x0, v0 = initial_conditions(flat_params, desc)
    return Simulator(desc, settings.rate_hz, excitation, settings.substeps or None,
                     settings.noise, settings.seed, x0, v0, settings.duration,
                     settings.noise_window, settings.locate_knots)
