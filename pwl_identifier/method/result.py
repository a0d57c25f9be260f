"""Results of an identification: physical parameters, coefficients, errors, statuses."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pwl_identifier.method.extraction import LinkStatus, PwlExtraction
from pwl_identifier.method.springs import spring_type
from pwl_identifier.method.system import SystemDescription

__all__ = ['LinkEstimate', 'IdentificationResult', 'PolishResult']


@dataclass
class LinkEstimate:
    """Estimates for one link.

    Attributes
    ----------
    c, c_se : float
        Damping coefficient and its standard error, N s/m.
    xd : float
        Normalising displacement of the link's Legendre series, m.
    coefficients, coefficient_std_errors : ndarray
        ``a_1, a_3, ..., a_p`` (PWL link, N) or ``[k]`` (linear link, N/m).
    extraction : PwlExtraction or None
        Step 2 (PWL links only).
    xs_se, k1_se, k2_se : float
        Delta-method standard errors of the extracted knot (m) and stiffnesses (N/m); NaN when
        not identified.
    k, k_se : float
        Linear stiffness (``a1 / xd`` for a PWL link), N/m.
    fitness : float
        FI of Eq. (15) between the identified series and the extracted PWL function (NaN when
        not identified).
    values, value_std_errors : dict
        Physical parameters (short keys) and their standard errors, for spring types that
        report them this way (the built-in types derive them from the fields above; see
        :meth:`pwl_identifier.method.springs.SpringType.values`).
    """

    name: str
    spring: str
    c: float
    c_se: float
    xd: float
    coefficients: np.ndarray
    coefficient_std_errors: np.ndarray
    extraction: PwlExtraction | None = None
    xs_se: float = math.nan
    k1_se: float = math.nan
    k2_se: float = math.nan
    k: float = math.nan
    k_se: float = math.nan
    fitness: float = math.nan
    values: dict = field(default_factory=dict)
    value_std_errors: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.extraction is not None and math.isnan(self.k):
            self.k = self.extraction.k

    @property
    def status(self) -> LinkStatus:
        return LinkStatus.LINEAR if self.extraction is None else self.extraction.status

    def parameters(self) -> dict[str, float]:
        """``<link>.c`` plus the parameters its spring type reports (a PWL link:
        ``<link>.k1/.k2/.xs`` when its knot is identified, else ``<link>.k``)."""
        p = {f'{self.name}.c': self.c}
        p.update({f'{self.name}.{k}': v
                  for k, v in spring_type(self.spring).values(self).items()})
        return p

    def std_errors(self) -> dict[str, float]:
        p = {f'{self.name}.c': self.c_se}
        p.update({f'{self.name}.{k}': v
                  for k, v in spring_type(self.spring).std_errors(self).items()})
        return p


@dataclass
class PolishResult:
    """Knots refined on the exact PWL basis by variable projection (beyond the paper).

    Attributes
    ----------
    parameters, std_errors : dict
        Same keys as :meth:`IdentificationResult.to_dict`.
    iterations : int
        Gauss-Newton iterations taken.
    converged : bool
    mse_percent : float
        Eq. (26) of the polished PWL model.
    seeds : dict
        Per link with a refined knot: where its start came from (``'closed_form'`` or
        ``'knot_search'``).
    dropped : dict
        Per PWL link whose refined knot was rejected: why (the link reports ``k``).
    support : dict
        Per link with a knot: ``(samples beyond, samples inside)`` the knot.
    rss : float
        Residual sum of squares of the exact model, N^2.
    n_equations, n_unknowns : int
        Rows and unknowns (knots included) of the exact least squares.
    fit : ExactFit or None
        The final linear fit (design, residuals), for the adequacy checks.
    knots : dict
        ``{link index: xs}`` of the final fit.
    condition_number : float
        Of the column-scaled full Jacobian (knots included).
    """

    parameters: dict
    std_errors: dict
    iterations: int
    converged: bool
    mse_percent: float
    seeds: dict = field(default_factory=dict)
    dropped: dict = field(default_factory=dict)
    support: dict = field(default_factory=dict)
    rss: float = math.nan
    n_equations: int = 0
    n_unknowns: int = 0
    fit: object = field(default=None, repr=False)
    knots: dict = field(default_factory=dict)
    condition_number: float = math.nan


@dataclass
class IdentificationResult:
    """Everything one window's identification produced.

    ``to_dict()`` gives the physical parameters keyed ``<dof>.m``, ``<link>.c``,
    ``<link>.k1``, ``<link>.k2``, ``<link>.xs`` (a linear link, or a PWL link whose knot is not
    identifiable: ``<link>.k``), in SI units. ``status`` says, per link, what was identified.
    """

    description: SystemDescription
    order: int
    scheme: str
    n_samples: int
    masses: dict
    mass_std_errors: dict
    links: dict
    mse_percent: float
    mse_by_dof: dict
    mse_pwl_percent: float
    condition_number: float
    polish: PolishResult | None = None
    fit_time: float = math.nan
    order_sensitivity: dict | None = None
    extra: dict = field(default_factory=dict)
    estimator: str = 'two_step'
    verdict: object = None

    def to_dict(self) -> dict[str, float]:
        """Two-step physical parameters by name (SI units)."""
        out = {f'{d}.m': v for d, v in self.masses.items()}
        for link in self.links.values():
            out.update(link.parameters())
        return out

    @property
    def std_errors(self) -> dict[str, float]:
        """Standard errors with the keys of :meth:`to_dict` (NaN where none)."""
        out = {f'{d}.m': v for d, v in self.mass_std_errors.items()}
        for link in self.links.values():
            out.update(link.std_errors())
        return out

    @property
    def status(self) -> dict[str, LinkStatus]:
        return {name: link.status for name, link in self.links.items()}

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.status.values())

    @property
    def fitness(self) -> dict[str, float]:
        return {name: link.fitness for name, link in self.links.items()}

    @property
    def coefficients(self) -> dict[str, np.ndarray]:
        return {name: link.coefficients for name, link in self.links.items()}

    @property
    def polished(self) -> dict | None:
        """Polished parameters (same keys as :meth:`to_dict`), or None without the polish."""
        return None if self.polish is None else dict(self.polish.parameters)

    @property
    def polished_std_errors(self) -> dict | None:
        return None if self.polish is None else dict(self.polish.std_errors)

    def parameters(self) -> dict[str, float]:
        """The estimate of :attr:`estimator`: the exact-basis one (``'exact'``) or the
        closed form (``'two_step'``, also :meth:`to_dict`)."""
        if self.estimator == 'exact' and self.polish is not None:
            return dict(self.polish.parameters)
        return self.to_dict()

    def best_std_errors(self) -> dict[str, float]:
        """Standard errors of :meth:`parameters`."""
        if self.estimator == 'exact' and self.polish is not None:
            return dict(self.polish.std_errors)
        return self.std_errors

    def summary(self) -> dict:
        """A JSON-ready summary."""
        def clean(d):
            return {k: (None if (isinstance(v, float) and not math.isfinite(v)) else v)
                    for k, v in d.items()}
        out = {
            'parameters': clean(self.to_dict()),
            'std_errors': clean(self.std_errors),
            'status': {k: v.code for k, v in self.status.items()},
            'mse_percent': self.mse_percent,
            'mse_pwl_percent': self.mse_pwl_percent,
            'condition_number': self.condition_number,
            'n_samples': self.n_samples,
            'coefficients': {k: v.tolist() for k, v in self.coefficients.items()},
            'xd': {k: l.xd for k, l in self.links.items()},
        }
        if self.order_sensitivity is not None:
            out['order_sensitivity'] = clean(self.order_sensitivity)
        if self.polish is not None:
            out['polished'] = clean(self.polish.parameters)
            out['polished_std_errors'] = clean(self.polish.std_errors)
            out['polish_converged'] = self.polish.converged
        out['estimator'] = self.estimator
        if self.verdict is not None:
            out['verdict'] = self.verdict.summary()
        return out
