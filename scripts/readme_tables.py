"""Write the README's parameter tables from the schema (``python scripts/readme_tables.py``).

The tables between ``<!-- table: NAME -->`` and ``<!-- end table -->`` are generated from
:mod:`pwl_identifier.contract` (and the simulator's :data:`pwl_sim.params.SETTINGS`);
``test/test_contract.py`` fails when they drift.
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pwl_identifier.contract import description_table, settings_table  # noqa: E402
from pwl_sim.params import SETTINGS as SIM_SETTINGS  # noqa: E402

BLOCK = re.compile(r'(<!-- table: (\S+) -->\n)(.*?)(<!-- end table -->)', re.S)


def readme_tables() -> dict:
    """The generated tables by name."""
    return {'description': description_table(), 'pwl_identifier_node': settings_table(),
            'pwl_sim_node': settings_table(SIM_SETTINGS)}


def rewrite(text: str) -> str:
    tables = readme_tables()
    return BLOCK.sub(lambda m: m.group(1) + tables[m.group(2)] + m.group(4), text)


if __name__ == '__main__':
    readme = ROOT / 'README.md'
    readme.write_text(rewrite(readme.read_text()))
