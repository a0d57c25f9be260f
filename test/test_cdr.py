"""The numpy CDR codec against rclpy's own serialisation (rmw_fastrtps typesupport).

rclpy's ``serialize_message`` leaves alignment padding uninitialised and returns a buffer sized by
its size estimate (garbage after the message), so byte equality is checked on every byte that is
not alignment padding; the padding positions come from the small reference serialiser below,
written independently of the codec, and the codec's own bytes must equal the reference exactly
(zero padding, no trailing bytes).
"""
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pwl_identifier.io import cdr
from pwl_identifier.io.cdr import (FIELDS, CdrError, decode_joint_state, decode_joint_trajectory,
                                   encode_joint_state, encode_joint_trajectory)

rclpy_serialization = pytest.importorskip('rclpy.serialization')
from builtin_interfaces.msg import Duration  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

serialize_message = rclpy_serialization.serialize_message
deserialize_message = rclpy_serialization.deserialize_message

NS = 1_000_000_000
SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ---------------------------------------------------------------------------------------------
# an independent, element-by-element reference serialiser that records padding positions

class RefCdr:
    def __init__(self):
        self.b = bytearray(b'\x00\x01\x00\x00')
        self.pad = set()

    def align(self, n):
        while (len(self.b) - 4) % n:
            self.pad.add(len(self.b))
            self.b.append(0)

    def prim(self, fmt, v):
        self.align(struct.calcsize(fmt))
        self.b += struct.pack('<' + fmt, v)

    def string(self, s):
        e = s.encode('utf-8')
        self.prim('I', len(e) + 1)
        self.b += e + b'\x00'

    def f64s(self, a):
        self.prim('I', len(a))
        for x in a:
            self.prim('d', x)

    def time(self, t):
        self.prim('i', t.sec)
        self.prim('I', t.nanosec)

    def header(self, h):
        self.time(h.stamp)
        self.string(h.frame_id)


def ref_trajectory(msg):
    r = RefCdr()
    r.header(msg.header)
    r.prim('I', len(msg.joint_names))
    for s in msg.joint_names:
        r.string(s)
    r.prim('I', len(msg.points))
    for p in msg.points:
        for f in FIELDS:
            r.f64s(getattr(p, f))
        r.time(p.time_from_start)
    return bytes(r.b), r.pad


def ref_joint_state(msg):
    r = RefCdr()
    r.header(msg.header)
    r.prim('I', len(msg.name))
    for s in msg.name:
        r.string(s)
    for a in (msg.position, msg.velocity, msg.effort):
        r.f64s(a)
    return bytes(r.b), r.pad


def assert_matches_rclpy(ours, msg, ref):
    """``ours`` equals the reference exactly and rclpy's bytes on every non-padding byte."""
    ref_bytes, pad = ref(msg)
    assert ours == ref_bytes
    theirs = serialize_message(msg)
    assert len(theirs) >= len(ours)
    for i in range(len(ours)):
        if i not in pad:
            assert theirs[i] == ours[i], f'byte {i} differs from rclpy'
    # and rclpy reads our bytes back as the same message
    assert_msg_equal(deserialize_message(ours, type(msg)), msg)


def assert_msg_equal(a, b):
    assert type(a) is type(b)
    for name in a.get_fields_and_field_types():
        va, vb = getattr(a, name), getattr(b, name)
        if hasattr(va, 'get_fields_and_field_types'):
            assert_msg_equal(va, vb)
        elif isinstance(va, list) and va and hasattr(va[0], 'get_fields_and_field_types'):
            assert len(va) == len(vb)
            for x, y in zip(va, vb):
                assert_msg_equal(x, y)
        elif name in ('name', 'joint_names', 'frame_id', 'sec', 'nanosec'):
            assert va == vb, name
        else:
            assert np.array_equal(np.asarray(va, float), np.asarray(vb, float),
                                  equal_nan=True), name


def ns_time(t):
    return divmod(int(t), NS)


# ---------------------------------------------------------------------------------------------
# strategies

names_st = st.text(alphabet=st.characters(blacklist_characters='\x00',
                                          blacklist_categories=('Cs',)), max_size=8)
floats_st = st.floats(allow_nan=True, allow_infinity=True, width=64)
stamp_st = st.integers(-2**31 * NS, (2**31 - 1) * NS + NS - 1)
offset_st = st.integers(0, (2**31 - 1) * NS + NS - 1)


@st.composite
def one_field_messages(draw):
    n = draw(st.integers(0, 6))
    k = draw(st.integers(0, 50))
    names = draw(st.lists(names_st, min_size=n, max_size=n))
    field = draw(st.sampled_from(FIELDS))
    vals = np.array(draw(st.lists(floats_st, min_size=n * k, max_size=n * k)),
                    dtype=float).reshape(k, n)
    offsets = np.array(sorted(draw(st.lists(offset_st, min_size=k, max_size=k))), np.int64)
    return draw(stamp_st), names, offsets, field, vals, draw(names_st)


