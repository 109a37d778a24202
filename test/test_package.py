"""The package as a ROS 2 user gets it: a colcon build into a fresh workspace."""
from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_package_xml_declares_ament_python_and_dependencies():
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'gdm_ros'
    assert root.find('export/build_type').text == 'ament_python'
    deps = {e.text for e in root if e.tag.endswith('depend')}
    for dep in ('rclpy', 'nav_msgs', 'sensor_msgs', 'geometry_msgs', 'std_msgs', 'std_srvs',
                'python3-numpy', 'python3-scipy', 'python3-torch'):
        assert dep in deps
    assert 'python3-pytest' in {e.text for e in root.findall('test_depend')}


def test_package_xml_is_valid_for_catkin_pkg():
    # catkin_pkg is what colcon-ros, rosdep and bloom read package.xml with; it checks the format 3 rules
    package = pytest.importorskip('catkin_pkg.package')
    parsed = package.parse_package(str(REPO / 'package.xml'))
    parsed.validate()
    assert parsed.package_format == 3 and parsed.name == 'gdm_ros'


#: Import roots under gdm_ros/ whose rosdep key is not their own name (a ROS package's key is its name).
ROSDEP_KEYS = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'torch': 'python3-torch', 'yaml': 'python3-yaml',
    'tqdm': 'python3-tqdm', 'matplotlib': 'python3-matplotlib', 'rosbags': 'python3-rosbags-pip',
    'mcap': 'python3-mcap-pip', 'fpsample': 'python3-fpsample-pip',
}


def _third_party_import_roots(folder: Path) -> dict[str, str]:
    """Top-level names of the absolute imports under ``folder`` outside the standard library and gdm_ros,
    each with the first file that imports it."""
    roots: dict[str, str] = {}
    for path in sorted(folder.rglob('*.py')):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top not in sys.stdlib_module_names and top != 'gdm_ros':
                    roots.setdefault(top, str(path.relative_to(REPO)))
    return roots


def test_every_third_party_import_of_gdm_ros_is_an_exec_depend():
    root = ET.parse(REPO / 'package.xml').getroot()
    run_deps = {e.text for e in root.findall('exec_depend')} | {e.text for e in root.findall('depend')}
    roots = _third_party_import_roots(REPO / 'gdm_ros')
    assert {'numpy', 'torch', 'rclpy', 'rosbags', 'mcap'} <= set(roots)  # the scan sees the imports at all
    missing = [f'{ROSDEP_KEYS.get(top, top)} (import {top}, {where})' for top, where in sorted(roots.items())
               if ROSDEP_KEYS.get(top, top) not in run_deps]
    assert not missing, ('package.xml lacks the exec_depend of ' + ', '.join(missing)
                         + ' (add it, and its rosdep key to ROSDEP_KEYS where that is not the import name)')


@pytest.mark.slow
@pytest.mark.multiprocess
def test_colcon_build_installs_executables_marker_and_share(tmp_path):
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    src = tmp_path / 'ws' / 'src' / 'gdm_ros'
    ignore = shutil.ignore_patterns('.venv', '.git', 'build', 'install', 'log', '__pycache__', '*.egg-info',
                                    'benchmarks', 'test')
    shutil.copytree(REPO, src, ignore=ignore)
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix)
    result = subprocess.run([str(colcon), 'build'], cwd=tmp_path / 'ws',
                            env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    install = tmp_path / 'ws' / 'install' / 'gdm_ros'
    assert (install / 'lib' / 'gdm_ros' / 'imagine_node').is_file()
    assert (install / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'gdm_ros').is_file()
    assert (install / 'share' / 'gdm_ros' / 'package.xml').is_file()
    assert (install / 'share' / 'gdm_ros' / 'config' / 'imagine_node.yaml').is_file()


def _console_scripts() -> dict[str, str]:
    """setup.py's console scripts, name -> 'module:function', read from the source (not a possibly stale install)."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = [e.value for e in value.elts]
                    return dict(tuple(part.strip() for part in e.split('=')) for e in entries)
    raise AssertionError('setup.py declares no console_scripts')


def test_readme_entry_point_table_matches_setup_py():
    text = (REPO / 'README.md').read_text()
    section = text.split('## Entry points', 1)[1].split('\n## ', 1)[0]
    rows = dict(re.findall(r'^\| `([\w-]+)` \| `([\w.]+:\w+)` \|', section, flags=re.M))
    assert rows == _console_scripts()


def test_entry_points_follow_the_placement_rule():
    # gdm_ros/ros/ holds the executables that need ROS; test_import_boundary keeps ROS out of gdm_ros/cli/.
    from test_import_boundary import ROS_ONLY, _module_names

    scripts = _console_scripts()
    assert 'gdm_benchmark' in scripts and 'imagine_node' in scripts
    for name, target in scripts.items():
        module, function = target.split(':')
        # imagine_node enters through gdm_ros.ros.node.spin, which installs its signal handlers before the heavy imports
        assert function == 'main' or module == 'gdm_ros.ros.node.spin', name
        package = module.split('.')[1]
        assert package in ('ros', 'cli'), f'{name}: {module} is neither in gdm_ros/ros/ nor gdm_ros/cli/'
        imported = _module_names(REPO / (module.replace('.', '/') + '.py'))
        needs_ros = any(m.split('.')[0] in ROS_ONLY or m.startswith('gdm_ros.ros.') for m in imported)
        assert needs_ros == (package == 'ros'), f'{name}: needs ROS {needs_ros}, placed in gdm_ros/{package}/'
