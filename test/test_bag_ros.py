"""``pwl_bag record`` / ``pwl_bag play`` on a real ROS graph (separate processes).

- Record the live topics (samples, truth latched, estimate, diagnostics), stop with SIGINT or
  SIGTERM, read the file with an independent reader (mcap + mcap_ros2): every sample equal, none
  lost, schema names and Statistics present, QoS recorded.
- Hard-kill (SIGKILL) the recorder mid-recording: ``pwl_bag recover`` salvages everything that
  was flushed, in order, byte for byte.
- Play a bag with ``--fast`` into subscribers: every message arrives, bytes equal, in order; with
  the recorded timing the playback takes at least the recorded duration.
"""
import os
import signal
import subprocess
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from pwl_identifier.io import cdr
from pwl_identifier.io.bag import SAMPLE_TOPICS, iter_messages, read_samples
from pwl_identifier.io.bag.recover import recover
from ros_helpers import PYTHON, RosProcesses, TestNode, free_domain_id
from rosbag2_schema import check_metadata_file
from test_bag_format import write_bag
from test_bag_rosbag2 import record_problems

pytestmark = pytest.mark.ros

NS = 1_000_000_000
PWL_BAG = [PYTHON, '-m', 'pwl_identifier.cli.bag']
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def sample_publishers(tn):
    from trajectory_msgs.msg import JointTrajectory
    return {t: tn.node.create_publisher(JointTrajectory, t, RELIABLE) for t in SAMPLE_TOPICS}


def sample_messages(n_msgs, spm=10, dofs=('x1', 'x2'), forced=('x2',), seed=0):
    rng = np.random.default_rng(seed)
    out = []   # (topic, bytes, times, values)
    for j in range(n_msgs):
        stamp = j * spm * 1_000_000
        off = np.arange(spm, dtype=np.int64) * 1_000_000
        for topic in SAMPLE_TOPICS:
            names = list(forced if topic == 'force' else dofs)
            vals = rng.standard_normal((spm, len(names)))
            out.append((topic, cdr.encode_joint_trajectory(stamp, names, off,
                                                           cdr.TOPIC_FIELD[topic], vals),
                        stamp + off, vals))
    return out


def wait_matched(pubs, timeout=30.0):
    assert TestNode.wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs),
                             timeout), 'the recorder did not subscribe'


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_record_live_graph_round_trip(tmp_path, sig):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import JointState

    out = tmp_path / 'rec.mcap'
    msgs = sample_messages(60)
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        pubs = sample_publishers(tn)
        truth = tn.node.create_publisher(JointState, '/pwl_sim_node/truth', LATCHED)
        truth.publish(cdr.encode_joint_state(0, ['x1.m', 'f.k1'], [50.0, 5000.0]))
        est = tn.node.create_publisher(JointState, '/pwl_identifier_node/estimate', RELIABLE)
        diag = tn.node.create_publisher(DiagnosticArray, '/diagnostics', RELIABLE)
        proc = procs.start('rec', PWL_BAG + ['record', str(out), '--flush-period', '0.5'])
        wait_matched(list(pubs.values()) + [est, diag])
        for topic, data, _t, _v in msgs:
            pubs[topic].publish(data)
        est.publish(cdr.encode_joint_state(123, ['x1.m'], [49.5], [0.1]))
        d = DiagnosticArray()
        d.status = [DiagnosticStatus(name='pwl', message='ok')]
        diag.publish(d)
        for p in list(pubs.values()) + [est, diag]:
            assert p.wait_for_all_acked()
        time.sleep(0.5)
        os.killpg(proc.pid, sig)
        assert procs.wait('rec', 15) == 0, procs.output('rec')
        assert f'wrote {len(msgs) + 3} messages' in procs.output('rec')

    # an independent reader: mcap + mcap_ros2
    got = {t: ([], []) for t in SAMPLE_TOPICS}
    others = {}
    with open(out, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for schema, channel, message, m in reader.iter_decoded_messages():
            topic = channel.topic.lstrip('/')
            if topic in got:
                fld = cdr.TOPIC_FIELD[topic]
                stamp = m.header.stamp.sec * NS + m.header.stamp.nanosec
                for p in m.points:
                    got[topic][0].append(stamp + p.time_from_start.nanosec)
                    got[topic][1].append(list(getattr(p, fld)))
            else:
                others.setdefault(channel.topic, []).append(m)
    for topic in SAMPLE_TOPICS:
        expect = [m for m in msgs if m[0] == topic]
        assert np.array_equal(got[topic][0], np.concatenate([m[2] for m in expect])), topic
        assert np.array_equal(np.array(got[topic][1]), np.concatenate([m[3] for m in expect]))
    assert list(others['/pwl_sim_node/truth'][0].name) == ['x1.m', 'f.k1']
    assert list(others['/pwl_identifier_node/estimate'][0].velocity) == [0.1]
    assert others['/diagnostics'][0].status[0].message == 'ok'
    assert {s.name for s in summary.schemas.values()} == {
        'trajectory_msgs/msg/JointTrajectory', 'sensor_msgs/msg/JointState',
        'diagnostic_msgs/msg/DiagnosticArray'}
    assert summary.statistics.message_count == len(msgs) + 3
    qos = {c.topic: c.metadata['offered_qos_profiles'] for c in summary.channels.values()}
    assert 'durability: transient_local' in qos['/pwl_sim_node/truth']
    assert 'durability: volatile' in qos['/velocity']
    assert record_problems(out) == []              # rosbag2 Jazzy's v9 metadata schema


def test_record_a_split_rosbag2_directory(tmp_path):
    out = tmp_path / 'run'
    msgs = sample_messages(30, dofs=('x1',), forced=('x1',))
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        pubs = sample_publishers(tn)
        proc = procs.start('rec', PWL_BAG + ['record', str(out), *SAMPLE_TOPICS,
                                             '--storage-layout', 'dir',
                                             '--max-bag-duration', '0.4',
                                             '--flush-period', '0.1'])
        wait_matched(list(pubs.values()))
        for j, (topic, data, _t, _v) in enumerate(msgs):
            pubs[topic].publish(data)
            if j % 4 == 3:
                time.sleep(0.03)         # ~1 s of recording: at least 2 files
        for p in pubs.values():
            assert p.wait_for_all_acked()
        time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGINT)
        assert procs.wait('rec', 15) == 0, procs.output('rec')
    files = sorted(p.name for p in out.glob('*.mcap'))
    assert len(files) >= 2 and files[0] == 'run_0.mcap', files
    assert check_metadata_file(out / 'metadata.yaml') == []
    for f in files:
        assert record_problems(out / f) == []
    s = read_samples(out, truth=False)
    for topic in SAMPLE_TOPICS:
        expect = [m for m in msgs if m[0] == topic]
        assert np.array_equal(s[topic].times_ns, np.concatenate([m[2] for m in expect]))
        assert np.array_equal(s[topic].values, np.concatenate([m[3] for m in expect]))


