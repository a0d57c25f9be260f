"""package.xml and setup.py declare what the package imports (and tests-only packages stay
out of the runtime requirements)."""
import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: top-level module -> (setup.py requirement, rosdep key in package.xml)
THIRD_PARTY = {
    'numpy': ('numpy', 'python3-numpy'), 'scipy': ('scipy', 'python3-scipy'),
    'yaml': ('PyYAML', 'python3-yaml'), 'matplotlib': ('matplotlib', 'python3-matplotlib'),
    # rosdep has no key for mcap, zstandard or lz4: its pip key mcap-ros2-support brings all
    'mcap': ('mcap', 'mcap-ros2-support'), 'zstandard': ('zstandard', 'mcap-ros2-support'),
    'lz4': ('lz4', 'mcap-ros2-support'),
}
#: optional imports (guarded; a warning or a clear error without them): module -> setup.py
#: extra or requirement. rosdep has no key for them, so they are not in package.xml.
OPTIONAL = {'threadpoolctl': 'threadpoolctl', 'dask': 'dask[distributed]',
            'distributed': 'dask[distributed]'}
#: ROS packages from the ROS install (their own package names in package.xml)
ROS = {'rclpy', 'ament_index_python', 'builtin_interfaces', 'std_msgs', 'sensor_msgs',
       'trajectory_msgs', 'diagnostic_msgs', 'rcl_interfaces', 'std_srvs', 'rosgraph_msgs',
       'launch', 'launch_ros'}
OWN = {'pwl_identifier', 'pwl_sim'}


def imported(paths):
    out = set()
    for p in paths:
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            if isinstance(node, ast.Import):
                out |= {a.name.split('.')[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                out.add(node.module.split('.')[0])
    return out - set(sys.stdlib_module_names) - OWN - {'__future__'}


def test_runtime_imports_are_declared():
    code = [*(ROOT / 'pwl_identifier').rglob('*.py'), *(ROOT / 'pwl_sim').rglob('*.py'),
            *(ROOT / 'launch').glob('*.py')]
    mods = imported(code)
    unknown = mods - set(THIRD_PARTY) - ROS - set(OPTIONAL)
    assert not unknown, f'imported but not classified here: {unknown}'
    xml = (ROOT / 'package.xml').read_text()
    exec_deps = set(re.findall(r'<exec_depend>([^<]+)</exec_depend>', xml))
    setup = (ROOT / 'setup.py').read_text()
    install = setup[setup.index('install_requires'):setup.index('extras_require')]
    for m in mods & set(OPTIONAL):
        assert f"'{OPTIONAL[m]}'" in setup, m
    for m in mods - set(OPTIONAL):
        if m in ROS:
            assert m in exec_deps, m
        else:
            req, key = THIRD_PARTY[m]
            assert key in exec_deps, (m, key)
            if m != 'matplotlib':                         # the 'plot' extra
                assert f"'{req}" in install, (m, req)


def test_test_only_packages_are_not_runtime_requirements():
    setup = (ROOT / 'setup.py').read_text()
    install = setup[setup.index('install_requires'):setup.index('extras_require')]
    assert 'mcap-ros2-support' not in install              # the tests' independent reader
    assert 'mcap-ros2-support' in setup[setup.index('extras_require'):]
    assert 'tests_require' not in setup                    # colcon reports it on stderr
