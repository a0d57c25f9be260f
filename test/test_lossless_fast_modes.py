"""The lossless fast modes are lossless (issue 14, item 3): ``pwl_sim_node -p realtime:=false``
and ``pwl_bag play --fast`` into a deliberately slowed, shallow identifier lose nothing of
60 000 samples, because they pace themselves by the identifier's ``input_progress``
(:mod:`pwl_identifier.stream.flow`), not by DDS acknowledgements (which a keep-last reader gives on
entering its history: before, 2380-3032 of 6000 messages got through)."""
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ros_helpers import PYTHON, RosProcesses, TestNode, free_domain_id, node_command

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'config' / 'sdof_paper.yaml'
SLOW = str(ROOT / 'test' / 'slow_identifier.py')
N_SAMPLES, SPM = 60_000, 100          # 60 s at 1 kHz: 600 messages per topic
DELAY_S = 0.004                       # per callback: the identifier takes ~60 messages/s/topic
CHANNELS = ('acceleration', 'velocity', 'displacement', 'force')


def slow_identifier():
    # a shallow reader (20 messages per topic): without flow control it overflows at once
    return [PYTHON, SLOW, str(DELAY_S)] + node_command(
        'x', params=SDOF, qos_depth=20, order_check=False)[3:]


def taken(output):
    m = re.findall(r'^taken (\{.*\})$', output, re.M)
    assert m, output[-3000:]
    return json.loads(m[-1])


def run_into_slow_identifier(writer_cmd, writer_timeout):
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        from sensor_msgs.msg import JointState
        progress = tn.subscribe(JointState, '/input_progress')
        procs.start('ident', slow_identifier())
        assert tn.wait_for(lambda: len(progress) > 0, 30), procs.output('ident')
        procs.start('writer', writer_cmd)
        code = procs.wait('writer', writer_timeout)
        out = procs.output('writer')
        assert code == 0, out[-3000:]
        procs.stop('ident')
        return out, taken(procs.output('ident'))


def test_fast_simulator_loses_nothing_into_a_slow_identifier():
    out, got = run_into_slow_identifier(
        node_command('pwl_sim.sim_node', params=SDOF, realtime=False, duration=60.0,
                     samples_per_message=SPM), 240)
    assert got == {c: N_SAMPLES for c in CHANNELS}, out[-2000:]
    assert 'paced by the progress of 1 reader(s)' in out
    assert 'not delivered' not in out


def test_fast_bag_play_loses_nothing_into_a_slow_identifier(tmp_path):
    bag = tmp_path / 'sdof60.mcap'
    subprocess.run([sys.executable, '-m', 'pwl_sim.cli', '--params', str(SDOF), '--duration',
                    '60', '--samples-per-message', str(SPM), '-o', str(bag)],
                   check=True, capture_output=True, timeout=120)
    out, got = run_into_slow_identifier(
        [PYTHON, '-m', 'pwl_identifier.cli.bag', 'play', str(bag), '--fast', '--max-rate',
         '20000'], 240)
    assert got == {c: N_SAMPLES for c in CHANNELS}, out[-2000:]
    assert 'paced by the progress of 1 reader(s)' in out
    assert 'not delivered' not in out


def test_what_a_reader_that_left_did_not_take_is_counted():
    """The identifier stops mid-run: the simulator says how many messages it had in flight
    that were never taken ("not delivered"), and carries on (paced by acknowledgements)."""
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        from sensor_msgs.msg import JointState
        progress = tn.subscribe(JointState, '/input_progress')
        procs.start('ident', slow_identifier())
        assert tn.wait_for(lambda: len(progress) > 0, 30), procs.output('ident')
        procs.start('writer', node_command('pwl_sim.sim_node', params=SDOF, realtime=False,
                                           duration=60.0, samples_per_message=SPM))
        assert tn.wait_for(lambda: any(len(m.position) and min(m.position) >= 50
                                       for m in list(progress)), 60), procs.output('writer')
        procs.stop('ident')
        assert procs.wait('writer', 120) == 0, procs.output('writer')[-3000:]
        out = procs.output('writer')
    lost = re.search(r'published 600 messages \(60000 samples, 60 s\), (\d+) not delivered', out)
    assert lost and 0 < int(lost.group(1)) <= 10, out[-2000:]
