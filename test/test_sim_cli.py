"""The pwl_simulate command-line tool: MCAP bag (read back with the independent mcap_ros2
decoder), npz, options and errors."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pwl_identifier.method.parameters_file import load_description, load_parameters_file
from pwl_sim import excitation_from_parameters, simulate
from pwl_sim.cli import build_parser, main

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'config' / 'sdof_paper.yaml'
MDOF3 = ROOT / 'config' / 'mdof3_paper.yaml'
FIELDS = {'/acceleration': 'accelerations', '/velocity': 'velocities',
          '/displacement': 'positions', '/force': 'effort'}


def lib_sim(path, duration, noise=0.0, seed=0):
    flat = load_parameters_file(path)
    desc = load_description(flat)
    return desc, simulate(desc, duration, flat['rate_hz'], excitation_from_parameters(flat, desc),
                          noise=noise, seed=seed)


def read_bag(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, msg))
    return out


def test_bag_has_the_node_topics_and_the_library_samples(tmp_path, capsys):
    bag = tmp_path / 'mdof3.mcap'
    assert main(['--params', str(MDOF3), '-o', str(bag), '--duration', '1.0', '--noise', '0.05',
                 '--seed', '7', '--samples-per-message', '7']) == 0
    assert '500 samples' in capsys.readouterr().out
    desc, sim = lib_sim(MDOF3, 1.0, noise=0.05, seed=7)
    topics = read_bag(bag)
    assert set(topics) == set(FIELDS) | {'/pwl_sim_node/truth'}
    (t_truth, truth), = topics['/pwl_sim_node/truth']
    assert list(truth.name) == desc.parameter_names()
    assert list(truth.position) == [desc.truth[k] for k in desc.parameter_names()]
    for topic, fld in FIELDS.items():
        msgs = topics[topic]
        assert len(msgs) == -(-500 // 7)
        rows, times = [], []
        for log_ns, msg in msgs:
            names = list(desc.forced) if topic == '/force' else list(desc.dofs)
            assert list(msg.joint_names) == names
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            for p in msg.points:
                for other in FIELDS.values():
                    assert len(getattr(p, other)) == (len(names) if other == fld else 0)
                rows.append(list(getattr(p, fld)))
                times.append(stamp + p.time_from_start.sec * 10**9 + p.time_from_start.nanosec)
            assert msg.points[0].time_from_start.sec == msg.points[0].time_from_start.nanosec == 0
            assert log_ns == times[-1]            # logged when its last sample is measured
        channel = {'/acceleration': sim.acceleration, '/velocity': sim.velocity,
                   '/displacement': sim.displacement, '/force': sim.force}[topic]
        np.testing.assert_array_equal(np.array(rows), channel)
        np.testing.assert_array_equal(np.array(times), np.arange(500) * 2_000_000)


def test_npz_output(tmp_path):
    out = tmp_path / 's.npz'
    assert main(['--params', str(SDOF), '--npz', str(out), '--duration', '0.3',
                 '--noise', '0.05']) == 0
    _, sim = lib_sim(SDOF, 0.3, noise=0.05)
    z = np.load(out)
    for ch in ('displacement', 'velocity', 'acceleration', 'force'):
        np.testing.assert_array_equal(z[ch], getattr(sim, ch))
        np.testing.assert_array_equal(z[f'clean_{ch}'], getattr(sim.clean, ch))
    np.testing.assert_array_equal(z['t'], sim.t)
    assert list(z['dofs']) == ['x'] and list(z['truth_names'])[0] == 'x.m'


def test_overrides(tmp_path):
    out = tmp_path / 's.npz'
    assert main(['--params', str(SDOF), '--npz', str(out), '--duration', '0.2', '--rate', '2000',
                 '--substeps', '4', '--seed', '3']) == 0
    z = np.load(out)
    assert z['t'].size == 400 and float(z['rate_hz']) == 2000.0 and int(z['substeps']) == 4
    plain = tmp_path / 'p.npz'
    assert main(['--params', str(SDOF), '--npz', str(plain), '--duration', '0.5',
                 '--plain-rk4']) == 0
    flat = load_parameters_file(SDOF)
    desc = load_description(flat)
    exc = excitation_from_parameters(flat, desc)
    want = simulate(desc, 0.5, 1000.0, exc, locate_knots=False)
    np.testing.assert_array_equal(np.load(plain)['displacement'], want.displacement)
    assert not np.array_equal(want.displacement, simulate(desc, 0.5, 1000.0, exc).displacement)


def test_help_documents_every_option():
    text = build_parser().format_help()
    for action in build_parser()._actions:
        for opt in action.option_strings:
            assert opt in text
        assert action.help, action.option_strings
    r = subprocess.run([sys.executable, '-m', 'pwl_sim.cli', '--help'], capture_output=True,
                       text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0 and '--samples-per-message' in r.stdout


@pytest.mark.parametrize('args,match', [
    (['--params', str(SDOF)], 'nothing to write'),
    (['--params', str(SDOF), '--npz', 'x.npz', '--duration', '0'], "'duration'"),
    (['--params', str(SDOF), '--npz', 'x.npz', '--rate', '-5'], "'rate_hz'"),
    (['--params', str(SDOF), '--npz', 'x.npz', '--samples-per-message', '0'],
     "'samples_per_message'"),
    (['--params', '/nonexistent.yaml', '--npz', 'x.npz'], 'cannot read parameters file'),
])
def test_errors_are_one_line(args, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and match in err and err.startswith('pwl_simulate: ')
    assert 'Traceback' not in err


def test_bad_excitation_in_yaml(tmp_path, capsys):
    text = SDOF.read_text().replace('type: harmonic', 'type: sawtooth')
    p = tmp_path / 'bad.yaml'
    p.write_text(text)
    assert main(['--params', str(p), '--npz', str(tmp_path / 'x.npz')]) == 2
    err = capsys.readouterr().err
    assert "'excitation.x.type'" in err and err.count('\n') == 1
