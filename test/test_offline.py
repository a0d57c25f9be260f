"""Streaming offline identification (``pwl_identify``, :mod:`pwl_identifier.io.offline`).

The streaming path (chunk by chunk, bounded memory) gives the whole-bag path's output bit for
bit on the committed bags and on a simulated multi-chunk bag; its memory does not grow with the
bag; ``--jobs 2`` gives the same windows and verdicts; a truncated bag is identified as far as
its complete chunks go and the lost part is named; ``--jsonl`` is one window per line.
"""
import contextlib
import io
import json
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from pwl_identifier.io import offline
from pwl_identifier.io.bag import open_bag, read_samples
from pwl_identifier.contract import TOOL_DEFAULTS
from pwl_identifier.io.batch import identify_bag, json_number, windows_json
from pwl_identifier.cli.identify import _settings, build_parser, main, table
from pwl_identifier.method.parameters_file import load_parameters_file
from pwl_identifier.method.system import SystemDescription
from pwl_sim.cli import main as simulate

ROOT = Path(__file__).resolve().parent.parent
BAGS = ROOT / 'bags'
SDOF = ROOT / 'config' / 'sdof_paper.yaml'
MDOF = ROOT / 'config' / 'mdof3_paper.yaml'
COMMITTED = [('sdof_paper.mcap', SDOF, []), ('sdof_paper_noise5.mcap', SDOF, []),
             ('mdof3_paper.mcap', MDOF, []),
             ('mdof3_paper_noise5.mcap', MDOF, ['--lowpass', '20']),
             ('sdof_live.mcap', SDOF, []),
             ('sdof_paper.mcap', SDOF, ['--start', '2000', '--count', '1000'])]


def description(params):
    flat = load_parameters_file(params, 'pwl_identifier_node')
    return flat, SystemDescription.from_parameters(flat)


def whole_bag_output(bag, params, argv) -> str:
    """What ``pwl_identify`` printed before it streamed: the whole bag read, aligned and
    identified (``identify_bag``), then the table or the JSON document."""
    args = build_parser().parse_args([str(bag), '--params', str(params)] + argv)
    flat, desc = description(params)
    s = _settings(flat, args)
    est, samples, _runs = identify_bag(str(bag), desc, s, start=args.start, count=args.count)
    truth = samples.truth or (dict(desc.truth) if desc.truth else None)
    if not args.json:
        return table(est, truth) + '\n'
    keys = ('window', 'hop', 'order', 'scheme', 'estimator', 'lowpass_hz', 'denoise')
    doc = {'bag': str(bag), 'settings': {k: s[k] for k in keys},
           'truth': {k: json_number(v) for k, v in truth.items()} if truth else None,
           'windows': windows_json(est)}
    if args.start is not None:
        doc['settings'].update(window=args.count, hop=args.count, start=args.start)
    return json.dumps(doc, indent=1, allow_nan=False) + '\n'


def run_cli(argv, expect=0):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    assert rc == expect, err.getvalue()
    return out.getvalue(), err.getvalue()


@pytest.fixture(scope='module')
def long_bag(tmp_path_factory):
    """40 s of the 3-DOF case at 1 kHz: 8 chunks, 40 000 samples."""
    d = tmp_path_factory.mktemp('offline')
    assert simulate(['--params', str(MDOF), '-o', str(d / 'b.mcap'), '--rate', '1000',
                     '--duration', '40']) == 0
    return d / 'b.mcap'


# ------------------------------------------------------------------ streaming == whole bag
@pytest.mark.parametrize('name,params,argv', COMMITTED)
def test_streaming_equals_the_whole_bag_on_the_committed_bags(name, params, argv):
    for fmt in ([], ['--json']):
        got, _ = run_cli([BAGS / name, '--params', params] + argv + fmt)
        assert got == whole_bag_output(BAGS / name, params, argv + fmt)


