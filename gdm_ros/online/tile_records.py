"""The tiles of the map store: what a tile record holds, how the store keeps a tile, what a change returns.

Kept apart from :mod:`gdm_ros.online.map_store` (which keeps the tiles and changes them) so that the jobs, the
session and the journal can name a tile without the store's machinery.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TileAnchor:
    """What a journal keeps of a tile so that, after a restart, the tile can follow corrections again: when it was
    made for (the stamps of its stations: arc lengths belong to one run's track, stamps to the drive) and which of
    its points belong to which centroid (the points are in centroid order, so a count per centroid says it).

    Attributes:
        index: the tile's claim index.
        stamp: header stamp of its tile message [ns].
        station_stamps: (M,) int64 [ns], increasing.
        stations: (M, 3) the stations' positions as the tile's points were made (or last moved) for.
        centroids: (G, 3) its stage-1 centroids.
        counts: (G,) points of each centroid.
    """

    index: int
    stamp: int
    station_stamps: np.ndarray
    stations: np.ndarray
    centroids: np.ndarray
    counts: np.ndarray

    @classmethod
    def of(cls, record: TileRecord) -> TileAnchor | None:
        """The anchor of a live tile; None when its record lacks station stamps or its points are not in centroid
        order (then a journal restores it to stay where it is)."""
        group = np.asarray(record.group, dtype=np.int64)
        if record.station_stamps is None or (len(group) > 1 and np.any(np.diff(group) < 0)):
            return None
        counts = np.bincount(group, minlength=len(record.centroids)) if len(group) else \
            np.zeros(len(record.centroids), dtype=np.int64)
        return cls(record.index, record.stamp, np.asarray(record.station_stamps, dtype=np.int64),
                   np.asarray(record.stations, dtype=np.float64), np.asarray(record.centroids, dtype=np.float64),
                   counts)

    def record(self, station_s: np.ndarray) -> TileRecord:
        """Its record on a track that holds its stamps at arc lengths ``station_s``."""
        group = np.repeat(np.arange(len(self.counts)), self.counts)
        return TileRecord(self.index, self.stamp, float(station_s[0]), float(station_s[-1]), station_s,
                          self.stations, self.centroids, group, self.station_stamps)


@dataclass(frozen=True)
class RestoredTile:
    """A tile read back from a map journal. It counts as made and stays where it is until the track holds the
    stamps of its stations again (a full-history path after the restart): then its anchor makes it a tile with a
    record, which later corrections move like any other. Without an anchor (a journal of format 1) it never moves.

    Attributes:
        stamp: header stamp of its tile message [ns].
        points: (P, 3) world points.
        confidence: (P,) in [0, 1].
        keys: the cell keys it covered (in its anchor's centroid order when it has one).
        anchor: its stations and groups, or None.
    """

    stamp: int
    points: np.ndarray
    confidence: np.ndarray
    keys: np.ndarray
    anchor: TileAnchor | None = None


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
        station_stamps: (M,) int64 stamp of each station on the track it was made on [ns] (None: not known), what
            a journal keeps to find the stations again after a restart.
    """

    index: int
    stamp: int
    start: float
    end: float
    station_s: np.ndarray
    stations: np.ndarray
    centroids: np.ndarray
    group: np.ndarray
    station_stamps: np.ndarray | None = None


@dataclass(frozen=True)
class StoredTile:
    """One tile as the store holds it (arrays read-only, never changed: a correction or a revisit makes a new one):
    its record (None: restored), a float64 ``origin``, (P, 3) float32 ``offsets`` (points minus it), (P,) float16
    ``confidence``, its int64 cell ``keys`` and ``coarse``, the sorted indices of its points in the voxel view, and
    for a restored tile the anchor that gives it a record once the track holds its stamps."""

    record: TileRecord | None
    origin: np.ndarray
    offsets: np.ndarray
    confidence: np.ndarray
    keys: np.ndarray
    coarse: np.ndarray
    anchor: TileAnchor | None = None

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
            arrays += [] if r.station_stamps is None else [r.station_stamps]
        if self.anchor is not None:
            a = self.anchor
            arrays += [a.station_stamps, a.stations, a.centroids, a.counts]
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
