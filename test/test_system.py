"""The system description: parsing the parameters file, validation messages that name the key."""
import numpy as np
import pytest

from pwl_identifier import DescriptionError, SystemDescription, load_description
from pwl_identifier.method.parameters_file import load_parameters_file
from pwl_identifier.method.system import flatten_parameters
from reference_sim import CONFIG


def base(**change):
    p = {'dofs': ['x1', 'x2'], 'links': ['f', 'g'], 'forced': ['x2'],
         'f': {'between': ['ground', 'x1'], 'spring': 'pwl'},
         'g': {'between': ['x1', 'x2'], 'spring': 'linear'}}
    p.update(change)
    return p


def test_paper_configs():
    sdof = load_description(CONFIG / 'sdof_paper.yaml')
    assert sdof.dofs == ('x',) and sdof.forced == ('x',)
    assert sdof.truth == {'x.m': 25.0, 'f.c': 15.0, 'f.k1': 330000.0, 'f.k2': 1500000.0,
                          'f.xs': 0.0004}
    m3 = load_description(CONFIG / 'mdof3_paper.yaml')
    assert m3.dofs == ('x1', 'x2', 'x3') and [lk.name for lk in m3.links] == ['f', 'g', 'h']
    assert m3.parameter_names()[:3] == ['x1.m', 'x2.m', 'x3.m']
    assert m3.require_truth() == m3.truth
    # Eq. (27): f(x1) - g(x2 - x1) on x1, g(x2 - x1) - h(x3 - x2) on x2, h(x3 - x2) on x3.
    assert np.array_equal(m3.incidence(), [[1, 0, 0], [-1, 1, 0], [0, -1, 1]])


def test_round_trip_parameters():
    d = SystemDescription.from_parameters(base())
    assert SystemDescription.from_parameters(d.to_parameters()) == d
    assert d.parameter_names() == ['x1.m', 'x2.m', 'f.c', 'f.k1', 'f.k2', 'f.xs', 'g.c', 'g.k']


def test_flat_and_nested_are_the_same():
    assert (SystemDescription.from_parameters(flatten_parameters(base()))
            == SystemDescription.from_parameters(base()))


@pytest.mark.parametrize('change,key', [
    ({'f': {'between': ['ground', 'x9']}}, "f.between': unknown DOF 'x9'"),
    ({'links': ['f']}, "DOF 'x2' has no link"),
    ({'forced': ['x7']}, "'forced': unknown DOF 'x7'"),
    ({'f': {'between': ['x1', 'x1']}}, "'f.between': both ends"),
    ({'f': {'between': ['ground']}}, "'f.between' must name two ends"),
    ({'f': {'between': ['ground', 'x1'], 'spring': 'cubic'}}, "'f.spring' must be one of"),
    ({'dofs': ['x1', 'x1']}, "DOF 'x1' is listed twice"),
    ({'dofs': 'x1'}, "'dofs' must be a list of names"),
    ({'links': ['f', 'g', 'h']}, "missing key 'h.between'"),
    ({'dofs': ['ground', 'x2']}, "invalid DOF name 'ground'"),
    ({'links': ['f', 'x1']}, "missing key 'x1.between'"),
    ({'x1': {'m': -1.0}}, "'x1.m' must be positive"),
    ({'x1': {'m': 'heavy'}}, "'x1.m' must be a finite number"),
    ({'g': {'between': ['x1', 'x2'], 'spring': 'linear', 'k1': 3.0}}, "'g.k1' given for a linear"),
    ({'f': {'between': ['ground', 'x1'], 'k': 3.0}}, "'f.k' given for a pwl link"),
])
def test_invalid_descriptions_name_the_key(change, key):
    with pytest.raises(DescriptionError) as err:
        SystemDescription.from_parameters(base(**change))
    assert key in str(err.value)


def test_missing_top_level_keys():
    with pytest.raises(DescriptionError, match="missing key 'links'"):
        SystemDescription.from_parameters({'dofs': ['x']})


def test_missing_mass_for_the_simulator():
    d = SystemDescription.from_parameters(base())
    with pytest.raises(DescriptionError, match="needs 'x1.m'"):
        d.require_truth()


def test_parameters_file_sections(tmp_path):
    f = tmp_path / 'p.yaml'
    f.write_text('/**:\n  ros__parameters:\n    a: 1\n    b: {c: 2}\n'
                 'my_node:\n  ros__parameters:\n    a: 3\n')
    assert load_parameters_file(f, 'my_node') == {'a': 3, 'b.c': 2}
    assert load_parameters_file(f, '/ns/my_node') == {'a': 3, 'b.c': 2}
    assert load_parameters_file(f, 'other') == {'a': 1, 'b.c': 2}


