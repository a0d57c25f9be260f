"""The contract (pwl_identifier.contract): one table of the sample topics and one settings
schema, from which the node's descriptors, the checks, the tools' options and defaults, --help
and the README's tables come."""
import importlib.util
import math
from pathlib import Path

import pytest

from pwl_identifier.io import cdr

from pwl_identifier.method import dpe
from pwl_identifier.contract import (DEFAULTS, NOISE_MODES, SAMPLE_TOPICS, SETTING, SETTINGS,
                                     TOOL_SETTINGS, TOPIC_FIELD, TOPICS, SettingsError,
                                     check_setting, validate_settings)
from pwl_identifier.method.parameters_file import load_description

ROOT = Path(__file__).resolve().parent.parent
DESC = load_description(ROOT / 'config' / 'sdof_paper.yaml')


def _script():
    spec = importlib.util.spec_from_file_location('readme_tables',
                                                  ROOT / 'scripts' / 'readme_tables.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_readme_parameter_tables_match_the_schema():
    """Fails when the README's tables drift from the schema: run scripts/readme_tables.py."""
    mod = _script()
    text = (ROOT / 'README.md').read_text()
    blocks = dict((m.group(2), m.group(3)) for m in mod.BLOCK.finditer(text))
    assert set(blocks) == {'description', 'pwl_identifier_node', 'pwl_sim_node'}
    for name, table in mod.readme_tables().items():
        assert blocks[name] == table, f'README table {name!r} drifted from the schema: ' \
                                      f'python scripts/readme_tables.py'
    assert mod.rewrite(text) == text


def test_the_drift_test_can_fail():
    mod = _script()
    text = (ROOT / 'README.md').read_text()
    drifted = text.replace('| `window` | `1000` |', '| `window` | `2000` |')
    assert drifted != text and mod.rewrite(drifted) == text


def test_readme_topic_table_names_every_topic_and_field():
    text = (ROOT / 'README.md').read_text()
    row = next(line for line in text.splitlines() if line.startswith('| `acceleration`'))
    for t in TOPICS:
        assert f'`{t.name}`' in row and f'`{t.field}`' in row and t.type in row


def test_one_topic_table():
    assert SAMPLE_TOPICS == ('acceleration', 'velocity', 'displacement', 'force')
    assert cdr.TOPIC_FIELD is TOPIC_FIELD
    from pwl_identifier.io.bag import format as bag_format
    from pwl_identifier.method.data import CHANNELS
    from pwl_sim import messages
    from pwl_sim.simulation import Simulation
    assert bag_format.SAMPLE_TOPICS is SAMPLE_TOPICS is messages.SAMPLE_TOPICS
    assert tuple(CHANNELS) == SAMPLE_TOPICS == Simulation.CHANNELS
    assert bag_format.TRAJECTORY_TYPE == TOPICS[0].type


def test_choices_are_the_methods():
    assert SETTING['scheme'].choices is dpe.SCHEMES
    assert SETTING['estimator'].choices is dpe.ESTIMATORS
    assert SETTING['denoise'].choices is NOISE_MODES


@pytest.mark.parametrize('s', SETTINGS, ids=lambda s: s.name)
def test_every_setting_checks_its_own_range(s):
    check_setting(s.name, s.default)
    if s.type in (int, float):
        check_setting(s.name, s.low)
        check_setting(s.name, s.high)
        if s.type is int:
            below, above, wrong = s.low - (s.step or 1), s.high + (s.step or 1), float(s.default)
        else:
            below, above, wrong = s.low - 0.5 * (abs(s.low) or 1.0), 2 * s.high, math.nan
        for bad in (below, above, wrong, True, 'x'):
            with pytest.raises(SettingsError, match=f"'{s.name}'"):
                check_setting(s.name, bad)
    elif s.type is bool:
        for bad in (1, 'true', None):
            with pytest.raises(SettingsError, match=f"'{s.name}'"):
                check_setting(s.name, bad)
    elif s.choices:
        with pytest.raises(SettingsError, match=f"'{s.name}'"):
            check_setting(s.name, 'nonsense')


def test_validate_settings_checks_every_setting_and_the_cross_checks():
    validate_settings(DESC, DEFAULTS)
    for s in SETTINGS:
        with pytest.raises(SettingsError) as err:
            validate_settings(DESC, {**DEFAULTS, s.name: object()})
        assert err.value.parameter == s.name
    with pytest.raises(SettingsError, match='no such setting'):
        validate_settings(DESC, winodw=1000)
    with pytest.raises(SettingsError, match='Nyquist'):
        validate_settings(DESC, lowpass_hz=500.0, sample_rate_hz=1000.0)
    with pytest.raises(SettingsError, match='unknowns'):
        validate_settings(DESC, window=10, order=49)


def test_node_descriptors_come_from_the_schema():
    from rcl_interfaces.msg import ParameterType

    from pwl_identifier.ros.parameters import descriptor
    for s in SETTINGS:
        d = descriptor(s)
        assert d.name == s.name and d.description == s.description
        assert d.read_only == s.read_only
        if s.type is int:
            r, = d.integer_range
            assert (r.from_value, r.to_value, r.step) == (s.low, s.high, s.step or 1)
            assert d.type == ParameterType.PARAMETER_INTEGER
        elif s.type is float:
            r, = d.floating_point_range
            assert (r.from_value, r.to_value) == (s.low, s.high)
        if s.choices:
            assert all(c in d.additional_constraints for c in s.choices)


def test_node_help_lists_every_setting_with_its_default():
    from pwl_identifier.ros.node_help import DESCRIPTION_PARAMETERS
    from pwl_identifier.ros import identifier_node
    listed = {name: default for name, default, _ in identifier_node.parameters()}
    for s in SETTINGS:
        assert listed[s.name] == s.default
    for name, _, _ in DESCRIPTION_PARAMETERS:
        assert name in listed


def test_tool_options_and_defaults_come_from_the_schema():
    from pwl_identifier.cli.fleet import build_parser as fleet_parser
    from pwl_identifier.cli.identify import _settings, build_parser
    args = build_parser().parse_args(['b.mcap', '--params', 'p.yaml'])
    assert _settings({}, args) == {k: DEFAULTS[k] for k in TOOL_SETTINGS}
    args = build_parser().parse_args(['b.mcap', '--params', 'p.yaml', '--lowpass', '50',
                                      '--no-order-check', '--noise', 'off', '--order', '7'])
    s = _settings({'hop': 100}, args)
    assert (s['lowpass_hz'], s['order_check'], s['denoise'], s['order'], s['hop']) == \
        (50.0, False, 'off', 7, 100)
    fleet = fleet_parser().parse_args(['b.mcap', '--params', 'p.yaml', '--order', '11'])
    assert fleet.order == 11 and fleet.window is None
    with pytest.raises(SystemExit):
        build_parser().parse_args(['b.mcap', '--params', 'p.yaml', '--scheme', 'both'])


def test_the_spring_parameter_names_every_registered_spring_type():
    from pwl_identifier.contract import DESCRIPTION_PARAMETERS
    from pwl_identifier.method.springs import spring_kinds
    text = next(p.description for p in DESCRIPTION_PARAMETERS if p.name == '<link>.spring')
    assert all(f"'{k}'" in text for k in spring_kinds()), text
