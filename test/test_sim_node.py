"""pwl_sim_node on a real ROS graph (own domain, loopback): the sample topics contract, truth,
pacing, loss-free fast mode, exits, parameter errors."""
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from pwl_identifier.method.parameters_file import load_description, load_parameters_file
from pwl_sim import excitation_from_parameters, simulate

from ros_helpers import RosProcesses, TestNode, free_domain_id, node_command, ros_env

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'config' / 'sdof_paper.yaml'
MDOF3 = ROOT / 'config' / 'mdof3_paper.yaml'
MODULE = 'pwl_sim.sim_node'
TOPICS = {'acceleration': 'accelerations', 'velocity': 'velocities',
          'displacement': 'positions', 'force': 'effort'}


def library(path, duration, **kw):
    flat = load_parameters_file(path)
    desc = load_description(flat)
    return desc, simulate(desc, duration, flat['rate_hz'],
                          excitation_from_parameters(flat, desc), **kw)


def subscribe_all(tn):
    from trajectory_msgs.msg import JointTrajectory
    return {t: tn.subscribe(JointTrajectory, '/' + t) for t in TOPICS}


def ns(t):
    return t.sec * 1_000_000_000 + t.nanosec


def flatten(msgs, fld):
    rows, times, stamps = [], [], []
    for m in msgs:
        s = ns(m.header.stamp)
        stamps.append(s)
        for p in m.points:
            rows.append(list(getattr(p, fld)))
            times.append(s + ns(p.time_from_start))
    return np.array(rows), np.array(times), np.array(stamps)


