"""Noisy measurements (issue 9): noise levels, fusion, the IV fit and the noise-aware path.

The data come from the independent reference integration (scipy DOP853, test/reference_sim.py).
"""
import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from pwl_identifier import IdentificationError, SampleData, SystemDescription, identify
from pwl_identifier.method.eiv import expected_clip
from pwl_identifier.method.fusion import _F, _H, _Q1, fuse_kinematics, solve_dare
from pwl_identifier.method.noise import estimate_noise

from reference_sim import paper_case, simulate_reference

CHANNELS = ('displacement', 'velocity', 'acceleration', 'force')


def noisy(data, level, seed):
    """``data`` plus white noise of ``level`` times each column's RMS on all four channels."""
    rng = np.random.default_rng([seed, 9])
    out, std = {}, {}
    for c in CHANNELS:
        x = np.asarray(getattr(data, c), dtype=float)
        s = level * np.sqrt(np.mean(x * x, axis=0))
        out[c] = x + s * rng.standard_normal(x.shape)
        std[c] = s
    return SampleData(out['acceleration'], out['velocity'], out['displacement'], out['force'],
                      data.t), std


def levels_of(data):
    dt = float(data.t[1] - data.t[0])
    return estimate_noise(data.displacement, data.velocity, data.acceleration, data.force, dt)


@pytest.mark.parametrize('case', ['sdof', 'mdof3'])
@pytest.mark.parametrize('level', [0.01, 0.02, 0.05])
def test_noise_estimate_within_20_percent_of_truth(case, level):
    """Displacement and velocity at 1-5 %; acceleration at 5 % only (below, the knot's
    harmonics near the Nyquist frequency of the paper's SDOF make it an over-estimate: 1.22
    times the truth at 2 %; README, "Noisy measurements")."""
    _, clean = paper_case(case)
    chans = ('displacement', 'velocity') + (('acceleration',) if level >= 0.05 else ())
    for seed in range(3):
        data, std = noisy(clean, level, seed)
        est = levels_of(data)
        for c in chans:
            ratio = np.asarray(getattr(est, c)) / std[c]
            assert np.all(np.abs(ratio - 1) <= 0.2), (c, ratio)
            assert np.allclose(est.relative[c], level, rtol=0.2)


def test_noise_estimate_of_clean_data_is_below_the_threshold():
    from pwl_identifier.method.denoise import NOISE_THRESHOLD
    for case in ('sdof', 'mdof3'):
        _, clean = paper_case(case)
        assert levels_of(clean).max_relative() < NOISE_THRESHOLD


@pytest.mark.parametrize('case', ['sdof', 'mdof3'])
def test_noise_free_data_keep_their_exact_answers(case):
    desc, clean = paper_case(case)
    for polish in (False, True):
        auto = identify(clean, desc, polish=polish, noise='auto')
        off = identify(clean, desc, polish=polish, noise='off')
        assert auto.parameters() == off.parameters()
        assert auto.best_std_errors() == off.best_std_errors()
        assert auto.extra['noise']['applied'] is False


def test_fusion_reduces_the_error_of_every_kinematic_channel():
    _, clean = paper_case('sdof')
    data, _ = noisy(clean, 0.05, 1)
    est = levels_of(data)
    dt = float(data.t[1] - data.t[0])
    fr = fuse_kinematics(data.displacement, data.velocity, data.acceleration, dt,
                         est.displacement, est.velocity, est.acceleration, leave_one_out=True)
    for c in ('displacement', 'velocity', 'acceleration'):
        truth = np.asarray(getattr(clean, c))
        raw = np.sqrt(np.mean((np.asarray(getattr(data, c)) - truth) ** 2))
        fused = np.sqrt(np.mean((getattr(fr, c) - truth) ** 2))
        loo = np.sqrt(np.mean((getattr(fr, f'loo_{c}') - truth) ** 2))
        # acceleration: its noise above the signal band is not redundant (0.61 here)
        assert fused < (0.7 if c == 'acceleration' else 0.5) * raw, (c, fused / raw)
        assert loo < raw, (c, loo / raw)


def test_fusion_follows_noise_free_data():
    _, clean = paper_case('sdof')
    dt = float(clean.t[1] - clean.t[0])
    x, v, a = (np.asarray(getattr(clean, c)) for c in ('displacement', 'velocity',
                                                       'acceleration'))
    tiny = [1e-6 * np.std(c) for c in (x, v, a)]
    fr = fuse_kinematics(x, v, a, dt, *tiny)
    for c, truth in zip(('displacement', 'velocity', 'acceleration'), (x, v, a)):
        assert np.max(np.abs(getattr(fr, c) - truth)) < 1e-4 * np.max(np.abs(truth))


def test_doubling_solves_the_riccati_equation():
    for q in (1e-9, 1e-3, 10.0):
        for r in ([1.0, 0.5, 2.0], [1.0, 1e-4, 1e3]):
            R = np.diag(r)
            ref = solve_discrete_are(_F.T, _H.T, q * _Q1, R)
            assert np.allclose(solve_dare(_F, _H, q * _Q1, R), ref, rtol=1e-9, atol=0)


def test_expected_clip_matches_monte_carlo():
    rng = np.random.default_rng(3)
    d = np.linspace(-3, 3, 13)
    e = rng.standard_normal((200000, 1)) * 0.4
    mc = np.clip(d + e, -1.0, 1.0).mean(axis=0)
    assert np.allclose(expected_clip(d, 1.0, 0.4), mc, atol=4e-3)
    assert np.array_equal(expected_clip(d, 1.0, 0.0), np.clip(d, -1, 1))


