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
    added = [buffer.add('base_link', T0 + k * SEC, np.array([[0.0, 0.0, k + 1.0]]), 'map', 0.0) for k in range(5)]
    assert added == [Added.WAITING] * 3 + [Added.OVERFLOW] * 2
    assert buffer.status() == (3, 0)
    buffer.place(track_along_y())
    got = buffer.select(track_along_y().positions, 0.0, 10.0, use=True)
    assert got is not None and sorted(got[:, 2].tolist()) == [3.0, 4.0, 5.0]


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
    start = np.stack([np.zeros(11), np.arange(0.0, 11.0), np.zeros(11)], axis=1)
    assert buffer.select(start, tile_start=0.0, reach=20.0, use=True) is not None  # the first tile passes it
    here = np.stack([np.zeros(11), np.arange(400.0, 411.0), np.zeros(11)], axis=1)
    assert buffer.select(here, tile_start=200.0, reach=20.0, use=False) is None  # not used, nothing forgotten yet
    assert buffer.status() == (0, 51)
    got = buffer.select(here, tile_start=400.0, reach=20.0, use=True)
    assert buffer.status() == (0, 50)  # the early return, passed 400 m back and out of reach, is gone
    assert got is not None and got[:, 1].tolist() == [380.0, 390.0, 400.0, 410.0, 420.0, 430.0]  # box +- reach


def test_a_prior_map_sent_in_pieces_ahead_of_the_vehicle_is_kept_until_the_vehicle_has_passed_it():
    buffer = SparseBuffer({}, voxel=0.0, memory=300.0)
    for y in np.arange(0.0, 1000.0, 25.0):  # one small map-frame message per place, all before the drive
        buffer.add('map', T0, np.array([[3.0, y, 1.0], [-3.0, y + 1.0, 1.0]]), 'map', track_length=0.0)
    assert len(buffer._chunks) == 40  # a chunk each: none grows to span the route
    for start in np.arange(0.0, 1000.0, 25.0):  # the tiles, in driving order
        tile = np.stack([np.zeros(26), start + np.arange(26.0), np.zeros(26)], axis=1)
        got = buffer.select(tile, tile_start=start, reach=5.0, use=True)
        assert got is not None and {start, start + 1.0} <= set(got[:, 1].tolist()), start
    # the pieces the tiles passed more than 300 m back are gone: the last tile (975 m) keeps those from 675 m on
    assert buffer.status() == (0, 2 * len(np.arange(675.0, 1000.0, 25.0)))


def test_a_sensors_returns_are_kept_while_a_tile_overlaps_them_however_long_ago_they_were_recorded():
    buffer = SparseBuffer({'base_link': np.eye(4)}, voxel=0.0, memory=300.0)
    track = track_along_y()
    buffer.add('base_link', T0, np.array([[3.0, 0.0, 0.0]]), 'map', 0.0)   # at y = 0, recorded at s = 0
    assert buffer.place(track) == 0 and buffer.status() == (0, 1)
    here = np.stack([np.zeros(11), np.arange(0.0, 11.0), np.zeros(11)], axis=1)
    got = buffer.select(here, tile_start=500.0, reach=10.0, use=True)     # a loop brings a tile back there
    assert got is not None and buffer.status() == (0, 1)
    away = np.stack([np.zeros(11), np.arange(600.0, 611.0), np.zeros(11)], axis=1)
    assert buffer.select(away, tile_start=500.0, reach=10.0, use=True) is None and buffer.status() == (0, 0)


@pytest.mark.parametrize('use', [True, False])
def test_nothing_near_gives_none(use):
    buffer = SparseBuffer({}, voxel=0.0)
    buffer.add('map', T0, np.array([[1000.0, 0.0, 0.0]]), 'map', 0.0)
    assert buffer.select(np.zeros((2, 3)), 0.0, 10.0, use=use) is None


