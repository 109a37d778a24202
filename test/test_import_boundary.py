"""The layout rule: nothing outside gdm_ros/ros/ imports rclpy, rosbags or a ROS message package."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'gdm_ros'
ROS_ONLY = {'rclpy', 'rosbags', 'rosbag2_py', 'rosidl_runtime_py', 'rosidl_parser', 'rcl_interfaces',
            'builtin_interfaces', 'std_msgs', 'std_srvs', 'sensor_msgs', 'nav_msgs', 'geometry_msgs', 'tf2_ros',
            'tf2_msgs', 'sensor_msgs_py', 'launch', 'launch_ros', 'mcap_ros2', 'ament_index_python'}


def _core_files() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob('*.py') if (PACKAGE / 'ros') not in p.parents)


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split('.')[0])
        elif isinstance(node, ast.Call) and getattr(node.func, 'attr', getattr(node.func, 'id', '')) in (
                'import_module', '__import__') and node.args and isinstance(node.args[0], ast.Constant):
            roots.add(str(node.args[0].value).split('.')[0])
    return roots


def test_no_core_module_imports_ros():
    files = _core_files()
    assert len(files) >= 5, 'the scan found too few modules: wrong folder?'
    offenders = {str(p.relative_to(PACKAGE.parent)): sorted(_imported_roots(p) & ROS_ONLY) for p in files}
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f'ROS imports outside gdm_ros/ros/: {offenders}'


def test_no_core_module_imports_the_ros_subpackage():
    bad = [str(p.relative_to(PACKAGE.parent)) for p in _core_files()
           if any(name == 'gdm_ros.ros' or name.startswith('gdm_ros.ros.') for name in _module_names(p))]
    assert not bad, f'core modules importing gdm_ros.ros: {bad}'


def _module_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f'{node.module}.{alias.name}' for alias in node.names)
    return names


def test_scanner_sees_every_kind_of_import(tmp_path):
    sample = tmp_path / 'sample.py'
    sample.write_text('import os\nimport rclpy.node\nfrom sensor_msgs.msg import PointCloud2\n'
                      'def f():\n    import importlib\n    importlib.import_module("nav_msgs.msg")\n')
    assert _imported_roots(sample) >= {'rclpy', 'sensor_msgs', 'nav_msgs'}


@pytest.mark.slow
@pytest.mark.multiprocess
def test_importing_the_core_does_not_load_rclpy():
    modules = ['gdm_ros.' + '.'.join(p.relative_to(PACKAGE).with_suffix('').parts) for p in _core_files()
               if p.name != '__main__.py']
    modules = [m[:-len('.__init__')] if m.endswith('.__init__') else m for m in modules]
    # A module that does not import at all is another test's failure; this one is about what gets loaded.
    code = ('import importlib, sys\n'
            f'for name in {modules!r}:\n'
            '    try:\n'
            '        importlib.import_module(name)\n'
            '    except ImportError as exc:\n'
            '        print(f"not importable: {name}: {exc}")\n'
            'loaded = sorted(m for m in sys.modules if m.split(".")[0] in ' + repr(sorted(ROS_ONLY)) + ')\n'
            'print(loaded)\n'
            'sys.exit(1 if loaded else 0)\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120,
                            cwd=PACKAGE.parent)
    assert result.returncode == 0, result.stdout + result.stderr
    imported = len(modules) - result.stdout.count('not importable:')
    assert imported >= 5, result.stdout
