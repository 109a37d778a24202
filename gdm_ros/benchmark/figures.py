"""Benchmark pictures: top views of generated vs ground-truth maps, and the error-distance map of the paper's Fig. 5."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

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


def top_views(out: Path, gt: np.ndarray, maps: dict[str, np.ndarray], path: np.ndarray, ground: float,
              title: str) -> Path:
    """Ground truth and each generated map from above, coloured by height above the road (same scale)."""
    panels = [('ground truth', gt), *maps.items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.6), squeeze=False, sharex=True,
                             sharey=True)
    sc = None
    for ax, (name, pts) in zip(axes[0], panels):
        (p,) = _thin(pts)
        sc = _top(ax, p, p[:, 2] - ground, name, 'viridis', -1.0, 15.0, path)
    fig.colorbar(sc, ax=axes[0].tolist(), shrink=0.8, label='height above path ground [m]')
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
