"""``kitti360_to_bag``: KITTI-360 (or KITTI odometry) poses, and optionally sparse scan points, to a rosbag2 bag.

Inputs (``--format``, default ``auto``):

- ``kitti360``: a KITTI-360 root (real or synthetic) with ``--drive``; poses from ``data_poses/<drive>/poses.txt``
  (``T_world_imu``, pose frame x forward, y left, z up), stamps from the scans' ``timestamps.txt``; ``--scans``
  also writes sparse returns sampled from the drive's Velodyne scans.
- ``kitti360-poses``: a lone ``poses.txt``.
- ``kitti360-cam0``: a lone ``cam0_to_world.txt``; the camera axes (x right, y down, z forward) are turned to
  x forward, y left, z up, so ``base_link`` follows the ROS convention; the world is KITTI-360's z-up world.
- ``kitti-odometry``: a KITTI odometry pose file (12 numbers a line, camera convention); world and pose axes are
  turned z-up with :func:`gdm_ros.datasets.kitti_odometry.kitti_odometry_to_z_up`. Never guessed: 12 numbers a
  line is also how other ``T_world_sensor`` files look, so this format must be named.

Topics (frame ids ``--frame-id``/``--child-frame-id``, default ``map``/``base_link``):

- ``/path`` nav_msgs/Path at ``--rate`` Hz: every pose up to that time (full history) or the last ``--window`` m.
- ``/odom`` nav_msgs/Odometry, one per pose, with the twist from finite differences (in ``base_link``).
- ``/sparse_points`` sensor_msgs/PointCloud2 (``--scans``), x y z float32 in the map frame: K points
  (``--sparse-per-block``, default 50) per 150 m block of path, drawn uniformly (seeded) from the block's scan
  returns between ``--min-range`` and ``--max-range`` of the sensor and within ``--max-lateral`` of the block's
  path, as the paper's sparse mode samples the ground-truth map; each point is published at the time of the scan
  it came from.

All topics are recorded with a reliable, volatile, keep-last-10 QoS (a best-effort ``sensor data`` subscriber
matches it too). The pose frame's height above the road is stored in metadata.yaml ``custom_data`` as
``gdm_ros.ground_offset`` (with ``gdm_ros.ground_offset_source``); see :func:`describe_ground_offset`.
"""
from __future__ import annotations

import argparse
import heapq
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from gdm_ros.cli.common import console_main
from gdm_ros.datasets.kitti360 import (
    VELODYNE_HEIGHT,
    Kitti360Drive,
    PoseTable,
    read_cam0_to_world,
    read_calib_cam_to_pose,
    read_calib_cam_to_velo,
    read_poses_txt,
)
from gdm_ros.datasets.kitti_odometry import CAM_TO_Z_UP, kitti_odometry_to_z_up, read_kitti_odometry
from gdm_ros.errors import BagError, DataFormatError
from gdm_ros.paths import arc_length
from gdm_ros.ros import bagio

FORMATS = ('auto', 'kitti360', 'kitti360-poses', 'kitti360-cam0', 'kitti-odometry')
PATH_TOPIC = '/path'
ODOM_TOPIC = '/odom'
SPARSE_TOPIC = '/sparse_points'

#: Height of KITTI's left camera above the road (KITTI sensor setup: cameras at 1.65 m).
KITTI_CAMERA_HEIGHT = 1.65
#: Estimated size of one PoseStamped inside a Path (CDR), for the bag size warning.
_POSE_BYTES = 72
_WARN_BYTES = 2 * 1024 ** 3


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


@dataclass(frozen=True)
class ConvertOptions:
    """Everything the converter does besides reading the input (see ``kitti360_to_bag --help``)."""

    rate: float = 10.0
    window: float | None = None
    scans: bool = False
    sparse_per_block: int = 50
    block_length: float = 150.0
    min_range: float = 3.0
    max_range: float = 80.0
    max_lateral: float = 40.0
    seed: int = 0
    frame_id: str = 'map'
    child_frame_id: str = 'base_link'
    storage: str = 'mcap'
    compression: str = 'none'
    progress: bool = False

    def check(self) -> None:
        """Validate the options.

        Raises:
            BagError: a value out of range, or a frame id that is not a plain frame name.
        """
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise BagError(f'--rate must be > 0 Hz, got {self.rate}')
        if self.window is not None and not (math.isfinite(self.window) and self.window > 0):
            raise BagError(f'--window must be > 0 m, got {self.window}')
        if self.sparse_per_block < 1:
            raise BagError(f'--sparse-per-block must be >= 1, got {self.sparse_per_block}')
        if not self.block_length > 0:
            raise BagError(f'--block-length must be > 0 m, got {self.block_length}')
        if not 0 <= self.min_range < self.max_range:
            raise BagError(f'need 0 <= --min-range < --max-range, got {self.min_range}, {self.max_range}')
        if not self.max_lateral > 0:
            raise BagError(f'--max-lateral must be > 0 m, got {self.max_lateral}')
        for name, value in (('--frame-id', self.frame_id), ('--child-frame-id', self.child_frame_id)):
            if not value or value.startswith('/') or ' ' in value:
                raise BagError(f'{name} must be a non-empty frame name without "/" prefix or spaces, got {value!r}')


