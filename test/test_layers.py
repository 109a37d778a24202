"""The house rules: each layer of gdm_ros imports only what its ``__init__`` says it may, nothing imports in a
cycle (deferred imports included), and only a few leaves stay flat in gdm_ros/."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'gdm_ros'
MAX_FLAT_MODULES = 6
_FOLDER_RULE = re.compile(r'^May import: (.+)$', re.M)
_LEAF_RULE = re.compile(r'^`(\w+)` may import: (.+)$', re.M)


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob('*.py'))}


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The gdm_ros modules ``path`` imports anywhere in it (functions and TYPE_CHECKING blocks included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith('gdm_ros'))
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module.startswith('gdm_ros'):
            for alias in node.names:
                sub = f'{node.module}.{alias.name}'
                found.add(sub if sub in modules else node.module)
    return found


def _unit(module: str) -> str:
    """The layer a module belongs to: its top-level folder or flat module under gdm_ros."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else ''


def _units() -> set[str]:
    return {_unit(m) for m in _modules()} - {''}


def _rules() -> dict[str, set[str] | None]:
    """unit -> the units it may import (None: anything), read from the ``__init__`` docstrings."""
    rules: dict[str, set[str] | None] = {}
    root_doc = ast.get_docstring(ast.parse((PACKAGE / '__init__.py').read_text())) or ''
    for name, allowed in _LEAF_RULE.findall(root_doc):
        rules[name] = _parse(allowed)
    for init in sorted(PACKAGE.glob('*/__init__.py')):
        doc = ast.get_docstring(ast.parse(init.read_text())) or ''
        match = _FOLDER_RULE.search(doc)
        if match:
            rules[init.parent.name] = _parse(match.group(1))
    return rules


def _parse(allowed: str) -> set[str] | None:
    """'a, b' -> {'a', 'b'}; 'nothing' -> set(); 'anything but a, b' -> every unit but those; 'anything' -> None."""
    allowed = allowed.strip()
    if allowed.startswith('anything but '):
        return _units() - _parse(allowed[len('anything but '):])
    if allowed.startswith('anything'):
        return None
    if allowed == 'nothing':
        return set()
    return {name.strip() for name in allowed.split(',')}


def test_every_layer_states_what_it_may_import():
    missing = sorted(_units() - set(_rules()))
    assert not missing, f'no "May import:" rule for: {missing} (see gdm_ros/__init__.py)'


def test_each_layer_imports_only_what_it_may():
    modules, rules = _modules(), _rules()
    broken = []
    for name, path in modules.items():
        unit = _unit(name)
        allowed = rules.get(unit)
        if not unit or allowed is None:
            continue
        for target in sorted(_imports(path, modules)):
            other = _unit(target)
            if other and other != unit and other not in allowed:
                broken.append(f'{name} imports {target} ({unit} may import: {", ".join(sorted(allowed)) or "nothing"})')
    assert not broken, '\n'.join(broken)


def test_no_import_cycle():
    modules = _modules()
    graph = {name: {t for t in _imports(path, modules) if t in modules and t != name}
             for name, path in modules.items()}
    # A package's __init__ runs before its modules; an import of 'gdm_ros.x.y' also runs 'gdm_ros.x'.
    cycle = _find_cycle(graph)
    assert cycle is None, 'import cycle: ' + ' -> '.join(cycle or [])


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert _find_cycle({'a': {'b'}, 'b': {'c'}, 'c': {'a'}}) == ['a', 'b', 'c', 'a']
    assert _find_cycle({'a': {'b'}, 'b': set()}) is None


def test_few_modules_stay_flat():
    flat = sorted(p.name for p in PACKAGE.glob('*.py') if p.name != '__init__.py')
    assert len(flat) <= MAX_FLAT_MODULES, f'{len(flat)} flat modules in gdm_ros/: {flat}'


@pytest.mark.parametrize('rule, expected', [('errors, config', {'errors', 'config'}), ('nothing', set()),
                                            ('anything in gdm_ros', None),
                                            ('anything but ros', _units() - {'ros'})])
def test_rules_parse(rule, expected):
    assert _parse(rule) == expected


def test_the_node_stays_a_thin_ros_wrapper():
    lines = len((PACKAGE / 'ros' / 'node' / 'imagine_node.py').read_text().splitlines())
    assert lines <= 250, f'imagine_node.py has {lines} lines; its logic belongs in gdm_ros/online/'