def test_fast_mode_contract_and_exit_when_done():
    duration, spm = 0.5, 7
    desc, sim = library(MDOF3, duration, noise=0.05, seed=11)
    n = sim.n_samples
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        subs = subscribe_all(tn)
        procs.start('sim', node_command(MODULE, params=MDOF3, realtime=False, duration=duration,
                                        samples_per_message=spm, noise=0.05, seed=11))
        assert tn.wait_for(lambda: all(sum(len(m.points) for m in s) >= n
                                       for s in subs.values()), 30), procs.output('sim')
        assert procs.wait('sim', 15) == 0, procs.output('sim')
        with tn.lock:
            got = {t: list(s) for t, s in subs.items()}
    assert 'Traceback' not in procs.output('sim')
    for topic, fld in TOPICS.items():
        msgs = got[topic]
        assert len(msgs) == -(-n // spm)                     # nothing lost, nothing doubled
        names = list(desc.forced) if topic == 'force' else list(desc.dofs)
        for m in msgs:
            assert list(m.joint_names) == names
            assert ns(m.points[0].time_from_start) == 0
            for p in m.points:
                for other in TOPICS.values():
                    assert len(getattr(p, other)) == (len(names) if other == fld else 0)
        rows, times, stamps = flatten(msgs, fld)
        # continuity: consecutive samples, 2 ms apart from t = 0 (500 Hz), stamps = first sample
        np.testing.assert_array_equal(times, np.arange(n) * 2_000_000)
        np.testing.assert_array_equal(stamps, np.arange(0, n, spm) * 2_000_000)
        # SI values: the library's samples (noise included, same seed)
        want = {'acceleration': sim.acceleration, 'velocity': sim.velocity,
                'displacement': sim.displacement, 'force': sim.force}[topic]
        np.testing.assert_array_equal(rows, want)


def test_truth_is_latched_and_sigint_exits_cleanly():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    desc = load_description(SDOF)
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        samples = subscribe_all(tn)
        proc = procs.start('sim', node_command(MODULE, params=SDOF, duration=0.0,
                                               realtime=True, start_time=100.0))
        # a running, unbounded simulation: samples arrive, stamped from start_time
        assert tn.wait_for(lambda: len(samples['displacement']) >= 20, 30), procs.output('sim')
        time.sleep(0.5)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        truth = tn.subscribe(JointState, '/pwl_sim_node/truth', qos)   # late subscriber
        assert tn.wait_for(lambda: len(truth) >= 1, 15), procs.output('sim')
        time.sleep(0.3)
        assert len(truth) == 1
        msg = truth[0]
        assert list(msg.name) == desc.parameter_names()
        assert list(msg.position) == [desc.truth[k] for k in desc.parameter_names()]
        assert ns(msg.header.stamp) == 100 * 10**9
        with tn.lock:
            first = samples['displacement'][0]
        assert ns(first.header.stamp) >= 100 * 10**9
        proc.send_signal(signal.SIGINT)
        assert procs.wait('sim', 15) == 0, procs.output('sim')
    assert 'Traceback' not in procs.output('sim')


def test_sigterm_exits_cleanly():
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        samples = subscribe_all(tn)
        proc = procs.start('sim', node_command(MODULE, params=SDOF, duration=0.0))
        assert tn.wait_for(lambda: len(samples['force']) >= 5, 30), procs.output('sim')
        proc.send_signal(signal.SIGTERM)
        assert procs.wait('sim', 15) == 0, procs.output('sim')
    assert 'Traceback' not in procs.output('sim')


def test_realtime_pacing():
    """1 s at 1 kHz in real time: the messages spread over about a second, not a burst."""
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        from trajectory_msgs.msg import JointTrajectory
        subscribe_all(tn)          # the node waits for a subscriber on every sample topic
        arrivals = []

        def cb(msg, info):
            # the publisher's own clock at publication (DDS source timestamp): the pacing of
            # the simulator, not how late this test's executor got to the message under load
            arrivals.append((info['source_timestamp'] * 1e-9, ns(msg.header.stamp)))
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        tn.node.create_subscription(JointTrajectory, '/velocity', cb,
                                    QoSProfile(depth=1000,
                                               reliability=ReliabilityPolicy.RELIABLE))
        procs.start('sim', node_command(MODULE, params=SDOF, duration=1.0, realtime=True,
                                        wait_for_subscribers=1))
        assert procs.wait('sim', 30) == 0, procs.output('sim')
        tn.wait_for(lambda: len(arrivals) >= 100, 5)       # the executor may lag under load
        time.sleep(0.2)
    assert len(arrivals) == 100
    wall = np.array([a[0] for a in arrivals])
    stamps = np.array([a[1] for a in arrivals]) * 1e-9
    span = wall[-1] - wall[0]
    assert 0.8 < span < 1.6, span
    # each message arrives about when its last sample is due (no drift): wall - stamp ~ const
    lag = (wall - wall[0]) - (stamps - stamps[0])
    assert np.abs(lag).max() < 0.25, np.abs(lag).max()


@pytest.mark.parametrize('extra,match', [
    (['-p', 'rate_hz:=-5.0'], 'rate_hz'),
    (['-p', 'samples_per_message:=0'], 'samples_per_message'),
    (['-p', 'excitation.x.type:=sawtooth'], 'excitation.x.type'),
    (['-p', 'f.xs:=-1.0'], 'f.xs'),
    (['-p', 'duration:=4'], 'duration'),                 # an integer for a double
    (['-p', 'excitation.x.amplitud:=3.0'], 'excitation.x.amplitud'),
])
def test_invalid_parameter_is_rejected_at_start(extra, match):
    with free_domain_id() as dom:
        cmd = node_command(MODULE, params=SDOF) + extra
        r = subprocess.run(cmd, cwd=ROOT, env=ros_env(dom), capture_output=True, text=True,
                           timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode != 0, out
    assert match in out and 'Traceback' not in out, out


def test_missing_true_value_is_named(tmp_path):
    text = SDOF.read_text().replace(', xs: 0.0004', '')
    p = tmp_path / 'no_xs.yaml'
    p.write_text(text)
    with free_domain_id() as dom:
        r = subprocess.run(node_command(MODULE, params=p), cwd=ROOT, env=ros_env(dom),
                           capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode != 0 and "'f.xs'" in out and 'Traceback' not in out, out


def test_exit_when_done_false_keeps_the_truth_available():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        samples = subscribe_all(tn)
        proc = procs.start('sim', node_command(MODULE, params=SDOF, duration=0.2,
                                               realtime=False, exit_when_done=False))
        assert tn.wait_for(lambda: sum(len(m.points) for m in samples['force']) >= 200, 30), \
            procs.output('sim')
        assert tn.wait_for(lambda: 'published' in procs.output('sim'), 15), procs.output('sim')
        assert procs.wait('sim', 1.0) is None                    # still running when done
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        truth = tn.subscribe(JointState, '/pwl_sim_node/truth', qos)
        assert tn.wait_for(lambda: len(truth) == 1, 15)
        assert sum(len(m.points) for m in samples['force']) == 200  # nothing after the end
        proc.send_signal(signal.SIGINT)
        assert procs.wait('sim', 15) == 0, procs.output('sim')
    assert 'Traceback' not in procs.output('sim')
