"""KITTI odometry pose files: parsing, the z-up conversion, the real sequences, malformed input."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.datasets.kitti_odometry import kitti_odometry_to_z_up, read_kitti_odometry
from gdm_ros.errors import DataFormatError

# SOURCES.md: path lengths of sequences 00-10 [km]
REAL_LENGTHS_KM = {'00': 3.724, '01': 2.453, '02': 5.067, '03': 0.561, '04': 0.394, '05': 2.206, '06': 1.233,
                   '07': 0.695, '08': 3.223, '09': 1.705, '10': 0.920}


def _write(path, poses):
    path.write_text(''.join(' '.join(f'{v:.12e}' for v in T[:3].ravel()) + '\n' for T in poses))


def test_round_trip_and_frames(tmp_path):
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 2, 3] = np.arange(5) * 1.5  # camera drives along its z (forward)
    _write(tmp_path / 'p.txt', poses)
    table = read_kitti_odometry(tmp_path / 'p.txt')
    np.testing.assert_array_equal(table.frames, np.arange(5))
    np.testing.assert_allclose(table.poses, poses, atol=1e-12)


def test_z_up_conversion_forward_left_up(tmp_path):
    # camera frame: x right, y down, z forward. Drive forward 10 m, then 2 m to the right, climbing 1 m.
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[1, :3, 3] = [0.0, 0.0, 10.0]
    poses[2, :3, 3] = [2.0, -1.0, 10.0]
    _write(tmp_path / 'p.txt', poses)
    z = kitti_odometry_to_z_up(read_kitti_odometry(tmp_path / 'p.txt'))
    np.testing.assert_allclose(z.positions, [[0, 0, 0], [10, 0, 0], [10, -2, 1]], atol=1e-12)
    # pose axes: x forward, y left, z up
    np.testing.assert_allclose(z.poses[0, :3, :3], np.eye(3), atol=1e-12)


def test_real_sequences_parse(real_data):
    folder = real_data / 'kitti_odometry_gt_poses'
    for seq, km in REAL_LENGTHS_KM.items():
        table = kitti_odometry_to_z_up(read_kitti_odometry(folder / f'{seq}.txt'))
        length = np.linalg.norm(np.diff(table.positions, axis=0), axis=1).sum() / 1000.0
        assert length == pytest.approx(km, abs=0.002), seq
        # heading follows the motion: the pose x axis points along the displacement (z-up world)
        step = np.diff(table.positions, axis=0)
        moving = np.linalg.norm(step, axis=1) > 0.5
        cos = np.einsum('ij,ij->i', step[moving], table.poses[:-1][moving, :3, 0]) / np.linalg.norm(
            step[moving], axis=1)
        assert np.median(cos) > 0.99, seq
        # a car: height changes slowly compared with distance (03 climbs 43 m in 561 m)
        assert np.ptp(table.positions[:, 2]) < 0.1 * length * 1000.0, seq


@pytest.mark.parametrize('line, reason', [
    ('1 0 0 0 0 1 0 0 0 0 1', 'expected 12 numbers, got 11'),
    ('1 0 0 0 0 1 0 0 0 0 1 0 0', 'expected 12 numbers, got 13'),
    ('1 0 0 0 0 1 0 0 0 0 1 nan', 'non-finite'),
    ('1 0 0 0 0 1 0 0 0 0 3 0', 'not rigid'),
    ('1 0 0 0 0 1 0 0 0 0 1 O', 'not a number'),
])
def test_malformed_lines(tmp_path, line, reason):
    path = tmp_path / '00.txt'
    path.write_text('1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n' + line + '\n')
    with pytest.raises(DataFormatError, match=reason) as info:
        read_kitti_odometry(path)
    assert info.value.line == 3 and info.value.path == path


def test_missing_file(tmp_path):
    with pytest.raises(DataFormatError, match='file not found'):
        read_kitti_odometry(tmp_path / '99.txt')
