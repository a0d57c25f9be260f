"""The committed bags (bags/README.md): each identifies offline within its case's accuracy.

Offline identification goes through the ``pwl_identify`` command (subprocess, ``--json``), the
same windows and code path as the identifier node. The noise-free thresholds are those of the
library issue; the 5 % noise thresholds are the envelope of the paper's own noisy results
(Table 4: at most 6.6 % off; Tables 5-6: at most 8.1 % off), rounded up to 7 % and 10 %.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from pwl_identifier import load_description
from pwl_identifier.io.bag import iter_messages
from pwl_identifier.io.cdr import decode_joint_state

ROOT = Path(__file__).resolve().parents[1]
BAGS = ROOT / 'bags'
CONFIG = ROOT / 'config'


def installed_command(name: str, module: str) -> list:
    """The installed console script ``name``: in a colcon install ``<prefix>/lib/<package>``
    (found through the ament index), in a pip venv beside the interpreter; else the module."""
    try:
        from ament_index_python.packages import get_package_prefix
        script = Path(get_package_prefix('pwl_identifier')) / 'lib' / 'pwl_identifier' / name
        if script.is_file():
            return [str(script)]
    except Exception:  # noqa: BLE001 - no ament index, or the package is not in it
        pass
    script = Path(sys.executable).parent / name
    if script.is_file():
        return [str(script)]
    return [sys.executable, '-m', module]


PWL_IDENTIFY = installed_command('pwl_identify', 'pwl_identifier.cli.identify')

COMMITTED = ['sdof_paper', 'sdof_paper_noise5', 'mdof3_paper', 'mdof3_paper_noise5',
             'sdof_live', 'one_sided_stop', 'cracked_beam']


def identify(bag, cfg, *args):
    out = subprocess.run([*PWL_IDENTIFY, str(BAGS / f'{bag}.mcap'), '--params',
                          str(CONFIG / cfg), '--json', *args], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)['windows']


def errors(params, truth, kinds):
    return {k: abs(params[k] / v - 1) for k, v in truth.items() if k.rsplit('.', 1)[1] in kinds}


def test_every_bag_is_committed_small_and_documented():
    readme = (BAGS / 'README.md').read_text()
    for name in COMMITTED:
        f = BAGS / f'{name}.mcap'
        assert f.is_file(), f
        assert f.stat().st_size < 2_000_000
        assert f'{name}.mcap' in readme


def test_sdof_noise_free_two_step_and_exact():
    truth = load_description(CONFIG / 'sdof_paper.yaml').truth
    (w,) = identify('sdof_paper', 'sdof_paper.yaml', '--start', '2000', '--count', '1000',
                    '--estimator', 'two_step')
    assert w['status'] == {'f': 'ok'} and w['estimator'] == 'two_step'
    assert w['order_sensitivity'].keys() == w['parameters'].keys()
    assert max(w['order_sensitivity'].values()) < 0.1
    (w0,) = identify('sdof_paper', 'sdof_paper.yaml', '--start', '2000', '--count', '1000',
                     '--no-order-check', '--estimator', 'two_step')
    assert 'order_sensitivity' not in w0 and w0['parameters'] == w['parameters']
    e = errors(w['parameters'], truth, {'xs', 'k1', 'k2', 'm'})
    assert e['f.xs'] < 0.01 and e['f.k1'] < 0.015 and e['f.k2'] < 0.03 and e['x.m'] < 0.005, e
    (w,) = identify('sdof_paper', 'sdof_paper.yaml', '--start', '2000', '--count', '1000')
    assert w['estimator'] == 'exact' and w['exact']['converged'] and w['trusted']
    assert w['two_step'] == w0['parameters']
    assert max(errors(w['parameters'], truth, {'xs', 'k1', 'k2', 'm', 'c'}).values()) < 1e-4


def test_mdof3_noise_free_sequential_and_exact():
    truth = load_description(CONFIG / 'mdof3_paper.yaml').truth
    (w,) = identify('mdof3_paper', 'mdof3_paper.yaml', '--start', '501', '--count', '1000',
                    '--scheme', 'sequential', '--estimator', 'two_step')
    assert set(w['status'].values()) == {'ok'}
    assert max(errors(w['parameters'], truth, {'m'}).values()) < 0.02
    assert max(errors(w['parameters'], truth, {'xs', 'k1', 'k2'}).values()) < 0.05
    (w,) = identify('mdof3_paper', 'mdof3_paper.yaml', '--start', '501', '--count', '1000',
                    '--scheme', 'sequential')
    assert max(errors(w['parameters'], truth, {'m', 'c', 'xs', 'k1', 'k2'}).values()) < 0.005


def test_sdof_5_percent_noise():
    truth = load_description(CONFIG / 'sdof_paper.yaml').truth
    (w,) = identify('sdof_paper_noise5', 'sdof_paper.yaml', '--start', '2000', '--count', '1000',
                    '--lowpass', '200')
    assert w['status'] == {'f': 'ok'}
    assert max(errors(w['parameters'], truth, {'xs', 'k1', 'k2', 'm'}).values()) < 0.07
    assert 0.05 < w['mse_percent'] < 2.0     # noise shows in Eq. (26); the paper: 0.555 %


def test_mdof3_5_percent_noise():
    truth = load_description(CONFIG / 'mdof3_paper.yaml').truth
    (w,) = identify('mdof3_paper_noise5', 'mdof3_paper.yaml', '--start', '501', '--count',
                    '1000', '--scheme', 'sequential', '--lowpass', '20')
    assert set(w['status'].values()) == {'ok'}
    assert max(errors(w['parameters'], truth, {'xs', 'k1', 'k2', 'm'}).values()) < 0.10


def test_live_bag_holds_estimates_diagnostics_truth_and_they_reproduce_offline():
    bag = BAGS / 'sdof_live.mcap'
    topics = {}
    recorded = []
    for topic, type_name, _, data in iter_messages(bag):
        topics[topic] = type_name
        if topic.endswith('/estimate'):
            recorded.append(decode_joint_state(data))
    assert topics['/pwl_identifier_node/estimate'] == 'sensor_msgs/msg/JointState'
    assert topics['/diagnostics'] == 'diagnostic_msgs/msg/DiagnosticArray'
    assert topics['/pwl_sim_node/truth'] == 'sensor_msgs/msg/JointState'
    assert len(recorded) >= 5
    # The node's windows (window 1000, hop 500 from the config) are reproduced offline, to
    # rounding, by pwl_identify on the recorded samples.
    # (the bag was recorded with the closed form: the default before the exact-basis one)
    offline = {round(w['t_end'], 6): w for w in identify('sdof_live', 'sdof_paper.yaml',
                                                         '--estimator', 'two_step')}
    truth = load_description(CONFIG / 'sdof_paper.yaml').truth
    matched = 0
    for est in recorded:
        w = offline.get(round(est.stamp_ns * 1e-9, 6))
        if w is None:
            continue
        matched += 1
        live = est.as_dict()
        assert live.keys() == w['parameters'].keys()
        for k, v in live.items():
            assert v == pytest.approx(w['parameters'][k], rel=1e-9, abs=1e-12), k
    assert matched >= len(recorded) - 1
    # estimates after the first windows are near the truth (two-step, noise-free)
    k1 = np.median([e.as_dict()['f.k1'] for e in recorded[1:]])
    assert abs(k1 / truth['f.k1'] - 1) < 0.02
    # diagnostics decode with an independent reader and carry the node's status
    with open(bag, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        diags = [m.decoded_message for m in reader.iter_decoded_messages(topics=['/diagnostics'])]
    names = {s.name for d in diags for s in d.status}
    assert any('pwl_identifier_node' in n for n in names), names
    levels = [s.level for d in diags for s in d.status if 'pwl_identifier_node' in s.name]
    assert levels[-1] in (b'\x00', 0), levels   # OK once windows are identified


@pytest.mark.parametrize('bag,cfg,scheme', [('mdof3_paper', 'mdof3_paper.yaml', 'sequential'),
                                            ('sdof_paper', 'sdof_paper.yaml', 'joint')])
def test_order_check_tracks_the_truncation_bias_that_standard_errors_miss(bag, cfg, scheme):
    # As the 3DOF response settles to steady state, displacement and acceleration become nearly
    # collinear and the series' truncation error biases the two-step estimates far beyond their
    # least-squares standard errors (which assume white residuals). The change of the estimates
    # from order p to p + 2 tracks that bias: the actual error never exceeds 3 times it.
    from pwl_identifier import SampleData
    from pwl_identifier import identify as fit
    from pwl_identifier.io.bag import read_samples
    desc = load_description(CONFIG / cfg)
    s = read_samples(BAGS / f'{bag}.mcap')
    A, V, X, U = (s[c].values for c in ('acceleration', 'velocity', 'displacement', 'force'))
    worst = []
    for start in range(0, A.shape[0] - 999, 500):
        w = slice(start, start + 1000)
        res = fit(SampleData(A[w], V[w], X[w], U[w]), desc, scheme=scheme, order_check=True)
        p = res.to_dict()
        keys = [k for k in p if not k.endswith('.c')]
        err = max(abs(p[k] / desc.truth[k] - 1) for k in keys)
        sens = max(res.order_sensitivity[k] for k in keys)
        z = max(abs(p[k] - desc.truth[k]) / res.std_errors[k] for k in keys)
        assert err <= 3 * sens, (start, err, sens)
        worst.append((err, z))
    if bag == 'mdof3_paper':
        err, z = worst[-1]
        assert err > 0.2 and z > 100      # far outside the standard errors: they cannot tell


@pytest.mark.parametrize('estimator', ['two_step', 'exact'])
def test_settling_3dof_window_every_surface_tells_the_same_truth(estimator, tmp_path):
    """The paper's 3-DOF case settling (its last window, 8.0-10.0 s): the closed form's masses
    are tens of % off. Its verdict, the JSON, the table and the plot say so; the exact-basis
    estimate is exact and trusted everywhere. (The node's topics: test_node_graph.)"""
    from pwl_identifier.io.batch import identify_bag
    from pwl_identifier.cli.identify import plot, table
    from pwl_identifier.method.parameters_file import load_parameters_file
    from pwl_identifier.method.system import SystemDescription
    truth = load_description(CONFIG / 'mdof3_paper.yaml').truth
    (w,) = identify('mdof3_paper', 'mdof3_paper.yaml', '--start', '4000', '--count', '1000',
                    '--estimator', estimator)
    worst = max(errors(w['parameters'], truth, {'m', 'k1', 'k2', 'xs'}).values())
    flat = load_parameters_file(CONFIG / 'mdof3_paper.yaml', 'pwl_identifier_node')
    desc = SystemDescription.from_parameters(flat)
    from pwl_identifier.contract import TOOL_DEFAULTS
    settings = {**TOOL_DEFAULTS, 'window': 1000, 'hop': 1000, 'scheme': 'sequential',
                'estimator': estimator, 'order_check': False}
    est, samples, runs = identify_bag(str(BAGS / 'mdof3_paper.mcap'), desc, settings,
                                      start=4000, count=1000)
    text = table(est, truth).splitlines()
    fig = plot(str(tmp_path / 'w.png'), est, runs, desc, truth, bag='mdof3_paper.mcap')
    assert (tmp_path / 'w.png').stat().st_size > 10_000
    # the plot: title with bag, span, order, estimator; units on every axis; no empty panel
    assert 'mdof3_paper.mcap' in fig['title'] and '8.000 - 9.998 s' in fig['title']
    assert 'p = 9' in fig['title'] and f'estimator {estimator}' in fig['title']
    shown = [p for p in fig['panels'] if p['visible']]
    assert len(shown) == 3                     # one window: the three links, no tracks
    for p in shown:
        assert '[m]' in p['xlabel'] and '[N]' in p['ylabel'], p
        assert any('true m, c' in t or 'IDENTIFIED' in t for t in p['legend']), p['legend']
    if estimator == 'two_step':
        assert worst > 0.2
        assert not w['trusted'] and w['estimator'] == 'two_step'
        flagged = [k for k, v in w['verdict'].items() if v['level'] != 'ok']
        assert {'x1.m', 'x2.m', 'x3.m'} <= set(flagged)
        assert all(w['verdict'][k]['reason'] for k in flagged)
        assert '0 trusted' in text[-1] and 'ok' not in text[2].split()[-1]
        assert [p['title'] for p in shown] != ['link f: ok', 'link g: ok', 'link h: ok']
    else:
        assert worst < 1e-9
        assert w['trusted'] and {v['level'] for v in w['verdict'].values()} == {'ok'}
        assert text[2].rstrip().endswith('ok') and '1 trusted' in text[-1]
        assert [p['title'] for p in shown] == ['link f: ok', 'link g: ok', 'link h: ok']
        assert w['two_step'] != w['parameters']     # the closed form beside it
