"""``pwl_identify``: identify a recorded bag offline, with the node's windows and code path.

::

    pwl_identify BAG --params DESCRIPTION.yaml [--start N --count M | --window W --hop H]
                 [--order p] [--scheme joint|sequential] [--lowpass HZ]
                 [--estimator exact|two_step] [--noise auto|off] [--json | --jsonl]
                 [--jobs N] [--plot OUT.png]

The bag is read, aligned and identified chunk by chunk with bounded memory
(:class:`pwl_identifier.io.offline.BagStream`; ``--jobs N`` fits the windows in N processes:
the same windows and verdicts, the numbers equal to rounding error). The bag's four sample
topics are read as :func:`pwl_identifier.io.bag.read_samples` reads them (the whole-bag path,
:func:`pwl_identifier.io.batch.identify_bag`, which gives the same windows), aligned by
:class:`pwl_identifier.stream.align.SampleAligner` and identified window by window by
:class:`pwl_identifier.stream.windows.WindowedIdentifier` -- the classes the identifier node runs
-- so a bag identified offline gives the windows the node would give on the live graph (all of
them: offline nothing is skipped). The identifier settings come from the parameters file (the
node's ``pwl_identifier_node`` section, else ``/**``) and the options override them.

``--start N --count M`` identifies the single window of aligned samples ``N .. N + M - 1`` (the
paper's ``2000 .. 2999`` is ``--start 2000 --count 1000``).

The estimate is the exact-basis one by default (``--estimator two_step``: the paper's closed
form alone); every window carries a verdict per parameter (``ok`` / ``warn`` /
``not_identified`` with a reason, :mod:`pwl_identifier.method.adequacy`).

Output: a table per window with its verdict (the truth beside the estimates when the bag holds
``~/truth``, or the description holds true values), or with ``--json``
``{"windows": [{"t_end": s, "parameters": {...}, "std_errors": {...}, "estimator": ...,
"trusted": bool, "verdict": {name: {"level": ..., "reason": ...}}, "two_step": {...},
"status": {link: ...}, "mse_percent": ...}, ...]}``. ``--plot`` draws, for the last identified
window, the restoring force of every link against its displacement with the exact (true),
polynomial (Legendre series) and identified PWL curves (the paper's Figs 5, 6, 10-12), and the
parameter tracks over the windows with +-1 standard-error bars and the verdicts.

Errors (missing/truncated bag, missing topics, wrong types, DOF names not matching the
description, bad settings) print one line and exit with status 2; so does a run in which no
window could be identified (a bag shorter than one window, ``--lowpass`` at or above the
Nyquist frequency, no forced DOF...), after the output, with the most frequent reason.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from pwl_identifier.io import offline
from pwl_identifier.io.bag import BagError
from pwl_identifier.io.batch import aligned_runs, estimate_mse, json_number, windows_json
from pwl_identifier.contract import TOOL_DEFAULTS, SettingsError, add_options, validate_settings
from pwl_identifier.errors import ArgumentParser, InputError, run_cli
from pwl_identifier.method.parameters_file import load_parameters_file
from pwl_identifier.method.system import DescriptionError, SystemDescription
from pwl_identifier.threads import BLAS_THREADS_HELP, DEFAULT_BLAS_THREADS, limit_blas_threads

__all__ = ['main', 'run', 'build_parser', 'CliError']

PROG = 'pwl_identify'
NODE_NAME = 'pwl_identifier_node'


class CliError(InputError):
    """A one-line user error."""


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description='Identify a PWL system from a recorded MCAP bag, '
                       'window by window, as the pwl_identifier_node would (no ROS graph '
                       'needed).')
    p.add_argument('bag', metavar='BAG', help='the bag: an .mcap file or a rosbag2 directory '
                   '(metadata.yaml + *.mcap, split files read in order); the four sample topics')
    p.add_argument('--params', required=True, metavar='DESCRIPTION.yaml',
                   help='ROS 2 parameters file with the system description (and optionally '
                   'the identifier settings)')
    p.add_argument('--start', type=int, metavar='N',
                   help='one window: first aligned sample (use with --count)')
    p.add_argument('--count', type=int, metavar='M', help='one window: number of samples')
    add_options(p)          # the identifier settings (pwl_identifier.contract.SETTINGS)
    p.add_argument('--namespace', metavar='NS', help='read the topics of this namespace')
    p.add_argument('--json', action='store_true', help='print JSON instead of a table')
    p.add_argument('--jsonl', '--json-lines', dest='jsonl', action='store_true',
                   help="print JSON Lines: one window's JSON record (as in --json's "
                        "\"windows\") per line, flushed as each window is identified")
    p.add_argument('--jobs', type=int, default=1, metavar='N',
                   help='processes that fit the windows (default 1: this one); the same '
                        'windows, in order, and verdicts as one process, the numbers equal to '
                        'rounding error')
    p.add_argument('--plot', metavar='OUT.png', help='draw force-displacement curves and '
                   'parameter tracks into this image')
    p.add_argument('--compare-springs', action='store_true',
                   help='also compare linear / pwl / bilinear / asymmetric springs for every '
                   'link on the exact basis (BIC; pwl_identifier.method.spring_choice) and report '
                   'which type each window supports and how strongly')
    p.add_argument('--timing', action='store_true',
                   help='print where the time went (stderr)')
    p.add_argument('--blas-threads', type=int, default=DEFAULT_BLAS_THREADS, metavar='N',
                   help=BLAS_THREADS_HELP)
    return p


# ------------------------------------------------------------------------------ pipeline
def _settings(flat: dict, args) -> dict:
    s = {k: flat.get(k, v) for k, v in TOOL_DEFAULTS.items()}
    for key in TOOL_DEFAULTS:
        opt = getattr(args, key, None)
        if opt is not None:
            s[key] = opt
    if args.window is not None and args.hop is None and 'hop' not in flat:
        s['hop'] = max(1, args.window // 2)
    return s


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '-'
    return f'{v:.6g}'


def verdict_text(e) -> str:
    """One line: the window's worst verdict and its reason (``ok`` when trusted)."""
    v = e.verdict
    if v is None:
        return 'no verdict'
    worst, name = ('ok', ''), None
    order = ('ok', 'warn', 'not_identified')
    for k in e.parameters():
        lv = v.of(k)
        if order.index(lv[0]) > order.index(worst[0]):
            worst, name = lv, k
    if name is None:
        return 'ok'
    flagged = [k for k in e.parameters() if v.of(k)[0] != 'ok']
    who = ', '.join(flagged[:3]) + (f' +{len(flagged) - 3}' if len(flagged) > 3 else '')
    return f'{worst[0]} ({who}): {worst[1]}'


