"""Run on a simulated host (``ip netns exec``): listen to the identifier's estimates and
/diagnostics until ``--windows`` estimates came, ``--idle`` seconds passed without one, or
``--timeout``; print one JSON object (counts, estimate stamps, the worst and the last status of
each of the identifier's diagnostics, the lag of each estimate from the stamp of its last sample
(the simulated hosts share this machine's clock)) on stdout."""
import argparse
import json
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument('--node', default='pwl_identifier_node')
    p.add_argument('--windows', type=int, required=True)
    p.add_argument('--idle', type=float, default=6.0)
    p.add_argument('--timeout', type=float, default=120.0)
    args = p.parse_args()
    rclpy.init()
    node = rclpy.create_node('host_probe')
    got = {'estimate': [], 'estimate_untrusted': []}
    status = {}
    worst = {}

    lags = []

    def on_estimate(kind, msg):
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        got[kind].append(stamp)
        lags.append((time.time_ns() - stamp) * 1e-9)    # sample time -> estimate here

    def on_diag(msg):
        for s in msg.status:
            if not s.name.startswith(args.node):
                continue
            entry = {'level': int.from_bytes(s.level, 'little') if isinstance(s.level, bytes)
                     else int(s.level), 'message': s.message,
                     'values': {kv.key: kv.value for kv in s.values}}
            status[s.name] = entry
            if entry['level'] >= worst.get(s.name, {'level': -1})['level']:
                worst[s.name] = entry

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    for kind in got:
        node.create_subscription(JointState, f'{args.node}/{kind}',
                                 lambda m, k=kind: on_estimate(k, m), qos)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)
    ready = time.monotonic() + 30.0
    while node.count_publishers(f'{args.node}/estimate') < 1 and time.monotonic() < ready:
        rclpy.spin_once(node, timeout_sec=0.05)
    print('ready', file=sys.stderr, flush=True)    # matched: no estimate can be missed now
    start = last = time.monotonic()
    seen = 0
    while True:
        rclpy.spin_once(node, timeout_sec=0.1)
        n = len(got['estimate']) + len(got['estimate_untrusted'])
        now = time.monotonic()
        if n != seen:
            seen, last = n, now
        if n >= args.windows or now - start > args.timeout or (n and now - last > args.idle):
            break
    for _ in range(20):       # the diagnostics of the end
        rclpy.spin_once(node, timeout_sec=0.1)
    json.dump({'estimates': len(got['estimate']),
               'untrusted': len(got['estimate_untrusted']),
               'stamps_ns': sorted(got['estimate'] + got['estimate_untrusted']),
               'lags_s': lags, 'status': status, 'worst': worst,
               'seconds': time.monotonic() - start},
              sys.stdout)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
