"""pwl_sim excitations, measurement noise, reproducibility and error messages."""
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import signal

from pwl_identifier.method.parameters_file import load_description, load_parameters_file
from pwl_identifier.method.system import DescriptionError, SystemDescription
from pwl_sim import (Excitation, ExcitationError, SimulationError, Simulator,
                     excitation_from_parameters, simulate)
from pwl_sim.params import initial_conditions, settings_from_parameters

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'config' / 'sdof_paper.yaml'
MDOF3 = ROOT / 'config' / 'mdof3_paper.yaml'


def sdof_desc(**truth):
    base = {'dofs': ['x'], 'links': ['f'], 'forced': ['x'], 'x.m': 25.0,
            'f.between': ['ground', 'x'], 'f.c': 15.0, 'f.k1': 330000.0, 'f.k2': 1500000.0,
            'f.xs': 0.0004}
    base.update(truth)
    return SystemDescription.from_parameters(base)


def mdof3():
    flat = load_parameters_file(MDOF3)
    return flat, load_description(flat)


# ---------------------------------------------------------------------------- excitations
def test_paper_configs_give_the_paper_excitations():
    flat = load_parameters_file(SDOF)
    exc = excitation_from_parameters(flat, load_description(flat))
    assert exc == {'x': Excitation('harmonic', amplitude=600.0, frequency=60.0)}
    flat, desc = mdof3()
    assert excitation_from_parameters(flat, desc) == \
        {'x3': Excitation('harmonic', amplitude=40.0, frequency=2.5)}


def test_harmonic_and_multisine_force_samples():
    desc = sdof_desc()
    sim = simulate(desc, 0.5, 1000.0, {'x': Excitation('harmonic', amplitude=600.0,
                                                       frequency=60.0, phase=0.3)})
    np.testing.assert_allclose(sim.force[:, 0], 600 * np.sin(2 * np.pi * 60 * sim.t + 0.3),
                               rtol=0, atol=1e-10)
    freqs = [5.0, 11.0, 23.0]
    sim = simulate(desc, 0.5, 1000.0, {'x': Excitation('multisine', amplitude=2.0,
                                                       frequencies=freqs)})
    K = len(freqs)
    phases = [-np.pi * k * (k - 1) / K for k in range(1, K + 1)]
    want = sum(2.0 * np.sin(2 * np.pi * f * sim.t + p) for f, p in zip(freqs, phases))
    np.testing.assert_allclose(sim.force[:, 0], want, rtol=0, atol=1e-12)


def test_swept_sine_instantaneous_frequency_follows_the_sweep():
    desc = sdof_desc()
    sim = simulate(desc, 4.0, 2000.0, {'x': Excitation('swept_sine', amplitude=10.0,
                                                       f_start=20.0, f_stop=100.0)})
    u = sim.force[:, 0]
    assert np.abs(u).max() == pytest.approx(10.0, rel=1e-3)
    phase = np.unwrap(np.angle(signal.hilbert(u)))
    f_inst = np.gradient(phase, sim.t) / (2 * np.pi)
    want = 20.0 + (100.0 - 20.0) * sim.t / 4.0
    mid = slice(400, -400)                       # away from the Hilbert transform's ends
    assert np.abs(f_inst[mid] - want[mid]).max() < 1.0


def test_swept_sine_repeats_with_continuous_phase():
    desc = sdof_desc()
    exc = {'x': Excitation('swept_sine', amplitude=1.0, f_start=5.0, f_stop=15.0,
                           sweep_time=0.5)}
    sim = simulate(desc, 1.5, 4000.0, exc)
    u = sim.force[:, 0]
    assert np.abs(np.diff(u)).max() < 2 * np.pi * 15.0 / 4000.0 * 1.01   # no jump at 0.5 s


def test_white_noise_rms_band_and_seed():
    desc = sdof_desc()
    exc = {'x': Excitation('white_noise', amplitude=50.0, f_min=10.0, f_max=80.0)}
    a = simulate(desc, 20.0, 1000.0, exc, seed=1)
    b = simulate(desc, 20.0, 1000.0, exc, seed=1)
    c = simulate(desc, 20.0, 1000.0, exc, seed=2)
    u = a.force[1000:, 0]                       # after the filter's start-up
    assert np.array_equal(a.force, b.force)
    assert not np.allclose(a.force, c.force)
    assert np.sqrt(np.mean(u ** 2)) == pytest.approx(50.0, rel=0.05)
    assert abs(u.mean()) < 0.05 * 50.0
    f, p = signal.welch(u, fs=1000.0, nperseg=1024)
    # an 8th-order Butterworth band: most power inside, next to none beyond half an octave
    assert p[(f >= 10.0) & (f <= 80.0)].sum() / p.sum() > 0.85
    assert p[(f < 10.0 / 1.5) | (f > 80.0 * 1.5)].sum() / p.sum() < 0.01
    # flat inside the band (Butterworth passband): no band third holds > 1.6x another's power
    thirds = [p[(f >= lo) & (f < lo + 70 / 3)].mean() for lo in (10, 10 + 70 / 3, 10 + 140 / 3)]
    assert max(thirds) / min(thirds) < 1.6


