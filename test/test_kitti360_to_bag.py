"""kitti360_to_bag: a tiny KITTI-360 root built in tmp_path, the real pose files, and the error paths."""
from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from gdm_ros.datasets.kitti360 import (
    Kitti360Drive,
    PoseTable,
    read_cam0_to_world,
    write_calibration,
    write_poses_txt,
    write_timestamps,
    write_velodyne_bin,
)
from gdm_ros.datasets.kitti_odometry import CAM_TO_Z_UP, kitti_odometry_to_z_up, read_kitti_odometry
from gdm_ros.ros.bags import bag_messages, bagio
from gdm_ros.ros.bags.kitti360_to_bag import main

DRIVE = '2013_05_28_drive_0003_sync'
N_FRAMES = 40
STEP = 5.0  # metres between frames: 195 m of path, one full 150 m block and a 45 m one
MISSING = 7
SCAN_FRAMES = (0, 5, 10, 15, 20, 25, 30, 35, 39)
VELO_ABOVE_POSE = 0.5


def _pose(frame: int) -> np.ndarray:
    """A gentle left curve, slightly climbing; x forward along the path."""
    s = frame * STEP
    yaw = s / 400.0
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler('z', yaw).as_matrix()
    T[:3, 3] = [400.0 * np.sin(yaw) + 100.0, 400.0 * (1 - np.cos(yaw)) - 50.0, 0.01 * s + 3.0]
    return T


def _scan(rng: np.random.Generator, n: int = 300) -> np.ndarray:
    # Returns at 1-90 m: some fall outside the 3-80 m range filter, some beyond 40 m laterally.
    r = rng.uniform(1.0, 90.0, n)
    a = rng.uniform(-np.pi, np.pi, n)
    z = rng.uniform(-1.7, 4.0, n)
    return np.stack([r * np.cos(a), r * np.sin(a), z, rng.uniform(0, 1, n)], axis=1).astype(np.float32)


def make_kitti_root(root):
    """A tiny KITTI-360 root: one drive of 39 poses (frame 7 missing), calibration, 9 scans, timestamps."""
    frames = np.array([f for f in range(N_FRAMES) if f != MISSING])
    poses_dir = root / 'data_poses' / DRIVE
    poses_dir.mkdir(parents=True)
    write_poses_txt(poses_dir / 'poses.txt', PoseTable(frames, np.stack([_pose(f) for f in frames])))
    T_velo_cam0 = np.eye(4)
    T_velo_cam0[:3, :3] = CAM_TO_Z_UP[:3, :3]
    T_pose_velo = np.eye(4)
    T_pose_velo[:3, 3] = [0.2, 0.0, VELO_ABOVE_POSE]
    write_calibration(root / 'calibration', T_pose_velo @ T_velo_cam0, T_velo_cam0)
    velo = root / 'data_3d_raw' / DRIVE / 'velodyne_points'
    (velo / 'data').mkdir(parents=True)
    rng = np.random.default_rng(7)
    for f in SCAN_FRAMES:
        write_velodyne_bin(velo / 'data' / f'{f:010d}.bin', _scan(rng))
    # Irregular stamps (not 10 Hz) so that the test can tell timestamps.txt from the fallback clock.
    write_timestamps(velo / 'timestamps.txt', np.arange(N_FRAMES) * 0.1 + np.arange(N_FRAMES) ** 2 * 1e-3)
    return root


@pytest.fixture
def kitti_root(tmp_path):
    return make_kitti_root(tmp_path / 'kitti360')


