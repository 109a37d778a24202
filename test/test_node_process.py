"""imagine_node as users run it: the console script in its own process, with ``--ros-args --params-file``."""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import PointCloud2

from conftest import wait_for
from gdm_ros.ros.node import qos
from gdm_ros.ros.messages.poses import to_path
from node_helpers import node_script, straight_track

# every test starts the imagine_node console script as its own process
pytestmark = pytest.mark.multiprocess


def _params(tmp_path: Path, **extra) -> Path:
    values = {'model': 'none', 'map_frame': 'map', 'tile_length': 20.0, 'lookahead': 5.0,
              'output_dir': str(tmp_path / 'out'), 'save_on_shutdown': True, **extra}
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))  # any node name and namespace
    return path


def _start(params: Path) -> subprocess.Popen:
    return subprocess.Popen([str(node_script()), '--ros-args', '--params-file', str(params)], env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_console_script_makes_tiles_and_shuts_down_cleanly(ros_context, ros_executor, tmp_path, sig):
    proc = _start(_params(tmp_path))
    try:
        client = rclpy.create_node('process_client', context=ros_context)
        tiles = []
        sub = client.create_subscription(PointCloud2, 'imagined_map/tile', tiles.append, qos.TILE)
        pub = client.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
        ros_executor.add_node(client)
        # tiles are volatile: the client's reader and writer are matched before the path goes out (the node's own
        # endpoints may match them a little later; see below)
        matched = lambda: pub.get_subscription_count() > 0 and sub.get_publisher_count() > 0  # noqa: E731
        assert wait_for(lambda: matched() or proc.poll() is not None, 20.0)
        assert proc.poll() is None, proc.communicate()[1]
        positions, quats, stamps = straight_track(200.0, step=1.0)
        # Tile k (20 m long, lookahead 5 m) is due once the track reaches 20 k + 25 m. The track goes out to one tile
        # at a time (a worker that is behind joins due tiles into one message) and is sent again each second: a path
        # message can be lost while discovery settles on a loaded machine (a re-sent pose is a duplicate to the
        # track). A tile is published once, to the readers its writer has matched by then; when none comes within
        # 3 s, the track goes on to the next tile rather than waiting for one that is gone.
        end, deadline = 30, time.monotonic() + 60.0
        while len(tiles) < 2 and end <= len(positions) and time.monotonic() < deadline:
            count, path = len(tiles), to_path(positions[:end], quats[:end], stamps[:end], frame_id='map')
            for _ in range(3):
                pub.publish(path)
                if wait_for(lambda: len(tiles) > count, 1.0):
                    break
            end += 20
        if len(tiles) < 2:
            proc.kill()
            pytest.fail(f'{len(tiles)} tiles in 60 s; the node said:\n{proc.communicate()[1][-4000:]}')
        assert tiles[0].header.frame_id == 'map' and tiles[0].width > 500
        t0 = time.monotonic()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    # A hang guard, not a timing test (the 2 s goal is measured by benchmarks/node/bench_node.py): a loaded CI
    # machine can stretch a clean shutdown past 2 s.
    assert elapsed < 8.0, f'shutdown took {elapsed:.2f} s'
    assert 'Traceback' not in err and 'exception' not in err.lower() and 'Failed to publish' not in err, err
    assert 'tile 0: path 0-20 m' in err + out
    saved = list((tmp_path / 'out').glob('imagined_map_*.ply'))
    assert len(saved) == 1 and saved[0].stat().st_size > 1000


@pytest.mark.parametrize('extra, message', [
    ({'model': 'checkpoint', 'checkpoint': '/nonexistent/model.pt'}, 'checkpoint not found'),
    ({'mode': 5}, "'mode'"),
    ({'tile_lenght': 30.0}, "'tile_lenght': unknown parameter"),
])
def test_bad_start_up_is_one_error_line_and_exit_status_1(tmp_path, extra, message):
    proc = _start(_params(tmp_path, **extra))
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1, (out, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('error: imagine_node: ') and message in lines[0], err
