"""KITTI-360 reader (and writer, used by the synthetic world generator).

Layout under a root folder (drives are named ``2013_05_28_drive_%04d_sync``)::

    data_poses/<drive>/poses.txt            frame + 12 floats: row-major 3x4 T_world_pose (IMU/GPS frame, z up);
                                            frames are missing where the car stood still
    data_poses/<drive>/cam0_to_world.txt    frame + 16 floats: row-major 4x4 T_world_cam0
    calibration/calib_cam_to_pose.txt       ``image_00: `` + 12 floats (T_pose_cam0), one line per camera
    calibration/calib_cam_to_velo.txt       12 floats (T_velo_cam0)
    data_3d_raw/<drive>/velodyne_points/data/%010d.bin   float32 x y z intensity, velodyne frame
    data_3d_raw/<drive>/velodyne_points/timestamps.txt   one ``YYYY-MM-DD hh:mm:ss.nnnnnnnnn`` a scan index
    gdm_world.yaml                          (synthetic worlds only) generator recipe and ``ground_offset``

A scan goes to the world by ``T_world_velo = T_world_pose[frame] @ T_cam0_to_pose @ inv(T_cam0_to_velo)``.
World coordinates are float64 throughout.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from gdm_ros.datasets.tables import format_matrix, parse_floats, read_lines, to_rigid
from gdm_ros.errors import DataFormatError

#: Height of the Velodyne above the road assumed for real KITTI-360 when no ``gdm_world.yaml`` says otherwise
#: (the KITTI sensor setup mounts the HDL-64E at 1.73 m).
VELODYNE_HEIGHT = 1.73
WORLD_FILE = 'gdm_world.yaml'


def drive_name(drive: int | str) -> str:
    """``2013_05_28_drive_%04d_sync`` for an integer, the string itself otherwise."""
    if isinstance(drive, (int, np.integer)):
        return f'2013_05_28_drive_{int(drive):04d}_sync'
    return str(drive)


@dataclass(frozen=True)
class PoseTable:
    """Poses indexed by frame number.

    Attributes:
        frames: (N,) int64 frame indices, strictly increasing (gaps allowed).
        poses: (N, 4, 4) float64 rigid transforms (pose frame to world).
    """

    frames: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        frames = np.asarray(self.frames, dtype=np.int64).reshape(-1)
        poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(frames) != len(poses):
            raise ValueError(f'{len(frames)} frames but {len(poses)} poses')
        object.__setattr__(self, 'frames', frames)
        object.__setattr__(self, 'poses', poses)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) float64 world positions of the pose frames."""
        return self.poses[:, :3, 3]

    def index_of(self, frame: int) -> int:
        """Row of ``frame`` in the table.

        Raises:
            KeyError: the frame has no pose.
        """
        i = int(np.searchsorted(self.frames, frame))
        if i >= len(self.frames) or self.frames[i] != frame:
            raise KeyError(frame)
        return i

    def pose(self, frame: int) -> np.ndarray:
        """The 4x4 pose of ``frame`` (KeyError when missing)."""
        return self.poses[self.index_of(frame)]

    def transformed(self, left: np.ndarray | None = None, right: np.ndarray | None = None) -> 'PoseTable':
        """``left @ T @ right`` for every pose (either may be None), e.g. to change the pose frame."""
        poses = self.poses
        if left is not None:
            poses = np.asarray(left, dtype=np.float64) @ poses
        if right is not None:
            poses = poses @ np.asarray(right, dtype=np.float64)
        return PoseTable(self.frames.copy(), poses)


def _read_indexed(path: str | Path, values: int) -> PoseTable:
    path = Path(path)
    frames, poses = [], []
    last = None
    for line_no, line in read_lines(path):
        tokens = line.split()
        if len(tokens) != values + 1:
            raise DataFormatError(path, f'expected a frame index and {values} numbers ({values + 1} columns), '
                                        f'got {len(tokens)} columns', line_no)
        try:
            frame = int(tokens[0])
        except ValueError as exc:
            raise DataFormatError(path, f'frame index {tokens[0]!r} is not an integer', line_no) from exc
        if frame < 0:
            raise DataFormatError(path, f'frame index {frame} is negative', line_no)
        if last is not None and frame <= last:
            raise DataFormatError(path, f'frame index {frame} does not increase (previous {last})', line_no)
        last = frame
        poses.append(to_rigid(path, line_no, parse_floats(path, line_no, tokens[1:], values)))
        frames.append(frame)
    if not frames:
        raise DataFormatError(path, 'no poses in file')
    return PoseTable(np.array(frames, dtype=np.int64), np.stack(poses))


