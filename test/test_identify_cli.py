"""``pwl_identify``: the node's windows and code path on a bag; output formats; errors."""
import json
from pathlib import Path

import numpy as np
import pytest

from pwl_identifier import SampleData, identify, load_description
from pwl_identifier.io.bag import BagWriter, JOINT_STATE_TYPE, TRAJECTORY_TYPE, iter_messages
from pwl_identifier.cli.identify import main
from pwl_identifier.stream.windows import WindowedIdentifier
from pwl_sim.cli import main as simulate

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'config' / 'sdof_paper.yaml'
MDOF = ROOT / 'config' / 'mdof3_paper.yaml'


@pytest.fixture(scope='module')
def sdof(tmp_path_factory):
    d = tmp_path_factory.mktemp('sdof')
    assert simulate(['--params', str(SDOF), '-o', str(d / 'b.mcap'), '--npz',
                     str(d / 'b.npz')]) == 0
    return d / 'b.mcap', np.load(d / 'b.npz')


def run_json(capsys, args):
    assert main(args + ['--json']) == 0
    return json.loads(capsys.readouterr().out)


def test_one_window_equals_the_library(sdof, capsys):
    bag, npz = sdof
    out = run_json(capsys, [str(bag), '--params', str(SDOF), '--start', '2000', '--count',
                            '1000'])
    (w,) = out['windows']
    sl = slice(2000, 3000)
    res = identify(SampleData(npz['acceleration'][sl], npz['velocity'][sl],
                              npz['displacement'][sl], npz['force'][sl]),
                   load_description(SDOF), order=9, scheme='joint', estimator='exact')
    assert w['parameters'] == pytest.approx(res.parameters(), rel=1e-12, abs=0)
    assert w['two_step'] == pytest.approx(res.to_dict(), rel=1e-12, abs=0)
    assert w['estimator'] == 'exact' and w['trusted']
    assert {v['level'] for v in w['verdict'].values()} == {'ok'}
    assert w['status'] == {'f': 'ok'}
    assert w['mse_percent'] == pytest.approx(res.polish.mse_percent, rel=1e-6, abs=1e-20)
    assert w['mse_series_percent'] == pytest.approx(res.mse_percent)
    assert w['t_end'] == pytest.approx(npz['t'][2999])
    # the paper's SDOF case identifies within a few per cent of the truth
    for k, v in out['truth'].items():
        assert w['parameters'][k] == pytest.approx(v, rel=0.03), k


def test_sliding_windows_equal_the_node_windows(sdof, capsys):
    bag, npz = sdof
    out = run_json(capsys, [str(bag), '--params', str(SDOF), '--window', '800', '--hop', '300'])
    wi = WindowedIdentifier(load_description(SDOF), window=800, hop=300, order=9)
    t_ns = np.round(npz['t'] * 1e9).astype(np.int64)
    ref = list(wi.windows(t_ns, npz['acceleration'], npz['velocity'], npz['displacement'],
                          npz['force']))
    assert len(out['windows']) == len(ref) == (4000 - 800) // 300 + 1
    for w, r in zip(out['windows'], ref):
        assert w['t_end'] == pytest.approx(r.t_end_ns * 1e-9)
        assert w['parameters'] == pytest.approx(r.parameters(), rel=1e-9)
    assert out['settings']['window'] == 800 and out['settings']['hop'] == 300


def test_table_shows_truth_and_errors(sdof, capsys):
    bag, _ = sdof
    assert main([str(bag), '--params', str(SDOF), '--window', '1000', '--hop', '1000']) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:4] == ['window', 't_end', '[s]', 'x.m']
    assert out[1].split()[:3] == ['truth', '25', '15']
    assert any(line.lstrip().startswith('error %') for line in out)
    assert out[-1] == '4 window(s), 4 identified, 4 trusted (every verdict ok)'


def test_plot_writes_a_png(sdof, tmp_path, capsys):
    bag, _ = sdof
    png = tmp_path / 'fig.png'
    assert main([str(bag), '--params', str(SDOF), '--plot', str(png)]) == 0
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000