def test_streaming_equals_the_whole_bag_on_many_chunks(long_bag):
    with open_bag(long_bag) as r:
        assert len(r.contents.chunks) >= 6           # streamed chunk by chunk indeed
    argv = ['--window', '1000', '--hop', '700']
    for fmt in ([], ['--json']):
        got, _ = run_cli([long_bag, '--params', MDOF] + argv + fmt)
        assert got == whole_bag_output(long_bag, MDOF, argv + fmt)


def test_iter_samples_gives_read_samples_chunk_by_chunk(long_bag):
    whole = read_samples(long_bag)
    with open_bag(long_bag) as r:
        chunks = list(r.iter_samples())
    assert len(chunks) >= 6
    for name, ts in whole.topics.items():
        parts = [c[name] for c in chunks if name in c]
        assert len(parts) >= 6 and all(p.names == ts.names for p in parts)
        assert np.array_equal(np.concatenate([p.times_ns for p in parts]), ts.times_ns)
        assert np.array_equal(np.concatenate([p.values for p in parts]), ts.values)
        assert sum(p.message_count for p in parts) == ts.message_count
    # in log-time order, each chunk's messages before the next one's
    ends = [c.log_time_ns for c in chunks]
    assert ends == sorted(ends)


# ------------------------------------------------------------------ bounded memory
def _peak_traced(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_does_not_grow_with_the_bag(tmp_path):
    """Peak Python/numpy memory (tracemalloc) over a 15-s and a 60-s bag: the streaming path
    stays flat, the whole-bag path grows with the bag (so this test fails on it)."""
    bags = {}
    for sec in (15, 60):
        bags[sec] = tmp_path / f'b{sec}.mcap'
        assert simulate(['--params', str(MDOF), '-o', str(bags[sec]), '--rate', '1000',
                         '--duration', str(sec)]) == 0
    flat, desc = description(MDOF)
    s = {k: flat.get(k, v) for k, v in TOOL_DEFAULTS.items()}
    s.update(window=1000, hop=1000, estimator='two_step', order_check=False)

    def stream(bag):
        n = 0
        for _e in offline.BagStream(str(bag), desc, s):
            n += 1
        assert n == int(bag.stem[1:])

    def whole(bag):
        est, _samples, _runs = identify_bag(str(bag), desc, s)
        assert len(est) == int(bag.stem[1:])

    st = {sec: _peak_traced(lambda b=b: stream(b)) for sec, b in bags.items()}
    wh = {sec: _peak_traced(lambda b=b: whole(b)) for sec, b in bags.items()}
    # 45 s more of 3-DOF data at 1 kHz is 45 000 x 10 values, 3.6 MB as float64
    assert st[60] < st[15] + 1.5e6, st
    assert wh[60] > wh[15] + 3.6e6, wh      # the old path holds the whole bag (and more)


def test_cli_keeps_a_summary_per_window_not_the_result(long_bag):
    """The table keeps per window its JSON summary (hundreds of bytes), not the result."""
    flat, desc = description(MDOF)
    s = {k: flat.get(k, v) for k, v in TOOL_DEFAULTS.items()}
    s.update(window=1000, hop=1000)
    est = next(iter(offline.BagStream(str(long_bag), desc, s)))
    summary = offline.WindowSummary(est, windows_json([est])[0])
    assert not hasattr(summary, '__dict__')          # slots: nothing else is kept
    assert summary.result.mse_percent == windows_json([est])[0]['mse_percent']
    assert summary.parameters() == est.parameters()
    assert summary.trusted == est.trusted


# ------------------------------------------------------------------ --jobs
def test_jobs_2_equals_jobs_1_on_the_committed_bags():
    for name, params, argv in COMMITTED[:3]:
        one, _ = run_cli([BAGS / name, '--params', params, '--json'] + argv)
        two, err = run_cli([BAGS / name, '--params', params, '--json', '--jobs', '2',
                            '--timing'] + argv)
        assert one == two and 'jobs 2' in err


def _flat(d, pre=''):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, pre + k + '.')
        else:
            yield pre + k, v


