"""Health reports of the identifier, free of ROS (the node turns them into DiagnosticStatus).

Reports per period:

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
    Whether the node keeps up (:func:`pwl_identifier.ros.load.load_report`): the true lag
    from a sample's own stamp to the publication of the estimate of its window, WARN above a
    limit; ERROR when samples or windows were lost because the node did not keep up, each
    cause named apart from ordinary input gaps (messages never received, a late topic, lost
    messages, windows skipped by the fitting thread).

``spring types``
    Which spring type the data support, per link (:func:`spring_choice_report`): WARN when a
    window supports one the described type does not nest.

Levels follow diagnostic_msgs: OK = 0, WARN = 1, ERROR = 2, STALE = 3.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Mapping

from pwl_identifier.method.spring_choice import nests

__all__ = ['OK', 'WARN', 'ERROR', 'STALE', 'Report', 'format_value',
           'input_report', 'estimate_report', 'spring_choice_report']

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


def format_value(v) -> str:
    """A key value's text: floats to 6 significant digits (``nan`` as such), else ``str``."""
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
    values: dict = {}
    level, reasons = _silence(silent_for, stale_timeout)
    problems = list(problems)
    if problems:
        level = max(level, WARN)
        reasons += _problem_reasons(problems, values)
    stalled = _stall(stats, previous)
    if stalled:
        level = ERROR
        reasons.insert(0, stalled)
    values.update(_input_values(stats, pending, period_ns, silent_for))
    return Report(level, '; '.join(reasons) if reasons else 'receiving', values)


def _silence(silent_for: Mapping[str, float | None],
             stale_timeout: float) -> tuple[int, list[str]]:
    """Level and reasons of the channels never heard (WARN) or silent too long (STALE)."""
    never = [c for c, s in silent_for.items() if s is None]
    if len(never) == len(silent_for):
        return WARN, ['waiting for input on ' + ', '.join(never)]
    level, reasons = OK, []
    if never:
        level = WARN
        reasons.append('no message yet on ' + ', '.join(never))
    stale = {c: s for c, s in silent_for.items() if s is not None and s > stale_timeout}
    if stale:
        level = STALE
        listed = ', '.join(f'{c} silent for {s:.1f} s' for c, s in stale.items())
        reasons.append('stale input: ' + listed)
    return level, reasons


def _stall(stats: Mapping[str, int], previous: Mapping[str, int] | None) -> str | None:
    """The ERROR reason when samples came and were dropped but none aligned since
    ``previous``, else None."""
    if previous is None:
        return None

    def since(key):
        return int(stats.get(key, 0)) - int(previous.get(key, 0))

    received = sum(since(k) for k in stats if k.startswith('samples.'))
    if received > 0 and since('aligned') == 0 and since('dropped') > 0:
        return f'no sample aligned since the last report ({since("dropped")} dropped)'
    return None


def _input_values(stats, pending, period_ns: int, silent_for) -> dict:
    """The key values of the ``input`` status: counters, pending samples, period, silence."""
    values = {k: format_value(v) for k, v in stats.items()}
    if pending:
        values.update({f'pending.{c}': str(n) for c, n in pending.items()})
    values['sample_period_s'] = format_value(period_ns * 1e-9) if period_ns else 'unknown'
    for c, s in silent_for.items():
        values[f'silent_s.{c}'] = 'never received' if s is None else f'{s:.3f}'
    return values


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
    values = {k: format_value(v) for k, v in settings.items()}
    values.update(samples_in_window=str(filled), windows_fitted=str(windows_fitted),
                  windows_failed=str(windows_failed), windows_skipped=str(windows_skipped))
    if not math.isnan(fit_time_max_s):
        values['fit_time_max_ms'] = f'{fit_time_max_s * 1e3:.3f}'
    extra = list(warnings) + _falling_behind(skipped_since, queued, queued_before)
    if last is not None and age_s > stale_after_s:
        extra.append(f'stale estimate: window {last.index} was identified {age_s:.1f} s ago, '
                     f'none since')
    extra += _problem_reasons(_earlier_windows(history, last), values)
    if last is None:
        msg = f'window filling: {filled} of {window} samples'
        return Report(WARN, '; '.join([msg] + extra), values)
    values.update(_window_values(last))
    if last.result is None:
        return Report(ERROR, '; '.join([f'window {last.index} not identified: {last.error}']
                                       + extra), values)
    reasons = _result_reasons(last, values, max_condition, max_order_sensitivity) + extra
    msg = '; '.join(reasons) if reasons else \
        f'identified window {last.index} ({last.n_samples} samples)'
    return Report(WARN if reasons else OK, msg, values)


