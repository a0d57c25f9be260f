"""``launch/identifier.launch.py`` and ``launch/sim.launch.py``: the arguments a user's own
system needs (params_file, namespace, use_sim_time, log_level) reach the node.

``launch`` is not on PyPI: where it is importable (a real Jazzy install) the description is
loaded and inspected; everywhere the files' syntax tree is checked.
"""
import ast
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FILES = {'identifier.launch.py': 'pwl_identifier_node', 'sim.launch.py': 'pwl_sim_node'}
ARGUMENTS = {'params_file', 'namespace', 'use_sim_time', 'log_level'}


def calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def names_in(node):
    """The LaunchConfiguration names used anywhere below ``node``."""
    return {c.args[0].value for c in calls(node, 'LaunchConfiguration')}


@pytest.mark.parametrize('fname,executable', FILES.items())
def test_launch_file_syntax_tree(fname, executable):
    tree = ast.parse((ROOT / 'launch' / fname).read_text(), fname)
    declared = {c.args[0].value for c in calls(tree, 'DeclareLaunchArgument')}
    assert declared == ARGUMENTS
    for c in calls(tree, 'DeclareLaunchArgument'):
        kw = {k.arg for k in c.keywords}
        assert {'default_value', 'description'} <= kw, c.args[0].value
    consts = {t.id: a.value.value for a in tree.body if isinstance(a, ast.Assign)
              and isinstance(a.value, ast.Constant) for t in a.targets}

    def value(v):
        return consts[v.id] if isinstance(v, ast.Name) else v.value

    (node,) = calls(tree, 'Node')
    kw = {k.arg: k.value for k in node.keywords}
    assert value(kw['package']) == 'pwl_identifier' and value(kw['executable']) == executable
    assert executable in (ROOT / 'setup.py').read_text()          # an installed console script
    assert names_in(kw['namespace']) == {'namespace'}
    assert names_in(kw['parameters']) == {'params_file', 'use_sim_time'}
    assert names_in(kw['ros_arguments']) == {'log_level'}
    assert "'--log-level'" in ast.unparse(kw['ros_arguments'])
    assert "'use_sim_time'" in ast.unparse(kw['parameters'])
    default = [c for c in calls(tree, 'DeclareLaunchArgument') if c.args[0].value ==
               'params_file'][0]
    assert "'sdof_paper.yaml'" in ast.unparse(default) and (ROOT / 'config' /
                                                            'sdof_paper.yaml').is_file()
    assert ast.get_docstring(tree) and all(a in ast.get_docstring(tree) for a in ARGUMENTS)


@pytest.mark.parametrize('fname,executable', FILES.items())
def test_launch_description_loads(fname, executable):
    pytest.importorskip('launch_ros')
    launch = pytest.importorskip('launch')
    if not hasattr(launch, 'LaunchDescription'):
        pytest.skip('launch is not installed (only a namespace package)')
    from launch.actions import DeclareLaunchArgument
    from launch_ros.actions import Node
    spec = importlib.util.spec_from_file_location(fname.split('.')[0], ROOT / 'launch' / fname)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    args = {a.name: a for a in ld.entities if isinstance(a, DeclareLaunchArgument)}
    assert set(args) == ARGUMENTS
    (node,) = [e for e in ld.entities if isinstance(e, Node)]
    assert node.node_package == 'pwl_identifier' and node.node_executable == executable
    assert all(a.description for a in args.values())
    assert args['log_level'].default_value[0].text == 'info'