def _read(bag):
    out = {}
    for m in bagio.iter_messages(bag):
        out.setdefault(m.topic, []).append((m.stamp_ns, bagio.deserialize(m)))
    return out


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_kitti360_root_with_scans(kitti_root, tmp_path, capsys):
    out = tmp_path / 'bag'
    assert main([str(kitti_root), '--drive', '3', '--scans', '-o', str(out), '--no-progress']) == 0
    assert 'wrote' in capsys.readouterr().out
    drive = Kitti360Drive(kitti_root, 3)
    stamps = np.round(drive.timestamps * 1e9).astype(np.int64)
    info = bagio.bag_info(out)
    assert info.version == 9 and info.storage == 'mcap'
    assert set(info.topics) == {'/path', '/odom', '/sparse_points'}
    assert float(info.custom['gdm_ros.ground_offset']) == pytest.approx(drive.ground_offset)
    assert float(info.custom['gdm_ros.ground_offset']) == pytest.approx(1.73 - VELO_ABOVE_POSE)
    msgs = _read(out)

    odom = msgs['/odom']
    assert len(odom) == N_FRAMES - 1  # the missing frame stays missing
    assert [t for t, _ in odom] == stamps.tolist()
    for (t, m), T in zip(odom, drive.poses.poses):
        assert _stamp(m) == t and m.header.frame_id == 'map' and m.child_frame_id == 'base_link'
        p = m.pose.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], T[:3, 3], atol=1e-9)
        q = m.pose.pose.orientation
        np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), T[:3, :3], atol=1e-9)
    speed = [m.twist.twist.linear.x for _, m in odom[1:-1]]
    assert np.all(np.array(speed) > 0)  # moving forward along base_link x

    path = msgs['/path']
    ticks = [t for t, _ in path]
    assert ticks[0] == stamps[0] and ticks[-1] == stamps[-1]
    assert np.all(np.diff(ticks) <= 100_000_000)  # 10 Hz (the last one may come sooner)
    for t, m in path:
        known = stamps[stamps <= t]
        assert _stamp(m) == t and len(m.poses) == len(known)  # full history up to its time
        assert [_stamp(p) for p in m.poses] == known.tolist()
    last = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path[-1][1].poses])
    np.testing.assert_allclose(last, drive.poses.positions, atol=1e-9)

    sparse = msgs['/sparse_points']
    frames_by_stamp = dict(zip(stamps.tolist(), drive.poses.frames.tolist()))
    counts = {0: 0, 1: 0}
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(drive.poses.positions, axis=0), axis=1))])
    for t, m in sparse:
        assert m.header.frame_id == 'map' and _stamp(m) == t
        frame = frames_by_stamp[t]  # published at the time of the scan it came from
        assert frame in SCAN_FRAMES
        pts = bag_messages.pointcloud2_points(m)
        world = drive.scan_world(frame)
        dist, idx = cKDTree(world).query(pts)
        assert dist.max() < 1e-3  # every point is one of that scan's returns (float32 on the wire)
        raw_range = np.linalg.norm(drive.scan(frame)[idx, :3], axis=1)
        assert raw_range.min() >= 3.0 and raw_range.max() <= 80.0
        block = int(s[drive.poses.index_of(frame)] // 150.0)
        counts[block] += len(pts)
    assert counts == {0: 50, 1: round(50 * (s[-1] - 150.0) / 150.0)}


def test_sampling_is_seeded_and_options_apply(kitti_root, tmp_path):
    def sparse_points(name, *extra):
        out = tmp_path / name
        assert main([str(kitti_root), '--drive', DRIVE, '--scans', '-o', str(out), '--no-progress', *extra]) == 0
        return out, np.concatenate([bag_messages.pointcloud2_points(m) for _, m in _read(out)['/sparse_points']])

    _, a = sparse_points('a')
    _, b = sparse_points('b')
    _, c = sparse_points('c', '--seed', '5')
    np.testing.assert_array_equal(a, b)
    assert a.shape == c.shape and not np.array_equal(a, c)

    out, d = sparse_points('d', '--sparse-per-block', '7', '--window', '30', '--rate', '4', '--storage',
                           'sqlite3', '--compress', 'zstd', '--frame-id', 'odom', '--child-frame-id', 'imu')
    assert len(d) == 7 + round(7 * 45 / 150)
    assert bagio.bag_info(out).storage == 'sqlite3'
    msgs = _read(out)
    assert all(m.header.frame_id == 'odom' for _, m in msgs['/path'])
    assert all(m.child_frame_id == 'imu' for _, m in msgs['/odom'])
    ticks = np.array([t for t, _ in msgs['/path']])
    assert np.all(np.diff(ticks) <= 250_000_000) and np.median(np.diff(ticks)) == 250_000_000
    for _, m in msgs['/path']:
        xyz = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in m.poses])
        assert np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum() <= 30.0 + STEP  # the last 30 m only