def trajectory_msg(stamp, names, offsets, field, vals, frame):
    m = JointTrajectory()
    m.header.stamp.sec, m.header.stamp.nanosec = ns_time(stamp)
    m.header.frame_id = frame
    m.joint_names = list(names)
    for o, row in zip(offsets, vals):
        p = JointTrajectoryPoint()
        setattr(p, field, [float(x) for x in row])
        s, ns = ns_time(o)
        p.time_from_start = Duration(sec=s, nanosec=ns)
        m.points.append(p)
    return m


# ---------------------------------------------------------------------------------------------
# JointTrajectory

@SETTINGS
@given(one_field_messages())
def test_encode_trajectory_matches_rclpy(case):
    stamp, names, offsets, field, vals, frame = case
    ours = encode_joint_trajectory(stamp, names, offsets, field, vals, frame)
    msg = trajectory_msg(*case)
    assert_matches_rclpy(ours, msg, ref_trajectory)


@SETTINGS
@given(one_field_messages())
def test_decode_inverts_encode_and_rclpy(case):
    stamp, names, offsets, field, vals, frame = case
    msg = trajectory_msg(*case)
    for buf in (encode_joint_trajectory(*case), serialize_message(msg)):
        d = decode_joint_trajectory(buf)
        assert d.stamp_ns == stamp and d.frame_id == frame and d.joint_names == names
        assert d.offsets_ns.dtype == np.int64 and np.array_equal(d.offsets_ns, offsets)
        assert np.array_equal(d.times_ns, stamp + offsets)
        k, n = vals.shape
        for f in FIELDS:
            a = getattr(d, f)
            assert a.shape == (k, n) and a.dtype == np.float64
            if f == field:
                assert np.array_equal(a, vals, equal_nan=True)
            else:
                assert np.isnan(a).all()
        expect_len = np.zeros((k, 4), np.int64)
        expect_len[:, FIELDS.index(field)] = n
        assert np.array_equal(d.lengths, expect_len)


@st.composite
def general_messages(draw):
    """Any JointTrajectory: several fields per point, regular or ragged lengths."""
    n = draw(st.integers(0, 6))
    k = draw(st.integers(0, 50))
    names = draw(st.lists(names_st, min_size=n, max_size=n))
    common = draw(st.tuples(*[st.integers(0, 7)] * 4))
    ragged = draw(st.booleans())
    m = JointTrajectory()
    m.header.stamp.sec, m.header.stamp.nanosec = ns_time(draw(stamp_st))
    m.header.frame_id = draw(names_st)
    m.joint_names = names
    for j in range(k):
        lens = common
        if ragged and draw(st.booleans()):
            lens = draw(st.tuples(*[st.integers(0, 7)] * 4))
        p = JointTrajectoryPoint()
        for f, L in zip(FIELDS, lens):
            setattr(p, f, draw(st.lists(floats_st, min_size=L, max_size=L)))
        s, ns = ns_time(draw(offset_st))
        p.time_from_start = Duration(sec=s, nanosec=ns)
        m.points.append(p)
    return m


@SETTINGS
@given(general_messages())
def test_decode_any_layout_from_rclpy(msg):
    d = decode_joint_trajectory(serialize_message(msg))
    n = len(msg.joint_names)
    assert d.joint_names == list(msg.joint_names)
    assert d.frame_id == msg.header.frame_id
    assert d.stamp_ns == msg.header.stamp.sec * NS + msg.header.stamp.nanosec
    assert d.lengths.shape == (len(msg.points), 4)
    for j, p in enumerate(msg.points):
        assert d.offsets_ns[j] == p.time_from_start.sec * NS + p.time_from_start.nanosec
        for i, f in enumerate(FIELDS):
            raw = np.asarray(getattr(p, f), float)
            assert d.lengths[j, i] == raw.size
            row = getattr(d, f)[j]
            assert row.shape == (n,)
            if raw.size == n and n > 0:
                assert np.array_equal(row, raw, equal_nan=True)
            else:
                assert np.isnan(row).all()


