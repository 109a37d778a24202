"""launch/imagine.launch.py and rviz/imagine.rviz: what they declare, that setup.py installs them, and the real
``ros2 launch`` starting the node under a namespace with the parameters file applied (``ros2 param get``).

launch, launch_ros and ros2cli are not on PyPI. The live test runs where their Jazzy sources are importable beside
the ROS wheels: set ``GDM_ROS2CLI_SITE`` to a folder they were installed into, for instance (from checkouts of
ros2/launch, ros2/launch_ros and ros2/ros2cli at their ``jazzy`` branches)::

    pip download --no-deps -d wheels osrf-pycommon psutil argcomplete
    pip install --no-deps --no-build-isolation --target /tmp/ros2cli_site wheels/*.whl \\
        launch/launch launch/launch_xml launch/launch_yaml launch_ros/launch_ros launch_ros/ros2launch \\
        ros2cli/ros2cli ros2cli/ros2pkg ros2cli/ros2node ros2cli/ros2param ros2cli/ros2service \\
        ros2cli/ros2topic ros2cli/ros2run
    GDM_ROS2CLI_SITE=/tmp/ros2cli_site .venv/bin/python -m pytest test/test_launch.py

Without it (CI: no network to fetch them) that test skips with the reason. ``composition_interfaces`` has no
wheel either; launch_ros imports it only for LoadComposableNodes (not used here), so where it is missing the test
puts an empty placeholder module on the path. The venv must be `make setup`'s (share/gdm_ros/launch linked).
"""
from __future__ import annotations

import ast
import glob
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import REPO

LAUNCH = REPO / 'launch' / 'imagine.launch.py'
RVIZ = REPO / 'rviz' / 'imagine.rviz'
ROS2 = ('import sys; from ros2cli.cli import main; sys.argv[0] = "ros2"; sys.exit(main())')
PLACEHOLDER = {'__init__.py': '"""Placeholder: no wheel; only launch_ros LoadComposableNodes uses it."""\n',
               'srv.py': ''.join(f'class {name}:\n    class Request:\n        pass\n\n\n'
                                 for name in ('LoadNode', 'UnloadNode', 'ListNodes')).rstrip() + '\n'}


def _launch_arguments(tree: ast.Module) -> dict[str, ast.expr]:
    """The launch file's ARGUMENTS table: argument name -> its default expression."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == 'ARGUMENTS' for t in node.targets):
            assert isinstance(node.value, ast.List)
            rows = [row for row in node.value.elts if isinstance(row, ast.Tuple)]
            return {_string(row.elts[0]): row.elts[1] for row in rows}
    raise AssertionError('launch/imagine.launch.py has no ARGUMENTS table')


def _string(node: ast.expr) -> str:
    assert isinstance(node, ast.Constant) and isinstance(node.value, str), ast.dump(node)
    return node.value


def test_launch_file_declares_its_arguments_without_importing_launch():
    tree = ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    assert not functions['generate_launch_description'].args.args  # ros2 launch calls it without arguments
    args = _launch_arguments(tree)
    assert {'params_file', 'namespace', 'path_topic', 'odom_topic', 'sparse_topic', 'map_topic', 'use_rviz',
            'rviz_config'} <= set(args)
    assert ast.literal_eval(args['use_rviz']) == 'false'
    assert ast.literal_eval(args['namespace']) == ''
    # The defaults of the topic arguments are the node's own names (no remapping unless asked for).
    assert [ast.literal_eval(args[a]) for a in ('path_topic', 'odom_topic', 'sparse_topic', 'map_topic')] == \
        ['path', 'odom', 'sparse_points', 'imagined_map']
    # The default parameters file and RViz config are the installed ones.
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert {'config', 'imagine_node.yaml', 'rviz', 'imagine.rviz', 'imagine_node'} <= strings
    # rviz2's remappings start from the config's absolute topics.
    assert {'/imagined_map', '/path'} <= strings


def _displays(config: dict) -> dict[str, dict]:
    return {d['Class'].split('/')[-1]: d for d in config['Visualization Manager']['Displays']}


def test_rviz_config_shows_the_map_by_height_and_the_path_in_map():
    config = yaml.safe_load(RVIZ.read_text())
    manager = config['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == 'map'
    displays = _displays(config)
    cloud, path = displays['PointCloud2'], displays['Path']
    assert cloud['Class'] == 'rviz_default_plugins/PointCloud2' and cloud['Enabled'] is True
    assert cloud['Topic']['Value'] == '/imagined_map'
    assert (cloud['Color Transformer'], cloud['Axis']) == ('AxisColor', 'Z')
    # The map is latched (reliable, transient local): the display asks for the same to get it when started late.
    assert (cloud['Topic']['Reliability Policy'], cloud['Topic']['Durability Policy']) == ('Reliable',
                                                                                          'Transient Local')
    assert path['Class'] == 'rviz_default_plugins/Path' and path['Topic']['Value'] == '/path'


def _data_files() -> dict[str, list[str]]:
    """setup.py's data_files, destination -> files, evaluated from the source with its globs run in the checkout."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'data_files':
            assert isinstance(node.value, ast.List)
            names = {'PACKAGE': 'gdm_ros', 'sorted': sorted,
                     'glob': lambda pattern: glob.glob(pattern, root_dir=REPO)}
            found: dict[str, list[str]] = {}
            for entry in node.value.elts:
                if isinstance(entry, ast.Tuple):
                    dst, files = eval(compile(ast.Expression(entry), 'setup.py', 'eval'), names)  # noqa: S307
                    found.setdefault(dst, []).extend(files)
            return found
    raise AssertionError('setup.py has no data_files')