def _errors(params, truth):
    return {k: abs(params[k] - v) / abs(v) for k, v in truth.items()
            if not k.endswith('.c') and k in params}


def test_noisy_paper_sdof_accuracy_and_coverage():
    """5 % noise on all four channels, 20 seeds: the goals of issue 9 on the paper's SDOF
    (median |error| <= 2 %, p90 <= 5 % for m, k1, k2, xs; >= 90 % of the parameters within
    3 standard errors), and better than the plain polish."""
    desc, clean = paper_case('sdof')
    errs, base, covered = [], [], []
    for seed in range(20):
        data, _ = noisy(clean, 0.05, seed)
        r = identify(data, desc)
        assert r.extra['noise']['applied'] is True
        assert r.ok
        p, se = r.parameters(), r.best_std_errors()
        e = _errors(p, desc.truth)
        errs.append(e)
        covered.extend(abs(p[k] - desc.truth[k]) <= 3 * se[k] for k in e)
        base.append(_errors(identify(data, desc, polish=True, noise='off').parameters(),
                            desc.truth))
    for k in errs[0]:
        v = [e[k] for e in errs]
        assert np.median(v) <= 0.02 and np.percentile(v, 90) <= 0.05, (k, np.median(v))
    assert np.mean(covered) >= 0.9
    assert np.median([e['f.k2'] for e in errs]) < np.median([e['f.k2'] for e in base])


def test_noisy_linear_spring_gets_no_false_knot():
    desc0, _ = paper_case('sdof')
    truth = dict(desc0.truth, **{'f.k2': desc0.truth['f.k1']})
    desc = SystemDescription(desc0.dofs, desc0.links, desc0.forced, truth)
    t, X, V, A, U = simulate_reference(desc, 3.0, 1000.0, 600.0, 60.0)
    w = slice(2000, 3000)
    clean = SampleData(A[w], V[w], X[w], U[w], t[w])
    k = truth['f.k1']
    for seed in range(10):
        data, _ = noisy(clean, 0.05, seed)
        r = identify(data, desc)
        assert not r.status['f'].ok
        p, se = r.parameters(), r.best_std_errors()
        assert abs(p['f.k'] - k) <= 3 * se['f.k']


def test_noise_option_is_validated():
    desc, clean = paper_case('sdof')
    with pytest.raises(IdentificationError, match='noise'):
        identify(clean, desc, noise='on')


def test_auto_without_sample_times_is_the_plain_estimate():
    desc, clean = paper_case('sdof')
    data, _ = noisy(clean, 0.05, 0)
    bare = SampleData(data.acceleration, data.velocity, data.displacement, data.force)
    r = identify(bare, desc)
    assert 'noise' not in r.extra
    assert r.to_dict() == identify(bare, desc, noise='off').to_dict()
    r2 = identify(bare, desc, sample_rate_hz=1000.0)
    assert r2.extra['noise']['applied'] is True
    assert math.isclose(r2.extra['noise']['dt'], 1e-3)


def test_auto_needs_uniform_consecutive_samples():
    desc, clean = paper_case('sdof')
    data, _ = noisy(clean, 0.05, 0)
    perm = np.random.default_rng(0).permutation(data.n_samples)
    r = identify(data.select(perm), desc)
    assert 'noise' not in r.extra
    assert r.to_dict() == identify(data.select(perm), desc, noise='off').to_dict()


def test_cli_noise_option_and_json(tmp_path, capsys):
    """``pwl_identify --noise auto|off`` on a noisy bag: the levels are in the JSON."""
    import json
    from pathlib import Path

    from pwl_identifier.cli.identify import main
    from pwl_sim.cli import main as simulate
    params = Path(__file__).resolve().parents[1] / 'config' / 'sdof_paper.yaml'
    bag = tmp_path / 'n.mcap'
    assert simulate(['--params', str(params), '-o', str(bag), '--noise', '0.05']) == 0
    capsys.readouterr()
    docs = {}
    for mode in ('auto', 'off'):
        assert main([str(bag), '--params', str(params), '--start', '2000', '--count', '1000',
                     '--noise', mode, '--json']) == 0
        docs[mode] = json.loads(capsys.readouterr().out)
    w_auto, w_off = docs['auto']['windows'][0], docs['off']['windows'][0]
    assert docs['auto']['settings']['denoise'] == 'auto'
    assert w_auto['noise']['applied'] is True
    assert 0.04 < w_auto['noise']['displacement_relative'][0] < 0.06
    assert 'noise' not in w_off
    assert w_auto['parameters'] != w_off['parameters']


def test_stiff_knot_impacts_are_not_taken_for_noise():
    """Noise-free k2/k1 = 16 windows: the sixth differences of the acceleration read 1-2 %
    from the impacts alone; the lag-1 Simpson estimate refutes it, so 'auto' leaves the exact
    answer alone (issue 8's accuracy benchmark with --noise auto). Accelerometer noise alone
    (2 %, clean x and v) is still detected."""
    from pwl_identifier.method.denoise import is_noisy
    from reference_cases import case_windows, cases
    case = next(c for c in cases() if c.name.startswith('SDOF k2/k1 = 16, multisine'))
    for i, w in enumerate(case_windows(case)[:6]):
        lv = levels_of(w)
        assert lv.relative['acceleration'].max() > 5e-3      # the over-estimate is there
        assert not is_noisy(lv)
        a = np.asarray(w.acceleration, dtype=float)
        rng = np.random.default_rng(i)
        a = a + 0.02 * np.sqrt(np.mean(a * a, axis=0)) * rng.standard_normal(a.shape)
        assert is_noisy(levels_of(SampleData(a, w.velocity, w.displacement, w.force, w.t)))
