"""Ground-truth block maps: 150 m pieces of a drive's accumulated scans, farthest-point sampled to 50,000 points.

For block b the path is cut at arc lengths [b * stride, b * stride + block_length]. The block accumulates the
scans of the drive's frames inside that interval (returns 3-80 m from the sensor; for synthetic worlds also the
pushbroom sweeps when ``cfg.pushbroom``), keeps the points within ``radius`` metres (horizontal) of the block's
1 m resampled path, thins them with a voxel pre-filter (one point per voxel) and picks ``num_points`` of them by
farthest point sampling (``fpsample.bucket_fps_kdline_sampling`` with a fixed start index: deterministic).

On disk: a folder with ``manifest.json`` and ``block_%05d.npz`` files holding ``points`` (N, 3) float32 relative
to ``origin`` (3,) float64, ``path`` (K, 3) float64 world positions of the block's poses resampled every 1 m,
``frames`` (F,) int64, ``ground_offset`` (float), ``s_range`` (2,) and, for synthetic worlds, ``labels`` (N,)
uint8. The build is resumable: finished blocks are kept, the manifest is rewritten after each block.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import fpsample
import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.config import BlocksConfig
from gdm_ros.datasets.kitti360 import Kitti360Drive
from gdm_ros.errors import DataFormatError, PathError
from gdm_ros.stage1.paths import arc_length, resample_path
from gdm_ros.voxels import first_per_voxel

MANIFEST = 'manifest.json'
FORMAT = 'gdm_blocks/1'


@dataclass(frozen=True)
class BlockMap:
    """One block map.

    Attributes:
        points: (N, 3) float32 points relative to ``origin``.
        origin: (3,) float64 world origin of ``points``.
        path: (K, 3) float64 world positions of the block's poses, resampled every 1 m.
        frames: (F,) int64 frames whose scans were accumulated.
        ground_offset: height of the pose frame above the road [m].
        labels: (N,) uint8 synthetic labels, or None.
        s_range: (2,) arc length interval of the block along the drive [m].
    """

    points: np.ndarray
    origin: np.ndarray
    path: np.ndarray
    frames: np.ndarray
    ground_offset: float
    labels: np.ndarray | None = None
    s_range: np.ndarray | None = None

    def points_world(self) -> np.ndarray:
        """(N, 3) float64 world points."""
        return self.points.astype(np.float64) + self.origin


def list_blocks(folder: str | Path) -> list[Path]:
    """The block files of a folder, in block order."""
    return sorted(Path(folder).glob('block_*.npz'))


def read_manifest(folder: str | Path) -> dict[str, Any] | None:
    """The manifest of a block folder, or None where it has none.

    Raises:
        DataFormatError: the manifest is not JSON.
    """
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataFormatError(path, f'not JSON: {exc}') from exc


def block_radius(folder: str | Path) -> float:
    """The ``radius`` the blocks of ``folder`` were cut with (its manifest's config; the default without one).

    Raises:
        DataFormatError: the manifest is not JSON.
    """
    config = (read_manifest(folder) or {}).get('config') or {}
    return float(config.get('radius', BlocksConfig().radius))


def load_block(path: str | Path) -> BlockMap:
    """Read a block file.

    Raises:
        DataFormatError: missing file, not an npz, or a missing/malformed array.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise DataFormatError(path, 'block file not found') from exc
    except (OSError, ValueError) as exc:
        raise DataFormatError(path, f'not a block file: {exc}') from exc
    for key in ('points', 'origin', 'path', 'frames', 'ground_offset'):
        if key not in data:
            raise DataFormatError(path, f'missing array {key!r}')
    points = data['points']
    if points.ndim != 2 or points.shape[1] != 3:
        raise DataFormatError(path, f'points must be (N, 3), got {points.shape}')
    if data['origin'].shape != (3,) or data['path'].ndim != 2 or data['path'].shape[1:] != (3,):
        raise DataFormatError(path, 'origin must be (3,) and path (K, 3)')
    labels = data.get('labels')
    if labels is not None and labels.shape != (len(points),):
        raise DataFormatError(path, f'labels must be ({len(points)},), got {labels.shape}')
    return BlockMap(points=points.astype(np.float32), origin=data['origin'].astype(np.float64),
                    path=data['path'].astype(np.float64), frames=data['frames'].astype(np.int64),
                    ground_offset=float(data['ground_offset']), labels=labels, s_range=data.get('s_range'))


def save_block(path: str | Path, block: BlockMap) -> None:
    """Write a block file atomically (temporary file, then rename)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = dict(points=block.points.astype(np.float32), origin=block.origin, path=block.path,
                                         frames=block.frames.astype(np.int64),
                                         ground_offset=np.asarray(block.ground_offset, dtype=np.float64))
    if block.labels is not None:
        arrays['labels'] = block.labels.astype(np.uint8)
    if block.s_range is not None:
        arrays['s_range'] = np.asarray(block.s_range, dtype=np.float64)
    tmp = path.with_name(path.stem + '.tmp.npz')
    np.savez(tmp, allow_pickle=False, **arrays)
    tmp.replace(path)


def block_ranges(length: float, cfg: BlocksConfig) -> list[tuple[float, float]]:
    """Arc-length intervals of the blocks of a path of ``length`` metres: full blocks only, where a last block
    short by at most 2 % of its length counts as full (a 1.2 km drive cut from a 10 Hz path ends a few
    centimetres short of 1200 m and still has 8 blocks of 150 m)."""
    stride = cfg.stride if cfg.stride > 0 else cfg.block_length
    starts = np.arange(0.0, length - 0.98 * cfg.block_length + 1e-9, stride)
    return [(float(a), float(a + cfg.block_length)) for a in starts]


def farthest_point_sample(points: np.ndarray, count: int, tree_height: int = 7) -> np.ndarray:
    """Indices of ``count`` points by farthest point sampling (deterministic: fixed start index 0).

    Raises:
        ValueError: fewer points than ``count``.
    """
    n = len(points)
    if n < count:
        raise ValueError(f'{n} points, fewer than {count}')
    if n == count:
        return np.arange(n)
    h = int(max(1, min(tree_height, np.floor(np.log2(max(n, 2))))))
    pts = np.ascontiguousarray(points - points.mean(axis=0), dtype=np.float32)
    return np.asarray(fpsample.bucket_fps_kdline_sampling(pts, count, h, start_idx=0), dtype=np.int64)


def accumulate(drive: Kitti360Drive, frames: np.ndarray, cfg: BlocksConfig,
               with_labels: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """World points of the scans of ``frames`` within the configured range, and their labels if present."""
    pts, labs = [], []
    have_labels = with_labels
    use_pb = cfg.pushbroom and drive.has_pushbroom
    for frame in frames:
        T = drive.velo_to_world(int(frame))
        sources = [(drive.scan(int(frame)), False)]
        if use_pb:
            sources.append((drive.pushbroom(int(frame)), True))
        for scan, is_pb in sources:
            if len(scan) == 0:
                continue
            r = np.linalg.norm(scan[:, :3], axis=1)
            keep = (r >= cfg.min_range) & (r <= cfg.max_range)
            xyz = scan[keep, :3].astype(np.float64)
            pts.append(xyz @ T[:3, :3].T + T[:3, 3])
            if have_labels:
                lab = drive.labels(int(frame), pushbroom=is_pb)
                if lab is None:
                    have_labels = False
                else:
                    labs.append(lab[keep])
    if not pts:
        return np.zeros((0, 3)), None
    points = np.concatenate(pts)
    labels = np.concatenate(labs) if have_labels and labs else None
    return points, labels


def build_block(drive: Kitti360Drive, s_range: tuple[float, float], cfg: BlocksConfig,
                frame_s: np.ndarray | None = None) -> BlockMap:
    """Build the block of ``drive`` covering arc lengths ``s_range``.

    Args:
        frame_s: arc length of every pose frame (computed when None).

    Raises:
        DataFormatError: the block has no scans or fewer points than ``cfg.num_points``.
    """
    positions = drive.poses.positions
    if frame_s is None:
        frame_s = arc_length(positions)
    s0, s1 = s_range
    in_block = (frame_s >= s0) & (frame_s <= s1)
    if in_block.sum() < 2:
        raise DataFormatError(drive.root, f'block {s0:.0f}-{s1:.0f} m of {drive.name} has fewer than two poses')
    path = resample_path(positions[in_block], spacing=1.0).points
    scan_frames = drive.frames_with_scans
    block_frames = drive.poses.frames[in_block]
    frames = scan_frames[np.isin(scan_frames, block_frames)]
    if len(frames) == 0:
        raise DataFormatError(drive.scan_dir, f'block {s0:.0f}-{s1:.0f} m of {drive.name} has no scans')
    points, labels = accumulate(drive, frames, cfg)
    if len(points):
        dist, _ = cKDTree(path[:, :2]).query(points[:, :2], distance_upper_bound=cfg.radius + 1e-9)
        keep = dist <= cfg.radius
        points = points[keep]
        labels = labels[keep] if labels is not None else None
    origin = path.mean(axis=0)
    local = points - origin
    sel = first_per_voxel(local, cfg.voxel, origin=local.min(axis=0))
    if len(sel) < cfg.num_points:
        sel = np.arange(len(local))  # too sparse for the voxel size: sample from all points
    if len(sel) < cfg.num_points:
        raise DataFormatError(drive.scan_dir, f'block {s0:.0f}-{s1:.0f} m of {drive.name} holds only '
                                              f'{len(sel)} points within {cfg.radius} m, fewer than '
                                              f'num_points={cfg.num_points}')
    pick = sel[farthest_point_sample(local[sel], cfg.num_points, cfg.fps_tree_height)]
    return BlockMap(points=local[pick].astype(np.float32), origin=origin, path=path, frames=frames,
                    ground_offset=drive.ground_offset, labels=labels[pick] if labels is not None else None,
                    s_range=np.array([s0, s1]))


def _config_dict(cfg: BlocksConfig) -> dict:
    return dataclasses.asdict(cfg)


def build_blocks(drive: Kitti360Drive, out_dir: str | Path, cfg: BlocksConfig, *, progress: bool = False,
                 limit: int | None = None) -> list[Path]:
    """Build (or finish building) all blocks of a drive into ``out_dir``.

    Args:
        limit: build at most this many blocks (the first ones).

    Returns:
        The block files, in order.

    Raises:
        DataFormatError: the folder holds blocks of another drive or other settings, or a block cannot be built.
        PathError: the drive is shorter than one block.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frame_s = arc_length(drive.poses.positions)
    ranges = block_ranges(float(frame_s[-1]), cfg)
    if not ranges:
        raise PathError(f'{drive.name} is {frame_s[-1]:.0f} m long, shorter than one block of '
                        f'{cfg.block_length} m')
    if limit is not None:
        ranges = ranges[:limit]
    manifest_path = out / MANIFEST
    manifest: dict[str, Any] = {'format': FORMAT, 'root': str(drive.root.resolve()), 'drive': drive.name,
                                'config': _config_dict(cfg), 'ground_offset': drive.ground_offset,
                                'path_length_m': float(frame_s[-1]), 'blocks': [], 'complete': False}
    old = read_manifest(out)
    if old is not None:
        if old.get('drive') != drive.name or old.get('config') != manifest['config']:
            raise DataFormatError(manifest_path, 'this folder holds blocks of another drive or other settings; '
                                                 'use a new folder or remove it')
        manifest['blocks'] = [b for b in old.get('blocks', []) if (out / b['file']).is_file()]
    done = {b['index'] for b in manifest['blocks']}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(ranges), initial=len(done & set(range(len(ranges)))), desc=f'{drive.name} blocks',
                   unit='block')
    files = []
    for b, s_range in enumerate(ranges):
        name = f'block_{b:05d}.npz'
        files.append(out / name)
        if b in done and (out / name).is_file():
            continue
        t0 = time.perf_counter()
        block = build_block(drive, s_range, cfg, frame_s)
        save_block(out / name, block)
        manifest['blocks'].append({'index': b, 'file': name, 's_start': s_range[0], 's_end': s_range[1],
                                   'frames': int(len(block.frames)), 'seconds': round(time.perf_counter() - t0, 2)})
        manifest['blocks'].sort(key=lambda e: e['index'])
        _write_json(manifest_path, manifest)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    manifest['complete'] = limit is None
    _write_json(manifest_path, manifest)
    return files


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix('.tmp')
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)
