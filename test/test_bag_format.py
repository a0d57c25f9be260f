"""Bags written by BagWriter, read back by an independent reader (mcap + mcap_ros2).

Checks the rosbag2 (Jazzy) MCAP layout: profile, schemas (name, encoding, full definition in
rosbag2's layout), message encoding, chunk indexes, Statistics, offered_qos_profiles, the
``rosbag2`` metadata record, and that every sample decodes to what was written.
"""
import re

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from pwl_identifier.io import cdr
from pwl_identifier.io.bag import (DIAGNOSTIC_ARRAY_TYPE, JOINT_STATE_TYPE, SAMPLE_QOS,
                                   SAMPLE_TOPICS, TRAJECTORY_TYPE, TRUTH_QOS, BagError, BagWriter,
                                   QosProfile, message_definition, read_samples)
from pwl_identifier.io.bag.format import parse_offered_qos

NS = 1_000_000_000


def write_bag(path, n=200, spm=10, dofs=('x1', 'x2', 'x3'), forced=('x3',), seed=0,
              chunk_size=4096, compression='zstd', truth=True):
    """Simulated-looking bag: returns what was written per topic (times, values)."""
    rng = np.random.default_rng(seed)
    t = 1_000 + np.arange(n, dtype=np.int64) * 1_000_000
    data = {'acceleration': rng.standard_normal((n, len(dofs))),
            'velocity': rng.standard_normal((n, len(dofs))),
            'displacement': rng.standard_normal((n, len(dofs))),
            'force': rng.standard_normal((n, len(forced)))}
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as w:
        for topic in SAMPLE_TOPICS:
            w.add_channel('/' + topic, TRAJECTORY_TYPE, SAMPLE_QOS)
        if truth:
            w.add_channel('/pwl_sim_node/truth', JOINT_STATE_TYPE, TRUTH_QOS)
            w.write('/pwl_sim_node/truth',
                    cdr.encode_joint_state(0, ['x1.m', 'f.k1'], [50.0, 5000.0]), 0)
        for s in range(0, n, spm):
            e = min(n, s + spm)
            for topic in SAMPLE_TOPICS:
                names = list(forced if topic == 'force' else dofs)
                w.write('/' + topic,
                        cdr.encode_joint_trajectory(int(t[s]), names, t[s:e] - t[s],
                                                    cdr.TOPIC_FIELD[topic], data[topic][s:e]),
                        int(t[s]))
    return t, data


def test_independent_reader_sees_every_sample(tmp_path):
    path = tmp_path / 'b.mcap'
    t, data = write_bag(path, n=305, spm=10)   # last message of each topic has 5 samples
    got = {k: ([], []) for k in SAMPLE_TOPICS}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            if schema.name != TRAJECTORY_TYPE:
                continue
            topic = channel.topic.lstrip('/')
            fld = cdr.TOPIC_FIELD[topic]
            stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
            assert message.log_time == stamp
            for p in msg.points:
                got[topic][0].append(stamp + p.time_from_start.sec * NS
                                     + p.time_from_start.nanosec)
                got[topic][1].append(list(getattr(p, fld)))
                for other in cdr.FIELDS:
                    if other != fld:
                        assert len(getattr(p, other)) == 0
    for topic in SAMPLE_TOPICS:
        assert np.array_equal(got[topic][0], t), topic
        assert np.array_equal(np.array(got[topic][1]), data[topic]), topic


