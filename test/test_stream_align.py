"""SampleAligner: alignment of the four sample channels by time, and its bad-input handling."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pwl_identifier.io import cdr
from pwl_identifier.stream.align import AlignedSamples, SampleAligner
from pwl_identifier.contract import SAMPLE_TOPICS, SettingsError
from pwl_identifier.method.system import Link, SystemDescription

P = 1_000_000  # 1 kHz, ns

DESC = SystemDescription(('x1', 'x2'), (Link('f', ('ground', 'x1'), 'pwl'),
                                        Link('g', ('x1', 'x2'), 'linear')), ('x2',))
COLS = {'acceleration': DESC.dofs, 'velocity': DESC.dofs, 'displacement': DESC.dofs,
        'force': DESC.forced}
SCALE = {'acceleration': 1.0, 'velocity': 10.0, 'displacement': 100.0, 'force': 1000.0}


def values(ch, idx):
    """Deterministic value of channel ``ch`` at sample index ``idx`` per column (traceable)."""
    idx = np.asarray(idx, float)
    return np.stack([SCALE[ch] * (idx + 0.1 * (j + 1)) for j in range(len(COLS[ch]))], axis=1)


def blocks_of(ch, idx, sizes, t0=5 * 10**9, jitter=None, names=None):
    """Split sample indices ``idx`` of channel ``ch`` into blocks ``(t_ns, names, vals)``."""
    idx = np.asarray(idx)
    t = t0 + idx.astype(np.int64) * P
    if jitter is not None:
        t = t + jitter
    v = values(ch, idx)
    names = list(COLS[ch]) if names is None else names
    out, s = [], 0
    for k in sizes:
        if s >= idx.size:
            break
        out.append((t[s:s + k], names, v[s:s + k]))
        s += k
    if s < idx.size:
        out.append((t[s:], names, v[s:]))
    return out


def run(aligner, sequence, flush=True):
    parts = [aligner.push(ch, *blk) for ch, blk in sequence]
    if flush:
        parts.append(aligner.flush())
    return AlignedSamples.concatenate([p for p in parts if len(p)], DESC.n_dofs, 1)


def check_values(out):
    """Every aligned row carries the values of the same sample index on every channel."""
    idx = (out.t_ns - 5 * 10**9 + P // 2) // P
    for ch, arr in (('acceleration', out.acceleration), ('velocity', out.velocity),
                    ('displacement', out.displacement), ('force', out.force)):
        np.testing.assert_array_equal(arr, values(ch, idx))
    return idx


def test_all_channels_complete_align_and_are_decided_without_waiting():
    al = SampleAligner(DESC)
    seq = []
    for b in range(5):
        for ch in SAMPLE_TOPICS:
            seq.append((ch, blocks_of(ch, np.arange(10 * b, 10 * b + 10), [10])[0]))
    out = run(al, seq, flush=False)          # no flush: every sample decided on arrival
    assert len(out) == 50
    np.testing.assert_array_equal(check_values(out), np.arange(50))
    assert al.stats.dropped == 0 and al.stats.aligned == 50
    assert al.period_ns == P
    assert sum(al.pending().values()) == 0


def test_columns_are_matched_by_name_not_position():
    al = SampleAligner(DESC, sample_period_ns=P)
    idx = np.arange(20)
    seq = []
    for ch in SAMPLE_TOPICS:
        t, names, v = blocks_of(ch, idx, [20])[0]
        if len(names) == 2:
            names, v = names[::-1], v[:, ::-1]
        seq.append((ch, (t, names, v)))
    out = run(al, seq)
    assert len(out) == 20
    check_values(out)


def test_unknown_names_ignored_missing_names_rejected_and_counted():
    al = SampleAligner(DESC, sample_period_ns=P)
    idx = np.arange(10)
    seq = []
    for ch in SAMPLE_TOPICS:
        t, names, v = blocks_of(ch, idx, [10])[0]
        seq.append((ch, (t, names + ['extra'], np.concatenate([v, np.full((10, 1), 7.)], 1))))
    # a velocity message lacking x2, and one listing x1 twice: rejected, not a crash
    t, _, v = blocks_of('velocity', np.arange(10, 20), [10])[0]
    seq.append(('velocity', (t, ['x1'], v[:, :1])))
    seq.append(('velocity', (t, ['x1', 'x1'], v)))
    out = run(al, seq)
    assert len(out) == 10
    check_values(out)
    assert al.stats.unknown_names == 4
    assert al.stats.bad_messages == 2
    kinds = {p.kind for p in al.take_problems()}
    assert {'unknown_names', 'missing_names', 'bad_message'} <= kinds


def test_jitter_within_tolerance_aligns_to_the_anchor_time():
    al = SampleAligner(DESC, sample_period_ns=P, tolerance=0.25)
    idx = np.arange(30)
    rng = np.random.default_rng(0)
    seq = []
    for ch in SAMPLE_TOPICS:
        jit = None if ch == 'acceleration' else rng.integers(-P // 5, P // 5, idx.size)
        seq += [(ch, b) for b in blocks_of(ch, idx, [7, 7, 7, 9], jitter=jit)]
    out = run(al, seq)
    assert len(out) == 30
    np.testing.assert_array_equal(out.t_ns, 5 * 10**9 + idx * P)   # the anchor's times
    check_values(out)


def test_offsets_beyond_tolerance_do_not_align():
    al = SampleAligner(DESC, sample_period_ns=P, tolerance=0.25)
    idx = np.arange(10)
    seq = [(ch, blocks_of(ch, idx, [10], jitter=(0 if ch != 'force' else P // 3))[0])
           for ch in SAMPLE_TOPICS]
    out = run(al, seq)
    assert len(out) == 0
    assert al.stats.dropped == 20      # 10 instants of the anchor, 10 other instants of force


def test_nan_inf_and_missing_fields_are_dropped_and_counted():
    al = SampleAligner(DESC, sample_period_ns=P)
    idx = np.arange(40)
    seq = []
    for ch in SAMPLE_TOPICS:
        for t, names, v in blocks_of(ch, idx, [10] * 4):
            v = v.copy()
            if ch == 'velocity':
                v[3, 1] = np.nan
            if ch == 'force':
                v[5, 0] = np.inf
            seq.append((ch, (t, names, v)))
    out = run(al, seq)
    assert len(out) == 40 - 8
    check_values(out)
    assert al.stats.nonfinite == 8
    assert al.stats.dropped == 8


def test_decoded_blocks_with_points_lacking_the_field():
    """A point whose field is empty (or of the wrong length) is counted as missing_field."""
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    al = SampleAligner(DESC, sample_period_ns=P)
    parts = []
    for ch in SAMPLE_TOPICS:
        fld = cdr.TOPIC_FIELD[ch]
        msg = JointTrajectory()
        msg.header.stamp.sec = 5
        msg.joint_names = list(COLS[ch])
        v = values(ch, np.arange(10))
        for k in range(10):
            pt = JointTrajectoryPoint()
            pt.time_from_start.nanosec = k * P
            if not (ch == 'displacement' and k in (2, 7)):
                setattr(pt, fld, list(v[k]))
            if ch == 'acceleration' and k == 4:
                setattr(pt, fld, list(v[k]) + [1.0])     # wrong length
            msg.points.append(pt)
        parts.append(al.push_block(ch, cdr.decode_joint_trajectory(serialize_message(msg))))
    parts.append(al.flush())
    out = AlignedSamples.concatenate([p for p in parts if len(p)], 2, 1)
    np.testing.assert_array_equal(check_values(out), [0, 1, 3, 5, 6, 8, 9])
    assert al.stats.missing_field == 3 and al.stats.nonfinite == 0


def test_duplicated_blocks_and_rows_are_dropped_and_counted():
    al = SampleAligner(DESC, sample_period_ns=P)
    seq = []
    for ch in SAMPLE_TOPICS:
        bl = blocks_of(ch, np.arange(30), [10, 10, 10])
        seq += [(ch, bl[0]), (ch, bl[1]), (ch, bl[1]), (ch, bl[2])]
    # a block repeating its own last row
    t, n, v = blocks_of('force', np.arange(30, 35), [5])[0]
    seq.append(('force', (np.append(t, t[-1]), n, np.vstack([v, v[-1:]]))))
    out = run(al, seq)
    assert len(out) == 30
    np.testing.assert_array_equal(check_values(out), np.arange(30))
    assert al.stats.duplicates == 4 * 10 + 1
    assert al.stats.resets == 0


def test_time_going_backwards_resets_once_per_loop():
    """A bag looping: every channel jumps back, at slightly different moments."""
    al = SampleAligner(DESC, sample_period_ns=P, history=32)    # a loop longer than history
    seq = []
    first = {ch: blocks_of(ch, np.arange(100), [10] * 10) for ch in SAMPLE_TOPICS}
    for i in range(10):
        for ch in SAMPLE_TOPICS:
            seq.append((ch, first[ch][i]))
    # the loop: acceleration starts again two blocks before the others finish
    second = {ch: blocks_of(ch, np.arange(50), [10] * 5) for ch in SAMPLE_TOPICS}
    head = seq[:-8] + [(ch, b) for ch, b in seq[-8:] if ch == 'acceleration']
    tail = [(ch, b) for ch, b in seq[-8:] if ch != 'acceleration']
    parts = [al.push(ch, *b) for ch, b in head]
    parts.append(al.push('acceleration', *second['acceleration'][0]))
    parts += [al.push(ch, *b) for ch, b in tail]            # old run's tail, late channels
    for i in range(5):
        for ch in SAMPLE_TOPICS:
            if ch == 'acceleration' and i == 0:
                continue
            parts.append(al.push(ch, *second[ch][i]))
    assert al.stats.resets == 1
    resets = [i for i, p in enumerate(parts) if p.reset]
    assert len(resets) == 1
    before = AlignedSamples.concatenate([p for p in parts[:resets[0]] if len(p)], 2, 1)
    after = AlignedSamples.concatenate([p for p in parts[resets[0]:] if len(p)], 2, 1)
    np.testing.assert_array_equal(check_values(after), np.arange(50))  # the new run is whole
    assert len(before) >= 80 and before.t_ns[-1] < 5 * 10**9 + 100 * P
    assert any(p.kind == "reset" for p in al.take_problems())


def test_a_single_stale_block_does_not_freeze_the_other_channels():
    al = SampleAligner(DESC, sample_period_ns=P)
    seq = []
    for i in range(10):
        for ch in SAMPLE_TOPICS:
            seq.append((ch, blocks_of(ch, np.arange(10 * i, 10 * i + 10), [10])[0]))
    parts = [al.push(ch, *b) for ch, b in seq[:20]]
    # a glitch: one velocity block stamped 3 s in the past
    t, n, v = blocks_of('velocity', np.arange(10), [10])[0]
    parts.append(al.push('velocity', t - 3 * 10**9, n, v))
    parts += [al.push(ch, *b) for ch, b in seq[20:]]
    assert al.stats.resets >= 1
    out = AlignedSamples.concatenate([p for p in parts if len(p)], 2, 1)
    check_values(out)
    assert out.t_ns[-1] == 5 * 10**9 + 99 * P    # aligned again up to the end


def test_silent_channel_keeps_memory_bounded():
    al = SampleAligner(DESC, sample_period_ns=P, max_pending=500)
    for i in range(100):
        for ch in SAMPLE_TOPICS[:3]:                   # force never arrives
            al.push(ch, *blocks_of(ch, np.arange(10 * i, 10 * i + 10), [10])[0])
    assert max(al.pending().values()) <= 500
    assert al.stats.overflow >= 500
    assert al.stats.aligned == 0


def test_period_estimated_from_a_one_sample_per_message_stream():
    al = SampleAligner(DESC)
    seq = [(ch, b) for i in range(20) for ch in SAMPLE_TOPICS
           for b in blocks_of(ch, [i], [1])]
    out = run(al, seq)
    assert al.period_ns == P
    assert len(out) == 20


def test_bad_settings_name_the_parameter():
    with pytest.raises(SettingsError, match='align_tolerance'):
        SampleAligner(DESC, tolerance=0.5)
    with pytest.raises(ValueError, match='unknown channel'):
        SampleAligner(DESC).push('jerk', [0], ['x1'], [[0.0]])


@st.composite
def streams(draw):
    """Per channel: which of n samples exist, which are NaN, how to split them; an interleaving."""
    n = draw(st.integers(12, 60))
    spec = {}
    for ch in SAMPLE_TOPICS:
        present = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
        present[:10] = True                       # enough regular samples to estimate a period
        nan = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n))) & \
            (np.arange(n) >= 10) & draw(st.booleans())
        sizes = draw(st.lists(st.integers(1, 12), min_size=1, max_size=30))
        spec[ch] = (np.flatnonzero(present), nan, sizes)
    order_seed = draw(st.integers(0, 2**32 - 1))
    jitter = draw(st.booleans())
    return n, spec, order_seed, jitter


def make_sequence(spec, order_seed, jitter):
    rng = np.random.default_rng(order_seed)
    per = {}
    for ch, (idx, nan, sizes) in spec.items():
        jit = rng.integers(-P // 5, P // 5, idx.size) if (jitter and ch != 'acceleration') \
            else None
        bl = blocks_of(ch, idx, sizes, jitter=jit)
        fixed = []
        for t, names, v in bl:
            i = (t - 5 * 10**9 + P // 2) // P
            v = v.copy()
            v[nan[i]] = np.nan
            fixed.append((t, names, v))
        per[ch] = fixed
    # a random interleaving that keeps each channel's own order
    labels = [ch for ch in SAMPLE_TOPICS for _ in per[ch]]
    rng.shuffle(labels)
    pos = {ch: 0 for ch in SAMPLE_TOPICS}
    seq = []
    for ch in labels:
        seq.append((ch, per[ch][pos[ch]]))
        pos[ch] += 1
    return seq


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams(), st.integers(0, 2**32 - 1))
def test_any_split_and_interleaving_gives_the_same_aligned_samples(case, other_seed):
    n, spec, seed, jitter = case
    expect = np.ones(n, bool)
    for ch, (idx, nan, _) in spec.items():
        have = np.zeros(n, bool)
        have[idx] = True
        expect &= have & ~nan
    outs = []
    for s in (seed, other_seed):
        al = SampleAligner(DESC)
        out = run(al, make_sequence(spec, s, jitter))
        outs.append(out)
        np.testing.assert_array_equal(check_values(out), np.flatnonzero(expect))
        assert al.stats.aligned == expect.sum()
        assert sum(al.pending().values()) == 0
    np.testing.assert_array_equal(outs[0].t_ns, outs[1].t_ns)
    # an instant dropped is counted (lower bound: exact when one channel has every sample)
    assert outs[0].t_ns.size + al.stats.dropped <= n


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 4))
def test_a_loop_under_any_interleaving_resets_once_and_keeps_the_new_run_whole(seed, lag):
    """Each channel loops in its own order; the channels interleave with up to ``lag`` blocks
    between them. Old-run blocks arriving after the reset are discarded, the new run is whole."""
    rng = np.random.default_rng(seed)
    al = SampleAligner(DESC, history=32)
    per = {ch: (blocks_of(ch, np.arange(100), [10] * 10)
                + blocks_of(ch, np.arange(60), [10] * 6, t0=2 * 10**9))
           for ch in SAMPLE_TOPICS}
    pos = {ch: 0 for ch in SAMPLE_TOPICS}
    outs = []
    while any(pos[c] < 16 for c in SAMPLE_TOPICS):
        ready = [c for c in SAMPLE_TOPICS if pos[c] < 16 and pos[c] <= min(pos.values()) + lag]
        c = ready[rng.integers(len(ready))]
        outs.append(al.push(c, *per[c][pos[c]]))
        pos[c] += 1
    outs.append(al.flush())
    assert al.stats.resets == 1
    i = max(i for i, o in enumerate(outs) if o.reset)
    after = AlignedSamples.concatenate([o for o in outs[i:] if len(o)], 2, 1)
    np.testing.assert_array_equal(after.t_ns, 2 * 10**9 + np.arange(60) * P)
    np.testing.assert_array_equal(after.force, values('force', np.arange(60)))


# ---------------------------------------------------------------- defects of issue 10
def good_sequence(lo, hi, size=10, t0=5 * 10**9):
    """Blocks of every channel for sample indices lo..hi-1, channel after channel per block."""
    seq = []
    for s in range(lo, hi, size):
        for ch in SAMPLE_TOPICS:
            seq.append((ch, blocks_of(ch, np.arange(s, min(hi, s + size)), [size], t0=t0)[0]))
    return seq


def kinds_and_samples(problems):
    out = {}
    for p in problems:
        out[p.kind] = out.get(p.kind, 0) + p.samples
    return out


@pytest.mark.parametrize('stamp', [5 * 10**9 + 3600 * 10**9, (2**31 - 1) * 10**9])
@pytest.mark.parametrize('channel', ['acceleration', 'velocity'])
def test_n2_one_sample_stamped_in_the_future_is_dropped_and_the_stream_goes_on(stamp, channel):
    """N2: one 1-point message stamped +1 h (or at int32-max seconds) used to make every later
    sample of its topic 'out of order': 0 samples aligned after it, for good."""
    al = SampleAligner(DESC, sample_period_ns=P)
    seq = good_sequence(0, 100)
    t, n, v = blocks_of(channel, [50], [1])[0]
    seq.insert(20, (channel, (np.array([stamp]), n, v)))
    seq += good_sequence(100, 3000)
    out = run(al, seq)
    np.testing.assert_array_equal(check_values(out), np.arange(3000))   # nothing else lost
    assert al.stats.outliers == 1 and al.stats.out_of_order == 0
    got = kinds_and_samples(al.take_problems())
    assert got['outliers'] == 1


def test_n2_a_whole_block_stamped_in_the_future_is_resynchronised():
    """A future block longer than ``confirm`` is taken as a real jump; when the topic goes on
    from before it, the aligner resynchronises (a reset) instead of dropping it for good."""
    al = SampleAligner(DESC, sample_period_ns=P)
    seq = good_sequence(0, 100)
    t, n, v = blocks_of('velocity', np.arange(100, 140), [40])[0]
    seq.append(('velocity', (t + 3600 * 10**9, n, v)))
    seq += good_sequence(100, 3000)
    parts = [al.push(ch, *b) for ch, b in seq] + [al.flush()]
    assert al.stats.resyncs == 1 and al.stats.resets == 1
    i = max(i for i, p in enumerate(parts) if p.reset)
    after = AlignedSamples.concatenate([p for p in parts[i:] if len(p)], 2, 1)
    idx = check_values(after)
    # at most the resync threshold (plus the block in which it fires) is lost
    assert idx[0] <= 100 + al.resync + 10 and idx[-1] == 2999
    np.testing.assert_array_equal(idx, np.arange(idx[0], 3000))
    kinds = {p.kind for p in al.take_problems()}
    assert {'resync', 'reset', 'out_of_order'} <= kinds


def test_n2_a_real_gap_is_kept_whole():
    """A jump forward the stream goes on with (a pause) loses nothing."""
    al = SampleAligner(DESC, sample_period_ns=P)
    seq = good_sequence(0, 100) + good_sequence(5000, 5100)    # 4.9 s pause
    out = run(al, seq)
    np.testing.assert_array_equal(check_values(out), np.r_[0:100, 5000:5100])
    assert al.stats.outliers == 0 and al.stats.dropped == 0


@pytest.mark.parametrize('late', ['force', 'acceleration'])     # the anchor too
def test_n3_an_offset_topic_and_lost_samples_are_reported_with_topic_and_offset(late):
    """N3: a topic stamped 0.4 periods late: every sample dropped; say which, by how much."""
    al = SampleAligner(DESC, sample_period_ns=P, tolerance=0.25)
    seq = [(ch, (t + (int(0.4 * P) if ch == late else 0), n, v))
           for ch, (t, n, v) in good_sequence(0, 100)]
    out = run(al, seq, flush=False)
    assert len(out) == 0
    probs = {p.kind: p for p in al.take_problems()}
    assert probs['offset'].message.startswith(f'{late}: stamps +0.0004 s (+0.40 periods)')
    assert probs['offset'].count >= 1
    assert probs['unmatched'].samples == al.stats.anchor_unmatched > 90
    other = 'force' if late == 'acceleration' else late
    assert other in probs['unmatched'].message
    assert probs['orphans'].samples == sum(al.stats.orphans.values()) > 90


def test_n3_samples_lost_on_one_topic_are_reported():
    al = SampleAligner(DESC, sample_period_ns=P)
    seq = [(ch, b) for k, (ch, b) in enumerate(good_sequence(0, 200))
           if not (ch == 'displacement' and k // 4 in (5, 6))]    # two displacement messages
    run(al, seq)
    probs = {p.kind: p for p in al.take_problems()}
    assert probs['unmatched'].samples == 20 and 'displacement' in probs['unmatched'].message
    assert 'offset' not in probs


@pytest.mark.parametrize('restart_t0', [5 * 10**9 + 10**9, 10**9])   # forward, backward
def test_n4_a_restart_at_another_rate_re_estimates_the_period(restart_t0):
    """N4: a stream restarted at 4 kHz under an aligner that saw 1 kHz used to be dropped
    whole as 'duplicates'."""
    al = SampleAligner(DESC)
    seq = good_sequence(0, 500)
    q = P // 4
    for s in range(0, 4000, 10):
        for ch in SAMPLE_TOPICS:
            idx = np.arange(s, s + 10)
            seq.append((ch, (restart_t0 + idx.astype(np.int64) * q, list(COLS[ch]),
                             values(ch, idx))))
    parts = [al.push(ch, *b) for ch, b in seq] + [al.flush()]
    assert al.period_ns == q and al.stats.rate_changes == 1
    i = max(i for i, p in enumerate(parts) if p.reset)
    after = AlignedSamples.concatenate([p for p in parts[i:] if len(p)], 2, 1)
    assert len(after) >= 4000 - 40
    assert any(p.kind == 'rate' and 'changed' in p.message for p in al.take_problems())


def test_n4_a_given_rate_the_stream_contradicts_is_reported():
    al = SampleAligner(DESC, sample_period_ns=P // 2)         # sample_rate_hz 2000, stream 1 kHz
    run(al, good_sequence(0, 100))
    rate = [p for p in al.take_problems() if p.kind == 'rate']
    assert rate and 'contradict sample_rate_hz 2000' in rate[0].message
    assert al.period_ns == P // 2                          # a given period is kept


def test_n4_lossy_or_jittered_streams_are_not_a_rate_change():
    rng = np.random.default_rng(3)

    def lossy(anchor_too):
        seq = []
        for ch, (t, n, v) in good_sequence(0, 2000):
            if ch == 'acceleration' and not anchor_too:
                seq.append((ch, (t, n, v)))
                continue
            keep = rng.random(t.shape[0]) > 0.4
            jit = rng.integers(-P // 5, P // 5, t.shape[0])
            seq.append((ch, ((t + jit)[keep], n, v[keep])))
        return seq
    al = SampleAligner(DESC)
    run(al, lossy(False))
    assert al.stats.rate_changes == 0 and al.period_ns == P
    # a first estimate thrown off by losses (1.5 ms) is corrected once, and stays (to within
    # the +-0.2 P jitter of the stamps: the spacing is a low quantile of the steps)
    al = SampleAligner(DESC)
    run(al, lossy(True))
    assert al.stats.rate_changes <= 1 and abs(al.period_ns / P - 1) < 0.2


def test_n5_twenty_thousand_names_are_handled_fast_and_not_echoed():
    """N5: the joint-name check was O(n^2) (5-17 s for 20 000 names); the names were echoed
    whole into the problem message (189 135 characters)."""
    import time as _time
    al = SampleAligner(DESC, sample_period_ns=P)
    t, n, v = blocks_of('velocity', np.arange(10), [10])[0]
    many = [f'j{i}' for i in range(20000)]
    t0 = _time.perf_counter()
    al.push('velocity', t, many, np.zeros((10, 20000)))                       # lacks x1, x2
    al.push('velocity', t, many + ['j7'], np.zeros((10, 20001)))             # j7 twice
    al.push('velocity', t, ['x1', 'x2'] + many, np.zeros((10, 20002)))       # unknown names
    took = _time.perf_counter() - t0
    assert took < 1.0, took
    assert al.stats.bad_messages == 2 and al.stats.unknown_names == 1
    probs = al.take_problems()
    assert all(len(p.message) <= 400 for p in probs), [len(p.message) for p in probs]
    assert any('and 19992 more' in p.message for p in probs)


def test_n2_a_bag_shorter_than_the_history_replayed_is_resynchronised():
    """A replay of the same 150 samples (shorter than the 2048 remembered times) used to be
    dropped whole as duplicates, for good; a duplicated message alone still is one."""
    al = SampleAligner(DESC, sample_period_ns=P)
    seq = good_sequence(0, 150)
    seq += seq[:4]                                   # one round of messages resent: duplicates
    seq += good_sequence(0, 150)                     # the bag played again
    parts = [al.push(ch, *b) for ch, b in seq] + [al.flush()]
    assert al.stats.resets == 1 and al.stats.resyncs == 1
    i = max(i for i, p in enumerate(parts) if p.reset)
    after = AlignedSamples.concatenate([p for p in parts[i:] if len(p)], 2, 1)
    idx = check_values(after)              # from the message in which the resync fired
    assert idx[0] <= al.resync
    np.testing.assert_array_equal(idx, np.arange(idx[0], 150))


def test_period_estimate_is_not_lengthened_by_a_gappy_first_topic():
    """Found by the interleaving property: a first topic with a gap and every other sample
    missing made the median step 1.5 periods; the rate check then 'corrected' it to the true
    period and reset the window, dropping every sample before."""
    idx = np.r_[0:10, 28:45:2]
    al = SampleAligner(DESC)
    al.push('displacement', *blocks_of('displacement', idx, [idx.size])[0])
    assert al.period_ns == P


def test_period_estimate_is_not_shortened_by_jitter():
    """Found by the interleaving property after the gappy-topic fix: ten samples jittered by
    up to a fifth of a period gave 0.74 periods, and stamps 0.27 periods off were not aligned.
    Jittered stamps now wait for 32 of them (or the end of the data) before they set it: with
    32, 2000 draws were all within 0.8 %; ten alone (at the end of the data) within 18 %."""
    rng = np.random.default_rng(3392425353)
    for n, flush in ((10, True), (40, False)):
        idx = np.arange(n)
        for _ in range(50):
            jit = rng.integers(-P // 5, P // 5, idx.size)
            al = SampleAligner(DESC)
            al.push('velocity', *blocks_of('velocity', idx, [idx.size], jitter=jit)[0])
            if flush:
                al.flush()
            assert abs(al.period_ns - P) <= (0.2 if flush else 0.02) * P
