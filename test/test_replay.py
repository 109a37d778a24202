"""replay: a Replayer plays a bag into real rclpy subscribers on a private context; the CLI end to end."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for
from rosbags.interfaces import QosDurability, QosReliability

from gdm_ros.errors import BagError
from gdm_ros.ros.bags import bag_messages, bagio
from gdm_ros.ros.bags.replay import FALLBACK_QOS, Replayer, ReplayOptions, message_class, qos_from_bag
from test_bagio import assert_msg_equal

REPO = Path(__file__).resolve().parents[1]
TYPES = {'/path': 'nav_msgs/msg/Path', '/odom': 'nav_msgs/msg/Odometry',
         '/sparse_points': 'sensor_msgs/msg/PointCloud2'}
T0 = 5_000_000_000


def _make_bag(path: Path, seconds: float = 1.0, hz: float = 10.0, storage: str = 'mcap'):
    """A bag of /path, /odom (hz, over ``seconds``) and a few /sparse_points; returns [(topic, t, msg)]."""
    rng = np.random.default_rng(3)
    n = int(round(seconds * hz)) + 1
    stamps = T0 + np.round(np.arange(n) * 1e9 / hz).astype(np.int64)
    pos = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    quat = np.tile([0.0, 0.0, np.sin(0.2), np.cos(0.2)], (n, 1))
    poses = bag_messages.pose_stamped_msgs(pos, quat, stamps, 'map')
    msgs = []
    for i, t in enumerate(stamps.tolist()):
        msgs.append(('/path', t, bag_messages.path_msg(poses[:i + 1], t, 'map')))
        msgs.append(('/odom', t, bag_messages.odometry_msg(pos[i], quat[i], t, 'map', 'base_link', [1.0, 0, 0])))
        if i % 4 == 0:
            msgs.append(('/sparse_points', t, bag_messages.pointcloud2_msg(rng.normal(size=(20, 3)) * 30, t, 'map')))
    with bagio.BagWriter(path, storage=storage) as bag:
        bag.add_topic('/path', TYPES['/path'], bagio.make_qos('reliable', 'transient_local', 3))
        bag.add_topic('/odom', TYPES['/odom'])
        bag.add_topic('/sparse_points', TYPES['/sparse_points'], bagio.make_qos('best_effort', 'volatile', 5))
        for topic, t, msg in msgs:
            bag.write(topic, t, msg)
    return msgs


class _Recorder:
    """Subscribes to topics (reliable, deep queue) and keeps what arrives, with arrival times."""

    def __init__(self, node, topics):
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.received: dict[str, list] = {t: [] for t in topics}
        self.arrivals: list[float] = []
        self._lock = threading.Lock()
        for topic in topics:
            reliability = ReliabilityPolicy.BEST_EFFORT if topic == '/sparse_points' else ReliabilityPolicy.RELIABLE
            node.create_subscription(message_class(TYPES[topic]), topic, self._callback(topic),
                                     QoSProfile(depth=200, reliability=reliability))

    def _callback(self, topic):
        def cb(msg):
            with self._lock:
                self.received[topic].append(msg)
                self.arrivals.append(time.monotonic())
        return cb

    def count(self) -> int:
        with self._lock:
            return sum(len(v) for v in self.received.values())


def _nodes(ros_context, ros_executor, topics):
    from rclpy.node import Node

    sub = Node('bag_listener', context=ros_context)
    recorder = _Recorder(sub, topics)
    pub = Node('bag_player', context=ros_context)
    ros_executor.add_node(sub)
    ros_executor.add_node(pub)
    return pub, recorder


def _matched(pub, topics):
    return wait_for(lambda: all(pub.count_subscribers(t) >= 1 for t in topics), timeout=10.0)


@pytest.mark.slow
def test_replay_delivers_the_written_messages(tmp_path, ros_context, ros_executor):
    bag = tmp_path / 'bag'
    msgs = _make_bag(bag)
    pub, recorder = _nodes(ros_context, ros_executor, list(TYPES))
    replayer = Replayer(pub, bag, ReplayOptions(rate=4.0))
    assert _matched(pub, TYPES)
    # The publishers carry the QoS recorded in the bag.
    path_qos = pub.get_publishers_info_by_topic('/path')[0].qos_profile
    assert path_qos.durability.name == 'TRANSIENT_LOCAL'  # (depth is not visible in the graph)
    assert pub.get_publishers_info_by_topic('/sparse_points')[0].qos_profile.reliability.name == 'BEST_EFFORT'
    assert pub.get_publishers_info_by_topic('/odom')[0].qos_profile.reliability.name == 'RELIABLE'

    replayer.start()
    assert replayer.wait(timeout=10.0)
    assert replayer.error is None and replayer.published == len(msgs)
    assert wait_for(lambda: recorder.count() == len(msgs), timeout=10.0), recorder.count()
    for topic in TYPES:
        want = [m for tp, _, m in msgs if tp == topic]
        assert len(recorder.received[topic]) == len(want)
        for expected, got in zip(want, recorder.received[topic]):
            assert_msg_equal(expected, got, topic)
    replayer.destroy()


@pytest.mark.slow
def test_replay_timing_rate_offset_and_topic_selection(tmp_path, ros_context, ros_executor):
    bag = tmp_path / 'bag'
    msgs = _make_bag(bag, seconds=1.0)
    pub, recorder = _nodes(ros_context, ros_executor, ['/odom', '/path'])
    fast = Replayer(pub, bag, ReplayOptions(rate=2.0, topics=('/odom',)))
    assert _matched(pub, ['/odom'])
    t0 = time.monotonic()
    fast.start()
    assert fast.wait(timeout=10.0)
    took = time.monotonic() - t0
    assert 0.35 < took < 3.0, took  # a 1 s bag at rate 2 takes about 0.5 s (generous: machines are shared)
    odom = [m for tp, _, m in msgs if tp == '/odom']
    assert wait_for(lambda: len(recorder.received['/odom']) == len(odom), timeout=10.0)
    assert recorder.received['/path'] == []  # not selected
    fast.destroy()

    # Start 0.55 s into the bag: the first five odometry messages (0.0-0.4 s) are skipped.
    recorder.received['/odom'].clear()
    late = Replayer(pub, bag, ReplayOptions(rate=4.0, start_offset=0.55, topics=('/odom',)))
    assert _matched(pub, ['/odom'])
    late.start()
    assert late.wait(timeout=10.0) and late.error is None
    assert wait_for(lambda: len(recorder.received['/odom']) == len(odom) - 6, timeout=10.0)
    first = recorder.received['/odom'][0].header.stamp
    assert first.sec * 10 ** 9 + first.nanosec == T0 + 600_000_000
    late.destroy()


@pytest.mark.slow
def test_replay_loops_until_stopped(tmp_path, ros_context, ros_executor):
    bag = tmp_path / 'bag'
    msgs = _make_bag(bag, seconds=0.2, hz=10.0, storage='sqlite3')
    odom = [m for tp, _, m in msgs if tp == '/odom']
    pub, recorder = _nodes(ros_context, ros_executor, ['/odom'])
    replayer = Replayer(pub, bag, ReplayOptions(rate=1.0, loop=True, topics=('/odom',)))
    assert _matched(pub, ['/odom'])
    replayer.start()
    assert wait_for(lambda: len(recorder.received['/odom']) >= 3 * len(odom), timeout=10.0)
    assert not replayer.done
    replayer.stop()
    assert replayer.done and replayer.loops >= 2 and replayer.error is None
    replayer.destroy()


def test_replay_errors(tmp_path, ros_context):
    from rclpy.node import Node

    bag = tmp_path / 'bag'
    _make_bag(bag, seconds=0.2)
    node = Node('bad_player', context=ros_context)
    try:
        with pytest.raises(BagError, match='no topic /nope'):
            Replayer(node, bag, ReplayOptions(topics=('/nope',)))
        with pytest.raises(BagError, match='rate'):
            Replayer(node, bag, ReplayOptions(rate=0.0))
        with pytest.raises(BagError, match='past the bag'):
            Replayer(node, bag, ReplayOptions(start_offset=5.0))
        with pytest.raises(BagError, match='no such bag'):
            Replayer(node, tmp_path / 'missing')
        empty = tmp_path / 'empty'
        with bagio.BagWriter(empty) as writer:
            writer.add_topic('/odom', TYPES['/odom'])
        with pytest.raises(BagError, match='nothing to replay'):
            Replayer(node, empty, ReplayOptions(loop=True))
    finally:
        node.destroy_node()
    with pytest.raises(BagError, match='pip install ros-jazzy-no-such-msgs'):
        message_class('no_such_msgs/msg/Thing')
    with pytest.raises(BagError, match='malformed'):
        message_class('Path')


def test_qos_from_bag():
    best = bagio.make_qos('best_effort', 'volatile', 5)
    latched = bagio.make_qos('reliable', 'transient_local', 1)
    one = qos_from_bag([latched])
    assert one.reliability.name == 'RELIABLE' and one.durability.name == 'TRANSIENT_LOCAL' and one.depth == 1
    merged = qos_from_bag([best, latched])
    assert merged.reliability.name == 'BEST_EFFORT' and merged.durability.name == 'VOLATILE' and merged.depth == 5
    unknown = best._replace(reliability=QosReliability.UNKNOWN, durability=QosDurability.UNKNOWN)
    assert qos_from_bag([]) is FALLBACK_QOS and qos_from_bag([unknown]) is FALLBACK_QOS
    assert FALLBACK_QOS.reliability.name == 'RELIABLE' and FALLBACK_QOS.depth == 10


@pytest.mark.slow
@pytest.mark.multiprocess
def test_replay_cli(tmp_path, ros_context, ros_executor):
    bag = tmp_path / 'bag'
    msgs = _make_bag(bag, seconds=0.5)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get('PYTHONPATH', '')]))
    cmd = [sys.executable, '-m', 'gdm_ros.ros.bags.replay']

    bad = subprocess.run([*cmd, str(tmp_path / 'missing')], env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith('error: replay: ')

    from rclpy.node import Node

    sub = Node('cli_listener', context=ros_context)
    recorder = _Recorder(sub, ['/odom'])
    ros_executor.add_node(sub)
    # Looping, so that discovery across processes (slow on a loaded machine) cannot make the test flaky;
    # Ctrl-C (SIGINT) must end it cleanly with status 0.
    proc = subprocess.Popen([*cmd, str(bag), '--topics', '/odom', '--rate', '2', '--loop', '--delay', '0',
                             '--ros-args', '-r', '__node:=cli_replay'],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        odom = {_stamp_ns(m.header.stamp): m for tp, _, m in msgs if tp == '/odom'}
        assert wait_for(lambda: len(recorder.received['/odom']) >= len(odom) + 2, timeout=30.0)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0, err
    assert 'Traceback' not in err
    for got in recorder.received['/odom']:
        assert_msg_equal(odom[_stamp_ns(got.header.stamp)], got)


def _stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.mark.slow
def test_converted_kitti360_bag_replayed_into_imagine_node(tmp_path, ros_context, ros_executor):
    """kitti360_to_bag -> Replayer -> a running imagine_node (stage-1 baseline, Mode 3) -> imagined map tiles."""
    from node_helpers import Harness, cloud_points
    from test_kitti360_to_bag import make_kitti_root

    from gdm_ros.ros.bags.kitti360_to_bag import main as convert_main

    root = make_kitti_root(tmp_path / 'kitti360')
    bag = tmp_path / 'bag'
    assert convert_main([str(root), '--drive', '3', '--scans', '-o', str(bag), '--no-progress']) == 0
    info = bagio.bag_info(bag)
    h = Harness(ros_context, ros_executor, mode=3)
    player = Replayer(h.client, bag, ReplayOptions(rate=10.0))
    assert _matched(h.client, ['/path', '/sparse_points'])
    player.start()
    assert player.wait(timeout=20.0) and player.error is None
    assert player.published == info.message_count
    odom = [bagio.deserialize(m).pose.pose.position for m in bagio.iter_messages(bag, ['/odom'])]
    xyz = np.array([[p.x, p.y, p.z] for p in odom])
    length = float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
    # The last messages may still wait in the executor when the player is done: let the track catch up first.
    assert wait_for(lambda: abs(h.node.session.track.length - length) < 0.02 * length, timeout=10.0), \
        (h.node.session.track.length, length)
    # 195 m of path: tiles of 30 m up to the lookahead behind the end. A worker that falls behind the 10x
    # replay joins due tiles into one message, so count the metres published, not the messages.
    tile_length = h.node.session.config.node.tile_length
    assert h.expected_tiles() >= 5
    assert wait_for(lambda: h.node.session.published_end >= h.expected_tiles() * tile_length - 1e-6, timeout=20.0), \
        (h.node.session.published_end, h.expected_tiles())
    assert h.wait_tiles(1)
    pts = np.concatenate([cloud_points(m)[0] for m in h.tiles])
    assert all(m.header.frame_id == 'map' for m in h.tiles) and len(pts) > 1000
    # The map lies around the replayed path (world coordinates of the drive, not the origin).
    from scipy.spatial import cKDTree

    dense = np.concatenate([np.linspace(a, b, 20, endpoint=False) for a, b in zip(xyz[:-1], xyz[1:])])
    lateral, _ = cKDTree(dense[:, :2]).query(pts[:, :2])
    assert np.quantile(lateral, 0.99) < 45.0 and np.median(lateral) > 1.0
    player.destroy()