# ---------------------------------------------------------------- a real LiDAR: dense organized scans, long stops
def _standing_track(seconds: float, x: float = 45.0, rate: float = 10.0) -> PathTrack:
    """A drive along +x to ``x`` (1 m per pose) and then ``seconds`` standing still there, ``rate`` poses a second."""
    drive = np.arange(int(x) + 1, dtype=float)
    stop = np.full(int(seconds * rate), x)
    xs = np.concatenate([drive, stop])
    stamps = T0 + np.concatenate([SEC // 20 * np.arange(len(drive)),
                                  SEC // 20 * len(drive) + (SEC / rate * np.arange(len(stop))).astype(np.int64)])
    track = PathTrack(max_jump=5.0)
    positions = np.stack([xs, np.zeros(len(xs)), np.zeros(len(xs))], axis=1)
    track.add(stamps, positions, np.tile([0, 0, 0, 1.0], (len(xs), 1)))
    return track


def _lidar_buffer(**kwargs) -> SparseBuffer:
    # sparse_voxel and sparse_min_range at the node's defaults
    node = NodeConfig()
    return SparseBuffer({'os': mounting_matrix([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])}, voxel=node.sparse_voxel,
                        min_range=node.sparse_min_range, **kwargs)


def _stop_with_lidar(buffer: SparseBuffer, track: PathTrack, scans: int, rng: np.random.Generator) -> list[int]:
    """Scans during the stop (each stamped at a pose of it), placed as they come; the buffer's bytes after each."""
    from ouster_like import street_scan

    stop_stamps = track.stamps[-scans:]
    sizes = []
    for stamp in stop_stamps:
        points, _ = street_scan(rng)
        assert buffer.add('os', int(stamp), points.reshape(-1, 3), 'map', track.length) is Added.WAITING
        buffer.place(track)
        sizes.append(buffer.nbytes)
    return sizes


def test_standing_still_with_a_lidar_adds_nothing_after_the_first_scans():
    rng = np.random.default_rng(1)
    buffer = _lidar_buffer()
    sizes = _stop_with_lidar(buffer, _standing_track(5.0), 50, rng)
    assert buffer.status()[0] == 0
    assert sizes[-1] < 3_000_000, sizes[-1]  # 50 scans of 120,064 points: 138 MB as float64 xyz
    assert sizes[-1] - sizes[9] < 0.1 * sizes[9], (sizes[9], sizes[-1])  # the range noise of 40 more scans


@pytest.mark.slow
def test_a_minute_standing_still_at_10_hz_keeps_the_buffer_at_a_few_mb():
    rng = np.random.default_rng(2)
    buffer = _lidar_buffer()
    sizes = _stop_with_lidar(buffer, _standing_track(60.0), 600, rng)
    assert buffer.status()[0] == 0
    assert sizes[-1] < 3_000_000, sizes[-1]  # 600 scans: 1.7 GB as float64 xyz, 72 M returns
    assert sizes[-1] - sizes[99] < 0.05 * sizes[99], (sizes[99], sizes[-1])


def test_scans_waiting_for_a_stalled_pose_source_are_bounded_in_points():
    from ouster_like import street_scan

    buffer = _lidar_buffer(max_waiting_points=200_000)
    rng = np.random.default_rng(3)
    added = [buffer.add('os', T0 + k * SEC // 10, street_scan(rng)[0].reshape(-1, 3), 'map', 0.0) for k in range(20)]
    assert Added.OVERFLOW in added
    waiting, placed = buffer.status()
    assert placed == 0 and 1 <= waiting < 20
    assert buffer.nbytes <= 200_000 * 12  # float32 in base_frame


def test_no_return_pixels_and_near_returns_are_dropped_in_the_sensor_frame():
    # A sensor 1 m above base_link: (0, 0, 0) pixels would land 1 m above the robot, the vehicle's roof beside it.
    buffer = SparseBuffer({'os': mounting_matrix([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])}, voxel=0.0, min_range=0.75)
    pixels = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, -0.2], [0.0, 0.74, 0.0], [0.0, 0.76, 0.0], [8.0, 0.0, 0.0]])
    buffer.add('os', T0 + 10 * SEC, pixels, 'map', 0.0)
    buffer.place(track_along_y())
    got = buffer.select(track_along_y().positions, 0.0, 10.0, use=True)
    # the robot at y = 10 faces +y: sensor x is world +y, sensor y is world -x
    assert got is not None
    np.testing.assert_allclose(got[np.argsort(got[:, 1])], [[-0.76, 10.0, 1.0], [0.0, 18.0, 1.0]], atol=1e-6)
    assert buffer.add('os', T0, np.zeros((5, 3)), 'map', 0.0) is Added.EMPTY  # nothing but no-return pixels


def test_no_return_pixels_are_dropped_even_without_a_minimum_range():
    buffer = SparseBuffer({'os': np.eye(4)}, voxel=0.0, min_range=0.0)
    assert buffer.add('os', T0, np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]), 'map', 0.0) is Added.WAITING
    buffer.place(track_along_y())
    assert buffer.status() == (0, 1)


def test_a_tile_keeps_at_most_per_cell_returns_the_highest_and_the_lowest():
    # one 1 m cell holding a wall of 11 returns from 0 to 10 m high, and a cell with a single return
    wall = np.stack([np.full(11, 5.5), np.full(11, 0.5), np.arange(11.0)], axis=1)
    buffer = SparseBuffer({}, voxel=0.0)
    buffer.add('map', T0, np.vstack([wall, [[7.5, 0.5, 2.0]]]), 'map', 0.0)
    path = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    one = buffer.select(path, 0.0, 5.0, use=True, per_cell=1)
    assert one is not None and sorted(one[:, 2].tolist()) == [2.0, 10.0]
    three = buffer.select(path, 0.0, 5.0, use=True, per_cell=3)
    assert three is not None and sorted(three[three[:, 0] < 6, 2].tolist()) == [0.0, 5.0, 10.0]
    capped = buffer.select(path, 0.0, 5.0, use=True, per_cell=3, max_points=2)
    assert capped is not None and len(capped) == 2


