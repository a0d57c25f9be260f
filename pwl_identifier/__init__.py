"""pwl_identifier: two-step identification of piecewise-linear (PWL) mechanical systems.

The method is that of Cao, Lu, Hou and Guo, "A two-step method to identify parameters of
piecewise linear systems", J. Sound Vib.: direct parameter estimation (DPE) by linear least
squares with each PWL restoring force expanded in odd Legendre polynomials (Eqs. 22-24), then
the knot and both stiffnesses in closed form from a1, a3, a5 (Eqs. 19-21).

The math modules import no ROS; the nodes and bag tools are thin adapters around them.
"""
from .system import (GROUND, DescriptionError, Link, SystemDescription, load_description,
                     load_parameters_file)

__all__ = [
    'GROUND', 'DescriptionError', 'Link', 'SystemDescription', 'load_description',
    'load_parameters_file',
]

__version__ = '0.1.0'
