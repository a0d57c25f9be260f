"""Identify a bag read whole, and the JSON records of window estimates.

:func:`identify_bag` reads every sample of a bag, aligns them with the node's
:class:`~pwl_identifier.stream.align.SampleAligner` and identifies window by window: the reference
path that :class:`pwl_identifier.io.offline.BagStream` (what ``pwl_identify`` and
``pwl_fleet`` run, with bounded memory) is tested against, and the one that keeps the aligned
runs for a plot or a model comparison. :func:`windows_json` gives the records ``pwl_identify
--json`` prints and ``pwl_fleet`` tabulates.
"""
from __future__ import annotations

import math
import time

import numpy as np

from pwl_identifier.stream.align import SampleAligner
from pwl_identifier.io.bag import read_samples
from pwl_identifier.contract import DEFAULTS, SettingsError, topics_for
from pwl_identifier.errors import InputError
from pwl_identifier.method.system import SystemDescription
from pwl_identifier.stream.windows import WindowedIdentifier

__all__ = ['align', 'aligned_runs', 'check_names', 'estimate_mse', 'identify_bag',
           'json_number', 'windows_json']


def check_names(samples, desc: SystemDescription, channels) -> None:
    for ch in channels:
        ts = samples[ch]
        want = desc.forced if ch == 'force' else desc.dofs
        missing = [d for d in want if d not in ts.names]
        if missing:
            raise InputError(f"DOF names on {ts.topic} ({', '.join(ts.names) or 'none'}) do not "
                             f"match the description: missing {', '.join(missing)}")


def align(samples, desc: SystemDescription, channels, period_ns=None,
          tolerance=DEFAULTS['align_tolerance'], block: int = 20000):
    """Feed whole-bag arrays through the node's :class:`SampleAligner`, in time order.

    Returns a list of :class:`AlignedSamples` (runs split where time went backwards) and the
    aligner (its ``stats``).
    """
    al = SampleAligner(desc, sample_period_ns=period_ns, tolerance=tolerance,
                       max_pending=max(DEFAULTS['max_pending'], 4 * block))
    anchor = samples[channels[0]].times_ns
    pos = {c: 0 for c in channels}
    out = []
    edges = list(anchor[block - 1::block]) + [None]
    for edge in edges:
        for c in channels:
            ts = samples[c]
            t = ts.times_ns
            end = t.shape[0] if edge is None else int(np.searchsorted(t, edge, side='right'))
            if end > pos[c]:
                got = al.push(c, t[pos[c]:end], ts.names, ts.values[pos[c]:end])
                if len(got) or got.reset:
                    out.append(got)
                pos[c] = end
    got = al.flush()
    if len(got) or got.reset:
        out.append(got)
    return out, al


def aligned_runs(bag, desc, settings, namespace):
    """The bag's aligned runs (for ``--compare-springs``)."""
    channels = topics_for(desc)
    samples = read_samples(bag, channels, namespace=namespace)
    check_names(samples, desc, channels)
    rate = settings['sample_rate_hz']
    period = int(round(1e9 / rate)) if rate > 0 else None
    return align(samples, desc, channels, period, settings['align_tolerance'])[0]


