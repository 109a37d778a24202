"""What generation returns: one chunk as it is made, and the whole map."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gdm_ros.pipeline.chunks import Chunk


@dataclass(frozen=True)
class ImaginedMap:
    """An imagined map.

    Attributes:
        points: (P, 3) float64 world points.
        confidence: (P,) float32 in [0, 1]; stage 2 defines it (:mod:`gdm_ros.stage2.denoising`: how settled each
        point's
            clean-position estimate was over the last sampler steps; 1 for kept sparse returns); 0 for the
            stage-1 baseline (``model=None``), whose points are the centroids themselves.
        keys: (G,) int64 world cell keys covered (:func:`gdm_ros.voxels.cell_keys`), unique.
        width_left: (M,) float64 left half-width of every generated station [m].
        width_right: (M,) float64 right half-width [m].
        seconds: wall time of the call [s].
        stations: (M,) float64 global arc length of the generated stations [m].
        path: (M, 3) float64 world positions of the generated stations.
        centroids: (G, 3) float64 stage-1 centroids, in the order of ``keys``.
        group: (P,) int64 index of each point's centroid.
    """

    points: np.ndarray
    confidence: np.ndarray
    keys: np.ndarray
    width_left: np.ndarray
    width_right: np.ndarray
    seconds: float
    stations: np.ndarray
    path: np.ndarray
    centroids: np.ndarray
    group: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class ChunkResult:
    """One generated chunk as :func:`imagine_chunks` yields it.

    Attributes:
        chunk: the stage-1 chunk (its corridor holds the cells, centroids, widths and stations it maps).
        points: (P, 3) float64 world points.
        confidence: (P,) float32 in [0, 1] (see :class:`ImaginedMap`).
        group: (P,) int64 index of each point's centroid in ``chunk.corridor.centroids``.
    """

    chunk: Chunk
    points: np.ndarray
    confidence: np.ndarray
    group: np.ndarray
