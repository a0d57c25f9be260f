"""Bag reading throughput: a long 1 kHz 3-DOF recording read into numpy arrays.

Run: ``. scripts/ros_env.sh && .venv/bin/python benchmarks/bench_bag.py [--minutes 60]``

Writes (in a temporary directory, not committed) a bag shaped like the simulator's: the four
sample topics, 10 samples per message, 3 DOFs (force on one), zstd chunks of 1 MiB; then reads
it with :func:`pwl_identifier.io.bag.read_samples` and prints where the time goes. For comparison
it decodes the first ``--compare-minutes`` through ``mcap``'s reader and rclpy's
``deserialize_message`` (plus building the same arrays) and extrapolates to the whole bag.
"""
import argparse
import os
import tempfile
import time

import numpy as np

from pwl_identifier.io import cdr
from pwl_identifier.io.bag import (SAMPLE_QOS, SAMPLE_TOPICS, TRAJECTORY_TYPE, BagWriter,
                                   read_samples)

RATE = 1000
SPM = 10
DOFS = ['x1', 'x2', 'x3']
FORCED = ['x3']


def signals(t):
    """Smooth, noisy signals (compress like measured data, not like random bytes)."""
    rng = np.random.default_rng(0)
    base = np.stack([np.sin(2 * np.pi * f * t) for f in (1.3, 2.1, 3.7)], axis=1)
    return {topic: base * (i + 1) + 0.01 * rng.standard_normal(base.shape)
            for i, topic in enumerate(SAMPLE_TOPICS)}


def write(path, minutes):
    n = int(minutes * 60 * RATE)
    t_ns = np.arange(n, dtype=np.int64) * (1_000_000_000 // RATE)
    off = t_ns[:SPM] - t_ns[0]
    t0 = time.perf_counter()
    count = 0
    with BagWriter(path) as w:
        for topic in SAMPLE_TOPICS:
            w.add_channel('/' + topic, TRAJECTORY_TYPE, SAMPLE_QOS)
        block = 60 * RATE                      # one minute of signals at a time
        for b0 in range(0, n, block):
            sig = signals(t_ns[b0:b0 + block] * 1e-9)
            for s in range(0, min(block, n - b0), SPM):
                stamp = int(t_ns[b0 + s])
                for topic in SAMPLE_TOPICS:
                    names = FORCED if topic == 'force' else DOFS
                    v = sig[topic][s:s + SPM, -1:] if topic == 'force' else sig[topic][s:s + SPM]
                    w.write('/' + topic, cdr.encode_joint_trajectory(
                        stamp, names, off, cdr.TOPIC_FIELD[topic], v), stamp)
                    count += 1
    return n, count, time.perf_counter() - t0


def rclpy_read(path, minutes):
    """mcap's reader + rclpy deserialize_message + arrays, for the first ``minutes``."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import JointTrajectory

    end = int(minutes * 60 * 1e9)
    t0 = time.perf_counter()
    out = {t: ([], []) for t in SAMPLE_TOPICS}
    count = 0
    with open(path, 'rb') as f:
        for _s, ch, msg in make_reader(f).iter_messages(ending_before=end):
            topic = ch.topic[1:]
            m = deserialize_message(msg.data, JointTrajectory)
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            fld = cdr.TOPIC_FIELD[topic]
            for p in m.points:
                out[topic][0].append(stamp + p.time_from_start.sec * 1_000_000_000
                                     + p.time_from_start.nanosec)
                out[topic][1].append(np.asarray(getattr(p, fld)))
            count += 1
    arrays = {t: (np.array(v[0], np.int64), np.array(v[1])) for t, v in out.items()}
    return count, time.perf_counter() - t0, arrays


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=60.0, help='recording length (default 60)')
    ap.add_argument('--compare-minutes', type=float, default=1.0,
                    help='minutes decoded through rclpy for comparison (default 1)')
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, 'bench.mcap')
        n, count, tw = write(path, args.minutes)
        size = os.path.getsize(path)
        print(f'bag: {args.minutes:g} min at {RATE} Hz, {len(DOFS)} DOFs, {count} messages, '
              f'{n} samples per topic, {size / 1e6:.1f} MB (written in {tw:.1f} s)')
        t0 = time.perf_counter()
        s = read_samples(path, truth=False)
        tr = time.perf_counter() - t0
        assert all(s[t].times_ns.size == n for t in SAMPLE_TOPICS)
        tm = s.timing
        print(f'read_samples:            {tr:7.2f} s  ({count / tr / 1e6:.2f} M messages/s, '
              f'{4 * n / tr / 1e6:.1f} M samples/s)')
        print(f'  decompress + index:    {tm["read_decompress_s"]:7.2f} s')
        print(f'  batch CDR decode:      {tm["decode_s"]:7.2f} s')
        print(f'  concatenate + order:   {tm["concat_sort_s"]:7.2f} s')
        cm = min(args.compare_minutes, args.minutes)
        c, tc, arrays = rclpy_read(path, cm)
        k = arrays['velocity'][0].size
        assert np.array_equal(arrays['velocity'][0], s['velocity'].times_ns[:k])
        assert np.array_equal(arrays['velocity'][1], s['velocity'].values[:k])
        est = tc * count / max(c, 1)
        print(f'mcap reader + rclpy deserialize_message: {c} messages in {tc:.2f} s '
              f'-> {est:.1f} s for the whole bag (extrapolated)')
        print(f'speed-up of read_samples: {est / tr:.1f}x')


if __name__ == '__main__':
    main()
