"""The writer's bookkeeping of the fast modes' flow control (pwl_identifier.stream.flow)."""
from hypothesis import given, settings, strategies as st

from pwl_identifier.io import cdr
from pwl_identifier.stream.flow import FlowControl, ProgressReport


def test_no_message_before_every_reader_was_heard_from():
    f = FlowControl(depth=10)
    f.set_reader_count(1)
    assert not f.may_send()
    f.on_progress('/a', None, depth=1000)
    assert f.may_send() and f.credit == 10


def test_credit_is_half_the_shallowest_reader_and_progress_frees_it():
    f = FlowControl(depth=100)
    f.set_reader_count(2)
    f.on_progress('/a', None, depth=1000, now=0.0)
    f.on_progress('/b', None, depth=20, now=0.0)
    assert f.credit == 10
    for k in range(10):
        assert f.may_send()
        f.on_sent(k)
    assert not f.may_send()
    f.on_progress('/a', 9, now=1.0)            # /b took nothing: all still in flight
    assert f.in_flight() == 10 and not f.may_send()
    f.on_progress('/b', 4, now=1.0)            # the slowest reader governs
    assert f.in_flight() == 5 and f.may_send()


def test_a_reader_that_leaves_is_forgotten_and_its_backlog_counted():
    f = FlowControl(depth=5)
    f.set_reader_count(2)
    f.on_progress('/a', None, now=0.0)
    f.on_progress('/b', None, now=1.0)
    for k in range(5):
        f.on_sent(k)
    f.on_progress('/b', 3, now=2.0)
    f.set_reader_count(1)                      # /a (heard from longest ago) left
    assert f.readers == ['/b'] and f.in_flight() == 1
    f.set_reader_count(0)
    assert f.not_delivered == 1 and f.in_flight() == 0


def test_per_stamp_scales_the_credit():
    f = FlowControl(depth=8, per_stamp=4)
    f.set_reader_count(1)
    f.on_progress('/a', None, depth=10)
    assert f.credit == 4 * 5


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 50), st.integers(2, 200), st.lists(st.integers(0, 30), max_size=60))
def test_in_flight_never_exceeds_the_credit(depth, reader_depth, steps):
    """Property: whatever the reader's pace, the writer never has more than the credit in
    flight, and so never more than half the reader's history (nothing is pushed out)."""
    f = FlowControl(depth)
    f.set_reader_count(1)
    rep = ProgressReport(['a'], reader_depth)
    f.on_progress('/r', None, depth=reader_depth)
    sent = []
    for s in steps:
        while f.may_send():
            f.on_sent(len(sent))
            sent.append(len(sent))
        assert f.in_flight() <= f.credit <= max(1, reader_depth // 2)
        for stamp in sent[rep.taken['a']:rep.taken['a'] + s]:      # the reader takes s
            rep.took('a', stamp)
        f.on_progress('/r', rep.stamp_ns())
    assert rep.taken['a'] <= len(sent)


def test_header_stamp_is_read_without_decoding():
    import numpy as np
    raw = cdr.encode_joint_trajectory(1_234_567_890_123, ['x'], np.zeros(1, np.int64),
                                      'positions', np.zeros((1, 1)))
    assert cdr.header_stamp_ns(raw) == 1_234_567_890_123
    assert cdr.header_stamp_ns(b'\x00\x00') is None
