"""Fleets of bags on Dask (issue 14, item 6): pwl_identifier.io.fleet and pwl_fleet."""
import csv
import subprocess
import sys
from pathlib import Path

import pytest

from pwl_identifier.io.fleet import (FleetError, fleet_settings, identify_fleet, identify_one,
                                     same_tables)
from pwl_identifier.method.parameters_file import load_description
from pwl_sim.cli import main as simulate_main

ROOT = Path(__file__).resolve().parent.parent
SDOF = ROOT / 'config' / 'sdof_paper.yaml'


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('fleet')
    out = []
    for seed in range(4):
        p = d / f'sdof_{seed}.mcap'
        assert simulate_main(['--params', str(SDOF), '--duration', '2.5', '--noise', '0.02',
                              '--seed', str(seed), '-o', str(p)]) == 0
        out.append(p)
    return out


def test_in_process_table_is_one_row_per_window_in_bag_order(bags):
    desc = load_description(SDOF)
    rows = identify_fleet(bags, desc)
    assert [r['bag'] for r in rows] == [str(b) for b in bags for _ in range(4)]
    assert [r['window'] for r in rows] == [0, 1, 2, 3] * 4
    assert all(r['ok'] for r in rows)
    # the rows are those of pwl_identify's path, bag by bag
    assert same_tables(rows[4:8], identify_one(bags[1], desc, fleet_settings(desc)))
    for r in rows:
        assert abs(r['f.xs'] - 4e-4) / 4e-4 < 0.05 and r['f.xs.se'] > 0


def test_a_bad_bag_is_a_row_not_a_crash(bags, tmp_path):
    broken = tmp_path / 'broken.mcap'
    broken.write_bytes(b'not a bag')
    rows = identify_fleet([bags[0], broken], load_description(SDOF))
    assert rows[-1]['bag'] == str(broken) and not rows[-1]['ok'] and rows[-1]['error']
    assert all(r['ok'] for r in rows[:-1])


def test_settings_are_validated():
    desc = load_description(SDOF)
    with pytest.raises(FleetError, match='window'):
        fleet_settings(desc, window=3)
    with pytest.raises(FleetError, match='unknown'):
        fleet_settings(desc, windw=1000)


def test_local_cluster_gives_the_same_table(bags):
    distributed = pytest.importorskip('distributed', reason='dask[distributed] not installed '
                                      '(an optional extra: pip install "dask[distributed]")')
    desc = load_description(SDOF)
    one = identify_fleet(bags, desc)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        on_dask = identify_fleet(bags, desc, scheduler=client)
        by_address = identify_fleet(bags[:2], desc, scheduler=cluster.scheduler_address)
        workers = client.run(lambda: __import__('pwl_identifier.threads').threads
                             .blas_threads())
    assert same_tables(on_dask, one)
    assert same_tables(by_address, one[:8])
    # every worker ran with one BLAS thread
    assert all(set(v.values()) <= {1} for v in workers.values())


def test_command_line_local_cluster_csv(bags, tmp_path):
    pytest.importorskip('distributed', reason='dask[distributed] not installed')
    out = tmp_path / 'fleet.csv'
    r = subprocess.run([sys.executable, '-m', 'pwl_identifier.cli.fleet', *map(str, bags[:2]),
                        '--params', str(SDOF), '--local', '2', '--csv', str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 8 and rows[0]['bag'] == str(bags[0]) and rows[0]['ok'] == 'True'
    assert '8 windows of 2 bag(s)' in r.stderr


def test_command_line_errors():
    r = subprocess.run([sys.executable, '-m', 'pwl_identifier.cli.fleet', 'x.mcap',
                        '--params', str(SDOF), '--local', '0'],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and '--local' in r.stderr
    r = subprocess.run([sys.executable, '-m', 'pwl_identifier.cli.fleet', 'missing.mcap',
                        '--params', str(SDOF)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and 'not identified' in r.stderr
