"""pwl_identifier: two-step identification of piecewise-linear (PWL) mechanical systems.

The method is that of Cao, Lu, Hou and Guo, "A two-step method to identify parameters of
piecewise linear systems", J. Sound Vib.: direct parameter estimation (DPE) by linear least
squares with each PWL restoring force expanded in odd Legendre polynomials (Eqs. 22-24), then
the knot and both stiffnesses in closed form from a1, a3, a5 (Eqs. 19-21).

The math modules import no ROS; the nodes and bag tools are thin adapters around them.

Public API
----------
theoretical_coefficients(k1, k2, xs, xd, order)   exact Legendre coefficients (Eq. 13)
extract_pwl(a1, a3, a5, xd)                       Step 2 (Eqs. 19-21, 5) with a status
identify(data, description, order, scheme, polish) Steps 1 and 2 on one window
grid_search_knot(data, description, ...)          the paper's baseline (Kerschen et al.)
"""
from pwl_identifier._lazy import lazy_exports

# Exported names and their modules, imported on first use (PEP 562): the command-line tools
# import a subpackage (``pwl_identifier.io.bag``) without paying for scipy first, so that they
# are up, and handle SIGINT, within a fraction of a second of being started.
_EXPORTS = {
    'GridSearchResult': 'method.baseline', 'grid_search_knot': 'method.baseline',
    'CHANNELS': 'method.data', 'IdentificationError': 'method.data',
    'SampleData': 'method.data',
    'SCHEMES': 'method.dpe', 'identify': 'method.dpe',
    'LinkStatus': 'method.extraction', 'PwlExtraction': 'method.extraction',
    'extract_pwl': 'method.extraction',
    'lowpass': 'method.filtering',
    'fitness_indicator': 'method.legendre', 'legendre_odd_basis': 'method.legendre',
    'series_fitness': 'method.legendre', 'theoretical_coefficients': 'method.legendre',
    'denormalize': 'method.pwl', 'normalize': 'method.pwl', 'pwl_force': 'method.pwl',
    'IdentificationResult': 'method.result', 'LinkEstimate': 'method.result',
    'PolishResult': 'method.result',
    'GROUND': 'method.system', 'DescriptionError': 'method.system', 'Link': 'method.system',
    'SystemDescription': 'method.system', 'load_description': 'method.parameters_file',
    'load_parameters_file': 'method.parameters_file',
}


__getattr__, __dir__ = lazy_exports(globals(), _EXPORTS)

__all__ = [
    'CHANNELS', 'GROUND', 'SCHEMES', 'DescriptionError', 'GridSearchResult',
    'IdentificationError', 'IdentificationResult', 'Link', 'LinkEstimate', 'LinkStatus',
    'PolishResult', 'PwlExtraction', 'SampleData', 'SystemDescription', 'denormalize',
    'extract_pwl', 'fitness_indicator', 'grid_search_knot', 'identify', 'legendre_odd_basis',
    'load_description', 'load_parameters_file', 'lowpass', 'normalize', 'pwl_force',
    'series_fitness', 'theoretical_coefficients',
]

__version__ = '0.1.0'
