"""SparseBuffer without ROS: frames and mountings, waiting for poses, out-of-order stamps, bounds, memory."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gdm_ros.config import NodeConfig
from gdm_ros.online.sparse_buffer import Added, SparseBuffer, mountings
from gdm_ros.online.track import PathTrack
from gdm_ros.online.transforms import mounting_matrix

T0 = 1_700_000_000 * 1_000_000_000
SEC = 1_000_000_000


def track_along_y(length: float = 100.0) -> PathTrack:
    """A robot driving along +y (yaw 90 degrees) at 1 m/s, one pose per second."""
    n = int(length) + 1
    track = PathTrack(max_jump=5.0)
    yaw = math.pi / 2
    quats = np.tile([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], (n, 1))
    track.add(T0 + SEC * np.arange(n), np.stack([np.zeros(n), np.arange(n, dtype=float), np.zeros(n)], axis=1), quats)
    return track


def test_mountings_from_the_node_config_include_the_base_frame():
    node = NodeConfig(sensor_frames=('lidar', 'us'), sensor_mountings=(1.0, 0, 0, 0, 0, 0, 0, 0.5, 0, 0, 0, 1.0))
    mounts = mountings(node)
    assert sorted(mounts) == ['base_link', 'lidar', 'us']
    np.testing.assert_array_equal(mounts['base_link'], np.eye(4))
    np.testing.assert_allclose(mounts['us'], mounting_matrix([0, 0.5, 0, 0, 0, 1.0]))


def test_map_frame_data_is_placed_at_once_and_downsampled():
    buffer = SparseBuffer({'base_link': np.eye(4)}, voxel=1.0)
    pts = np.array([[0.1, 0.1, 0.0], [0.2, 0.2, 0.0], [5.0, 0.0, 0.0]])
    assert buffer.add('map', T0, pts, map_frame='map', track_length=12.0) is Added.PLACED
    assert buffer.status() == (0, 2)  # the two points of one voxel became one
    assert buffer.add('map', T0, np.zeros((0, 3)), map_frame='map', track_length=12.0) is Added.EMPTY


def test_sensor_data_waits_for_the_pose_and_is_placed_with_pose_and_mounting():
    # A sensor 2 m ahead of base_link, looking left (yaw +90 degrees); a return 3 m in front of the sensor.
    buffer = SparseBuffer({'front': mounting_matrix([2.0, 0, 0.5, 0, 0, math.pi / 2]), 'base_link': np.eye(4)},
                          voxel=0.0)
    assert buffer.add('front', T0 + 10 * SEC + SEC // 2, np.array([[3.0, 0.0, 0.0]]), 'map', 0.0) is Added.WAITING
    track = PathTrack(max_jump=5.0)
    assert buffer.place(track) == 0 and buffer.status() == (1, 0)  # no track yet: keeps waiting
    full = track_along_y()
    track.add(full.stamps[:10], full.positions[:10], full.quaternions[:10])  # up to 9 s: still before the stamp
    assert buffer.place(track) == 0 and buffer.status() == (1, 0)
    track.add(full.stamps, full.positions, full.quaternions)
    assert buffer.place(track) == 0 and buffer.status() == (0, 1)
    got = buffer.select(full.positions, tile_start=0.0, reach=10.0, use=True)
    # The robot at y = 10.5 faces +y: the sensor sits at y = 12.5 and looks towards -x.
    assert got is not None
    np.testing.assert_allclose(got, [[-3.0, 12.5, 0.5]], atol=1e-9)


def test_out_of_order_stamps_are_placed_when_covered_and_early_ones_dropped():
    buffer = SparseBuffer({'base_link': np.eye(4)}, voxel=0.0)
    for k in (50, 5, 200, 20):
        buffer.add('base_link', T0 + k * SEC, np.array([[0.0, 0.0, float(k)]]), 'map', 0.0)
    buffer.add('base_link', T0 - SEC, np.array([[0.0, 0.0, -1.0]]), 'map', 0.0)  # before the first pose
    early = buffer.place(track_along_y())
    assert early == 1
    assert buffer.status() == (1, 3)  # the 200 s message waits, 5, 20, 50 are placed
    got = buffer.select(track_along_y().positions, 0.0, 10.0, use=True)
    assert got is not None and sorted(got[:, 2].tolist()) == [5.0, 20.0, 50.0]
    np.testing.assert_allclose(np.sort(got[:, 1]), [5.0, 20.0, 50.0])


def test_the_waiting_buffer_is_bounded_and_drops_the_oldest():
    buffer = SparseBuffer({'base_link': np.eye(4)}, voxel=0.0, max_waiting=3)
    added = [buffer.add('base_link', T0 + k * SEC, np.array([[0.0, 0.0, float(k)]]), 'map', 0.0) for k in range(5)]
    assert added == [Added.WAITING] * 3 + [Added.OVERFLOW] * 2
    assert buffer.status() == (3, 0)
    buffer.place(track_along_y())
    got = buffer.select(track_along_y().positions, 0.0, 10.0, use=True)
    assert got is not None and sorted(got[:, 2].tolist()) == [2.0, 3.0, 4.0]


def test_unknown_frames_are_refused():
    buffer = SparseBuffer({'base_link': np.eye(4)}, voxel=0.0)
    assert buffer.add('camera', T0, np.ones((1, 3)), 'map', 0.0) is Added.UNKNOWN_FRAME
    assert buffer.add('', T0, np.ones((1, 3)), '', 0.0) is Added.UNKNOWN_FRAME  # no frame, no map frame yet
    assert buffer.status() == (0, 0) and buffer.frames == ['base_link']


def test_old_chunks_are_forgotten_unless_they_overlap_the_tile():
    buffer = SparseBuffer({}, voxel=0.0, memory=300.0)
    buffer.add('map', T0, np.array([[0.0, 5.0, 0.0]]), 'map', track_length=0.0)  # recorded at s = 0
    prior = np.stack([np.zeros(50), np.arange(0.0, 500.0, 10.0), np.ones(50)], axis=1)
    buffer.add('map', T0, prior, 'map', track_length=0.0)  # one message spanning the route, also at s = 0
    here = np.stack([np.zeros(11), np.arange(400.0, 411.0), np.zeros(11)], axis=1)
    assert buffer.select(here, tile_start=200.0, reach=20.0, use=False) is None  # not used, nothing forgotten yet
    assert buffer.status() == (0, 51)
    got = buffer.select(here, tile_start=400.0, reach=20.0, use=True)
    assert buffer.status() == (0, 50)  # the early return, 400 m behind and out of reach, is gone
    assert got is not None and got[:, 1].tolist() == [380.0, 390.0, 400.0, 410.0, 420.0, 430.0]  # box +- reach


@pytest.mark.parametrize('use', [True, False])
def test_nothing_near_gives_none(use):
    buffer = SparseBuffer({}, voxel=0.0)
    buffer.add('map', T0, np.array([[1000.0, 0.0, 0.0]]), 'map', 0.0)
    assert buffer.select(np.zeros((2, 3)), 0.0, 10.0, use=use) is None
