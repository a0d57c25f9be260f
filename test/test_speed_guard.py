"""The CI speed guard ``benchmarks/check.py`` (issue 10): its verdict on fake ratios (no slow
run here; CI runs the guard itself after the tests)."""
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope='module')
def check():
    spec = importlib.util.spec_from_file_location('speed_check', ROOT / 'benchmarks' / 'check.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def good(check):
    return {name: goal for name, (goal, _kind) in check.GOALS.items()}


def test_speed_guard_passes_ratios_at_their_goals(check):
    assert check.verdict(good(check)) == []
    # and within the 1.5x margin on the wrong side
    r = good(check)
    r['two-step / lstsq'] = 3.0 * 1.49
    r['grid / two-step'] = 50 / 1.49
    assert check.verdict(r) == []


@pytest.mark.parametrize('name,value', [
    ('two-step / lstsq', 11.0),            # the P1 regression: the cache dropped
    ('two-step / lstsq', 4.6),
    ('polish / lstsq', 31.0),
    ('grid / two-step', 30.0),
    ('simulator x real time, SDOF', 60.0),
    ('simulator x real time, 3DOF', 12.0),
    ('bag identify x real time (< 30 s per hour)', 70.0),
    ('bag identify x real time (< 30 s per hour)', float('nan')),
])
def test_speed_guard_fails_a_ratio_worse_than_its_goal_by_more_than_1_5x(check, name, value):
    r = good(check)
    r[name] = value
    (failure,) = check.verdict(r)
    assert failure.startswith(name)


def test_speed_guard_fails_a_missing_ratio(check):
    r = good(check)
    del r['polish / lstsq']
    assert check.verdict(r) == ['polish / lstsq: not measured']


def test_speed_guard_exit_status(check, capsys):
    r = good(check)
    assert check.main([], measure_fn=lambda **kw: r) == 0
    r['two-step / lstsq'] = 11.0
    assert check.main(['--rounds', '1'], measure_fn=lambda **kw: r) == 1
    err = capsys.readouterr().err
    assert 'speed guard FAILED: two-step / lstsq = 11' in err
