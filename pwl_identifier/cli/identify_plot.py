"""The figure of ``pwl_identify --plot``: one panel per link, a summary, the parameter tracks.

For the last identified window, the restoring force of every link against its relative
displacement with the exact (true), polynomial (the Step-1 Legendre series) and identified
curves (the paper's Figs 5, 6, 10-12); beside them the window's estimates, standard errors and
verdicts; with more than one window, every parameter's track over the windows with +-1
standard-error bars, marked by verdict. :func:`pwl_identifier.cli.identify.plot` calls
:func:`draw` and saves the figure.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pwl_identifier.method.lsq import link_models

__all__ = ['draw']

#: verdict level -> (marker, colour, legend text) of the tracks
LEVEL_STYLE = {'ok': ('o', 'C0', 'ok'), 'warn': ('s', 'C1', 'warn'),
               'not_identified': ('x', 'C3', 'not identified')}


@dataclass
class _LinkForces:
    """The last window's samples per link: relative displacement ``delta`` [m] and velocity
    ``ddelta`` [m/s] (samples x links), the force of spring and damper ``force`` [N], and the
    masses and dampings ``values`` it was computed with (``use_truth``: the true ones)."""

    delta: np.ndarray
    ddelta: np.ndarray
    force: np.ndarray
    values: dict
    use_truth: bool


def _link_forces(last, runs, desc, truth: dict) -> _LinkForces:
    """m a + B^T (f + c d(delta)/dt) = u solved for the link forces over the last window.

    The restoring forces need the masses and dampers: with the true values at hand they are
    used (the scatter then checks the identified springs independently); otherwise the
    identified ones, and the legend says so.
    """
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
    use_truth = all(f'{d}.m' in truth for d in desc.dofs) and \
        all(f'{lk.name}.c' in truth for lk in desc.links)
    values = truth if use_truth else last.parameters()
    masses = np.array([values[f'{d}.m'] for d in desc.dofs])
    F = np.linalg.lstsq(B.T, (Ufull - masses * A).T, rcond=None)[0].T
    return _LinkForces(X @ B.T, V @ B.T, F, values, use_truth)


def _layout(n_links: int, n_tracks: int):
    """Columns, rows of link panels and rows of track panels of the figure's grid."""
    ncols = min(3, max(n_links + 1 if n_links < 3 else n_links, n_tracks))
    return ncols, -(-n_links // ncols), -(-n_tracks // ncols)


def _link_panel(ax, j: int, link, desc, last, forces: _LinkForces, truth: dict) -> None:
    """Force against displacement of link ``j``: measured, true, Step-1 series, identified."""
    res = last.result
    f_meas = forces.force[:, j] - forces.values[f'{link.name}.c'] * forces.ddelta[:, j]
    d = forces.delta[:, j]
    ax.plot(d, f_meas, '.', ms=2, color='0.6',
            label=('measured: u - m a - c v (true m, c)' if forces.use_truth else
                   'u - m a - c v with the IDENTIFIED m, c'))
    grid = np.linspace(d.min(), d.max(), 400)
    spring = link.type
    if all(f'{link.name}.{k}' in truth for k in spring.parameters):
        ax.plot(grid, spring.force(grid, {k: truth[f'{link.name}.{k}']
                                          for k in spring.parameters}),
                'k-', lw=1.5, label='true')
    if spring.n_knots:                  # the Step-1 series of a spring with knots
        est = res.links[link.name]
        inside = np.abs(grid) <= est.xd
        cols = np.empty((int(np.count_nonzero(inside)), len(est.coefficients)))
        spring.dpe_columns(grid[inside], est.xd, res.order, cols)
        ax.plot(grid[inside], cols @ est.coefficients, 'b--', lw=1.2,
                label=f'Step-1 series (p = {res.order}, closed form)')
    _, fitted, values = link_models(desc, last.parameters())[j]
    ax.plot(grid, fitted.force(grid, values), 'r-.', lw=1.2,
            label=f'identified ({fitted.kind})')
    ax.ticklabel_format(axis='both', style='sci', scilimits=(-2, 3))
    lv = last.verdict.links(desc)[link.name][0] if last.verdict is not None else 'no verdict'
    ax.set_title(f'link {link.name}: {lv.replace("_", " ")}', fontsize=10)
    ax.set_xlabel(r'relative displacement $\delta$ [m]')
    ax.set_ylabel('restoring force [N]')
    ax.legend(fontsize=7)


def _summary_panel(ax, last, desc, headline: str) -> None:
    """The rest of the links' row: the window's estimates, standard errors and verdicts."""
    ax.axis('off')
    verdict = last.verdict
    se_last = last.std_errors()
    lines = [f'window {last.index}: {headline}'[:90], '']
    for k, val in last.parameters().items():
        lv, why = verdict.of(k) if verdict is not None else ('?', '')
        lines.append(f'{k:>6} = {val:.6g} +- {se_last.get(k, math.nan):.2g} {desc.unit(k)}  '
                     f'{lv}' + (f': {why}'[:60] if why else ''))
    ax.text(0.0, 1.0, '\n'.join(lines), va='top', ha='left', family='monospace',
            fontsize=7, transform=ax.transAxes)


def _level(e, name: str) -> str:
    if name not in e.parameters():
        return 'not_identified'
    return e.verdict.of(name)[0] if e.verdict is not None else 'warn'


def _track_panel(ax, name: str, ok, desc, truth: dict) -> None:
    """One parameter over the identified windows, +-1 standard error, marked by verdict."""
    tend = np.array([e.t_end_ns * 1e-9 for e in ok])
    vals = np.array([e.parameters().get(name, np.nan) for e in ok])
    se = np.array([e.std_errors().get(name, np.nan) for e in ok])
    lv = np.array([_level(e, name) for e in ok])
    ax.plot(tend, vals, '-', lw=0.6, color='0.7')
    for level, (marker, color, text) in LEVEL_STYLE.items():
        m = lv == level
        if m.any():
            ax.errorbar(tend[m], vals[m], yerr=se[m], fmt=marker, ms=4, color=color,
                        capsize=2, lw=0.8, label=text, mfc='none' if level != 'ok' else color)
    if name in truth:
        ax.axhline(truth[name], color='k', lw=1, ls='--', label='truth')
    ax.set_title(name, fontsize=10)
    ax.set_xlabel('window end [s]')
    ax.set_ylabel(f'{name} [{desc.unit(name)}]')
    ax.legend(fontsize=7)


def _title(bag: str, last, n_tracked: int) -> str:
    res = last.result
    span = f'{last.t_start_ns * 1e-9:.3f} - {last.t_end_ns * 1e-9:.3f} s'
    return (f'{bag}: window {last.index} ({span}, {last.n_samples} samples), p = {res.order}, '
            f'estimator {getattr(res, "estimator", "two_step")}'
            + (f'; tracks over {n_tracked} windows (bars: +-1 s.e.)' if n_tracked else ''))


def _panel_facts(fig) -> list:
    """Every panel's title, axis labels, legend texts and visibility (for checks)."""
    return [{'title': ax.get_title(), 'xlabel': ax.get_xlabel(), 'ylabel': ax.get_ylabel(),
             'legend': [t.get_text() for t in ax.get_legend().get_texts()]
             if ax.get_legend() else [], 'visible': ax.axison}
            for ax in fig.axes]


def draw(plt, ok, runs, desc, truth: dict | None, bag: str, headline: str):
    """Draw the figure of the identified windows ``ok`` (the last one in full, its samples in
    ``runs``) with ``matplotlib.pyplot`` ``plt``; ``headline``: the last window's verdict line.

    Returns
    -------
    fig : matplotlib.figure.Figure
    facts : dict
        The figure's title and its panels' titles, axis labels and legends.
    """
    last = ok[-1]
    truth = truth or {}
    forces = _link_forces(last, runs, desc, truth)
    nl = len(desc.links)
    tracks = list(last.parameters()) if len(ok) > 1 else []
    ncols, rows_top, rows_tr = _layout(nl, len(tracks))
    fig = plt.figure(figsize=(4.6 * ncols, 3.4 * (rows_top + rows_tr) + 0.6),
                     layout='constrained')
    gs = fig.add_gridspec(rows_top + rows_tr, ncols)
    for j, link in enumerate(desc.links):
        _link_panel(fig.add_subplot(gs[j // ncols, j % ncols]), j, link, desc, last, forces,
                    truth)
    if nl % ncols:
        _summary_panel(fig.add_subplot(gs[rows_top - 1, nl % ncols:]), last, desc, headline)
    for i, name in enumerate(tracks):
        _track_panel(fig.add_subplot(gs[rows_top + i // ncols, i % ncols]), name, ok, desc,
                     truth)
    title = _title(bag, last, len(ok) if tracks else 0)
    fig.suptitle(title, fontsize=10)
    return fig, {'title': title, 'panels': _panel_facts(fig)}
