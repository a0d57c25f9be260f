"""``--help`` on every executable of setup.py's console_scripts: usage on stdout, exit 0, no
ROS graph needed (the nodes list their parameters with descriptions and defaults)."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = dict(re.findall(r"'(\w+) = ([\w.]+):main'", (ROOT / 'setup.py').read_text()))


def test_every_console_script_is_listed():
    assert set(SCRIPTS) == {'pwl_identifier_node', 'pwl_sim_node', 'pwl_simulate',
                            'pwl_identify', 'pwl_fleet', 'pwl_bag', 'pwl_demo'}


@pytest.mark.parametrize('name', sorted(SCRIPTS))
def test_help_exits_0(name):
    out = subprocess.run([sys.executable, '-m', SCRIPTS[name], '--help'], capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f'usage: {name} '), out.stdout[:200]
    assert 'Traceback' not in out.stderr
    if name.endswith('_node'):
        assert 'parameters (name  [default]  description):' in out.stdout
