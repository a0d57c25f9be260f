"""Bags that rosbag2 Jazzy decodes: the ``rosbag2`` metadata record (and a directory's
``metadata.yaml``) checked field by field, types included, against rosbag2 0.26's version 9
schema (:mod:`rosbag2_schema`, written down from rosbag2's ``yaml.hpp``, ``qos.cpp``,
``metadata_io.cpp`` and the MCAP storage plugin), for every way this package writes a bag.

Where g++ and yaml-cpp are installed, ``rosbag2_decode.cpp`` (the same decoding with yaml-cpp,
the library rosbag2 uses) must accept the same records and reject the pre-v9 string form with
yaml-cpp's "bad conversion", as ``ros2 bag info`` did on the old bags.
"""
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from pwl_identifier.io.bag import SAMPLE_QOS, TRAJECTORY_TYPE, BagWriter
from pwl_sim.cli import main as simulate_main
from rosbag2_schema import check_bag_metadata, check_qos_sequence, check_serialized_metadata
from test_bag_format import write_bag

ROOT = Path(__file__).resolve().parent.parent
BAGS = sorted((ROOT / 'bags').glob('*.mcap'))


def record_problems(path) -> list:
    """Schema problems of the last ``rosbag2`` record and of every channel's QoS string."""
    with open(path, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
    if not records:
        return [f'{path}: no rosbag2 metadata record']
    out = check_serialized_metadata(records[-1].metadata['serialized_metadata'])
    for ch in summary.channels.values():
        out += check_qos_sequence(ch.metadata.get('offered_qos_profiles', ''),
                                  f'channel {ch.topic} offered_qos_profiles')
    return out


def last_record(path) -> dict:
    with open(path, 'rb') as f:
        rb = [m for m in make_reader(f).iter_metadata() if m.name == 'rosbag2']
    return yaml.safe_load(rb[-1].metadata['serialized_metadata'])


def test_bag_writer_record_is_v9(tmp_path):
    path = tmp_path / 'b.mcap'
    write_bag(path, n=100)
    assert record_problems(path) == []
    meta = last_record(path)
    for t in meta['topics_with_message_count']:
        qos = t['topic_metadata']['offered_qos_profiles']
        assert isinstance(qos, list) and qos[0]['reliability'] == 'reliable'   # not a str


def test_empty_bag_record_is_v9(tmp_path):
    path = tmp_path / 'e.mcap'
    with BagWriter(path) as w:
        w.add_channel('/velocity', TRAJECTORY_TYPE, SAMPLE_QOS)
    assert record_problems(path) == []
    assert last_record(path)['message_count'] == 0


def test_the_checker_rejects_the_pre_v9_string_and_wrong_types(tmp_path):
    path = tmp_path / 'b.mcap'
    write_bag(path, n=20)
    good = last_record(path)
    assert check_bag_metadata(good) == []
    bad = yaml.safe_load(yaml.safe_dump(good))
    tm = bad['topics_with_message_count'][0]['topic_metadata']
    tm['offered_qos_profiles'] = yaml.safe_dump(tm['offered_qos_profiles'])   # the old string
    assert any('is not a sequence' in p for p in check_bag_metadata(bad))
    for key, value, what in [('message_count', -1, 'uint64'), ('message_count', '41', 'uint64'),
                             ('version', True, 'int'), ('ros_distro', None, 'string'),
                             ('custom_data', [], 'map'), ('relative_file_paths', 'b', 'sequence')]:
        bad = yaml.safe_load(yaml.safe_dump(good))
        bad[key] = value
        assert any(what in p for p in check_bag_metadata(bad)), (key, value)
    bad = yaml.safe_load(yaml.safe_dump(good))
    q = bad['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles'][0]
    q['reliability'] = 1                                   # version 8's integer
    q['deadline'] = {'sec': 0}
    problems = check_bag_metadata(bad)
    assert any('reliability' in p for p in problems) and any("'nsec'" in p for p in problems)
    assert check_qos_sequence('reliability: reliable') != []              # not a list


def test_pwl_simulate_bag_is_v9(tmp_path):
    bag = tmp_path / 'sim.mcap'
    assert simulate_main(['--params', str(ROOT / 'config' / 'sdof_paper.yaml'), '-o', str(bag),
                          '--duration', '0.2']) == 0
    assert record_problems(bag) == []


@pytest.mark.parametrize('bag', BAGS, ids=[b.stem for b in BAGS])
def test_committed_bags_are_v9(bag):
    """The committed bags were made by scripts/make_bags.py (pwl_simulate, pwl_bag record)."""
    assert record_problems(bag) == []


# --------------------------------------------------------------------------------------------
# the same, decoded by yaml-cpp as rosbag2 does

@pytest.fixture(scope='module')
def rosbag2_decode(tmp_path_factory):
    gxx = shutil.which('g++') or shutil.which('c++')
    if gxx is None or not Path('/usr/include/yaml-cpp/yaml.h').exists():
        pytest.skip('needs g++ and yaml-cpp (Debian: libyaml-cpp-dev)')
    exe = tmp_path_factory.mktemp('decode') / 'rosbag2_decode'
    out = subprocess.run([gxx, '-std=c++17', '-O1', '-o', str(exe),
                          str(Path(__file__).parent / 'rosbag2_decode.cpp'), '-lyaml-cpp'],
                         capture_output=True, text=True, timeout=300)
    if out.returncode != 0:
        pytest.skip(f'cannot build rosbag2_decode: {out.stderr[-500:]}')

    def run(mode, text, tmp):
        f = tmp / f'{mode}.yaml'
        f.write_text(text)
        r = subprocess.run([str(exe), mode, str(f)], capture_output=True, text=True, timeout=30)
        return r.returncode, r.stdout.strip()
    return run


def serialized(path):
    with open(path, 'rb') as f:
        reader = make_reader(f)
        rb = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        qos = [c.metadata['offered_qos_profiles'] for c in reader.get_summary().channels.values()]
    return rb[-1].metadata['serialized_metadata'], qos


@pytest.mark.parametrize('bag', BAGS, ids=[b.stem for b in BAGS])
def test_yaml_cpp_decodes_the_committed_bags(rosbag2_decode, bag, tmp_path):
    text, qos = serialized(bag)
    code, out = rosbag2_decode('record', text, tmp_path)
    assert code == 0 and out.startswith('version 9'), out
    for q in qos:
        assert rosbag2_decode('qos', q, tmp_path)[0] == 0


def test_yaml_cpp_rejects_the_pre_v9_string_as_rosbag2_did(rosbag2_decode, tmp_path):
    write_bag(tmp_path / 'b.mcap', n=20)
    meta = yaml.safe_load(serialized(tmp_path / 'b.mcap')[0])
    for t in meta['topics_with_message_count']:
        tm = t['topic_metadata']
        tm['offered_qos_profiles'] = yaml.safe_dump(tm['offered_qos_profiles'])
    code, out = rosbag2_decode('record', yaml.safe_dump(meta, sort_keys=False), tmp_path)
    assert code == 1 and 'bad conversion' in out, out
    meta['version'] = 8                  # the string form is right for version 8
    code, out = rosbag2_decode('record', yaml.safe_dump(meta, sort_keys=False), tmp_path)
    assert code == 0, out


def test_yaml_cpp_decodes_a_split_directory_metadata_yaml(rosbag2_decode, tmp_path):
    from pwl_identifier.io.bag import BagDirectoryWriter, iter_messages
    src = tmp_path / 'b.mcap'
    write_bag(src, n=300)
    with BagDirectoryWriter(tmp_path / 'd', max_bag_duration=0.1) as w:
        for topic, ty, lt, d in iter_messages(src):
            w.add_channel(topic, ty)
            w.write(topic, d, lt)
    code, out = rosbag2_decode('file', (tmp_path / 'd' / 'metadata.yaml').read_text(), tmp_path)
    assert code == 0 and f'{len(w.files)} files' in out and len(w.files) == 3, out
