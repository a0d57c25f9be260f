#!/usr/bin/env python3
"""Regenerate the committed bags in ``bags/`` (see ``bags/README.md``).

* four simulated bags written by ``pwl_simulate`` (no ROS graph): the paper's SDOF and 3DOF
  cases, noise-free and with 5 % measurement noise;
* one bag recorded from a live ROS graph: ``pwl_sim_node`` (real time) and
  ``pwl_identifier_node`` with ``pwl_bag record`` beside them, so it holds the samples, the
  truth, the estimates and ``/diagnostics``.

Run from the repository root with the project's environment:
``. scripts/ros_env.sh && .venv/bin/python scripts/make_bags.py [--only NAME]``.

``--rewrite-metadata`` instead re-muxes the committed bags as they are: every message (topic,
log and publish time, bytes) is copied unchanged into a new file written by the current
``BagWriter`` (so its schemas, channel metadata and ``rosbag2`` record are the current ones),
checked message by message against the original, then put in its place.
"""
import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from pwl_identifier.cli.demo import stop_process_group

ROOT = Path(__file__).resolve().parents[1]
BAGS = ROOT / 'bags'
CONFIG = ROOT / 'config'
BIN = Path(sys.executable).parent

SIMULATED = {
    'sdof_paper': ('sdof_paper.yaml', []),
    'sdof_paper_noise5': ('sdof_paper.yaml', ['--noise', '0.05', '--seed', '1']),
    'mdof3_paper': ('mdof3_paper.yaml', []),
    'mdof3_paper_noise5': ('mdof3_paper.yaml', ['--noise', '0.05', '--seed', '1']),
    'one_sided_stop': ('one_sided_stop.yaml', []),
    'cracked_beam': ('cracked_beam.yaml', []),
}
LIVE = 'sdof_live'


def simulate(name):
    cfg, extra = SIMULATED[name]
    subprocess.run([str(BIN / 'pwl_simulate'), '--params', str(CONFIG / cfg),
                    '-o', str(BAGS / f'{name}.mcap'), *extra], check=True)


def record_live():
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
    cfg = str(CONFIG / 'sdof_paper.yaml')
    out = BAGS / f'{LIVE}.mcap'
    procs = []
    try:
        rec = subprocess.Popen([str(BIN / 'pwl_bag'), 'record', str(out)], env=env,
                               start_new_session=True)
        procs.append(rec)
        ident = subprocess.Popen([sys.executable, '-m', 'pwl_identifier.ros.identifier_node',
                                  '--ros-args', '--params-file', cfg], env=env,
                                 start_new_session=True)
        procs.append(ident)
        time.sleep(3.0)   # let the recorder and the identifier subscribe
        sim = subprocess.run([sys.executable, '-m', 'pwl_sim.sim_node', '--ros-args',
                              '--params-file', cfg, '-p', 'realtime:=true',
                              '-p', 'wait_for_subscribers:=2', '-p', 'exit_when_done:=true'],
                             env=env, timeout=120)
        if sim.returncode != 0:
            raise SystemExit(f'pwl_sim_node exited with {sim.returncode}')
        time.sleep(2.0)   # the last window's estimate and a diagnostics period
    finally:
        for proc in reversed(procs):
            stop_process_group(proc, 10.0)
    if rec.returncode not in (0, None):
        raise SystemExit(f'pwl_bag record exited with {rec.returncode}')


def _messages(path):
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        return [(c.topic, m.log_time, m.publish_time, bytes(m.data))
                for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]


def rewrite_metadata(path):
    """Re-mux ``path`` (same messages, current metadata); raise if any message differs."""
    from pwl_identifier.io.bag.recover import recover
    tmp = path.with_suffix('.remux.tmp')
    try:
        recover(path, tmp)
        if _messages(tmp) != _messages(path):
            raise SystemExit(f'{path.name}: the re-muxed messages differ, left unchanged')
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--only', choices=[*SIMULATED, LIVE], default=None)
    ap.add_argument('--rewrite-metadata', action='store_true',
                    help='re-mux the existing bags (messages unchanged, metadata current)')
    args = ap.parse_args()
    BAGS.mkdir(exist_ok=True)
    if args.rewrite_metadata:
        for name in [*SIMULATED, LIVE]:
            if args.only in (None, name):
                rewrite_metadata(BAGS / f'{name}.mcap')
                print(f'{name}.mcap: metadata rewritten, messages unchanged')
        return
    for name in SIMULATED:
        if args.only in (None, name):
            simulate(name)
    if args.only in (None, LIVE):
        record_live()
    for f in sorted(BAGS.glob('*.mcap')):
        print(f'{f.name}: {f.stat().st_size / 1e6:.3f} MB')


if __name__ == '__main__':
    main()
