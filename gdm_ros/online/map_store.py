"""The growing imagined map of a drive: tiles appended, cells remembered, a bounded view for publishing.

The map is kept per tile, compactly, because a long drive holds tens of millions of points (100 km: ~33 M) in a
node whose whole budget is 1.5 GiB: each tile's points as float32 offsets from a float64 tile origin (a tile spans
tens of metres, so the offsets keep ~1e-5 m where float32 world coordinates would lose millimetres tens of km from
the origin; the published PointCloud2 is float32 absolute anyway), confidence as float16 (its rounding, at most
2**-11 relative, is far below what a confidence means, and it needs no scale to agree on; uint8 would save one more
byte at a 1/255 step), and each point's centroid in the smallest unsigned type that holds the tile's centroids.
Every array is sized exactly (no growth slack). The 1 m cell keys every tile covered are kept too, so the next tile
can skip them: when the robot comes back to a place, the map made there stays (but for the cells nearer to the
new pass, which give way to it: revisits, below). Publishing a multi-million-point map on every tile is wasteful,
so above ``max_points`` the published view is a voxel-downsampled one: each tile keeps the indices of its points
that are the first in a voxel no earlier tile holds (maintained tile by tile, never recomputed over the whole map)
and the view is gathered from them, strided to the cap tile by tile.

Only :meth:`MapStore.full` (small maps, tests) copies the whole map: :meth:`MapStore.chunks` gives it tile by tile
(to stream a PLY), :meth:`MapStore.view` is at most ``max_points``, a correction rewrites one tile at a time.

Corrections (:meth:`MapStore.follow`): every tile added with its geometry (:class:`TileRecord`: stations by arc
length, centroids, the centroid of each point) follows a corrected track by the rigid fit of its stations, blended
into the track's own correction near its ends so that seams stay closed (:mod:`gdm_ros.online.corrections`), or
is removed to be imagined again where the correction bends it more than ``bend`` metres or leaves a hole in its
lane. The map is rebuilt in the order the tiles were first made from the first tile the correction changes on (the
tiles before it stay as they are); as each is put back, the earlier tiles that moved otherwise give way to its road
as at a revisit (two passes of a street drifted apart differently), and a cell that two tiles still cover stays
with the first: a correction costs the tiles it reaches back to (plus O(cells) for the cell keys).

Revisits (:meth:`MapStore.give_way`, :mod:`gdm_ros.online.revisits`): before a tile is imagined, the earlier
tiles' centroids that lie nearer to its road than to their own stations free their cells or move onto its road's
height; those tiles are rewritten in place (their order and the rest of the map stay). Pure numpy.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Callable, Iterator, Sequence

import numpy as np

from gdm_ros.errors import GdmError
from gdm_ros.online.corrections import LANE_HOLE, RigidFit, bare_lanes, rigid_fit, stations_moved, tile_motion
from gdm_ros.online.revisits import GiveWay, NewRoad, RoadRule
from gdm_ros.online.store_boxes import cell_box, centroid_extent, frozen, index_dtype, voxel_box
from gdm_ros.online.tile_records import Followed, GaveWay, MovedTile, StoredTile, TileAnchor, TileRecord
from gdm_ros.voxels import CellSet, cell_keys, in_sorted, point_voxel_keys


#: how many of the last tiles' view voxels are kept at hand
_RECENT = 4


class MapStore:
    """Tiles of the imagined map.

    Args:
        max_points: largest number of points published at once; above it the view is downsampled.
        voxel: voxel size of the downsampled view [m].
        cell: side of the cells of the tiles' keys (``corridor.spacing``) [m].

    Raises:
        GdmError: a bound is not positive.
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
        self._keys = CellSet()
        # (T, 2, 3) lowest and highest voxel indices of each tile's points (as point_voxel_keys packs them)
        self._boxes = np.empty((64, 2, 3), dtype=np.int64)  # grown by doubling
        self._extents = np.empty((64, 2, 2))  # the x-y box of each tile's centroids (a revisit's first test)
        self._cell_boxes = np.empty((64, 2, 2), dtype=np.int64)  # ... and of its cells (restored tiles too)
        self._stored: list[StoredTile] = []  # in the order first made
        # the voxels the view took from the last few tiles (sorted keys) by their place in _stored: the next tile
        # usually meets the one before it, and recomputing those is most of a tile's cost
        self._recent: dict[int, np.ndarray] = {}
        self._points = 0
        self._coarse = 0
        self.waiting = 0  # restored tiles with an anchor and no record yet

    def __len__(self) -> int:
        return self._points

    @property
    def tiles(self) -> int:
        return len(self._stored)

    @property
    def keys(self) -> np.ndarray:
        """Sorted unique int64 1 m cell keys covered so far (the whole map's; a tile skips :meth:`keys_near`)."""
        return self._keys.sorted_keys()

    @property
    def records(self) -> list[TileRecord]:
        """The tiles added with a record, in the order first made."""
        return [t.record for t in self._stored if t.record is not None]

    @property
    def nbytes(self) -> int:
        """Bytes held in the store's arrays (points, confidence, records, cell keys, the voxel view's indices)."""
        return sum(t.nbytes for t in self._stored) + self._keys.nbytes + self._boxes.nbytes

    def add_tile(self, points: np.ndarray, confidence: np.ndarray, keys: np.ndarray,
                 record: TileRecord | None = None, anchor: TileAnchor | None = None) -> None:
        """Append one tile. Cost grows with the tile, not with the map (no re-sort of the whole map).

        Args:
            points: (P, 3) world points.
            confidence: (P,) in [0, 1].
            keys: the cell keys the tile covered (with a record: one per centroid, in the centroids' order).
            record: its geometry, so that corrections can move it; None: it stays where it is (until
                :meth:`anchor` gives it one from ``anchor``).
            anchor: without a record, a journal tile's stations by stamp and its points per centroid.

        Raises:
            GdmError: shapes disagree.
        """
        points = np.asarray(points, dtype=np.float64)
        confidence = np.asarray(confidence)
        if points.ndim != 2 or points.shape[1] != 3 or confidence.shape != (len(points),):
            raise GdmError(f'tile shapes disagree: points {points.shape}, confidence {confidence.shape}')
        if record is not None and (len(record.group) != len(points) or len(record.centroids) != len(keys)):
            raise GdmError(f'tile record disagrees: {len(record.group)} groups for {len(points)} points, '
                           f'{len(record.centroids)} centroids for {len(keys)} keys')
        if anchor is not None and (int(anchor.counts.sum()) != len(points) or len(anchor.centroids) != len(keys)):
            raise GdmError(f'tile anchor disagrees: {int(anchor.counts.sum())} grouped points for {len(points)}, '
                           f'{len(anchor.centroids)} centroids for {len(keys)} keys')
        # the middle of its box to a whole metre (its finite points: one NaN must not make the whole tile NaN)
        finite = points[np.isfinite(points).all(axis=1)]
        origin = np.round(0.5 * (finite.min(axis=0) + finite.max(axis=0))) if len(finite) else np.zeros(3)
        self._append(record, origin, (points - origin).astype(np.float32), confidence.astype(np.float16),
                     np.array(keys, dtype=np.int64), None if record is not None else anchor)  # a copy: made read-only

    def keys_near(self, points: np.ndarray, reach: float) -> np.ndarray:
        """Sorted unique cell keys of the tiles whose cells reach into the x-y box of ``points`` grown by ``reach``
        [m]: every mapped cell in it (and some around it). What a tile there skips, without the whole map's keys
        (100 km: 1.8 M decoded and box-tested for every tile, the largest part of a tile's growth with the map)."""
        xy = np.asarray(points, dtype=np.float64).reshape(-1, 3)[:, :2]
        if not len(xy):
            return np.zeros(0, np.int64)
        lo = np.floor((xy.min(axis=0) - reach) / self.cell).astype(np.int64) - 1
        hi = np.floor((xy.max(axis=0) + reach) / self.cell).astype(np.int64) + 1
        return self._keys_meeting(np.stack([lo, hi]))

    def _keys_meeting(self, box: np.ndarray) -> np.ndarray:
        """Sorted unique cell keys of the tiles whose cells reach into ``box`` ((2, 2) lowest, highest cell)."""
        boxes = self._cell_boxes[:len(self._stored)]
        meets = np.flatnonzero(np.all((boxes[:, 0] <= box[1]) & (boxes[:, 1] >= box[0]), axis=1)).tolist()
        return np.unique(np.concatenate([self._stored[i].keys for i in meets])) if meets else np.zeros(0, np.int64)

    def anchor(self, arc_lengths: Callable[[np.ndarray], np.ndarray | None]) -> int:
        """Give the restored tiles whose station stamps the track holds again their record (corrections move them
        from now on: :class:`~gdm_ros.online.tile_records.RestoredTile`); returns how many.

        Args:
            arc_lengths: the track's arc lengths at stamps, None where it lacks any (``PathTrack.arc_lengths``).
        """
        count = 0
        for i, tile in enumerate(self._stored):
            if tile.anchor is None:
                continue
            station_s = arc_lengths(tile.anchor.station_stamps)
            if station_s is None:
                continue
            record = tile.anchor.record(station_s)
            record = replace(record, group=frozen(record.group.astype(index_dtype(len(tile.keys)))))
            self._stored[i] = replace(tile, record=record, anchor=None)
            self._extents[i] = centroid_extent(record)
            count += 1
        self.waiting -= count
        return count

    def _append(self, record: TileRecord | None, origin: np.ndarray, offsets: np.ndarray, confidence: np.ndarray,
                keys: np.ndarray, anchor: TileAnchor | None = None) -> StoredTile:
        """Store a tile given as the store holds it: its cell keys join the map's, its first voxels the view."""
        if record is not None:
            record = replace(record, group=frozen(np.asarray(record.group).astype(index_dtype(len(keys)))))
        stored = StoredTile(record, frozen(origin), frozen(offsets), frozen(confidence), frozen(keys),
                            frozen(np.empty(0, dtype=np.uint16)), anchor)
        self._keys.add(keys)
        coarse, taken, box = self._first_in_voxels(stored.points())
        stored = replace(stored, coarse=frozen(coarse.astype(index_dtype(len(offsets)))))
        self._recent[len(self._stored)] = taken
        self._recent.pop(len(self._stored) - _RECENT, None)
        if len(self._stored) == len(self._boxes):
            self._boxes = np.concatenate([self._boxes, np.empty_like(self._boxes)])
            self._extents = np.concatenate([self._extents, np.empty_like(self._extents)])
            self._cell_boxes = np.concatenate([self._cell_boxes, np.empty_like(self._cell_boxes)])
        self._boxes[len(self._stored)] = box
        self._extents[len(self._stored)] = centroid_extent(record)
        self._cell_boxes[len(self._stored)] = cell_box(keys)
        self._stored.append(stored)
        self.waiting += anchor is not None
        self._points += len(offsets)
        self._coarse += len(stored.coarse)
        return stored

    def _first_in_voxels(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The view's share of a new tile: the first of its points in each voxel that no earlier tile holds (tiles
        touch at seams and a loop comes back), as sorted indices, those voxels' sorted keys, and the box of all its
        voxels.

        The voxels of earlier tiles are not kept (8 bytes each, most of a point's cost): those of the few tiles
        whose box meets this one are recomputed from their view points, so a tile costs its neighbours' size, not
        the map's. The voxels are those of the points as stored, so that the view holds one point per voxel exactly.
        """
        vk = point_voxel_keys(points, self.voxel)
        keys, first = np.unique(vk, return_index=True)
        box = voxel_box(keys)
        if self._stored and len(keys):
            boxes = self._boxes[:len(self._stored)]
            meets = np.all((boxes[:, 0] <= box[1]) & (boxes[:, 1] >= box[0]), axis=1)
            for i in np.flatnonzero(meets).tolist():
                if not len(keys):
                    break
                held = self._recent.get(i)
                if held is None:
                    near = self._stored[i]
                    held = point_voxel_keys(near.points(near.coarse), self.voxel)
                at = np.minimum(np.searchsorted(keys, held), max(len(keys) - 1, 0))
                fresh = np.ones(len(keys), dtype=bool)
                fresh[at[keys[at] == held]] = False
                keys, first = keys[fresh], first[fresh]
        return np.sort(first), keys, box

    def follow(self, positions_at_s: Callable[[np.ndarray], np.ndarray], bend: float,
               half_lane: float = 1.5, revisit: RoadRule | None = None) -> Followed:
        """Make the map follow a corrected track (see the module docstring), one tile at a time.

        Args:
            positions_at_s: the corrected track's positions at arc lengths (``PathTrack.positions_at_s``).
            bend: a tile whose stations the best rigid motion leaves farther than this from the corrected ones is
                removed, to be imagined again [m].
            half_lane: a tile (from the first one changed on) whose lane, its stations and this far either side,
                has ground no tile maps is removed too, to be imagined again (:func:`~.corrections.unmapped`) [m].
            revisit: how a tile's road is laid: with it, as each tile from the first one changed on is put back, the
                earlier tiles give way to its road (:meth:`give_way`) before its cells are compared with theirs,
                so that a cell goes to the pass it is nearer to now; None: a doubled cell stays with the first made.

        Returns:
            The tiles moved, those removed, and the points dropped because their cell is now mapped twice.
        """
        news = self._corrected_stations(positions_at_s)
        first = next((i for i, new in enumerate(news)
                      if new is not None and stations_moved(self._record(i).stations, new)), None)
        if first is None:
            return Followed([], [], 0)
        # the fits first (a tile's stations only): what can fail fails before the map is taken apart
        fits = [None if new is None else (rigid_fit(self._record(first + k).stations, new), new)
                for k, new in enumerate(news[first:])]
        moved, removed, dropped = self._rebuild(first, fits, bend, revisit=revisit)
        # a tile that stayed can be holed too: the earlier pass that held its cells moved away
        rebuilt = [(i, t.record) for i, t in enumerate(self._stored[first:], first) if t.record is not None]
        bare = bare_lanes([r.stations for _, r in rebuilt], half_lane, self._keys.holds, self.cell,
                          self._points_near)
        holed = {i: r.index for (i, r), b in zip(rebuilt, bare) if b}
        if holed:
            at, indices = min(holed), set(holed.values())
            _, gone, more = self._rebuild(at, [None] * (len(self._stored) - at), bend, indices)
            removed, dropped = removed + gone, dropped + more
        # a tile rewritten twice (moved, then giving way to a later one) goes out once, as it is last
        gone_indices = {r.index for r in removed}
        latest = {m.record.index: m for m in moved if m.record.index not in gone_indices}
        return Followed(list(latest.values()), removed, dropped)

    def _points_near(self, xy: np.ndarray) -> np.ndarray:
        """(K, 2) the x-y of the map's points within :data:`~.corrections.LANE_HOLE` of the x-y points ``xy`` (and
        some more): gathered from the tiles whose cells come near them, by the 3 x 3 cells of that side around each."""
        xy = np.asarray(xy, dtype=np.float64)[:, :2]
        around = np.array([[di, dj] for di in (-1, 0, 1) for dj in (-1, 0, 1)], dtype=np.float64) * LANE_HOLE
        wanted = np.unique(cell_keys((xy[:, None, :] + around[None]).reshape(-1, 2), LANE_HOLE))
        spill = int(np.ceil(2.0 * LANE_HOLE / self.cell)) + 1  # points lie up to about a metre around their cell
        lo = np.floor((xy.min(axis=0) - LANE_HOLE) / self.cell).astype(np.int64) - spill
        hi = np.floor((xy.max(axis=0) + LANE_HOLE) / self.cell).astype(np.int64) + spill
        boxes = self._cell_boxes[:len(self._stored)]
        parts = []
        for i in np.flatnonzero(np.all((boxes[:, 0] <= hi) & (boxes[:, 1] >= lo), axis=1)).tolist():
            points = self._stored[i].points()[:, :2]
            parts.append(points[in_sorted(wanted, cell_keys(points, LANE_HOLE))])
        return np.concatenate(parts) if parts else np.zeros((0, 2))

    def _rebuild(self, first: int, fits: list, bend: float, remove: frozenset[int] | set[int] = frozenset(),
                 revisit: RoadRule | None = None) -> tuple[list[MovedTile], list[TileRecord], int]:
        """Put the tiles from ``first`` on back, each moved by its fit (None: where it is), without those the fit
        bends more than ``bend`` or whose index is in ``remove``, the earlier tiles giving way to each (with
        ``revisit``, see :meth:`follow`); returns the tiles to republish, the records removed and the points
        dropped as doubles."""
        # the tiles before the first one that changes keep their place, cells and view voxels: a loop closure
        # usually corrects the last stretch only, and rebuilding the whole map for it cost 7 ms a tile (100 km: 24 s)
        old, fits = self._stored[first:][::-1], fits[::-1]
        self._truncate(first)
        kept_before = self._points
        moved, removed = [], []
        kept = 0
        motions: list[RigidFit | None] = []  # how each tile put back from ``first`` on moved (None: it stayed)
        while old:
            tile, fitted = old.pop(), fits.pop()  # a moved tile's old arrays go as soon as it is rewritten
            record, origin, offsets, keys = tile.record, tile.origin, tile.offsets, tile.keys
            was, is_moved = None if record is None else record.stations, False
            if record is not None and (record.index in remove or (fitted is not None and fitted[0].residual > bend)):
                removed.append(record)
                continue
            if record is not None and fitted is not None:
                fit, new = fitted
                if stations_moved(record.stations, new):
                    # the fit in the tile's body, the track's own correction at its ends (no seam opens); the
                    # origin moves rigidly and the offsets are taken again from it, in float64
                    motion = tile_motion(fit, record.station_s, record.stations, new, record.centroids)
                    points = motion.apply(origin + offsets.astype(np.float64), record.group)
                    centroids = motion.centroids(record.centroids)
                    record = replace(record, stations=new, centroids=centroids)
                    origin = fit.apply(origin[None])[0]
                    offsets = (points - origin).astype(np.float32)
                    keys = cell_keys(centroids, self.cell)
                    is_moved = True
            kept += len(offsets)
            confidence, cells = tile.confidence, len(keys)
            rigid = fitted[0] if is_moved and fitted is not None else None
            if record is not None and was is not None and revisit is not None and self._stored:
                # two passes of a street moved by different drifts: the cells nearer to this one's road now are its
                # own, not the earlier pass's (which keeps a cell both hold below); passes that moved alike keep
                # the cells they shared out when the later one was made
                def apart(i: int) -> bool:
                    return _displacement(rigid, motions[i - first] if i >= first else None, was) > 0.5 * self.cell
                moved += self.give_way(revisit.road(record.stations), revisit.widest, apart).moved
            if record is not None:
                record, offsets, confidence, keys = self._drop_doubles(record, offsets, confidence, keys)
            stored = self._append(record, origin, offsets, confidence, keys, tile.anchor)
            motions.append(rigid)
            # a tile that lost cells to a moved one is republished too, or the wire and the journal keep them twice
            if (is_moved or len(keys) < cells) and stored.record is not None:
                moved.append(MovedTile(stored.record, stored))
        return moved, removed, kept - (self._points - kept_before)

    def give_way(self, road: NewRoad, widest: float, asked: Callable[[int], bool] | None = None) -> GaveWay:
        """Let the earlier tiles give way to the tile about to be imagined on ``road`` (see the module docstring).

        Args:
            road: the new tile's road, with the reach within which cells are freed for it.
            widest: the farthest a centroid lies from its station [m] (only tiles that near the road are asked).
            asked: of those, which (by position in the map) are asked (default: all).

        Returns:
            The tiles rewritten, in the order first made, and how many centroids were freed and moved.
        """
        count = len(self._stored)
        if not count or not len(road.road):
            return GaveWay([], 0, 0)
        extents = self._extents[:count]
        meets = np.all((extents[:, 0] <= road.hi + widest) & (extents[:, 1] >= road.lo - widest), axis=1)
        moved, freed, lifted = [], [], 0
        for i in np.flatnonzero(meets).tolist():
            if asked is not None and not asked(i):
                continue
            tile, record = self._stored[i], self._stored[i].record
            way = None if record is None else road.give_way(record.centroids, record.stations)
            if record is None or way is None:
                continue
            freed.append(tile.keys[~way.keep])
            lifted += int(np.count_nonzero(way.lift))
            record, self._stored[i] = self._rewritten(i, tile, record, way)
            moved.append(MovedTile(record, self._stored[i]))
        if freed:
            # a cell stays held while a centroid is left in it (a tile a correction turned holds some cells twice,
            # restored tiles are not deduplicated): only the cells no tile holds any more leave the set
            gone = np.unique(np.concatenate(freed))
            self._keys.remove(gone[~in_sorted(self._keys_meeting(cell_box(gone)), gone)])
        return GaveWay(moved, sum(len(f) for f in freed), lifted)

    def _rewritten(self, i: int, tile: StoredTile, record: TileRecord, way: GiveWay) -> tuple[TileRecord, StoredTile]:
        """Tile ``i`` (of ``record``) without its freed centroids and their points, its moved groups lifted; the
        view keeps the tile's view points that stay."""
        group = record.group.astype(np.int64)
        keep_points = way.keep[group]
        lift = way.lift[group[keep_points]].astype(np.float32)
        offsets = tile.offsets[keep_points].copy()
        offsets[:, 2] += lift
        centroids = record.centroids[way.keep].copy()
        centroids[:, 2] += way.lift[way.keep]
        remap = np.cumsum(way.keep) - 1
        record = replace(record, centroids=centroids,
                         group=remap[group[keep_points]].astype(index_dtype(int(way.keep.sum()))))
        renumber = np.cumsum(keep_points) - 1
        coarse = renumber[tile.coarse[keep_points[tile.coarse]]]
        stored = StoredTile(record, tile.origin, frozen(offsets), frozen(tile.confidence[keep_points]),
                            frozen(tile.keys[way.keep]), frozen(coarse.astype(index_dtype(len(offsets)))))
        self._points -= len(tile.offsets) - len(offsets)
        self._coarse -= len(tile.coarse) - len(coarse)
        self._recent.pop(i, None)  # its view voxels are recomputed from its points when a tile next meets it
        self._boxes[i] = voxel_box(point_voxel_keys(stored.points(), self.voxel))
        return record, stored

    def _truncate(self, count: int) -> None:
        """Keep the first ``count`` tiles only (the cells of the others leave the set: O(cells), no tile work)."""
        kept, dropped = self._stored[:count], self._stored[count:]
        if not kept:
            self._keys = CellSet()
        elif dropped:
            gone = np.sort(np.concatenate([t.keys for t in dropped]))  # (np.unique hashes: 10x slower here)
            self._keys.remove(gone)
            held = np.concatenate([t.keys for t in kept])  # a cell a kept tile holds too stays held (restored
            self._keys.add(held[in_sorted(gone, held)])  # tiles are not deduplicated)
        self._stored = kept
        self._recent = {i: taken for i, taken in self._recent.items() if i < count}
        self._points = sum(len(t.offsets) for t in kept)
        self.waiting = sum(t.anchor is not None for t in kept)
        self._coarse = sum(len(t.coarse) for t in kept)

    def _corrected_stations(self, positions_at_s: Callable[[np.ndarray], np.ndarray]) -> list[np.ndarray | None]:
        """Every tile's stations on the corrected track (None: a restored tile), from one call: interpolating the
        track once per tile copied it each time (100 km: ~3000 tiles, most of a correction's 3-7 s)."""
        with_record = [t.record.station_s for t in self._stored if t.record is not None]
        if not with_record:
            return [None] * len(self._stored)
        parts = iter(np.split(positions_at_s(np.concatenate(with_record)), np.cumsum([len(s) for s in with_record])))
        return [None if t.record is None else next(parts) for t in self._stored]

    def _record(self, i: int) -> TileRecord:
        record = self._stored[i].record
        assert record is not None
        return record

    def _drop_doubles(self, record: TileRecord, points: np.ndarray, confidence: np.ndarray,
                      keys: np.ndarray) -> tuple[TileRecord, np.ndarray, np.ndarray, np.ndarray]:
        """The tile without the centroids (and their points) whose cell an earlier tile covers: first made wins."""
        taken = self._keys.holds(keys)
        if not taken.any():
            return record, points, confidence, keys
        remap = np.cumsum(~taken) - 1
        keep_points = ~taken[record.group]
        record = replace(record, centroids=record.centroids[~taken], group=remap[record.group[keep_points]])
        return record, points[keep_points], confidence[keep_points], keys[~taken]

    def chunks(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """The whole map tile by tile, in the order first made: (P, 3) float64 points, (P,) float32 confidence.

        The tiles are taken when this is called: later tiles or a correction do not change what it yields.
        """
        stored = tuple(self._stored)
        return ((t.points(), t.confidence32()) for t in stored)

    def full(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole map: (P, 3) float64 points and (P,) float32 confidence, a read-only copy.

        It costs 28 bytes per point at once: for a long map, use :meth:`chunks`.
        """
        return self._gather([(t, slice(None)) for t in self._stored], self._points)

    def view(self) -> tuple[np.ndarray, np.ndarray]:
        """The map to publish: the full map up to ``max_points``, else the voxel view (strided to the cap)."""
        if self._points <= self.max_points:
            return self.full()
        if self._coarse <= self.max_points:
            return self._gather([(t, t.coarse) for t in self._stored], self._coarse)
        # the same points as striding the whole voxel view, picked tile by tile
        pick = np.linspace(0, self._coarse - 1, self.max_points).astype(np.int64)
        parts, start = [], 0
        for t in self._stored:
            lo, hi = np.searchsorted(pick, [start, start + len(t.coarse)])
            if hi > lo:
                parts.append((t, t.coarse[pick[lo:hi] - start]))
            start += len(t.coarse)
        return self._gather(parts, self.max_points)

    @staticmethod
    def _gather(parts: Sequence[tuple[StoredTile, np.ndarray | slice]], total: int) -> tuple[np.ndarray, np.ndarray]:
        """The points at the given picks of the given tiles, into arrays sized once (no concatenation copy)."""
        points, confidence = np.empty((total, 3), dtype=np.float64), np.empty(total, dtype=np.float32)
        at = 0
        for t, pick in parts:
            n = len(t.offsets) if isinstance(pick, slice) else len(pick)
            points[at:at + n] = t.points(pick)
            confidence[at:at + n] = t.confidence[pick]
            at += n
        return frozen(points), frozen(confidence)


def _displacement(a: RigidFit | None, b: RigidFit | None, points: np.ndarray) -> float:
    """The farthest two motions (None: none) put ``points`` ((N, 3)) apart in x-y [m]."""
    if a is None and b is None:
        return 0.0
    moved_a = points if a is None else a.apply(points)
    moved_b = points if b is None else b.apply(points)
    return float(np.linalg.norm((moved_a - moved_b)[:, :2], axis=1).max(initial=0.0))
