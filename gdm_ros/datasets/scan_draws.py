"""Sparse returns drawn from a drive's LiDAR scans, as a robot's sparse topic would carry them.

The paper's Mode 3 samples its sparse points from the accumulated map, and the benchmark and the training draw
them from each block's ground truth. A drive's own Velodyne scans give another sparse input: the one
``kitti360_to_bag --scans`` writes, and the one validation can test a model on. A block is ``block_length`` metres
of arc length along the poses from the drive's start (the blocks of :mod:`gdm_ros.datasets.blocks`); a scan belongs
to the block of its pose; only returns within the range limits of the sensor and ``max_lateral`` of the block's
path count. What a draw is uniform over (:attr:`ScanDraw.draw`):

* ``map``: the block's map, i.e. its returns kept one per ``voxel`` across the block's scans (the first scan to
  see a voxel gives its point), so a wall 20 m away weighs what its area does.
* ``returns``: the returns themselves; a spinning LiDAR's point density falls with range, so most of these lie on
  the ground near the vehicle.

Pure numpy and scipy (no ROS: the bag converter and the evaluation both use it).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from gdm_ros.datasets.kitti360 import Kitti360Drive
from gdm_ros.errors import ConfigError, DataFormatError
from gdm_ros.stage1.paths import arc_length
from gdm_ros.voxels import point_voxel_keys

#: what a block's sparse points are drawn uniformly over
SPARSE_DRAWS = ('map', 'returns')
#: rows of pending per-scan voxels beyond which they are merged into the held ones (bounds a long stop's memory)
_MERGE_ROWS = 2_000_000


@dataclass(frozen=True)
class ScanDraw:
    """How sparse returns are drawn from a drive's scans (see the module docstring)."""

    per_block: int = 50
    block_length: float = 150.0
    min_range: float = 3.0
    max_range: float = 80.0
    max_lateral: float = 40.0
    draw: str = 'map'
    #: chosen on validation drives (benchmarks/model/scan_returns.py): 0.25 m voxels leave the near ground too heavy
    voxel: float = 0.5

    def check(self) -> None:
        """Validate the settings.

        Raises:
            ConfigError: a value out of range or an unknown draw (its ``key`` is the field's name).
        """
        if self.per_block < 1:
            raise ConfigError('per_block', f'must be >= 1, got {self.per_block}')
        if not self.block_length > 0:
            raise ConfigError('block_length', f'must be > 0 m, got {self.block_length}')
        if not 0 <= self.min_range < self.max_range:
            raise ConfigError('min_range', f'need 0 <= min_range < max_range, got {self.min_range}, {self.max_range}')
        if not self.max_lateral > 0:
            raise ConfigError('max_lateral', f'must be > 0 m, got {self.max_lateral}')
        if self.draw not in SPARSE_DRAWS:
            raise ConfigError('draw', f'must be one of {", ".join(SPARSE_DRAWS)}, got {self.draw!r}')
        if not (math.isfinite(self.voxel) and self.voxel >= 0):
            raise ConfigError('voxel', f'must be >= 0 m, got {self.voxel}')


def sample_sparse(drive: Kitti360Drive, frames: np.ndarray, poses: np.ndarray, options: ScanDraw,
                  rng: np.random.Generator, progress: bool = False) -> list[tuple[int, np.ndarray]]:
    """``options.per_block`` points per block drawn from the drive's scans, grouped by source frame.

    Args:
        drive: the drive whose scans are read.
        frames: (N,) sorted frames of the poses; ``poses``: (N, 4, 4) their T_world_pose, in driving order.
        options: what the draw is over and the limits; ``rng``: the draw's generator.
        progress: a progress bar over the scans.

    The last, partial block gets K scaled by its length (at least one point).

    Returns:
        (frame, (k, 3) float64 world points) for every frame that contributed, in frame order.

    Raises:
        DataFormatError: the drive has no scans, or a scan file is missing or malformed.
    """
    chosen: list[tuple[int, np.ndarray]] = []
    for k, returns in block_returns(drive, frames, poses, options, progress):
        if options.draw == 'returns':
            pts, pts_frames = draw_over_returns(returns, k, rng)
        else:
            pts, pts_frames = draw_over_voxels(returns, k, options.voxel, rng)
        for frame in np.unique(pts_frames):
            chosen.append((int(frame), pts[pts_frames == frame]))
    chosen.sort(key=lambda item: item[0])
    return chosen


def block_returns(drive: Kitti360Drive, frames: np.ndarray, poses: np.ndarray, options: ScanDraw,
                  progress: bool = False) -> Iterator[tuple[int, Iterator[tuple[int, np.ndarray]]]]:
    """For every block with a scan, in order: its draw size and its scans' returns as (frame, (n, 3) world points).

    Each block's returns must be consumed before the next block is asked for (they are read lazily).

    Raises:
        DataFormatError: the drive has no scans, or a scan file is missing or malformed.
    """
    with_scans, scan_s, s = _scan_arc_lengths(drive, frames, poses)
    block_of_pose = np.floor(s / options.block_length).astype(np.int64)
    scan_block = np.floor(scan_s / options.block_length).astype(np.int64)
    total = float(s[-1])
    with tqdm(total=len(with_scans), desc='sparse points', unit='scan', disable=not progress) as bar:
        for b in np.unique(scan_block):
            length = min(options.block_length, total - b * options.block_length)
            k = options.per_block if length >= options.block_length else \
                max(1, round(options.per_block * length / options.block_length))
            tree = cKDTree(poses[block_of_pose == b, :2, 3])
            yield k, _scan_returns(drive, with_scans[scan_block == b], tree, options, bar)