def test_rosbag2_layout(tmp_path):
    path = tmp_path / 'b.mcap'
    write_bag(path, n=100)
    with open(path, 'rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
    assert header.profile == 'ros2'
    names = sorted(s.name for s in summary.schemas.values())
    assert names == sorted([TRAJECTORY_TYPE, JOINT_STATE_TYPE])      # one schema per type
    for s in summary.schemas.values():
        assert s.encoding == 'ros2msg'
        assert s.data.decode() == message_definition(s.name)
    stats = summary.statistics
    assert stats is not None and stats.message_count == 4 * 10 + 1
    assert stats.channel_count == 5 and stats.schema_count == 2
    assert stats.message_start_time == 0 and stats.message_end_time == 1_000 + 90_000_000
    assert sum(stats.channel_message_counts.values()) == stats.message_count
    assert len(summary.chunk_indexes) > 1                            # chunked (4 KiB chunks)
    assert all(ci.compression == 'zstd' and ci.message_index_length > 0
               for ci in summary.chunk_indexes)
    for ch in summary.channels.values():
        assert ch.message_encoding == 'cdr'
        qos = yaml.safe_load(ch.metadata['offered_qos_profiles'])
        assert isinstance(qos, list) and len(qos) == 1
        assert set(qos[0]) == {'history', 'depth', 'reliability', 'durability', 'deadline',
                               'lifespan', 'liveliness', 'liveliness_lease_duration',
                               'avoid_ros_namespace_conventions'}
        assert qos[0]['reliability'] == 'reliable'
        assert qos[0]['durability'] == ('transient_local' if ch.topic.endswith('truth')
                                        else 'volatile')
        assert qos[0]['deadline'] == {'sec': 0, 'nsec': 0}
        assert re.fullmatch(r'RIHS01_[0-9a-f]{64}', ch.metadata['topic_type_hash'])
    # the rosbag2 metadata record: the last one describes the finished bag (version 9)
    rb = [m for m in metadata if m.name == 'rosbag2']
    assert rb and all('serialized_metadata' in m.metadata for m in rb)
    meta = yaml.safe_load(rb[-1].metadata['serialized_metadata'])
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == 41 and meta['ros_distro'] == 'jazzy'
    assert meta['relative_file_paths'] == ['b.mcap']
    assert {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']} == {
        '/acceleration': 10, '/velocity': 10, '/displacement': 10, '/force': 10,
        '/pwl_sim_node/truth': 1}
    for key in ('duration', 'starting_time', 'compression_format', 'compression_mode', 'files',
                'custom_data'):
        assert key in meta


def test_message_definition_layout():
    text = message_definition(TRAJECTORY_TYPE)
    sep = '\n' + '=' * 80 + '\n'
    blocks = text.split(sep)
    heads = [b.split('\n', 1)[0] for b in blocks[1:]]
    # dependencies depth first, each once, named as the .msg files spell them
    assert heads == ['MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time',
                     'MSG: trajectory_msgs/JointTrajectoryPoint',
                     'MSG: builtin_interfaces/Duration']
    assert 'JointTrajectoryPoint[] points' in blocks[0]
    diag = message_definition(DIAGNOSTIC_ARRAY_TYPE)
    assert 'MSG: diagnostic_msgs/DiagnosticStatus' in diag
    assert 'MSG: diagnostic_msgs/KeyValue' in diag
    with pytest.raises(BagError, match='not installed|no .msg definition'):
        message_definition('no_such_pkg/msg/Nothing')


def test_qos_yaml_round_trip_and_old_integers():
    q = QosProfile(reliability='best_effort', durability='transient_local', depth=7,
                   deadline_ns=1_500_000_000, lifespan_ns=None)
    from pwl_identifier.io.bag.format import offered_qos_yaml
    assert parse_offered_qos(offered_qos_yaml([q, SAMPLE_QOS])) == [q, SAMPLE_QOS]
    old = ('- history: 1\n  depth: 5\n  reliability: 1\n  durability: 2\n'
           '  deadline: {sec: 2147483647, nsec: 4294967295}\n'
           '  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n'
           '  liveliness_lease_duration: {sec: 0, nsec: 0}\n'
           '  avoid_ros_namespace_conventions: false\n')
    (p,) = parse_offered_qos(old)
    assert (p.history, p.reliability, p.durability, p.liveliness) == \
        ('keep_last', 'reliable', 'volatile', 'automatic')
    assert p.deadline_ns is None
    with pytest.raises(BagError, match='reliability'):
        QosProfile(reliability='sometimes')


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 120), spm=st.integers(1, 17), ndof=st.integers(1, 4),
       chunk=st.sampled_from([1024, 3000, 1 << 20]),
       compression=st.sampled_from(['zstd', 'lz4', 'none']), seed=st.integers(0, 10**6))
def test_read_samples_round_trip(tmp_path_factory, n, spm, ndof, chunk, compression, seed):
    path = tmp_path_factory.mktemp('rt') / 'b.mcap'
    dofs = tuple(f'd{i}' for i in range(ndof))
    t, data = write_bag(path, n=n, spm=spm, dofs=dofs, forced=dofs[-1:], seed=seed,
                        chunk_size=chunk, compression=compression)
    s = read_samples(path)
    assert s.truth == {'x1.m': 50.0, 'f.k1': 5000.0}
    for topic in SAMPLE_TOPICS:
        ts = s[topic]
        assert ts.topic == '/' + topic
        assert ts.names == list(dofs[-1:] if topic == 'force' else dofs)
        assert ts.times_ns.dtype == np.int64 and np.array_equal(ts.times_ns, t)
        assert np.array_equal(ts.values, data[topic])
        assert ts.message_count == -(-n // spm)


def test_writer_errors(tmp_path):
    with pytest.raises(BagError, match='compression'):
        BagWriter(tmp_path / 'x.mcap', compression='gzip')
    with pytest.raises(BagError, match='cannot create'):
        BagWriter(tmp_path / 'no' / 'such' / 'dir.mcap')
    with BagWriter(tmp_path / 'y.mcap') as w:
        w.add_channel('/a', TRAJECTORY_TYPE)
        assert w.add_channel('/a', TRAJECTORY_TYPE) == w.add_channel('/a', TRAJECTORY_TYPE)
        with pytest.raises(BagError, match='already added'):
            w.add_channel('/a', JOINT_STATE_TYPE)
        with pytest.raises(BagError, match='not added'):
            w.write('/b', b'', 0)
        with pytest.raises(BagError, match='negative'):
            w.write('/a', b'', -1)
        with pytest.raises(BagError, match='pkg/msg/Type'):
            w.add_channel('/c', 'JointState')
    with pytest.raises(BagError, match='closed'):
        w.write('/a', b'', 0)