def table(estimates, truth: dict | None) -> str:
    """The windows as a text table: a row per window, the truth, the median of the windows
    whose verdict is ok and its error (with the truth), then a count of the windows."""
    names = []
    for e in estimates:
        names += [k for k in e.parameters() if k not in names]
    ok = [e for e in estimates if e.ok]
    rows = [['truth', ''] + [_fmt(truth.get(k)) for k in names] + ['', '']] if truth else []
    rows += [_window_row(e, names) for e in estimates]
    rows += _summary_rows(ok, names, truth)
    lines = _aligned(['window', 't_end [s]'] + names + ['MSE %', 'verdict'], rows)
    failed = len(estimates) - len(ok)
    trusted = sum(1 for e in ok if e.trusted)
    lines.append(f'{len(estimates)} window(s), {len(ok)} identified'
                 + (f', {failed} failed' if failed else '')
                 + f', {trusted} trusted (every verdict ok)')
    return '\n'.join(lines)


def _window_row(e, names: list) -> list:
    head = [str(e.index), f'{e.t_end_ns * 1e-9:.4f}']
    if not e.ok:
        return head + ['-'] * len(names) + ['-', f'error: {e.error}']
    p = e.parameters()
    return (head + [_fmt(p.get(k)) for k in names]
            + [_fmt(estimate_mse(e.result)), verdict_text(e)])


def _ok_values(ok, k: str) -> list:
    """Parameter ``k`` in the identified windows where its verdict is ok."""
    return [e.parameters()[k] for e in ok if k in e.parameters()
            and (e.verdict is None or e.verdict.of(k)[0] == 'ok')]


