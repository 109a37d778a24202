"""A 200,000-pose nav_msgs/Path into the imagine_node process never holds a service call back (issue 27, item 4: a
~/save_map sent 1 s after such a path answered after 7.4 s: the path callback merged it one pose at a time)."""
from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from conftest import wait_for
from gdm_ros.ros.messages.poses import to_path
from gdm_ros.ros.node import qos
from node_helpers import node_script

pytestmark = [pytest.mark.slow, pytest.mark.multiprocess]

N = 200_000
STEP = 0.1  # m: 20 km of path
DT = 100_000_000  # ns: 10 Hz poses
T0 = 1_700_000_000 * 1_000_000_000


def _start(tmp_path: Path) -> subprocess.Popen:
    values = {'model': 'none', 'map_frame': 'map', 'tile_length': 20.0, 'lookahead': 5.0,
              'output_dir': str(tmp_path / 'out')}
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))
    return subprocess.Popen([str(node_script()), '--ros-args', '--params-file', str(params)], env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_200k_pose_path_never_holds_a_service_call_back_more_than_a_second(ros_context, ros_executor, tmp_path):
    n = np.arange(N)
    positions = np.stack([STEP * n, 5.0 * np.sin(STEP * n / 50.0), np.zeros(N)], axis=1)
    stamps = T0 + DT * n.astype(np.int64)
    first = to_path(positions[:1000], None, stamps[:1000], frame_id='map')  # 100 m: the first tiles
    big = serialize_message(to_path(positions, None, stamps, frame_id='map'))  # re-sends the first message's poses
    proc = _start(tmp_path)
    try:
        client = rclpy.create_node('big_path_client', context=ros_context)
        tiles: list[PointCloud2] = []
        client.create_subscription(PointCloud2, 'imagined_map/tile', tiles.append, qos.TILE)
        pub = client.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
        save = client.create_client(Trigger, 'imagine_node/save_map')
        ros_executor.add_node(client)
        assert wait_for(lambda: pub.get_subscription_count() > 0 or proc.poll() is not None, 20.0)
        assert proc.poll() is None, proc.communicate()[1]
        assert save.wait_for_service(timeout_sec=10.0)
        assert wait_for(lambda: client.count_publishers('imagined_map/tile') > 0, 10.0)
        time.sleep(0.5)  # discovery is two-sided: the node's tile publisher must know this subscription too
        pub.publish(first)
        if not wait_for(lambda: len(tiles) >= 1, 20.0):
            proc.terminate()
            pytest.fail(f'no tiles from the first path: {proc.communicate(timeout=20)[1][-3000:]}')
        pub.publish(big)
        time.sleep(1.0)
        t0 = time.monotonic()
        future = save.call_async(Trigger.Request())
        assert wait_for(future.done, 30.0), 'no answer from ~/save_map'
        latency = time.monotonic() - t0
        print(f'~/save_map answered {latency:.3f} s after the call, sent 1 s after a {N}-pose path')
        assert future.result().success, future.result().message
        assert latency < 1.0, f'~/save_map answered {latency:.2f} s after the call'
        assert wait_for(lambda: len(tiles) >= 10, 30.0), 'no tiles along the big path'
        proc.terminate()
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert 'Traceback' not in err, err
    assert f'stopped: track of {N} poses' in err + out, err[-2000:]
