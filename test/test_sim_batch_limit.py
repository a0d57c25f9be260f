"""Regression tests for issue 10, T5: the integrator's batch of sample intervals must never
outgrow its work buffers (``_MAX_BATCH``), whatever the sample rate and the step size.

Before the fix, a knot crossing in the last interval of a full batch asked for
``_MAX_BATCH + 1`` intervals and ``advance`` raised IndexError: ``pwl_simulate`` of the SDOF
paper case at 50 and 100 kHz, and ``pwl_sim_node`` at high rates whenever one ``step()`` asked
for 257 samples or more.
"""
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pwl_sim import Simulator, simulate
from pwl_sim import integrate

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'benchmarks'))
from bench_sim import chain_case as chain  # noqa: E402 - the benchmark's DOF-scaling chain
from test_sim_physics import MDOF3, SDOF, paper  # noqa: E402

CASES = {'sdof': lambda: paper(SDOF)[1:], 'mdof3': lambda: paper(MDOF3)[1:],
         'chain10': lambda: chain(10)}


#: the 3DOF case starts moving (1 m/s at x3) so that its knots are crossed within 0.1 s
KICK = {'mdof3': {'v0': {'x3': 1.0}}}


@pytest.mark.parametrize('case,rate,n_samples,chunk', [
    ('sdof', 50000.0, 10000, 10000),       # pwl_simulate's one-go run: IndexError before the fix
    ('sdof', 100000.0, 20000, 1000),       # the node's steps of 1000: IndexError at 13 000
    ('mdof3', 30000.0, 6000, 3000),
    ('mdof3', 40000.0, 8000, 400),
    ('mdof3', 200000.0, 40000, 5000),
    ('chain10', 50000.0, 5000, 1000),
], ids=['sdof-50kHz', 'sdof-100kHz', 'mdof3-30kHz', 'mdof3-40kHz', 'mdof3-200kHz',
        'chain10-50kHz'])
def test_high_rate_simulation_does_not_overrun_the_batch(case, rate, n_samples, chunk):
    """High rates make batches grow to _MAX_BATCH between crossings: simulate in one go and in
    the node's steps of ``chunk`` samples; both run and agree to the bit."""
    desc, exc = CASES[case]()
    kick = KICK.get(case, {})
    one_go = simulate(desc, n_samples / rate, rate, exc, **kick)
    sim = Simulator(desc, rate, exc, duration=0.0, **kick)
    parts = [sim.step(chunk).displacement for _ in range(n_samples // chunk)]
    np.testing.assert_array_equal(np.concatenate(parts), one_go.displacement)
    # the knots are crossed (otherwise the batch never restarts after a crossing)
    assert sim._integ.regions_built >= 2


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(['sdof', 'mdof3']), st.integers(integrate._MIN_BATCH + 1, 40),
       st.sampled_from([1000.0, 2000.0, 5000.0]), st.integers(1, 700))
def test_any_batch_limit_gives_the_same_samples(case, max_batch, rate, chunk):
    """Property: the batch limit is speed only. With any limit (small ones hit the full-batch
    crossing often), any rate and any step size, the samples are those of the default
    integrator, bit for bit, and nothing is raised."""
    desc, exc = CASES[case]()
    n = 1500
    ref = simulate(desc, n / rate, rate, exc).displacement
    with mock.patch.object(integrate, '_MAX_BATCH', max_batch):
        sim = Simulator(desc, rate, exc, duration=0.0)
        parts, left = [], n
        while left:
            parts.append(sim.step(min(chunk, left)).displacement)
            left -= parts[-1].shape[0]
    np.testing.assert_array_equal(np.concatenate(parts), ref)


def test_region_cache_is_bounded_by_bytes_and_is_speed_only():
    """Issue 14 (a simulator that scales with DOFs): at 20 DOFs a region's maps take about
    1.3 MB, so the cache is bounded by memory, not by a count of 256 regions (then ~350 MB);
    whatever it keeps (even one region), the samples are the same, bit for bit. (Composite maps
    are built once a region has had ``_COMPOSITE_AFTER_PER_DOF2 n^2`` intervals: 1 here, so
    that many are.)
    The regions' fields are bounded by ``_MAX_FIELD_BYTES``."""
    desc, exc = chain(20)
    with mock.patch.object(integrate, '_COMPOSITE_AFTER_PER_DOF2', 0.0025):
        big = Simulator(desc, 1000.0, exc, duration=0.0)
        ref = big.step(300).displacement
        integ = big._integ
        assert integ.regions_built > 20
        assert integ._cache_bytes <= integ._max_bytes
        assert integ._cache_bytes == sum(m.nbytes for m in integ._maps.values())
        assert integ._field_bytes == sum(f.nbytes for f in integ._fields.values())
        with mock.patch.object(integrate, '_MAX_CACHE_BYTES', 1):
            small = Simulator(desc, 1000.0, exc, duration=0.0)
            got = small.step(300).displacement
    assert len(small._integ._maps) == 1
    np.testing.assert_array_equal(got, ref)
    with mock.patch.object(integrate, '_MAX_FIELD_BYTES', 1):
        few = Simulator(desc, 1000.0, exc, duration=0.0)
        few.step(300)
    assert len(few._integ._fields) == 1
