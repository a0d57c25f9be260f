"""The simulator at many DOFs (issue 14: a simulator that scales with DOFs) keeps its accuracy:
from ``integrate._DIRECT_STEP_DOFS`` DOFs on, knot-located steps take RK4's stages directly
instead of a per-region polynomial form; both are the same RK4 step."""
import sys
from pathlib import Path
from unittest import mock

import numpy as np

from pwl_sim import Simulator, integrate, simulate
from pwl_sim.model import Model

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'benchmarks'))
from bench_sim import chain_case  # noqa: E402 - the benchmark's DOF-scaling chain
from test_sim_physics import event_reference  # noqa: E402


def chain_errors(n):
    """Max error over the DOFs of the ``n``-DOF chain, 1 s at 1 kHz, relative to the range of
    the event-located DOP853 reference: at 8 and 16 substeps, plain RK4, and the range."""
    desc, exc = chain_case(n)
    ref = event_reference(desc, exc, 1.0, 1000.0)[:, :n]
    scale = np.abs(ref).max()

    def err(**kw):
        return np.abs(simulate(desc, 1.0, 1000.0, exc, **kw).displacement - ref).max() / scale
    return err(), err(substeps=16), err(locate_knots=False), scale


def test_many_dof_chain_is_fourth_order_against_an_event_located_reference():
    """A 6-DOF PWL chain, 1 s at 1 kHz, against DOP853 restarted at every knot: error 1.1e-9
    at 8 substeps, 16x smaller at 16 (fourth order; plain RK4 through the kinks: 5.6e-7), and
    the direct stages agree with the polynomial form to rounding."""
    n = 6
    assert n >= integrate._DIRECT_STEP_DOFS
    desc, exc = chain_case(n)
    e8, e16, plain, scale = chain_errors(n)
    assert e8 < 1e-8
    assert e8 / e16 > 10
    assert e8 * 50 < plain
    direct = simulate(desc, 1.0, 1000.0, exc).displacement
    with mock.patch.object(integrate, '_DIRECT_STEP_DOFS', 1000):
        poly = simulate(desc, 1.0, 1000.0, exc).displacement
    assert np.abs(direct - poly).max() / scale < 1e-12


def test_twenty_dof_chain_is_fourth_order_against_an_event_located_reference():
    """The benchmark's 20-DOF chain (issue 14's goal size), 1 s at 1 kHz, against DOP853
    restarted at every knot: error 3.8e-10 at 8 substeps, 15.7x smaller at 16 (fourth order;
    plain RK4 through the kinks: 4.3e-7)."""
    e8, e16, plain, _ = chain_errors(20)
    assert e8 < 1e-8
    assert e8 / e16 > 12
    assert e8 * 100 < plain


def test_hull_check_clear_means_no_located_crossing_in_any_substep():
    """From ``_DIRECT_STEP_DOFS`` on, a region's composite check uses the Hermite cubics' Bezier
    control values: wherever it is clear (with its margin), the located step's own test
    (_first_crossing on every substep of the interval) finds no crossing; and it is not
    vacuous (some random intervals are flagged)."""
    n = 8
    desc, exc = chain_case(n)
    integ = integrate.RK4Integrator(Model.from_description(desc), 1000.0, 8)
    assert integ._hull
    rng = np.random.default_rng(3)
    n2, nf, S, h = integ.n_state, integ.nf, integ.S, integ.h
    clear = flagged = crossed = 0
    for _ in range(300):
        key = tuple(int(k) for k in rng.integers(0, 3, n))    # the pieces of the PWL links
        maps = integ._region_maps(key)
        z = np.zeros(integ.nz)
        z[0] = 1.0
        # link deltas in the region's branches, within 10 % of a knot; rates ~0.05 m/s (a
        # link moves about 2.5 % of its knot per interval)
        k = np.array(key) - 1                           # -1 below -xs, 0 inside, +1 above xs
        xs = np.array([b[1] for b in integ._breaks])
        side = np.where(k == 0, rng.choice([-1.0, 1.0], n), k)
        d = side * np.where(k == 0, rng.uniform(0.9, 1.0, n), rng.uniform(1.0, 1.1, n)) * xs
        z[1:1 + n] = np.linalg.solve(integ._Bp, d)
        z[1 + n:1 + n2] = np.linalg.solve(integ._Bp, rng.normal(0, 0.05, n))
        z[1 + n2:] = rng.normal(0, 40.0, (2 * S + 1) * nf)
        hits, want = [], []
        sg, lk = np.array(maps.sign), np.array(maps.flip_link, dtype=int)
        for j in range(S):
            y0, y1 = np.dot(maps.Ys[j], z), np.dot(maps.Ys[j + 1], z)
            dl0, dl1 = np.dot(integ._P2, y0), np.dot(integ._P2, y1)
            hits.append(integ._first_crossing(maps, dl0.tolist(), dl1.tolist(), h))
            # the rows are the control values of each bound's cubic over the substep
            d0, r0, d1, r1 = dl0[:n][lk], dl0[n:][lk], dl1[:n][lk], dl1[n:][lk]
            want += [sg * d0, sg * (d0 + h / 3.0 * r0), sg * (d1 - h / 3.0 * r1)]
        want.append(sg * np.dot(integ._P2, np.dot(maps.Ys[S], z))[:n][lk])
        np.testing.assert_allclose(np.dot(maps.C, z), np.concatenate(want), rtol=0,
                                   atol=1e-12 * xs.max())
        if (np.dot(maps.C, z) > maps.b).any():
            flagged += 1
            crossed += any(hit is not None for hit in hits)
        else:
            clear += 1
            assert hits == [None] * S
    assert clear > 20 and crossed > 20


def test_twenty_dof_chain_in_chunks_is_the_one_go_run_bit_for_bit():
    """From _DIRECT_STEP_DOFS on, intervals are stepped substep-wise on the regions' fields until
    a region has had _COMPOSITE_AFTER_PER_DOF2 n^2 of them, then by its composite maps: the
    node's chunks of any size give the samples of one run, bit for bit, and both paths are
    taken (_COMPOSITE_AFTER_PER_DOF2 0.0125 here: 5 intervals, so that composite maps are built
    within a second); the default agrees to rounding."""
    desc, exc = chain_case(20)
    with mock.patch.object(integrate, '_COMPOSITE_AFTER_PER_DOF2', 0.0125):
        one_go = simulate(desc, 1.0, 1000.0, exc)
        for chunk in (1, 7, 100):
            s = Simulator(desc, 1000.0, exc, duration=0.0)
            parts, left = [], 1000
            while left:
                parts.append(s.step(min(chunk, left)).displacement)
                left -= parts[-1].shape[0]
            np.testing.assert_array_equal(np.concatenate(parts), one_go.displacement)
    assert 5 < s._integ.regions_built < s._integ.fields_built
    default = simulate(desc, 1.0, 1000.0, exc).displacement
    assert np.abs(default - one_go.displacement).max() < 1e-12 * np.abs(default).max()