def _stop_session(per_cell: int = 2):
    """A session in Mode 3 with the LiDAR mounted 0.3 m above base_link: a drive to x = 45 and a 5 s stop there."""
    from gdm_ros.config import CorridorConfig, GdmConfig
    from gdm_ros.online.session import OnlineSession

    base = GdmConfig()
    cfg = base.replace(corridor=CorridorConfig(mode=3),
                       node=NodeConfig(map_frame='map', sensor_frames=('os',),
                                       sensor_mountings=(0.0, 0.0, 0.3, 0.0, 0.0, 0.0), sparse_per_cell=per_cell))
    session = OnlineSession(cfg)
    track = _standing_track(5.0)
    session.add_poses(track.stamps, track.positions, track.quaternions, 'map', 'path')
    return session, track


def _scans(track: PathTrack, count: int, rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
    from ouster_like import street_scan

    return [(int(stamp), street_scan(rng)[0].reshape(-1, 3)) for stamp in track.stamps[-count:]]


def test_the_returns_a_tile_takes_keep_every_place_and_never_the_sensor_or_the_vehicle():
    from gdm_ros.voxels import cell_keys

    from ouster_like import ROOF_RANGE

    session, track = _stop_session()
    scans = _scans(track, 8, np.random.default_rng(4))
    for stamp, points in scans:
        session.add_sparse('os', stamp, points, 'sparse_points')
    assert session.sparse_status()[0] == 0  # placed as they came: the track covers their stamps
    job = session.next_job()
    assert job is not None and job.sparse is not None
    sensor = np.array([45.0, 0.0, 0.3])
    distance = np.linalg.norm(job.sparse - sensor, axis=1)
    assert distance.min() >= NodeConfig().sparse_min_range > ROOF_RANGE  # no (0, 0, 0) pixel, no roof
    # coverage: every 1 m cell holding a raw return (in the tile's box) still holds one, and no more than 2
    raw = np.concatenate([p[np.linalg.norm(p, axis=1) >= 0.75] for _, p in scans]) + sensor
    reach = job.config.corridor.width_max + job.config.corridor.sparse_window
    lo, hi = job.positions[:, :2].min(axis=0) - reach, job.positions[:, :2].max(axis=0) + reach
    raw = raw[((raw[:, :2] >= lo) & (raw[:, :2] <= hi)).all(axis=1)]
    kept_cells, per = np.unique(cell_keys(job.sparse), return_counts=True)
    assert set(np.unique(cell_keys(raw)).tolist()) == set(kept_cells.tolist())
    assert per.max() == 2 and len(job.sparse) <= job.config.node.max_sparse_points


@pytest.mark.slow
def test_a_dense_cloud_constrains_a_tile_instead_of_replacing_it():
    """With a (tiny, untrained) network: the returns kept exactly in the map are at most per_cell per cell."""
    import dataclasses

    from gdm_ros.config import ModelConfig, ScheduleConfig
    from gdm_ros.voxels import cell_keys

    torch = pytest.importorskip('torch')
    from gdm_ros.stage2.denoiser import TrainedDenoiser
    from gdm_ros.stage2.network import build_model

    torch.manual_seed(0)
    model = TrainedDenoiser(build_model(ModelConfig(hidden=8, grid_channels=4, grid_layers=1, time_embed=8,
                                                    preconditioning='none', height_bands=(), return_reach=0)),
                            ScheduleConfig())
    session, track = _stop_session(per_cell=1)
    for stamp, points in _scans(track, 5, np.random.default_rng(5)):
        session.add_sparse('os', stamp, points, 'sparse_points')
    job = session.next_job()
    assert job is not None and job.sparse is not None
    job = dataclasses.replace(job, config=job.config.replace(sampling=dataclasses.replace(job.config.sampling,
                                                                                          sampler='ddim', steps=2)))
    result = session.run(job, model)
    exact = (result.points[:, None, :] == job.sparse[None, :, :]).all(axis=2).any(axis=1)
    assert 0 < exact.sum() < 0.5 * len(result.points)
    _, per = np.unique(cell_keys(result.points[exact]), return_counts=True)
    assert per.max() == 1
    sensor = np.array([45.0, 0.0, 0.3])
    assert np.linalg.norm(result.points[exact] - sensor, axis=1).min() >= 0.75


def test_a_map_frame_message_before_the_frame_is_adopted_is_placed_once_it_is():
    buffer = SparseBuffer({'base_link': np.eye(4)}, voxel=0.0)
    prepared = buffer.prepare('map', T0, np.array([[1.0, 2.0, 3.0]]), map_frame='')  # no pose message yet
    assert prepared.kind is Added.UNKNOWN_FRAME
    assert buffer.put(prepared, 'map', 0.0) is Added.PLACED  # a pose message adopted 'map' meanwhile
    assert buffer.status() == (0, 1)
