"""rosbag2 directory bags (``metadata.yaml`` + ``NAME_0.mcap`` ...), split files included.

A directory made of a committed bag split into 3 files reads as the single file (the same
samples, bit for bit, the same messages in the same order) and ``pwl_identify`` gives the same
numbers; its ``metadata.yaml`` passes rosbag2 0.26's version 9 schema (:mod:`rosbag2_schema`).
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pwl_identifier.io.bag import (SAMPLE_QOS, SAMPLE_TOPICS, TRAJECTORY_TYPE, BagDirectoryWriter,
                                   BagError, iter_messages, open_bag, read_samples)
from pwl_identifier.io.bag.info import bag_info
from rosbag2_schema import check_metadata_file
from test_bag_rosbag2 import record_problems

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'bags' / 'sdof_paper.mcap'
CFG = ROOT / 'config' / 'sdof_paper.yaml'


def split_copy(src, out, parts=3):
    """Copy every message of ``src`` into a directory bag of ``parts`` files (by duration)."""
    msgs = list(iter_messages(src))
    with open_bag(src) as r:
        chans = {ch.topic: (r.type_of(cid), ch.metadata.get('offered_qos_profiles', ''))
                 for cid, ch in r.channels.items()}
    span = msgs[-1][2] - msgs[0][2]
    with BagDirectoryWriter(out, max_bag_duration=span / parts * 1e-9 * 1.0001) as w:
        for topic, (type_name, qos) in chans.items():
            w.add_channel(topic, type_name, qos)
        for topic, _type, t, data in msgs:
            w.write(topic, data, t)
    return w


def identify(bag):
    out = subprocess.run([sys.executable, '-m', 'pwl_identifier.cli.identify', str(bag),
                          '--params', str(CFG), '--json', '--window', '1000', '--hop', '1000'],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    doc.pop('bag')
    return doc


@pytest.fixture(scope='module')
def split_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp('dir') / 'sdof_split'
    w = split_copy(SDOF, out)
    assert len(w.files) == 3
    return out


def test_split_directory_reads_as_the_single_file(split_bag):
    assert sorted(os.listdir(split_bag)) == [
        'metadata.yaml', 'sdof_split_0.mcap', 'sdof_split_1.mcap', 'sdof_split_2.mcap']
    assert check_metadata_file(split_bag / 'metadata.yaml') == []
    for f in sorted(split_bag.glob('*.mcap')):
        assert record_problems(f) == []
    meta = yaml.safe_load((split_bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert all(f['message_count'] > 0 for f in meta['files'])
    one, three = read_samples(SDOF), read_samples(split_bag)
    assert one.truth == three.truth and one.truth
    for t in SAMPLE_TOPICS:
        assert one[t].names == three[t].names and one[t].message_count == three[t].message_count
        assert np.array_equal(one[t].times_ns, three[t].times_ns)
        assert np.array_equal(one[t].values, three[t].values, equal_nan=True)
    assert list(iter_messages(SDOF)) == list(iter_messages(split_bag))
    info = bag_info(split_bag)
    assert len(info['files']) == 3 and info['message_count'] == bag_info(SDOF)['message_count']
    assert info['start_ns'] == bag_info(SDOF)['start_ns']


def test_split_directory_identifies_with_the_same_numbers(split_bag):
    single, split = identify(SDOF), identify(split_bag)
    assert len(single['windows']) >= 3
    assert split == single


def test_files_in_split_order_without_metadata_yaml(tmp_path):
    out = tmp_path / 'run'
    with BagDirectoryWriter(out, max_bag_duration=0.0095) as w:
        w.add_channel('/velocity', TRAJECTORY_TYPE, SAMPLE_QOS)
        from pwl_identifier.io import cdr
        for j in range(120):
            data = cdr.encode_joint_trajectory(j * 1_000_000, ['x1'], np.zeros(1, np.int64),
                                               'velocities', np.full((1, 1), float(j)))
            w.write('/velocity', data, j * 1_000_000)
    assert len(w.files) == 12                       # run_0 ... run_11: numeric, not text order
    (out / 'metadata.yaml').unlink()
    s = read_samples(out, ['velocity'], truth=False)['velocity']
    assert s.values[:, 0].tolist() == [float(j) for j in range(120)]
    assert [m[2] for m in iter_messages(out)] == [j * 1_000_000 for j in range(120)]


def test_directory_errors(tmp_path):
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(BagError, match='without a rosbag2 bag'):
        read_samples(empty)
    d = tmp_path / 'd'
    split_copy(SDOF, d)
    (d / 'd_1.mcap').unlink()
    with pytest.raises(BagError, match='d_1.mcap listed in metadata.yaml is missing'):
        read_samples(d)
    (d / 'metadata.yaml').write_text(yaml.safe_dump(
        {'rosbag2_bagfile_information': {'storage_identifier': 'sqlite3',
                                         'relative_file_paths': ['d_0.db3']}}))
    with pytest.raises(BagError, match="storage 'sqlite3'"):
        read_samples(d)
    (d / 'metadata.yaml').write_text('rosbag2_bagfile_information: 3')
    with pytest.raises(BagError, match='not a rosbag2 metadata file'):
        read_samples(d)
    with pytest.raises(BagError, match='not an empty directory'):
        BagDirectoryWriter(d)


def test_cli_tools_take_a_directory(split_bag, capsys):
    from pwl_identifier.cli.bag import main
    assert main(['info', str(split_bag)]) == 0
    out = capsys.readouterr().out
    assert 'sdof_split_2.mcap' in out and '/velocity' in out


def test_an_unfinished_directory_is_not_read_short_and_recovers(tmp_path):
    from pwl_identifier.io.bag.recover import recover
    d = tmp_path / 'run'
    w = split_copy(SDOF, d)
    # as if killed while writing the last file: metadata.yaml lists only the first two
    meta = yaml.safe_load((d / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    info['relative_file_paths'] = info['relative_file_paths'][:2]
    info['files'] = info['files'][:2]
    (d / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    last = Path(w.files[-1])
    raw = last.read_bytes()
    last.write_bytes(raw[:len(raw) // 2])
    with pytest.raises(BagError, match='truncated'):           # never silently short
        read_samples(d)
    rep = recover(d, tmp_path / 'fixed')
    assert not rep.was_complete
    out = tmp_path / 'fixed'
    assert sorted(p.name for p in out.glob('*.mcap')) == [f'fixed_{i}.mcap' for i in range(3)]
    assert check_metadata_file(out / 'metadata.yaml') == []
    got = list(iter_messages(out))
    full = list(iter_messages(SDOF))
    assert len(got) > 2 * len(full) // 3 and got == full[:len(got)]
    assert rep.message_count == len(got)
