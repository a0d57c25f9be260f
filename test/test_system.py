"""The system description: parsing the parameters file, validation messages that name the key."""
import numpy as np
import pytest

from pwl_identifier import DescriptionError, SystemDescription, load_description
from pwl_identifier.system import flatten_parameters, load_parameters_file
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
