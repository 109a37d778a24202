"""The PNG top view of ``gdm_imagine``: a bounded sample of the streamed map, drawn coloured by height.

The map is written tile by tile and never held whole, so the picture is drawn from :class:`TopViewSample`, a
regular subsample kept while the tiles stream past (every k-th point of the map in generation order; k doubles
whenever the sample outgrows its bound), which looks the same as the whole map at the picture's resolution.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gdm_ros.errors import DataFormatError


class TopViewSample:
    """Every ``stride``-th point of a stream of point arrays, at most ``max_points`` of them.

    The points kept are those whose index in the whole stream is a multiple of ``stride``; when they exceed
    ``max_points`` every second one is dropped and ``stride`` doubles, so the sample stays regular over the whole
    map (early tiles are not favoured) and needs no estimate of the map's size.
    """

    def __init__(self, max_points: int = 400_000) -> None:
        """An empty sample that will hold at most ``max_points`` (>= 1) points."""
        self.max_points = max(1, int(max_points))
        self.stride = 1
        self.seen = 0
        self._parts: list[np.ndarray] = []
        self._kept = 0

    def add(self, points: np.ndarray) -> None:
        """Take the next ``points`` (P, >=3) of the stream (kept as float32 x y z)."""
        first = (-self.seen) % self.stride
        self.seen += len(points)
        part = np.asarray(points[first::self.stride, :3], dtype=np.float32)
        self._parts.append(part)
        self._kept += len(part)
        while self._kept > self.max_points:
            joined = np.concatenate(self._parts)[::2]  # stream indices 0, 2k, 4k, ...: multiples of 2k
            self._parts, self._kept = [joined], len(joined)
            self.stride *= 2

    @property
    def points(self) -> np.ndarray:
        """(S, 3) float32 sampled points in stream order."""
        return np.concatenate(self._parts) if self._parts else np.zeros((0, 3), dtype=np.float32)


def write_top_view(path: Path, points: np.ndarray, road_path: np.ndarray, title: str,
                   max_points: int = 400_000) -> None:
    """A PNG top view of ``points`` coloured by height, with the path drawn over it.

    Raises:
        DataFormatError: the PNG cannot be written.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    if len(points) > max_points:  # plotting cost, not map content: a regular subsample looks the same
        points = points[np.linspace(0, len(points) - 1, max_points).astype(np.int64)]
    everything = np.concatenate([points[:, :2], road_path[:, :2]]) if len(points) else road_path[:, :2]
    span = np.ptp(everything, axis=0) + 1.0
    scale = 10.0 / max(span)
    fig, ax = plt.subplots(figsize=(max(4.0, span[0] * scale + 2.0), max(4.0, span[1] * scale + 1.0)))
    if len(points):
        lo, hi = np.percentile(points[:, 2], [2, 98])
        sc = ax.scatter(points[:, 0], points[:, 1], c=points[:, 2], s=0.2, cmap='viridis', vmin=lo, vmax=hi,
                        linewidths=0, rasterized=True)
        fig.colorbar(sc, ax=ax, label='height z [m]', shrink=0.8)
    ax.plot(road_path[:, 0], road_path[:, 1], color='red', linewidth=0.8, label='path')
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(title)
    ax.legend(loc='upper right', fontsize='small')
    try:
        fig.savefig(path, dpi=150, bbox_inches='tight')
    except OSError as exc:
        raise DataFormatError(path, f'cannot write: {exc.strerror}') from exc
    finally:
        plt.close(fig)
