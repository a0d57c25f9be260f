"""Measured samples of one identification window, and their validation.

Every row of the direct parameter estimation (Eq. 24) is one sample, so the samples need not be
consecutive; they must be simultaneous across channels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwl_identifier.contract import TOPIC_UNIT
from pwl_identifier.method.system import SystemDescription

__all__ = ['SampleData', 'IdentificationError', 'CHANNELS']

#: Channel names (the sample topics, :data:`pwl_identifier.contract.TOPICS`), with their unit.
CHANNELS = dict(TOPIC_UNIT)


class IdentificationError(ValueError):
    """The data cannot be identified; the message names the channel or the problem."""


@dataclass(frozen=True)
class SampleData:
    """Simultaneous samples of every channel.

    Parameters
    ----------
    acceleration, velocity, displacement : array_like, shape (n, n_dofs)
        Per DOF, in the order of ``SystemDescription.dofs``; m/s^2, m/s, m. A 1-D array is
        accepted for a single DOF.
    force : array_like, shape (n, n_forced)
        External force per forced DOF, in the order of ``SystemDescription.forced``, N.
    t : array_like, shape (n,), optional
        Sample times, s (for filtering and reports only).
    """

    acceleration: np.ndarray
    velocity: np.ndarray
    displacement: np.ndarray
    force: np.ndarray
    t: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return int(np.shape(self.displacement)[0])

    def select(self, index) -> 'SampleData':
        """The samples at ``index`` (a slice, boolean mask or index array)."""
        t = None if self.t is None else np.asarray(self.t)[index]
        return SampleData(np.asarray(self.acceleration)[index], np.asarray(self.velocity)[index],
                          np.asarray(self.displacement)[index], np.asarray(self.force)[index], t)

    def validated(self, desc: SystemDescription) -> 'SampleData':
        """Float64 2-D copies checked against ``desc``.

        Raises
        ------
        IdentificationError
            Wrong type or shape, mismatched lengths, NaN or Inf (naming channel, DOF and
            sample index).
        """
        widths = {'acceleration': (desc.n_dofs, desc.dofs), 'velocity': (desc.n_dofs, desc.dofs),
                  'displacement': (desc.n_dofs, desc.dofs),
                  'force': (len(desc.forced), desc.forced)}
        out = {}
        n = None
        for name, (width, names) in widths.items():
            arr = _channel_array(name, getattr(self, name), width, names)
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n and not (width == 0):
                raise IdentificationError(
                    f'channel {name!r} has {arr.shape[0]} samples, acceleration has {n}')
            _check_finite(name, arr, names)
            out[name] = arr
        if out['force'].shape[0] != n:
            out['force'] = np.zeros((n, 0))
        t = None if self.t is None else np.asarray(self.t, dtype=float)
        return SampleData(out['acceleration'], out['velocity'], out['displacement'], out['force'],
                          t)


def _channel_array(name: str, raw, width: int, names) -> np.ndarray:
    """Channel ``name`` as a float64 array of shape (n, ``width``) (a 1-D array for a single
    column; an empty one for no column), or :class:`IdentificationError`."""
    if raw is None:
        raise IdentificationError(f'channel {name!r} is missing')
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise IdentificationError(f'channel {name!r} must be a numeric array, '
                                  f'got {type(raw).__name__}') from None
    if arr.ndim == 1 and width == 1:
        arr = arr[:, None]
    if arr.ndim == 1 and width == 0 and arr.size == 0:
        arr = arr.reshape(0, 0)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise IdentificationError(
            f'channel {name!r} must have shape (n, {width}) for {list(names)}, got {arr.shape}')
    return arr


def _check_finite(name: str, arr: np.ndarray, names) -> None:
    """:class:`IdentificationError` naming the DOF and the first sample of a NaN or Inf."""
    if not np.isfinite(arr).all():
        bad = ~np.isfinite(arr)
        row, col = np.argwhere(bad)[0]
        raise IdentificationError(
            f'channel {name!r} of {names[col]!r} is not finite ({arr[row, col]}) at '
            f'sample {row} ({int(bad.sum())} bad values)')