def test_setup_py_installs_the_launch_file_and_rviz_config_to_share():
    files = _data_files()
    assert 'launch/imagine.launch.py' in files['share/gdm_ros/launch']
    assert 'rviz/imagine.rviz' in files['share/gdm_ros/rviz']


# --- the real `ros2 launch` (skips without the launch / ros2cli sources) ---

def _ros_cli_env(tmp_path: Path) -> dict[str, str]:
    """The environment in which ros2cli, launch and launch_ros import beside the wheels; skips where they don't."""
    site = os.environ.get('GDM_ROS2CLI_SITE', '')
    paths = [site] if site else []
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix, PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join(paths + [p for p in [os.environ.get('PYTHONPATH', '')] if p])

    def probe(code: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, timeout=120)

    modules = 'ros2cli, ros2launch, ros2param, ros2node, launch'  # launch_ros: after the placeholder
    result = probe(f'import {modules}')
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ['?'])[-1]
        pytest.skip(f'ros2launch / launch_ros / ros2cli are not importable ({last}); set GDM_ROS2CLI_SITE to a '
                    'folder with their jazzy sources installed (see this module\'s docstring)')
    if probe('import composition_interfaces.srv').returncode != 0:
        stub = tmp_path / 'placeholder' / 'composition_interfaces'
        stub.mkdir(parents=True)
        for name, text in PLACEHOLDER.items():
            (stub / name).write_text(text)
        env['PYTHONPATH'] = os.pathsep.join([str(stub.parent), env['PYTHONPATH']])
    result = probe('import launch_ros.actions')
    assert result.returncode == 0, result.stderr
    return env


def _ros2(env: dict[str, str], *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', ROS2, *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


def _query(env: dict[str, str], verb: str, *args: str, until: float, launch: subprocess.Popen
           ) -> subprocess.CompletedProcess:
    """``ros2 <verb> ... --no-daemon`` until it finds the node: without a daemon each call discovers anew, and
    on a loaded machine one spin does not always see the node ("Node not found")."""
    while True:
        got = _ros2(env, verb, *args, '--no-daemon', '--spin-time', '2')
        if got.returncode == 0 and 'Node not found' not in got.stdout + got.stderr:
            return got
        if time.monotonic() > until or launch.poll() is not None:
            return got
        time.sleep(0.5)


@pytest.mark.slow
@pytest.mark.multiprocess
def test_ros2_launch_starts_the_node_in_a_namespace_with_the_params_file(tmp_path):
    env = _ros_cli_env(tmp_path)
    installed = Path(sys.prefix) / 'share' / 'gdm_ros' / 'launch' / 'imagine.launch.py'
    assert installed.is_file(), f'{installed} is missing: run `make setup`'
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'model': 'none', 'width': 17.5, 'steps': 12, 'output_dir': str(tmp_path)}}}))
    log = tmp_path / 'launch.log'
    with open(log, 'w') as out:
        launch = subprocess.Popen(
            [sys.executable, '-c', ROS2, 'launch', 'gdm_ros', 'imagine.launch.py', 'namespace:=/robot1',
             f'params_file:={params}', 'map_topic:=map_out', 'sparse_topic:=/lidar/points'],
            env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0  # the node's start (imports) and discovery, on a loaded machine
        for name, expected in (('width', 'Double value is: 17.5'), ('steps', 'Integer value is: 12'),
                               ('model', 'String value is: none')):
            got = _query(env, 'param', 'get', '/robot1/imagine_node', name, until=deadline, launch=launch)
            assert got.stdout.strip() == expected, f'{got.stdout}{got.stderr}\n--- ros2 launch:\n{log.read_text()}'
        info = _query(env, 'node', 'info', '/robot1/imagine_node', until=time.monotonic() + 30.0, launch=launch)
        assert info.returncode == 0, info.stdout + info.stderr
        assert '/robot1/map_out: sensor_msgs/msg/PointCloud2' in info.stdout, info.stdout  # remapped, in the ns
        assert '/lidar/points: sensor_msgs/msg/PointCloud2' in info.stdout, info.stdout  # absolute: as it is
        assert '/robot1/path: nav_msgs/msg/Path' in info.stdout, info.stdout
        assert '/robot1/imagined_map/tile: sensor_msgs/msg/PointCloud2' in info.stdout, info.stdout
        # Ctrl-C: launch passes SIGINT on, the node stops in order, and nothing prints a traceback. Here a first
        # SIGINT to ros2 launch was once lost (launch's signal manager and rclpy's in one process); another one is
        # harmless ("ctrl-c (SIGINT) again, ignoring...").
        for _ in range(4):
            launch.send_signal(signal.SIGINT)
            try:
                launch.wait(timeout=20)
                break
            except subprocess.TimeoutExpired:
                continue
        assert launch.wait(timeout=5) == 0, log.read_text()
    finally:
        try:  # whatever is left of the launch's process group (itself, an orphaned node) after a failure
            os.killpg(launch.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        launch.wait()
    text = log.read_text()
    assert 'Traceback' not in text, text
    assert 'process has finished cleanly' in text, text