def _error_row(values: dict, truth: dict, names: list) -> list:
    return ['error %', ''] + [
        _fmt(100 * (values[k] - truth[k]) / truth[k]) if k in values and truth.get(k) else '-'
        for k in names] + ['', '']


def _summary_rows(ok, names: list, truth: dict | None) -> list:
    """The median of the ok windows (more than one) and its error, or the one window's error."""
    if len(ok) > 1:
        med = {k: float(np.median(v)) for k in names if (v := _ok_values(ok, k))}
        rows = [['median ok', ''] + [_fmt(med.get(k)) for k in names] + ['', '']]
        return rows + ([_error_row(med, truth, names)] if truth else [])
    if len(ok) == 1 and truth:
        return [_error_row(ok[0].parameters(), truth, names)]
    return []


def _aligned(head: list, rows: list) -> list:
    """Header and rows as lines, every column but the last right-aligned."""
    widths = [max(len(head[i]), *(len(r[i]) for r in rows)) if rows else len(head[i])
              for i in range(len(head))]

    def line(cells):
        return '  '.join(c.rjust(w) if i < len(head) - 1 else c
                         for i, (c, w) in enumerate(zip(cells, widths)))
    return [line(head)] + [line(r) for r in rows]


def plot(path: str, estimates, runs, desc: SystemDescription, truth: dict | None,
         bag: str = '') -> dict:
    """Force-displacement per link (last identified window) and, with more than one window,
    the parameter tracks (+-1 standard error, marked by verdict), drawn into ``path``
    (:mod:`pwl_identifier.cli.identify_plot`). Returns the figure's title and its panels'
    titles, axis labels and legends (for checks)."""
    try:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
    except ImportError:
        raise CliError('--plot needs matplotlib (pip install matplotlib)') from None
    from pwl_identifier.cli.identify_plot import draw

    ok = [e for e in estimates if e.ok]
    if not ok:
        raise CliError('--plot: no window was identified')
    fig, facts = draw(plt, ok, runs, desc, truth, bag, headline=verdict_text(ok[-1]))
    try:
        fig.savefig(path, dpi=110)
    except OSError as e:
        raise CliError(f'--plot: cannot write {path}: {e.strerror}') from None
    finally:
        plt.close(fig)
    return facts


# ------------------------------------------------------------------------------ main
def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _check_options(args)
    limit_blas_threads(args.blas_threads)
    desc, s = _description_and_settings(args)
    timing: dict = {}
    t0 = time.perf_counter()
    # read, align and identify chunk by chunk (bounded memory), the output as windows finish
    stream = offline.BagStream(args.bag, desc, s, start=args.start, count=args.count,
                               namespace=args.namespace, jobs=args.jobs,
                               blas_threads=args.blas_threads, timing=timing)
    truth = stream.truth or (dict(desc.truth) if desc.truth else None)
    windows = _Windows(stream)
    choice = _spring_choice(args, desc, s)
    _write(args, s, truth, choice, windows)
    if args.plot:
        t1 = time.perf_counter()
        plot(args.plot, windows.with_newest_in_full(),
             [stream.last_window] if windows.newest else [], desc, truth, bag=args.bag)
        timing['plot_s'] = time.perf_counter() - t1
    timing['total_s'] = time.perf_counter() - t0
    if args.timing:
        print(f'{PROG}: ' + ', '.join(f'{k} {v:.3f}' if isinstance(v, float) else f'{k} {v}'
                                      for k, v in timing.items()), file=sys.stderr)
    if stream.truncated:
        raise CliError(stream.truncated)
    if not any(e.ok for e in windows.estimates):
        raise CliError(_nothing_identified(windows.estimates, timing.get('aligned_samples', 0),
                                           args.count if args.start is not None
                                           else s['window']))
    return 0


