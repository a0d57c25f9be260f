"""``pwl_bag``: --help everywhere; bad input -> one line, non-zero exit, no traceback."""
import json
import subprocess

import pytest

from pwl_identifier.cli.bag import main
from ros_helpers import PYTHON, ros_env
from test_bag_format import write_bag

PWL_BAG = [PYTHON, '-m', 'pwl_identifier.cli.bag']


def run(args, domain=None, timeout=60):
    env = ros_env(domain) if domain is not None else None
    return subprocess.run(PWL_BAG + args, capture_output=True, text=True, timeout=timeout,
                          env=env)


def error_lines(stderr):
    """stderr without ROS log lines ([INFO] progress, rcl's [WARN] environment notices)."""
    return [ln for ln in stderr.splitlines()
            if ln.strip() and not ln.startswith(('[INFO]', '[WARN]'))]


@pytest.mark.parametrize('sub', [[], ['record'], ['play'], ['info'], ['recover']])
def test_help(sub, capsys):
    with pytest.raises(SystemExit) as e:
        main(sub + ['--help'])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith('usage: pwl_bag')
    if sub == ['play']:
        assert '--fast' in out and '--rate' in out and '--loop' in out and '--topics' in out


@pytest.mark.parametrize('args,message', [
    (['info', 'missing.mcap'], 'missing.mcap: no such file'),
    (['info', 'text.mcap'], 'is not an MCAP file'),
    (['info', 'cut.mcap'], 'is truncated'),
    (['recover', 'missing.mcap', 'o.mcap'], 'no such file'),
    (['recover', 'good.mcap', 'good.mcap'], 'must not be the input'),
    (['play', 'good.mcap', '--rate', '0'], '--rate must be > 0'),
    (['play', 'good.mcap', '--rate', '2', '--fast'], 'not allowed with argument'),
    (['record', 'x.mcap', '--flush-period', '-1'], '--flush-period must be > 0'),
    (['record', 'x', '--max-bag-size', '1000'], 'need --storage-layout dir'),
    (['record', 'x', '--storage-layout', 'dir', '--max-bag-duration', '-1'], 'must be >= 0'),
    (['info', 'empty_dir'], 'without a rosbag2 bag'),
    (['frobnicate'], "invalid choice: 'frobnicate'"),
    ([], 'the following arguments are required'),
])
def test_errors_are_one_line(tmp_path, monkeypatch, capsys, args, message):
    write_bag(tmp_path / 'good.mcap', n=50)
    (tmp_path / 'text.mcap').write_text('hello')
    raw = (tmp_path / 'good.mcap').read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(raw[:len(raw) // 2])
    (tmp_path / 'empty_dir').mkdir()
    monkeypatch.chdir(tmp_path)
    try:
        code = main(args)
    except SystemExit as e:          # argparse's own errors
        code = e.code
    err = capsys.readouterr().err
    lines = error_lines(err)
    assert code == 2
    assert len(lines) == 1 and message in lines[0], err
    assert 'Traceback' not in err


@pytest.mark.ros
def test_node_errors_in_a_process(tmp_path):
    """The ROS subcommands fail cleanly too (real processes, own domain)."""
    from ros_helpers import free_domain_id
    write_bag(tmp_path / 'good.mcap', n=50)
    with free_domain_id() as dom:
        for args, message in [
            (['play', str(tmp_path / 'missing.mcap')], 'no such file'),
            (['play', str(tmp_path / 'good.mcap'), '--topics', 'nothing'],
             "none of nothing is in"),
            (['play', str(tmp_path / 'good.mcap'), '--fast', '--wait-timeout', '0.2'],
             'no subscriber appeared within 0.2 s'),
            (['record', str(tmp_path)], 'is a directory'),
            (['record', str(tmp_path / 'x.mcap'), 'bad topic name!'], 'invalid topic name'),
        ]:
            r = run(args, domain=dom)
            lines = error_lines(r.stderr)
            assert r.returncode == 2, (args, r.stderr)
            assert len(lines) == 1 and message in lines[0], (args, r.stderr)
            assert 'Traceback' not in r.stderr


def test_info(tmp_path, capsys):
    write_bag(tmp_path / 'b.mcap', n=200, spm=10)
    assert main(['info', str(tmp_path / 'b.mcap')]) == 0
    out = capsys.readouterr().out
    assert '/velocity  [trajectory_msgs/msg/JointTrajectory]  20 messages' in out
    assert '200 samples at 1000 Hz over 0.199 s; DOFs: x1, x2, x3' in out
    assert '200 samples at 1000 Hz over 0.199 s; DOFs: x3' in out   # force: the forced DOF
    assert 'Truth:        x1.m=50, f.k1=5000' in out
    assert 'Duration:     0.190001 s' in out
    assert main(['info', '--json', str(tmp_path / 'b.mcap')]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['message_count'] == 81 and info['compression'] == ['zstd']
    by = {t['topic']: t for t in info['topics']}
    assert by['/force']['names'] == ['x3'] and by['/force']['samples'] == 200
    assert by['/pwl_sim_node/truth']['qos'] == 'reliable, transient_local'


def test_recover_cli(tmp_path, capsys):
    write_bag(tmp_path / 'b.mcap', n=300, chunk_size=2000)
    raw = (tmp_path / 'b.mcap').read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(raw[:len(raw) * 2 // 3])
    assert main(['recover', str(tmp_path / 'cut.mcap'), str(tmp_path / 'ok.mcap')]) == 0
    out = capsys.readouterr().out
    assert out.startswith('recovered ') and 'unfinished file' in out
    assert main(['info', str(tmp_path / 'ok.mcap')]) == 0
