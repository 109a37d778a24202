"""The venv of `make setup` as a ROS prefix: what `ros2 pkg` and `ros2 run` find with AMENT_PREFIX_PATH=<venv>.

ros2cli (jazzy) resolves ``ros2 run PKG EXE`` with ``ament_index_python.get_package_prefix(PKG)`` and then runs
the file named EXE among the executable files under ``<prefix>/lib/PKG`` (ros2pkg.api.get_executable_paths);
``ros2 pkg xml`` / ``prefix --share`` read ``<prefix>/share/PKG``. The same lookups are done here with
ament_index_python (from the ROS wheels), without ros2cli.
"""
from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import REPO

PACKAGE = 'gdm_ros'


@pytest.fixture
def venv_prefix(monkeypatch) -> Path:
    prefix = Path(sys.prefix)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    return prefix


def _executables(prefix: Path) -> dict[str, Path]:
    """What ros2pkg's get_executable_paths lists: executable files below lib/<package>, dot folders skipped."""
    found = {}
    for folder, dirs, files in os.walk(prefix / 'lib' / PACKAGE):
        dirs[:] = [d for d in dirs if not d.startswith('.')]
        for name in files:
            path = Path(folder) / name
            if os.access(path, os.X_OK):
                found[name] = path
    return found


def test_the_venv_is_a_prefix_that_holds_the_package(venv_prefix):
    from ament_index_python import get_package_prefix, get_package_share_directory, get_packages_with_prefixes

    marker = venv_prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file(), f'{marker} is missing: run `make setup`'
    assert get_packages_with_prefixes()[PACKAGE] == str(venv_prefix)
    assert Path(get_package_prefix(PACKAGE)) == venv_prefix
    share = Path(get_package_share_directory(PACKAGE))
    manifest = ET.parse(share / 'package.xml').getroot()
    assert manifest.findtext('name') == PACKAGE
    assert (share / 'config' / 'imagine_node.yaml').is_file()


@pytest.mark.multiprocess
def test_every_console_script_is_an_executable_ros2_run_finds(venv_prefix):
    scripts = {ep.name for ep in importlib.metadata.distribution(PACKAGE).entry_points
               if ep.group == 'console_scripts'}
    found = _executables(venv_prefix)
    assert 'imagine_node' in scripts and scripts <= set(found), sorted(scripts - set(found))
    # The executable runs with the venv's interpreter (its shebang), as `ros2 run gdm_ros imagine_node` would.
    shebang = found['imagine_node'].read_text().splitlines()[0]
    assert Path(shebang[2:].split()[0]).resolve() == Path(sys.executable).resolve(), shebang
    # ... and it is the fast launcher, which holds SIGINT/SIGTERM back from its first line (test_node_shutdown.py).
    launcher = (REPO / 'scripts' / 'imagine_node').read_text().splitlines()[1:]
    assert found['imagine_node'].read_text().splitlines()[1:] == launcher
    result = subprocess.run([str(found['gdm_imagine']), '--help'], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and 'usage' in result.stdout.lower(), result.stderr
