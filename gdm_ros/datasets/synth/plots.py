"""PNG top views of point clouds coloured by height above the road (matplotlib, no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gdm_ros.datasets.synth.stats import height_and_lateral


def top_view(path_png: str | Path, points: np.ndarray, path_positions: np.ndarray, ground_offset: float, *,
             title: str = '', max_points: int = 400_000, point_size: float = 0.3, vmax: float = 15.0,
             side: bool = False) -> Path:
    """Write a top view of ``points`` coloured by height above the road, with the path in black.

    Args:
        path_png: output file.
        points: (N, 3) world points.
        path_positions: (M, 3) pose positions of the path (for the road height and the overlay).
        ground_offset: height of the pose frame above the road [m].
        max_points: random subsample for drawing speed (seeded).
        side: add a second panel: height against arc-length-free x (a side view).

    Returns:
        The PNG path.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    points = np.asarray(points, dtype=np.float64)
    if len(points) > max_points:
        points = points[np.random.default_rng(0).choice(len(points), max_points, replace=False)]
    height, _ = height_and_lateral(points, path_positions, ground_offset)
    order = np.argsort(height)  # high points drawn last
    origin = path_positions[0, :2]
    xy = points[order, :2] - origin
    extent = np.ptp(np.concatenate([xy, path_positions[:, :2] - origin]), axis=0)
    aspect = float(np.clip(extent[1] / max(extent[0], 1e-6), 0.25, 4.0))
    width = 10.0
    fig, axes = plt.subplots(2 if side else 1, 1, figsize=(width, width * aspect * (1.3 if side else 1.0) + 1),
                             squeeze=False, gridspec_kw={'height_ratios': [aspect, 0.3]} if side else None)
    ax = axes[0, 0]
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=height[order], s=point_size, cmap='turbo', vmin=-1.0, vmax=vmax,
                    linewidths=0, rasterized=True)
    ax.plot(path_positions[:, 0] - origin[0], path_positions[:, 1] - origin[1], 'k-', lw=0.8)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(title)
    fig.colorbar(sc, ax=ax, label='height above road [m]', shrink=0.8)
    if side:
        ax2 = axes[1, 0]
        ax2.scatter(xy[:, 0], height[order], c=height[order], s=point_size, cmap='turbo', vmin=-1.0, vmax=vmax,
                    linewidths=0, rasterized=True)
        ax2.set_xlabel('x [m]')
        ax2.set_ylabel('height [m]')
    fig.tight_layout()
    path_png = Path(path_png)
    path_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path_png, dpi=110)
    plt.close(fig)
    return path_png
