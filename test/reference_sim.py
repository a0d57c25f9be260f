"""An independent reference integration for the math tests (scipy's DOP853, tight tolerances).

Deliberately not pwl_sim: the library's accuracy tests must not depend on the simulator they
will later be used to check. Acceleration is computed from the equation of motion at each sample,
so the data satisfy Eq. (22) to rounding.
"""
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from pwl_identifier import SampleData, SystemDescription, load_description
from pwl_identifier.method.asymmetric import hinge_form

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def _truth_arrays(desc: SystemDescription):
    """Masses and dampers as arrays, the spring force of every link (its spring type's
    ``f(delta)`` at its true parameters) and its pieces (breakpoints, slopes, offsets), from
    the truth."""
    tr = desc.require_truth()
    m = np.array([tr[f'{d}.m'] for d in desc.dofs])
    c = np.array([tr[f'{lk.name}.c'] for lk in desc.links])
    springs = [(lk.type, {k: tr[f'{lk.name}.{k}'] for k in lk.type.parameters})
               for lk in desc.links]

    def spring_force(delta):
        return np.stack([s.force(d, p) for d, (s, p) in zip(delta, springs)])
    return m, c, spring_force, [s.pieces(p) for s, p in springs]


def simulate_reference(desc: SystemDescription, duration, rate_hz, amplitude, frequency,
                       rtol=1e-11, atol=1e-14, max_step=None, force=None):
    """Harmonic force ``amplitude sin(2 pi frequency t)`` at the first forced DOF, from rest
    (or ``force(t)``, N, when given); steps of at most ``max_step`` (default a quarter
    sample)."""
    B, D = desc.incidence(), desc.n_dofs
    m, c, spring_force, _ = _truth_arrays(desc)
    fi = desc.dof_index(desc.forced[0])
    if force is None:
        def force(t):
            return amplitude * np.sin(2 * np.pi * frequency * t)

    def acc(t, x, v):
        f = c[:, None] * (B @ v) + spring_force(B @ x)
        u = np.zeros_like(x)
        u[fi] = force(t)
        return (u - B.T @ f) / m[:, None]

    def rhs(t, y):
        y = y.reshape(2 * D, -1)
        return np.concatenate([y[D:], acc(t, y[:D], y[D:])]).ravel()

    t = np.arange(int(round(duration * rate_hz))) / rate_hz
    sol = solve_ivp(rhs, (0.0, t[-1]), np.zeros(2 * D), t_eval=t, method='DOP853', rtol=rtol,
                    atol=atol, max_step=0.25 / rate_hz if max_step is None else max_step)
    X, V = sol.y[:D], sol.y[D:]
    A = acc(t, X, V)
    return t, X.T.copy(), V.T.copy(), A.T.copy(), force(t)[:, None]


@lru_cache(maxsize=None)
def paper_case(name, c=None):
    """(desc, SampleData of the paper's window, full arrays) for 'sdof' (Sec. 5.1) or 'mdof3'."""
    if name == 'sdof':
        desc = load_description(CONFIG / 'sdof_paper.yaml')
        t, X, V, A, U = simulate_reference(desc, 4.0, 1000.0, 600.0, 60.0)
        window = slice(2000, 3000)
    else:
        desc = load_description(CONFIG / 'mdof3_paper.yaml')
        if c is not None:
            truth = dict(desc.truth)
            truth.update({f'{lk.name}.c': c for lk in desc.links})
            desc = SystemDescription(desc.dofs, desc.links, desc.forced, truth)
        t, X, V, A, U = simulate_reference(desc, 10.0, 500.0, 40.0, 2.5)
        window = slice(501, 1501)
    data = SampleData(A[window], V[window], X[window], U[window], t[window])
    return desc, data


def multisine(frequencies, amplitude_rms, seed=0):
    """A random-phase multisine ``sum_j a sin(2 pi f_j t + phi_j)`` with the given RMS (N)."""
    f = np.asarray(frequencies, dtype=float)
    phi = np.random.default_rng(seed).uniform(0, 2 * np.pi, f.shape[0])
    a = amplitude_rms * np.sqrt(2.0 / f.shape[0])

    def force(t):
        t = np.asarray(t, dtype=float)
        return a * np.sin(2 * np.pi * f * t[..., None] + phi).sum(-1)
    return force


