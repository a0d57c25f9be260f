"""Offline identification throughput (issue 5): a 1-hour, 1 kHz, 3-DOF bag, window 1000, hop 1000.

Run: ``. scripts/ros_env.sh && .venv/bin/python benchmarks/bench_bag_identify.py [--minutes 60]``

Simulates the paper's 3-DOF system (``config/mdof3_paper.yaml``, sampled at 1 kHz) with
``pwl_simulate`` into a temporary bag (not committed), then runs exactly what ``pwl_identify BAG
--params config/mdof3_paper.yaml --window 1000 --hop 1000`` runs (read, align with the node's
SampleAligner, identify every window with WindowedIdentifier) and prints where the time goes.
Goal: under 30 s for the hour (moonshot 10 s). For comparison, the first ``--compare-minutes``
are decoded through ``mcap``'s reader and rclpy's ``deserialize_message`` and the read time is
extrapolated to the whole bag.
"""
import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from pwl_identifier.contract import TOOL_DEFAULTS
from pwl_identifier.io.batch import identify_bag
from pwl_identifier.io.offline import BagStream
from pwl_identifier.method.parameters_file import load_parameters_file
from pwl_identifier.method.system import SystemDescription
from pwl_sim.cli import main as simulate

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / 'config' / 'mdof3_paper.yaml'


def rclpy_decode(path, minutes):
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import JointTrajectory

    from pwl_identifier.contract import TOPIC_FIELD
    fields = {f'/{t}': f for t, f in TOPIC_FIELD.items()}
    t0 = time.perf_counter()
    n = 0
    out = {k: [] for k in fields}
    with open(path, 'rb') as f:
        reader = make_reader(f)
        start = reader.get_summary().statistics.message_start_time
        for _s, ch, msg in reader.iter_messages(topics=list(fields),
                                                ending_before=start + int(minutes * 60e9)):
            m = deserialize_message(msg.data, JointTrajectory)
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            out[ch.topic].extend((stamp + p.time_from_start.sec * 1_000_000_000
                                  + p.time_from_start.nanosec, np.asarray(getattr(
                                      p, fields[ch.topic]))) for p in m.points)
            n += 1
    for k, rows in out.items():
        np.array([r[0] for r in rows], np.int64), np.array([r[1] for r in rows])
    return n, time.perf_counter() - t0


def settings_and_description():
    """The description and identifier settings of the benchmark (window 1000, hop 1000)."""
    flat = load_parameters_file(PARAMS, 'pwl_identifier_node')
    desc = SystemDescription.from_parameters(flat)
    settings = {k: flat.get(k, v) for k, v in TOOL_DEFAULTS.items()}
    settings.update(window=1000, hop=1000)
    return desc, settings


def make_bag(path, minutes):
    """Simulate ``minutes`` of the 3-DOF case at 1 kHz into the bag ``path``."""
    assert simulate(['--params', str(PARAMS), '-o', str(path), '--rate', '1000',
                     '--duration', str(minutes * 60)]) == 0


def identify_seconds(bag, desc, settings, timing=None):
    """Wall time (s) of the whole-bag path (read all, align, identify) on ``bag``, and its
    result ``(estimates, samples, runs)``."""
    t0 = time.perf_counter()
    out = identify_bag(str(bag), desc, settings, timing=timing)
    return time.perf_counter() - t0, out


def stream_seconds(bag, desc, settings):
    """Wall time (s) of ``pwl_identify``'s path (the bag streamed chunk by chunk, aligned and
    identified: ``offline.BagStream``, one process) on ``bag``, and its estimates. Used by
    ``benchmarks/check.py``."""
    t0 = time.perf_counter()
    est = list(BagStream(str(bag), desc, settings))
    return time.perf_counter() - t0, est


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=60.0)
    ap.add_argument('--compare-minutes', type=float, default=1.0)
    ap.add_argument('--estimator', choices=('exact', 'two_step'), default=None,
                    help='default: that of pwl_identify (exact)')
    ap.add_argument('--also', choices=('exact', 'two_step'), default=None,
                    help='identify the same bag again with this estimator (side by side)')
    args = ap.parse_args()
    desc, settings = settings_and_description()
    if args.estimator:
        settings['estimator'] = args.estimator
    with tempfile.TemporaryDirectory() as d:
        bag = os.path.join(d, 'hour.mcap')
        t0 = time.perf_counter()
        make_bag(bag, args.minutes)
        print(f'simulated and wrote the bag in {time.perf_counter() - t0:.1f} s '
              f'({os.path.getsize(bag) / 1e6:.0f} MB)')
        tm = {}
        total, (est, samples, runs) = identify_seconds(bag, desc, settings, timing=tm)
        ok = sum(e.ok for e in est)
        trusted = sum(e.trusted for e in est)
        print(f'pwl_identify path: {total:.2f} s for {tm["aligned_samples"]} aligned samples, '
              f'{tm["windows"]} windows ({ok} identified, {trusted} trusted), scheme '
              f'{settings["scheme"]}, estimator {settings["estimator"]}')
        print(f'  read bag (read_samples):  {tm["read_s"]:6.2f} s  '
              f'[decompress+index {tm["read_read_decompress_s"]:.2f}, batch decode '
              f'{tm["read_decode_s"]:.2f}, concat {tm["read_concat_sort_s"]:.2f}]')
        print(f'  align (SampleAligner):    {tm["align_s"]:6.2f} s')
        print(f'  identify (windows):       {tm["identify_s"]:6.2f} s  '
              f'({1e3 * tm["identify_s"] / max(1, tm["windows"]):.2f} ms per window)')
        goal = 'meets the 30 s goal' if total < 30 else 'MISSES the 30 s goal'
        moon = ' and the 10 s moonshot' if total < 10 else ''
        print(f'  {goal}{moon}' if args.minutes == 60 else
              f'  (extrapolated to 1 hour: {total * 60 / args.minutes:.1f} s)')
        if args.also:
            t2 = time.perf_counter()
            est2, _, _ = identify_bag(bag, desc, {**settings, 'estimator': args.also})
            print(f'  again with estimator {args.also}: {time.perf_counter() - t2:.2f} s '
                  f'({sum(e.trusted for e in est2)} of {len(est2)} windows trusted)')
        n, tr = rclpy_decode(bag, min(args.compare_minutes, args.minutes))
        msgs = sum(samples[c].message_count for c in samples.topics)
        est_read = tr * msgs / max(1, n)
        print(f'rclpy deserialize_message path: {n} messages in {tr:.2f} s -> read of the whole '
              f'bag ~{est_read:.0f} s (extrapolated), i.e. ~{est_read + total - tm["read_s"]:.0f}'
              f' s end to end; read speed-up {est_read / tm["read_s"]:.0f}x')


if __name__ == '__main__':
    main()
