"""The package as a ROS 2 user gets it: a colcon build into a fresh workspace."""
from __future__ import annotations

import os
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