def test_jobs_2_small_batches_same_windows_and_verdicts(long_bag):
    """Batches of 3 windows in 2 processes: every window's knot-hint chain restarts from the
    window before its batch, so the numbers equal one process's to rounding error; windows,
    verdicts, seeds, statuses and trusted flags are the same."""
    flat, desc = description(MDOF)
    s = {k: flat.get(k, v) for k, v in TOOL_DEFAULTS.items()}
    s.update(window=1000, hop=1000)
    one = [windows_json([e])[0] for e in offline.BagStream(str(long_bag), desc, s)]
    tm = {}
    st = offline.BagStream(str(long_bag), desc, s, jobs=2, batch=3, timing=tm)
    two = [windows_json([e])[0] for e in st]
    assert len(one) == len(two) == 40 and tm['jobs'] == 2
    for a, b in zip(one, two):
        fa, fb = dict(_flat(a)), dict(_flat(b))
        assert fa.keys() == fb.keys()
        for k, va in fa.items():
            if k == 'exact.iterations':
                continue
            if isinstance(va, float) and not k.startswith(('index', 't_')):
                assert fb[k] == pytest.approx(va, rel=1e-9, abs=1e-300), k
            else:
                assert fb[k] == va, k


_REAL_FIT_BATCH = offline._fit_batch


def fit_batch_without_hint(prev, windows):
    """A worker task as if every batch started without a knot hint (pickled by name)."""
    return _REAL_FIT_BATCH(None, windows)


def test_jobs_refits_a_window_fitted_with_another_hint(long_bag, monkeypatch):
    """A worker's window fitted with a knot hint other than the serial chain's is refitted."""
    flat, desc = description(MDOF)
    s = {k: flat.get(k, v) for k, v in TOOL_DEFAULTS.items()}
    s.update(window=1000, hop=1000)
    monkeypatch.setattr(offline, '_fit_batch', fit_batch_without_hint)
    st = offline.BagStream(str(long_bag), desc, s, jobs=2, batch=8)
    two = [windows_json([e])[0] for e in st]
    one = [windows_json([e])[0] for e in offline.BagStream(str(long_bag), desc, s)]
    assert st.refits >= 1
    assert [w['exact']['seeds'] for w in two] == [w['exact']['seeds'] for w in one]


def test_jobs_is_validated(capsys):
    assert main([str(BAGS / 'sdof_paper.mcap'), '--params', str(SDOF), '--jobs', '0']) == 2
    assert '--jobs must be >= 1' in capsys.readouterr().err
    assert main([str(BAGS / 'sdof_paper.mcap'), '--params', str(SDOF), '--json',
                 '--jsonl']) == 2
    assert 'either --json or --jsonl' in capsys.readouterr().err


# ------------------------------------------------------------------ JSON Lines
class _Recorder(io.StringIO):
    def __init__(self):
        super().__init__()
        self.flushed_at = []

    def flush(self):
        self.flushed_at.append(self.getvalue().count('\n'))
        super().flush()


def test_json_lines_one_window_per_line_flushed(long_bag):
    doc = json.loads(run_cli([long_bag, '--params', MDOF, '--json'])[0])
    rec = _Recorder()
    with contextlib.redirect_stdout(rec):
        assert main([str(long_bag), '--params', str(MDOF), '--jsonl']) == 0
    lines = rec.getvalue().splitlines()
    assert len(lines) == len(doc['windows']) == 79
    assert [json.loads(x) for x in lines] == doc['windows']
    # flushed as each window was written (not once at the end)
    assert [n for n in rec.flushed_at if n][:len(lines)] == list(range(1, len(lines) + 1))


def test_json_document_written_window_by_window_is_json_dumps():
    head = {'bag': 'b', 'settings': {'window': 3}, 'truth': None}
    wins = [{'index': 0, 'parameters': {'a': 1.5}}, {'index': 1, 'parameters': {}}]
    for w in ([], wins[:1], wins):
        out = io.StringIO()
        offline.write_json_document(out, head, iter(w))
        assert out.getvalue() == json.dumps({**head, 'windows': w}, indent=1) + '\n'


