"""The identifier's QoS, reset service and the nodes' ``--help`` on a real ROS graph.

- ``reliability: best_effort`` makes the sample subscriptions match a sensor-style BEST_EFFORT
  publisher (``qos_profile_sensor_data``): estimates come; with the default (reliable) the same
  publisher never matches, and ``/diagnostics`` says why (the incompatible-QoS event);
- ``qos_overrides./<topic>.subscription.*`` (rclpy's QoSOverridingOptions) override one topic;
- ``~/reset`` (std_srvs/srv/Trigger) restarts the window;
- ``--help`` of both nodes prints every parameter with its description and default, exit 0.
"""
import subprocess

import numpy as np
import pytest

from pwl_identifier.io import cdr
from pwl_identifier.method.parameters_file import load_description, load_parameters_file
from pwl_sim import excitation_from_parameters, simulate
from ros_helpers import (PYTHON, ROOT, RosProcesses, TestNode, call_service, free_domain_id,
                         node_command)

pytestmark = pytest.mark.ros

CFG = 'config/sdof_paper.yaml'


def sdof_samples(duration=2.6):
    flat = load_parameters_file(ROOT / CFG)
    desc = load_description(flat)
    sim = simulate(desc, duration, flat['rate_hz'], excitation_from_parameters(flat, desc))
    t = np.arange(sim.acceleration.shape[0], dtype=np.int64) * 1_000_000
    return desc, t, sim


def sensor_publishers(tn):
    from rclpy.qos import qos_profile_sensor_data
    from trajectory_msgs.msg import JointTrajectory
    return {c: tn.node.create_publisher(JointTrajectory, c, qos_profile_sensor_data)
            for c in cdr.TOPIC_FIELD}


def publish(pubs, desc, t, sim, spm=10, pace_s=0.002, start=0, stop=None):
    import time
    arrays = {'acceleration': (sim.acceleration, desc.dofs), 'velocity': (sim.velocity, desc.dofs),
              'displacement': (sim.displacement, desc.dofs), 'force': (sim.force, desc.forced)}
    for s in range(start, t.shape[0] if stop is None else min(stop, t.shape[0]), spm):
        for c, (arr, names) in arrays.items():
            pubs[c].publish(cdr.encode_joint_trajectory(int(t[s]), list(names),
                                                        t[s:s + spm] - t[s], cdr.TOPIC_FIELD[c],
                                                        np.asarray(arr[s:s + spm], float)))
        time.sleep(pace_s)


def input_statuses(tn, diag):
    with tn.lock:
        return [s for d in diag for s in d.status if s.name.endswith(': input')]


def subscription_reliability(tn, topic):
    return {i.qos_profile.reliability.name
            for i in tn.node.get_subscriptions_info_by_topic(topic)}


def test_best_effort_publisher_feeds_the_node_when_configured():
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    desc, t, sim = sdof_samples(8.0)
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        est = tn.subscribe(JointState, '/pwl_identifier_node/estimate', raw=True)
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        procs.start('id', node_command('pwl_identifier.ros.identifier_node', params=CFG,
                                       reliability='best_effort', diagnostics_period=0.25))
        pubs = sensor_publishers(tn)
        assert tn.wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 20), \
            procs.output('id')
        assert subscription_reliability(tn, '/velocity') == {'BEST_EFFORT'}
        assert tn.wait_matched('/pwl_identifier_node/estimate', 20), procs.output('id')
        # best effort may lose messages under load (their samples cannot be aligned, so the
        # windows fill more slowly), so keep the stream going, one window's worth at a time,
        # until two estimates are in; 8 s of data is 15 windows' worth
        for s in range(0, t.shape[0], 1000):
            publish(pubs, desc, t, sim, start=s, stop=s + 1000)
            if tn.wait_for(lambda: len(est) >= 2, 0.5):
                break
        assert tn.wait_for(lambda: len(est) >= 2, 20), \
            (procs.output('id'), [s.message for s in input_statuses(tn, diag)[-2:]])
        tn.wait_for(lambda: len(input_statuses(tn, diag)) >= 2, 5)
        assert not any('incompatible QoS' in s.message for s in input_statuses(tn, diag))
        e = cdr.decode_joint_state(est[-1]).as_dict()
        assert abs(e['f.k1'] / desc.truth['f.k1'] - 1) < 0.05, e


