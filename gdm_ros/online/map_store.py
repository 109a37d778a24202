"""The growing imagined map of a drive: tiles appended, cells remembered, a bounded view for publishing.

The full map is kept as generated (float64 world points + confidence). The 1 m cell keys every tile covered are
kept too, so the next tile can skip them: when the robot comes back to a place, the map made there stays as it
was. Publishing a multi-million-point map on every tile is wasteful, so above ``max_points`` the published view is
a voxel-downsampled copy, maintained tile by tile (never recomputed over the whole map).

Corrections (:meth:`MapStore.follow`): every tile added with its geometry (:class:`TileRecord`: stations by arc
length, centroids, the centroid of each point) follows a corrected track by the rigid fit of its stations
(:mod:`gdm_ros.online.corrections`), or is removed to be imagined again where the correction bends it more than
``bend`` metres. The map is then rebuilt in the order the tiles were first made, and a cell that two tiles now
cover stays with the first (its points in the later tile are dropped). A correction costs O(map); tiles cost
O(tile). Pure numpy.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from gdm_ros.corridor import cell_keys
from gdm_ros.errors import GdmError
from gdm_ros.online.corrections import rigid_fit
from gdm_ros.voxels import point_voxel_keys


@dataclass(frozen=True)
class RestoredTile:
    """A tile read back from a map journal: it counts as made and stays where it is (it has no record: the arc
    lengths of its stations belong to the track before the restart, so no correction can fit it).

    Attributes:
        stamp: header stamp of its tile message [ns].
        points: (P, 3) world points.
        confidence: (P,) in [0, 1].
        keys: the cell keys it covered.
    """

    stamp: int
    points: np.ndarray
    confidence: np.ndarray
    keys: np.ndarray


@dataclass(frozen=True)
class TileRecord:
    """A tile of the map, with what a correction needs to move it.

    Attributes:
        index: the claim index (its seed is ``seed + index``); a re-imagined tile keeps it.
        stamp: header stamp of its tile message [ns], unique per tile: a consumer's key for replacing it.
        start: arc length where it starts [m].
        end: arc length where it ends [m].
        station_s: (M,) track arc length of its stations [m].
        stations: (M, 3) their positions, as the tile's points were made (or last moved) for.
        centroids: (G, 3) its stage-1 centroids; ``keys[g]`` is the cell of ``centroids[g]``.
        group: (P,) int32 centroid of each point.
    """

    index: int
    stamp: int
    start: float
    end: float
    station_s: np.ndarray
    stations: np.ndarray
    centroids: np.ndarray
    group: np.ndarray


@dataclass(frozen=True)
class MovedTile:
    """A tile a correction moved: the record after the move and its points now (doubled cells dropped)."""

    record: TileRecord
    points: np.ndarray
    confidence: np.ndarray


@dataclass(frozen=True)
class Followed:
    """What :meth:`MapStore.follow` did: the tiles moved (to republish) and those removed (to imagine again)."""

    moved: list[MovedTile]
    removed: list[TileRecord]
    dropped_points: int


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
        cell: side of the cells of the tiles' keys (``corridor.spacing``) [m].
    """

    def __init__(self, max_points: int, voxel: float, cell: float = 1.0):
        if max_points < 1 or not voxel > 0 or not cell > 0:
            raise GdmError(f'MapStore needs max_points >= 1, voxel > 0 and cell > 0, got {max_points}, {voxel}, '
                           f'{cell}')
        self.max_points = int(max_points)
        self.voxel = float(voxel)
        self.cell = float(cell)
        self._reset()

    def _reset(self) -> None:
        self._points = _Growing((3,), np.float64)
        self._confidence = _Growing((), np.float32)
        self._keys = np.empty(0, dtype=np.int64)
        self._coarse_points = _Growing((3,), np.float64)
        self._coarse_confidence = _Growing((), np.float32)
        self._coarse_keys = np.empty(0, dtype=np.int64)
        self._tiles = 0
        # per tile, in the order first made: (record or None, first point, point count, its keys)
        self._layout: list[tuple[TileRecord | None, int, int, np.ndarray]] = []

    def __len__(self) -> int:
        return len(self._points)

    @property
    def tiles(self) -> int:
        return self._tiles

    @property
    def keys(self) -> np.ndarray:
        """Sorted unique int64 1 m cell keys covered so far (pass as ``skip_keys`` to the next tile)."""
        return self._keys

    @property
    def records(self) -> list[TileRecord]:
        """The tiles added with a record, in the order first made."""
        return [r for r, _, _, _ in self._layout if r is not None]

    def add_tile(self, points: np.ndarray, confidence: np.ndarray, keys: np.ndarray,
                 record: TileRecord | None = None) -> None:
        """Append one tile. Cost grows with the tile, not with the map (no re-sort of the whole map).

        Args:
            points: (P, 3) world points.
            confidence: (P,) in [0, 1].
            keys: the cell keys the tile covered (with a record: one per centroid, in the centroids' order).
            record: its geometry, so that corrections can move it; None: it stays where it is.

        Raises:
            GdmError: shapes disagree.
        """
        points = np.asarray(points, dtype=np.float64)
        confidence = np.asarray(confidence, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3 or confidence.shape != (len(points),):
            raise GdmError(f'tile shapes disagree: points {points.shape}, confidence {confidence.shape}')
        if record is not None and (len(record.group) != len(points) or len(record.centroids) != len(keys)):
            raise GdmError(f'tile record disagrees: {len(record.group)} groups for {len(points)} points, '
                           f'{len(record.centroids)} centroids for {len(keys)} keys')
        self._layout.append((record, len(self._points), len(points), np.asarray(keys, dtype=np.int64)))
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

    def follow(self, positions_at_s: Callable[[np.ndarray], np.ndarray], bend: float) -> Followed:
        """Make the map follow a corrected track (see the module docstring).

        Args:
            positions_at_s: the corrected track's positions at arc lengths (``PathTrack.positions_at_s``).
            bend: a tile whose stations the best rigid motion leaves farther than this from the corrected ones is
                removed, to be imagined again [m].

        Returns:
            The tiles moved, those removed, and the points dropped because their cell is now mapped twice.
        """
        points, confidence = self.full()
        tiles: list[tuple[TileRecord | None, np.ndarray, np.ndarray, np.ndarray]] = []
        moved_ids, removed = set(), []
        for record, first, count, keys in self._layout:
            pts, conf = points[first:first + count], confidence[first:first + count]
            if record is not None:
                new = positions_at_s(record.station_s)
                fit = rigid_fit(record.stations, new)
                if fit.residual > bend:
                    removed.append(record)
                    continue
                if float(np.abs(new - record.stations).max(initial=0.0)) > 1e-9:
                    centroids = fit.apply(record.centroids)
                    record = replace(record, stations=new, centroids=centroids)
                    pts, keys = fit.apply(pts), cell_keys(centroids, self.cell)
                    moved_ids.add(record.index)
            tiles.append((record, np.array(pts), np.array(conf), keys))
        self._reset()
        moved = []
        for record, pts, conf, keys in tiles:
            if record is not None:
                record, pts, conf, keys = self._drop_doubles(record, pts, conf, keys)
            self.add_tile(pts, conf, keys, record)
            if record is not None and record.index in moved_ids:
                moved.append(MovedTile(record, pts, conf))
        return Followed(moved, removed, sum(len(p) for _, p, _, _ in tiles) - len(self._points))

    def _drop_doubles(self, record: TileRecord, points: np.ndarray, confidence: np.ndarray,
                      keys: np.ndarray) -> tuple[TileRecord, np.ndarray, np.ndarray, np.ndarray]:
        """The tile without the centroids (and their points) whose cell an earlier tile covers: first made wins."""
        at = np.searchsorted(self._keys, keys)
        taken = np.zeros(len(keys), dtype=bool)
        inside = at < len(self._keys)
        taken[inside] = self._keys[at[inside]] == keys[inside]
        if not taken.any():
            return record, points, confidence, keys
        remap = np.cumsum(~taken) - 1
        keep_points = ~taken[record.group]
        record = replace(record, centroids=record.centroids[~taken],
                         group=remap[record.group[keep_points]].astype(np.int32))
        return record, points[keep_points], confidence[keep_points], keys[~taken]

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