def test_fast_path_switches_to_general_on_a_late_ragged_point():
    vals = np.arange(30.0).reshape(10, 3)
    msg = trajectory_msg(5, ['a', 'b', 'c'], np.arange(10), 'velocities', vals, '')
    msg.points[7].velocities = [1.0, 2.0]           # point 7 has the wrong length
    msg.points[8].positions = [9.0, 8.0, 7.0]        # point 8 has an extra field
    d = decode_joint_trajectory(serialize_message(msg))
    expect = vals.copy()
    expect[7] = np.nan
    assert np.array_equal(d.velocities, expect, equal_nan=True)
    assert np.array_equal(d.positions[8], [9.0, 8.0, 7.0])
    assert np.isnan(np.delete(d.positions, 8, axis=0)).all()
    assert d.lengths[7].tolist() == [0, 2, 0, 0] and d.lengths[8].tolist() == [3, 3, 0, 0]


def test_encoder_rejects_bad_arguments():
    with pytest.raises(ValueError, match='field'):
        encode_joint_trajectory(0, ['a'], np.array([0]), 'pos', np.zeros((1, 1)))
    with pytest.raises(ValueError, match='shape'):
        encode_joint_trajectory(0, ['a'], np.array([0, 1]), 'positions', np.zeros((2, 2)))
    with pytest.raises(ValueError, match='>= 0'):
        encode_joint_trajectory(0, ['a'], np.array([-1]), 'positions', np.zeros((1, 1)))
    with pytest.raises(ValueError, match='integer'):
        encode_joint_trajectory(0, ['a'], np.array([0.5]), 'positions', np.zeros((1, 1)))
    with pytest.raises(ValueError, match='int32'):
        encode_joint_trajectory(2**31 * NS, ['a'], np.array([0]), 'positions', np.zeros((1, 1)))
    with pytest.raises(ValueError, match='NUL'):
        encode_joint_trajectory(0, ['a\x00b'], np.array([0]), 'positions', np.zeros((1, 1)))


# ---------------------------------------------------------------------------------------------
# JointState

@st.composite
def joint_states(draw):
    n = draw(st.integers(0, 6))
    lens = [draw(st.sampled_from([0, n, draw(st.integers(0, 7))])) for _ in range(3)]
    arrs = [draw(st.lists(floats_st, min_size=L, max_size=L)) for L in lens]
    return (draw(stamp_st), draw(st.lists(names_st, min_size=n, max_size=n)), *arrs,
            draw(names_st))


def joint_state_msg(stamp, names, pos, vel, eff, frame):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = ns_time(stamp)
    m.header.frame_id = frame
    m.name = list(names)
    m.position, m.velocity, m.effort = list(pos), list(vel), list(eff)
    return m


@SETTINGS
@given(joint_states())
def test_joint_state_matches_rclpy_and_round_trips(case):
    stamp, names, pos, vel, eff, frame = case
    ours = encode_joint_state(stamp, names, np.array(pos), vel, eff, frame_id=frame)
    msg = joint_state_msg(*case)
    assert_matches_rclpy(ours, msg, ref_joint_state)
    for buf in (ours, serialize_message(msg)):
        d = decode_joint_state(buf)
        assert (d.stamp_ns, d.frame_id, d.names) == (stamp, frame, names)
        for got, want in ((d.position, pos), (d.velocity, vel), (d.effort, eff)):
            assert got.dtype == np.float64
            assert np.array_equal(got, np.asarray(want, float), equal_nan=True)


def test_joint_state_as_dict():
    d = decode_joint_state(encode_joint_state(0, ['f.k1', 'x1.m'], [5000.0, 50.0]))
    assert d.as_dict() == {'f.k1': 5000.0, 'x1.m': 50.0}


# ---------------------------------------------------------------------------------------------
# malformed buffers

@settings(max_examples=40, deadline=None)
@given(one_field_messages())
def test_every_truncation_is_a_cdr_error(case):
    buf = encode_joint_trajectory(*case)
    for cut in range(len(buf)):
        with pytest.raises(CdrError):
            decode_joint_trajectory(buf[:cut])


@settings(max_examples=40, deadline=None)
@given(joint_states())
def test_every_joint_state_truncation_is_a_cdr_error(case):
    stamp, names, pos, vel, eff, frame = case
    buf = encode_joint_state(stamp, names, pos, vel, eff, frame)
    for cut in range(len(buf)):
        with pytest.raises(CdrError):
            decode_joint_state(buf[:cut])


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 299), st.integers(0, 255))
def test_garbage_never_crashes(tail, at, byte):
    """Random bytes, and an encoded message with one byte changed: a result or a CdrError."""
    for decode in (decode_joint_trajectory, decode_joint_state):
        try:
            decode(b'\x00\x01\x00\x00' + tail)
        except CdrError:
            pass
    buf = bytearray(encode_joint_trajectory(7, ['x1', 'x2'], np.arange(12), 'positions',
                                            np.ones((12, 2))))
    buf[at % len(buf)] = byte
    try:
        decode_joint_trajectory(bytes(buf))
    except CdrError:
        pass