def _falling_behind(skipped_since: int, queued: int, queued_before: int) -> list[str]:
    """The fitting thread falls behind: windows skipped, or a queue that grows."""
    out = []
    if skipped_since > 0:
        out.append(f'falling behind: {skipped_since} window(s) skipped since the last '
                   f'report (the fits are slower than the hop)')
    if queued > 2 and queued > queued_before:
        out.append(f'falling behind: {queued} windows waiting to be fitted (was '
                   f'{queued_before})')
    return out


def _earlier_windows(history: Iterable, last) -> list:
    """``history`` without a problem of the newest window alone (the status says it)."""
    return [p for p in history if last is None or p[2] > 1 or
            not p[1].startswith(f'window {last.index}:')]


def _window_values(last) -> dict:
    """Which window the status is of: index, time span, samples used, fit time."""
    values = dict(window_index=str(last.index), window_end_s=f'{last.t_end_ns * 1e-9:.9f}',
                  window_start_s=f'{last.t_start_ns * 1e-9:.9f}',
                  samples_used=str(last.n_samples), fit_time_ms=f'{last.fit_time_s * 1e3:.3f}')
    if last.filter_dropped:
        values['samples_left_out_by_filter'] = str(last.filter_dropped)
    return values


def _result_reasons(last, values: dict, max_condition: float,
                    max_order_sensitivity: float) -> list[str]:
    """The key values of an identified window (into ``values``) and its WARN reasons, in the
    order: data-quality gate, link statuses, conditioning, verdict, truncation bias."""
    res = last.result
    reasons = _quality_gate(last, values)
    _fit_values(res, values)
    reasons += _link_statuses(res, values)
    reasons += _conditioning(res, max_condition)
    exact = _estimator_values(res, values)
    reasons += _verdict(last, res, values)
    _noise_values(res, values)
    reasons += _order_sensitivity(res, values, max_order_sensitivity, polished=exact)
    for k, v in last.parameters().items():
        values[k] = format_value(float(v))
    return reasons


def _quality_gate(last, values: dict) -> list[str]:
    """The data-quality gate: the MSE ratio, and a window not trusted."""
    if not math.isnan(getattr(last, 'mse_ratio', math.nan)):
        values['mse_ratio'] = format_value(float(last.mse_ratio))
    if getattr(last, 'suspect', None):
        return [f'window {last.index} not trusted: {last.suspect}']
    return []


def _fit_values(res, values: dict) -> None:
    """MSE (Eq. 26), condition number and FI per link (Eq. 15)."""
    for name in ('mse_percent', 'mse_pwl_percent', 'condition_number'):
        v = getattr(res, name, None)
        if v is not None:
            values[name] = format_value(float(v))
    for link, fi in (getattr(res, 'fitness', {}) or {}).items():
        values[f'FI.{link}'] = format_value(float(fi))


def _link_statuses(res, values: dict) -> list[str]:
    """Each link's Step 2 status; one reason per link whose knot was not identified."""
    reasons = []
    for link, st in (getattr(res, 'status', {}) or {}).items():
        values[f'status.{link}'] = getattr(st, 'code', str(st))
        if not getattr(st, 'ok', True):
            reasons.append(f'knot not excited on link {link}: {st} (reporting {link}.k)'
                           if 'not excited' in str(st) or 'a3' in getattr(st, 'code', '')
                           else f'link {link}: {st} (reporting {link}.k)')
    return reasons


def _conditioning(res, max_condition: float) -> list[str]:
    cond = float(getattr(res, 'condition_number', math.nan))
    if math.isfinite(cond) and cond > max_condition:
        return [f'ill-conditioned: condition number {cond:.3g} > {max_condition:.3g}']
    return []


def _estimator_values(res, values: dict) -> bool:
    """The estimator, the polish's convergence and, for ``exact``, the paper's closed form
    beside it (``two_step.*``); True when the estimate is the exact-basis one."""
    polish = getattr(res, 'polish', None)
    estimator = getattr(res, 'estimator', 'two_step')
    exact = estimator == 'exact' and polish is not None
    values['estimator'] = str(estimator)
    if polish is not None:
        values['polish_converged'] = str(bool(polish.converged))
    if exact:
        for k, v in res.to_dict().items():
            values[f'two_step.{k}'] = format_value(float(v))
    return exact