# ----------------------------------------------------------------------------------------------------------
# Input
# ----------------------------------------------------------------------------------------------------------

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


def describe_ground_offset(source: PoseSource) -> dict[str, str]:
    """The bag's ``custom_data``: ground offset (if known) and where it and the poses come from."""
    data = {f'{bagio.CUSTOM_PREFIX}source': source.description,
            f'{bagio.CUSTOM_PREFIX}format': source.format,
            f'{bagio.CUSTOM_PREFIX}ground_offset_source': source.ground_offset_source}
    if source.ground_offset is not None:
        data[f'{bagio.CUSTOM_PREFIX}ground_offset'] = repr(float(source.ground_offset))
    return data


# ----------------------------------------------------------------------------------------------------------
# Sparse returns
# ----------------------------------------------------------------------------------------------------------

def sample_sparse(drive: Kitti360Drive, source: PoseSource, options: ConvertOptions,
                  rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
    """K points per block of path drawn uniformly from the block's scan returns, grouped by source frame.

    A block is ``block_length`` metres of arc length along the poses; a scan belongs to the block of its pose.
    Returns that pass the range and lateral limits are ranked by a random key per point and the K smallest keys
    of a block are kept (an exact uniform sample without replacement, one scan in memory at a time). The last,
    partial block gets K scaled by its length (at least one point).

    Returns:
        (frame, (k, 3) float64 world points) for every frame that contributed, in frame order.

    Raises:
        DataFormatError: a scan file is missing or malformed.
    """
    frames = drive.frames_with_scans
    if len(frames) == 0:
        raise DataFormatError(drive.scan_dir, 'no scans (velodyne .bin files with a pose) for --scans')
    s = arc_length(source.poses[:, :3, 3])
    block_of_pose = np.floor(s / options.block_length).astype(np.int64)
    rows = np.searchsorted(source.frames, frames)
    scan_block = block_of_pose[rows]
    total = float(s[-1])
    chosen: list[tuple[int, np.ndarray]] = []
    blocks = np.unique(scan_block)
    bar = tqdm(total=len(frames), desc='sparse points', unit='scan', disable=not options.progress)
    for b in blocks:
        length = min(options.block_length, total - b * options.block_length)
        k = options.sparse_per_block if length >= options.block_length else \
            max(1, round(options.sparse_per_block * length / options.block_length))
        in_block = block_of_pose == b
        tree = cKDTree(source.poses[in_block, :2, 3])
        best_keys = np.empty(0)
        best_pts = np.empty((0, 3))
        best_frames = np.empty(0, dtype=np.int64)
        for frame in frames[scan_block == b]:
            scan = drive.scan(int(frame))[:, :3].astype(np.float64)
            rng_m = np.linalg.norm(scan, axis=1)
            scan = scan[(rng_m >= options.min_range) & (rng_m <= options.max_range)]
            T = drive.velo_to_world(int(frame))
            world = scan @ T[:3, :3].T + T[:3, 3]
            if len(world):
                lateral, _ = tree.query(world[:, :2], distance_upper_bound=options.max_lateral)
                world = world[np.isfinite(lateral)]
            keys = rng.random(len(world))
            best_keys = np.concatenate([best_keys, keys])
            best_pts = np.concatenate([best_pts, world])
            best_frames = np.concatenate([best_frames, np.full(len(world), frame, dtype=np.int64)])
            if len(best_keys) > k:
                keep = np.argpartition(best_keys, k)[:k]
                best_keys, best_pts, best_frames = best_keys[keep], best_pts[keep], best_frames[keep]
            bar.update(1)
        for frame in np.unique(best_frames):
            chosen.append((int(frame), best_pts[best_frames == frame]))
    bar.close()
    chosen.sort(key=lambda item: item[0])
    return chosen


# ----------------------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------------------

def path_ticks(stamps_ns: np.ndarray, rate: float) -> np.ndarray:
    """Times of the /path messages: every 1/rate from the first pose, plus one at the last pose."""
    step = 1e9 / rate
    count = int(math.floor((stamps_ns[-1] - stamps_ns[0]) / step)) + 1
    ticks = stamps_ns[0] + np.round(np.arange(count) * step).astype(np.int64)
    if ticks[-1] < stamps_ns[-1]:
        ticks = np.append(ticks, stamps_ns[-1])
    return ticks


def _twists(poses: np.ndarray, stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear and angular velocity in the body frame from central/forward differences of the poses."""
    n = len(poses)
    lin = np.zeros((n, 3))
    ang = np.zeros((n, 3))
    if n < 2:
        return lin, ang
    t = stamps_ns.astype(np.float64) * 1e-9
    p = poses[:, :3, 3]
    R = poses[:, :3, :3]
    v_world = np.gradient(p, t, axis=0)
    lin = np.einsum('nji,nj->ni', R, v_world)
    rel = Rotation.from_matrix(np.einsum('nji,njk->nik', R[:-1], R[1:])).as_rotvec()
    w = rel / np.diff(t)[:, None]
    ang[:-1] = w
    ang[-1] = w[-1]
    return lin, ang


def convert(source: PoseSource, output: str | Path, options: ConvertOptions = ConvertOptions()) -> dict[str, int]:
    """Write the bag. Returns the message count per topic.

    Raises:
        BagError: bad options, an existing output, or a failed write (the output is then left absent).
        DataFormatError: a scan cannot be read (``--scans``).
    """
    options.check()
    output = Path(output)
    bagio.check_output_free(output)
    if options.scans and source.drive is None:
        raise BagError('--scans needs a KITTI-360 root folder with --drive (a lone pose file has no scans)')
    n = len(source.frames)
    if n < 2:
        raise BagError(f'need at least 2 poses, got {n}')
    quats = Rotation.from_matrix(source.poses[:, :3, :3]).as_quat()  # x y z w
    positions = source.poses[:, :3, 3]
    stamps = source.stamps_ns
    ticks = path_ticks(stamps, options.rate)
    hi = np.searchsorted(stamps, ticks, side='right')  # poses[:hi] are known at each tick
    if options.window is None:
        lo = np.zeros_like(hi)
    else:
        s = arc_length(positions)
        lo = np.searchsorted(s, s[hi - 1] - options.window, side='left')
    size = int(np.sum(hi - lo)) * _POSE_BYTES
    if size > _WARN_BYTES and options.compression == 'none':
        print(f'warning: /path messages hold about {size / 1024 ** 3:.1f} GiB; consider --window, a lower --rate '
              'or --compress zstd', file=sys.stderr)
    # options.scans without a drive was refused above
    sparse = sample_sparse(source.drive, source, options, np.random.default_rng(options.seed)) \
        if options.scans and source.drive is not None else []
    poses_msgs = bagio.pose_stamped_msgs(positions, quats, stamps, options.frame_id)
    lin, ang = _twists(source.poses, stamps)
    row_of_frame = {int(f): i for i, f in enumerate(source.frames)}

    def path_events() -> Iterator[tuple[int, int, str, object]]:
        for t, a, b in zip(ticks, lo, hi):
            yield int(t), 0, PATH_TOPIC, bagio.path_msg(poses_msgs[a:b], int(t), options.frame_id)

    def odom_events() -> Iterator[tuple[int, int, str, object]]:
        for i in range(n):
            yield int(stamps[i]), 1, ODOM_TOPIC, bagio.odometry_msg(
                positions[i], quats[i], int(stamps[i]), options.frame_id, options.child_frame_id, lin[i], ang[i])

    def sparse_events() -> Iterator[tuple[int, int, str, object]]:
        for frame, pts in sparse:
            t = int(stamps[row_of_frame[frame]])
            yield t, 2, SPARSE_TOPIC, bagio.pointcloud2_msg(pts, t, options.frame_id)

    total = len(ticks) + n + len(sparse)
    custom = describe_ground_offset(source)
    custom[f'{bagio.CUSTOM_PREFIX}frame_id'] = options.frame_id
    custom[f'{bagio.CUSTOM_PREFIX}child_frame_id'] = options.child_frame_id
    if options.scans:
        custom[f'{bagio.CUSTOM_PREFIX}sparse'] = (
            f'{options.sparse_per_block} points per {options.block_length:g} m, seed {options.seed}, range '
            f'{options.min_range:g}-{options.max_range:g} m, lateral <= {options.max_lateral:g} m')
    with bagio.BagWriter(output, storage=options.storage, compression=options.compression,
                         custom_data=custom) as bag:
        bag.add_topic(PATH_TOPIC, 'nav_msgs/msg/Path')
        bag.add_topic(ODOM_TOPIC, 'nav_msgs/msg/Odometry')
        streams = [path_events(), odom_events()]
        if options.scans:
            bag.add_topic(SPARSE_TOPIC, 'sensor_msgs/msg/PointCloud2')
            streams.append(sparse_events())
        with tqdm(total=total, desc='writing bag', unit='msg', disable=not options.progress) as bar:
            for t, _, topic, msg in heapq.merge(*streams, key=lambda e: (e[0], e[1])):
                bag.write(topic, t, msg)
                bar.update(1)
        counts = dict(bag.counts)
    return counts


# ----------------------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    """The ``kitti360_to_bag`` argument parser."""
    p = argparse.ArgumentParser(
        prog='kitti360_to_bag',
        description='Convert KITTI-360 poses (and sparse scan points) or KITTI odometry poses to a rosbag2 bag '
                    '(metadata version 9, as ROS 2 Jazzy records) with /path, /odom and /sparse_points.')
    p.add_argument('input', type=Path, help='KITTI-360 root folder (with --drive), poses.txt, cam0_to_world.txt, '
                                            'or a KITTI odometry pose file (with --format kitti-odometry)')
    p.add_argument('-o', '--output', type=Path, required=True, help='output bag folder (must not exist)')
    p.add_argument('--drive', help='drive of a KITTI-360 root: a number or a folder name')
    p.add_argument('--format', default='auto', choices=FORMATS, help='input format (default: auto)')
    p.add_argument('--scans', action='store_true', help='also write /sparse_points sampled from the scans')
    p.add_argument('--rate', type=float, default=10.0, help='/path publishing rate [Hz] (default 10)')
    p.add_argument('--window', type=float, default=None,
                   help='/path holds only the last WINDOW metres (default: full history)')
    p.add_argument('--sparse-per-block', type=int, default=50, help='sparse points per block (default 50)')
    p.add_argument('--block-length', type=float, default=150.0, help='block length [m] (default 150)')
    p.add_argument('--min-range', type=float, default=3.0, help='sparse returns: min sensor range [m] (3)')
    p.add_argument('--max-range', type=float, default=80.0, help='sparse returns: max sensor range [m] (80)')
    p.add_argument('--max-lateral', type=float, default=40.0,
                   help='sparse returns: max horizontal distance from the block path [m] (40)')
    p.add_argument('--seed', type=int, default=0, help='seed of the sparse sampling (default 0)')
    p.add_argument('--frame-id', default='map', help='world frame id (default map)')
    p.add_argument('--child-frame-id', default='base_link', help='pose frame id of /odom (default base_link)')
    p.add_argument('--ground-offset', type=float, default=None,
                   help='height of the pose frame above the road [m] (default: from the dataset)')
    p.add_argument('--pose-hz', type=float, default=10.0,
                   help='frame rate for stamps when there is no timestamps.txt (default 10)')
    p.add_argument('--start-time', type=float, default=1.0,
                   help='stamp of frame 0 [s] for those stamps (default 1.0; 0 means "unset" to many tools)')
    p.add_argument('--storage', default='mcap', choices=bagio.STORAGES, help='storage plugin (default mcap)')
    p.add_argument('--compress', default='none', choices=bagio.COMPRESSIONS, help='compression (default none)')
    p.add_argument('--no-progress', action='store_true', help='no progress bars')
    return p


@console_main('kitti360_to_bag')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``kitti360_to_bag``; returns the exit status (2 on a user error)."""
    args = build_parser().parse_args(argv)
    source = load_pose_source(args.input, args.format, args.drive, args.ground_offset, args.pose_hz,
                              args.start_time)
    options = ConvertOptions(
        rate=args.rate, window=args.window, scans=args.scans, sparse_per_block=args.sparse_per_block,
        block_length=args.block_length, min_range=args.min_range, max_range=args.max_range,
        max_lateral=args.max_lateral, seed=args.seed, frame_id=args.frame_id,
        child_frame_id=args.child_frame_id, storage=args.storage, compression=args.compress,
        progress=not args.no_progress)
    counts = convert(source, args.output, options)
    if source.ground_offset is None:
        print('warning: ground_offset of the pose frame is unknown and not recorded; pass --ground-offset',
              file=sys.stderr)
    summary = ', '.join(f'{topic} {count}' for topic, count in counts.items())
    print(f'wrote {args.output} ({args.storage}): {summary}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