def test_json_document_not_started_before_the_first_window():
    out = io.StringIO()

    def failing():
        raise RuntimeError('no topic')
        yield  # noqa
    with pytest.raises(RuntimeError):
        offline.write_json_document(out, {'bag': 'b'}, failing())
    assert out.getvalue() == ''


# ------------------------------------------------------------------ truncated bags
def test_truncated_bag_streams_its_complete_chunks_and_says_what_was_lost(long_bag, tmp_path):
    raw = long_bag.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(raw[:len(raw) // 2])
    out, err = run_cli([cut, '--params', MDOF, '--jsonl', '--window', '1000', '--hop', '1000'],
                       expect=2)
    got = [json.loads(x) for x in out.splitlines()]
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('pwl_identify: ')
    assert 'is truncated' in lines[0] and 'complete chunk(s)' in lines[0]
    assert 'byte(s) after offset' in lines[0] and 'are lost' in lines[0]
    assert 'pwl_bag recover' in lines[0]
    # what it identified is what the recovered bag (its complete chunks) gives
    from pwl_identifier.io.bag.recover import recover
    recover(cut, tmp_path / 'fixed.mcap')
    ref, _ = run_cli([tmp_path / 'fixed.mcap', '--params', MDOF, '--jsonl', '--window', '1000',
                      '--hop', '1000'])
    assert len(got) >= 10 and got == [json.loads(x) for x in ref.splitlines()]


def test_workers_limit_their_blas_threads():
    pytest.importorskip('threadpoolctl')
    from pwl_identifier.threads import blas_threads
    flat, desc = description(MDOF)
    s = {k: flat.get(k, v) for k, v in TOOL_DEFAULTS.items()}
    st = offline.BagStream(str(BAGS / 'mdof3_paper.mcap'), desc, s, jobs=2, blas_threads=1)
    st.close()
    pool = st._pool()
    try:
        got = [pool.submit(blas_threads).result(timeout=60) for _ in range(4)]
    finally:
        pool.shutdown()
    assert got and all(got) and all(n == 1 for g in got for n in g.values()), got


def _children(pid):
    try:
        with open(f'/proc/{pid}/task/{pid}/children') as f:
            return [int(c) for c in f.read().split()]
    except OSError:
        return []


def _alive(pid):
    try:
        with open(f'/proc/{pid}/status') as f:
            return 'zombie' not in f.read()
    except OSError:
        return False


@pytest.mark.parametrize('how', ['interrupt', 'kill'])
def test_jobs_workers_end_with_the_run(long_bag, how):
    """Ctrl-C: exit 130 without a traceback, the workers gone; the parent killed hard: its
    workers end too (they would otherwise wait on their task pipe for ever)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    if not os.path.exists('/proc/self/task'):
        pytest.skip('needs /proc')
    p = subprocess.Popen([sys.executable, '-m', 'pwl_identifier.cli.identify', str(long_bag),
                          '--params', str(MDOF), '--hop', '10', '--jobs', '2', '--jsonl'],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert p.stdout.readline().startswith('{')        # windows are coming
        deadline = time.monotonic() + 60
        while len(_children(p.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = _children(p.pid)
        assert len(workers) == 2
        p.send_signal(signal.SIGINT if how == 'interrupt' else signal.SIGKILL)
        rc = p.wait(timeout=60)
        deadline = time.monotonic() + 30
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(w) for w in workers)
        p.stdout.read()             # (the workers held the pipes too: read once they are gone)
        err = p.stderr.read()
        assert rc == (130 if how == 'interrupt' else -signal.SIGKILL), err
        assert 'Traceback' not in err, err
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        for w in workers if 'workers' in locals() else []:
            if _alive(w):
                os.kill(w, signal.SIGKILL)
