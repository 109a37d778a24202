"""The size rules of the house (issue 14): short files, short functions, a thin node."""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / 'gdm_ros'
MAX_FILE_LINES = 450
MAX_FUNCTION_LINES = 80
MAX_NODE_LINES = 250


def _sources() -> list[Path]:
    return sorted(PACKAGE.rglob('*.py'))


def test_no_package_file_is_longer_than_the_limit():
    long = {str(p.relative_to(PACKAGE)): n for p in _sources()
            if (n := len(p.read_text().splitlines())) > MAX_FILE_LINES}
    assert not long, f'files over {MAX_FILE_LINES} lines: {long}'


def test_no_function_is_longer_than_the_limit():
    long = []
    for path in _sources():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = (node.end_lineno or node.lineno) - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f'{path.relative_to(PACKAGE)}:{node.lineno} {node.name} ({lines} lines)')
    assert not long, f'functions over {MAX_FUNCTION_LINES} lines: {long}'


def test_the_node_stays_a_thin_ros_wrapper():
    lines = len((PACKAGE / 'ros' / 'imagine_node.py').read_text().splitlines())
    assert lines <= MAX_NODE_LINES, f'imagine_node.py has {lines} lines; its logic belongs in gdm_ros/online/'
