"""KITTI-360 reader: pose files, calibration, scans, time stamps, the drive object, and malformed input."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.datasets.kitti360 import (Kitti360Drive, PoseTable, read_cam0_to_world, read_calib_cam_to_pose,
                                       read_calib_cam_to_velo, read_poses_txt, read_timestamps,
                                       read_velodyne_bin, write_calibration, write_cam0_to_world,
                                       write_poses_txt, write_timestamps, write_velodyne_bin)
from gdm_ros.errors import DataFormatError


def _random_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    out = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q * np.sign(np.diag(r))
        if np.linalg.det(q) < 0:
            q[:, 0] = -q[:, 0]
        out[i, :3, :3] = q
        out[i, :3, 3] = rng.normal(scale=1000.0, size=3)
    return out


def _row(frame: int, T: np.ndarray, rows: int) -> str:
    return f'{frame} ' + ' '.join(f'{v:.9f}' for v in T[:rows].ravel())


def test_poses_txt_round_trip_with_missing_frames(tmp_path):
    rng = np.random.default_rng(0)
    frames = np.array([0, 1, 2, 7, 8, 30, 31])  # the car stood still at 3-6 and 9-29
    table = PoseTable(frames, _random_poses(len(frames), rng))
    write_poses_txt(tmp_path / 'poses.txt', table)
    back = read_poses_txt(tmp_path / 'poses.txt')
    np.testing.assert_array_equal(back.frames, frames)
    np.testing.assert_array_equal(back.poses, table.poses)  # repr() keeps every bit of float64
    assert back.index_of(7) == 3
    np.testing.assert_array_equal(back.pose(30), table.poses[5])
    with pytest.raises(KeyError):
        back.pose(5)


def test_cam0_to_world_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    table = PoseTable(np.array([3, 4, 9]), _random_poses(3, rng))
    write_cam0_to_world(tmp_path / 'c.txt', table)
    back = read_cam0_to_world(tmp_path / 'c.txt')
    np.testing.assert_array_equal(back.frames, [3, 4, 9])
    np.testing.assert_array_equal(back.poses, table.poses)


def test_real_kitti360_cam0_to_world_excerpt_parses(real_data):
    path = real_data / 'kitti360_cam0_to_world_sample' / 'cam0_to_world_frames1-192.txt'
    table = read_cam0_to_world(path)
    np.testing.assert_array_equal(table.frames, np.arange(1, 193))
    length = np.linalg.norm(np.diff(table.positions, axis=0), axis=1).sum()
    assert length == pytest.approx(150.7, abs=0.5)
    np.testing.assert_allclose(table.poses[:, 3], np.tile([0, 0, 0, 1.0], (192, 1)))


@pytest.mark.parametrize('line, reason', [
    ('0 1 0 0 0 0 1 0 0 0 0 1', 'expected a frame index and 12 numbers'),          # 11 numbers
    ('0 1 0 0 0 0 1 0 0 0 0 1 0 5', 'expected a frame index and 12 numbers'),      # 13 numbers
    ('0 1 0 0 nan 0 1 0 0 0 0 1 0', 'non-finite'),
    ('0 1 0 0 0 0 1 0 0 0 0 1 inf', 'non-finite'),
    ('0 2 0 0 0 0 1 0 0 0 0 1 0', 'not rigid'),                                     # scaled
    ('0 1 0 0 0 0 1 0 0 0 0 -1 0', 'not rigid'),                                    # reflection
    ('0 1 0 0 0 0 1 0 0 0 0 1 abc', 'not a number'),
    ('x 1 0 0 0 0 1 0 0 0 0 1 0', 'not an integer'),
])
def test_malformed_poses_txt_names_file_and_line(tmp_path, line, reason):
    path = tmp_path / 'poses.txt'
    path.write_text('0 1 0 0 0 0 1 0 0 0 0 1 0\n\n' + line.replace('0 ', '5 ', 1) + '\n')
    with pytest.raises(DataFormatError, match=reason) as info:
        read_poses_txt(path)
    assert info.value.path == path
    assert info.value.line == 3
    assert f'{path}:3' in str(info.value)


def test_frames_must_increase(tmp_path):
    path = tmp_path / 'poses.txt'
    ident = ' 1 0 0 0 0 1 0 0 0 0 1 0'
    path.write_text(f'4{ident}\n4{ident}\n')
    with pytest.raises(DataFormatError, match='does not increase') as info:
        read_poses_txt(path)
    assert info.value.line == 2


def test_missing_and_empty_pose_files(tmp_path):
    with pytest.raises(DataFormatError, match='file not found'):
        read_poses_txt(tmp_path / 'nope.txt')
    (tmp_path / 'empty.txt').write_text('\n')
    with pytest.raises(DataFormatError, match='no poses'):
        read_poses_txt(tmp_path / 'empty.txt')


def test_cam0_to_world_bad_last_row(tmp_path):
    path = tmp_path / 'c.txt'
    path.write_text('1 1 0 0 0 0 1 0 0 0 0 1 0 0 0 1 1\n')
    with pytest.raises(DataFormatError, match='last row') as info:
        read_cam0_to_world(path)
    assert info.value.line == 1


def test_scan_size_not_multiple_of_16(tmp_path):
    path = tmp_path / '0000000000.bin'
    path.write_bytes(np.zeros(10, np.float32).tobytes())  # 40 bytes
    with pytest.raises(DataFormatError, match='not a multiple of 16'):
        read_velodyne_bin(path)
    scan = np.arange(12, dtype=np.float32).reshape(3, 4)
    write_velodyne_bin(path, scan)
    np.testing.assert_array_equal(read_velodyne_bin(path), scan)


def test_calibration_files(tmp_path):
    T1 = np.eye(4)
    T1[:3, 3] = [1.5, 0.0, -0.65]
    T2 = np.eye(4)
    T2[:3, 3] = [0.8, 0.3, -0.18]
    write_calibration(tmp_path, T1, T2)
    np.testing.assert_array_equal(read_calib_cam_to_pose(tmp_path / 'calib_cam_to_pose.txt')['image_00'], T1)
    np.testing.assert_array_equal(read_calib_cam_to_velo(tmp_path / 'calib_cam_to_velo.txt'), T2)
    (tmp_path / 'bad_pose.txt').write_text('image_01: 1 0 0 0 0 1 0 0 0 0 1 0\n')
    with pytest.raises(DataFormatError, match='no image_00'):
        read_calib_cam_to_pose(tmp_path / 'bad_pose.txt')
    (tmp_path / 'bad_label.txt').write_text('1 0 0 0 0 1 0 0 0 0 1 0\n')
    with pytest.raises(DataFormatError, match='image_0k') as info:
        read_calib_cam_to_pose(tmp_path / 'bad_label.txt')
    assert info.value.line == 1
    (tmp_path / 'two.txt').write_text('1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n')
    with pytest.raises(DataFormatError, match='one line'):
        read_calib_cam_to_velo(tmp_path / 'two.txt')


def test_timestamps(tmp_path):
    path = tmp_path / 'timestamps.txt'
    write_timestamps(path, np.array([0.0, 0.1, 0.25]))
    t = read_timestamps(path)
    np.testing.assert_allclose(np.diff(t), [0.1, 0.15], atol=1e-6)
    path.write_text('2013-05-28 08:46:02.802000000\nyesterday\n')
    with pytest.raises(DataFormatError, match='time stamp') as info:
        read_timestamps(path)
    assert info.value.line == 2


def _tiny_root(tmp_path, world_yaml: str | None = None):
    rng = np.random.default_rng(3)
    drive = '2013_05_28_drive_0007_sync'
    poses = _random_poses(3, rng)
    frames = np.array([0, 2, 3])
    (tmp_path / 'data_poses' / drive).mkdir(parents=True)
    write_poses_txt(tmp_path / 'data_poses' / drive / 'poses.txt', PoseTable(frames, poses))
    T_pose_cam = _random_poses(1, rng)[0]
    T_velo_cam = _random_poses(1, rng)[0]
    T_pose_cam[:3, 3] *= 1e-3
    T_velo_cam[:3, 3] *= 1e-3
    write_calibration(tmp_path / 'calibration', T_pose_cam, T_velo_cam)
    velo = tmp_path / 'data_3d_raw' / drive / 'velodyne_points'
    (velo / 'data').mkdir(parents=True)
    for f in (0, 1, 3):  # frame 1 has a scan but no pose; frame 2 a pose but no scan
        write_velodyne_bin(velo / 'data' / f'{f:010d}.bin', rng.normal(size=(5, 4)).astype(np.float32))
    write_timestamps(velo / 'timestamps.txt', np.arange(4) * 0.1)
    if world_yaml is not None:
        (tmp_path / 'gdm_world.yaml').write_text(world_yaml)
    return drive, frames, poses, T_pose_cam, T_velo_cam


def test_drive_transforms_scans_by_the_kitti360_chain(tmp_path):
    drive, frames, poses, T_pose_cam, T_velo_cam = _tiny_root(tmp_path)
    d = Kitti360Drive(tmp_path, 7)
    assert d.name == drive
    np.testing.assert_array_equal(d.frames_with_scans, [0, 3])
    expected = poses[2] @ T_pose_cam @ np.linalg.inv(T_velo_cam)
    np.testing.assert_allclose(d.velo_to_world(3), expected, atol=1e-9)
    scan = d.scan(3)
    world = d.scan_world(3)
    assert world.dtype == np.float64
    np.testing.assert_allclose(world, scan[:, :3].astype(np.float64) @ expected[:3, :3].T + expected[:3, 3],
                               atol=1e-9)
    np.testing.assert_allclose(np.diff(d.timestamps), [0.2, 0.1], atol=1e-6)
    with pytest.raises(DataFormatError, match='frame 1 has no pose'):
        d.velo_to_world(1)
    # real KITTI-360 (no gdm_world.yaml): Velodyne at 1.73 m plus the pose frame's height above it
    assert d.ground_offset == pytest.approx(1.73 - d.T_pose_velo[2, 3])
    assert d.labels(3) is None and not d.has_pushbroom


def test_drive_ground_offset_from_world_yaml(tmp_path):
    _tiny_root(tmp_path, 'ground_offset: 2.25\n')
    assert Kitti360Drive(tmp_path, 7).ground_offset == 2.25
    (tmp_path / 'gdm_world.yaml').write_text('ground_offset: high\n')
    with pytest.raises(DataFormatError, match='ground_offset'):
        Kitti360Drive(tmp_path, 7)


def test_drive_missing_calibration(tmp_path):
    _tiny_root(tmp_path)
    (tmp_path / 'calibration' / 'calib_cam_to_velo.txt').unlink()
    with pytest.raises(DataFormatError, match='calib_cam_to_velo.txt: file not found'):
        Kitti360Drive(tmp_path, 7)
