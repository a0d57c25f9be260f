"""Honest load reporting (issue 14, item 1): the identifier's ``load`` status on /diagnostics.

The true lag runs from a sample's own stamp to the publication of its window's estimate (the
node's clock), so the wait in the DDS reader queue counts; losses for want of speed are ERROR,
each cause named apart from ordinary input gaps.
"""
import math

import pytest

from pwl_identifier.ros.diagnostics import ERROR, OK, WARN
from pwl_identifier.ros.load import LOAD_CAUSES, load_report


def test_keeping_up_is_ok_with_the_lag_percentiles():
    r = load_report([0.010, 0.020, 0.030, 0.5], max_lag_s=2.0, pending_lag_s=0.05,
                    input_lag_s=0.004)
    assert r.level == OK and r.message.startswith('keeping up')
    assert r.values['lag_ms_p50'] == '30.000' and r.values['lag_ms_max'] == '500.000'
    assert r.values['lag_ms_p99'] == '500.000' and r.values['estimates_since_report'] == '4'
    assert r.values['pending_lag_ms'] == '50.000' and r.values['input_lag_ms_max'] == '4.000'
    assert r.values['lag_reference'].startswith('the sample stamps')
    r = load_report([], max_lag_s=2.0)         # nothing to judge yet: OK, no made-up lag
    assert r.level == OK and 'lag_ms_p50' not in r.values


@pytest.mark.parametrize('where', ['lags', 'pending', 'input'])
def test_a_lag_beyond_the_limit_warns_and_says_which(where):
    kw = dict(lags_s=[0.1], max_lag_s=1.0, pending_lag_s=0.1, input_lag_s=0.1)
    kw[{'lags': 'lags_s', 'pending': 'pending_lag_s', 'input': 'input_lag_s'}[where]] = \
        [0.1, 2.5] if where == 'lags' else 2.5
    r = load_report(**kw)
    assert r.level == WARN
    name = {'lags': 'estimate lag', 'pending': 'oldest unpublished window',
            'input': 'input lag'}[where]
    assert f'falling behind the input: {name} 2.5 s > 1 s (max_lag_windows)' in r.message
    assert load_report(**{**kw, 'max_lag_s': 3.0}).level == OK       # the limit is the limit


@pytest.mark.parametrize('kind', sorted(LOAD_CAUSES))
def test_each_loss_for_want_of_speed_is_an_error_naming_its_cause(kind):
    r = load_report([0.01], max_lag_s=1.0, losses={kind: (3, 30, 'velocity: 30 sample(s)')})
    assert r.level == ERROR
    assert r.message.startswith(LOAD_CAUSES[kind] + ' (3x, 30 samples, last: velocity')
    assert r.values[f'lost_since_report.{kind}'] == '30'
    others = [t for k, t in LOAD_CAUSES.items() if k != kind]
    assert not any(t in r.message for t in others) and 'input gaps' not in r.message
    assert load_report([0.01], max_lag_s=1.0, losses={kind: (0, 0, '')}).level == OK


def test_errors_come_first_and_windows_skipped_by_design_only_warn():
    r = load_report([5.0], max_lag_s=1.0, losses={'never_received': (4, 0, 'force: 4'),
                                                  'late_topic': (1, 7, 'force: 7')})
    assert r.level == ERROR
    assert r.message.index('messages never received') < r.message.index('late topic') < \
        r.message.index('falling behind')
    r = load_report([0.01], max_lag_s=1.0, losses={'skipped_windows': (2, 0, '')},
                    skipped_by_design=True)
    assert r.level == WARN and 'latest_only is on' in r.message


def test_stamps_in_another_time_base_are_measured_from_the_least_delayed_message():
    offset = 1.76e9                      # e.g. a simulator starting at t = 0, wall-clock node
    r = load_report([offset + 0.02, offset + 3.0], max_lag_s=1.0, pending_lag_s=offset + 0.5,
                    input_lag_s=offset + 0.01, clock_offset_s=offset)
    assert r.level == WARN and 'estimate lag 3 s' in r.message
    assert r.values['lag_ms_max'] == '3000.000' and math.isclose(
        float(r.values['pending_lag_ms']), 500.0, abs_tol=1e-3)
    assert 'not in this node' in r.values['lag_reference']
    r = load_report([0.02], max_lag_s=1.0, clock_offset_s=0.001)   # same clock: the true lag
    assert r.values['lag_ms_max'] == '20.000' and 'clock_offset_s' not in r.values


