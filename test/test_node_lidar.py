"""imagine_node with a real LiDAR on ``sparse_points``: its own process, a 60 s stop with 120k-point scans at 10 Hz."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from conftest import wait_for
from gdm_ros.config import GdmConfig
from gdm_ros.ros.node import qos
from node_helpers import cloud_points, node_script
from ouster_like import FASTDDS_BIG_SHM, WALL

pytestmark = [pytest.mark.slow, pytest.mark.multiprocess]

HERE = Path(__file__).resolve().parent
STOP = 60.0  # seconds standing still with the LiDAR running


def _status_mb(pid: int, key: str = 'VmRSS') -> float:
    """A memory line of /proc/PID/status in MB (VmRSS: resident; RssAnon: its private, non-shared part)."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith(key + ':'):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f'no {key} for process {pid}')


def _rss_mb(pid: int) -> float:
    return _status_mb(pid)


def _memory(pid: int) -> str:
    return ', '.join(f'{key} {_status_mb(pid, key):.0f}' for key in ('VmRSS', 'RssAnon', 'RssFile', 'RssShmem'))


def test_a_minute_standing_still_with_a_full_rate_lidar_costs_no_memory(ros_context, ros_executor, tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'model': 'none', 'map_frame': 'map', 'mode': 3, 'tile_length': 20.0, 'lookahead': 5.0,
        'sensor_frames': ['os'], 'sensor_mountings': [0.0, 0.0, 0.3, 0.0, 0.0, 0.0]}}}))
    profile = tmp_path / 'fastdds.xml'
    profile.write_text(FASTDDS_BIG_SHM)
    node = subprocess.Popen([str(node_script()), '--ros-args', '--params-file', str(params)], env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rig = None
    try:
        client = rclpy.create_node('lidar_client', context=ros_context)
        tiles: list[PointCloud2] = []
        client.create_subscription(PointCloud2, 'imagined_map/tile', tiles.append, qos.TILE)
        finish = client.create_client(Trigger, '/imagine_node/finish')
        ros_executor.add_node(client)
        assert wait_for(lambda: finish.service_is_ready() or node.poll() is not None, 30.0)
        assert node.poll() is None, node.communicate()[1]
        before = _rss_mb(node.pid)
        print('before:', _memory(node.pid))
        rig = subprocess.Popen([sys.executable, str(HERE / 'lidar_rig.py'), str(STOP)], cwd=HERE, text=True,
                               env={**os.environ, 'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)},
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        peak = before
        while rig.poll() is None:
            peak = max(peak, _rss_mb(node.pid))
            time.sleep(0.5)
        out, err = rig.communicate()
        assert rig.returncode == 0, err
        after = _rss_mb(node.pid)
        print('after:', _memory(node.pid))
        print(f'{out.strip()}; imagine_node RSS {before:.0f} MB before, {after:.0f} MB after, peak {peak:.0f} MB')
        assert after - before <= 50.0, (before, after)
        # while it runs, DDS may hold its history of 5 undelivered scans (29 MB) on top
        assert peak - before <= 80.0, (before, peak)
        assert wait_for(lambda: len(tiles) >= 1, 10.0)  # 0-20 m, made before the stop: no returns there yet
        future = finish.call_async(Trigger.Request())
        assert wait_for(future.done, 10.0) and future.result().success
        assert wait_for(lambda: len(tiles) >= 2, 20.0), len(tiles)
    finally:
        for proc in (rig, node):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.communicate()
    assert node.returncode == 0, node.stderr
    # The stretch imagined at the stop takes its width from the scans: the walls, not the 20 m fallback.
    first, last = cloud_points(tiles[0])[0], cloud_points(tiles[-1])[0]
    assert np.abs(first[:, 1]).max() > 18.0
    assert np.abs(last[:, 1]).max() <= WALL + GdmConfig().corridor.sparse_margin + 1.0  # + a cell
