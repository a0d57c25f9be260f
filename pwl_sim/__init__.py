"""pwl_sim: simulator of lumped systems with symmetric piecewise-linear springs (no ROS import).

>>> from pwl_identifier.method.parameters_file import load_description
>>> from pwl_sim import simulate, Excitation
>>> desc = load_description('config/sdof_paper.yaml')              # doctest: +SKIP
>>> sim = simulate(desc, duration=4.0, rate_hz=1000.0,
...                excitation={'x': Excitation('harmonic', amplitude=600.0, frequency=60.0)})
...                                                                 # doctest: +SKIP
"""
from .excitation import Excitation, ExcitationError, excitation_from_parameters
from .model import Model
from .simulation import (DEFAULT_SUBSTEPS, Simulation, SimulationError, Simulator, simulate)

__all__ = ['DEFAULT_SUBSTEPS', 'Excitation', 'ExcitationError', 'Model', 'Simulation',
           'SimulationError', 'Simulator', 'excitation_from_parameters', 'simulate']