def stretch_maps(drive: Kitti360Drive, frames: np.ndarray, poses: np.ndarray, ranges: list[tuple[float, float]],
                 options: ScanDraw, progress: bool = False) -> list[np.ndarray]:
    """The map of each stretch ``[s0, s1)`` of arc length: (V, 3) world returns of the scans recorded along it.

    The returns within the limits of ``options`` (lateral: of the stretch's own path), one per ``options.voxel``
    (every return where that is 0): what :func:`sample_sparse`'s ``map`` draw picks from, for blocks cut by other
    ranges than its own (overlapping ones, a drive's held-out blocks).

    Raises:
        DataFormatError: the drive has no scans, or a scan file is missing or malformed.
    """
    with_scans, scan_s, s = _scan_arc_lengths(drive, frames, poses)
    out = []
    for s0, s1 in tqdm(ranges, desc='scan maps', unit='block', disable=not progress):
        on, scans = (s >= s0) & (s < s1), with_scans[(scan_s >= s0) & (scan_s < s1)]
        if not on.any() or not len(scans):
            out.append(np.zeros((0, 3)))
            continue
        returns = _scan_returns(drive, scans, cKDTree(poses[on, :2, 3]), options, None)
        if options.voxel > 0:
            out.append(voxel_map(returns, options.voxel)[0])
        else:
            out.append(np.concatenate([world for _, world in returns]))
    return out


def _scan_arc_lengths(drive: Kitti360Drive, frames: np.ndarray,
                      poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frames with a scan, the arc length of their poses, and that of every pose."""
    with_scans = drive.frames_with_scans
    if len(with_scans) == 0:
        raise DataFormatError(drive.scan_dir, 'no scans (velodyne .bin files with a pose) to draw sparse points from')
    s = arc_length(poses[:, :3, 3])
    return with_scans, s[np.searchsorted(frames, with_scans)], s


def _scan_returns(drive: Kitti360Drive, frames: np.ndarray, path_tree: cKDTree, options: ScanDraw,
                  bar: tqdm | None) -> Iterator[tuple[int, np.ndarray]]:
    """(frame, (n, 3) world returns) of each scan, within the range limits and ``max_lateral`` of the path."""
    for frame in frames:
        scan = drive.scan(int(frame))[:, :3].astype(np.float64)
        rng_m = np.linalg.norm(scan, axis=1)
        scan = scan[(rng_m >= options.min_range) & (rng_m <= options.max_range)]
        T = drive.velo_to_world(int(frame))
        world = scan @ T[:3, :3].T + T[:3, 3]
        if len(world):
            lateral, _ = path_tree.query(world[:, :2], distance_upper_bound=options.max_lateral)
            world = world[np.isfinite(lateral)]
        if bar is not None:
            bar.update(1)
        yield int(frame), world


def draw_over_returns(returns: Iterable[tuple[int, np.ndarray]], k: int,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """An exact uniform sample of ``k`` of all the returns (without replacement), one scan in memory at a time.

    Each return gets a random key and the ``k`` smallest keys are kept.

    Returns:
        (m, 3) points and (m,) their frames, m = min(k, number of returns).
    """
    best_keys = np.empty(0)
    best_pts = np.empty((0, 3))
    best_frames = np.empty(0, dtype=np.int64)
    for frame, world in returns:
        best_keys = np.concatenate([best_keys, rng.random(len(world))])
        best_pts = np.concatenate([best_pts, world])
        best_frames = np.concatenate([best_frames, np.full(len(world), frame, dtype=np.int64)])
        if len(best_keys) > k:
            keep = np.argpartition(best_keys, k)[:k]
            best_keys, best_pts, best_frames = best_keys[keep], best_pts[keep], best_frames[keep]
    return best_pts, best_frames


def voxel_map(returns: Iterable[tuple[int, np.ndarray]], voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """The returns kept one per ``voxel`` (> 0): (V, 3) points and (V,) frames, in voxel-key order.

    A voxel's point and frame are those of the first return (in the order given) that fell in it. Memory grows
    with the voxels occupied, not with the scans: a vehicle standing still re-observes the same voxels.
    """
    held = (np.empty(0, dtype=np.int64), np.empty((0, 3)), np.empty(0, dtype=np.int64))
    pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    rows = 0
    for frame, world in returns:
        keys, first = np.unique(point_voxel_keys(world, voxel), return_index=True)
        pending.append((keys, world[first], np.full(len(keys), frame, dtype=np.int64)))
        rows += len(keys)
        if rows > _MERGE_ROWS:
            held, pending, rows = _merge_voxels([held, *pending]), [], 0
    _, points, frames = _merge_voxels([held, *pending])
    return points, frames


def draw_over_voxels(returns: Iterable[tuple[int, np.ndarray]], k: int, voxel: float,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A uniform sample of ``k`` of the voxels the returns occupy (without replacement); ``voxel <= 0``: of the returns.

    Returns:
        (m, 3) points and (m,) their frames, m = min(k, voxels occupied); see :func:`voxel_map`.
    """
    if voxel <= 0:
        return draw_over_returns(returns, k, rng)
    points, frames = voxel_map(returns, voxel)
    pick = np.sort(rng.choice(len(points), size=min(k, len(points)), replace=False))
    return points[pick], frames[pick]


def _merge_voxels(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One (sorted keys, points, frames) of the parts, the earliest part's row kept where a key repeats."""
    keys = np.concatenate([p[0] for p in parts])
    unique, first = np.unique(keys, return_index=True)  # np.unique gives a repeated key's first row
    return unique, np.concatenate([p[1] for p in parts])[first], np.concatenate([p[2] for p in parts])[first]
