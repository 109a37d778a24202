"""Mode 1 on real vehicle paths (KITTI odometry ground truth): speed, coverage at turns, no pile-up at revisits.

No ground-truth map exists for these paths, so the checks are geometric: every 1 m cell within ``reach`` of the
path (horizontally) should hold a centroid (no holes where the normals fan out at turns), no cell may hold more
than one centroid (no pile-up where the path revisits a place), and the imagined points stay within the corridor
width of the path.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from gdm_ros.metrics import height_above_road  # noqa: E402
from gdm_ros.config import GdmConfig  # noqa: E402
from gdm_ros.voxels import cell_keys  # noqa: E402
from gdm_ros.datasets.kitti_odometry import kitti_odometry_to_z_up, read_kitti_odometry  # noqa: E402
from gdm_ros.pipeline.imagine import imagine  # noqa: E402
from gdm_ros.stage1.paths import arc_length  # noqa: E402

#: KITTI odometry ground truth is the left camera, about 1.65 m above the road.
KITTI_CAMERA_HEIGHT = 1.65


def coverage(path_xy: np.ndarray, keys: np.ndarray, reach: float) -> float:
    """Share of the 1 m cells whose centre lies within ``reach`` of the path that hold a centroid."""
    lo = np.floor(path_xy.min(axis=0) - reach)
    hi = np.ceil(path_xy.max(axis=0) + reach)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0]) + 0.5, np.arange(lo[1], hi[1]) + 0.5, indexing='ij')
    centres = np.stack([gx.ravel(), gy.ravel()], axis=1)
    dist, _ = cKDTree(path_xy).query(centres, k=1, workers=-1)
    near = centres[dist <= reach]
    return float(np.isin(cell_keys(near), keys).mean()) if len(near) else 1.0


def run_real_path(pose_file: Path, out_dir: Path, config: GdmConfig, model: Any, seed: int = 0) -> dict[str, Any]:
    """Mode 1 on one KITTI odometry pose file; writes a PNG with the path and returns the checks."""
    positions = kitti_odometry_to_z_up(read_kitti_odometry(pose_file)).positions
    cfg = config.replace(corridor=dataclasses.replace(config.corridor, mode=1, ground_offset=KITTI_CAMERA_HEIGHT))
    result = imagine(positions, None, cfg, model, seed=seed)
    km = float(arc_length(positions)[-1]) / 1000.0
    _, per_cell = np.unique(cell_keys(result.centroids[:, :2]), return_counts=True)
    dist, _ = cKDTree(result.path[:, :2]).query(result.points[:, :2], k=1, workers=-1)
    name = pose_file.stem
    png = out_dir / f'real_path_{name}.png'
    _plot(png, f'KITTI odometry {name}: Mode 1, {km:.2f} km', result.points, positions)
    return {
        'sequence': name, 'km': km, 'seconds': result.seconds, 's_per_km': result.seconds / km,
        'points': len(result.points), 'coverage': coverage(result.path[:, :2], result.keys, 0.75 * cfg.corridor.width),
        'max_centroids_per_cell': int(per_cell.max()), 'p99_lateral': float(np.percentile(dist, 99)),
        'png': png.name,
    }


def _plot(path: Path, title: str, points: np.ndarray, positions: np.ndarray) -> None:
    rng = np.random.default_rng(0)
    idx = rng.choice(len(points), size=min(len(points), 400_000), replace=False)
    p = points[idx]
    fig, ax = plt.subplots(figsize=(7, 7))
    sc = ax.scatter(p[:, 0], p[:, 1], c=height_above_road(p, positions, KITTI_CAMERA_HEIGHT), s=0.03,
                    cmap='viridis', vmin=-1, vmax=15, linewidths=0, rasterized=True)
    fig.colorbar(sc, ax=ax, shrink=0.7, label='height above the road [m]')
    ax.plot(positions[:, 0], positions[:, 1], 'r-', lw=0.5, label='path')
    ax.set_aspect('equal')
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.savefig(path, dpi=130)
    plt.close(fig)
