"""Exit codes of the command-line tools on unusable input (issue 10 T4): status 2 and one line,
never exit 0 on nothing done, never a block, never a traceback."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pwl_identifier.cli.bag import main as pwl_bag
from pwl_identifier.cli.identify import main as pwl_identify
from pwl_sim.cli import main as simulate

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'config' / 'sdof_paper.yaml'


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('exit_codes')
    assert simulate(['--params', str(SDOF), '-o', str(d / 'short.mcap'), '--duration',
                     '0.5']) == 0
    assert simulate(['--params', str(SDOF), '-o', str(d / 'two.mcap'), '--duration',
                     '2']) == 0
    return d


def _no_forced_dof(tmp_path):
    p = tmp_path / 'no_forced.yaml'
    p.write_text(SDOF.read_text().replace('forced: [x]', 'forced: []'))
    return p


@pytest.mark.parametrize('case,args,reason', [
    ('short', ['--params', str(SDOF)], 'fewer than one window of 1000'),
    ('nyquist', ['--params', str(SDOF), '--lowpass', '500'], 'Nyquist'),
    ('above_nyquist', ['--params', str(SDOF), '--lowpass', '600'], 'Nyquist'),
    ('no_forced', None, 'no forced DOF'),
])
def test_identify_exits_2_when_no_window_is_identified(bags, tmp_path, capsys, case, args,
                                                       reason):
    bag = bags / ('short.mcap' if case == 'short' else 'two.mcap')
    if args is None:
        args = ['--params', str(_no_forced_dof(tmp_path))]
    assert pwl_identify([str(bag)] + args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('pwl_identify: no window identified'), err
    assert reason in err[0]


def test_identify_still_exits_0_when_windows_are_identified(bags, capsys):
    assert pwl_identify([str(bags / 'two.mcap'), '--params', str(SDOF)]) == 0
    assert capsys.readouterr().err == ''


def test_bag_info_on_a_bag_cut_inside_its_summary_says_truncated(bags, tmp_path, capsys):
    from pwl_identifier.io.bag.mcap_io import McapFile
    src = bags / 'two.mcap'
    with McapFile(src) as f:
        summary_start, size = f.contents.data_end, f.size
    data = src.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:(summary_start + size) // 2])     # inside the summary section
    assert pwl_bag(['info', str(cut)]) == 2
    err = capsys.readouterr().err
    assert 'truncated' in err and 'pwl_bag recover' in err
    # and what it can be recovered from is all there
    assert pwl_bag(['recover', str(cut), str(tmp_path / 'ok.mcap')]) == 0
    assert pwl_bag(['info', '--json', str(tmp_path / 'ok.mcap')]) == 0


@pytest.mark.parametrize('tool', [
    ['-m', 'pwl_identifier.cli.bag', 'info', '{fifo}'],
    ['-m', 'pwl_identifier.cli.bag', 'recover', '{fifo}', '{tmp}/out.mcap'],
    ['-m', 'pwl_identifier.cli.bag', 'play', '{fifo}'],
    ['-m', 'pwl_identifier.cli.identify', '{fifo}', '--params', str(SDOF)],
    ['-m', 'pwl_identifier.cli.identify', '{bag}', '--params', '{fifo}'],
    ['-m', 'pwl_sim.cli', '--params', str(SDOF), '-o', '{fifo}', '--duration', '0.1'],
])
def test_fifo_as_bag_path_is_refused_not_blocking(bags, tmp_path, tool):
    fifo = tmp_path / 'pipe.mcap'
    os.mkfifo(fifo)
    args = [a.format(fifo=fifo, tmp=tmp_path, bag=bags / 'two.mcap') for a in tool]
    try:
        r = subprocess.run([sys.executable] + args, capture_output=True, text=True,
                           timeout=60, cwd=ROOT, stdin=subprocess.DEVNULL,
                           env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    except subprocess.TimeoutExpired:
        pytest.fail(f'{args} blocked on a FIFO')
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and ('not a regular file' in lines[0] or 'FIFO' in lines[0]), lines


@pytest.mark.ros
@pytest.mark.parametrize('tool', [
    ['-m', 'pwl_identifier.cli.demo'],
    ['-m', 'pwl_identifier.cli.bag', 'record', '{tmp}/r.mcap'],
    ['-m', 'pwl_identifier.cli.bag', 'play', '{bag}'],
])
def test_malformed_ros_args_is_bad_input_exit_2(bags, tmp_path, tool):
    args = [a.format(tmp=tmp_path, bag=bags / 'two.mcap') for a in tool]
    r = subprocess.run([sys.executable] + args + ['--ros-args', '-r', 'foo'],
                       capture_output=True, text=True, timeout=120, cwd=ROOT,
                       stdin=subprocess.DEVNULL,
                       env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    assert r.returncode == 2, r.stderr
    assert 'Traceback' not in r.stderr and 'internal error' not in r.stderr, r.stderr
    ours = [x for x in r.stderr.splitlines() if not x.startswith('[ERROR]')]   # rcl's own log
    assert len(ours) == 1 and "'-r foo'" in ours[0], r.stderr
