"""The any-shape experiment (paper Sec. IV-C): noisy maps of hand-made outlines, denoised by the model.

The paper fills an outline with points every 1 m, adds Gaussian noise and denoises. In gdm_ros the points every
1 m are the stage-1 centroids, and groups are framed by a path, so each outline is described by the path that
sweeps it with a half-width: a straight band 200 m x 20 m (a 200 m line, w = 10 m), its curved version (an S-bend),
a ring 120 m in outer diameter (a circle of radius 50 m, w = 10 m), and a 200 m x 200 m square (a serpentine of
ten 20 m wide lanes, w = 10 m; cells already filled by an earlier lane are not filled twice).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gdm_ros.config import GdmConfig  # noqa: E402
from gdm_ros.pipeline.imagine import imagine  # noqa: E402

HALF_WIDTH = 10.0


@dataclass(frozen=True)
class Shape:
    """A named outline as a sweeping path (z = ground, the path frame on the road)."""

    name: str
    path: np.ndarray


def _line(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.stack([x, y, np.zeros_like(x)], axis=1)


def shapes() -> list[Shape]:
    """The paper's four outlines."""
    s = np.arange(0.0, 200.0 + 1e-9, 0.5)
    theta = np.linspace(0.0, 2.0 * np.pi, 760)
    lanes = []
    for k in range(10):
        y = -90.0 + 20.0 * k
        xs = np.arange(-100.0 + HALF_WIDTH, 100.0 - HALF_WIDTH + 1e-9, 0.5)
        lanes.append(_line(xs if k % 2 == 0 else xs[::-1], np.full_like(xs, y)))
    return [
        Shape('straight band 200 x 20 m', _line(s, np.zeros_like(s))),
        Shape('curved band', _line(s, 25.0 * np.sin(s / 200.0 * 2.0 * np.pi))),
        Shape('ring, 120 m diameter', _line(50.0 * np.cos(theta), 50.0 * np.sin(theta))),
        Shape('square 200 x 200 m', np.concatenate(lanes)),
    ]


def shape_config(config: GdmConfig) -> GdmConfig:
    """Mode 1 at the shape's half-width, path frame on the ground."""
    return config.replace(corridor=dataclasses.replace(config.corridor, mode=1, width=HALF_WIDTH,
                                                       ground_offset=0.0))


def noisy_map(shape: Shape, config: GdmConfig, seed: int) -> np.ndarray:
    """P_T = C + eps: every centroid repeated ``points_per_group`` times plus standard Gaussian noise."""
    stage1 = imagine(shape.path, None, config, None, seed=seed)
    counts = np.full(len(stage1.centroids), max(1, int(round(config.imagine.points_per_meter
                                                               / (2 * HALF_WIDTH + 1)))))
    rng = np.random.default_rng(seed)
    base = np.repeat(stage1.centroids, counts, axis=0)
    return base + rng.standard_normal(base.shape)


def run_anyshape(out_dir: Path, config: GdmConfig, model: Any, seed: int = 0) -> list[dict[str, Any]]:
    """Denoise every shape, write one before/after PNG per shape (``anyshape_<shape>.png``), return a summary row
    per shape."""
    cfg = shape_config(config)
    rows = []
    for k, shape in enumerate(shapes()):
        before = noisy_map(shape, cfg, seed)
        after = imagine(shape.path, None, cfg, model, seed=seed)
        slug = ['straight', 'curved', 'ring', 'square'][k]
        png = out_dir / f'anyshape_{slug}.png'
        _plot(png, shape.name, before, after.points)
        z = after.points[:, 2]
        rows.append({'shape': shape.name, 'png': png.name, 'points': len(after.points),
                     'seconds': after.seconds, 'z_p5': float(np.percentile(z, 5)),
                     'z_p95': float(np.percentile(z, 95))})
    return rows


def _plot(path: Path, title: str, before: np.ndarray, after: np.ndarray) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    for ax, pts, name in ((axes[0], before, 'noisy map P_T (top)'), (axes[1], after, 'denoised P_0 (top)')):
        sc = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.05, cmap='viridis', vmin=-1, vmax=12,
                        linewidths=0, rasterized=True)
        ax.set_aspect('equal')
        ax.set_title(name, fontsize=9)
    fig.colorbar(sc, ax=axes[:2].tolist(), shrink=0.8, label='height [m]')
    axes[2].hist(before[:, 2], bins=80, alpha=0.5, label='P_T', density=True)
    axes[2].hist(after[:, 2], bins=80, alpha=0.5, label='P_0', density=True)
    axes[2].set_xlabel('height [m]')
    axes[2].legend(fontsize=8)
    fig.suptitle(f'any shape: {title}', fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)

