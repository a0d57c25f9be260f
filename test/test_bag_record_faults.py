"""``pwl_bag record`` under faults (issue 10 T1, T2): a wrong-typed publisher on a sample topic,
signals during start-up, SIGTERM under load."""
import os
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from pwl_identifier.io import cdr
from pwl_identifier.io.bag import SAMPLE_TOPICS
from pwl_identifier.io.bag.info import bag_info
from ros_helpers import PYTHON, ROOT, RosProcesses, TestNode, free_domain_id, ros_env

pytestmark = pytest.mark.ros

PWL_BAG = [PYTHON, '-m', 'pwl_identifier.cli.bag']


def _channels(path):
    """``{topic: (type, count)}`` of a finished bag, by an independent reader (mcap)."""
    with open(path, 'rb') as f:
        s = make_reader(f).get_summary()
    return {ch.topic: (s.schemas[ch.schema_id].name,
                       s.statistics.channel_message_counts.get(cid, 0))
            for cid, ch in s.channels.items()}


def test_record_type_mismatch_records_the_expected_type_and_says_so(tmp_path):
    """T1: a std_msgs/String publisher on /acceleration, there first, is not what is recorded:
    the JointTrajectory publisher that comes later is, and the mismatch is reported."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory

    out = tmp_path / 'mismatch.mcap'
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    # two participants: one DDS participant refuses two types on one topic
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn, \
            TestNode(dom, 'pwl_test_wrong') as tw:
        wrong = tw.node.create_publisher(String, '/acceleration', qos)
        proc = procs.start('rec', PWL_BAG + ['record', str(out), 'acceleration'])
        assert TestNode.wait_for(lambda: 'type mismatch on /acceleration' in
                                 procs.output('rec'), 30), procs.output('rec')
        right = tn.node.create_publisher(JointTrajectory, '/acceleration', qos)
        assert TestNode.wait_for(lambda: right.get_subscription_count() > 0, 30), \
            procs.output('rec')
        for j in range(20):
            wrong.publish(String(data=f'not a sample {j}'))
            right.publish(cdr.encode_joint_trajectory(j * 1_000_000, ['x'], [0], 'accelerations',
                                                      [[float(j)]]))
        assert right.wait_for_all_acked()
        time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGINT)
        assert procs.wait('rec', 15) == 0, procs.output('rec')
        log = procs.output('rec')
    assert _channels(out) == {'/acceleration': ('trajectory_msgs/msg/JointTrajectory', 20)}
    assert 'published as std_msgs/msg/String' in log
    assert 'not recorded (type mismatch): /acceleration [std_msgs/msg/String]' in log


def _stop_early(out, delay):
    """Start ``pwl_bag record``, SIGINT it ``delay`` s later; (return code, output)."""
    with free_domain_id() as dom:
        p = subprocess.Popen(PWL_BAG + ['record', str(out)], cwd=ROOT, env=ros_env(dom),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)
        time.sleep(delay)
        os.killpg(p.pid, signal.SIGINT)
        try:
            text = p.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            text = p.communicate()[0] + '\n[did not exit within 30 s of SIGINT]'
        return p.returncode, text


@pytest.mark.parametrize('delay', [0.3, 0.45, 0.6, 0.8, 1.1])
def test_record_sigint_during_startup_is_a_clean_exit(tmp_path, delay):
    """T2: SIGINT while the recorder is still importing / initialising / creating its node:
    exit 0, no traceback, and any file it created is a finished bag."""
    out = tmp_path / 'early.mcap'
    code, text = _stop_early(out, delay)
    assert code == 0 and 'Traceback' not in text and 'Error' not in text, text
    if out.exists():
        assert bag_info(out)['message_count'] == 0
        assert 'wrote 0 messages' in text and 'left in the backlog 0' in text


_LOAD = r'''
import sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory
from pwl_identifier.io import cdr
rclpy.init()
node = rclpy.create_node('load_pub')
qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
topics = sys.argv[1].split(',')
pubs = [node.create_publisher(JointTrajectory, t, qos) for t in topics]
while not all(p.get_subscription_count() for p in pubs):
    time.sleep(0.02)
print('matched', flush=True)
n, rate, t0 = 0, float(sys.argv[2]), time.monotonic()
while True:
    for p, t in zip(pubs, topics):
        p.publish(cdr.encode_joint_trajectory(n, ['x'], [0], cdr.TOPIC_FIELD[t], [[1.0]]))
    n += 1
    ahead = n * len(pubs) / rate - (time.monotonic() - t0)
    if ahead > 0:
        time.sleep(ahead)
    if n % 2000 == 0:
        print('sent', n * len(pubs), flush=True)
'''


def test_record_sigterm_under_load_finishes_the_bag_and_reports_loss(tmp_path):
    """T2: SIGTERM while ~8000 msg/s arrive: exit 0, no RCLError, a finished bag holding what
    the final line says it wrote, and that line says how many were lost / left queued."""
    out = tmp_path / 'load.mcap'
    with free_domain_id() as dom, RosProcesses(dom) as procs:
        rec = procs.start('rec', PWL_BAG + ['record', str(out)] + list(SAMPLE_TOPICS))
        procs.start('pub', [PYTHON, '-c', _LOAD, ','.join(SAMPLE_TOPICS), '8000'])
        assert TestNode.wait_for(lambda: 'matched' in procs.output('pub'), 60), \
            procs.output('pub') + procs.output('rec')
        assert TestNode.wait_for(lambda: 'sent 16000' in procs.output('pub'), 60), \
            procs.output('pub')
        os.killpg(rec.pid, signal.SIGTERM)
        code = procs.wait('rec', 30)
        log = procs.output('rec')
    assert code == 0, log
    assert 'Traceback' not in log and 'RCLError' not in log and 'internal error' not in log, log
    line = [x for x in log.splitlines() if 'wrote ' in x][-1]
    written = int(line.split('wrote ')[1].split()[0])
    assert bag_info(out)['message_count'] == written > 8000
    assert '; lost ' in line and 'left in the backlog ' in line, line
    lost = int(line.split('; lost ')[1].split(',')[0])
    gaps = 0
    with open(out, 'rb') as f:
        seqs = {}
        for _s, ch, m in make_reader(f).iter_messages():
            stamp = cdr.decode_joint_trajectory(m.data).stamp_ns
            seqs.setdefault(ch.topic, []).append(stamp)
    for topic, s in seqs.items():
        gaps += (s[-1] - s[0] + 1) - len(s)
    # nothing lost silently: what is missing from each topic's sequence is what it reports
    assert gaps == lost, (gaps, line)


def test_record_stop_request_installs_before_the_slow_imports():
    """T2: ``pwl_bag record`` turns SIGINT/SIGTERM into a stop request before it imports rclpy
    (the start-up window in which a signal used to raise KeyboardInterrupt)."""
    code = ('import sys, signal\n'
            'from pwl_identifier.cli import bag as cli\n'
            'assert "rclpy" not in sys.modules and "numpy" not in sys.modules, '
            'sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "numpy"))\n'
            'from pwl_identifier.ros.stop import StopRequest\n'
            'with StopRequest() as s:\n'
            '    signal.raise_signal(signal.SIGINT)\n'
            '    signal.raise_signal(signal.SIGTERM)\n'
            '    assert s and s.signal == signal.SIGTERM\n'
            'print("ok")\n')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60,
                       cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == 'ok', r.stderr


def test_record_counts_publication_sequence_gaps_as_lost():
    """T2: a jump in the publication sequence numbers of a topic's only publisher is counted
    as lost and said in the final line (no ROS graph: the recorder's bookkeeping alone)."""
    from types import SimpleNamespace

    from pwl_identifier.ros.record import BagRecorderNode

    written = []
    fake = SimpleNamespace(
        get_clock=lambda: SimpleNamespace(now=lambda: SimpleNamespace(nanoseconds=5)),
        _writer=SimpleNamespace(write=lambda *a: written.append(a)),
        counts={'/force': 0, '/velocity': 0}, _since_flush=0, lost={}, _last_seq={},
        _single_publisher={'/force'}, backlog=0, mismatched={}, output='out.mcap')
    for seq in (1, 2, 3, 7, 8, 10):            # 4, 5, 6 and 9 never arrived
        info = {'source_timestamp': 3, 'publication_sequence_number': seq}
        BagRecorderNode._on_message(fake, '/force', b'x', info)
    for seq in (1, 5):                         # two publishers: no sequence to check
        BagRecorderNode._on_message(fake, '/velocity', b'x', {'publication_sequence_number': seq})
    assert fake.lost == {'/force': 4} and len(written) == 8
    fake._writer_closed = SimpleNamespace(message_count=8)
    line = BagRecorderNode.summary(fake)
    assert line.startswith('wrote 8 messages to out.mcap (/force: 6, /velocity: 2); lost 4, '
                           'left in the backlog 0 [/force: 4]'), line
