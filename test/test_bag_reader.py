"""The fast bag reader: irregular messages, other writers' files, and clear errors."""
import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from mcap.writer import IndexType, Writer
from rclpy.serialization import serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from pwl_identifier.io import cdr
from pwl_identifier.io.bag import (JOINT_STATE_TYPE, SAMPLE_QOS, TRAJECTORY_TYPE, BagError,
                                   BagReader, BagWriter, iter_messages, message_definition,
                                   read_samples, read_truth)
from pwl_identifier.io.bag.format import offered_qos_yaml
from test_bag_format import write_bag

NS = 1_000_000_000


def traj(stamp, names, rows, field='velocities', offsets=None):
    m = JointTrajectory()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, NS)
    m.joint_names = names
    for j, row in enumerate(rows):
        p = JointTrajectoryPoint()
        if row is not None:
            setattr(p, field, [float(x) for x in row])
        o = j * 1_000_000 if offsets is None else offsets[j]
        p.time_from_start = Duration(sec=o // NS, nanosec=o % NS)
        m.points.append(p)
    return serialize_message(m)


def test_irregular_messages_decode_like_the_general_decoder(tmp_path):
    """Ragged points, a missing field, varying point counts, rclpy's trailing bytes."""
    rng = np.random.default_rng(3)
    path = tmp_path / 'b.mcap'
    expect_t, expect_v = [], []
    with BagWriter(path, chunk_size=2000) as w:
        w.add_channel('/velocity', TRAJECTORY_TYPE)
        for j in range(60):
            k = int(rng.integers(1, 6))
            rows = [rng.standard_normal(2) for _ in range(k)]
            if j % 7 == 3:
                rows[0] = rows[0][:1]             # a ragged point -> NaN row
            if j % 11 == 5:
                rows[-1] = None                   # a point without the field -> NaN row
            stamp = j * 10_000_000
            buf = traj(stamp, ['a', 'b'], rows)
            w.write('/velocity', buf, stamp)
            for i, row in enumerate(rows):
                expect_t.append(stamp + i * 1_000_000)
                expect_v.append(row if row is not None and len(row) == 2 else [np.nan] * 2)
    s = read_samples(path, ['velocity'], truth=False)
    order = np.argsort(expect_t, kind='stable')
    assert np.array_equal(s['velocity'].times_ns, np.array(expect_t)[order])
    assert np.array_equal(s['velocity'].values, np.array(expect_v)[order], equal_nan=True)


def test_out_of_order_messages_are_sorted(tmp_path):
    path = tmp_path / 'b.mcap'
    with BagWriter(path) as w:
        w.add_channel('/force', TRAJECTORY_TYPE)
        for stamp in (30, 10, 20):
            w.write('/force', cdr.encode_joint_trajectory(stamp * NS, ['x1'], np.array([0]),
                                                          'effort', np.array([[stamp]])), 5)
    s = read_samples(path, ['force'], truth=False)
    assert s['force'].times_ns.tolist() == [10 * NS, 20 * NS, 30 * NS]
    assert s['force'].values[:, 0].tolist() == [10.0, 20.0, 30.0]


def plain_mcap(path, chunked, summary=True, profile='ros2'):
    """A bag written by mcap's own Writer (not ours), optionally unchunked / without summary."""
    with open(path, 'wb') as f:
        w = Writer(f, use_chunking=chunked, use_summary_offsets=summary,
                   use_statistics=summary, repeat_channels=summary, repeat_schemas=summary,
                   index_types=IndexType.ALL if summary else IndexType.NONE)
        w.start(profile=profile)
        sid = w.register_schema(TRAJECTORY_TYPE, 'ros2msg',
                                message_definition(TRAJECTORY_TYPE).encode())
        cid = w.register_channel('/rig/displacement', 'cdr', sid,
                                 {'offered_qos_profiles': offered_qos_yaml(SAMPLE_QOS)})
        for j in range(30):
            w.add_message(cid, j * 1000, cdr.encode_joint_trajectory(
                j * 1000, ['x1'], np.array([0]), 'positions', np.array([[j * 0.5]])), j * 1000)
        w.finish()


@pytest.mark.parametrize('chunked', [True, False])
def test_files_from_another_writer(tmp_path, chunked):
    path = tmp_path / 'p.mcap'
    plain_mcap(path, chunked)
    s = read_samples(path, ['displacement'], namespace='/rig', truth=False)
    assert s['displacement'].values[:, 0].tolist() == [j * 0.5 for j in range(30)]
    assert [m[2] for m in iter_messages(path)] == [j * 1000 for j in range(30)]


def test_topic_matching_and_namespaces(tmp_path):
    path = tmp_path / 'p.mcap'
    plain_mcap(path, True)
    assert read_samples(path, ['displacement'], truth=False)['displacement'].topic == \
        '/rig/displacement'
    with pytest.raises(BagError, match="no 'displacement' topic"):
        read_samples(path, ['displacement'], namespace='/other', truth=False)
    with pytest.raises(BagError, match="no 'acceleration' topic .*/rig/displacement"):
        read_samples(path, truth=False)
    s = read_samples(path, required=['displacement'], truth=False)
    assert list(s.topics) == ['displacement']


def test_error_messages(tmp_path):
    good = tmp_path / 'good.mcap'
    write_bag(good, n=400, chunk_size=1500)
    raw = good.read_bytes()
    with pytest.raises(BagError, match='no such file'):
        read_samples(tmp_path / 'missing.mcap')
    (tmp_path / 'text.mcap').write_text('not a bag at all')
    with pytest.raises(BagError, match='not an MCAP file'):
        read_samples(tmp_path / 'text.mcap')
    (tmp_path / 'empty.mcap').write_bytes(b'')
    with pytest.raises(BagError, match='not an MCAP file'):
        read_samples(tmp_path / 'empty.mcap')
    with BagReader(good) as r:
        data_end = r.contents.data_end          # where the summary section starts
    for cut in (9, 100, len(raw) // 2, data_end - 20):
        p = tmp_path / f'cut{cut}.mcap'
        p.write_bytes(raw[:cut])
        with pytest.raises(BagError, match=r'truncated .*pwl_bag recover|truncated \(no MCAP'):
            read_samples(p)
    # only the summary is cut (the data section ends with its DataEnd record): all there
    full = read_samples(good)
    for cut in (data_end + 10, len(raw) - 1):
        p = tmp_path / f'cut{cut}.mcap'
        p.write_bytes(raw[:cut])
        s = read_samples(p)
        for topic, ts in full.topics.items():
            assert np.array_equal(s[topic].values, ts.values)
    # a damaged chunk: a clear error, not a crash
    with BagReader(good) as r:
        ch = r.contents.chunks[1]
    bad = bytearray(raw)
    bad[ch.offset + 60:ch.offset + 70] = b'\xff' * 10
    (tmp_path / 'bad.mcap').write_bytes(bytes(bad))
    with pytest.raises(BagError, match='chunk at offset'):
        read_samples(tmp_path / 'bad.mcap')


def test_wrong_types_and_changing_names(tmp_path):
    path = tmp_path / 'w.mcap'
    with BagWriter(path) as w:
        w.add_channel('/velocity', JOINT_STATE_TYPE)
        w.write('/velocity', cdr.encode_joint_state(0, ['a'], [1.0]), 0)
    with pytest.raises(BagError, match='/velocity .* has type sensor_msgs/msg/JointState, '
                                       'expected trajectory_msgs/msg/JointTrajectory'):
        read_samples(path, ['velocity'])
    path = tmp_path / 'n.mcap'
    with BagWriter(path) as w:
        w.add_channel('/velocity', TRAJECTORY_TYPE)
        for j, names in enumerate((['a'], ['a'], ['b'])):
            w.write('/velocity', cdr.encode_joint_trajectory(j, names, np.array([0]),
                                                             'velocities', np.ones((1, 1))), j)
    with pytest.raises(BagError, match=r"joint_names on /velocity .* change from \['a'\] to "
                                       r"\['b'\]"):
        read_samples(path, ['velocity'])
    path = tmp_path / 'm.mcap'
    with BagWriter(path) as w:
        w.add_channel('/velocity', TRAJECTORY_TYPE)
        w.write('/velocity', b'\x00\x01\x00\x00\x01', 0)
    with pytest.raises(BagError, match='malformed'):
        read_samples(path, ['velocity'])
    with pytest.raises(BagError, match='not a sample topic'):
        read_samples(path, ['estimate'])


def test_truth_and_iter_messages(tmp_path):
    path = tmp_path / 'b.mcap'
    write_bag(path, n=50)
    assert read_truth(path) == {'x1.m': 50.0, 'f.k1': 5000.0}
    msgs = list(iter_messages(path))
    assert len(msgs) == 4 * 5 + 1
    assert [m[2] for m in msgs] == sorted(m[2] for m in msgs)
    topic, type_name, t, data = msgs[0]
    assert (topic, type_name, t) == ('/pwl_sim_node/truth', JOINT_STATE_TYPE, 0)
    assert cdr.decode_joint_state(data).names == ['x1.m', 'f.k1']
    only = list(iter_messages(path, ['force']))
    assert {m[0] for m in only} == {'/force'} and len(only) == 5
    write_bag(tmp_path / 'nt.mcap', n=20, truth=False)
    assert read_truth(tmp_path / 'nt.mcap') is None
