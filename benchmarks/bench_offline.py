"""Streaming offline identification (issue 14, item 5): whole-bag path against streaming.

Run: ``. scripts/ros_env.sh && .venv/bin/python benchmarks/bench_offline.py [--minutes 60]
[--bag /tmp/offline/mdof3_60min.mcap] [--rounds 1]``

Simulates the paper's 3-DOF system at 1 kHz (``config/mdof3_paper.yaml``) with ``pwl_simulate``
into ``--bag`` (made when missing; not committed), then identifies it, window 1000, hop 1000
(3600 windows per hour), in interleaved rounds, each run in its own process:

* ``whole``: the path ``pwl_identify`` had before streaming (``identify_bag``: the whole bag read
  into arrays, aligned, every window identified and kept, then the table);
* ``stream``: ``pwl_identify`` (chunk by chunk, bounded memory), ``--jobs 1``;
* ``stream -j2``: ``pwl_identify --jobs 2``.

Per run: wall time, CPU time (user + system, the process and its workers), the peak RSS of the
largest process (``ru_maxrss``) and, sampled every 50 ms, the peak of the sum over the process
tree of the PSS (a page shared by n processes counts 1/n in each: the memory they use
together) and of the RSS (shared pages counted in every process: an upper bound); the CPU
time of the reading process and of the workers. Prints the ratios whole / stream; goal: peak
RSS <= 300 MB, <= 10 s with ``--jobs 2`` on the hour. The tables of ``whole`` and ``stream``
must be identical (checked); those of ``--jobs 2`` may differ in a last printed digit (its
numbers equal ``--jobs 1``'s to rounding error, see :mod:`pwl_identifier.io.offline`).
"""
import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / 'config' / 'mdof3_paper.yaml'
MODES = {'whole': [], 'stream': ['--jobs', '1'], 'stream -j2': ['--jobs', '2']}


def child(mode: str, bag: str, out: str, hop: int) -> None:
    """One run in this process: the table into ``out``; the timing as JSON on stdout."""
    args = [bag, '--params', str(PARAMS), '--window', '1000', '--hop', str(hop)]
    timing = {}
    if mode == 'whole':
        from pwl_identifier.io.batch import identify_bag
        from pwl_identifier.cli.identify import _settings, build_parser, table
        from pwl_identifier.method.parameters_file import load_parameters_file
        from pwl_identifier.method.system import SystemDescription
        from pwl_identifier.threads import limit_blas_threads
        limit_blas_threads(1)
        a = build_parser().parse_args(args)
        flat = load_parameters_file(a.params, 'pwl_identifier_node')
        desc = SystemDescription.from_parameters(flat)
        est, samples, _runs = identify_bag(bag, desc, _settings(flat, a), timing=timing)
        truth = samples.truth or (dict(desc.truth) if desc.truth else None)
        with open(out, 'w') as f:
            f.write(table(est, truth) + '\n')
    else:
        import contextlib
        import io

        from pwl_identifier.cli.identify import main
        buf = io.StringIO()
        err = io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
            rc = main(args + MODES[mode] + ['--timing'])
        if rc != 0:
            raise SystemExit(f'{mode}: exit {rc}: {err.getvalue()}')
        with open(out, 'w') as f:
            f.write(buf.getvalue())
        timing = {'stderr': err.getvalue().strip()}
    import resource
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    timing['cpu_self_s'] = me.ru_utime + me.ru_stime         # reading, aligning, output
    timing['cpu_workers_s'] = kids.ru_utime + kids.ru_stime  # the fits of --jobs N
    print(json.dumps({k: v for k, v in timing.items()
                      if isinstance(v, (int, float, str))}))


def _tree_rss(pid: int) -> tuple[int, int]:
    """Sums of RSS and of PSS (bytes) of ``pid`` and its descendants (PSS divides a page
    shared by n processes by n: the sum is the memory they use together)."""
    total, pss, todo = 0, 0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f'/proc/{p}/smaps_rollup') as f:
                for line in f:
                    if line.startswith('Rss:'):
                        total += int(line.split()[1]) * 1024
                    elif line.startswith('Pss:'):
                        pss += int(line.split()[1]) * 1024
            for t in os.listdir(f'/proc/{p}/task'):
                with open(f'/proc/{p}/task/{t}/children') as f:
                    todo.extend(int(c) for c in f.read().split())
        except (OSError, ValueError):
            continue
    return total, pss


def measure(mode: str, bag: str, out: str, hop: int) -> dict:
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, __file__, '--child', mode, '--bag', bag,
                             '--out', out, '--hop', str(hop)], stdout=subprocess.PIPE,
                            text=True)
    peak = [0, 0]
    done = threading.Event()

    def sample():
        while not done.is_set():
            rss, pss = _tree_rss(proc.pid)
            peak[0], peak[1] = max(peak[0], rss), max(peak[1], pss)
            done.wait(0.05)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    _pid, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    done.set()
    th.join()
    text = proc.stdout.read()
    proc.stdout.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f'{mode} failed ({proc.returncode})')
    return {'wall_s': wall, 'cpu_s': ru.ru_utime + ru.ru_stime,
            'maxrss_mb': ru.ru_maxrss / 1024, 'tree_rss_mb': peak[0] / 2**20,
            'tree_pss_mb': peak[1] / 2**20,
            'timing': json.loads(text.strip().splitlines()[-1])}