def test_mdof_bag_and_settings_from_the_params_file(tmp_path, capsys):
    bag = tmp_path / 'm.mcap'
    assert simulate(['--params', str(MDOF), '-o', str(bag), '--duration', '4']) == 0
    capsys.readouterr()
    out = run_json(capsys, [str(bag), '--params', str(MDOF)])
    # window 1000, hop 500 and the sequential scheme come from config/mdof3_paper.yaml (500 Hz)
    assert out['settings'] == {'window': 1000, 'hop': 500, 'order': 9, 'scheme': 'sequential',
                               'estimator': 'exact', 'lowpass_hz': 0.0, 'denoise': 'auto'}
    assert len(out['windows']) == (2000 - 1000) // 500 + 1
    assert set(out['windows'][0]['status']) == {'f', 'g', 'h'}


def _bag_without(tmp_path, src, drop=None, retype=None, rename=None):
    """A copy of ``src`` without topic ``drop`` / with ``retype`` of another type / renamed DOF."""
    out = tmp_path / 'edited.mcap'
    from pwl_identifier.io import cdr
    with BagWriter(out) as w:
        for topic, type_name, t, data in iter_messages(src):
            if drop and topic.endswith(drop):
                continue
            if retype and topic.endswith(retype):
                if topic not in w.topics:
                    w.add_channel(topic, JOINT_STATE_TYPE)
                w.write(topic, cdr.encode_joint_state(0, ['x'], [0.0]), t)
                continue
            if rename and type_name == TRAJECTORY_TYPE:
                b = cdr.decode_joint_trajectory(data)
                fld = cdr.TOPIC_FIELD[topic.lstrip('/')]
                data = cdr.encode_joint_trajectory(b.stamp_ns, [rename], b.offsets_ns, fld,
                                                   b.field(fld))
            if topic not in w.topics:
                w.add_channel(topic, type_name)
            w.write(topic, data, t)
    return out


@pytest.mark.parametrize('case,message', [
    ('missing', 'no such file'),
    ('truncated', 'is truncated'),
    ('no_force', "has no 'force' topic"),
    ('wrong_type', 'has type sensor_msgs/msg/JointState, expected'),
    ('names', 'do not match the description: missing x'),
    ('other_description', 'do not match the description: missing x1'),
    ('order', "invalid setting 'order'"),
    ('start_alone', '--start and --count go together'),
    ('start_beyond', 'needs 5000 aligned samples, the bag has 4000'),
    ('both_modes', 'either --start/--count or --window/--hop'),
    ('bad_params', 'cannot read parameters file'),
])
def test_errors_are_one_line(sdof, tmp_path, capsys, case, message):
    bag, _ = sdof
    args = [str(bag), '--params', str(SDOF)]
    if case == 'missing':
        args[0] = str(tmp_path / 'nope.mcap')
    elif case == 'truncated':
        raw = bag.read_bytes()
        (tmp_path / 'cut.mcap').write_bytes(raw[:len(raw) // 2])
        args[0] = str(tmp_path / 'cut.mcap')
    elif case == 'no_force':
        args[0] = str(_bag_without(tmp_path, bag, drop='force'))
    elif case == 'wrong_type':
        args[0] = str(_bag_without(tmp_path, bag, retype='velocity'))
    elif case == 'names':
        args[0] = str(_bag_without(tmp_path, bag, rename='y'))
    elif case == 'other_description':
        args[2] = str(MDOF)
    elif case == 'order':
        args += ['--order', '4']
    elif case == 'start_alone':
        args += ['--start', '10']
    elif case == 'start_beyond':
        args += ['--start', '4000', '--count', '1000']
    elif case == 'both_modes':
        args += ['--start', '0', '--count', '1000', '--window', '500']
    elif case == 'bad_params':
        args[2] = str(tmp_path / 'none.yaml')
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('pwl_identify: ') and message in err[0], err


def test_help(capsys):
    with pytest.raises(SystemExit) as e:
        main(['--help'])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for opt in ('--params', '--start', '--count', '--window', '--hop', '--order', '--scheme',
                '--lowpass', '--estimator', '--json', '--plot'):
        assert opt in out
