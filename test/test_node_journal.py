"""imagine_node with a map journal, as users run it: the console script killed with SIGKILL in the middle of a
drive and started again on its journal publishes the same map and goes on without gaps or doubles."""
from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from conftest import wait_for
from gdm_ros.voxels import keys_to_cells
from gdm_ros.ros.node import qos
from gdm_ros.online.journal.map_journal import MapJournal, current_tiles
from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2
from gdm_ros.ros.messages.poses import to_path
from gdm_ros.ros.node.journal import tile_message
from node_helpers import node_script, straight_track


def _params(tmp_path: Path, journal: Path) -> Path:
    values = {'model': 'none', 'map_frame': 'map', 'tile_length': 20.0, 'lookahead': 5.0, 'width': 8.0,
              'journal': str(journal)}
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))
    return path


def _start(params: Path) -> subprocess.Popen:
    return subprocess.Popen([str(node_script()), '--ros-args', '--params-file', str(params)], env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class _Client:
    """Publishes the path, records the tiles and maps, calls ~/finish."""

    def __init__(self, context, executor):
        self.node = rclpy.create_node('journal_client', context=context)
        self.tiles: list[PointCloud2] = []
        self.replaced: list[PointCloud2] = []
        self.maps: list[PointCloud2] = []
        self._lock = threading.Lock()
        self.node.create_subscription(PointCloud2, 'imagined_map/tile', self._keep(self.tiles), qos.TILE)
        self.node.create_subscription(PointCloud2, 'imagined_map/tile_replaced', self._keep(self.replaced),
                                      qos.TILE_REPLACED)
        self.node.create_subscription(PointCloud2, 'imagined_map', self._keep(self.maps), qos.LATCHED_MAP)
        self.path_pub = self.node.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
        self.finish = self.node.create_client(Trigger, '/imagine_node/finish')
        executor.add_node(self.node)

    def _keep(self, into: list):
        def keep(msg):
            with self._lock:
                into.append(msg)
        return keep

    def connect(self, proc: subprocess.Popen) -> None:
        # A hang guard, not a timing test: start-up on a loaded machine can take tens of seconds.
        assert wait_for(lambda: self.path_pub.get_subscription_count() > 0 or proc.poll() is not None, 60.0)
        assert proc.poll() is None, proc.communicate()[1]

    def finish_at(self, metres: int, timeout: float) -> bool:
        """Call ~/finish until the node answers that the map will reach ``metres`` (it has the whole path)."""
        if not self.finish.wait_for_service(timeout_sec=timeout):
            return False
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            future = self.finish.call_async(Trigger.Request())
            if wait_for(future.done, 5.0) and f'{metres} m' in future.result().message:
                return True
            time.sleep(0.2)
        return False

    def drive(self, positions, quats, stamps, start: int, stop: int) -> None:
        """Full-history path messages, growing 10 poses at a time, as a SLAM system sends them."""
        for end in range(start + 10, stop + 1, 10):
            self.path_pub.publish(to_path(positions[:end], quats[:end], stamps[:end], frame_id='map'))
            time.sleep(0.05)


def _points(msg: PointCloud2) -> np.ndarray:
    return from_pointcloud2(msg)[0]


def _stamp(msg: PointCloud2) -> int:
    return msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec


def _stop(proc: subprocess.Popen, sig: int) -> str:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return err


@pytest.mark.multiprocess
@pytest.mark.slow
def test_killed_node_restarts_on_its_journal(ros_context, ros_executor, tmp_path):
    journal = tmp_path / 'journal'
    params = _params(tmp_path, journal)
    positions, quats, stamps = straight_track(200.0, step=1.0)
    client = _Client(ros_context, ros_executor)

    first = _start(params)
    try:
        client.connect(first)
        client.drive(positions, quats, stamps, 0, 100)
        assert wait_for(lambda: len(client.tiles) >= 4, 60.0)  # (100 - 5) // 20 tiles are due
        time.sleep(0.3)
    finally:
        err = _stop(first, signal.SIGKILL)
    assert first.returncode == -signal.SIGKILL, err
    time.sleep(1.0)  # what the first node sent before it died may still be on its way to the client
    before_tiles, before_map = list(client.tiles), client.maps[-1]
    client.tiles.clear()
    client.maps.clear()

    second = _start(params)
    try:
        client.connect(second)
        # The journal's map comes back on the latched topic before anything new: the map the first node published
        # (and perhaps one tile more, journaled just before the kill and never published).
        assert wait_for(lambda: len(client.maps) >= 1, 60.0)
        restored = _points(client.maps[0])
        assert len(restored) >= len(_points(before_map))
        # to a few micrometres: the map store keeps float32 offsets, not the float64 points the tiles were sent from
        np.testing.assert_allclose(restored[:len(_points(before_map))], _points(before_map), rtol=0, atol=1e-5)
        published = np.concatenate([_points(t) for t in before_tiles])
        np.testing.assert_allclose(restored[:len(published)], published, rtol=0, atol=1e-5)  # every tile, in order
        # A SLAM system sends its full path again: the drive so far, then growing.
        client.path_pub.publish(to_path(positions[:100], quats[:100], stamps[:100], frame_id='map'))
        client.drive(positions, quats, stamps, 100, 200)
        assert client.finish_at(199, timeout=60.0)  # once the node has the whole path (a loaded machine lags)
        assert wait_for(lambda: any(_points(t)[:, 0].max(initial=0.0) > 195.0 for t in list(client.tiles)), 60.0)
        time.sleep(0.5)
    finally:
        err = _stop(second, signal.SIGINT)
    assert second.returncode == 0, err
    assert 'map journal' in err and 'restored' in err, err

    # The journal now holds the whole drive: no tile index twice, no cell in two tiles, no cell missing along it.
    with MapJournal.open(journal) as reopened:
        tiles = reopened.recovered
        assert reopened.recovery.clean
    new = [t.index for t in tiles if not t.replaced]
    assert new == list(range(len(new))), new
    keys = np.concatenate([t.keys for t in current_tiles(tiles)])
    assert len(np.unique(keys)) == len(keys), 'a cell was imagined twice'
    cells = keys_to_cells(np.unique(keys))
    along = set(cells[cells[:, 1] == 0][:, 0].tolist())
    assert set(range(0, 199)) <= along, sorted(set(range(0, 199)) - along)
    # The second node went on where the first stopped: its first new tile starts past what was restored.
    restored_end = _points(client.maps[0])[:, 0].max()
    assert _stamp(client.tiles[0]) > _stamp(client.maps[0]) >= max(_stamp(t) for t in before_tiles)
    assert _points(client.tiles[0])[:, 0].min() > restored_end - 10.0


@pytest.mark.multiprocess
@pytest.mark.slow
def test_tiles_restored_from_the_journal_follow_a_later_loop_closure(ros_context, ros_executor, tmp_path):
    journal = tmp_path / 'journal'
    params = _params(tmp_path, journal)
    positions, quats, stamps = straight_track(120.0, step=1.0)
    client = _Client(ros_context, ros_executor)
    first = _start(params)
    try:
        client.connect(first)
        client.drive(positions, quats, stamps, 0, 80)
        assert wait_for(lambda: len(client.tiles) >= 3, 60.0)
        time.sleep(0.3)
    finally:
        _stop(first, signal.SIGKILL)
    time.sleep(1.0)
    before = {_stamp(t): _points(t) for t in client.tiles}

    second = _start(params)
    try:
        client.connect(second)
        assert wait_for(lambda: len(client.maps) >= 1, 60.0)
        # the full history again (until the new node has it: the dead one's subscription may still count)
        deadline = time.monotonic() + 60.0
        while not client.finish_at(120, timeout=2.0) and time.monotonic() < deadline:
            client.path_pub.publish(to_path(positions, quats, stamps, frame_id='map'))
        assert time.monotonic() < deadline
        # a loop closure: the SLAM system moves its whole path 1.5 m to the left
        # (sent again every 2 s until the replacements are here: one message can be lost on a loaded machine, and
        # the same corrected history again is no change to the track)
        shifted = to_path(positions + np.array([0.0, 1.5, 0.0]), quats, stamps, frame_id='map')
        followed = lambda: set(before) <= {_stamp(t) for t in list(client.replaced)}  # noqa: E731
        deadline = time.monotonic() + 60.0
        while not followed() and time.monotonic() < deadline:
            client.path_pub.publish(shifted)
            wait_for(followed, 2.0)
        assert followed(), (sorted(before), sorted({_stamp(t) for t in list(client.replaced)}))
    finally:
        err = _stop(second, signal.SIGINT)
    assert second.returncode == 0, err
    replaced = {_stamp(t): _points(t) for t in client.replaced}
    for stamp, points in before.items():  # each tile of the first run, republished where the closure put it
        np.testing.assert_allclose(replaced[stamp], points + [0.0, 1.5, 0.0], rtol=0, atol=1e-4)


@pytest.mark.multiprocess
def test_a_folder_that_is_not_a_journal_stops_the_start(tmp_path):
    journal = tmp_path / 'journal'
    journal.mkdir()
    (journal / 'notes.txt').write_text('not a journal')
    proc = _start(_params(tmp_path, journal))
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1, (out, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('error: imagine_node: ') and 'notes.txt' in lines[0], err
    assert sorted(p.name for p in journal.iterdir()) == ['notes.txt']


@pytest.mark.slow
def test_a_node_in_process_journals_what_it_publishes_and_closes_the_journal_when_destroyed(
        ros_context, ros_executor, tmp_path):
    from rosbags.rosbag2 import Reader

    from node_helpers import Harness

    harness = Harness(ros_context, ros_executor, journal=str(tmp_path / 'journal'), tile_length=20.0,
                      lookahead=5.0, width=8.0)
    positions, quats, stamps = straight_track(70.0, step=1.0)
    harness.drive(positions, quats, stamps)
    assert len(harness.tiles) == 3
    ros_executor.remove_node(harness.node)
    harness.node.destroy_node()
    with Reader(tmp_path / 'journal') as bag:  # closed cleanly: an ordinary bag
        assert {t: c.msgcount for t, c in bag.topics.items()} == {
            '/imagined_map/tile': 3, '/imagined_map/tile_cells': 3, '/imagined_map/tile_replaced': 0,
            '/imagined_map/tile_stations': 3}
    with MapJournal.open(tmp_path / 'journal') as journal:
        for got, sent in zip(journal.recovered, harness.tiles):
            np.testing.assert_array_equal(_points(tile_message(got.tile)), _points(sent))
            assert got.stamp_ns == _stamp(sent)