def simulate_located(desc: SystemDescription, duration, rate_hz, forces, rtol=1e-12):
    """DOP853 with every knot crossing located (an event per knot; the integration restarts
    there), so that each step integrates a smooth, linear vector field.

    ``forces``: {dof name: callable f(t) -> N}. Returns ``(t, X, V, A, U)`` (U in the order of
    ``desc.forced``); the acceleration comes from the equation of motion at every sample.
    """
    B, D = desc.incidence(), desc.n_dofs
    m, c, spring_force, pieces = _truth_arrays(desc)
    fidx = [desc.dof_index(d) for d in forces]
    ffun = list(forces.values())

    def u_at(t):
        t = np.asarray(t, dtype=float)
        u = np.zeros((D,) + t.shape)
        for i, f in zip(fidx, ffun):
            u[i] = f(t)
        return u

    def spring_region(delta, region):
        # region: the piece of every link's force (between its breakpoints): its affine force
        return np.array([pieces[j][1][r] * d + pieces[j][2][r]
                         for j, (d, r) in enumerate(zip(delta, region))])

    def region_of(delta, ddelta):
        r = []
        for (breaks, _, _), d, dd in zip(pieces, delta.tolist(), ddelta.tolist()):
            i = int(np.searchsorted(breaks, d, side='left'))
            # on a breakpoint, the piece the motion enters
            for j, b in enumerate(breaks):
                if np.isclose(d, b, rtol=1e-12, atol=0):
                    i = j + 1 if dd > 0 else j
            r.append(i)
        return r

    t_eval = np.arange(int(round(duration * rate_hz))) / rate_hz
    y = np.zeros(2 * D)
    t0 = 0.0
    Y = np.empty((2 * D, t_eval.shape[0]))
    done = 0

    while done < t_eval.shape[0]:
        d0, dd0 = B @ y[:D], B @ y[D:]
        region = region_of(d0, dd0)

        def rhs(t, yy, region=region):
            x, v = yy[:D], yy[D:]
            f = c * (B @ v) + spring_region(B @ x, region)
            return np.concatenate([v, (u_at(t) - B.T @ f) / m])

        events = []
        for lk, (breaks, _, _) in enumerate(pieces):
            for b in breaks:
                def ev(t, yy, lk=lk, b=b):
                    return (B[lk] @ yy[:D]) - b
                ev.terminal = True
                events.append(ev)
        te = t_eval[done:]
        te = te[te >= t0]
        sol = solve_ivp(rhs, (t0, t_eval[-1]), y, t_eval=te, method='DOP853', rtol=rtol,
                        atol=1e-15, events=events or None, dense_output=False,
                        max_step=1.0 / rate_hz)
        if not sol.success and sol.status == -1:
            raise RuntimeError(f"reference integration failed at t = {t0}: {sol.message}")
        k = np.asarray(sol.t).shape[0]
        Y[:, done:done + k] = sol.y
        done += k
        if sol.status != 1:
            break
        # restart just after the located crossing
        hits = [(ts[0], ys[0]) for ts, ys in zip(sol.t_events, sol.y_events) if len(ts)]
        t0, y = min(hits, key=lambda h: h[0])
        # step the state off the knot a hair so the event does not fire again at once
        if done < t_eval.shape[0]:
            t1 = min(t0 + 1e-9 / rate_hz, t_eval[done])
            y = y + (t1 - t0) * rhs(t0, y, region_of(B @ y[:D], B @ y[D:]))
            t0 = t1
    X, V = Y[:D], Y[D:]
    delta = B @ X
    f = c[:, None] * (B @ V) + spring_force(delta)
    U = u_at(t_eval)
    A = (U - B.T @ f) / m[:, None]
    forced = [desc.dof_index(d) for d in desc.forced]
    return t_eval, X.T.copy(), V.T.copy(), A.T.copy(), U[forced].T.copy()


