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
    names = []
    for e in estimates:
        for k in e.parameters():
            if k not in names:
                names.append(k)
    head = ['window', 't_end [s]'] + names + ['MSE %', 'verdict']
    rows = []
    if truth:
        rows.append(['truth', ''] + [_fmt(truth.get(k)) for k in names] + ['', ''])
    for e in estimates:
        p = e.parameters()
        if e.ok:
            rows.append([str(e.index), f'{e.t_end_ns * 1e-9:.4f}']
                        + [_fmt(p.get(k)) for k in names]
                        + [_fmt(estimate_mse(e.result)), verdict_text(e)])
        else:
            rows.append([str(e.index), f'{e.t_end_ns * 1e-9:.4f}'] + ['-'] * len(names)
                        + ['-', f'error: {e.error}'])
    ok = [e for e in estimates if e.ok]

    def ok_values(k):       # the windows where this parameter's verdict is ok
        return [e.parameters()[k] for e in ok if k in e.parameters()
                and (e.verdict is None or e.verdict.of(k)[0] == 'ok')]
    if len(ok) > 1:
        med = {k: float(np.median(ok_values(k))) for k in names if ok_values(k)}
        rows.append(['median ok', ''] + [_fmt(med.get(k)) for k in names] + ['', ''])
        if truth:
            rows.append(['error %', ''] + [
                _fmt(100 * (med[k] - truth[k]) / truth[k]) if k in med and truth.get(k)
                else '-' for k in names] + ['', ''])
    elif len(ok) == 1 and truth:
        p = ok[0].parameters()
        rows.append(['error %', ''] + [
            _fmt(100 * (p[k] - truth[k]) / truth[k]) if k in p and truth.get(k) else '-'
            for k in names] + ['', ''])
    widths = [max(len(head[i]), *(len(r[i]) for r in rows)) if rows else len(head[i])
              for i in range(len(head))]
    lines = ['  '.join(h.rjust(w) if i < len(head) - 1 else h
                       for i, (h, w) in enumerate(zip(head, widths)))]
    lines += ['  '.join(c.rjust(w) if i < len(head) - 1 else c
                        for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    failed = len(estimates) - len(ok)
    trusted = sum(1 for e in ok if e.trusted)
    lines.append(f'{len(estimates)} window(s), {len(ok)} identified'
                 + (f', {failed} failed' if failed else '')
                 + f', {trusted} trusted (every verdict ok)')
    return '\n'.join(lines)


_LEVEL_STYLE = {'ok': ('o', 'C0', 'ok'), 'warn': ('s', 'C1', 'warn'),
                'not_identified': ('x', 'C3', 'not identified')}


def plot(path: str, estimates, runs, desc: SystemDescription, truth: dict | None,
         bag: str = '') -> None:
    """Force-displacement per link (last identified window) and, with more than one window,
    the parameter tracks (+-1 standard error, marked by verdict). Returns the figure's title
    and its panels' titles, axis labels and legends (for checks)."""
    try:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
    except ImportError:
        raise CliError('--plot needs matplotlib (pip install matplotlib)') from None
    from pwl_identifier.method.lsq import link_models

    ok = [e for e in estimates if e.ok]
    if not ok:
        raise CliError('--plot: no window was identified')
    last = ok[-1]
    res = last.result
    cat = [r for r in runs if len(r)]
    t = np.concatenate([r.t_ns for r in cat])
    sel = (t >= last.t_start_ns) & (t <= last.t_end_ns)
    A, V, X = (np.concatenate([getattr(r, f) for r in cat])[sel]
               for f in ('acceleration', 'velocity', 'displacement'))
    U = np.concatenate([r.force for r in cat])[sel]
    B = np.asarray(desc.incidence())                      # (links, dofs)
    Ufull = np.zeros_like(A)
    for j, d in enumerate(desc.forced):
        Ufull[:, desc.dofs.index(d)] = U[:, j]
    p = last.parameters()
    # The restoring forces need the masses and dampers: m a + B^T (f + c d(delta)/dt) = u.
    # With the true values at hand they are used (the scatter then checks the identified
    # springs independently); otherwise the identified ones, and the legend says so.
    tr = truth or {}
    use_truth = all(f'{d}.m' in tr for d in desc.dofs) and \
        all(f'{lk.name}.c' in tr for lk in desc.links)
    src = tr if use_truth else p
    masses = np.array([src[f'{d}.m'] for d in desc.dofs])
    F = np.linalg.lstsq(B.T, (Ufull - masses * A).T, rcond=None)[0].T
    delta, ddelta = X @ B.T, V @ B.T
    nl = len(desc.links)
    verdict = last.verdict
    params = list(p) if len(ok) > 1 else []
    ncols = min(3, max(nl + 1 if nl < 3 else nl, len(params)))
    rows_top = -(-nl // ncols)
    rows_tr = -(-len(params) // ncols)
    fig = plt.figure(figsize=(4.6 * ncols, 3.4 * (rows_top + rows_tr) + 0.6),
                     layout='constrained')
    gs = fig.add_gridspec(rows_top + rows_tr, ncols)
    scatter_label = ('measured: u - m a - c v (true m, c)' if use_truth else
                     'u - m a - c v with the IDENTIFIED m, c')
    for j, link in enumerate(desc.links):
        ax = fig.add_subplot(gs[j // ncols, j % ncols])
        est = res.links[link.name]
        f_meas = F[:, j] - src[f'{link.name}.c'] * ddelta[:, j]
        d = delta[:, j]
        ax.plot(d, f_meas, '.', ms=2, color='0.6', label=scatter_label)
        grid = np.linspace(d.min(), d.max(), 400)
        spring = link.type
        if all(f'{link.name}.{k}' in tr for k in spring.parameters):
            ax.plot(grid, spring.force(grid, {k: tr[f'{link.name}.{k}']
                                              for k in spring.parameters}),
                    'k-', lw=1.5, label='true')
        if spring.n_knots:                  # the Step-1 series of a spring with knots
            inside = np.abs(grid) <= est.xd
            cols = np.empty((int(np.count_nonzero(inside)), len(est.coefficients)))
            spring.dpe_columns(grid[inside], est.xd, res.order, cols)
            ax.plot(grid[inside], cols @ est.coefficients, 'b--', lw=1.2,
                    label=f'Step-1 series (p = {res.order}, closed form)')
        _, fitted, values = link_models(desc, p)[j]
        ax.plot(grid, fitted.force(grid, values), 'r-.', lw=1.2,
                label=f'identified ({fitted.kind})')
        ax.ticklabel_format(axis='both', style='sci', scilimits=(-2, 3))
        lv = verdict.links(desc)[link.name][0] if verdict is not None else 'no verdict'
        ax.set_title(f'link {link.name}: {lv.replace("_", " ")}', fontsize=10)
        ax.set_xlabel(r'relative displacement $\delta$ [m]')
        ax.set_ylabel('restoring force [N]')
        ax.legend(fontsize=7)
    if nl % ncols:
        # the rest of the links' row: the window's estimates, standard errors and verdicts
        ax = fig.add_subplot(gs[rows_top - 1, nl % ncols:])
        ax.axis('off')
        se_last = last.std_errors()
        lines = [f'window {last.index}: {verdict_text(last)}'[:90], '']
        for k, val in p.items():
            lv, why = verdict.of(k) if verdict is not None else ('?', '')
            unit = desc.unit(k)
            lines.append(f'{k:>6} = {val:.6g} +- {se_last.get(k, math.nan):.2g} {unit}  '
                         f'{lv}' + (f': {why}'[:60] if why else ''))
        ax.text(0.0, 1.0, '\n'.join(lines), va='top', ha='left', family='monospace',
                fontsize=7, transform=ax.transAxes)
    tend = np.array([e.t_end_ns * 1e-9 for e in ok])
    for i, name in enumerate(params):
        ax = fig.add_subplot(gs[rows_top + i // ncols, i % ncols])
        vals = np.array([e.parameters().get(name, np.nan) for e in ok])
        se = np.array([e.std_errors().get(name, np.nan) for e in ok])
        lv = np.array([(e.verdict.of(name)[0] if e.verdict is not None else 'warn')
                       if name in e.parameters() else 'not_identified' for e in ok])
        ax.plot(tend, vals, '-', lw=0.6, color='0.7')
        for level, (marker, color, text) in _LEVEL_STYLE.items():
            m = lv == level
            if m.any():
                ax.errorbar(tend[m], vals[m], yerr=se[m], fmt=marker, ms=4, color=color,
                            capsize=2, lw=0.8, label=text, mfc='none' if level != 'ok' else color)
        if name in tr:
            ax.axhline(tr[name], color='k', lw=1, ls='--', label='truth')
        ax.set_title(name, fontsize=10)
        ax.set_xlabel('window end [s]')
        ax.set_ylabel(f'{name} [{desc.unit(name)}]')
        ax.legend(fontsize=7)
    est_name = getattr(res, 'estimator', 'two_step')
    span = f'{last.t_start_ns * 1e-9:.3f} - {last.t_end_ns * 1e-9:.3f} s'
    title = (f'{bag}: window {last.index} ({span}, {last.n_samples} samples), p = {res.order}, '
             f'estimator {est_name}' + (f'; tracks over {len(ok)} windows (bars: +-1 s.e.)'
                                        if params else ''))
    fig.suptitle(title, fontsize=10)
    panels = [{'title': ax.get_title(), 'xlabel': ax.get_xlabel(), 'ylabel': ax.get_ylabel(),
               'legend': [t.get_text() for t in ax.get_legend().get_texts()]
               if ax.get_legend() else [], 'visible': ax.axison}
              for ax in fig.axes]
    try:
        fig.savefig(path, dpi=110)
    except OSError as e:
        raise CliError(f'--plot: cannot write {path}: {e.strerror}') from None
    finally:
        plt.close(fig)
    return {'title': title, 'panels': panels}


# ------------------------------------------------------------------------------ main
def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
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
    limit_blas_threads(args.blas_threads)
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
    timing: dict = {}
    t0 = time.perf_counter()
    # read, align and identify chunk by chunk (bounded memory), the output as windows finish
    stream = offline.BagStream(args.bag, desc, s, start=args.start, count=args.count,
                               namespace=args.namespace, jobs=args.jobs,
                               blas_threads=args.blas_threads, timing=timing)
    truth = stream.truth or (dict(desc.truth) if desc.truth else None)
    estimates, last = [], None          # WindowSummary per window; the newest identified

    def records():
        nonlocal last
        try:
            for e in stream:
                w = windows_json([e])[0]
                estimates.append(offline.WindowSummary(e, w))
                last = (len(estimates) - 1, e) if e.ok else last
                yield w
        except ValueError as e:         # --start/--count beyond the aligned samples
            raise CliError(str(e)) from None
    choice = None
    if args.compare_springs:
        from pwl_identifier.method.spring_choice import compare_runs, choice_json, choice_table
        choice = compare_runs(aligned_runs(args.bag, desc, s, args.namespace), desc,
                              s['window'], s['hop'], start=args.start, count=args.count,
                              order=s['order'])
    if args.json:
        keys = ('window', 'hop', 'order', 'scheme', 'estimator', 'lowpass_hz', 'denoise')
        doc = {'bag': args.bag, 'settings': {k: s[k] for k in keys},
               'truth': {k: json_number(v) for k, v in truth.items()} if truth else None}
        if args.start is not None:
            doc['settings'].update(window=args.count, hop=args.count, start=args.start)
        if choice is not None:
            doc['spring_choice'] = choice_json(choice)
        offline.write_json_document(sys.stdout, doc, records())
    elif args.jsonl:
        for w in records():
            print(json.dumps(w, allow_nan=False), flush=True)
    else:
        for _w in records():
            pass
        print(table(estimates, truth))
        if choice is not None:
            print(choice_table(choice))
    if args.plot:
        t1 = time.perf_counter()
        if last is not None:            # the newest identified window in full, its samples
            estimates[last[0]] = last[1]
        plot(args.plot, estimates, [stream.last_window] if last else [], desc, truth,
             bag=args.bag)
        timing['plot_s'] = time.perf_counter() - t1
    timing['total_s'] = time.perf_counter() - t0
    if args.timing:
        print(f'{PROG}: ' + ', '.join(f'{k} {v:.3f}' if isinstance(v, float) else f'{k} {v}'
                                      for k, v in timing.items()), file=sys.stderr)
    if stream.truncated:
        raise CliError(stream.truncated)
    if not any(e.ok for e in estimates):
        raise CliError(_nothing_identified(estimates, timing.get('aligned_samples', 0),
                                           args.count if args.start is not None
                                           else s['window']))
    return 0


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
