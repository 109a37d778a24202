"""The inputs of ``kitti360_to_bag``: KITTI-360 roots and pose files, read into stamped ``T_world_base`` poses.

Formats (``--format``): ``kitti360`` (a root with ``--drive``), ``kitti360-poses`` (a lone ``poses.txt``),
``kitti360-cam0`` (a lone ``cam0_to_world.txt``, camera axes turned to x forward, y left, z up) and
``kitti-odometry`` (12 numbers a line, turned z-up); ``auto`` tells the first three apart (see
:func:`detect_format`). Besides the poses, an input says how high its pose frame is above the road, when it can.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gdm_ros.datasets.kitti360 import (
    VELODYNE_HEIGHT,
    Kitti360Drive,
    PoseTable,
    read_cam0_to_world,
    read_calib_cam_to_pose,
    read_calib_cam_to_velo,
    read_poses_txt,
)
from gdm_ros.datasets.kitti_odometry import (
    CAM_TO_Z_UP,
    KITTI_CAMERA_HEIGHT,
    kitti_odometry_to_z_up,
    read_kitti_odometry,
)
from gdm_ros.errors import BagError, DataFormatError

FORMATS = ('auto', 'kitti360', 'kitti360-poses', 'kitti360-cam0', 'kitti-odometry')


@dataclass(frozen=True)
class PoseSource:
    """Poses ready to write: ``T_world_base`` (x forward, y left, z up) per frame, with stamps.

    Attributes:
        frames: (N,) int64 frame numbers.
        poses: (N, 4, 4) float64 ``T_world_base``.
        stamps_ns: (N,) int64 strictly increasing stamps.
        ground_offset: height of the pose frame above the road [m], or None when unknown.
        ground_offset_source: where ``ground_offset`` comes from, in words.
        description: what was read, in words (stored in the bag's metadata).
        drive: the KITTI-360 drive (for ``--scans``), or None for a lone pose file.
        format: the resolved input format.
    """

    frames: np.ndarray
    poses: np.ndarray
    stamps_ns: np.ndarray
    ground_offset: float | None
    ground_offset_source: str
    description: str
    drive: Kitti360Drive | None
    format: str


def detect_format(path: Path) -> str:
    """The input format of ``path`` (a folder is a KITTI-360 root; a file is told by its column count).

    Raises:
        DataFormatError: the file cannot be told apart (12 numbers a line: name ``--format kitti-odometry``).
    """
    if path.is_dir():
        return 'kitti360'
    if not path.is_file():
        raise DataFormatError(path, 'no such file or folder')
    columns = None
    with path.open('r', errors='replace') as f:
        for line in f:
            if line.strip():
                columns = len(line.split())
                break
    if columns == 13:
        return 'kitti360-poses'
    if columns == 17:
        return 'kitti360-cam0'
    if columns == 12:
        raise DataFormatError(path, '12 numbers a line: if this is a KITTI odometry pose file (T_world_cam0, '
                                    'camera axes), pass --format kitti-odometry')
    raise DataFormatError(path, f'cannot tell the pose format from {columns} columns a line; expected a '
                                'KITTI-360 root folder, poses.txt (13 columns), cam0_to_world.txt (17) or, with '
                                '--format kitti-odometry, a KITTI odometry file (12)')


def fallback_stamps(frames: np.ndarray, hz: float, start: float) -> np.ndarray:
    """Stamps of frames recorded at ``hz`` with frame 0 at ``start`` seconds (gaps in ``frames`` kept)."""
    return np.round((start + np.asarray(frames, dtype=np.float64) / hz) * 1e9).astype(np.int64)


def _check_stamps(stamps_ns: np.ndarray, where: Path) -> np.ndarray:
    if np.any(stamps_ns < 0):
        raise DataFormatError(where, 'negative time stamps')
    if np.any(np.diff(stamps_ns) <= 0):
        i = int(np.argmax(np.diff(stamps_ns) <= 0))
        raise DataFormatError(where, f'time stamps do not increase at pose {i + 1}')
    return stamps_ns


def _calibrated_offsets(calib: Path) -> tuple[float, float] | None:
    """(pose frame, cam0) heights above the road from a KITTI-360 ``calibration`` folder, or None if absent."""
    pose_file, velo_file = calib / 'calib_cam_to_pose.txt', calib / 'calib_cam_to_velo.txt'
    if not (pose_file.is_file() and velo_file.is_file()):
        return None
    T_pose_cam0 = read_calib_cam_to_pose(pose_file)['image_00']
    T_velo_cam0 = read_calib_cam_to_velo(velo_file)
    T_pose_velo = T_pose_cam0 @ np.linalg.inv(T_velo_cam0)
    # Same convention as Kitti360Drive: the Velodyne sits VELODYNE_HEIGHT above the road.
    return VELODYNE_HEIGHT - float(T_pose_velo[2, 3]), VELODYNE_HEIGHT + float(T_velo_cam0[2, 3])


def load_pose_source(path: str | Path, fmt: str = 'auto', drive: str | None = None,
                     ground_offset: float | None = None, pose_hz: float = 10.0,
                     start_time: float = 1.0) -> PoseSource:
    """Read poses (and the drive for scans) from any supported input.

    Args:
        path: a KITTI-360 root, or a pose file.
        fmt: one of :data:`FORMATS`.
        drive: the drive (name or number) for a KITTI-360 root.
        ground_offset: overrides the dataset's pose-frame height above the road.
        pose_hz: frame rate for stamps when the input has no ``timestamps.txt``.
        start_time: stamp of frame 0 in seconds for those stamps (not 0: a zero stamp means "unset" or
            "latest" to many ROS tools).

    Raises:
        DataFormatError: unreadable input, or a file that does not match ``fmt``.
        BagError: bad combination of arguments.
    """
    path = Path(path)
    if fmt not in FORMATS:
        raise BagError(f'unknown --format {fmt!r}; choose one of {", ".join(FORMATS)}')
    if not (math.isfinite(pose_hz) and pose_hz > 0):
        raise BagError(f'--pose-hz must be > 0, got {pose_hz}')
    if ground_offset is not None and not math.isfinite(ground_offset):
        raise BagError(f'--ground-offset must be finite, got {ground_offset}')
    resolved = detect_format(path) if fmt == 'auto' else fmt
    offset: float | None  # a lone pose file outside a KITTI-360 layout has none
    if resolved == 'kitti360':
        if not path.is_dir():
            raise DataFormatError(path, '--format kitti360 needs a KITTI-360 root folder (with data_poses/)')
        if drive is None:
            raise BagError(f'{path} is a KITTI-360 root: pass --drive (e.g. 0 or 2013_05_28_drive_0000_sync)')
        kdrive = Kitti360Drive(path, int(drive) if str(drive).isdigit() else drive)
        table = kdrive.poses
        if kdrive.timestamps is not None:
            stamps = np.round(kdrive.timestamps * 1e9).astype(np.int64)
            stamp_note = 'timestamps.txt'
        else:
            stamps = fallback_stamps(table.frames, pose_hz, start_time)
            stamp_note = f'{pose_hz:g} Hz from frame numbers'
        offset = float(kdrive.ground_offset)
        source = 'gdm_world.yaml' if 'ground_offset' in kdrive.world else 'KITTI-360 calibration'
        where = kdrive.root / 'data_poses' / kdrive.name / 'poses.txt'
        desc = f'KITTI-360 {kdrive.root} drive {kdrive.name}, poses.txt (T_world_imu), stamps: {stamp_note}'
    else:
        if drive is not None:
            raise BagError('--drive is only for a KITTI-360 root folder, not for a single pose file')
        if not path.is_file():
            raise DataFormatError(path, f'--format {resolved} needs a pose file')
        try:
            table, offset, source = _read_pose_file(path, resolved)
        except DataFormatError as exc:
            hint = '' if fmt == 'auto' else f' (is --format {resolved} right for this file?)'
            raise DataFormatError(exc.path, exc.reason + hint, exc.line) from exc
        kdrive = None
        stamps = fallback_stamps(table.frames, pose_hz, start_time)
        where = path
        desc = f'{path} ({resolved}), stamps: {pose_hz:g} Hz from frame numbers'
    _check_stamps(stamps, where)
    if ground_offset is not None:
        offset, source = float(ground_offset), '--ground-offset'
    return PoseSource(frames=table.frames, poses=table.poses, stamps_ns=stamps, ground_offset=offset,
                      ground_offset_source=source, description=desc, drive=kdrive, format=resolved)


def _read_pose_file(path: Path, fmt: str) -> tuple[PoseTable, float | None, str]:
    # A pose file inside a KITTI-360 layout (<root>/data_poses/<drive>/) finds its calibration in <root>.
    full = path.resolve()
    calib = _calibrated_offsets(full.parents[2] / 'calibration') if full.parent.parent.name == 'data_poses' \
        else None
    if fmt == 'kitti360-poses':
        table = read_poses_txt(path)
        if calib is None:
            return table, None, 'unknown (no KITTI-360 calibration next to the file; pass --ground-offset)'
        return table, calib[0], 'KITTI-360 calibration'
    if fmt == 'kitti360-cam0':
        table = read_cam0_to_world(path).transformed(right=CAM_TO_Z_UP.T)
        if calib is None:
            return table, None, 'unknown (no KITTI-360 calibration next to the file; pass --ground-offset)'
        return table, calib[1], 'KITTI-360 calibration (camera 0)'
    if fmt == 'kitti-odometry':
        return (kitti_odometry_to_z_up(read_kitti_odometry(path)), KITTI_CAMERA_HEIGHT,
                'KITTI camera height (1.65 m)')
    raise BagError(f'unknown --format {fmt!r}')  # pragma: no cover - load_pose_source checks first