def simulate_hinged(desc: SystemDescription, springs, duration, rate_hz, forces, f0=None,
                    rtol=1e-12, truth=None):
    """:func:`simulate_located` for springs of any continuous PWL type (bilinear, asymmetric,
    ...) given in hinge form, with a constant force per DOF.

    ``springs``: {link name: (alpha, beta, [(d_j, D_j), ...])} with
    ``f = alpha + beta delta + sum D_j relu(delta - d_j)`` (see
    ``pwl_identifier.method.asymmetric.hinge_form``); links not listed use the description's
    spring. ``f0``: {dof: N}, a constant applied force. ``truth``: masses and dampers when the
    description has none. Every crossing of every hinge is located by an event; between
    crossings the vector field is linear. Returns ``(t, X, V, A, U)`` as
    :func:`simulate_located`.
    """
    B, D = desc.incidence(), desc.n_dofs
    tr = dict(desc.truth)
    tr.update(truth or {})
    m = np.array([tr[f'{d}.m'] for d in desc.dofs])
    c = np.array([tr[f'{lk.name}.c'] for lk in desc.links])
    forms = [springs[lk.name] if lk.name in springs else
             hinge_form(lk.spring, {p: tr[f'{lk.name}.{p}'] for p in lk.type.parameters})
             for lk in desc.links]
    fconst = np.zeros(D)
    for dof, v in (f0 or {}).items():
        fconst[desc.dof_index(dof)] = v
    fidx = [desc.dof_index(d) for d in forces]
    ffun = list(forces.values())

    def u_at(t):
        t = np.asarray(t, dtype=float)
        u = np.zeros((D,) + t.shape)
        for i, f in zip(fidx, ffun):
            u[i] = f(t)
        return u

    def spring(delta, active=None):
        """Link forces; ``active``: per link, per hinge, 1 if the hinge is on (None: from
        ``delta``)."""
        out = []
        for lk, (alpha, beta, hinges) in enumerate(forms):
            f = alpha + beta * delta[lk]
            for j, (d, Dj) in enumerate(hinges):
                on = (delta[lk] > d) if active is None else active[lk][j]
                f = f + Dj * (delta[lk] - d) * on
            out.append(f)
        return np.array(out)

    def active_of(delta, ddelta):
        act = []
        for lk, (_, _, hinges) in enumerate(forms):
            row = []
            for d, _ in hinges:
                if np.isclose(delta[lk], d, rtol=1e-12, atol=1e-18):
                    row.append(1.0 if ddelta[lk] > 0 else 0.0)
                else:
                    row.append(1.0 if delta[lk] > d else 0.0)
            act.append(row)
        return act

    t_eval = np.arange(int(round(duration * rate_hz))) / rate_hz
    y = np.zeros(2 * D)
    t0, done = 0.0, 0
    Y = np.empty((2 * D, t_eval.shape[0]))
    while done < t_eval.shape[0]:
        act = active_of(B @ y[:D], B @ y[D:])

        def rhs(t, yy, act=act):
            x, v = yy[:D], yy[D:]
            f = c * (B @ v) + spring(B @ x, act)
            return np.concatenate([v, (u_at(t) + fconst - B.T @ f) / m])

        events = []
        for lk, (_, _, hinges) in enumerate(forms):
            for d, _ in hinges:
                def ev(t, yy, lk=lk, d=d):
                    return (B[lk] @ yy[:D]) - d
                ev.terminal = True
                events.append(ev)
        te = t_eval[done:]
        te = te[te >= t0]
        # steps of a quarter sample at most: an excursion past a hinge that begins and ends
        # within one step has no sign change at the step's ends and would be missed
        sol = solve_ivp(rhs, (t0, t_eval[-1]), y, t_eval=te, method='DOP853', rtol=rtol,
                        atol=1e-15, events=events or None, max_step=0.25 / rate_hz)
        if not sol.success and sol.status == -1:
            raise RuntimeError(f'reference integration failed at t = {t0}: {sol.message}')
        k = np.asarray(sol.t).shape[0]
        Y[:, done:done + k] = sol.y
        done += k
        if sol.status != 1:
            break
        hits = [(ts[0], ys[0]) for ts, ys in zip(sol.t_events, sol.y_events) if len(ts)]
        t0, y = min(hits, key=lambda h: h[0])
        if done < t_eval.shape[0]:
            t1 = min(t0 + 1e-9 / rate_hz, t_eval[done])
            y = y + (t1 - t0) * rhs(t0, y, active_of(B @ y[:D], B @ y[D:]))
            t0 = t1
    X, V = Y[:D], Y[D:]
    f = c[:, None] * (B @ V) + spring(B @ X)
    U = u_at(t_eval)
    A = (U + fconst[:, None] - B.T @ f) / m[:, None]
    forced = [desc.dof_index(d) for d in desc.forced]
    return t_eval, X.T.copy(), V.T.copy(), A.T.copy(), U[forced].T.copy()
