"""Code style: flake8 over the package, its tests, benchmarks and scripts (config in setup.cfg)."""
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(importlib.util.find_spec('flake8') is None, reason='flake8 not installed')
def test_flake8():
    paths = ['pwl_identifier', 'pwl_sim', 'test', 'benchmarks', 'scripts', 'launch', 'setup.py']
    out = subprocess.run([sys.executable, '-m', 'flake8', *paths], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