def test_fallback_clock_and_lone_poses_file(kitti_root, tmp_path):
    (kitti_root / 'data_3d_raw' / DRIVE / 'velodyne_points' / 'timestamps.txt').unlink()
    out = tmp_path / 'bag'
    assert main([str(kitti_root), '--drive', '3', '-o', str(out), '--no-progress']) == 0
    frames = np.array([f for f in range(N_FRAMES) if f != MISSING])
    odom = _read(out)['/odom']
    assert [t for t, _ in odom] == np.round((1.0 + frames * 0.1) * 1e9).astype(np.int64).tolist()
    assert '/sparse_points' not in bagio.bag_info(out).topics

    # The same poses.txt alone still finds its calibration in the KITTI-360 layout around it.
    lone = tmp_path / 'lone'
    poses_txt = kitti_root / 'data_poses' / DRIVE / 'poses.txt'
    assert main([str(poses_txt), '-o', str(lone), '--no-progress', '--pose-hz', '20']) == 0
    info = bagio.bag_info(lone)
    assert float(info.custom['gdm_ros.ground_offset']) == pytest.approx(1.73 - VELO_ABOVE_POSE)
    assert info.custom['gdm_ros.format'] == 'kitti360-poses'
    assert [t for t, _ in _read(lone)['/odom']] == np.round((1.0 + frames / 20) * 1e9).astype(np.int64).tolist()


@pytest.mark.slow
def test_real_kitti360_cam0_to_world(real_data, tmp_path, capsys):
    src = real_data / 'kitti360_cam0_to_world_sample' / 'cam0_to_world_frames1-192.txt'
    out = tmp_path / 'bag'
    assert main([str(src), '-o', str(out), '--no-progress', '--ground-offset', '1.55']) == 0
    table = read_cam0_to_world(src)
    info = bagio.bag_info(out)
    assert info.topics['/odom'].message_count == len(table) == 192
    assert info.custom['gdm_ros.format'] == 'kitti360-cam0'
    assert float(info.custom['gdm_ros.ground_offset']) == 1.55
    odom = _read(out)['/odom']
    for (_, m), T in zip(odom, table.poses):
        p, q = m.pose.pose.position, m.pose.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z], T[:3, 3], atol=1e-9)
        R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        # base_link x forward = camera z, y left = -camera x, z up = -camera y
        np.testing.assert_allclose(R[:, 0], T[:3, 2], atol=1e-5)
        np.testing.assert_allclose(R[:, 1], -T[:3, 0], atol=1e-5)
    # KITTI-360's world is z-up: base_link z stays near up on a road.
    assert np.all(Rotation.from_quat([[m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                                       m.pose.pose.orientation.z, m.pose.pose.orientation.w]
                                      for _, m in odom]).as_matrix()[:, 2, 2] > 0.95)


@pytest.mark.slow
def test_real_kitti_odometry(real_data, tmp_path):
    src = real_data / 'kitti_odometry_gt_poses' / '04.txt'
    out = tmp_path / 'bag'
    assert main([str(src), '--format', 'kitti-odometry', '-o', str(out), '--no-progress', '--compress', 'zstd']) == 0
    table = kitti_odometry_to_z_up(read_kitti_odometry(src))
    info = bagio.bag_info(out)
    assert info.topics['/odom'].message_count == len(table) == 271
    assert info.custom['gdm_ros.format'] == 'kitti-odometry'
    assert float(info.custom['gdm_ros.ground_offset']) == pytest.approx(1.65)
    msgs = _read(out)
    xyz = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                    for _, m in msgs['/odom']])
    np.testing.assert_allclose(xyz, table.positions, atol=1e-9)
    assert np.ptp(xyz[:, 2]) < 0.1 * np.ptp(xyz[:, 0])  # z is height: the drive is nearly flat
    last_path = msgs['/path'][-1][1]
    assert len(last_path.poses) == 271