def test_huge_counts_fail_fast_with_offset():
    head = (b'\x00\x01\x00\x00' + struct.pack('<iI', 0, 0) + struct.pack('<I', 1)
            + b'\x00\x00\x00\x00')
    with pytest.raises(CdrError, match=r'joint_names length 4294967295 .* at offset 20'):
        decode_joint_trajectory(head + struct.pack('<I', 0xFFFFFFFF))
    with pytest.raises(CdrError, match='points length'):
        decode_joint_trajectory(head + struct.pack('<II', 0, 0x7FFFFFFF))
    with pytest.raises(CdrError, match='position length'):
        decode_joint_state(head + struct.pack('<II', 0, 0x20000000))


def test_error_messages_say_what_and_where():
    with pytest.raises(CdrError, match='no encapsulation header'):
        decode_joint_trajectory(b'\x00\x01')
    with pytest.raises(CdrError, match='unsupported encapsulation 0000'):
        decode_joint_trajectory(b'\x00\x00\x00\x00' + bytes(40))
    buf = encode_joint_trajectory(0, ['x1'], np.arange(3), 'positions', np.ones((3, 1)))
    with pytest.raises(CdrError, match=r'truncated buffer .* points\[2\]'):
        decode_joint_trajectory(buf[:-3])
    with pytest.raises(CdrError, match='expected bytes-like'):
        decode_joint_trajectory(12)
    bad = bytearray(encode_joint_state(0, ['ab'], [1.0]))
    bad[28] = 0xFF  # first byte of the name (after stamp, frame_id, count, length)
    with pytest.raises(CdrError, match=r'name\[0\] is not valid UTF-8'):
        decode_joint_state(bytes(bad))


def test_times_helpers():
    assert cdr.ns_to_time(-1) == (-1, NS - 1)
    assert cdr.time_to_ns(*cdr.ns_to_time(-1_234_567_890_123)) == -1_234_567_890_123
    assert math.isclose(cdr.time_to_ns(1, 5), 1e9 + 5)


# ---------------------------------------------------------------------------------------------
# batch decoding (bag reading)

@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(case=one_field_messages(), m=st.integers(1, 12),
       spacing=st.sampled_from(['even', 'random']), seed=st.integers(0, 2**32 - 1))
def test_batch_decode_equals_one_by_one(case, m, spacing, seed):
    """m messages of one layout in a buffer (equally spaced or not), some of them altered."""
    stamp, names, offsets, field, vals, frame = case
    rng = np.random.default_rng(seed)
    msgs = []
    for j in range(m):
        v = rng.standard_normal(vals.shape)
        st_j = stamp - j * 7919 if stamp > 0 else stamp + j * 7919     # stays in range
        msgs.append(encode_joint_trajectory(st_j, names, offsets, field, v, frame))
    L = len(msgs[0])
    # a row with other names (same byte length) must be flagged, not decoded as if regular
    odd = None
    if m > 2 and names and names[0]:
        odd = m // 2
        alt = ['\x01' * len(names[0].encode()) if i == 0 else nm for i, nm in enumerate(names)]
        alt_b = encode_joint_trajectory(stamp, alt, offsets, field, vals, frame)
        if len(alt_b) == L:
            msgs[odd] = alt_b
        else:
            odd = None
    parts, starts, pos = [b'\x07' * 3], [], 3
    for b in msgs:
        gap = 0 if spacing == 'even' else int(rng.integers(0, 9))
        parts.append(b'\x00' * gap)
        pos += gap
        starts.append(pos)
        parts.append(b)
        pos += L
    buf = np.frombuffer(b''.join(parts), np.uint8)
    batch = cdr.decode_joint_trajectory_batch(buf, np.array(starts), L)
    assert batch is not None
    for j, b in enumerate(msgs):
        if j == odd:
            assert not batch.ok[j]
            continue
        assert batch.ok[j]
        one = decode_joint_trajectory(b)
        assert batch.stamps_ns[j] == one.stamp_ns
        assert np.array_equal(batch.offsets_ns[j], one.offsets_ns)
        for f in FIELDS:
            assert np.array_equal(getattr(batch, f)[j], getattr(one, f), equal_nan=True)
    assert batch.joint_names == names and batch.frame_id == frame


def test_batch_decode_declines_irregular_first_message():
    msg = trajectory_msg(0, ['a', 'b'], np.arange(3), 'positions', np.ones((3, 2)), '')
    msg.points[1].positions = [1.0]
    b = serialize_message(msg)
    buf = np.frombuffer(b, np.uint8)
    assert cdr.decode_joint_trajectory_batch(buf, np.array([0]), len(b)) is None
    assert cdr.decode_joint_trajectory_batch(buf[:10], np.array([0]), 10) is None