def identify_bag(bag: str, desc: SystemDescription, settings: dict, *, start=None, count=None,
                 namespace=None, timing: dict | None = None):
    """Read, align and identify a bag; returns ``(estimates, samples, aligned)``.

    ``estimates`` are :class:`pwl_identifier.stream.windows.WindowEstimate` in window order.
    """
    tm = timing if timing is not None else {}
    t0 = time.perf_counter()
    channels = topics_for(desc)
    samples = read_samples(bag, channels, namespace=namespace)
    tm['read_s'] = time.perf_counter() - t0
    tm.update({f'read_{k}': v for k, v in samples.timing.items()})
    check_names(samples, desc, channels)
    rate = settings['sample_rate_hz']
    period = int(round(1e9 / rate)) if rate > 0 else None
    t1 = time.perf_counter()
    runs, al = align(samples, desc, channels, period, settings['align_tolerance'])
    tm['align_s'] = time.perf_counter() - t1
    n_aligned = sum(len(r) for r in runs)
    if n_aligned == 0:
        raise InputError(f'{bag}: no sample is present on every topic at the same time '
                         f'(aligner: {al.stats.as_dict()})')
    t2 = time.perf_counter()
    kw = dict(order=settings['order'], scheme=settings['scheme'],
              estimator=settings['estimator'],
              lowpass_hz=settings['lowpass_hz'], sample_rate_hz=rate,
              order_check=settings['order_check'], denoise=settings['denoise'])
    estimates = []
    if start is not None:
        cat = [r for r in runs if len(r)]
        t = np.concatenate([r.t_ns for r in cat])
        if start + count > t.shape[0]:
            raise InputError(f'--start {start} --count {count} needs {start + count} aligned '
                             f'samples, the bag has {t.shape[0]}')
        sl = slice(start, start + count)
        try:
            wi = WindowedIdentifier(desc, window=count, hop=count, **kw)
        except SettingsError as e:
            raise InputError(f'invalid setting {e}') from None
        estimates = wi.push(t[sl], *(np.concatenate([getattr(r, f) for r in cat])[sl]
                                     for f in ('acceleration', 'velocity', 'displacement',
                                               'force')))
    else:
        wi = WindowedIdentifier(desc, window=settings['window'], hop=settings['hop'], **kw)
        for r in runs:
            estimates.extend(wi.push(r.t_ns, r.acceleration, r.velocity, r.displacement,
                                     r.force, reset=r.reset))
    tm['identify_s'] = time.perf_counter() - t2
    tm['windows'] = len(estimates)
    tm['aligned_samples'] = n_aligned
    tm['aligner_dropped'] = al.stats.dropped
    return estimates, samples, runs


# ------------------------------------------------------------------------------ output
def json_number(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def windows_json(estimates) -> list:
    """The JSON records (``pwl_identify --json``'s ``windows``) of window estimates."""
    return [_window_record(e) for e in estimates]


def _window_record(e) -> dict:
    w = {'index': e.index, 't_start': e.t_start_ns * 1e-9, 't_end': e.t_end_ns * 1e-9,
         'n_samples': e.n_samples}
    if e.ok:
        w.update(_fit_record(e))
    else:
        w.update(parameters={}, std_errors={}, status={}, mse_percent=None, error=e.error)
    return w


def _fit_record(e) -> dict:
    """What a fitted window's record says: the estimate, its verdict, both steps' numbers."""
    r = e.result
    w = {'parameters': {k: json_number(v) for k, v in e.parameters().items()},
         'std_errors': {k: json_number(v) for k, v in e.std_errors().items()},
         'status': {k: s.code for k, s in r.status.items()},
         'mse_percent': json_number(estimate_mse(r)),
         'mse_series_percent': json_number(r.mse_percent),
         'estimator': getattr(r, 'estimator', 'two_step'),
         'trusted': e.trusted}
    v = e.verdict
    if v is not None:
        w['verdict'] = {k: dict(zip(('level', 'reason'), v.of(k))) for k in e.parameters()}
        w['not_identified'] = {k: v.of(k)[1] for k, (lv, _) in v.parameters.items()
                               if lv == 'not_identified' and k not in e.parameters()}
    w['two_step'] = {k: json_number(x) for k, x in r.to_dict().items()}
    w['two_step_std_errors'] = {k: json_number(x) for k, x in r.std_errors.items()}
    if r.polish is not None:
        w['exact'] = {'converged': bool(r.polish.converged),
                      'iterations': r.polish.iterations,
                      'seeds': dict(r.polish.seeds),
                      'mse_percent': json_number(r.polish.mse_percent)}
    if r.order_sensitivity is not None:
        w['order_sensitivity'] = {k: json_number(v) for k, v in r.order_sensitivity.items()}
    if 'noise' in r.extra:
        w['noise'] = r.extra['noise']
    return w


def estimate_mse(r) -> float:
    """Eq. (26) of the reported estimate's model (the exact PWL model, or the series)."""
    if getattr(r, 'estimator', 'two_step') == 'exact' and r.polish is not None:
        return r.polish.mse_percent
    return r.mse_percent