def read_poses_txt(path: str | Path) -> PoseTable:
    """KITTI-360 ``poses.txt``: frame index + 12 floats (row-major 3x4 ``T_world_pose``) a line.

    Raises:
        DataFormatError: naming the file and line: wrong column count, non-integer or non-increasing frame,
            non-finite number, non-rigid rotation; or a missing/empty file.
    """
    return _read_indexed(path, 12)


def read_cam0_to_world(path: str | Path) -> PoseTable:
    """KITTI-360 ``cam0_to_world.txt``: frame index + 16 floats (row-major 4x4 ``T_world_cam0``) a line.

    Raises:
        DataFormatError: as :func:`read_poses_txt`, plus a last row that is not ``0 0 0 1``.
    """
    return _read_indexed(path, 16)


def write_poses_txt(path: str | Path, table: PoseTable) -> None:
    """Write ``poses.txt`` (inverse of :func:`read_poses_txt`, full float64 precision)."""
    lines = [f'{int(f)} {format_matrix(T, 3)}' for f, T in zip(table.frames, table.poses)]
    Path(path).write_text('\n'.join(lines) + '\n')


def write_cam0_to_world(path: str | Path, table: PoseTable) -> None:
    """Write ``cam0_to_world.txt`` (inverse of :func:`read_cam0_to_world`)."""
    lines = [f'{int(f)} {format_matrix(T, 4)}' for f, T in zip(table.frames, table.poses)]
    Path(path).write_text('\n'.join(lines) + '\n')


def read_calib_cam_to_pose(path: str | Path) -> dict[str, np.ndarray]:
    """``calib_cam_to_pose.txt``: ``image_0k:`` + 12 floats a line -> {camera name: 4x4 T_pose_cam}.

    Raises:
        DataFormatError: a line without a ``name:`` label, wrong count, non-finite or non-rigid values.
    """
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    for line_no, line in read_lines(path):
        name, sep, rest = line.partition(':')
        if not sep or not name.strip() or ' ' in name.strip():
            raise DataFormatError(path, 'expected "image_0k: " followed by 12 numbers', line_no)
        out[name.strip()] = to_rigid(path, line_no, parse_floats(path, line_no, rest.split(), 12))
    if 'image_00' not in out:
        raise DataFormatError(path, 'no image_00 entry')
    return out


def read_calib_cam_to_velo(path: str | Path) -> np.ndarray:
    """``calib_cam_to_velo.txt``: one line of 12 floats -> 4x4 ``T_velo_cam0``.

    Raises:
        DataFormatError: not exactly one line of 12 finite numbers forming a rigid transform.
    """
    path = Path(path)
    lines = read_lines(path)
    if len(lines) != 1:
        raise DataFormatError(path, f'expected one line of 12 numbers, got {len(lines)} lines')
    line_no, line = lines[0]
    return to_rigid(path, line_no, parse_floats(path, line_no, line.split(), 12))


def write_calibration(folder: str | Path, T_pose_cam0: np.ndarray, T_velo_cam0: np.ndarray) -> None:
    """Write ``calib_cam_to_pose.txt`` (image_00 only) and ``calib_cam_to_velo.txt`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'calib_cam_to_pose.txt').write_text(f'image_00: {format_matrix(T_pose_cam0, 3)}\n')
    (folder / 'calib_cam_to_velo.txt').write_text(f'{format_matrix(T_velo_cam0, 3)}\n')


def read_velodyne_bin(path: str | Path) -> np.ndarray:
    """A Velodyne scan: float32 x y z intensity records -> (K, 4) float32.

    Raises:
        DataFormatError: missing file, or a size that is not a multiple of 16 bytes.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError as exc:
        raise DataFormatError(path, 'scan file not found') from exc
    if len(raw) % 16:
        raise DataFormatError(path, f'size {len(raw)} bytes is not a multiple of 16 (float32 x y z intensity)')
    return np.frombuffer(raw, dtype='<f4').reshape(-1, 4).copy()


