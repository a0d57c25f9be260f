"""Speed (and accuracy) of pwl_sim on the paper's cases, against scipy's solve_ivp.

Run::

    .venv/bin/python benchmarks/bench_sim.py                 # speed table
    .venv/bin/python benchmarks/bench_sim.py --convergence   # the substeps study
    .venv/bin/python benchmarks/bench_sim.py --against main  # side by side with a revision

Goals (issue 3): the SDOF case (4 s at 1 kHz) at >= 100x real time, the 3DOF case (10 s at
500 Hz) at >= 20x, with the default settings (knots located, 8 substeps; 'plain' is RK4 through
the kinks, ``locate_knots=False``). The rival is ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-10,
atol 1e-15, no event location) on the same equations and force, evaluated at the sample times.
The node's
streaming path (3DOF at 10 kHz, 100 samples per message: simulate + CDR-encode four messages) is
timed too, and the DOF scaling on a PWL chain (1 to 20 DOFs at 1 kHz; issue 14's goal: >= 20x
real time at 20 DOFs). BLAS is limited to one thread, as in the node.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pwl_identifier.method.parameters_file import load_description  # noqa: E402
from pwl_identifier.method.parameters_file import load_parameters_file  # noqa: E402
from pwl_sim import Simulator, excitation_from_parameters, simulate  # noqa: E402
from pwl_sim.messages import encode_messages  # noqa: E402
from pwl_sim.model import Model  # noqa: E402

CASES = {'sdof': ROOT / 'config' / 'sdof_paper.yaml',
         'mdof3': ROOT / 'config' / 'mdof3_paper.yaml'}


def load(name):
    flat = load_parameters_file(CASES[name])
    desc = load_description(flat)
    return flat, desc, excitation_from_parameters(flat, desc)


def timed(fn, repeat):
    """Median and best wall time of ``repeat`` runs of ``fn`` (s), and its last result."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), min(times), out


def realtime_factor(name, repeat=3, locate=True):
    """Simulated seconds per wall-clock second of case ``name`` (the median of ``repeat``
    runs, default settings): the x-real-time figure. Used by ``benchmarks/check.py``."""
    flat, desc, exc = load(name)
    duration, rate = flat['duration'], flat['rate_hz']
    el, _best, _sim = timed(lambda: simulate(desc, duration, rate, exc, locate_knots=locate),
                            repeat)
    return duration / el


def scipy_rival(desc, exc, duration, rate):
    """solve_ivp RK45 on the same EOM; returns (displacement at samples, seconds)."""
    from scipy.integrate import solve_ivp

    model = Model.from_description(desc)
    n = desc.n_dofs
    sim = Simulator(desc, rate, exc, duration=duration)
    src = sim._sources

    def u_at(t):
        return np.array([s.at_times(t) for s in src]) if src else np.zeros(0)

    def rhs(t, y):
        return np.concatenate([y[n:], model.acceleration(y[:n], y[n:], u_at(t))])

    t_eval = np.arange(int(round(duration * rate))) / rate
    t0 = time.perf_counter()
    r = solve_ivp(rhs, (0.0, t_eval[-1]), np.zeros(2 * n), method='RK45', t_eval=t_eval,
                  rtol=1e-10, atol=1e-15)
    el = time.perf_counter() - t0
    return r.y[:n].T, el


