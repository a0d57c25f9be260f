#!/usr/bin/env python3
"""CI speed guard: the README's headline speed ratios, measured in interleaved rounds in one
process, checked against their goals with a 1.5x margin for a noisy machine.

Run: ``.venv/bin/python benchmarks/check.py [--rounds 3]`` (under a minute; ``.ci/run`` runs it
after the tests). Exit status 0 when every ratio is within 1.5x of its goal, 1 otherwise (each
failing ratio named on one line), 2 on a usage error.

Only ratios are checked, never absolute times:

* ``two-step / lstsq``, ``polish / lstsq``, ``grid / two-step``: one SDOF window of the paper
  (``bench_identify.measure``) -- the project against its floor and its rival on the same data;
* ``simulator x real time`` (SDOF, 3DOF): simulated seconds per wall second
  (``bench_sim.realtime_factor``), a ratio to real time, which is how the goal is defined;
* ``bag identify x real time``: seconds of recorded data per second of ``pwl_identify``'s path
  (streamed read, align, identify; ``bench_bag_identify.stream_seconds``) on a short
  generated 3-DOF bag; the goal "under 30 s per hour of data" is 3600 / 30 = 120 x real
  time. The short bag carries the fixed costs of a run, so the ratio is a lower bound of the
  hour's.

Every round measures every ratio once; the verdict uses the median over the rounds.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(1, str(HERE.parent))

#: Margin over a goal before the guard fails (timings on shared CI machines are noisy).
MARGIN = 1.5

#: name -> (goal, kind): 'max' means the ratio should be <= goal, 'min' means >= goal.
GOALS = {
    'two-step / lstsq': (3.0, 'max'),
    'polish / lstsq': (20.0, 'max'),
    'grid / two-step': (50.0, 'min'),
    'simulator x real time, SDOF': (100.0, 'min'),
    'simulator x real time, 3DOF': (20.0, 'min'),
    'bag identify x real time (< 30 s per hour)': (3600.0 / 30.0, 'min'),
}


def verdict(ratios: dict, margin: float = MARGIN) -> list[str]:
    """The failures of ``ratios`` (name -> measured ratio) against :data:`GOALS`: one line per
    ratio worse than its goal by more than ``margin``, or missing / not a number."""
    failures = []
    for name, (goal, kind) in GOALS.items():
        r = ratios.get(name)
        if r is None or not r == r:     # missing or NaN
            failures.append(f'{name}: not measured')
            continue
        if kind == 'max' and r > goal * margin:
            failures.append(f'{name} = {r:.3g}: goal <= {goal:g}, fails above '
                            f'{goal * margin:.3g} ({r / goal:.2f}x the goal)')
        elif kind == 'min' and r < goal / margin:
            failures.append(f'{name} = {r:.3g}: goal >= {goal:g}, fails below '
                            f'{goal / margin:.3g} ({goal / r:.2f}x short of the goal)')
    return failures


def measure(rounds: int = 3, bag_minutes: float = 1.0, log=print) -> dict:
    """Median over ``rounds`` interleaved rounds of every ratio of :data:`GOALS`."""
    import bench_bag_identify
    import bench_identify
    import bench_sim

    desc, settings = bench_bag_identify.settings_and_description()
    samples: dict = {name: [] for name in GOALS}
    with tempfile.TemporaryDirectory(prefix='pwl_check_') as d:
        bag = Path(d) / 'check.mcap'
        bench_bag_identify.make_bag(bag, bag_minutes)
        data_s = bag_minutes * 60.0
        for k in range(rounds):
            t, *_ = bench_identify.measure('sdof_paper', 'joint', repeat=100, rounds=3,
                                           grid_runs=2, grid_bounds={'f': (3e-4, 5e-4)})
            samples['two-step / lstsq'].append(t['two_step'] / t['lstsq'])
            samples['polish / lstsq'].append(t['polish'] / t['lstsq'])
            samples['grid / two-step'].append(t['grid'] / t['two_step'])
            samples['simulator x real time, SDOF'].append(bench_sim.realtime_factor('sdof', 3))
            samples['simulator x real time, 3DOF'].append(bench_sim.realtime_factor('mdof3', 3))
            secs, _ = bench_bag_identify.stream_seconds(bag, desc, settings)
            samples['bag identify x real time (< 30 s per hour)'].append(data_s / secs)
            log(f'round {k + 1}/{rounds}: '
                + ', '.join(f'{n} {v[-1]:.3g}' for n, v in samples.items()))
    return {name: statistics.median(v) for name, v in samples.items()}


def main(argv=None, measure_fn=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rounds', type=int, default=3, help='interleaved rounds (default 3)')
    ap.add_argument('--bag-minutes', type=float, default=1.0,
                    help='minutes of 3-DOF data in the generated bag (default 1)')
    args = ap.parse_args(argv)
    if args.rounds < 1 or not args.bag_minutes > 0:
        ap.error('--rounds must be >= 1 and --bag-minutes > 0')
    t0 = time.perf_counter()
    ratios = (measure_fn or measure)(rounds=args.rounds, bag_minutes=args.bag_minutes)
    print(f'speed guard: medians of {args.rounds} round(s), {time.perf_counter() - t0:.1f} s')
    for name, (goal, kind) in GOALS.items():
        r = ratios.get(name, float('nan'))
        print(f'  {name:<44} {r:9.3g}   goal {"<=" if kind == "max" else ">="} {goal:g}')
    failures = verdict(ratios)
    for f in failures:
        print(f'speed guard FAILED: {f}', file=sys.stderr)
    if not failures:
        print(f'speed guard: every ratio within {MARGIN:g}x of its goal')
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