def test_white_noise_force_does_not_depend_on_substeps():
    """The force is one function of time: the same samples whatever the RK4 step."""
    desc = sdof_desc()
    exc = {'x': Excitation('white_noise', amplitude=50.0, f_max=100.0)}
    a = simulate(desc, 1.0, 1000.0, exc, substeps=4, seed=9)
    b = simulate(desc, 1.0, 1000.0, exc, substeps=12, seed=9)
    assert np.array_equal(a.force, b.force)


# ---------------------------------------------------------------------------- noise
def test_measurement_noise_level_and_clean_dynamics():
    flat, desc = mdof3()
    exc = excitation_from_parameters(flat, desc)
    clean = simulate(desc, 10.0, 500.0, exc)
    noisy = simulate(desc, 10.0, 500.0, exc, noise=0.05, seed=4)
    assert noisy.clean is not noisy and clean.clean is clean
    for ch in noisy.CHANNELS:
        assert np.array_equal(getattr(noisy.clean, ch), getattr(clean, ch)), ch
        x = getattr(clean, ch)
        e = getattr(noisy, ch) - x
        rms = np.sqrt(np.mean(x ** 2, axis=0))
        np.testing.assert_allclose(noisy.noise_std[ch], 0.05 * rms, rtol=1e-12)
        np.testing.assert_allclose(e.std(axis=0), 0.05 * rms, rtol=0.05)
        assert np.all(np.abs(e.mean(axis=0)) < 0.1 * 0.05 * rms)
    # independent channels
    e = np.hstack([getattr(noisy, ch) - getattr(clean, ch) for ch in noisy.CHANNELS])
    corr = np.corrcoef(e.T)
    assert np.abs(corr - np.eye(corr.shape[0])).max() < 0.1


# ---------------------------------------------------------------------------- reproducibility
@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(1, 700), min_size=1, max_size=8), st.integers(0, 2**31 - 1))
def test_chunked_equals_one_go(sizes, seed):
    flat, desc = mdof3()
    exc = {'x3': Excitation('white_noise', amplitude=30.0, f_min=0.5, f_max=20.0)}
    n = sum(sizes)
    duration = n / 500.0
    whole = simulate(desc, duration, 500.0, exc, substeps=4, noise=0.05, seed=seed)
    s = Simulator(desc, 500.0, exc, substeps=4, noise=0.05, seed=seed, duration=duration)
    parts = [s.step(k) for k in sizes]
    for ch in whole.CHANNELS:
        got = np.concatenate([getattr(p, ch) for p in parts])
        assert np.array_equal(got, getattr(whole, ch)), ch
        got = np.concatenate([getattr(p.clean, ch) for p in parts])
        assert np.array_equal(got, getattr(whole.clean, ch)), ch
    assert np.array_equal(np.concatenate([p.t for p in parts]), whole.t)


def test_initial_conditions_and_truth():
    flat, desc = mdof3()
    exc = excitation_from_parameters(flat, desc)
    sim = simulate(desc, 0.1, 500.0, exc, x0={'x2': 0.01}, v0=[0.0, 0.0, -0.2])
    np.testing.assert_array_equal(sim.displacement[0], [0.0, 0.01, 0.0])
    np.testing.assert_array_equal(sim.velocity[0], [0.0, 0.0, -0.2])
    assert sim.truth == desc.truth
    rest = simulate(desc, 0.1, 500.0, exc)
    assert np.all(rest.displacement[0] == 0) and np.all(rest.velocity[0] == 0)


# ---------------------------------------------------------------------------- errors
def test_missing_true_value_is_named():
    params = {'dofs': ['x'], 'links': ['f'], 'forced': ['x'], 'x.m': 25.0,
              'f.between': ['ground', 'x'], 'f.c': 15.0, 'f.k1': 3.0, 'f.k2': 4.0}
    desc = SystemDescription.from_parameters(params)
    with pytest.raises(DescriptionError, match="'f.xs'"):
        simulate(desc, 1.0, 100.0, {'x': Excitation('harmonic', amplitude=1.0, frequency=1.0)})


