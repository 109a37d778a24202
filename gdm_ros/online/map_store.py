"""The growing imagined map of a drive: tiles appended, cells remembered, a bounded view for publishing.

The full map is kept as generated (float64 world points + confidence). The 1 m cell keys every tile covered are
kept too, so the next tile can skip them: when the robot comes back to a place, the map made there stays as it
was. Publishing a multi-million-point map on every tile is wasteful, so above ``max_points`` the published view is
a voxel-downsampled copy, maintained tile by tile (never recomputed over the whole map). Pure numpy.
"""
from __future__ import annotations

import numpy as np

from gdm_ros.errors import GdmError
from gdm_ros.voxels import point_voxel_keys


def _sorted_insert(sorted_keys: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge ``keys`` into a sorted unique array in O(n log m + m) (one memmove, no re-sort of the whole set).

    Returns:
        ``(merged, new)``: the merged sorted array and a mask of the ``keys`` that were not in it yet.
    """
    keys = np.asarray(keys, dtype=np.int64)
    at = np.searchsorted(sorted_keys, keys)
    present = np.zeros(len(keys), dtype=bool)
    inside = at < len(sorted_keys)
    present[inside] = sorted_keys[at[inside]] == keys[inside]
    fresh = np.unique(keys[~present])
    merged = np.insert(sorted_keys, np.searchsorted(sorted_keys, fresh), fresh)
    return merged, ~present


class _Growing:
    """An append-only array with amortised doubling, so the whole content is a view, not a concatenation."""

    def __init__(self, shape: tuple[int, ...], dtype):
        self._data = np.empty((1024, *shape), dtype=dtype)
        self._n = 0

    def append(self, values: np.ndarray) -> None:
        need = self._n + len(values)
        if need > len(self._data):
            grown = np.empty((max(need, 2 * len(self._data)), *self._data.shape[1:]), dtype=self._data.dtype)
            grown[:self._n] = self._data[:self._n]
            self._data = grown
        self._data[self._n:need] = values
        self._n = need

    def view(self) -> np.ndarray:
        out = self._data[:self._n]
        out.flags.writeable = False
        return out

    def __len__(self) -> int:
        return self._n


class MapStore:
    """Tiles of the imagined map.

    Args:
        max_points: largest number of points published at once; above it the view is downsampled.
        voxel: voxel size of the downsampled view [m].
    """

    def __init__(self, max_points: int, voxel: float):
        if max_points < 1 or not voxel > 0:
            raise GdmError(f'MapStore needs max_points >= 1 and voxel > 0, got {max_points}, {voxel}')
        self.max_points = int(max_points)
        self.voxel = float(voxel)
        self._points = _Growing((3,), np.float64)
        self._confidence = _Growing((), np.float32)
        self._keys = np.empty(0, dtype=np.int64)
        self._coarse_points = _Growing((3,), np.float64)
        self._coarse_confidence = _Growing((), np.float32)
        self._coarse_keys = np.empty(0, dtype=np.int64)
        self._tiles = 0

    def __len__(self) -> int:
        return len(self._points)

    @property
    def tiles(self) -> int:
        return self._tiles

    @property
    def keys(self) -> np.ndarray:
        """Sorted unique int64 1 m cell keys covered so far (pass as ``skip_keys`` to the next tile)."""
        return self._keys

    def add_tile(self, points: np.ndarray, confidence: np.ndarray, keys: np.ndarray) -> None:
        """Append one tile. Cost grows with the tile, not with the map (no re-sort of the whole map).

        Args:
            points: (P, 3) world points.
            confidence: (P,) in [0, 1].
            keys: the 1 m cell keys the tile covered.

        Raises:
            GdmError: shapes disagree.
        """
        points = np.asarray(points, dtype=np.float64)
        confidence = np.asarray(confidence, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3 or confidence.shape != (len(points),):
            raise GdmError(f'tile shapes disagree: points {points.shape}, confidence {confidence.shape}')
        self._points.append(points)
        self._confidence.append(confidence)
        self._keys, _ = _sorted_insert(self._keys, keys)
        self._tiles += 1
        # One point per voxel, and only voxels the coarse view does not hold yet (tiles may touch at seams).
        vk = point_voxel_keys(points, self.voxel)
        _, first = np.unique(vk, return_index=True)
        self._coarse_keys, fresh = _sorted_insert(self._coarse_keys, vk[first])
        first = np.sort(first[fresh])
        self._coarse_points.append(points[first])
        self._coarse_confidence.append(confidence[first])

    def full(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole map: (P, 3) float64 points and (P,) float32 confidence (read-only views)."""
        return self._points.view(), self._confidence.view()

    def view(self) -> tuple[np.ndarray, np.ndarray]:
        """The map to publish: the full map up to ``max_points``, else the voxel view (strided to the cap)."""
        if len(self._points) <= self.max_points:
            return self.full()
        pts, conf = self._coarse_points.view(), self._coarse_confidence.view()
        if len(pts) > self.max_points:
            pick = np.linspace(0, len(pts) - 1, self.max_points).astype(np.int64)
            pts, conf = pts[pick], conf[pick]
        return pts, conf
