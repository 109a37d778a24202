"""Joining per-chunk results into one :class:`~gdm_ros.pipeline.results.ImaginedMap`.

Every generator that walks :func:`gdm_ros.pipeline.chunks.iter_chunks` (the model, the stage-1 baseline, the corridor
extrusion) produces, per chunk, points with a confidence and a centroid index; what the map records about the chunk
besides (its cells, centroids, widths, stations, path) comes from the chunk's corridor alone. :class:`MapAssembly`
keeps that bookkeeping in one place, so the generators cannot disagree on it.
"""
from __future__ import annotations

import time
import numpy as np
from numpy.typing import DTypeLike

from gdm_ros.pipeline.results import ImaginedMap
from gdm_ros.stage1.corridor import Corridor

#: ImaginedMap attribute -> (empty shape, dtype) used when no chunk contributed
_EMPTY: dict[str, tuple[tuple[int, ...], DTypeLike]] = {
    'points': ((0, 3), np.float64), 'confidence': ((0,), np.float32), 'group': ((0,), np.int64),
    'keys': ((0,), np.int64), 'centroids': ((0, 3), np.float64), 'width_left': ((0,), np.float64),
    'width_right': ((0,), np.float64), 'stations': ((0,), np.float64), 'path': ((0, 3), np.float64),
}


class MapAssembly:
    """Per-chunk results of one call, in chunk order, joined by :meth:`build`.

    Group indices are made global: chunk k's ``group`` values are offset by the centroids of the chunks before it,
    so ``group`` indexes ``centroids`` of the joined map.
    """

    def __init__(self, started: float | None = None) -> None:
        """Start an empty map; ``started`` is the ``time.perf_counter()`` the map's ``seconds`` count from."""
        self._t0 = time.perf_counter() if started is None else started
        self._parts: dict[str, list[np.ndarray]] = {name: [] for name in _EMPTY}
        self._groups = 0

    def add(self, corridor: Corridor, points: np.ndarray, confidence: np.ndarray, group: np.ndarray | None) -> None:
        """Record one chunk: its generated points and what its corridor says about the chunk.

        Args:
            corridor: the chunk's stage-1 corridor.
            points: (P, 3) generated points.
            confidence: (P,) per-point confidence.
            group: (P,) index of each point's centroid in ``corridor.centroids``; None: the points belong to no
                centroid (``group`` -1 in the map).
        """
        points = np.asarray(points, dtype=np.float64)
        if group is None:
            joined_group = np.full(len(points), -1, dtype=np.int64)
        else:
            joined_group = np.asarray(group, dtype=np.int64) + self._groups
        emitted = corridor.emitted_stations
        self._append(points=points, confidence=np.asarray(confidence, dtype=np.float32),
                     group=joined_group, keys=corridor.keys,
                     centroids=corridor.centroids, width_left=corridor.width_left[emitted],
                     width_right=corridor.width_right[emitted], stations=corridor.path.s[emitted],
                     path=corridor.path.points[emitted])
        self._groups += len(corridor)

    def build(self) -> ImaginedMap:
        """The joined map; ``seconds`` counts from ``started`` (default: this object's creation)."""
        joined = {name: np.concatenate(parts) if parts else np.zeros(*_EMPTY[name])
                  for name, parts in self._parts.items()}
        return ImaginedMap(points=joined['points'], confidence=joined['confidence'], keys=joined['keys'],
                           width_left=joined['width_left'], width_right=joined['width_right'],
                           seconds=time.perf_counter() - self._t0, stations=joined['stations'],
                           path=joined['path'], centroids=joined['centroids'], group=joined['group'])

    def _append(self, **arrays: np.ndarray) -> None:
        for name, values in arrays.items():
            self._parts[name].append(values)
