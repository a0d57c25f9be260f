"""BLAS thread limits of the nodes and tools (issue 14, item 2: no oversubscribed cores)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pwl_identifier.threads import DEFAULT_BLAS_THREADS, limit_blas_threads

pytest.importorskip('threadpoolctl')
SDOF = str(Path(__file__).resolve().parent.parent / 'config' / 'sdof_paper.yaml')


def _threads_after(code):
    """BLAS threads per library in a fresh interpreter after running ``code``."""
    out = subprocess.run(
        [sys.executable, '-c', code + '\nimport json\nfrom pwl_identifier.threads import '
         'blas_threads\nprint(json.dumps(blas_threads()))'],
        capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_limit_reaches_numpy_and_scipy_blas():
    got = _threads_after('from pwl_identifier.threads import limit_blas_threads\n'
                         'assert limit_blas_threads(1)')
    assert got and set(got.values()) == {1}


def test_zero_keeps_the_library_default_and_negative_is_refused():
    assert limit_blas_threads(0) is False
    with pytest.raises(ValueError, match='>= 0'):
        limit_blas_threads(-1)


def test_default_is_one_thread():
    assert DEFAULT_BLAS_THREADS == 1


def test_simulator_setting_and_node_parameter_default_to_one():
    from pwl_identifier.contract import SETTING
    from pwl_identifier.ros.parameters import descriptor
    from pwl_sim.params import settings_from_parameters
    assert settings_from_parameters({}).blas_threads == 1
    assert settings_from_parameters({'blas_threads': 3}).blas_threads == 3
    d = descriptor(SETTING['blas_threads'])
    assert SETTING['blas_threads'].default == 1 and d.read_only
    assert d.integer_range[0].from_value == 0


def test_tools_take_the_option(tmp_path):
    r = subprocess.run([sys.executable, '-m', 'pwl_identifier.cli.identify', 'x.mcap',
                        '--params', SDOF, '--blas-threads', '-1'],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and '--blas-threads' in r.stderr
    r = subprocess.run([sys.executable, '-m', 'pwl_sim.cli', '--params', SDOF,
                        '--duration', '0.01', '--npz', str(tmp_path / 'a.npz'),
                        '--blas-threads', '-1'], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and 'blas_threads' in r.stderr
