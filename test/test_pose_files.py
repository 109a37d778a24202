"""One pose-file reader for every entry point: gdm_imagine and kitti360_to_bag tell each format apart alike, read
the same positions from it, and both refuse to guess KITTI odometry (gdm_ros.datasets.pose_files)."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.cli.imagine import load_positions
from gdm_ros.datasets.kitti_odometry import CAM_TO_Z_UP, read_kitti_odometry
from gdm_ros.datasets.pose_files import detect_format, load_pose_source, read_positions
from gdm_ros.errors import DataFormatError
from gdm_ros.ros.bags import bagio
from gdm_ros.ros.bags.kitti360_to_bag import main as to_bag


def _z_up_poses(n: int = 80) -> np.ndarray:
    """(n, 4, 4) ``T_world_base`` along a gently turning, climbing road (x forward, y left, z up)."""
    s = np.arange(n, dtype=np.float64)
    yaw = 0.01 * s
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 0], poses[:, 0, 1] = np.cos(yaw), -np.sin(yaw)
    poses[:, 1, 0], poses[:, 1, 1] = np.sin(yaw), np.cos(yaw)
    poses[:, :3, 3] = np.stack([30 * np.sin(yaw), 30 * (1 - np.cos(yaw)), 0.02 * s], axis=1) + [400.0, -20.0, 3.0]
    return poses


def _rows(matrices: np.ndarray, rows: int) -> list[str]:
    return [' '.join(f'{v:.17g}' for v in T[:rows].ravel()) for T in matrices]


def _write(folder, fmt: str):
    """A file of format ``fmt`` holding :func:`_z_up_poses` (or their positions)."""
    poses = _z_up_poses()
    if fmt == 'kitti360-poses':
        lines, name = [f'{k + 2} {r}' for k, r in enumerate(_rows(poses, 3))], 'poses.txt'
    elif fmt == 'kitti360-cam0':
        lines, name = [f'{k} {r}' for k, r in enumerate(_rows(poses @ CAM_TO_Z_UP, 4))], 'cam0_to_world.txt'
    elif fmt == 'kitti-odometry':
        lines, name = _rows(CAM_TO_Z_UP.T @ poses @ CAM_TO_Z_UP, 3), '00.txt'
    else:
        lines, name = [' '.join(f'{v:.17g}' for v in p) for p in poses[:, :3, 3]], 'path.txt'
    path = folder / name
    path.write_text('\n'.join(lines) + '\n')
    return path


@pytest.mark.parametrize('fmt, imagine_fmt', [('kitti360-poses', 'kitti360-poses'),
                                              ('kitti360-cam0', 'cam0-to-world')])
def test_both_entry_points_detect_and_read_each_kitti360_format_alike(tmp_path, fmt, imagine_fmt):
    path = _write(tmp_path, fmt)
    assert detect_format(path) == fmt
    source = load_pose_source(path)  # kitti360_to_bag, --format auto
    assert source.format == fmt
    np.testing.assert_allclose(source.poses, _z_up_poses(), atol=1e-9)  # z-up, x forward
    for named in ('auto', imagine_fmt):  # gdm_imagine, detected and named
        np.testing.assert_array_equal(load_positions(path, named), source.poses[:, :3, 3])
    np.testing.assert_array_equal(load_pose_source(path, fmt).poses, source.poses)


def test_kitti_odometry_is_read_alike_once_named_and_refused_by_both_when_not(tmp_path, capsys):
    path = _write(tmp_path, 'kitti-odometry')
    for read in (detect_format, load_positions, load_pose_source):
        with pytest.raises(DataFormatError, match='12 numbers a line.*pass --format kitti-odometry') as info:
            read(path)
        assert '00.txt' in str(info.value)
    source = load_pose_source(path, 'kitti-odometry')
    np.testing.assert_allclose(source.poses, _z_up_poses(), atol=1e-9)
    np.testing.assert_array_equal(load_positions(path, 'kitti-odometry'), source.poses[:, :3, 3])
    assert to_bag([str(path), '--format', 'kitti-odometry', '-o', str(tmp_path / 'bag'), '--no-progress']) == 0
    info = bagio.bag_info(tmp_path / 'bag')
    assert info.custom['gdm_ros.format'] == 'kitti-odometry'
    assert float(info.custom['gdm_ros.ground_offset']) == pytest.approx(1.65)  # KITTI's camera height


def test_positions_are_read_by_gdm_imagine_and_refused_by_kitti360_to_bag(tmp_path):
    path = _write(tmp_path, 'xyz')
    np.save(tmp_path / 'path.npy', _z_up_poses()[:, :3, 3])
    (tmp_path / 'path.csv').write_text('x,y,z\n' + path.read_text().replace(' ', ','))
    for f in (path, tmp_path / 'path.npy', tmp_path / 'path.csv'):
        assert detect_format(f) == 'xyz'
        np.testing.assert_array_equal(load_positions(f), _z_up_poses()[:, :3, 3])
        with pytest.raises(DataFormatError, match='positions only'):
            load_pose_source(f)


@pytest.mark.parametrize('text, match', [('1 2 3 4 5\n', 'cannot tell the format from 5 columns'),
                                         ('\n# a comment\n\n', 'file is empty')])
def test_both_entry_points_refuse_what_neither_can_tell(tmp_path, text, match):
    path = tmp_path / 'odd.txt'
    path.write_text(text)
    for read in (load_positions, load_pose_source, read_positions):
        with pytest.raises(DataFormatError, match=match) as info:
            read(path)
        assert 'odd.txt' in str(info.value)


def test_a_comment_line_does_not_decide_the_format(tmp_path):
    path = _write(tmp_path, 'xyz')
    path.write_text('# x y z of the rear axle, one a metre\n' + path.read_text())
    assert detect_format(path) == 'xyz'
    np.testing.assert_array_equal(load_positions(path), _z_up_poses()[:, :3, 3])


def test_real_files_agree(real_data):
    cam0 = real_data / 'kitti360_cam0_to_world_sample' / 'cam0_to_world_frames1-192.txt'
    source = load_pose_source(cam0)
    assert source.format == detect_format(cam0) == 'kitti360-cam0'
    np.testing.assert_array_equal(load_positions(cam0), source.poses[:, :3, 3])
    odometry = real_data / 'kitti_odometry_gt_poses' / '04.txt'
    np.testing.assert_array_equal(load_positions(odometry, 'kitti-odometry'),
                                  load_pose_source(odometry, 'kitti-odometry').poses[:, :3, 3])


def test_a_z_up_pose_file_of_twelve_columns_is_why_kitti_odometry_is_never_guessed(real_data):
    lidar = real_data / 'ouster_os1_poses' / 'OS-1-128_v3.0.1_1024x10_20230216_142857_poses_kitti.txt'
    for read in (load_positions, load_pose_source):
        with pytest.raises(DataFormatError, match='--format kitti-odometry'):
            read(lidar)
    # read as KITTI odometry, its 19 m of height would become a 534 m tall wall
    wrong = load_positions(lidar, 'kitti-odometry')
    assert np.ptp(wrong[:, 2]) > 500 and np.ptp(read_kitti_odometry(lidar).positions[:, 2]) < 20