def make_bag(path: Path, minutes: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    from pwl_sim.cli import main as simulate
    assert simulate(['--params', str(PARAMS), '-o', str(path), '--rate', '1000',
                     '--duration', str(minutes * 60)]) == 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=60.0)
    ap.add_argument('--bag', default=None, help='the bag (made when missing; default '
                    '/tmp/pwl_bench_offline/mdof3_<minutes>min.mcap)')
    ap.add_argument('--hop', type=int, default=1000)
    ap.add_argument('--rounds', type=int, default=1)
    ap.add_argument('--modes', default=','.join(MODES))
    ap.add_argument('--child', help=argparse.SUPPRESS)
    ap.add_argument('--out', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child, args.bag, args.out, args.hop)
    bag = Path(args.bag or f'/tmp/pwl_bench_offline/mdof3_{args.minutes:g}min.mcap')
    if not bag.exists():
        print(f'simulating {args.minutes:g} min into {bag} ...', flush=True)
        make_bag(bag, args.minutes)
    modes = args.modes.split(',')
    runs = {m: [] for m in modes}
    outs = {}
    print(f'bag {bag} ({bag.stat().st_size / 2**20:.0f} MB), window 1000, hop {args.hop}, '
          f'{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}', flush=True)
    for r in range(args.rounds):
        for m in modes:
            out = f'{bag}.{m.replace(" ", "")}.txt'
            res = measure(m, str(bag), out, args.hop)
            outs[m] = out
            runs[m].append(res)
            print(f'round {r + 1} {m:>10}: wall {res["wall_s"]:6.2f} s, cpu {res["cpu_s"]:6.2f} '
                  f's, peak RSS {res["maxrss_mb"]:5.0f} MB (largest process), process tree '
                  f'{res["tree_pss_mb"]:5.0f} MB PSS, {res["tree_rss_mb"]:5.0f} MB RSS; '
                  f'{res["timing"]}', flush=True)
    keys = ('wall_s', 'cpu_s', 'maxrss_mb', 'tree_rss_mb', 'tree_pss_mb')
    best = {m: {k: min(x[k] for x in v) for k in keys} for m, v in runs.items()}
    print('\nbest of the rounds:')
    for m, b in best.items():
        print(f'  {m:>10}: wall {b["wall_s"]:.2f} s, cpu {b["cpu_s"]:.2f} s, peak RSS '
              f'{b["maxrss_mb"]:.0f} MB (tree: PSS {b["tree_pss_mb"]:.0f} MB, RSS '
              f'{b["tree_rss_mb"]:.0f} MB)')
    if 'whole' in best and 'stream' in best:
        w, s = best['whole'], best['stream']
        print(f'whole / stream: peak RSS {w["maxrss_mb"] / s["maxrss_mb"]:.2f} x, wall '
              f'{w["wall_s"] / s["wall_s"]:.2f} x, cpu {w["cpu_s"] / s["cpu_s"]:.2f} x')
        same = Path(outs['whole']).read_text() == Path(outs['stream']).read_text()
        print(f'tables of whole and stream identical: {same}')
    if 'stream' in best and 'stream -j2' in best:
        s, j = best['stream'], best['stream -j2']
        print(f'stream / stream -j2: wall {s["wall_s"] / j["wall_s"]:.2f} x (cpu '
              f'{j["cpu_s"] / s["cpu_s"]:.2f} x as much); peak RSS -j2 {j["maxrss_mb"]:.0f} MB '
              f'largest process, tree PSS {j["tree_pss_mb"]:.0f} MB')
        t = runs['stream -j2'][-1]['timing']
        print(f'  -j2: {t["cpu_self_s"]:.1f} s CPU in the reading process, '
              f'{t["cpu_workers_s"]:.1f} s in the workers; on 2 idle cores the wall time is at '
              f'least max({t["cpu_self_s"]:.1f}, ({t["cpu_self_s"]:.1f} + '
              f'{t["cpu_workers_s"]:.1f}) / 2) = '
              f'{max(t["cpu_self_s"], (t["cpu_self_s"] + t["cpu_workers_s"]) / 2):.1f} s')
        same = Path(outs['stream']).read_text() == Path(outs['stream -j2']).read_text()
        print(f'tables of stream and stream -j2 identical: {same}')
    for m in modes:
        b = best[m]
        ok = max(b['maxrss_mb'], b['tree_pss_mb']) <= 300 and \
            (m != 'stream -j2' or b['wall_s'] <= 10)
        if m != 'whole':
            print(f'goal (<= 300 MB{", <= 10 s" if m == "stream -j2" else ""}) {m}: '
                  f'{"met" if ok else "NOT met"}')


if __name__ == '__main__':
    main()