def write_velodyne_bin(path: str | Path, scan: np.ndarray) -> None:
    """Write a (K, 4) scan as little-endian float32 records."""
    np.ascontiguousarray(scan, dtype='<f4').reshape(-1, 4).tofile(str(path))


def read_timestamps(path: str | Path) -> np.ndarray:
    """``timestamps.txt`` (``YYYY-MM-DD hh:mm:ss.fffffffff`` a line) -> (N,) float64 seconds since the epoch.

    The clock time is taken as written (KITTI records local time without a zone); differences are exact to
    the nanosecond before the float64 conversion.

    Raises:
        DataFormatError: a line that is not such a time stamp.
    """
    path = Path(path)
    ns = []
    for line_no, line in read_lines(path):
        text = line.strip().replace(' ', 'T', 1)
        try:
            ns.append(np.datetime64(text, 'ns').astype(np.int64))
        except ValueError as exc:
            raise DataFormatError(path, f'not a time stamp: {line.strip()!r}', line_no) from exc
    return np.asarray(ns, dtype=np.int64) / 1e9


def write_timestamps(path: str | Path, seconds: np.ndarray, start: str = '2013-05-28T08:00:00') -> None:
    """Write ``timestamps.txt`` for scans at ``seconds`` after ``start``."""
    base = np.datetime64(start, 'ns')
    stamps = base + np.round(np.asarray(seconds) * 1e9).astype('timedelta64[ns]')
    Path(path).write_text('\n'.join(str(s).replace('T', ' ') for s in stamps) + '\n')


