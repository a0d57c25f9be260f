"""The simulator and the identifier on two simulated hosts (issue 14, item 4): two network
namespaces joined by a veth pair, or by a user-space relay over TUN devices that drops and
delays packets (``netns_link``; this kernel has no netem). The namespaces, devices and
processes are the test's own and are removed afterwards.

Measured (``python -m pytest test/test_between_hosts.py -s`` prints each run's figures):
with the simulator's 5 ms writer heartbeat (``dds_profile``) 5 % loss + 20 ms delay loses no
window and no sample (Fast DDS's default 3 s heartbeat lost 6-16 messages per topic and a
window per run); at 20 % loss a third to a half of the samples cannot be repaired in time and
/diagnostics reports it as an error with the losses counted.
"""
import json
import subprocess
import time

import numpy as np
import pytest

import netns_link
from ros_helpers import PYTHON, ROOT, free_domain_id, ros_env

_WHY = netns_link.available()
pytestmark = [pytest.mark.ros, pytest.mark.skipif(_WHY is not None, reason=_WHY or '')]

CONFIG = ROOT / 'config' / 'sdof_paper.yaml'
DURATION = 10.0                             # s of 1 kHz samples: 19 windows of 1000, hop 500
WINDOWS = int((DURATION * 1000 - 1000) // 500 + 1)
ERROR = 2


def _run(tag: str, loss: float = 0.0, delay_s: float = 0.0, seed: int = 0) -> dict:
    """Identifier (with a probe) on host b, simulator on host a; the probe's summary."""
    with free_domain_id() as dom, netns_link.two_hosts(tag, loss, delay_s, seed) as \
            (na, ip_a, nb, ip_b, relay):
        env = ros_env(dom)
        procs = []
        try:
            cmd, e = netns_link.host_command(nb, ip_a, [
                PYTHON, '-m', 'pwl_identifier.identifier_node', '--ros-args',
                '--params-file', str(CONFIG)], env)
            procs.append(subprocess.Popen(cmd, env=e, cwd=ROOT, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
            cmd, e = netns_link.host_command(nb, ip_a, [
                PYTHON, str(ROOT / 'test' / 'host_probe.py'), '--windows', str(WINDOWS),
                '--timeout', str(DURATION + 60)], env)
            probe = subprocess.Popen(cmd, env=e, cwd=ROOT, stdout=subprocess.PIPE, text=True)
            procs.append(probe)
            time.sleep(2.0)
            cmd, e = netns_link.host_command(na, ip_b, [
                PYTHON, '-m', 'pwl_sim.sim_node', '--ros-args', '--params-file', str(CONFIG),
                '-p', f'duration:={DURATION}', '-p', 'wait_for_subscribers:=1'], env)
            procs.append(subprocess.Popen(cmd, env=e, cwd=ROOT, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
            out, _ = probe.communicate(timeout=DURATION + 90)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        r = json.loads(out)
        r['relay'] = None if relay is None else (relay.forwarded, relay.dropped)
    lags = np.asarray(r['lags_s'])
    # the stamps are simulation time: the lag over that of the least-delayed estimate
    r['lag_p99_s'] = float(np.percentile(lags - lags.min(), 99)) if lags.size else np.nan
    inp = next(v for k, v in r['worst'].items() if k.endswith(': input'))
    r['dropped'] = int(inp['values'].get('dropped', -1))
    r['load'] = next(v for k, v in r['worst'].items() if k.endswith(': load'))
    print(f"\n{tag}: loss {loss:.0%}, delay {delay_s * 1e3:.0f} ms: "
          f"{r['estimates'] + r['untrusted']}/{WINDOWS} windows, {r['dropped']} samples "
          f"dropped, lag p99 {r['lag_p99_s']:.2f} s, relay (forwarded, dropped) {r['relay']}; "
          f"load: {r['load']['message'][:160]}")
    return r


def test_a_clean_link_between_two_hosts_loses_nothing():
    r = _run('c')
    assert r['estimates'] + r['untrusted'] == WINDOWS
    assert r['dropped'] == 0


def test_5_percent_loss_and_20_ms_delay_lose_no_window_and_lag_under_2_s():
    r = _run('l', loss=0.05, delay_s=0.02, seed=1)
    assert r['relay'][1] > 100                      # the relay did drop packets
    assert r['estimates'] + r['untrusted'] == WINDOWS
    assert r['dropped'] == 0
    assert r['lag_p99_s'] < 2.0


def test_20_percent_loss_is_reported_as_an_error_with_the_losses_counted():
    r = _run('h', loss=0.20, delay_s=0.02, seed=2)
    assert r['estimates'] + r['untrusted'] < WINDOWS
    assert r['dropped'] > 0
    load = r['load']
    assert load['level'] == ERROR
    assert any(k.startswith('lost_since_report.') and int(v) > 0
               for k, v in load['values'].items()), load