def _verdict(last, res, values: dict) -> list[str]:
    """The verdict on each parameter; a reason naming (up to three of) those not ok."""
    verdict = getattr(res, 'verdict', None)
    if verdict is None:
        return []
    flagged = []
    for n in last.parameters():
        lv, why = verdict.of(n)
        values[f'verdict.{n}'] = lv if not why else f'{lv}: {why}'
        if lv != 'ok':
            flagged.append((n, lv, why))
    values['trusted'] = str(not flagged)
    if not flagged:
        return []
    shown = '; '.join(f'{n} {lv} ({why})' for n, lv, why in flagged[:3])
    more = f' and {len(flagged) - 3} more' if len(flagged) > 3 else ''
    return [f'untrusted window: {shown}{more}']


def _noise_values(res, values: dict) -> None:
    """The noise levels the estimate allowed for, per channel and name (fraction of the RMS)."""
    noise = (getattr(res, 'extra', None) or {}).get('noise')
    if not noise:
        return
    values['noise_aware'] = str(bool(noise.get('applied')))
    desc = getattr(res, 'description', None)
    for ch in ('displacement', 'velocity', 'acceleration', 'force'):
        names = (desc.forced if ch == 'force' else desc.dofs) if desc is not None else ()
        for name, rel in zip(names, noise.get(f'{ch}_relative', ())):
            values[f'noise.{ch}.{name}'] = format_value(float(rel))


def _order_sensitivity(res, values: dict, max_order_sensitivity: float, *,
                       polished: bool) -> list[str]:
    """The order check's relative moves; a truncation-bias reason for a two-step estimate
    whose parameters move by more than ``max_order_sensitivity`` from order p to p + 2."""
    sens = getattr(res, 'order_sensitivity', None)
    if not sens:
        return []
    name, worst = max(sens.items(), key=lambda kv: kv[1])
    values['order_sensitivity_max'] = format_value(float(worst))
    values['order_sensitivity_parameter'] = name
    for k, v in sens.items():
        values[f'order_sensitivity.{k}'] = format_value(float(v))
    moved = sorted(((v, k) for k, v in sens.items() if v > max_order_sensitivity),
                   reverse=True)
    if polished or not moved:
        return []
    listed = ', '.join(f'{k} ({100 * v:.3g} %)' for v, k in moved[:4])
    more = f' and {len(moved) - 4} more' if len(moved) > 4 else ''
    return [f'truncation bias: {listed}{more} move by more than '
            f'{100 * max_order_sensitivity:g} % from order p to p + 2 (standard '
            f'errors do not cover it; use estimator exact or a window with more '
            f'transient)']


def spring_choice_report(record, described: Mapping[str, str], period_s: float,
                         now: float) -> Report:
    """The ``spring types`` status: which spring type the newest compared window supports per
    link (:class:`pwl_identifier.stream.choice.PeriodicSpringChoice`), WARN when the data
    support a type that the described one does not nest with at least positive evidence
    (e.g. ``asymmetric (offset x0 = ...)`` for a link described as ``pwl``: a sensor offset,
    a preload, a one-sided stop). A window supporting a simpler type (``linear`` for a ``pwl``
    link: the knot not reached) is no contradiction.

    Parameters
    ----------
    record : SpringChoiceRecord or None
        The newest comparison.
    described : mapping
        ``{link: spring type}`` of the description.
    period_s : float
        The node's ``compare_springs_period`` (0: off).
    now : float
        The clock of ``record.at``, s.
    """
    if not period_s > 0:
        return Report(OK, 'off (compare_springs_period is 0)')
    if record is None:
        return Report(OK, 'no window compared yet')
    values = {'compared_window_end_s': format_value(record.t_end_ns * 1e-9),
              'age_s': format_value(float(now - record.at))}
    if record.error is not None:
        return Report(OK, f'the last window compared could not be: {record.error}', values)
    contradict = []
    for link, c in record.choices.items():
        kind = described.get(link, '')
        values[f'{link}.described'] = kind
        values[f'{link}.supported'] = c.chosen
        values[f'{link}.strength'] = c.strength
        values[f'{link}.delta_bic'] = format_value(float(c.delta_bic))
        if c.offset is not None:
            values[f'{link}.offset'] = format_value(float(c.offset))
            values[f'{link}.half_gap'] = format_value(float(c.half_gap))
        if not nests(kind, c.chosen) and c.strength != 'weak':
            contradict.append(f'{c.summary} (described as {kind})')
    if contradict:
        return Report(WARN, 'the data support another spring type: ' + '; '.join(contradict),
                      values)
    if not record.choices:
        return Report(OK, 'no link of a compared type', values)
    return Report(OK, '; '.join(c.summary for c in record.choices.values()), values)
