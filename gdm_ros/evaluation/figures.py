"""Benchmark pictures: top views of generated vs ground-truth maps, the error-distance map of the paper's Fig. 5, and
cross-sections (height above the road against the signed lateral offset from the path)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from gdm_ros.metrics import height_above_road, nearest_distances, path_frame  # noqa: E402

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
    drawn = []
    for ax, (name, pts) in zip(axes.ravel(), panels):
        (p,) = _thin(pts)
        drawn.append(_top(ax, p, height_above_road(p, path, ground_offset), name, 'viridis', -1.0, 15.0, path))
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    fig.colorbar(drawn[-1], ax=axes.ravel().tolist(), shrink=0.8, label='height above the road [m]')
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


def cross_section(out: Path, gt: np.ndarray, gen: np.ndarray, path: np.ndarray, ground_offset: float, title: str,
                  vehicle: tuple[float, float] = (1.5, 2.5), lateral: float = 40.0,
                  heights: tuple[float, float] = (-3.0, 25.0)) -> Path:
    """Density of the ground truth's and a generated map's points over (signed lateral offset from the path,
    height above the road), side by side on one logarithmic scale of the share of each map's points per cell;
    the rectangle is the volume the vehicle (half width, height) swept.

    Raises:
        PointCloudError: a cloud is empty or malformed.
        PathError: the path is malformed or too short.
    """
    bins = (np.arange(-lateral, lateral + 1e-9, 0.5), np.arange(heights[0], heights[1] + 1e-9, 0.25))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True, constrained_layout=True)
    images = []
    for ax, (name, pts) in zip(axes, (('ground truth', gt), ('imagined', gen))):
        frame = path_frame(pts, path, ground_offset)
        hist, _, _ = np.histogram2d(frame.lateral, frame.height, bins=bins)
        share = hist.T / max(len(pts), 1)
        images.append(ax.pcolormesh(bins[0], bins[1], np.ma.masked_equal(share, 0.0), cmap='magma_r',
                                    norm=LogNorm(vmin=1e-6, vmax=1e-2), rasterized=True))
        half_width, height = vehicle
        ax.add_patch(Rectangle((-half_width, 0.3), 2 * half_width, height - 0.3, fill=False, ec='tab:blue', lw=0.8))
        ax.axhline(0.0, color='0.6', lw=0.4)
        ax.set_title(f'{name} ({len(pts):,} points)', fontsize=9)
        ax.set_xlabel('lateral offset from the path [m] (left +)')
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel('height above the road [m]')
    fig.colorbar(images[-1], ax=axes.tolist(), shrink=0.9, label='share of the map\'s points per 0.5 x 0.25 m cell')
    fig.suptitle(title, fontsize=10)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