def test_hard_killed_recording_is_recovered(tmp_path):
    out = tmp_path / 'killed.mcap'
    msgs = sample_messages(80, seed=1)
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        pubs = sample_publishers(tn)
        proc = procs.start('rec', PWL_BAG + ['record', str(out), *SAMPLE_TOPICS,
                                             '--flush-period', '0.2', '--chunk-size', '4096'])
        wait_matched(pubs.values())
        half = len(msgs) // 2
        for topic, data, _t, _v in msgs[:half]:
            pubs[topic].publish(data)
        for p in pubs.values():
            assert p.wait_for_all_acked()
        time.sleep(1.0)                      # > flush period: all of these are on disk
        for topic, data, _t, _v in msgs[half:]:
            pubs[topic].publish(data)        # some of these may be lost with the kill
        os.killpg(proc.pid, signal.SIGKILL)
        assert procs.wait('rec', 10) == -signal.SIGKILL
    rep = recover(out, tmp_path / 'recovered.mcap')
    assert not rep.was_complete
    got = {t: [d for tp, _ty, _lt, d in iter_messages(tmp_path / 'recovered.mcap')
               if tp == '/' + t] for t in SAMPLE_TOPICS}
    for topic in SAMPLE_TOPICS:
        sent = [m[1] for m in msgs if m[0] == topic]
        assert got[topic] == sent[:len(got[topic])], topic     # a prefix, byte for byte
        assert len(got[topic]) >= half // len(SAMPLE_TOPICS), topic
    # and the CLI says the same in one line
    r = subprocess.run(PWL_BAG + ['recover', str(out), str(tmp_path / 'again.mcap')],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith(f'recovered {rep.message_count} messages')


def test_play_fast_delivers_every_message(tmp_path):
    from trajectory_msgs.msg import JointTrajectory

    bag = tmp_path / 'b.mcap'
    write_bag(bag, n=3000, spm=10)           # 300 messages per topic + the truth
    sent = {}
    for topic, _ty, _lt, data in iter_messages(bag):
        sent.setdefault(topic, []).append(data)
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        subs = {'/' + t: tn.subscribe(JointTrajectory, t, raw=True) for t in SAMPLE_TOPICS}
        procs.start('play', PWL_BAG + ['play', str(bag), '--fast', '--max-rate', '5000'])
        assert procs.wait('play', 60) == 0, procs.output('play')
        assert TestNode.wait_for(lambda: all(len(subs[t]) >= len(sent[t]) for t in subs), 10)
        time.sleep(0.2)
        for t in subs:
            with tn.lock:
                assert [bytes(m) for m in subs[t]] == sent[t], t
        assert 'published 1201 messages' in procs.output('play')


def test_play_keeps_the_recorded_timing(tmp_path):
    from trajectory_msgs.msg import JointTrajectory

    bag = tmp_path / 'b.mcap'
    write_bag(bag, n=1000, spm=10, truth=False)       # 0.99 s of recording
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        got = []

        def cb(msg, info):
            # the player's clock at publication (DDS source timestamp), not when this test's
            # executor got to the message: a late executor takes a backlog in a burst
            got.append(info['source_timestamp'] * 1e-9)
        tn.node.create_subscription(JointTrajectory, 'velocity', cb, RELIABLE, raw=True)
        procs.start('play', PWL_BAG + ['play', str(bag), '--rate', '2', '--topics', 'velocity',
                                       '--wait-for', 'velocity'])
        assert procs.wait('play', 30) == 0, procs.output('play')
        assert TestNode.wait_for(lambda: len(got) >= 100, 5), procs.output('play')
    # 100 messages spread over 0.99 s / rate 2: never faster than recorded (lower bound only)
    assert got[-1] - got[0] >= 0.99 / 2 * 0.9


def test_play_loop_until_stopped(tmp_path):
    from trajectory_msgs.msg import JointTrajectory

    bag = tmp_path / 'b.mcap'
    write_bag(bag, n=100, spm=10, truth=False)          # 10 messages per topic
    sent = [d for tp, _ty, _lt, d in iter_messages(bag) if tp == '/velocity']
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        got = tn.subscribe(JointTrajectory, 'velocity', raw=True)
        proc = procs.start('play', PWL_BAG + ['play', str(bag), '--fast', '--loop',
                                              '--wait-for', 'velocity'])
        assert TestNode.wait_for(lambda: len(got) >= 3 * len(sent), 30), procs.output('play')
        os.killpg(proc.pid, signal.SIGINT)
        assert procs.wait('play', 10) == 0, procs.output('play')
        with tn.lock:
            first = [bytes(m) for m in got[:3 * len(sent)]]
    assert first == sent * 3                              # the same bytes, loop after loop


def test_play_clock_publishes_the_bag_time(tmp_path):
    from rclpy.qos import qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    bag = tmp_path / 'b.mcap'
    write_bag(bag, n=1000, spm=10, truth=False)       # log times 0 .. 0.99 s
    times = [lt for _tp, _ty, lt, _d in iter_messages(bag)]
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        clock = tn.subscribe(Clock, '/clock', qos_profile_sensor_data)
        tn.subscribe(JointTrajectory, 'velocity', raw=True)
        procs.start('play', PWL_BAG + ['play', str(bag), '--clock', '100', '--wait-for',
                                       'velocity'])
        assert procs.wait('play', 30) == 0, procs.output('play')
        time.sleep(0.2)
        with tn.lock:
            got = [c.clock.sec * NS + c.clock.nanosec for c in clock]
    assert len(got) >= 40, got                       # ~1 s at 100 Hz (best effort: most)
    assert got == sorted(got)                        # playback time never goes back
    assert min(got) >= times[0] and max(got) <= times[-1]
    assert max(got) - min(got) >= 0.8 * (times[-1] - times[0])


def test_play_a_split_directory_bag(tmp_path):
    from trajectory_msgs.msg import JointTrajectory
    from pwl_identifier.io.bag import BagDirectoryWriter

    src = tmp_path / 'b.mcap'
    write_bag(src, n=600, spm=10, truth=False)
    sent = [(lt, d) for tp, _ty, lt, d in iter_messages(src) if tp == '/velocity']
    out = tmp_path / 'split'
    with BagDirectoryWriter(out, max_bag_duration=0.2) as w:
        for topic, ty, lt, d in iter_messages(src):
            w.add_channel(topic, ty)
            w.write(topic, d, lt)
    assert len(w.files) == 3
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        got = tn.subscribe(JointTrajectory, 'velocity', raw=True)
        procs.start('play', PWL_BAG + ['play', str(out), '--fast', '--topics', 'velocity'])
        assert procs.wait('play', 30) == 0, procs.output('play')
        assert TestNode.wait_for(lambda: len(got) >= len(sent), 10)
        with tn.lock:
            assert [bytes(m) for m in got] == [d for _lt, d in sent]


def test_play_clock_drives_an_identifier_on_sim_time():
    """pwl_bag play --clock into pwl_identifier_node with use_sim_time: its /diagnostics are
    stamped (and its timer runs) on the bag's time, 0..4 s, not the wall clock."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from ros_helpers import ROOT, node_command

    bag = ROOT / 'bags' / 'sdof_paper.mcap'
    end = max(lt for _tp, _ty, lt, _d in iter_messages(bag))
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        est = tn.subscribe(JointState, '/pwl_identifier_node/estimate', raw=True)
        procs.start('id', node_command('pwl_identifier.ros.identifier_node',
                                       params='config/sdof_paper.yaml', use_sim_time=True,
                                       diagnostics_period=0.25))
        assert tn.wait_matched('/pwl_identifier_node/estimate', 20), procs.output('id')
        procs.start('play', PWL_BAG + ['play', str(bag), '--clock', '200', '--rate', '4',
                                       '--wait-for', 'acceleration', 'velocity',
                                       'displacement', 'force'])
        assert procs.wait('play', 60) == 0, procs.output('play')
        assert TestNode.wait_for(lambda: len(est) >= 5, 10), procs.output('id')
        with tn.lock:
            stamps = [d.header.stamp.sec * NS + d.header.stamp.nanosec for d in diag
                      if any(s.name.startswith('pwl_identifier_node') for s in d.status)]
    assert len(stamps) >= 4, stamps                  # the 0.25 s timer ran on the bag's clock
    assert all(0 < s <= end for s in stamps), (stamps, end)
