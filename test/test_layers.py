"""The layers of ARCHITECTURE.md, checked on the source: every import points down (or stays in
its layer), no module imports the package root's lazy exports, and no import circle."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = 'pwl_identifier'

#: bottom to top; a module may import its own layer and those below
LAYERS = ('method', 'stream', 'io', 'ros', 'cli')
#: modules at the package root that every layer may use; they import no layer
COMMON = ('errors', 'threads', 'contract', '_lazy')
#: pwl_sim: its simulation core imports the method and io layers only; its node and its CLI
#: are an adapter and a tool (the shared runner, the error convention)
SIM_CORE_MAX, SIM_EDGE_MAX = 'io', 'cli'
SIM_EDGE = ('sim_node', 'cli')


def _modules():
    for path in sorted((ROOT / PKG).rglob('*.py')) + sorted((ROOT / 'pwl_sim').rglob('*.py')):
        rel = path.relative_to(ROOT).with_suffix('')
        parts = list(rel.parts)
        if parts[-1] == '__init__':
            parts = parts[:-1]
        yield '.'.join(parts), path


def _imports(name: str, path: Path):
    """Absolute names of every import in the module (function-level ones too), relative
    imports resolved; each with whether it is at module level."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = name.split('.') if path.name == '__init__.py' else name.split('.')[:-1]
    top_level = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, id(node) in top_level
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                base = '.'.join(pkg[:len(pkg) - node.level + 1] + ([base] if base else []))
            for a in node.names:
                yield base, a.name, id(node) in top_level


def _layer(module: str):
    parts = module.split('.')
    if parts[0] != PKG:
        return None
    if len(parts) == 1:
        return 'root'
    if parts[1] in COMMON:
        return 'common'
    return parts[1] if parts[1] in LAYERS else 'unknown'


def _level(layer):
    return -1 if layer == 'common' else LAYERS.index(layer)


MODULES = dict(_modules())


def test_every_module_is_in_a_layer():
    stray = [m for m in MODULES if m.startswith(PKG + '.') and _layer(m) == 'unknown']
    assert not stray, f'modules outside the layers of ARCHITECTURE.md: {stray}'


@pytest.mark.parametrize('module', sorted(MODULES))
def test_imports_point_down(module):
    own = _layer(module)
    if module.startswith('pwl_sim'):
        cap = SIM_EDGE_MAX if module.split('.')[-1] in SIM_EDGE else SIM_CORE_MAX
    elif own == 'root':
        return      # the package root's lazy exports may name any layer
    else:
        cap = own
    for base, name, _ in _imports(module, MODULES[module]):
        target = f'{base}.{name}' if name and f'{base}.{name}' in MODULES else base
        layer = _layer(target)
        if layer is None:
            continue
        assert layer != 'root', f'{module} imports the package root ({base} import {name})'
        assert layer != 'unknown', f'{module} imports {target}, which is in no layer'
        if own == 'common':
            assert layer == 'common', f'{module} (common) imports the layer module {target}'
            continue
        assert _level(layer) <= _level(cap), f'{module} ({cap}) imports {target} ({layer})'


def test_no_import_circle():
    graph = {}
    for module, path in MODULES.items():
        deps = set()
        for base, name, _ in _imports(module, path):     # function-level imports too
            target = f'{base}.{name}' if name and f'{base}.{name}' in MODULES else base
            if target in MODULES and target != module and not module.startswith(target + '.'):
                deps.add(target)
        graph[module] = deps
    state, stack = {}, []

    def visit(m):
        state[m] = 'open'
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 'open':
                circle = stack[stack.index(d):] + [d]
                pytest.fail('import circle: ' + ' -> '.join(circle))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 'done'

    for m in sorted(graph):
        if m not in state:
            visit(m)
