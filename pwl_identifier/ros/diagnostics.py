"""Health reports of the identifier, free of ROS (the node turns them into DiagnosticStatus).

Two reports per period:

``input``
    The four sample streams: stale (level STALE) or silent topics, publishers with an
    incompatible QoS, rejected messages, NaN/Inf, points lacking their field, duplicates,
    samples stamped far ahead (dropped) or a topic gone on from before its newest
    (resynchronised), time going backwards (window reset), a sample
    rate contradicting the period, a topic offset beyond the tolerance, samples lost on one
    topic, gaps. Every problem since the last report is listed with its count and the samples
    it dropped (``since_report.<kind>``), so nothing between two reports is lost.
``estimate``
    The identification: window filling, the last fit failed (why), a window not trusted (the
    data-quality gate), a link whose knot was not excited (and why), ill-conditioning, the
    windows failed or not trusted since the last report, falling behind, a stale estimate;
    key values MSE (Eq. 26), FI (Eq. 15), condition number, samples used, fit time.
``load``
    Whether the node keeps up (:func:`load_report`): the true lag from a sample's own stamp to
    the publication of the estimate of its window, WARN above a limit; ERROR when samples or
    windows were lost because the node did not keep up, each cause named apart from ordinary
    input gaps (messages never received, a late topic, lost messages, windows
    skipped by the fitting thread).

Levels follow diagnostic_msgs: OK = 0, WARN = 1, ERROR = 2, STALE = 3.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Mapping

__all__ = ['OK', 'WARN', 'ERROR', 'STALE', 'Report', 'input_report', 'estimate_report',
           'load_report', 'LOAD_CAUSES']

OK, WARN, ERROR, STALE = 0, 1, 2, 3

_KIND_TEXT = {
    'bad_message': 'rejected message(s)',
    'missing_names': 'message(s) lacking joints of the description',
    'unknown_names': 'message(s) with unknown joint names (ignored)',
    'nonfinite': 'NaN/Inf samples dropped',
    'missing_field': 'points lacking their field dropped',
    'duplicates': 'duplicated samples dropped',
    'out_of_order': 'out-of-order samples dropped',
    'reset': 'time went backwards: window reset',
    'gaps': 'input gaps',
    'overflow': 'samples dropped waiting for a lagging topic',
    'decode': 'undecodable message(s)',
    'internal': 'internal error',
    'outliers': 'samples stamped far ahead of their topic dropped',
    'resync': 'a topic went on from before its newest sample: resynchronised',
    'rate': 'sample rate contradicts the sample period',
    'offset': 'topic stamps offset beyond the alignment tolerance',
    'unmatched': 'samples missing on another topic dropped',
    'orphans': 'samples without an anchor sample dropped',
    'stale_generation': 'samples of a run before a reset dropped',
    'failed': 'window(s) not identified',
    'suspect': 'window(s) not trusted',
    'qos': 'incompatible QoS: no data from that publisher',
}


@dataclass
class Report:
    """One diagnostic status: ``level``, a one-line ``message`` and key ``values``."""

    level: int
    message: str
    values: dict = field(default_factory=dict)


def _fmt(v) -> str:
    if isinstance(v, float):
        return 'nan' if math.isnan(v) else f'{v:.6g}'
    return str(v)


def _problem_reasons(problems, values: dict) -> list[str]:
    """One reason per kind: ``text (Nx, last: message)``; the samples each kind dropped go to
    ``values['since_report.<kind>']``. Items are ``(kind, message)`` pairs (one each) or
    ``stream.Problem`` (kind, message, count, samples): counts since the last report."""
    counts, samples, last = Counter(), Counter(), {}
    for p in problems:
        kind, msg = p[0], p[1]
        counts[kind] += p[2] if len(p) > 2 else 1
        samples[kind] += p[3] if len(p) > 3 else 0
        last[kind] = msg
    out = []
    for k, n in counts.items():
        out.append(f'{_KIND_TEXT.get(k, k)} ({n}x, last: {last[k]})')
        values[f'since_report.{k}'] = str(samples[k] or n)
    return out


def input_report(stats: Mapping[str, int], problems: Iterable,
                 silent_for: Mapping[str, float | None], stale_timeout: float,
                 pending: Mapping[str, int] | None = None, period_ns: int = 0,
                 previous: Mapping[str, int] | None = None) -> Report:
    """Health of the sample streams over the last period.

    Every problem since the last report is listed with its count (nothing between two reports
    is lost), at WARN; ERROR when samples were received and dropped but none aligned.

    Parameters
    ----------
    stats : mapping
        Cumulative counters (``AlignerStats.as_dict()`` plus anything else to show).
    problems : iterable of (kind, message) or of ``stream.Problem``
        Problems seen since the last report (``SampleAligner.take_problems()``).
    silent_for : mapping of channel to float or None
        Seconds since the last message per channel; None = never received.
    stale_timeout : float
        A channel silent longer than this (s) is stale: level STALE (diagnostic_msgs' level for
        data that stopped coming).
    previous : mapping, optional
        ``stats`` at the last report, to tell what happened since.
    """
    reasons, level = [], OK
    values: dict = {}
    never = [c for c, s in silent_for.items() if s is None]
    stale = {c: s for c, s in silent_for.items() if s is not None and s > stale_timeout}
    if len(never) == len(silent_for):
        level = WARN
        reasons.append('waiting for input on ' + ', '.join(never))
    else:
        if never:
            level = WARN
            reasons.append('no message yet on ' + ', '.join(never))
        if stale:
            level = STALE
            listed = ', '.join(f'{c} silent for {s:.1f} s' for c, s in stale.items())
            reasons.append('stale input: ' + listed)
    problems = list(problems)
    if problems:
        level = max(level, WARN)
        reasons += _problem_reasons(problems, values)
    if previous is not None:
        def since(key):
            return int(stats.get(key, 0)) - int(previous.get(key, 0))
        received = sum(since(k) for k in stats if k.startswith('samples.'))
        if received > 0 and since('aligned') == 0 and since('dropped') > 0:
            level = ERROR
            reasons.insert(0, f'no sample aligned since the last report ({since("dropped")} '
                              f'dropped)')
    values.update({k: _fmt(v) for k, v in stats.items()})
    if pending:
        values.update({f'pending.{c}': str(n) for c, n in pending.items()})
    values['sample_period_s'] = _fmt(period_ns * 1e-9) if period_ns else 'unknown'
    for c, s in silent_for.items():
        values[f'silent_s.{c}'] = 'never received' if s is None else f'{s:.3f}'
    return Report(level, '; '.join(reasons) if reasons else 'receiving', values)


def estimate_report(last, *, filled: int, window: int, windows_fitted: int,
                    windows_failed: int, windows_skipped: int, max_condition: float,
                    settings: Mapping[str, object], fit_time_max_s: float = math.nan,
                    max_order_sensitivity: float = math.inf, history: Iterable = (),
                    skipped_since: int = 0, queued: int = 0, queued_before: int = 0,
                    age_s: float = math.nan, stale_after_s: float = math.inf,
                    warnings: Iterable[str] = ()) -> Report:
    """Health of the identification.

    Parameters
    ----------
    last : WindowEstimate or None
        The newest window's estimate (None before the first full window).
    filled, window : int
        Samples in the window now, and its size.
    max_condition : float
        A window whose (scaled) condition number exceeds this is reported ill-conditioned.
    settings : mapping
        window, hop, order, scheme, estimator, lowpass_hz (shown as values).
    max_order_sensitivity : float
        With the order check on, a published two-step estimate that moves by more than this
        (relative) from order p to p + 2 is reported biased by the truncation of the series.
    history : iterable of ``stream.Problem``
        What happened to the windows since the last report (kinds ``failed``, ``suspect``):
        each is reported (WARN) even when a later window was fine.
    skipped_since, queued, queued_before : int
        Windows skipped since the last report; windows waiting to be fitted now and at the
        last report: a node falling behind is reported (WARN).
    age_s, stale_after_s : float
        Seconds since the newest window was identified; older than ``stale_after_s`` is a
        stale estimate (WARN).
    warnings : iterable of str
        Further problems to report at WARN (e.g. from the ROS graph).
    """
    values = {k: _fmt(v) for k, v in settings.items()}
    values.update(samples_in_window=str(filled), windows_fitted=str(windows_fitted),
                  windows_failed=str(windows_failed), windows_skipped=str(windows_skipped))
    if not math.isnan(fit_time_max_s):
        values['fit_time_max_ms'] = f'{fit_time_max_s * 1e3:.3f}'
    extra = list(warnings)
    if skipped_since > 0:
        extra.append(f'falling behind: {skipped_since} window(s) skipped since the last '
                     f'report (the fits are slower than the hop)')
    if queued > 2 and queued > queued_before:
        extra.append(f'falling behind: {queued} windows waiting to be fitted (was '
                     f'{queued_before})')
    if last is not None and age_s > stale_after_s:
        extra.append(f'stale estimate: window {last.index} was identified {age_s:.1f} s ago, '
                     f'none since')
    history = [p for p in history if last is None or p[2] > 1 or
               not p[1].startswith(f'window {last.index}:')]      # not the newest alone
    extra += _problem_reasons(history, values)
    if last is None:
        msg = f'window filling: {filled} of {window} samples'
        return Report(WARN, '; '.join([msg] + extra), values)
    values.update(window_index=str(last.index), window_end_s=f'{last.t_end_ns * 1e-9:.9f}',
                  window_start_s=f'{last.t_start_ns * 1e-9:.9f}',
                  samples_used=str(last.n_samples), fit_time_ms=f'{last.fit_time_s * 1e3:.3f}')
    if last.filter_dropped:
        values['samples_left_out_by_filter'] = str(last.filter_dropped)
    if last.result is None:
        return Report(ERROR, '; '.join([f'window {last.index} not identified: {last.error}']
                                       + extra), values)
    res = last.result
    reasons, level = [], OK
    if not math.isnan(getattr(last, 'mse_ratio', math.nan)):
        values['mse_ratio'] = _fmt(float(last.mse_ratio))
    if getattr(last, 'suspect', None):
        level = WARN
        reasons.append(f'window {last.index} not trusted: {last.suspect}')
    for name in ('mse_percent', 'mse_pwl_percent', 'condition_number'):
        v = getattr(res, name, None)
        if v is not None:
            values[name] = _fmt(float(v))
    for link, fi in (getattr(res, 'fitness', {}) or {}).items():
        values[f'FI.{link}'] = _fmt(float(fi))
    for link, st in (getattr(res, 'status', {}) or {}).items():
        values[f'status.{link}'] = getattr(st, 'code', str(st))
        if not getattr(st, 'ok', True):
            level = WARN
            reasons.append(f'knot not excited on link {link}: {st} (reporting {link}.k)'
                           if 'not excited' in str(st) or 'a3' in getattr(st, 'code', '')
                           else f'link {link}: {st} (reporting {link}.k)')
    cond = float(getattr(res, 'condition_number', math.nan))
    if math.isfinite(cond) and cond > max_condition:
        level = WARN
        reasons.append(f'ill-conditioned: condition number {cond:.3g} > {max_condition:.3g}')
    polish = getattr(res, 'polish', None)
    estimator = getattr(res, 'estimator', 'two_step')
    exact = estimator == 'exact' and polish is not None
    values['estimator'] = str(estimator)
    if polish is not None:
        values['polish_converged'] = str(bool(polish.converged))
    if exact:
        # the paper's closed form beside the exact-basis estimate
        for k, v in res.to_dict().items():
            values[f'two_step.{k}'] = _fmt(float(v))
    verdict = getattr(res, 'verdict', None)
    if verdict is not None:
        names = list(last.parameters())
        flagged = []
        for n in names:
            lv, why = verdict.of(n)
            values[f'verdict.{n}'] = lv if not why else f'{lv}: {why}'
            if lv != 'ok':
                flagged.append((n, lv, why))
        values['trusted'] = str(not flagged)
        if flagged:
            level = WARN
            shown = '; '.join(f'{n} {lv} ({why})' for n, lv, why in flagged[:3])
            more = f' and {len(flagged) - 3} more' if len(flagged) > 3 else ''
            reasons.append(f'untrusted window: {shown}{more}')
    noise = (getattr(res, 'extra', None) or {}).get('noise')
    if noise:
        values['noise_aware'] = str(bool(noise.get('applied')))
        desc = getattr(res, 'description', None)
        for ch in ('displacement', 'velocity', 'acceleration', 'force'):
            names = (desc.forced if ch == 'force' else desc.dofs) if desc is not None else ()
            for name, rel in zip(names, noise.get(f'{ch}_relative', ())):
                values[f'noise.{ch}.{name}'] = _fmt(float(rel))    # fraction of the RMS
    sens = getattr(res, 'order_sensitivity', None)
    if sens:
        name, worst = max(sens.items(), key=lambda kv: kv[1])
        values['order_sensitivity_max'] = _fmt(float(worst))
        values['order_sensitivity_parameter'] = name
        for k, v in sens.items():
            values[f'order_sensitivity.{k}'] = _fmt(float(v))
        polished = exact
        moved = sorted(((v, k) for k, v in sens.items() if v > max_order_sensitivity),
                       reverse=True)
        if not polished and moved:
            level = WARN
            listed = ', '.join(f'{k} ({100 * v:.3g} %)' for v, k in moved[:4])
            more = f' and {len(moved) - 4} more' if len(moved) > 4 else ''
            reasons.append(f'truncation bias: {listed}{more} move by more than '
                           f'{100 * max_order_sensitivity:g} % from order p to p + 2 (standard '
                           f'errors do not cover it; use estimator exact or a window with more '
                           f'transient)')
    for k, v in last.parameters().items():
        values[k] = _fmt(float(v))
    if extra:
        level = max(level, WARN)
        reasons += extra
    msg = '; '.join(reasons) if reasons else \
        f'identified window {last.index} ({last.n_samples} samples)'
    return Report(level, msg, values)


#: causes of losses for want of speed (``load_report``'s ``losses``): kind -> text
LOAD_CAUSES = {
    'never_received': 'messages never received (rmw message-lost event): the writer gave them '
                      'up before a repair got through (a lossy link, or a writer history '
                      'shorter than the repair takes) or the reader queue overflowed',
    'late_topic': 'late topic: samples dropped waiting for a topic that arrives late',
    'lost_messages': 'lost messages: gaps in the publication sequence (messages that never '
                     'reached the callback: the reader queue overflowed or the transport lost '
                     'them)',
    'skipped_windows': 'windows skipped: the fitting thread fell behind',
}
#: a lag beyond this (s), or a sample stamped this far ahead, is a clock mismatch, not load
CLOCK_MISMATCH_S = 3600.0


def _percentile(sorted_values, q: float) -> float:
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def load_report(lags_s: Iterable[float], *, max_lag_s: float,
                pending_lag_s: float = math.nan, input_lag_s: float = math.nan,
                losses: Mapping[str, tuple] | None = None,
                skipped_by_design: bool = False, clock_offset_s: float = math.nan) -> Report:
    """Whether the node keeps up with its input, over the last period.

    Parameters
    ----------
    lags_s : iterable of float
        True lags of the estimates published since the last report: the node's clock at
        publication minus the stamp of the window's newest sample, s (it includes the wait in
        the DDS reader queue, the alignment and the fit).
    max_lag_s : float
        A lag above this (s) is reported (WARN): the node falls behind its input.
    pending_lag_s : float
        Age (same clock) of the oldest window completed and not yet published, s: a fit slower
        than the input shows here before its estimate comes out.
    input_lag_s : float
        Largest lag of a message's newest sample at its callback since the last report, s (the
        DDS queue wait alone).
    losses : mapping of kind to (count, samples, message), optional
        Losses for want of speed since the last report, kinds of :data:`LOAD_CAUSES`: ERROR.
    skipped_by_design : bool
        Skipped windows were asked for (``latest_only``): WARN, not ERROR.

    clock_offset_s : float
        The smallest (node clock - newest sample stamp) of any message at its callback. Beyond
        :data:`CLOCK_MISMATCH_S` either way the stamps are not in the node's clock (a simulator
        starting at t = 0, a bag replayed without ``/clock``): every lag is then measured from
        that least-delayed message (a lower bound of the true lag), and the values say so.
    """
    lags = sorted(float(v) for v in lags_s if math.isfinite(v))
    values = {'lag_limit_s': _fmt(float(max_lag_s)), 'estimates_since_report': str(len(lags))}
    if math.isfinite(clock_offset_s) and abs(clock_offset_s) > CLOCK_MISMATCH_S:
        # stamps in another time base: lags from the least-delayed message instead
        lags = [v - clock_offset_s for v in lags]
        pending_lag_s -= clock_offset_s
        input_lag_s -= clock_offset_s
        values['clock_offset_s'] = f'{clock_offset_s:.9g}'
        values['lag_reference'] = ('the least-delayed message (sample stamps are not in this '
                                   "node's clock)")
    else:
        values['lag_reference'] = "the sample stamps (this node's clock)"
    if lags:
        values.update(lag_ms_p50=f'{_percentile(lags, 0.5) * 1e3:.3f}',
                      lag_ms_p99=f'{_percentile(lags, 0.99) * 1e3:.3f}',
                      lag_ms_max=f'{lags[-1] * 1e3:.3f}')
    for key, v in (('pending_lag_ms', pending_lag_s), ('input_lag_ms_max', input_lag_s)):
        if math.isfinite(v):
            values[key] = f'{v * 1e3:.3f}'
    level, reasons, errors = OK, [], []
    over = [(name, v) for name, v in (('estimate lag', lags[-1] if lags else math.nan),
                                      ('oldest unpublished window', pending_lag_s),
                                      ('input lag', input_lag_s))
            if math.isfinite(v) and v > max_lag_s]
    if over:
        level = WARN
        listed = ', '.join(f'{name} {v:.3g} s' for name, v in over)
        reasons.append(f'falling behind the input: {listed} > {max_lag_s:.3g} s '
                       f'(max_lag_windows)')
    for kind, item in (losses or {}).items():
        item = tuple(item)
        count, samples, message = item + (0, 0, '')[len(item):]
        if not count:
            continue
        text = LOAD_CAUSES.get(kind, kind)
        design = kind == 'skipped_windows' and skipped_by_design
        level = max(level, WARN if design else ERROR)
        what = f'{count}x' + (f', {samples} samples' if samples else '')
        (reasons if design else errors).append(
            f'{text} ({what}' + (f', last: {message}' if message else '')
            + (', latest_only is on' if design else '') + ')')
        values[f'lost_since_report.{kind}'] = str(samples or count)
    reasons = errors + reasons
    msg = '; '.join(reasons) if reasons else 'keeping up' + (
        f' (lag p99 {_percentile(lags, 0.99) * 1e3:.3g} ms)' if lags else '')
    return Report(level, msg, values)