class Kitti360Drive:
    """One drive of a KITTI-360 (real or synthetic) root.

    Attributes:
        root: the dataset root.
        name: the drive folder name.
        poses: :class:`PoseTable` of ``T_world_pose`` (IMU/GPS pose frame).
        T_pose_cam0: 4x4 camera-0-to-pose calibration.
        T_velo_cam0: 4x4 camera-0-to-velodyne calibration.
        T_pose_velo: 4x4 velodyne-to-pose transform, ``T_pose_cam0 @ inv(T_velo_cam0)``.
        timestamps: (N,) float64 seconds of each pose frame (from the scan time stamps), or None when the drive
            has no ``timestamps.txt``.
        ground_offset: height of the pose frame above the road [m]. Synthetic worlds record it in
            ``gdm_world.yaml``; for real KITTI-360 it is :data:`VELODYNE_HEIGHT` plus the height of the pose
            frame above the Velodyne from the calibration.
        world: the parsed ``gdm_world.yaml`` (empty for real data).
    """

    def __init__(self, root: str | Path, drive: int | str):
        """Open a drive; poses and calibration are read at once, scans on demand.

        Raises:
            DataFormatError: a required file is missing or malformed.
        """
        self.root = Path(root)
        self.name = drive_name(drive)
        self.poses = read_poses_txt(self.root / 'data_poses' / self.name / 'poses.txt')
        calib = self.root / 'calibration'
        self.T_pose_cam0 = read_calib_cam_to_pose(calib / 'calib_cam_to_pose.txt')['image_00']
        self.T_velo_cam0 = read_calib_cam_to_velo(calib / 'calib_cam_to_velo.txt')
        self.T_pose_velo = self.T_pose_cam0 @ np.linalg.inv(self.T_velo_cam0)
        self.scan_dir = self.root / 'data_3d_raw' / self.name / 'velodyne_points' / 'data'
        self.world = self._read_world()
        if 'ground_offset' in self.world:
            self.ground_offset = float(self.world['ground_offset'])
        else:
            self.ground_offset = VELODYNE_HEIGHT - float(self.T_pose_velo[2, 3])
        self.timestamps = self._read_timestamps()
        self._scan_frames: np.ndarray | None = None

    def _read_world(self) -> dict:
        path = self.root / WORLD_FILE
        if not path.is_file():
            return {}
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise DataFormatError(path, f'not valid YAML: {exc}') from exc
        if not isinstance(data, dict):
            raise DataFormatError(path, 'expected a mapping')
        offset = data.get('ground_offset')
        if offset is not None and (not isinstance(offset, (int, float)) or not np.isfinite(offset)):
            raise DataFormatError(path, f'ground_offset must be a finite number, got {offset!r}')
        return data

    def _read_timestamps(self) -> np.ndarray | None:
        path = self.scan_dir.parent / 'timestamps.txt'
        if not path.is_file():
            return None
        stamps = read_timestamps(path)
        if len(stamps) <= int(self.poses.frames[-1]):
            raise DataFormatError(path, f'{len(stamps)} time stamps, but poses go up to frame '
                                        f'{int(self.poses.frames[-1])}')
        return stamps[self.poses.frames]

    def scan_path(self, frame: int) -> Path:
        """File of the scan of ``frame``."""
        return self.scan_dir / f'{int(frame):010d}.bin'

    @property
    def frames_with_scans(self) -> np.ndarray:
        """(F,) int64 frames that have both a pose and a scan file, increasing."""
        if self._scan_frames is None:
            try:
                names = os.listdir(self.scan_dir)
            except FileNotFoundError:
                names = []
            have = np.array(sorted(int(n[:-4]) for n in names if n.endswith('.bin') and n[:-4].isdigit()),
                            dtype=np.int64)
            self._scan_frames = have[np.isin(have, self.poses.frames)]
        return self._scan_frames

    @property
    def has_pushbroom(self) -> bool:
        """Whether the drive has pushbroom line scans (a gdm_ros synthetic-world extension)."""
        return (self.scan_dir.parent.parent / 'pushbroom_points' / 'data').is_dir()

    def pushbroom(self, frame: int) -> np.ndarray:
        """(K, 4) float32 pushbroom returns swept after ``frame``, in that frame's Velodyne frame; (0, 4) when
        the drive or the frame has none.

        Raises:
            DataFormatError: malformed file.
        """
        path = self.scan_dir.parent.parent / 'pushbroom_points' / 'data' / f'{int(frame):010d}.bin'
        if not path.is_file():
            return np.zeros((0, 4), np.float32)
        return read_velodyne_bin(path)

    def labels(self, frame: int, pushbroom: bool = False) -> np.ndarray | None:
        """Per-point uint8 labels of a synthetic scan (or of its pushbroom returns), None when absent.

        Raises:
            DataFormatError: the label file does not match the scan's point count.
        """
        folder = (self.scan_dir.parent.parent / 'pushbroom_points') if pushbroom else self.scan_dir.parent
        path = folder / 'labels' / f'{int(frame):010d}.bin'
        if not path.is_file():
            return None
        labels = np.fromfile(str(path), dtype=np.uint8)
        count = len(self.pushbroom(frame)) if pushbroom else self.scan_path(frame).stat().st_size // 16
        if len(labels) != count:
            raise DataFormatError(path, f'{len(labels)} labels for {count} points')
        return labels

    def velo_to_world(self, frame: int) -> np.ndarray:
        """``T_world_velo`` of ``frame``.

        Raises:
            DataFormatError: the frame has no pose (KITTI-360 drops frames where the car stood still).
        """
        try:
            T_world_pose = self.poses.pose(frame)
        except KeyError as exc:
            raise DataFormatError(self.root / 'data_poses' / self.name / 'poses.txt',
                                  f'frame {int(frame)} has no pose') from exc
        return T_world_pose @ self.T_pose_velo

    def scan(self, frame: int) -> np.ndarray:
        """(K, 4) float32 x y z intensity of ``frame`` in the Velodyne frame.

        Raises:
            DataFormatError: missing or malformed scan file.
        """
        return read_velodyne_bin(self.scan_path(frame))

    def scan_world(self, frame: int) -> np.ndarray:
        """(K, 3) float64 world points of ``frame``'s scan."""
        T = self.velo_to_world(frame)
        xyz = self.scan(frame)[:, :3].astype(np.float64)
        return xyz @ T[:3, :3].T + T[:3, 3]
