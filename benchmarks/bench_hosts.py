"""Simulator and identifier on two simulated hosts (network namespaces), runs repeated per
link: how often the goal "every window, true lag p99 < 2 s" is met at each packet loss.

Needs root (namespaces, TUN). ``python benchmarks/bench_hosts.py --runs 8`` (about 20 s per
run; the SDOF paper case for 10 s, 19 windows). Per link it prints each run's line and then
the runs meeting the goal, the windows (min, median) and the lag p99 (median, max).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))

import netns_link  # noqa: E402

LINKS = {'clean': (0.0, 0.0), '5% + 20 ms': (0.05, 0.02), '20% + 20 ms': (0.20, 0.02)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--runs', type=int, default=4)
    ap.add_argument('--links', nargs='+', choices=list(LINKS), default=list(LINKS))
    args = ap.parse_args(argv)
    why = netns_link.available()
    if why:
        print(f'bench_hosts: {why}', file=sys.stderr)
        return 2
    rows = []
    for name in args.links:
        loss, delay = LINKS[name]
        runs = []
        for i in range(args.runs):
            r = netns_link.run_pair(f'b{i}', loss, delay, seed=i)
            print(f'{name} run {i + 1}: {netns_link.summary(r)}', flush=True)
            runs.append(r)
        win = np.array([r['windows'] for r in runs])
        lag = np.array([r['lag_p99_s'] for r in runs])
        ok = sum(r['windows'] == r['expected'] and r['lag_p99_s'] < 2.0 for r in runs)
        rows.append((name, ok, len(runs), win.min(), np.median(win), runs[0]['expected'],
                     np.median(lag), lag.max(), sum(r['dropped'] for r in runs)))
    print(f"\n{'link':<14}{'goal met':>10}{'windows min/median':>22}{'lag p99 median/max':>22}"
          f"{'samples dropped':>18}")
    for name, ok, n, wmin, wmed, exp, lmed, lmax, dropped in rows:
        print(f'{name:<14}{f"{ok}/{n}":>10}{f"{wmin}/{wmed:g} of {exp}":>22}'
              f'{f"{lmed:.2f}/{lmax:.2f} s":>22}{dropped:>18}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
