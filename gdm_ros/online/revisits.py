"""A street driven again: the tiles made before give way to the pass driven now.

Stage 1 gives a cell to the pass whose road is nearest (:func:`gdm_ros.stage1.corridor.build_corridor`'s ``road``), but
online it knows only the drive so far: a street imagined from a parallel one, or from the other side of a loop,
holds cells on or beside the road driven later, at the first street's height and with the features of a cell far
out at its edge (on the real KITTI 06 path, online stage 1 put 3 % of its points inside the volume the car swept
later, and 41 % of those within 3 m of the path off the road). When the pass that is nearer arrives, each earlier
tile's centroid that lies nearer to the new tile's road than to its own stations (by more than
:data:`~gdm_ros.stage1.driven_road.NEARER_BY`)
gives way as stage 1 would have placed it, knowing the new pass:

* within ``reach`` of the new road (the narrowest width any station has, less half a cell: the new tile's own
  rays surely reach it), beside it rather than beyond one of its ends, the cell is freed and its points dropped,
  so the new tile imagines it as its own;
* farther out it keeps its points, moved up or down by the height difference onto the new road (a group is
  imagined in the frame of its road point, so this is where it would stand had stage 1 known).

The earlier tiles that changed are published again as replacements, as after a loop closure. A loop closure asks
again (:meth:`gdm_ros.online.map_store.MapStore.follow`): it moves two passes of a street by different motions
when the drift differed between them, and which pass a cell is nearer to changes with them. Pure numpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.config import CorridorConfig
from gdm_ros.stage1.driven_road import farthest_centroid, narrowest_width, nearer_road, road_under
from gdm_ros.stage1.paths import arc_length


#: A group is moved onto the new road's height only when that is this far from its own [m]: on the inner side of
#: a turn the nearer station of the same pass differs by its grade times a few metres, which is not worth a tile
#: republished
MIN_LIFT = 0.05


@dataclass(frozen=True)
class GiveWay:
    """What one earlier tile gives up: which centroids it keeps, and how far each kept one moves up [m]."""

    keep: np.ndarray
    lift: np.ndarray


class NewRoad:
    """The road under the tile about to be imagined: (R, 3) points, densely spaced, and which are its own.

    Args:
        road: the road points (:func:`gdm_ros.stage1.driven_road.road_under` of the tile's window of the track).
        reach: cells nearer than this to it are freed for it [m].
        own: (R,) bool, the points under the tile's own stations (default: all). The window reaches past the tile
            so that a cell at its seam finds its nearest road point inside the road, not at an end of it; only a
            cell nearest to the tile's own part gives way to it (the next tile takes the rest).
        beyond: a cell past an end of the road by more than this is on none of its rays: it is not freed [m].
    """

    def __init__(self, road: np.ndarray, reach: float, own: np.ndarray | None = None, beyond: float = 0.5) -> None:
        self.road = np.asarray(road, dtype=np.float64).reshape(-1, 3)
        self.own = np.ones(len(self.road), dtype=bool) if own is None else np.asarray(own, dtype=bool)
        self.reach, self.beyond = float(reach), float(beyond)
        self._tree = cKDTree(self.road[:, :2]) if len(self.road) else None
        self.lo = self.road[:, :2].min(axis=0) if len(self.road) else np.full(2, np.inf)
        self.hi = self.road[:, :2].max(axis=0) if len(self.road) else np.full(2, -np.inf)

    def give_way(self, centroids: np.ndarray, stations: np.ndarray) -> GiveWay | None:
        """What a tile with these centroids, made for these stations, gives up; None: nothing.

        Args:
            centroids: (G, 3) the tile's stage-1 centroids.
            stations: (M, 3) the stations it was made (or last moved) for.
        """
        if self._tree is None or not len(centroids) or not len(stations):
            return None
        own = cKDTree(stations[:, :2]).query(centroids[:, :2], k=1)[0]
        nearer, freed, road_z, index = nearer_road(self._tree, self.road, centroids, own, self.reach, self.beyond)
        mine = self.own[np.minimum(index, len(self.road) - 1)]  # the rest is the next tile's to take
        nearer, freed = nearer & mine, freed & mine
        if not nearer.any():
            return None
        lift = road_z - centroids[:, 2]
        lift = np.where(nearer & ~freed & (np.abs(lift) >= MIN_LIFT), lift, 0.0)
        if not freed.any() and not lift.any():
            return None
        return GiveWay(~freed, lift)


@dataclass(frozen=True)
class RoadRule:
    """How the road under a pass is laid for :class:`NewRoad`, from the corridor settings.

    Attributes:
        ground_offset: height of the pose frame above the road [m].
        reach: cells nearer than this to a new road are freed for it (the narrowest width less half a cell) [m].
        beyond: a cell past an end of the road by more than this is not freed (half a cell) [m].
        widest: the farthest a centroid lies from its station: only tiles that near a road are asked [m].
    """

    ground_offset: float
    reach: float
    beyond: float
    widest: float

    @classmethod
    def of(cls, cfg: CorridorConfig) -> RoadRule:
        return cls(cfg.ground_offset, narrowest_width(cfg) - 0.5 * cfg.spacing, 0.5 * cfg.spacing,
                   farthest_centroid(cfg))

    def road(self, positions: np.ndarray, s_range: tuple[float, float] | None = None) -> NewRoad:
        """The road under ``positions`` ((M, 3) consecutive poses); ``s_range``: the arc lengths along them (from
        the first) of the tile's own part, when they reach past it (default: all of it is the tile's)."""
        points = road_under([positions], self.ground_offset)
        own = None
        if s_range is not None:
            s = arc_length(points)  # road points lie on the polyline: their arc length is the poses'
            own = (s >= s_range[0]) & (s <= s_range[1])
        return NewRoad(points, self.reach, own=own, beyond=self.beyond)
