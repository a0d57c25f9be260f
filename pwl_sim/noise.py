"""Additive white Gaussian measurement noise, reproducible whatever the chunking.

The noise of sample ``k`` of every channel depends only on ``(seed, k)``: samples are drawn in
fixed blocks of :data:`BLOCK` samples, each block from its own ``SeedSequence([seed, 2, block])``.
"""
from __future__ import annotations

import numpy as np

__all__ = ['BLOCK', 'GaussianNoise']

#: Samples per independently seeded block.
BLOCK = 1024


class GaussianNoise:
    """Standard-normal draws for ``n_channels`` channels, indexed by sample number.

    Parameters
    ----------
    n_channels : int
        Number of channels (columns).
    seed : int
        Seed.
    """

    def __init__(self, n_channels: int, seed: int):
        self.n_channels = int(n_channels)
        self.seed = int(seed)
        self._cache: tuple[int, np.ndarray] | None = None

    def _block(self, b: int) -> np.ndarray:
        if self._cache is not None and self._cache[0] == b:
            return self._cache[1]
        ss = np.random.SeedSequence([self.seed, 2, b])
        blk = np.random.default_rng(ss).standard_normal((BLOCK, self.n_channels))
        self._cache = (b, blk)
        return blk

    def standard(self, k0: int, n: int) -> np.ndarray:
        """Draws for samples ``k0 .. k0 + n - 1``, shape (n, n_channels)."""
        out = np.empty((n, self.n_channels))
        k = k0
        while k < k0 + n:
            b, off = divmod(k, BLOCK)
            take = min(BLOCK - off, k0 + n - k)
            out[k - k0:k - k0 + take] = self._block(b)[off:off + take]
            k += take
        return out