def test_clear_errors(real_data, kitti_root, tmp_path, capsys):
    odo = real_data / 'kitti_odometry_gt_poses' / '04.txt'
    cam0 = real_data / 'kitti360_cam0_to_world_sample' / 'cam0_to_world_frames1-192.txt'
    out = tmp_path / 'bag'

    assert main([str(odo), '-o', str(out)]) == 2
    assert '--format kitti-odometry' in capsys.readouterr().err
    positions = tmp_path / 'positions.txt'
    positions.write_text('0 0 0\n1 0 0\n2 0 0\n')
    assert main([str(positions), '-o', str(out)]) == 2
    assert 'positions only' in capsys.readouterr().err  # gdm_imagine reads them; a bag needs orientations
    assert main([str(cam0), '--format', 'kitti-odometry', '-o', str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith('error: kitti360_to_bag: ') and 'expected 12 numbers, got 17' in err
    assert '--format kitti-odometry' in err
    assert main([str(odo), '--format', 'kitti360-poses', '-o', str(out)]) == 2
    assert 'columns' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([str(odo), '--format', 'rosbag1', '-o', str(out)])
    assert exc.value.code == 2 and 'invalid choice' in capsys.readouterr().err
    assert main([str(kitti_root), '-o', str(out)]) == 2
    assert '--drive' in capsys.readouterr().err
    assert main([str(cam0), '--scans', '-o', str(out)]) == 2
    assert '--scans needs a KITTI-360 root' in capsys.readouterr().err
    assert main([str(kitti_root), '--drive', '3', '--rate', '0', '-o', str(out)]) == 2
    assert '--rate' in capsys.readouterr().err
    assert not out.exists()

    out.mkdir()
    (out / 'mine.txt').write_text('keep')
    assert main([str(odo), '--format', 'kitti-odometry', '-o', str(out), '--no-progress']) == 2
    assert 'exists already' in capsys.readouterr().err
    assert os.listdir(out) == ['mine.txt'] and (out / 'mine.txt').read_text() == 'keep'
    assert sorted(os.listdir(tmp_path)) == ['bag', 'kitti360', 'positions.txt']  # no temporary leftovers


def test_broken_scan_leaves_no_bag(kitti_root, tmp_path, capsys):
    scan = kitti_root / 'data_3d_raw' / DRIVE / 'velodyne_points' / 'data' / f'{SCAN_FRAMES[3]:010d}.bin'
    scan.write_bytes(scan.read_bytes()[:-3])
    out = tmp_path / 'bag'
    assert main([str(kitti_root), '--drive', '3', '--scans', '-o', str(out), '--no-progress']) == 2
    assert 'multiple of 16' in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ['kitti360']


def test_bad_sparse_draw_options_are_refused(kitti_root, tmp_path, capsys):
    out = tmp_path / 'bag'
    assert main([str(kitti_root), '--drive', '3', '--scans', '--sparse-voxel', '-1', '-o', str(out)]) == 2
    assert '--sparse-voxel' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(kitti_root), '--drive', '3', '--scans', '--sparse-draw', 'ground', '-o', str(out)])
    assert 'invalid choice' in capsys.readouterr().err and not out.exists()
    assert main([str(kitti_root), '--drive', '3', '--scans', '--sparse-draw', 'returns', '-o', str(out),
                 '--no-progress']) == 0
    assert 'drawn over the returns' in bagio.bag_info(out).custom['gdm_ros.sparse']
