"""The pose inputs of every entry point: KITTI-360 roots and pose files, read into z-up poses or positions.

Formats: ``kitti360`` (a KITTI-360 root folder, with a drive), ``kitti360-poses`` (a lone ``poses.txt``: frame +
12 numbers, ``T_world_imu``), ``kitti360-cam0`` (a lone ``cam0_to_world.txt``: frame + 16 numbers, camera axes
turned to x forward, y left, z up), ``kitti-odometry`` (a KITTI odometry ground-truth file: 12 numbers a line,
``T_world_cam0`` in camera axes, world and pose frame turned z-up) and ``xyz`` (N x 3 z-up positions: ``.npy``,
``.csv`` or text, no orientations). :func:`detect_format` tells them apart by suffix and the column count of the
first line, but for KITTI odometry, which must be named: 12 numbers a line is also how a z-up ``T_world_sensor``
file looks (the lidar odometry of ../shared/data/real/ouster_os1_poses is one), and reading that as KITTI odometry
turns the whole path on its side (its 19 m of height become 534 m) without any error.

``gdm_imagine`` reads positions (:func:`read_positions`); ``kitti360_to_bag`` reads stamped ``T_world_base``
poses with the height of the pose frame above the road, when the input tells it (:func:`load_pose_source`).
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

#: the formats with poses (``kitti360_to_bag --format``)
FORMATS = ('auto', 'kitti360', 'kitti360-poses', 'kitti360-cam0', 'kitti-odometry')
#: the format of a pose or position file by the number of numbers on its first line (12 is never guessed)
COLUMNS = {13: 'kitti360-poses', 17: 'kitti360-cam0', 3: 'xyz'}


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


def detect_format(path: str | Path) -> str:
    """The format of ``path``: a folder is a KITTI-360 root, a ``.npy`` or ``.csv`` file holds positions, another
    file is told by the number of columns of its first line that is neither blank nor a ``#`` comment
    (:data:`COLUMNS`).

    Raises:
        DataFormatError: no such file or folder, an unreadable or empty file, an unknown column count, or 12
            columns (pass ``--format kitti-odometry`` for a KITTI odometry file; see the module docstring).
    """
    path = Path(path)
    if path.is_dir():
        return 'kitti360'
    if not path.is_file():
        raise DataFormatError(path, 'no such file or folder')
    if path.suffix.lower() in ('.npy', '.csv'):
        return 'xyz'
    try:
        with open(path, encoding='utf-8', errors='replace') as fh:
            for line in fh:
                if line.strip() and not line.lstrip().startswith('#'):
                    n = len(line.split())
                    if n in COLUMNS:
                        return COLUMNS[n]
                    if n == 12:
                        raise DataFormatError(path, '12 numbers a line: a KITTI odometry file (T_world_cam0, camera '
                                                    'axes, y down) and a z-up T_world_sensor file look alike, and '
                                                    'reading one as the other turns the path on its side; if it '
                                                    'is KITTI odometry, pass --format kitti-odometry')
                    raise DataFormatError(path, f'cannot tell the format from {n} columns (13: KITTI-360 poses.txt, '
                                                f'17: cam0_to_world.txt, 3: x y z; a KITTI odometry file: pass '
                                                f'--format kitti-odometry)')
    except OSError as exc:
        raise DataFormatError(path, f'cannot read: {exc.strerror}') from exc
    raise DataFormatError(path, 'file is empty')


def read_pose_table(path: str | Path, fmt: str) -> PoseTable:
    """The poses of a pose file of format ``fmt`` (``kitti360-poses``, ``kitti360-cam0`` or ``kitti-odometry``),
    in a z-up world with the pose frame x forward, y left, z up.

    Raises:
        DataFormatError: naming the file (and line): missing, malformed, or not of that format; or ``fmt`` is
            not a pose file format.
    """
    if fmt == 'kitti360-poses':
        return read_poses_txt(path)
    if fmt == 'kitti360-cam0':
        return read_cam0_to_world(path).transformed(right=CAM_TO_Z_UP.T)
    if fmt == 'kitti-odometry':
        return kitti_odometry_to_z_up(read_kitti_odometry(path))
    raise DataFormatError(Path(path), f'{fmt!r} is not a pose file format (kitti360-poses, kitti360-cam0, '
                                      'kitti-odometry)')


def read_positions(path: str | Path, fmt: str = 'auto') -> np.ndarray:
    """(N, 3) float64 z-up world positions of the pose frame from a pose or position file (``auto``: detected).

    Raises:
        DataFormatError: naming the file: missing, a folder, unreadable or malformed; or ``fmt`` is not a file
            format.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, 'no such file')
    fmt = detect_format(path) if fmt == 'auto' else fmt
    return read_xyz(path) if fmt == 'xyz' else read_pose_table(path, fmt).positions


def read_xyz(path: str | Path) -> np.ndarray:
    """(N, 3) float64 points of an ``.npy`` array or a text file of three numbers a line (``.csv``, or a ``,`` in
    the file's start: comma-separated; ``#`` lines skipped, one header line such as ``x,y,z`` allowed).

    Raises:
        DataFormatError: naming the file (and line): unreadable, not N x 3, or not a number.
    """
    path = Path(path)
    if path.suffix.lower() == '.npy':
        try:
            arr = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise DataFormatError(path, f'not a readable .npy array ({exc})') from exc
        if arr.ndim != 2 or arr.shape[1] != 3 or not np.issubdtype(arr.dtype, np.number):
            raise DataFormatError(path, f'expected an N x 3 numeric array, got shape {arr.shape} {arr.dtype}')
        return arr.astype(np.float64)
    try:
        text = path.read_text(encoding='utf-8', errors='replace')
    except OSError as exc:
        raise DataFormatError(path, f'cannot read: {exc.strerror}') from exc
    sep = ',' if path.suffix.lower() == '.csv' or ',' in text.split('\n', 2)[-1][:200] else None
    return _numbers(path, text, columns=3, sep=sep)


def _numbers(path: Path, text: str, columns: int | None = None, sep: str | None = None) -> np.ndarray:
    """Rows of numbers of a text file (blank and '#' lines skipped, one non-numeric header line allowed)."""
    rows: list[list[float]] = []
    for no, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith('#'):
            continue
        tokens = [t for t in (line.split(sep) if sep else line.split()) if t.strip()]
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            if not rows and no <= 2:
                continue  # a header line such as "x,y,z"
            raise DataFormatError(path, f'not a number in {line[:60]!r}', line=no) from None
        if columns is not None and len(values) != columns:
            raise DataFormatError(path, f'expected {columns} numbers, got {len(values)}', line=no)
        rows.append(values)
    if not rows:
        raise DataFormatError(path, 'no numbers in file')
    return np.array(rows, dtype=np.float64)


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
        DataFormatError: unreadable input, a file that does not match ``fmt``, or positions without poses.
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
    if resolved == 'xyz':
        raise DataFormatError(path, 'x y z positions only: a bag needs poses (a KITTI-360 root folder, poses.txt, '
                                    'cam0_to_world.txt or a KITTI odometry file)')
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
    table = read_pose_table(path, fmt)
    if fmt == 'kitti-odometry':
        return table, KITTI_CAMERA_HEIGHT, 'KITTI camera height (1.65 m)'
    if calib is None:
        return table, None, 'unknown (no KITTI-360 calibration next to the file; pass --ground-offset)'
    if fmt == 'kitti360-poses':
        return table, calib[0], 'KITTI-360 calibration'
    return table, calib[1], 'KITTI-360 calibration (camera 0)'