@pytest.mark.parametrize('exc,match', [
    (Excitation('harmonic', amplitude=1.0), r"'excitation\.x\.frequency' is missing"),
    (Excitation('harmonic', amplitude=1.0, frequency=-2.0), r"'excitation\.x\.frequency'"),
    (Excitation('harmonic', amplitude=1.0, frequency=2.0, amplitud=3.0),
     r"'excitation\.x\.amplitud' is not a parameter"),
    (Excitation('chirp', amplitude=1.0), r"'excitation\.x\.type'"),
    (Excitation('white_noise', amplitude=1.0, f_max=600.0), r"'excitation\.x\.f_max'"),
    (Excitation('white_noise', amplitude=1.0, f_min=50.0, f_max=20.0),
     r"'excitation\.x\.f_max'"),
    (Excitation('multisine', amplitude=1.0, frequencies=[]), r"'excitation\.x\.frequencies'"),
    (Excitation('multisine', amplitude=1.0, frequencies=[1.0, 2.0], phases=[0.0]),
     r"'excitation\.x\.phases'"),
    (Excitation('harmonic', amplitude=float('nan'), frequency=1.0),
     r"'excitation\.x\.amplitude'"),
])
def test_invalid_excitation_is_named(exc, match):
    with pytest.raises(ExcitationError, match=match):
        Simulator(sdof_desc(), 1000.0, {'x': exc}, duration=1.0)


def test_swept_sine_needs_sweep_time_when_unbounded():
    exc = {'x': Excitation('swept_sine', amplitude=1.0, f_start=1.0, f_stop=2.0)}
    with pytest.raises(ExcitationError, match=r"'excitation\.x\.sweep_time'"):
        Simulator(sdof_desc(), 1000.0, exc, duration=0.0)


def test_excitation_of_wrong_dofs():
    flat, desc = mdof3()
    with pytest.raises(ExcitationError, match=r"'excitation\.x3\.type' is missing"):
        Simulator(desc, 500.0, {})
    bad = dict(flat)
    bad['excitation.x1.type'] = 'harmonic'
    with pytest.raises(ExcitationError, match=r"'excitation\.x1\.type'.*not in 'forced'"):
        excitation_from_parameters(bad, desc)
    bad = dict(flat)
    bad['excitation.x3.ampl'] = 3.0
    with pytest.raises(ExcitationError, match=r"'excitation\.x3\.ampl'"):
        excitation_from_parameters(bad, desc)


@pytest.mark.parametrize('kwargs,match', [
    ({'rate_hz': -1.0}, "'rate_hz'"), ({'substeps': -2}, "'substeps'"),
    ({'noise': -0.1}, "'noise'"), ({'seed': -1}, "'seed'"), ({'x0': [1.0, 2.0]}, 'x0'),
    ({'x0': {'y': 1.0}}, "unknown DOF 'y'"),
])
def test_invalid_simulator_arguments_are_named(kwargs, match):
    args = dict(rate_hz=1000.0, excitation={'x': Excitation('none')})
    args.update(kwargs)
    with pytest.raises(SimulationError, match=match):
        Simulator(sdof_desc(), **args)


@pytest.mark.parametrize('key,value', [
    ('rate_hz', 0.0), ('duration', -1.0), ('samples_per_message', 0), ('substeps', 1.5),
    ('realtime', 'yes'), ('noise', 'a lot'), ('seed', -3),
])
def test_invalid_settings_are_named(key, value):
    flat = load_parameters_file(SDOF)
    flat[key] = value
    with pytest.raises(SimulationError, match=f"'{key}'"):
        settings_from_parameters(flat)


def test_settings_of_the_paper_configs():
    s = settings_from_parameters(load_parameters_file(SDOF))
    assert (s.rate_hz, s.duration, s.samples_per_message, s.n_samples) == (1000.0, 4.0, 10, 4000)
    assert s.qos_depth * s.samples_per_message >= 5 * s.rate_hz      # >= 5 s of messages
    flat, desc = mdof3()
    flat['initial.x9.x'] = 1.0
    with pytest.raises(SimulationError, match="'initial.x9.x'"):
        initial_conditions(flat, desc)


def test_unbounded_streaming_keeps_bounded_memory():
    """duration 0: many chunks, the white-noise buffer and the noise cache stay small."""
    desc = sdof_desc()
    exc = {'x': Excitation('white_noise', amplitude=5.0, f_max=100.0)}
    s = Simulator(desc, 1000.0, exc, substeps=2, noise=0.01, noise_window=0.5, duration=0.0)
    sizes = []
    for _ in range(300):
        c = s.step(50)
        sizes.append(s._sources[0]._buf.size)
    assert c.t[-1] == pytest.approx((300 * 50 - 1) / 1000.0)
    assert max(sizes) <= 2 * 4096 + 4 * 50 + 2           # two noise blocks at most
    assert np.all(np.isfinite(c.displacement))


def test_noise_window_default_caps_long_runs():
    desc = sdof_desc()
    s = Simulator(desc, 100.0, {'x': Excitation('none')}, noise=0.05, duration=3600.0)
    assert s.noise_window_samples == 60 * 100
    s = Simulator(desc, 100.0, {'x': Excitation('none')}, noise=0.05, duration=0.0)
    assert s.noise_window_samples == 10 * 100
