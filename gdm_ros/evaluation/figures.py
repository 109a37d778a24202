"""Benchmark pictures: top views of generated vs ground-truth maps, the error-distance map of the paper's Fig. 5, and
cross-sections (height above the road against the signed lateral offset from the path)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.layout_engine import ConstrainedLayoutEngine  # noqa: E402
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


def _panel_grid(count: int, span: np.ndarray, max_w: float = 13.0, max_h: float = 10.0) -> tuple[int, int, float]:
    """Rows, columns and scale (inches per metre) that draw ``count`` equal panels of ``span`` metres largest
    within ``max_w`` x ``max_h`` inches: side by side where the drive's shape allows, stacked for long east-west
    drives. On a tie the layout with more columns wins."""
    best = (1, count, 0.0)
    for cols in range(count, 0, -1):
        rows = int(np.ceil(count / cols))
        scale = min(max_w / (cols * span[0]), max_h / (rows * span[1]))
        if scale > best[2] * 1.0001:
            best = (rows, cols, scale)
    return best


def top_views(out: Path, gt: np.ndarray, maps: dict[str, np.ndarray], path: np.ndarray, ground_offset: float,
              title: str, sparse: np.ndarray | None = None) -> Path:
    """Ground truth and each generated map from above, coloured by height above the road, on one colour scale and
    one spatial scale: every panel has the same axis limits (the ground truth and the path, plus a margin), equal
    aspect, and the figure is sized to the drive's shape so the panels stand next to each other without gaps.
    ``sparse`` (N x 3, the sparse returns the maps were given) is marked on every generated map's panel."""
    panels = [('ground truth', gt), *maps.items()]
    extent = np.concatenate([gt[:, :2], path[:, :2]])
    lo, hi = extent.min(axis=0), extent.max(axis=0)
    margin = 0.03 * float(np.max(hi - lo)) + 2.0
    lo, hi = lo - margin, hi + margin
    span = hi - lo
    rows, cols, scale = _panel_grid(len(panels), span)
    fig, axes = plt.subplots(rows, cols, figsize=(cols * span[0] * scale + 1.4, rows * span[1] * scale + 0.9),
                             squeeze=False, sharex=True, sharey=True,
                             layout=ConstrainedLayoutEngine(w_pad=0.02, h_pad=0.02, wspace=0.0, hspace=0.0))
    drawn = []
    for ax, (name, pts) in zip(axes.ravel(), panels):
        (p,) = _thin(pts)
        drawn.append(_top(ax, p, height_above_road(p, path, ground_offset), f'{name} ({len(pts):,} points)',
                          'viridis', -1.0, 15.0, path))
        if sparse is not None and len(sparse) and name != 'ground truth':
            ax.scatter(sparse[:, 0], sparse[:, 1], s=9, marker='o', facecolors='none', edgecolors='red',
                       linewidths=0.6, label=f'sparse returns given ({len(sparse)})', zorder=3)
            ax.legend(loc='best', fontsize=7, framealpha=0.8, markerscale=1.5)
    for ax in axes.ravel():
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect('equal', adjustable='box')
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel('x [m]', fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel('y [m]', fontsize=7)
    fig.colorbar(drawn[-1], ax=axes.ravel().tolist(), shrink=0.8, aspect=30, pad=0.01,
                 label='height above the road [m]')
    fig.suptitle(title, fontsize=10)
    fig.savefig(out, dpi=130, bbox_inches='tight', pad_inches=0.05)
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
