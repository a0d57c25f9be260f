"""Two simulated hosts: Linux network namespaces joined by a veth pair, or by a user-space
relay over TUN devices that drops and delays packets (this kernel has no netem).

Only the namespaces and devices made here carry traffic beyond loopback; every process run in
them uses loopback discovery plus the other host as its one static peer
(``ROS_STATIC_PEERS``). Everything is removed on exit, also after a failure.

Needs root (``CAP_NET_ADMIN``) and ``ip``; `available()` says why not where it cannot work.
"""
from __future__ import annotations

import ctypes
import fcntl
import heapq
import json
import os
import random
import select
import shutil
import struct
import subprocess
import threading
import time
from contextlib import contextmanager

import numpy as np

from ros_helpers import PYTHON, ROOT, free_domain_id, ros_env

__all__ = ['available', 'two_hosts', 'Relay', 'host_command', 'run_pair', 'summary']

_CLONE_NEWNET = 0x40000000
_TUNSETIFF = 0x400454ca
_IFF_TUN, _IFF_NO_PI = 0x0001, 0x1000


def available() -> str | None:
    """``None`` when namespaces can be made here, else the reason why not."""
    if os.geteuid() != 0:
        return 'network namespaces need root'
    if shutil.which('ip') is None:
        return "no 'ip' command (iproute2)"
    if not os.path.exists('/dev/net/tun'):
        return 'no /dev/net/tun'
    name = f'pwlprobe{os.getpid()}'
    r = subprocess.run(['ip', 'netns', 'add', name], capture_output=True, text=True)
    if r.returncode != 0:
        return f'ip netns add failed: {r.stderr.strip()}'
    subprocess.run(['ip', 'netns', 'del', name], capture_output=True)
    return None


def _ip(*args):
    subprocess.run(['ip', *args], check=True, capture_output=True, text=True)


def _setns(path: str) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(path, os.O_RDONLY)
    try:
        if libc.setns(fd, _CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f'setns {path}')
    finally:
        os.close(fd)


def _open_tun(netns: str, name: str) -> int:
    """A TUN device ``name`` made in namespace ``netns`` (it lives while the fd is open)."""
    result, error = [], []

    def make():     # setns changes the calling thread only: do it in a thread of its own
        try:
            _setns(f'/run/netns/{netns}')
            fd = os.open('/dev/net/tun', os.O_RDWR)
            fcntl.ioctl(fd, _TUNSETIFF, struct.pack('16sH', name.encode(), _IFF_TUN | _IFF_NO_PI))
            result.append(fd)
        except Exception as exc:  # noqa: BLE001 - reported in the caller's thread
            error.append(exc)
    t = threading.Thread(target=make)
    t.start()
    t.join()
    if error:
        raise error[0]
    return result[0]


class Relay:
    """Copies IP packets between two TUN devices, dropping each with probability ``loss`` and
    delaying the others by ``delay_s`` (both directions, independently, seeded)."""

    def __init__(self, fd_a: int, fd_b: int, loss: float = 0.0, delay_s: float = 0.0,
                 seed: int = 0):
        self.fds = (fd_a, fd_b)
        self.loss, self.delay_s = loss, delay_s
        self._rng = random.Random(seed)
        self.forwarded = self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='relay', daemon=True)

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        self._thread.join(5)

    def _run(self):
        queue: list = []        # (due, seq, out fd, packet)
        seq = 0
        a, b = self.fds
        while not self._stop.is_set():
            timeout = 0.05 if not queue else max(0.0, min(0.05, queue[0][0] - time.monotonic()))
            ready, _, _ = select.select([a, b], [], [], timeout)
            now = time.monotonic()
            for fd in ready:
                try:
                    packet = os.read(fd, 65536)
                except OSError:
                    continue
                if self._rng.random() < self.loss:
                    self.dropped += 1
                    continue
                seq += 1
                heapq.heappush(queue, (now + self.delay_s, seq, b if fd == a else a, packet))
            while queue and queue[0][0] <= time.monotonic():
                _, _, out, packet = heapq.heappop(queue)
                try:
                    os.write(out, packet)
                    self.forwarded += 1
                except OSError:
                    pass