def _load_run(delay_s: float, timeout: float = 8.0, script='slow_fit_identifier.py', **over):
    """pwl_sim_node (real time, 1 kHz, 10 samples/message) -> an identifier whose fit sleeps
    ``delay_s``; window 200, hop 100, lag limit 2 windows = 0.4 s. Returns (wall time the first
    window was complete, [(wall time, level, message, values) of each load status], output)."""
    import sys
    import time

    from diagnostic_msgs.msg import DiagnosticArray
    from trajectory_msgs.msg import JointTrajectory

    from ros_helpers import ROOT, RosProcesses, TestNode, free_domain_id, node_command

    samples, loads = [], []
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        def on_acc(msg):
            samples.append((time.monotonic(), len(msg.points)))

        def on_diag(msg):
            for s in msg.status:
                if s.name.endswith(': load'):
                    loads.append((time.monotonic(), s.level[0], s.message,
                                  {kv.key: kv.value for kv in s.values}))
        tn.node.create_subscription(JointTrajectory, '/acceleration', on_acc, 1000)
        for topic in ('/velocity', '/displacement', '/force'):   # the simulator waits for 2
            tn.node.create_subscription(JointTrajectory, topic, lambda _m: None, 1000)
        tn.node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)
        cmd = node_command('pwl_identifier.ros.identifier_node', params='config/sdof_paper.yaml',
                           **{'window': 200, 'hop': 100, 'order_check': False,
                              'max_lag_windows': 2.0, **over})
        cmd[1:3] = [str(ROOT / 'test' / script), str(delay_s)]
        assert cmd[0] == sys.executable
        procs.start('ident', cmd)
        assert tn.wait_for(lambda: bool(loads), 20), procs.output('ident')
        procs.start('sim', node_command('pwl_sim.sim_node', params='config/sdof_paper.yaml',
                                        wait_for_subscribers=2, duration=timeout))
        assert tn.wait_for(lambda: sum(n for _t, n in samples) >= 200, 20), procs.output('sim')
        first_window = next(t for t, _ in _cumulative(samples) if _ >= 200)
        tn.wait_for(lambda: time.monotonic() > first_window + timeout - 1.0, timeout)
        out = procs.output('ident')
    return first_window, [x for x in loads if x[0] >= first_window], out


def _cumulative(samples):
    n = 0
    for t, k in list(samples):
        n += k
        yield t, n


@pytest.mark.ros
def test_a_node_whose_fit_is_too_slow_says_so_on_diagnostics_within_2_s():
    # control: the same graph with the real fit keeps up (no lag warning) once warm: the very
    # first fit (first calls into numpy/scipy) may take ~0.7 s on this machine and is reported
    first, loads, out = _load_run(0.0)
    warm = [x for x in loads if x[0] > first + 2.5]
    assert len(warm) >= 3, (out, loads)
    assert all(level == OK for _t, level, _m, _v in warm), [m for *_x, m, _v in warm]
    assert all('lag_ms_p99' in v for *_x, v in warm), warm
    # every fit sleeps 1 s while a window completes every 0.1 s
    first, loads, out = _load_run(1.0)
    warned = [(t, m, v) for t, level, m, v in loads if level >= WARN]
    assert warned, [m for *_x, m, _v in loads]
    t, msg, values = warned[0]
    assert t - first <= 2.0, (t - first, msg)
    assert 'falling behind the input' in msg and 'max_lag_windows' in msg, msg
    assert float(values['pending_lag_ms']) > 400.0, values
    assert 'not in this node' in values['lag_reference']      # the simulator starts at t = 0
    # and it stays said while the fits stay slow (the lag grows: windows queue up)
    later = [(level, m) for t, level, m, _v in loads if t > first + 2.5]
    assert later and all(level >= WARN for level, _m in later), later
    assert 'Traceback' not in out


@pytest.mark.ros
def test_messages_lost_to_a_full_reader_queue_are_an_error_naming_the_cause():
    # every sample callback sleeps 6 ms: 4 topics x 100 messages/s need 400/s, it takes ~160/s;
    # with a reader queue of 5 messages the rest is overwritten before the callback takes it
    first, loads, out = _load_run(0.006, script='slow_identifier.py', qos_depth=5,
                                  max_lag_windows=1000.0)
    errors = [(t, m, v) for t, level, m, v in loads if level == ERROR]
    assert errors, [m for *_x, m, _v in loads]
    t, msg, values = errors[0]
    assert t - first <= 2.0, (t - first, msg)
    assert msg.startswith('lost messages: gaps in the publication sequence'), msg
    assert 'waited' in msg and 'reader queue' in msg, msg
    assert int(values['lost_since_report.lost_messages']) > 0
    assert 'input gaps' not in msg and 'Traceback' not in out


@pytest.mark.ros
@pytest.mark.parametrize('value', [0.0, -1.0, 2e6])
def test_an_invalid_max_lag_windows_exits_naming_it(value):
    import subprocess

    from ros_helpers import ROOT, free_domain_id, node_command, ros_env
    with free_domain_id() as dom:
        proc = subprocess.run(node_command('pwl_identifier.ros.identifier_node',
                                           params='config/sdof_paper.yaml',
                                           max_lag_windows=value),
                              env=ros_env(dom), cwd=ROOT, capture_output=True, text=True,
                              timeout=30)
    assert proc.returncode == 2, proc.stderr
    assert "'max_lag_windows'" in proc.stderr and 'Traceback' not in proc.stderr + proc.stdout
