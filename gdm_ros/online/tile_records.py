"""The tiles of the map store: what a tile record holds, how the store keeps a tile, what a change returns.

Kept apart from :mod:`gdm_ros.online.map_store` (which keeps the tiles and changes them) so that the jobs, the
session and the journal can name a tile without the store's machinery.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
        group: (P,) centroid of each point (int; the store keeps it as the smallest unsigned type that fits).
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
class StoredTile:
    """One tile as the store holds it (arrays read-only, never changed: a correction or a revisit makes a new one):
    its record (None: restored), a float64 ``origin``, (P, 3) float32 ``offsets`` (points minus it), (P,) float16
    ``confidence``, its int64 cell ``keys`` and ``coarse``, the sorted indices of its points in the voxel view."""

    record: TileRecord | None
    origin: np.ndarray
    offsets: np.ndarray
    confidence: np.ndarray
    keys: np.ndarray
    coarse: np.ndarray

    def points(self, pick: np.ndarray | slice = slice(None)) -> np.ndarray:
        """(P, 3) float64 world points (or those at ``pick``)."""
        return self.origin + self.offsets[pick].astype(np.float64)

    def confidence32(self, pick: np.ndarray | slice = slice(None)) -> np.ndarray:
        """(P,) float32 confidence (or that at ``pick``)."""
        return self.confidence[pick].astype(np.float32)

    @property
    def nbytes(self) -> int:
        """Bytes of its arrays, its record's included."""
        arrays = [self.origin, self.offsets, self.confidence, self.keys, self.coarse]
        if self.record is not None:
            r = self.record
            arrays += [r.station_s, r.stations, r.centroids, r.group]
        return sum(a.nbytes for a in arrays)


class MovedTile:
    """A tile a correction moved: the record after the move and its points now (doubled cells dropped).

    Its points are decoded on each access: a correction that moves every tile must not hold a float64 copy of all.
    """

    def __init__(self, record: TileRecord, stored: StoredTile) -> None:
        self.record = record
        self._stored = stored

    @property
    def points(self) -> np.ndarray:
        """(P, 3) float64 world points."""
        return self._stored.points()

    @property
    def confidence(self) -> np.ndarray:
        """(P,) float32."""
        return self._stored.confidence32()


@dataclass(frozen=True)
class GaveWay:
    """What :meth:`MapStore.give_way` did: the tiles rewritten (to republish), the cells freed and moved."""

    moved: list[MovedTile]
    freed: int
    lifted: int


@dataclass(frozen=True)
class Followed:
    """What :meth:`MapStore.follow` did: the tiles moved (to republish) and those removed (to imagine again)."""

    moved: list[MovedTile]
    removed: list[TileRecord]
    dropped_points: int
