"""Does pwl_identifier_node keep up in real time? 3-DOF chain at 10 kHz, 100 samples/message.

Runs ``pwl_sim_node`` (real time) and ``pwl_identifier_node`` as separate processes on a domain
of their own (loopback discovery), plus this process as an observer that subscribes to the
sample topics, the estimates and /diagnostics. Prints:

- CPU use of each node (user + system time from /proc over the publishing interval, % of one
  core);
- samples published vs aligned by the identifier, samples dropped, windows fitted vs expected;
- the estimate latency, p50 / p99 / max, measured three ways:
  (a) from the observer's reception of the ``force`` message (the simulator publishes it last
      of the four) carrying a window's newest sample to the reception of that window's
      estimate (samples and estimates are received by two nodes, each on its own thread);
  (b) from the simulator's scheduled publication of that message (real-time mode publishes a
      message once the wall clock passes its last sample: publication ~ t0 + t_sample, with
      t0 the earliest observed offset) to the reception of the estimate;
- the identifier's own fit times (max) from /diagnostics.

Goal (issue 4): no sample dropped, p99 < 20 ms with window 1000 and p = 9. The true latency
from publication lies between (a), which starts when the observer receives the sample (after
its publication), and (b), which starts at the simulator's schedule (it publishes at or after
it); the goal line judges (a). On this 2-core machine the figures depend on what else runs.

Usage: ``python benchmarks/bench_node.py [--duration 20] [--rate 10000] [--spm 100]
[--window 1000] [--hop 500] [--order 9] [--scheme sequential]``
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT))

from ros_helpers import RosProcesses, TestNode, free_domain_id, node_command  # noqa: E402


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--rate', type=float, default=10000.0)
    ap.add_argument('--spm', type=int, default=100)
    ap.add_argument('--window', type=int, default=1000)
    ap.add_argument('--hop', type=int, default=500)
    ap.add_argument('--order', type=int, default=9)
    ap.add_argument('--scheme', default='sequential')
    ap.add_argument('--estimator', choices=('exact', 'two_step'), default='exact')
    ap.add_argument('--no-order-check', dest='order_check', action='store_false',
                    help='identifier skips its order p + 2 check (one fit per window, not two)')
    ap.add_argument('--latest-only', action='store_true',
                    help='identifier keeps only the newest window while a fit runs')
    a = ap.parse_args(argv)

    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from pwl_identifier.io import cdr

    cfg = 'config/mdof3_paper.yaml'
    n_total = int(round(a.duration * a.rate))
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom, 'bench') as tn, \
            TestNode(dom, 'bench_samples') as ts:
        last_rx = {}                 # sample time (ns) of a message's last sample -> wall times
        rx_lock = threading.Lock()
        offsets = []

        def on_samples(raw):
            now = time.monotonic()
            blk = cdr.decode_joint_trajectory(raw)
            t_last = int(blk.stamp_ns + blk.offsets_ns[-1])
            with rx_lock:
                last_rx.setdefault(t_last, []).append(now)
                offsets.append(now - t_last * 1e-9)

        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        # one topic only (the simulator publishes force last in each round), on a node of its
        # own, so that the observer's work does not delay its reception of the estimates
        ts.node.create_subscription(JointTrajectory, 'force', on_samples, qos, raw=True)
        est_rx = []

        def on_est(raw):
            est_rx.append((time.monotonic(), cdr.decode_joint_state(raw).stamp_ns))
        # trusted windows on ~/estimate, the others on ~/estimate_untrusted: both count
        for topic in ('estimate', 'estimate_untrusted'):
            tn.node.create_subscription(JointState, f'/pwl_identifier_node/{topic}', on_est,
                                        qos, raw=True)
        diags = tn.subscribe(DiagnosticArray, '/diagnostics')

        procs.start('identifier', node_command(
            'pwl_identifier.ros.identifier_node', params=cfg, window=a.window, hop=a.hop,
            order=a.order, scheme=a.scheme, estimator=a.estimator, latest_only=a.latest_only,
            order_check=a.order_check))
        ident_pid = procs.procs['identifier'].pid
        if not TestNode.wait_for(lambda: tn.node.count_publishers(
                '/pwl_identifier_node/estimate') > 0, 20):
            print(procs.output('identifier'))
            return 1
        time.sleep(1.0)
        procs.start('sim', node_command('pwl_sim.sim_node', params=cfg, rate_hz=a.rate,
                                        samples_per_message=a.spm, duration=a.duration,
                                        realtime=True, wait_for_subscribers=1))
        sim_pid = procs.procs['sim'].pid
        c0 = {'sim': cpu_seconds(sim_pid), 'identifier': cpu_seconds(ident_pid)}
        # wait for the first samples, then measure CPU over the publishing interval
        TestNode.wait_for(lambda: len(offsets) > 0, 20)
        w0 = time.monotonic()
        c1 = {'sim': cpu_seconds(sim_pid), 'identifier': cpu_seconds(ident_pid)}
        cpu_end = {}
        deadline = time.monotonic() + a.duration + 30
        while procs.procs['sim'].poll() is None and time.monotonic() < deadline:
            try:
                cpu_end = {'sim': cpu_seconds(sim_pid), 'identifier': cpu_seconds(ident_pid)}
                w1 = time.monotonic()
            except OSError:
                break
            time.sleep(0.1)
        rc = procs.wait('sim', 5)
        time.sleep(1.5)
        sim_out = procs.output('sim')
        procs.stop('identifier')
        with tn.lock:
            last_diag = diags[-1] if diags else None
            loads = [st for d in diags for st in d.status if st.name.endswith(': load')]

    print(f'bench_node: 3-DOF chain (mdof3_paper), {a.rate:g} Hz, {a.spm} samples/message, '
          f'{a.duration:g} s real time; identifier window {a.window}, hop {a.hop}, p = {a.order}, '
          f'{a.scheme}, estimator {a.estimator}, order_check {a.order_check}, '
          f'latest_only {a.latest_only}')
    if rc != 0:
        print(f'simulator exit code {rc}:\n{sim_out}')
    span = w1 - w0
    for name in ('sim', 'identifier'):
        used = cpu_end[name] - c1[name]
        print(f'  CPU {name:<10} {100 * used / span:6.1f} % of one core '
              f'({used:.2f} s over {span:.1f} s; start-up {c1[name] - c0[name]:.2f} s)')
    vals = {}
    if last_diag is not None:
        for st in last_diag.status:
            vals.update({kv.key: kv.value for kv in st.values})
    aligned = int(vals.get('aligned', -1))
    dropped = int(vals.get('dropped', -1))
    print(f'  samples: published {n_total}, aligned by the identifier {aligned}, dropped '
          f'{dropped}, bad messages {vals.get("bad_messages")}, resets {vals.get("resets")}')
    msgs = {k: vals.get(f'messages.{k}') for k in ('acceleration', 'velocity', 'displacement',
                                                   'force')}
    print(f'  messages received per topic: {msgs} (published {n_total // a.spm} each)')
    expected = 0 if n_total < a.window else 1 + (n_total - a.window) // a.hop
    print(f'  windows: estimates received {len(est_rx)}, expected {expected}; fits failed '
          f'{vals.get("windows_failed")}, skipped {vals.get("windows_skipped")}; fit time max '
          f'{vals.get("fit_time_max_ms")} ms, last {vals.get("fit_time_ms")} ms')
    t0 = min(offsets) if offsets else 0.0
    lat_rx, lat_pub = [], []
    for wall, stamp in est_rx:
        rx = last_rx.get(stamp)
        if rx:
            lat_rx.append(wall - max(rx))
        lat_pub.append(wall - (t0 + stamp * 1e-9))
    for label, lat in (('(a) from the observer\'s reception of the window\'s last sample '
                        '(force topic)', lat_rx),
                       ('(b) from the scheduled publication of that sample', lat_pub)):
        if lat:
            q = np.percentile(np.array(lat) * 1e3, [50, 99, 100])
            print(f'  latency {label}: p50 {q[0]:.2f} ms, p99 {q[1]:.2f} ms, max {q[2]:.2f} ms '
                  f'(n = {len(lat)})')
    if 'node_latency_ms_p50' in vals:
        print(f'  latency inside the identifier (receipt of the message completing a window -> '
              f'estimate published, last 1000 windows): p50 {vals["node_latency_ms_p50"]} ms, '
              f'p99 {vals["node_latency_ms_p99"]} ms, max {vals["node_latency_ms_max"]} ms')
    if loads:      # the node's own account of the true lag (sample stamp -> estimate)
        levels = {n: sum(1 for st in loads if st.level[0] == v)
                  for n, v in (('OK', 0), ('WARN', 1), ('ERROR', 2))}
        lag = [float(kv.value) for st in loads for kv in st.values if kv.key == 'lag_ms_max']
        print(f'  load status of the identifier: {levels} reports; true lag max '
              f'{max(lag) if lag else float("nan"):.1f} ms')
        for name, v in (('WARN', 1), ('ERROR', 2)):
            bad = next((st for st in loads if st.level[0] == v), None)
            if bad is not None:
                print(f'  first {name} load report: {bad.message[:300]}')
    with open('/proc/loadavg') as f:
        print(f'  machine load average (1, 5, 15 min): {" ".join(f.read().split()[:3])} on '
              f'{os.cpu_count()} cores')
    # the true latency lies between (a) (the observer receives the sample after its
    # publication) and (b) (the simulator publishes at or after its schedule)
    ok_drop = dropped == 0 and aligned == n_total
    ok_lat = bool(lat_rx) and np.percentile(np.array(lat_rx) * 1e3, 99) < 20.0
    print(f'  goal: no sample dropped {"MET" if ok_drop else "NOT MET"}; p99 < 20 ms by (a) '
          f'{"MET" if ok_lat else "NOT MET"} (the true latency lies between (a) and (b))')
    return 0


if __name__ == '__main__':
    sys.exit(main())
