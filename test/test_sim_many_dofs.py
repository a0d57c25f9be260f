"""The simulator at many DOFs (issue 14: a simulator that scales with DOFs) keeps its accuracy:
from ``integrate._DIRECT_STEP_DOFS`` DOFs on, knot-located steps take RK4's stages directly
instead of a per-region polynomial form; both are the same RK4 step."""
import sys
from pathlib import Path
from unittest import mock

import numpy as np

from pwl_sim import integrate, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'benchmarks'))
from bench_sim import chain_case  # noqa: E402 - the benchmark's DOF-scaling chain
from test_sim_physics import event_reference  # noqa: E402


def test_many_dof_chain_is_fourth_order_against_an_event_located_reference():
    """A 6-DOF PWL chain, 1 s at 1 kHz, against DOP853 restarted at every knot: error 1.1e-9
    at 8 substeps, 16x smaller at 16 (fourth order; plain RK4 through the kinks: 5.6e-7), and
    the direct stages agree with the polynomial form to rounding."""
    n = 6
    assert n >= integrate._DIRECT_STEP_DOFS
    desc, exc = chain_case(n)
    ref = event_reference(desc, exc, 1.0, 1000.0)[:, :n]
    scale = np.abs(ref).max()

    def err(**kw):
        return np.abs(simulate(desc, 1.0, 1000.0, exc, **kw).displacement - ref).max() / scale
    e8, e16, plain = err(), err(substeps=16), err(locate_knots=False)
    assert e8 < 1e-8
    assert e8 / e16 > 10
    assert e8 * 50 < plain
    direct = simulate(desc, 1.0, 1000.0, exc).displacement
    with mock.patch.object(integrate, '_DIRECT_STEP_DOFS', 1000):
        poly = simulate(desc, 1.0, 1000.0, exc).displacement
    assert np.abs(direct - poly).max() / scale < 1e-12