def speed(repeat):
    print(f'pwl_sim: median (best) of {repeat} runs; x real time and ratio from the median')
    print(f"{'case':6s} {'mode':8s} {'samples':>7s} {'S':>3s} {'median s':>8s} {'best s':>7s} "
          f"{'x real time':>11s} {'goal':>5s} {'solve_ivp s':>11s} {'ratio':>6s} "
          f"{'max|x - x_ivp|/max|x|':>22s}")
    for name, goal in (('sdof', 100), ('mdof3', 20)):
        flat, desc, exc = load(name)
        duration, rate = flat['duration'], flat['rate_hz']
        x_ivp, el_ivp = scipy_rival(desc, exc, duration, rate)
        for locate in (True, False):
            el, best, sim = timed(
                lambda: simulate(desc, duration, rate, exc, locate_knots=locate), repeat)
            # SDOF: sensitive to any difference after ~1.5 s, so compare the first second only
            m = sim.n_samples if name == 'mdof3' else int(rate)
            diff = np.abs(sim.displacement[:m] - x_ivp[:m]).max() / np.abs(x_ivp[:m]).max()
            mode = 'located' if locate else 'plain'
            print(f'{name:6s} {mode:8s} {sim.n_samples:7d} {sim.substeps:3d} {el:8.4f} '
                  f'{best:7.4f} {duration / el:11.0f} {goal:5d} {el_ivp:11.3f} {el_ivp / el:6.0f} '
                  f'{diff:22.2e}' + ('  (first 1 s)' if name == 'sdof' else ''))


def streaming(repeat):
    flat, desc, exc = load('mdof3')
    rate, spm, seconds = 10000.0, 100, 2.0
    n_msgs = int(seconds * rate / spm)

    def run():
        s = Simulator(desc, rate, exc, duration=0.0)
        for _ in range(n_msgs):
            for _stamp, _msgs in encode_messages(s.step(spm), spm):
                pass
    el, best, _ = timed(run, repeat)
    print(f'node path: 3DOF at {rate:g} Hz, {spm} samples/message: step + encode of '
          f'{n_msgs} messages in {el:.3f} s (median; best {best:.3f} s) = {seconds / el:.1f}x '
          f'real time ({el / n_msgs * 1e3:.2f} ms per message of 4 topics)')


def chain_case(n_dofs):
    """A chain ground - x1 - ... - xn of PWL links (1 kg masses, k1 2000 + 100 i N/m, k2
    5000 N/m, knots 2 mm), forced at its free end (40 N at 5 Hz): every link crosses its knots,
    asynchronously, so the motion visits many branch regions."""
    from pwl_identifier.method.system import SystemDescription
    from pwl_sim import Excitation
    dofs = [f'x{i + 1}' for i in range(n_dofs)]
    params = {'dofs': dofs, 'links': [], 'forced': [dofs[-1]]}
    ends = [['ground', dofs[0]]] + [[dofs[i], dofs[i + 1]] for i in range(n_dofs - 1)]
    for i, e in enumerate(ends):
        name = f'l{i}'
        params['links'].append(name)
        params.update({f'{name}.between': e, f'{name}.c': 2.0, f'{name}.k1': 2000.0 + 100 * i,
                       f'{name}.k2': 5000.0, f'{name}.xs': 0.002})
    for d in dofs:
        params[f'{d}.m'] = 1.0
    return (SystemDescription.from_parameters(params),
            {dofs[-1]: Excitation('harmonic', amplitude=40.0, frequency=5.0)})


def dof_scaling(repeat, dofs=(1, 3, 10, 20), duration=2.0, rate=1000.0):
    """x real time of the located simulator against the number of DOFs (chain_case)."""
    print(f'DOF scaling: PWL chain, {duration:g} s at {rate:g} Hz, knots located (goal at 20 '
          'DOFs: >= 20x real time)')
    for n in dofs:
        desc, exc = chain_case(n)
        holder = {}

        def run():
            s = Simulator(desc, rate, exc, duration=0.0)
            s.step(int(duration * rate))
            holder['s'] = s
        el, best, _ = timed(run, repeat)
        integ = holder['s']._integ
        print(f'  {n:3d} DOFs: {duration / el:7.1f}x real time (median {el:.3f} s, best '
              f'{best:.3f} s), {integ.regions_built} regions\' composite maps and '
              f'{integ.fields_built} fields built ({integ.fields_built / duration:.0f} per '
              'simulated s)')