def test_qos_mismatch_is_reported_on_diagnostics():
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    desc, t, sim = sdof_samples(0.5)
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        est = tn.subscribe(JointState, '/pwl_identifier_node/estimate', raw=True)
        diag = tn.subscribe(DiagnosticArray, '/diagnostics')
        procs.start('id', node_command('pwl_identifier.ros.identifier_node', params=CFG,
                                       diagnostics_period=0.25))   # default: reliable
        assert tn.wait_matched('/diagnostics', 20), procs.output('id')
        pubs = sensor_publishers(tn)
        publish(pubs, desc, t, sim)

        def reported():
            return any('incompatible QoS' in s.message and 'RELIABILITY' in s.message.upper()
                       for s in input_statuses(tn, diag))
        assert tn.wait_for(reported, 15), [s.message for s in input_statuses(tn, diag)[-2:]]
        st = [s for s in input_statuses(tn, diag) if 'incompatible QoS' in s.message][-1]
        assert st.level in (b'\x01', b'\x02', b'\x03')
        assert "parameter 'reliability'" in st.message
        assert all(p.get_subscription_count() == 0 for p in pubs.values())
        assert not est
        assert 'Traceback' not in procs.output('id')


def test_qos_overrides_and_reset_service():
    from std_srvs.srv import Trigger
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        procs.start('id', node_command('pwl_identifier.ros.identifier_node', params=CFG, **{
            'qos_overrides./velocity.subscription.reliability': 'best_effort',
            'qos_overrides./velocity.subscription.depth': 7}))
        assert tn.wait_for(lambda: subscription_reliability(tn, '/velocity'), 20), \
            procs.output('id')
        assert subscription_reliability(tn, '/velocity') == {'BEST_EFFORT'}
        assert tn.wait_for(lambda: subscription_reliability(tn, '/force'), 10)
        assert subscription_reliability(tn, '/force') == {'RELIABLE'}
        # the depth is not in the graph's endpoint info: ask the node's parameter service
        from rcl_interfaces.srv import GetParameters
        params = tn.node.create_client(GetParameters, '/pwl_identifier_node/get_parameters')
        assert params.wait_for_service(timeout_sec=10)
        res = call_service(tn, params, GetParameters.Request(names=[
            'qos_overrides./velocity.subscription.depth',
            'qos_overrides./force.subscription.reliability']))
        assert res is not None
        depth, force = res.values
        assert depth.integer_value == 7 and force.string_value == 'reliable'
        client = tn.node.create_client(Trigger, '/pwl_identifier_node/reset')
        assert client.wait_for_service(timeout_sec=10)
        res = call_service(tn, client, Trigger.Request())
        assert res is not None
        assert res.success and res.message.startswith('window restarted'), res


def test_a_bad_reliability_stops_the_node_with_one_line():
    out = subprocess.run(node_command('pwl_identifier.ros.identifier_node', params=CFG,
                                      reliability='sometimes'), capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert out.returncode == 2
    assert "reliability" in out.stderr and "'best_effort'" in out.stderr, out.stderr


@pytest.mark.parametrize('module,names', [
    ('pwl_identifier.ros.identifier_node', ['dofs', 'links', 'window', 'hop', 'order',
                                            'reliability', 'qos_depth', 'stale_timeout',
                                            'qos_overrides']),
    ('pwl_sim.sim_node', ['dofs', 'links', 'rate_hz', 'duration', 'realtime', 'noise', 'seed',
                          'excitation.<dof>.type', 'initial.<dof>.x']),
])
def test_node_help_lists_parameters_and_exits_0(module, names):
    out = subprocess.run([PYTHON, '-m', module, '--help'], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith('usage: ')
    for n in names:
        assert f'\n  {n}' in out.stdout, n
    if module == 'pwl_identifier.ros.identifier_node':
        from pwl_identifier.contract import SETTINGS
        for s in SETTINGS:
            assert f'\n  {s.name}  [' in out.stdout
            assert ' '.join(s.description.split()[:4]) in ' '.join(out.stdout.split()), s.name
        assert '  window  [1000]' in out.stdout and "reliability  ['reliable']" in out.stdout
