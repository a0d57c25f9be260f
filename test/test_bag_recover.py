"""Recovering unfinished recordings: every complete chunk is salvaged, nothing else invented."""
import numpy as np
import pytest
from mcap.reader import make_reader

from pwl_identifier.io.bag import BagError, BagReader, iter_messages, read_samples
from pwl_identifier.io.bag.mcap_records import scan_chunk_messages
from pwl_identifier.io.bag.recover import recover
from test_bag_format import write_bag


def messages_by_chunk(path):
    """[(chunk end offset, [(topic, log_time, data), ...]), ...] from mcap's own reader."""
    out = []
    with open(path, 'rb') as f:
        r = make_reader(f)
        summary = r.get_summary()
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    with BagReader(path) as br:
        for ci in chunks:
            info = next(c for c in br.contents.chunks if c.offset == ci.chunk_start_offset)
            data = br.file.chunk_records(info)
            _s, _c, msgs = scan_chunk_messages(data)
            out.append((ci.chunk_start_offset + ci.chunk_length,
                        [(br.channels[cid].topic, lt, data[s:e].tobytes())
                         for cid, lt, _pt, _q, s, e in msgs]))
    return out


@pytest.mark.parametrize('compression', ['zstd', 'none'])
def test_recover_keeps_exactly_the_complete_chunks(tmp_path, compression):
    src = tmp_path / 'full.mcap'
    write_bag(src, n=600, chunk_size=2500, compression=compression)
    raw = src.read_bytes()
    chunks = messages_by_chunk(src)
    assert len(chunks) > 5
    rng = np.random.default_rng(0)
    cuts = [chunks[2][0], chunks[2][0] + 1, chunks[4][0] - 1] + \
        rng.integers(200, chunks[-1][0], 6).tolist()
    for cut in cuts:
        part = tmp_path / f'part{cut}.mcap'
        part.write_bytes(raw[:cut])
        with pytest.raises(BagError, match='truncated'):
            read_samples(part)
        out = tmp_path / f'rec{cut}.mcap'
        rep = recover(part, out)
        expect = sorted((m for end, ms in chunks if end <= cut for m in ms),
                        key=lambda m: m[1])
        got = [(t, lt, d) for t, _ty, lt, d in iter_messages(out)]
        assert sorted(got, key=lambda m: (m[1], m[0])) == \
            sorted(expect, key=lambda m: (m[1], m[0]))
        assert rep.message_count == len(expect) and not rep.was_complete
        assert rep.chunks_kept == sum(end <= cut for end, _ in chunks)
        # the output is a complete bag: summary and statistics present
        with open(out, 'rb') as f:
            st = make_reader(f).get_summary().statistics
        assert st.message_count == len(expect)


def test_recover_skips_a_damaged_chunk_and_reports_it(tmp_path):
    src = tmp_path / 'full.mcap'
    write_bag(src, n=400, chunk_size=2000, compression='zstd')
    raw = bytearray(src.read_bytes())
    chunks = messages_by_chunk(src)
    with BagReader(src) as r:
        victim = r.contents.chunks[2]
    raw[victim.offset + 80:victim.offset + 90] = b'\x00' * 10
    cut = chunks[5][0]
    part = tmp_path / 'part.mcap'
    part.write_bytes(bytes(raw[:cut]))
    rep = recover(part, tmp_path / 'out.mcap')
    assert rep.chunks_dropped == 1 and rep.chunks_kept == 5
    assert 'chunk at offset' in rep.problems[0]
    expect = [m for i, (end, ms) in enumerate(chunks[:6]) if i != 2 for m in ms]
    assert rep.message_count == len(expect)
    assert 'dropped 1 bad chunk' in rep.summary()


def test_recover_a_complete_file_copies_everything(tmp_path):
    src = tmp_path / 'full.mcap'
    write_bag(src, n=100)
    rep = recover(src, tmp_path / 'copy.mcap')
    assert rep.was_complete and rep.bytes_dropped == 0
    a, b = read_samples(src), read_samples(tmp_path / 'copy.mcap')
    for k in a.topics:
        assert np.array_equal(a[k].values, b[k].values)
        assert np.array_equal(a[k].times_ns, b[k].times_ns)
    assert b.truth == a.truth
    with BagReader(tmp_path / 'copy.mcap') as r:
        assert r.qos('/pwl_sim_node/truth')[0].durability == 'transient_local'


def test_recover_errors(tmp_path):
    with pytest.raises(BagError, match='no such file'):
        recover(tmp_path / 'missing.mcap', tmp_path / 'o.mcap')
    (tmp_path / 'x.mcap').write_bytes(b'garbage')
    with pytest.raises(BagError, match='not an MCAP file'):
        recover(tmp_path / 'x.mcap', tmp_path / 'o.mcap')
    write_bag(tmp_path / 'b.mcap', n=10)
    with pytest.raises(BagError, match='must not be the input'):
        recover(tmp_path / 'b.mcap', tmp_path / 'b.mcap')
    # header only: nothing to salvage, but a valid empty bag
    raw = (tmp_path / 'b.mcap').read_bytes()
    with BagReader(tmp_path / 'b.mcap') as r:
        first_chunk = r.contents.chunks[0].offset
    (tmp_path / 'h.mcap').write_bytes(raw[:first_chunk])
    rep = recover(tmp_path / 'h.mcap', tmp_path / 'o.mcap')
    assert rep.message_count == 0
    assert list(iter_messages(tmp_path / 'o.mcap')) == []
