"""An independent reference integration for the math tests (scipy's DOP853, tight tolerances).

Deliberately not pwl_sim: the library's accuracy tests must not depend on the simulator they
will later be used to check. Acceleration is computed from the equation of motion at each sample,
so the data satisfy Eq. (22) to rounding.
"""
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from pwl_identifier import SampleData, SystemDescription, load_description, pwl_force

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def simulate_reference(desc: SystemDescription, duration, rate_hz, amplitude, frequency,
                       rtol=1e-11, atol=1e-14, max_step=None, force=None):
    """Harmonic force ``amplitude sin(2 pi frequency t)`` at the first forced DOF, from rest
    (or ``force(t)``, N, when given); steps of at most ``max_step`` (default a quarter
    sample)."""
    tr = desc.require_truth()
    B = desc.incidence()
    D = desc.n_dofs
    m = np.array([tr[f'{d}.m'] for d in desc.dofs])
    c = np.array([tr[f'{lk.name}.c'] for lk in desc.links])
    k1 = np.array([tr[f'{lk.name}.k1'] if lk.is_pwl else tr[f'{lk.name}.k'] for lk in desc.links])
    k2 = np.array([tr[f'{lk.name}.k2'] if lk.is_pwl else tr[f'{lk.name}.k'] for lk in desc.links])
    xs = np.array([tr[f'{lk.name}.xs'] if lk.is_pwl else np.inf for lk in desc.links])
    fi = desc.dof_index(desc.forced[0])
    if force is None:
        def force(t):
            return amplitude * np.sin(2 * np.pi * frequency * t)

    def acc(t, x, v):
        f = c[:, None] * (B @ v) + pwl_force(B @ x, k1[:, None], k2[:, None], xs[:, None])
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
