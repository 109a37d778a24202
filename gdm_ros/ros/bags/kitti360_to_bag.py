"""``kitti360_to_bag``: KITTI-360 (or KITTI odometry) poses, and optionally sparse scan points, to a rosbag2 bag.

Inputs (``--format``, default ``auto``):

- ``kitti360``: a KITTI-360 root (real or synthetic) with ``--drive``; poses from ``data_poses/<drive>/poses.txt``
  (``T_world_imu``, pose frame x forward, y left, z up), stamps from the scans' ``timestamps.txt``; ``--scans``
  also writes sparse returns sampled from the drive's Velodyne scans.
- ``kitti360-poses``: a lone ``poses.txt``.
- ``kitti360-cam0``: a lone ``cam0_to_world.txt``; the camera axes (x right, y down, z forward) are turned to
  x forward, y left, z up, so ``base_link`` follows the ROS convention; the world is KITTI-360's z-up world.
- ``kitti-odometry``: a KITTI odometry pose file (12 numbers a line, camera convention); world and pose axes are
  turned z-up with :func:`gdm_ros.datasets.kitti_odometry.kitti_odometry_to_z_up`. Never guessed, here as in
  ``gdm_imagine``: 12 numbers a line is also how a z-up ``T_world_sensor`` file looks, so this format must be named
  (:mod:`gdm_ros.datasets.pose_files`).

Topics (frame ids ``--frame-id``/``--child-frame-id``, default ``map``/``base_link``):

- ``/path`` nav_msgs/Path at ``--rate`` Hz: every pose up to that time (full history) or the last ``--window`` m.
- ``/odom`` nav_msgs/Odometry, one per pose, with the twist from finite differences (in ``base_link``).
- ``/sparse_points`` sensor_msgs/PointCloud2 (``--scans``), x y z float32 in the map frame: K points
  (``--sparse-per-block``, default 50) per 150 m block of path, drawn uniformly (seeded) from the block's map (its
  scan returns between ``--min-range`` and ``--max-range`` of the sensor and within ``--max-lateral`` of the
  block's path, one per ``--sparse-voxel`` voxel), as the paper's sparse mode samples the map; ``--sparse-draw
  returns`` draws from the returns themselves instead (most on the ground near the vehicle); the draw is
  :mod:`gdm_ros.datasets.scan_draws`. Each point is published at the time of the scan it came from.

All topics are recorded with a reliable, volatile, keep-last-10 QoS (a best-effort ``sensor data`` subscriber
matches it too). The pose frame's height above the road is stored in metadata.yaml ``custom_data`` as
``gdm_ros.ground_offset`` (with ``gdm_ros.ground_offset_source``); see :func:`describe_ground_offset`. Reading the
inputs is :mod:`gdm_ros.datasets.pose_files`.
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
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from gdm_ros.cli.common import console_main
from gdm_ros.datasets.scan_draws import SPARSE_DRAWS, ScanDraw, sample_sparse
from gdm_ros.errors import BagError, ConfigError
from gdm_ros.stage1.paths import arc_length
from gdm_ros.ros.bags import bag_messages, bagio
from gdm_ros.datasets.pose_files import FORMATS, PoseSource, load_pose_source

PATH_TOPIC = '/path'
ODOM_TOPIC = '/odom'
SPARSE_TOPIC = '/sparse_points'

#: the option that sets each ScanDraw field
_SPARSE_FLAGS = {'per_block': '--sparse-per-block', 'block_length': '--block-length', 'min_range': '--min-range',
                 'max_lateral': '--max-lateral', 'draw': '--sparse-draw', 'voxel': '--sparse-voxel'}
#: Estimated size of one PoseStamped inside a Path (CDR), for the bag size warning.
_POSE_BYTES = 72
_WARN_BYTES = 2 * 1024 ** 3


@dataclass(frozen=True)
class ConvertOptions:
    """Everything the converter does besides reading the input (see ``kitti360_to_bag --help``)."""

    rate: float = 10.0
    window: float | None = None
    scans: bool = False
    sparse: ScanDraw = ScanDraw()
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
        try:
            self.sparse.check()
        except ConfigError as exc:
            raise BagError(f'{_SPARSE_FLAGS.get(exc.key, exc.key)}: {exc.reason}') from exc
        for name, value in (('--frame-id', self.frame_id), ('--child-frame-id', self.child_frame_id)):
            if not value or value.startswith('/') or ' ' in value:
                raise BagError(f'{name} must be a non-empty frame name without "/" prefix or spaces, got {value!r}')


def describe_ground_offset(source: PoseSource) -> dict[str, str]:
    """The bag's ``custom_data``: ground offset (if known) and where it and the poses come from."""
    data = {f'{bagio.CUSTOM_PREFIX}source': source.description,
            f'{bagio.CUSTOM_PREFIX}format': source.format,
            f'{bagio.CUSTOM_PREFIX}ground_offset_source': source.ground_offset_source}
    if source.ground_offset is not None:
        data[f'{bagio.CUSTOM_PREFIX}ground_offset'] = repr(float(source.ground_offset))
    return data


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
    sparse = sample_sparse(source.drive, source.frames, source.poses, options.sparse,
                           np.random.default_rng(options.seed), options.progress) \
        if options.scans and source.drive is not None else []
    poses_msgs = bag_messages.pose_stamped_msgs(positions, quats, stamps, options.frame_id)
    lin, ang = _twists(source.poses, stamps)
    row_of_frame = {int(f): i for i, f in enumerate(source.frames)}

    def path_events() -> Iterator[tuple[int, int, str, object]]:
        for t, a, b in zip(ticks, lo, hi):
            yield int(t), 0, PATH_TOPIC, bag_messages.path_msg(poses_msgs[a:b], int(t), options.frame_id)

    def odom_events() -> Iterator[tuple[int, int, str, object]]:
        for i in range(n):
            yield int(stamps[i]), 1, ODOM_TOPIC, bag_messages.odometry_msg(
                positions[i], quats[i], int(stamps[i]), options.frame_id, options.child_frame_id, lin[i], ang[i])

    def sparse_events() -> Iterator[tuple[int, int, str, object]]:
        for frame, pts in sparse:
            t = int(stamps[row_of_frame[frame]])
            yield t, 2, SPARSE_TOPIC, bag_messages.pointcloud2_msg(pts, t, options.frame_id)

    total = len(ticks) + n + len(sparse)
    custom = describe_ground_offset(source)
    custom[f'{bagio.CUSTOM_PREFIX}frame_id'] = options.frame_id
    custom[f'{bagio.CUSTOM_PREFIX}child_frame_id'] = options.child_frame_id
    if options.scans:
        o = options.sparse
        over = f'the map ({o.voxel:g} m voxels)' if o.draw == 'map' else 'the returns'
        custom[f'{bagio.CUSTOM_PREFIX}sparse'] = (
            f'{o.per_block} points per {o.block_length:g} m drawn over {over}, seed {options.seed}, '
            f'range {o.min_range:g}-{o.max_range:g} m, lateral <= {o.max_lateral:g} m')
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
    p.add_argument('--sparse-draw', default='map', choices=SPARSE_DRAWS,
                   help="what the sparse points are drawn uniformly over: 'map' (the block's returns, one per "
                        "--sparse-voxel voxel: the paper's draw) or 'returns' (every return: mostly nearby ground)")
    p.add_argument('--sparse-voxel', type=float, default=0.5,
                   help="voxel of the block's map for --sparse-draw map [m] (default 0.5; 0: every return)")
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
        rate=args.rate, window=args.window, scans=args.scans,
        sparse=ScanDraw(per_block=args.sparse_per_block, block_length=args.block_length, min_range=args.min_range,
                        max_range=args.max_range, max_lateral=args.max_lateral, draw=args.sparse_draw,
                        voxel=args.sparse_voxel),
        seed=args.seed, frame_id=args.frame_id,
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