@pytest.mark.parametrize('text,match', [
    ('[1, 2]', 'expected a mapping'),
    ('a: {b: 1}', "has no 'ros__parameters'"),
    ('a: [unclosed', 'not valid YAML'),
])
def test_bad_parameters_files(tmp_path, text, match):
    f = tmp_path / 'p.yaml'
    f.write_text(text)
    with pytest.raises(DescriptionError, match=match):
        load_parameters_file(f)


def test_missing_file(tmp_path):
    with pytest.raises(DescriptionError, match='cannot read'):
        load_description(tmp_path / 'nope.yaml')


# ---- issue 10 T3: one loader, read as rcl reads the nodes' --params-file -------------------

def _params_file(tmp_path, body):
    f = tmp_path / 'p.yaml'
    f.write_text('/**:\n  ros__parameters:\n' + ''.join(f'    {line}\n' for line in body))
    return f


def test_parameters_file_refuses_recursive_alias(tmp_path):
    f = tmp_path / 'p.yaml'
    f.write_text('/**:\n  ros__parameters: &r\n    dofs: [x]\n    self: *r\n')
    with pytest.raises(DescriptionError, match=r'line 4: alias \*r refused'):
        load_description(f)


def test_parameters_file_refuses_alias_bomb_without_expanding_it(tmp_path):
    import subprocess
    import sys
    rows = ['a0: &a0 [x, x, x, x, x, x, x, x, x]']
    rows += [f'a{i}: &a{i} [' + ', '.join([f'*a{i - 1}'] * 9) + ']' for i in range(1, 9)]
    rows += ['dofs: *a8', 'links: [f]']
    f = _params_file(tmp_path, rows)
    # in a child process, so that a loader that expands the bomb fails the test instead of
    # hanging it
    code = ('import sys; from pwl_identifier import load_description, DescriptionError\n'
            'try:\n    load_description(sys.argv[1])\n'
            'except DescriptionError as e:\n    print(e); sys.exit(3)\n')
    r = subprocess.run([sys.executable, '-c', code, str(f)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 3, r.stderr[-2000:]
    assert 'line 4: alias *a0 refused' in r.stdout


@pytest.mark.parametrize('dofs,line', [('[x, y]', 'a list mixes str and bool'),
                                       ('[y]', "must be a list of names, got [True]"),
                                       ('[on, off]', "must be a list of names")])
def test_dof_named_y_is_refused_with_a_quoting_hint(tmp_path, dofs, line):
    f = _params_file(tmp_path, [f'dofs: {dofs}', 'links: [f]',
                                'f: {between: [ground, x]}'])
    with pytest.raises(DescriptionError, match='quote') as e:
        load_description(f)
    assert line in str(e.value)
    # quoted, the same names are fine
    names = [n.strip() for n in dofs.strip('[]').split(',')]
    g = _params_file(tmp_path, [f"dofs: [{', '.join(repr(n) for n in names)}]",
                                f"links: [{', '.join(f'f{i}' for i in range(len(names)))}]"]
                     + [f"f{i}: {{between: [ground, '{n}']}}" for i, n in enumerate(names)])
    assert load_description(g).dofs == tuple(names)


SCALARS = ['y', 'Yes', 'on', 'OFF', 'n', 'true', 'False', '"y"', "'on'", '1', '-7', '0x1A',
           '010', '08', '1e3', '1.5', '-2.5e-3', '.5', '5.', '.inf', '-.Inf', 'abc', 'null',
           '~', '1_000', '"12"', '9223372036854775808', '0x1p3']


def test_parameters_file_types_match_rcl(tmp_path):
    """Every scalar gets the type and value that rcl gives the nodes (a real rcl parse)."""
    import math
    import rclpy
    from rclpy.node import Node
    f = _params_file(tmp_path, [f'k{i}: {s}' for i, s in enumerate(SCALARS)]
                     + [f'l{i}: [{s}, {s}]' for i, s in enumerate(SCALARS)])
    ours = load_parameters_file(f)
    ctx = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(f)], context=ctx)
    try:
        node = Node('t3_probe', context=ctx,
                    automatically_declare_parameters_from_overrides=True)
        theirs = {p.name: p.value for p in node._parameters.values() if p.name[0] in 'kl'}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert sorted(theirs) == sorted(ours)
    for name, value in theirs.items():
        mine = ours[name]
        for a, b in zip(value if name[0] == 'l' else [value], mine if name[0] == 'l' else [mine]):
            assert type(a) is type(b), (name, SCALARS[int(name[1:])], a, b)
            assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)), name