def _check_options(args) -> None:
    """The options that go together (or not) and their ranges."""
    if (args.start is None) != (args.count is None):
        raise CliError('--start and --count go together')
    if args.start is not None and (args.window is not None or args.hop is not None):
        raise CliError('use either --start/--count or --window/--hop')
    if args.start is not None and (args.start < 0 or args.count < 1):
        raise CliError('--start must be >= 0 and --count >= 1')
    if args.blas_threads < 0:
        raise CliError(f'--blas-threads must be >= 0, got {args.blas_threads}')
    if args.jobs < 1:
        raise CliError(f'--jobs must be >= 1, got {args.jobs}')
    if args.json and args.jsonl:
        raise CliError('use either --json or --jsonl')


def _description_and_settings(args):
    """The system description of ``--params`` and the validated identifier settings."""
    try:
        flat = load_parameters_file(args.params, NODE_NAME)
        desc = SystemDescription.from_parameters(flat)
    except DescriptionError as e:
        raise CliError(str(e)) from None
    s = _settings(flat, args)
    try:
        one = args.start is not None
        validate_settings(desc, s, **({'window': args.count, 'hop': args.count} if one else {}))
    except SettingsError as e:
        raise CliError(f'invalid setting {e}') from None
    return desc, s


class _Windows:
    """The stream's windows as JSON records, as they finish; each is kept as a
    `offline.WindowSummary` (``estimates``), the newest identified one also in full."""

    def __init__(self, stream):
        self.stream = stream
        self.estimates: list = []
        self.newest = None          # (index in estimates, the identified window in full)

    def records(self):
        try:
            for e in self.stream:
                w = windows_json([e])[0]
                self.estimates.append(offline.WindowSummary(e, w))
                self.newest = (len(self.estimates) - 1, e) if e.ok else self.newest
                yield w
        except ValueError as e:         # --start/--count beyond the aligned samples
            raise CliError(str(e)) from None

    def with_newest_in_full(self) -> list:
        """The windows, the newest identified one in full (its samples, for the plot)."""
        if self.newest is not None:
            self.estimates[self.newest[0]] = self.newest[1]
        return self.estimates


def _spring_choice(args, desc, s):
    """With ``--compare-springs``: the spring types each window supports, else None."""
    if not args.compare_springs:
        return None
    from pwl_identifier.stream.choice import compare_runs
    return compare_runs(aligned_runs(args.bag, desc, s, args.namespace), desc,
                        s['window'], s['hop'], start=args.start, count=args.count,
                        order=s['order'])


def _write(args, s: dict, truth, choice, windows: _Windows) -> None:
    """Identify the windows, writing them as they finish: JSON, JSON Lines or a table."""
    if args.json:
        offline.write_json_document(sys.stdout, _json_head(args, s, truth, choice),
                                    windows.records())
    elif args.jsonl:
        for w in windows.records():
            print(json.dumps(w, allow_nan=False), flush=True)
    else:
        for _w in windows.records():
            pass
        print(table(windows.estimates, truth))
        if choice is not None:
            from pwl_identifier.stream.choice import choice_table
            print(choice_table(choice))


def _json_head(args, s: dict, truth, choice) -> dict:
    """The ``--json`` document without its windows: bag, settings, truth, spring choice."""
    keys = ('window', 'hop', 'order', 'scheme', 'estimator', 'lowpass_hz', 'denoise')
    doc = {'bag': args.bag, 'settings': {k: s[k] for k in keys},
           'truth': {k: json_number(v) for k, v in truth.items()} if truth else None}
    if args.start is not None:
        doc['settings'].update(window=args.count, hop=args.count, start=args.start)
    if choice is not None:
        from pwl_identifier.stream.choice import choice_json
        doc['spring_choice'] = choice_json(choice)
    return doc


def _nothing_identified(estimates, n_aligned: int, window: int) -> str:
    """The one-line reason why no window was identified (exit status 2)."""
    if not estimates:
        return (f'no window identified: {n_aligned} aligned samples, fewer than one window '
                f'of {window}')
    errors: dict = {}
    for e in estimates:
        errors[e.error] = errors.get(e.error, 0) + 1
    reason = max(errors, key=errors.get)
    return f'no window identified ({len(estimates)} failed): {reason}'


def main(argv=None) -> int:
    """Console script ``pwl_identify`` (exit 2: bad input, 1: internal error; see `errors`)."""
    return run_cli(PROG, run, argv, input_errors=(CliError, BagError))


if __name__ == '__main__':
    sys.exit(main())