def against(rev, rounds=5, dofs=(6, 10, 20)):
    """This tree's integrator against ``pwl_sim/integrate.py`` of git revision ``rev``, in
    interleaved rounds on the DOF-scaling chain (2 s at 1 kHz) and the paper's cases: x real
    time of each (medians), the speed-up, and how far apart their displacements are."""
    import importlib.util
    import subprocess
    import tempfile

    import pwl_sim.simulation as simmod
    src = subprocess.run(['git', '-C', str(ROOT), 'show', f'{rev}:pwl_sim/integrate.py'],
                         check=True, capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'integrate_rev.py'
        path.write_text(src)
        spec = importlib.util.spec_from_file_location('pwl_sim._integrate_rev', path)
        mod = importlib.util.module_from_spec(spec)
        mod.__package__ = 'pwl_sim'
        spec.loader.exec_module(mod)
    cases = {}
    for n in dofs:
        desc, exc = chain_case(n)
        cases[f'chain {n} DOFs'] = (desc, exc, 2.0, 1000.0)
    for name in CASES:
        flat, desc, exc = load(name)
        cases[name] = (desc, exc, flat['duration'], flat['rate_hz'])
    this = simmod.RK4Integrator
    variants = (('rev', mod.RK4Integrator), ('this', this))
    times = {(c, v): [] for c in cases for v, _ in variants}
    disp = {}
    try:
        for _ in range(rounds):
            for c, (desc, exc, duration, rate) in cases.items():
                for v, cls in variants:
                    simmod.RK4Integrator = cls
                    t0 = time.perf_counter()
                    disp[c, v] = simulate(desc, duration, rate, exc).displacement
                    times[c, v].append(time.perf_counter() - t0)
    finally:
        simmod.RK4Integrator = this
    print(f'this tree against {rev} (interleaved, medians of {rounds} rounds)')
    print(f"{'case':14s} {rev + ' x rt':>12s} {'this x rt':>10s} {'speed-up':>8s} "
          f"{'max|dx|/max|x|':>14s}")
    for c, (desc, exc, duration, rate) in cases.items():
        t_rev, t_this = np.median(times[c, 'rev']), np.median(times[c, 'this'])
        a, b = disp[c, 'rev'], disp[c, 'this']
        print(f'{c:14s} {duration / t_rev:12.1f} {duration / t_this:10.1f} '
              f'{t_rev / t_this:8.2f} {np.abs(a - b).max() / np.abs(a).max():14.1e}')


def convergence():
    print('RK4 substeps study: max|R(S) - R(2S)| / max|R(2S)| per channel')
    for name, duration in (('mdof3', 10.0), ('sdof', 0.3), ('sdof', 4.0)):
        flat, desc, exc = load(name)
        rate = flat['rate_hz']
        for locate in (True, False):
            res = {S: simulate(desc, duration, rate, exc, substeps=S, locate_knots=locate)
                   for S in (1, 2, 4, 8, 16, 32)}
            print(f"  {name} {duration:g} s at {rate:g} Hz, "
                  f"{'knots located' if locate else 'plain RK4'}")
            for S in (1, 2, 4, 8, 16):
                cells = []
                for ch in ('displacement', 'velocity', 'acceleration'):
                    a, b = getattr(res[S], ch), getattr(res[2 * S], ch)
                    cells.append(f'{ch[:5]} {np.abs(a - b).max() / np.abs(b).max():.1e}')
                print(f'    S={S:2d} vs {2 * S:2d}: ' + ', '.join(cells))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--convergence', action='store_true', help='print the substeps study')
    p.add_argument('--against', metavar='REV',
                   help="side by side with pwl_sim/integrate.py of git revision REV")
    p.add_argument('--repeat', type=int, default=7,
                   help='median (and best) of N runs (default 7)')
    args = p.parse_args(argv)
    if args.convergence:
        convergence()
        return
    from pwl_identifier.threads import limit_blas_threads
    limit_blas_threads(1)           # as the node and the tools do
    if args.against:
        against(args.against, max(1, args.repeat // 2 + 1))
        return
    speed(args.repeat)
    streaming(max(1, args.repeat // 2))
    dof_scaling(max(1, args.repeat // 3))


if __name__ == '__main__':
    main()
