"""imagine_node fed bad input: it logs why, stays alive, and the map already made is unchanged."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from nav_msgs.msg import Path
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2, Range

from conftest import wait_for
from gdm_ros.ros.messages.pointcloud2 import stamp_from_ns, to_pointcloud2
from gdm_ros.ros.messages.poses import to_path
from node_helpers import Harness, straight_track

# real rclpy nodes in-process: a node start and its warnings take about a second a test here
pytestmark = pytest.mark.slow

SEC = 1_000_000_000


@pytest.fixture
def running(ros_context, ros_executor):
    """A node (Mode 3, a sensor frame, a Range topic) that has made one tile from 45 m of path."""
    h = Harness(ros_context, ros_executor, mode=3, sensor_frames=['lidar'], range_topics=['range'],
                sensor_mountings=[0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    positions, quats, stamps = straight_track(100.0, step=1.0)
    h.drive(positions[:46], quats[:46], stamps[:46], every=15)
    assert h.wait_tiles(1) and len(h.tiles) == 1
    h.full = (positions, quats, stamps)
    h.before = h.node.session.snapshot()
    h.track_before = h.node.session.track.positions.copy()
    h.sparse_before = h.node.session.sparse_status()
    return h


def _cloud(**changes) -> PointCloud2:
    msg = to_pointcloud2(np.array([[1.0, 2.0, 0.5], [3.0, 4.0, 0.5]]), frame_id='lidar', stamp=1)
    for key, value in changes.items():
        setattr(msg, key, value)
    return msg


def _range(value: float) -> Range:
    msg = Range()
    msg.header.frame_id = 'lidar'
    msg.header.stamp = stamp_from_ns(1_700_000_000 * SEC + 10 * SEC)
    msg.min_range, msg.max_range, msg.range = 0.2, 5.0, value
    return msg


def _path(h, rows, frame='map'):
    positions, quats, stamps = h.full
    p = np.array([positions[r] if isinstance(r, int) else r[0] for r in rows])
    t = np.array([stamps[r] if isinstance(r, int) else r[1] for r in rows], dtype=np.int64)
    return to_path(p, None, t, frame_id=frame)


BAD_PATHS = {
    'empty path': (lambda h: Path(), 'without poses'),
    'NaN pose': (lambda h: _path(h, [44, 45, ([46.0, math.nan, 0.0], h.full[2][46])]), 'non-finite pose'),
    'inf pose': (lambda h: _path(h, [45, ([math.inf, 0.0, 0.0], h.full[2][46])]), 'non-finite pose'),
    'stamps going back': (lambda h: _path(h, [([46.0, 0, 0], h.full[2][30] + 1)]), 'goes back in time'),
    '1 km jump': (lambda h: _path(h, [45, ([1045.0, 0, 0], h.full[2][46])]), 'exceeds max_jump'),
    'wrong frame': (lambda h: _path(h, [45, 46, 47], frame='odom'), "frame 'odom' dropped"),
    # the node reads the serialized bytes itself (gdm_ros/ros/messages/path_cdr.py): bytes a publisher cut short
    'cut bytes': (lambda h: serialize_message(_path(h, [45, 46, 47]))[:-20], 'path message dropped: serialized'),
    'unknown encapsulation': (lambda h: b'\x00\x0a' + serialize_message(_path(h, [45]))[2:],
                              'path message dropped: serialized Path with encapsulation 0x000a'),
}


@pytest.mark.parametrize('case', sorted(BAD_PATHS))
def test_bad_paths(running, capfd, case):
    make, expect = BAD_PATHS[case]
    running.path_pub.publish(make(running))
    assert wait_for(lambda: expect in capfd.readouterr().err, 5.0), f'no warning containing {expect!r}'
    _assert_unchanged(running)
    _assert_alive(running)


def test_duplicate_stamps_are_dropped_silently(running, capfd):
    positions, quats, stamps = running.full
    # same stamps, positions within correction_tolerance (float noise of a re-sent path): duplicates, not a
    # correction (a pose moved farther is a correction the map follows: test_fault_node.py)
    moved = positions[:46] + [0.0, 0.01, 0.0]
    running.path_pub.publish(to_path(moved, quats[:46], stamps[:46], frame_id='map'))
    time.sleep(0.3)
    assert 'rejected' not in capfd.readouterr().err
    _assert_unchanged(running)
    _assert_alive(running)


def test_one_pose_path_on_a_fresh_node(ros_context, ros_executor, capfd):
    h = Harness(ros_context, ros_executor)
    positions, quats, stamps = straight_track(45.0, step=1.0)
    h.publish_path(positions[:1], quats[:1], stamps[:1])
    assert h.wait_track(1)
    time.sleep(0.2)
    assert h.node.session.map_points == 0 and not h.tiles
    h.drive(positions, quats, stamps, every=15)
    assert h.wait_tiles(1)


BAD_CLOUDS = {
    'data length': (lambda: _cloud(data=b'\x00' * 31), 'data holds 31 bytes'),
    'row_step': (lambda: _cloud(row_step=16), 'row_step 16 is smaller'),
    'point_step': (lambda: _cloud(point_step=8, row_step=16, data=b'\x00' * 16), 'past point_step 8'),
    'missing z': (lambda: _cloud(fields=_cloud().fields[:2]), "no field 'z'"),
    'unknown datatype': (lambda: _cloud(fields=[*_cloud().fields[:2], _field('z', 8, 42)]), 'unknown datatype 42'),
    'unknown frame': (lambda: to_pointcloud2(np.ones((3, 3)), frame_id='camera'), "unknown frame 'camera'"),
    'wrong is_bigendian': (lambda: _cloud(is_bigendian=True), 'publisher sets is_bigendian wrong'),
}


def _field(name, offset, datatype):
    from sensor_msgs.msg import PointField

    return PointField(name=name, offset=offset, datatype=datatype, count=1)


@pytest.mark.parametrize('case', sorted(BAD_CLOUDS))
def test_bad_clouds(running, capfd, case):
    make, expect = BAD_CLOUDS[case]
    running.sparse_pub.publish(make())
    assert wait_for(lambda: expect in capfd.readouterr().err, 5.0), f'no warning containing {expect!r}'
    assert running.node.session.sparse_status() == running.sparse_before
    _assert_unchanged(running)
    _assert_alive(running)


@pytest.mark.parametrize('value', [math.inf, -math.inf, math.nan, 0.1, 7.0])
def test_range_without_a_valid_echo_is_ignored(running, value):
    pub = running.range_pub('range')
    pub.publish(_range(value))
    pub.publish(_range(2.0))  # a valid one after it: once it is in, the bad one has been handled
    assert wait_for(lambda: running.node.session.sparse_status()[0] == running.sparse_before[0] + 1, 5.0)
    _assert_unchanged(running)
    _assert_alive(running)


def _assert_unchanged(h) -> None:
    points, conf = h.node.session.snapshot()
    np.testing.assert_array_equal(points, h.before[0])
    np.testing.assert_array_equal(conf, h.before[1])
    np.testing.assert_array_equal(h.node.session.track.positions, h.track_before)
    assert len(h.tiles) == 1


def _assert_alive(h) -> None:
    """The node still merges good poses and makes the next tile."""
    positions, quats, stamps = h.full
    h.publish_path(positions[:80], quats[:80], stamps[:80])
    assert h.wait_tiles(2), 'no second tile after the bad input'
    np.testing.assert_array_equal(h.node.session.snapshot()[0][:len(h.before[0])], h.before[0])


def test_unstamped_full_history_path_uses_the_header_stamp(ros_context, ros_executor, capfd):
    """Some publishers leave every pose stamp at zero: the newest pose of each message is used."""
    h = Harness(ros_context, ros_executor)
    positions, quats, stamps = straight_track(45.0, step=1.0)
    for end in range(2, len(positions) + 1):
        h.path_pub.publish(to_path(positions[:end], quats[:end], np.zeros(end, np.int64), frame_id='map',
                                   header_stamp=int(stamps[end - 1])))
        assert h.wait_track(end - 1)
    assert h.wait_tiles(1)
    assert 'no distinct stamps' in capfd.readouterr().err
    np.testing.assert_array_equal(h.node.session.track.stamps, stamps[1:])
