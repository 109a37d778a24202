"""KITTI odometry ground-truth pose files and their conversion to a z-up world.

A KITTI odometry pose file holds one row-major 3x4 ``T_world_cam0`` a line (12 floats), one a frame at 10 Hz,
in the left camera frame: x right, y down, z forward. The world is the first camera pose, so the road is the x-z
plane and height is -y. gdm_ros works in a z-up world with the pose frame x forward, y left, z up (the
KITTI-360 pose-frame convention); :func:`kitti_odometry_to_z_up` converts.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gdm_ros.datasets.kitti360 import PoseTable
from gdm_ros.datasets.tables import parse_floats, read_lines, to_rigid
from gdm_ros.errors import DataFormatError

#: Height of KITTI's left camera above the road [m] (KITTI sensor setup: cameras at 1.65 m).
KITTI_CAMERA_HEIGHT = 1.65

#: Rotation from camera axes (x right, y down, z forward) to z-up axes (x forward, y left, z up).
CAM_TO_Z_UP = np.array([[0.0, 0.0, 1.0, 0.0],
                        [-1.0, 0.0, 0.0, 0.0],
                        [0.0, -1.0, 0.0, 0.0],
                        [0.0, 0.0, 0.0, 1.0]])


def read_kitti_odometry(path: str | Path) -> PoseTable:
    """A KITTI odometry pose file -> :class:`PoseTable` with frames 0..N-1 (``T_world_cam0``).

    Raises:
        DataFormatError: naming the file and line: not 12 numbers, non-finite values, a non-rigid rotation;
            or a missing/empty file.
    """
    path = Path(path)
    poses = [to_rigid(path, n, parse_floats(path, n, line.split(), 12)) for n, line in read_lines(path)]
    if not poses:
        raise DataFormatError(path, 'no poses in file')
    return PoseTable(np.arange(len(poses), dtype=np.int64), np.stack(poses))


def kitti_odometry_to_z_up(table: PoseTable) -> PoseTable:
    """Re-express camera-convention poses in a z-up world with an x-forward, y-left, z-up pose frame.

    ``T' = A @ T @ A^T`` with ``A`` = :data:`CAM_TO_Z_UP`: the world axes and the pose axes both turn from the
    camera convention to the z-up one, so ``positions[:, 2]`` is height and each pose's x axis points along
    the direction of travel.
    """
    return table.transformed(left=CAM_TO_Z_UP, right=CAM_TO_Z_UP.T)


def read_kitti_times(path: str | Path) -> np.ndarray:
    """A KITTI ``times.txt`` (one time in seconds a line, from the first frame) -> (N,) int64 stamps [ns].

    Raises:
        DataFormatError: naming the file and line: not one number, non-finite, not later than the line before;
            or a missing/empty file.
    """
    path = Path(path)
    lines = read_lines(path)
    if not lines:
        raise DataFormatError(path, 'no times in file')
    seconds = np.array([parse_floats(path, n, line.split(), 1)[0] for n, line in lines])
    stamps = np.round(seconds * 1e9).astype(np.int64)
    back = np.flatnonzero(np.diff(stamps) <= 0)
    if len(back):
        raise DataFormatError(path, f'time {seconds[back[0] + 1]} s is not later than the one before',
                              lines[back[0] + 1][0])
    return stamps


def pose_quaternions(table: PoseTable) -> np.ndarray:
    """(N, 4) unit quaternions x y z w (the ROS order) of the table's rotations."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(table.poses[:, :3, :3]).as_quat()
