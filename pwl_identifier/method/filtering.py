"""Zero-phase low-pass filtering of measured channels (the paper filters its noisy data,
Sec. 5.1)."""
from __future__ import annotations

import numpy as np

__all__ = ['lowpass']


def lowpass(x, cutoff_hz: float, sample_rate_hz: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass filter along axis 0 (forward-backward, no delay).

    Parameters
    ----------
    x : array_like, shape (n,) or (n, k)
        Samples, any unit.
    cutoff_hz : float
        -3 dB cut-off of each pass (Hz), ``0 < cutoff_hz < sample_rate_hz / 2``.
    sample_rate_hz : float
        Sampling rate (Hz).
    order : int
        Butterworth order of each pass (the response is that of order ``2 * order``).

    Returns
    -------
    ndarray
        Filtered samples, the shape of ``x``. Filtering every channel with the same filter keeps
        the equations of motion consistent (the filter is linear and time invariant), apart from
        the filtered PWL nonlinearity and edge effects.
    """
    from scipy.signal import butter, sosfiltfilt

    x = np.asarray(x, dtype=float)
    if not (np.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ValueError(f'sample_rate_hz must be positive, got {sample_rate_hz!r}')
    nyq = sample_rate_hz / 2
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz < nyq):
        raise ValueError(f'cutoff_hz must be in (0, {nyq:g}) Hz, got {cutoff_hz!r}')
    sos = butter(order, cutoff_hz / nyq, output='sos')
    padlen = min(3 * (2 * len(sos) + 1), max(x.shape[0] - 1, 0))
    return sosfiltfilt(sos, x, axis=0, padlen=padlen)
