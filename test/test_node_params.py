"""pwl_identifier_node parameters: rejected at start with a message naming the parameter (no
traceback), and runtime changes validated (rejected with a reason, or applied)."""
import subprocess

import pytest

from ros_helpers import (PYTHON, ROOT, RosProcesses, TestNode, call_service, free_domain_id,
                         node_command, ros_env)

pytestmark = pytest.mark.ros
MOD = 'pwl_identifier.ros.identifier_node'


@pytest.mark.parametrize('args, expect', [
    (dict(order=4), "'order'"),
    (dict(order=8), "'order'"),
    (dict(window=21, params='config/mdof3_paper.yaml'), "'window'"),  # not > 21 unknowns
    # N1: > 21 unknowns at p = 9, but the order check's p + 2 = 11 fit has 24: used to crash
    (dict(window=22, params='config/mdof3_paper.yaml'), "24 unknowns of the order check"),
    (dict(max_mse_ratio=0.5), "'max_mse_ratio'"),
    (dict(window=5), "'window'"),            # below the descriptor's range
    (dict(hop=0), "'hop'"),
    (dict(scheme='both'), "'scheme'"),
    (dict(lowpass_hz=-1.0), "'lowpass_hz'"),
    (dict(lowpass_hz=800.0, sample_rate_hz=1000.0), "'lowpass_hz'"),
    (dict(align_tolerance=0.7), "'align_tolerance'"),
    (dict(max_condition='big'), "'max_condition'"),   # wrong type
    ({'f.spring': 'cubic'}, "'f.spring'"),
    ({'f.between': ['ground', 'x9']}, "'f.between'"),
])
def test_invalid_parameter_exits_naming_it(args, expect):
    args = {'params': 'config/sdof_paper.yaml', **args}
    with free_domain_id() as dom:
        proc = subprocess.run(node_command(MOD, **args),
                              env=ros_env(dom), cwd=ROOT, capture_output=True, text=True,
                              timeout=30)
    assert proc.returncode == 2, proc.stderr
    assert expect in proc.stderr
    assert 'Traceback' not in proc.stderr + proc.stdout


def test_missing_description_names_the_key():
    with free_domain_id() as dom:
        proc = subprocess.run([PYTHON, '-m', MOD], env=ros_env(dom), cwd=ROOT,
                              capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert "missing parameter 'dofs'" in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_runtime_changes_are_validated():
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    def pv(name, **kw):
        v = ParameterValue(**kw)
        return Parameter(name=name, value=v)

    I, S, D = ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_STRING, \
        ParameterType.PARAMETER_DOUBLE
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        procs.start('id', node_command(MOD, params='config/sdof_paper.yaml'))
        cli = tn.node.create_client(SetParameters, '/pwl_identifier_node/set_parameters')
        get = tn.node.create_client(GetParameters, '/pwl_identifier_node/get_parameters')
        assert cli.wait_for_service(timeout_sec=20), procs.output('id')

        def call(*params):
            res = call_service(tn, cli, SetParameters.Request(parameters=list(params)))
            assert res is not None, procs.output('id')
            return res.results

        r = call(pv('order', type=I, integer_value=4))
        assert not r[0].successful and 'order' in r[0].reason
        r = call(pv('scheme', type=S, string_value='both'))
        assert not r[0].successful and 'scheme' in r[0].reason
        r = call(pv('window', type=I, integer_value=7))
        assert not r[0].successful and 'window' in r[0].reason
        r = call(pv('dofs', type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=['y']))
        assert not r[0].successful
        r = call(pv('order', type=I, integer_value=7))
        assert r[0].successful, r[0].reason
        r = call(pv('lowpass_hz', type=D, double_value=100.0))
        assert r[0].successful, r[0].reason
        res = call_service(tn, get, GetParameters.Request(names=['order', 'scheme', 'lowpass_hz']))
        assert res is not None
        vals = res.values
        assert vals[0].integer_value == 7 and vals[1].string_value == 'joint'
        assert vals[2].double_value == 100.0
        assert procs.procs['id'].poll() is None
        assert procs.stop('id') == 0
        assert 'Traceback' not in procs.output('id')


def test_n1_runtime_window_the_order_check_cannot_solve_is_refused_not_fatal():
    """N1: set_parameters window:=22 on the 3-DOF node was accepted, then the node died
    without replying (the order check's p + 2 fit needs more than 24 samples)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    I, B = ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_BOOL
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        procs.start('id', node_command(MOD, params='config/mdof3_paper.yaml'))
        cli = tn.node.create_client(SetParameters, '/pwl_identifier_node/set_parameters')
        assert cli.wait_for_service(timeout_sec=20), procs.output('id')

        def call(*params):
            res = call_service(tn, cli, SetParameters.Request(parameters=[
                Parameter(name=n, value=ParameterValue(type=t, **{f: v})) for n, t, f, v in
                params]))
            assert res is not None, procs.output('id')
            return res.results

        r = call(('window', I, 'integer_value', 22))
        assert not r[0].successful and 'order check' in r[0].reason, r[0].reason
        r = call(('order_check', B, 'bool_value', False), ('window', I, 'integer_value', 22))
        assert all(x.successful for x in r), [x.reason for x in r]
        r = call(('order_check', B, 'bool_value', True))
        assert not r[0].successful and "'window'" in r[0].reason
        assert procs.procs['id'].poll() is None
        assert procs.stop('id') == 0
        assert 'Traceback' not in procs.output('id')


@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
def test_clean_exit_on_signal(sig):
    import os
    import signal
    import time
    with free_domain_id() as dom, RosProcesses(dom) as procs, TestNode(dom) as tn:
        proc = procs.start('id', node_command(MOD, params='config/sdof_paper.yaml'))
        assert tn.wait_for(lambda: tn.node.count_publishers('/diagnostics') > 0, 20)
        time.sleep(0.3)
        os.kill(proc.pid, getattr(signal, sig))
        assert proc.wait(10) == 0
        out = procs.output('id')
    assert 'Traceback' not in out