@contextmanager
def two_hosts(tag: str, loss: float = 0.0, delay_s: float = 0.0, seed: int = 0):
    """Namespaces ``pwl<tag>a`` and ``pwl<tag>b`` joined by a veth pair (no ``loss`` or
    ``delay_s``) or by a `Relay`; yields ``(netns_a, ip_a, netns_b, ip_b, relay or None)``."""
    na, nb = f'pwl{tag}a', f'pwl{tag}b'
    ip_a, ip_b = '10.231.7.1', '10.231.7.2'
    relay, fds = None, []
    for n in (na, nb):
        subprocess.run(['ip', 'netns', 'del', n], capture_output=True)   # a stale one
        _ip('netns', 'add', n)
        _ip('-n', n, 'link', 'set', 'lo', 'up')
    try:
        if not loss and not delay_s:
            va, vb = f'pv{tag}a'[:15], f'pv{tag}b'[:15]
            _ip('link', 'add', va, 'type', 'veth', 'peer', 'name', vb)
            _ip('link', 'set', va, 'netns', na)
            _ip('link', 'set', vb, 'netns', nb)
            for n, dev, ip in ((na, va, ip_a), (nb, vb, ip_b)):
                _ip('-n', n, 'addr', 'add', f'{ip}/24', 'dev', dev)
                _ip('-n', n, 'link', 'set', dev, 'up')
        else:
            ta, tb = f'pt{tag}a'[:15], f'pt{tag}b'[:15]
            fds = [_open_tun(na, ta), _open_tun(nb, tb)]
            for n, dev, ip, peer in ((na, ta, ip_a, ip_b), (nb, tb, ip_b, ip_a)):
                _ip('-n', n, 'addr', 'add', ip, 'peer', peer, 'dev', dev)
                _ip('-n', n, 'link', 'set', dev, 'mtu', '1500', 'up')
            relay = Relay(*fds, loss=loss, delay_s=delay_s, seed=seed).start()
        yield na, ip_a, nb, ip_b, relay
    finally:
        if relay is not None:
            relay.stop()
        for fd in fds:
            os.close(fd)
        for n in (na, nb):
            subprocess.run(['ip', 'netns', 'del', n], capture_output=True)


def host_command(netns: str, peer_ip: str, argv: list, env: dict) -> tuple[list, dict]:
    """``argv`` run in ``netns`` with loopback discovery and ``peer_ip`` as its static peer."""
    env = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_STATIC_PEERS=peer_ip)
    return ['ip', 'netns', 'exec', netns, *argv], env


CONFIG = ROOT / 'config' / 'sdof_paper.yaml'
DURATION = 10.0                             # s of 1 kHz samples: 19 windows of 1000, hop 500
WINDOWS = int((DURATION * 1000 - 1000) // 500 + 1)


def run_pair(tag: str, loss: float = 0.0, delay_s: float = 0.0, seed: int = 0,
             config=CONFIG, duration: float = DURATION, windows: int = WINDOWS,
             sim_args=()) -> dict:
    """The identifier (and a `host_probe`) on host b, the simulator on host a, real time;
    the probe's summary with ``relay`` (forwarded, dropped packets), ``lag_p99_s`` (over the
    least-delayed estimate: the stamps are simulation time), ``dropped`` (samples the aligner
    dropped), ``gaps``, and the worst ``load`` and ``input`` statuses. ``sim_args``: more
    ``-p name:=value`` arguments of the simulator."""
    with free_domain_id() as dom, two_hosts(tag, loss, delay_s, seed) as \
            (na, ip_a, nb, ip_b, relay):
        env = ros_env(dom)
        procs = []
        try:
            cmd, e = host_command(nb, ip_a, [
                PYTHON, '-m', 'pwl_identifier.ros.identifier_node', '--ros-args',
                '--params-file', str(config)], env)
            procs.append(subprocess.Popen(cmd, env=e, cwd=ROOT, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
            cmd, e = host_command(nb, ip_a, [
                PYTHON, str(ROOT / 'test' / 'host_probe.py'), '--windows', str(windows),
                '--timeout', str(duration + 60)], env)
            probe = subprocess.Popen(cmd, env=e, cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
            procs.append(probe)
            probe.stderr.readline()         # 'ready': the probe hears the identifier
            cmd, e = host_command(na, ip_b, [
                PYTHON, '-m', 'pwl_sim.sim_node', '--ros-args', '--params-file', str(config),
                '-p', f'duration:={duration}', '-p', 'wait_for_subscribers:=1', *sim_args], env)
            procs.append(subprocess.Popen(cmd, env=e, cwd=ROOT, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
            out, _ = probe.communicate(timeout=duration + 90)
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
    r.update(loss=loss, delay_s=delay_s, expected=windows)
    r['windows'] = r['estimates'] + r['untrusted']
    ends = [round(s * 1e-6) for s in r['stamps_ns']]       # ms of the window's last sample
    r['missing'] = sorted(set(range(999, int(duration * 1000), 500)[:windows]) - set(ends))
    lags = np.asarray(r['lags_s'])
    r['lag_p99_s'] = float(np.percentile(lags - lags.min(), 99)) if lags.size else np.nan
    inp = next(v for k, v in r['worst'].items() if k.endswith(': input'))
    r['input'] = inp
    r['dropped'] = int(inp['values'].get('dropped', -1))
    r['gaps'] = int(inp['values'].get('gaps', -1))
    r['load'] = next(v for k, v in r['worst'].items() if k.endswith(': load'))
    return r


def summary(r: dict) -> str:
    """One line: the windows, the losses, the lag and the worst load status of a run."""
    return (f"loss {r['loss']:.0%}, delay {r['delay_s'] * 1e3:.0f} ms: "
            f"{r['windows']}/{r['expected']} windows (missing: {r['missing']}), "
            f"{r['dropped']} samples dropped, "
            f"{r['gaps']} gaps, lag p99 {r['lag_p99_s']:.2f} s, relay (forwarded, dropped) "
            f"{r['relay']}; load: {r['load']['message'][:120]}")
