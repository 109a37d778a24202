"""Benchmark pictures: top views of generated vs ground-truth maps, and the error-distance map of the paper's Fig. 5."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scipy.spatial import cKDTree  # noqa: E402

from gdm_ros.metrics import nearest_distances  # noqa: E402

_MAX_PLOT_POINTS = 400_000


def _thin(points: np.ndarray, *extra: np.ndarray, seed: int = 0):
    """At most _MAX_PLOT_POINTS rows (random, seeded) so that big maps plot quickly and files stay small."""
    if len(points) <= _MAX_PLOT_POINTS:
        return (points, *extra)
    idx = np.sort(np.random.default_rng(seed).choice(len(points), _MAX_PLOT_POINTS, replace=False))
    return (points[idx], *(e[idx] for e in extra))


def _top(ax, points: np.ndarray, colour: np.ndarray, title: str, cmap: str, vmin: float, vmax: float,
         path: np.ndarray | None):
    order = np.argsort(colour)  # high points drawn last, as seen from above
    sc = ax.scatter(points[order, 0], points[order, 1], c=colour[order], s=0.05, cmap=cmap, vmin=vmin, vmax=vmax,
                    linewidths=0, rasterized=True)
    if path is not None:
        ax.plot(path[:, 0], path[:, 1], 'k-', lw=0.4)
    ax.set_title(title, fontsize=9)
    ax.set_aspect('equal')
    ax.tick_params(labelsize=6)
    return sc


def height_above_road(points: np.ndarray, path: np.ndarray, ground_offset: float) -> np.ndarray:
    """Height of each point above the road under the nearest path pose (hilly drives need the local road)."""
    _, idx = cKDTree(path[:, :2]).query(points[:, :2], k=1, workers=-1)
    return points[:, 2] - (path[idx, 2] - ground_offset)


def top_views(out: Path, gt: np.ndarray, maps: dict[str, np.ndarray], path: np.ndarray, ground_offset: float,
              title: str) -> Path:
    """Ground truth and each generated map from above, coloured by height above the road (same scale)."""
    panels = [('ground truth', gt), *maps.items()]
    span = np.ptp(gt[:, :2], axis=0) + 1.0
    cols = 1 if span[0] > 2.5 * span[1] else min(2, len(panels))  # long east-west drives: one panel a row
    rows = int(np.ceil(len(panels) / cols))
    panel_w = 11.0 / cols
    panel_h = float(np.clip(panel_w * span[1] / span[0], 1.6, 7.0))
    fig, axes = plt.subplots(rows, cols, figsize=(cols * panel_w + 1.2, rows * panel_h + 0.8), squeeze=False,
                             sharex=True, sharey=True, constrained_layout=True)
    sc = None
    for ax, (name, pts) in zip(axes.ravel(), panels):
        (p,) = _thin(pts)
        sc = _top(ax, p, height_above_road(p, path, ground_offset), name, 'viridis', -1.0, 15.0, path)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    fig.colorbar(sc, ax=axes.ravel().tolist(), shrink=0.8, label='height above the road [m]')
    fig.suptitle(title, fontsize=10)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def error_map(out: Path, gt: np.ndarray, gen: np.ndarray, path: np.ndarray, title: str,
              vmax: float = 5.0) -> Path:
    """Each generated point coloured by its distance to the nearest ground-truth point (paper Fig. 5)."""
    p, = _thin(gen)
    d = nearest_distances(gt, p)
    fig, ax = plt.subplots(figsize=(7, 6))
    sc = _top(ax, p, np.minimum(d, vmax), f'{title}  (median {np.median(d):.2f} m, mean {d.mean():.2f} m)',
              'jet', 0.0, vmax, path)
    fig.colorbar(sc, ax=ax, shrink=0.8, label=f'distance to ground truth [m] (clipped at {vmax:g})')
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out
