"""The paper's baseline (Kerschen et al., Sec. 5.1): the exact PWL basis with a grid search
over the knot.

For every candidate knot the exact PWL model (:mod:`pwl_identifier.method.exact`) is fitted by
linear least squares and the knot with the smallest MSE (Eq. 26) wins; the paper uses 200 knots
regularly spaced in [0.0003, 0.0005] m for Sec. 5.1. With several PWL links the grid is searched
one link at a time (coordinate search, one sweep), the other knots held at their current values.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwl_identifier.method.data import IdentificationError, SampleData
from pwl_identifier.method.lsq import Problem
from pwl_identifier.method.exact import exact_fit, exact_mse, exact_parameters
from pwl_identifier.method.system import SystemDescription

__all__ = ['GridSearchResult', 'grid_search_knot']


@dataclass
class GridSearchResult:
    """Best grid point.

    Attributes
    ----------
    parameters : dict
        Keys as :meth:`IdentificationResult.to_dict`, SI units.
    mse_percent : float
        Eq. (26) at the best knots.
    grids, mse_curves : dict
        Per link: the candidate knots (m) and the MSE (%) at each (Fig. 8).
    n_fits : int
        Least-squares solves performed.
    """

    parameters: dict
    mse_percent: float
    grids: dict
    mse_curves: dict
    n_fits: int


def grid_search_knot(data: SampleData, desc: SystemDescription, bounds: dict | None = None,
                     n_grid: int = 200, start: dict | None = None) -> GridSearchResult:
    """Grid search of every PWL link's knot on the exact PWL basis.

    Parameters
    ----------
    data : SampleData
    desc : SystemDescription
    bounds : dict, optional
        ``{link: (lo, hi)}`` in m. Default: ``(0.05, 0.95) * xd`` of the link.
    n_grid : int
        Candidates per link, regularly spaced (the paper: 200).
    start : dict, optional
        ``{link: xs}`` for the knots held fixed while another link is searched; default the
        middle of each link's bounds.
    """
    if not isinstance(n_grid, int) or n_grid < 2:
        raise IdentificationError(f'n_grid must be an integer >= 2, got {n_grid!r}')
    prob = Problem(data, desc)
    bounds = dict(bounds or {})
    pwl = [j for j, link in enumerate(desc.links) if link.type.n_knots]
    grids = {}
    for j in pwl:
        name = desc.links[j].name
        lo, hi = bounds.get(name, (0.05 * prob.xd[j], 0.95 * prob.xd[j]))
        if not (0 < lo < hi):
            raise IdentificationError(f'bounds of link {name!r} must satisfy 0 < lo < hi, '
                                      f'got ({lo!r}, {hi!r})')
        grids[j] = np.linspace(lo, hi, n_grid)
    knots = {j: float((start or {}).get(desc.links[j].name, grids[j][n_grid // 2])) for j in pwl}
    curves = {}
    n_fits = 0
    for j in pwl:
        mse = np.empty(n_grid)
        for g, xs in enumerate(grids[j]):
            fit = exact_fit(prob, {**knots, j: float(xs)})
            mse[g] = exact_mse(prob, fit)
            n_fits += 1
        knots[j] = float(grids[j][int(np.argmin(mse))])
        curves[desc.links[j].name] = mse
    fit = exact_fit(prob, knots)
    return GridSearchResult(exact_parameters(prob, fit, knots), exact_mse(prob, fit),
                            {desc.links[j].name: grids[j] for j in pwl}, curves, n_fits)
