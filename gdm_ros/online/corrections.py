"""Corrections of the driven track (loop closures) and how a tile made before one follows it.

A SLAM system that closes a loop re-sends its path with the past moved. :class:`gdm_ros.online.track.PathTrack`
tells moved poses from duplicates (:func:`moved_poses`). A tile made before the correction was imagined around
its stations on the old track; after the correction the same stations (same arc length) lie elsewhere. The tile
follows by the rigid motion that best maps its old stations onto the new ones (:func:`rigid_fit`: Kabsch, no
scale, least squares over the stations). Where the correction bends the tile's stretch of track, no rigid motion
fits: when the worst station stays farther than a bound from where the motion puts it, the tile is imagined again
on the corrected track instead (:class:`gdm_ros.online.map_store.MapStore` decides, with this module's fit).

Neighbouring tiles get different rigid motions from a correction that varies along the track (a drift taken out
bit by bit), and at their seam the two motions disagree: by the fit's residual along the road (a gap across the
whole street where a correction stretches it) and by the difference of their turns times the distance from the
road (a wedge at the edge of a bend). Near each of its ends a tile therefore blends from its rigid motion into the
track's own correction at that end station (:func:`tile_motion`): both sides of a seam meet the same motion there.

Two passes of one street (a loop, a street driven back) share its cells: the one made first holds them, the other
skipped them. A correction moves the two by different motions, and the skipped cells no longer lie under the
first pass: the ground between them is nobody's. After a follow, a tile whose lane has such a hole
(:func:`lane_points`, :func:`unmapped`) is imagined again too, on the corrected track, where it takes the free cells.

Pure numpy: no ROS here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from gdm_ros.online.transforms import rpy_to_matrix
from gdm_ros.voxels import cell_keys

#: how far from each end of a tile its motion blends into the track's correction at that end [m]: long enough to
#: spread a seam's disagreement (a few decimetres) thinly, short against a tile, whose body stays rigid
SEAM_BLEND = 6.0


def moved_poses(old_positions: np.ndarray, old_quaternions: np.ndarray, new_positions: np.ndarray,
                new_quaternions: np.ndarray, tolerance: float, heading: float) -> tuple[np.ndarray, float]:
    """Which poses at known stamps came back moved.

    Args:
        old_positions: (K, 3) the track's poses at those stamps.
        old_quaternions: (K, 4) unit, x y z w.
        new_positions: (K, 3) the poses as received.
        new_quaternions: (K, 4) unit.
        tolerance: a position change above it is a correction [m] (below: float noise of a re-sent path).
        heading: an orientation change above it is a correction [rad].

    Returns:
        ``(moved (K,) bool, the largest position change among the moved [m])``.
    """
    shift = np.linalg.norm(new_positions - old_positions, axis=1)
    dot = np.clip(np.abs(np.sum(new_quaternions * old_quaternions, axis=1)), 0.0, 1.0)
    turn = 2.0 * np.arccos(dot)
    moved = (shift > tolerance) | (turn > heading)
    return moved, float(shift[moved].max()) if moved.any() else 0.0


@dataclass(frozen=True)
class RigidFit:
    """A rigid motion ``x -> rotation @ x + translation`` and how well it maps the stations.

    Attributes:
        rotation: (3, 3) proper rotation.
        translation: (3,).
        residual: the largest distance between a mapped old station and its new position [m].
    """

    rotation: np.ndarray
    translation: np.ndarray
    residual: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points moved."""
        return points @ self.rotation.T + self.translation

    @property
    def is_identity(self) -> bool:
        """True when nothing moves (to the float noise of a fit)."""
        return bool(np.allclose(self.rotation, np.eye(3), atol=1e-12) and np.allclose(self.translation, 0.0,
                                                                                      atol=1e-9))


def rigid_fit(old: np.ndarray, new: np.ndarray) -> RigidFit:
    """The rotation and translation (no scale) that best map ``old`` onto ``new`` in least squares (Kabsch).

    A tile's stations often lie on one line (a straight road), which leaves the rotation about that line open.
    Each station is therefore paired with a point one metre above it, in both sets: the correction keeps "up"
    up unless the stations themselves tilt (a loop closure moves and turns a drive in the ground plane).

    Args:
        old: (M, 3) stations before the correction.
        new: (M, 3) the same stations after it.

    Returns:
        The fit (its residual over the stations); the identity when ``old`` is empty.
    """
    if not len(old):
        return RigidFit(np.eye(3), np.zeros(3), 0.0)
    up = np.array([0.0, 0.0, 1.0])
    a, b = np.concatenate([old, old + up]), np.concatenate([new, new + up])
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = 1.0 if np.linalg.det(vt.T @ u.T) >= 0 else -1.0  # a reflection is not a motion of a tile
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    translation = cb - rotation @ ca
    residual = float(np.linalg.norm(old @ rotation.T + translation - new, axis=1).max())
    return RigidFit(rotation, translation, residual)


@dataclass(frozen=True)
class TileMotion:
    """Where a correction moves a tile: one rigid motion per centroid, ``x -> rotations[g] @ x + translations[g]``
    for centroid ``g`` and its points (the tile's fit in its body, blended into the track's correction at its
    ends: :func:`tile_motion`).

    Attributes:
        rotations: (G, 3, 3).
        translations: (G, 3).
    """

    rotations: np.ndarray
    translations: np.ndarray

    def apply(self, points: np.ndarray, group: np.ndarray) -> np.ndarray:
        """(P, 3) points moved, each by the motion of its centroid ``group[p]``."""
        group = np.asarray(group, dtype=np.int64)
        return np.einsum('pij,pj->pi', self.rotations[group], points) + self.translations[group]

    def centroids(self, centroids: np.ndarray) -> np.ndarray:
        """(G, 3) the centroids moved (each its own group)."""
        return self.apply(centroids, np.arange(len(centroids)))


def end_correction(old: np.ndarray, new: np.ndarray) -> RigidFit:
    """The track's own correction at a tile's end station ``old[0]`` -> ``new[0]``: the turn of the road's heading
    there (``old[1] - old[0]`` against ``new[1] - new[0]``, about the vertical) and the move of the station."""
    a, b = old[1, :2] - old[0, :2], new[1, :2] - new[0, :2]
    rotation = rpy_to_matrix(0.0, 0.0, float(np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b)))
    return RigidFit(rotation, new[0] - rotation @ old[0], 0.0)


def tile_motion(fit: RigidFit, station_s: np.ndarray, old: np.ndarray, new: np.ndarray, centroids: np.ndarray,
                blend: float = SEAM_BLEND) -> TileMotion:
    """How a tile follows a correction: its rigid ``fit``, blended near each end into the track's correction there.

    Each centroid belongs to its nearest station (in x-y, on the old track). Within ``blend`` metres of arc length
    from an end station, the centroid's motion goes from the end's correction (:func:`end_correction`) to the fit:
    the station's image and the rotation are interpolated (the rotation along the shortest arc between the two),
    and the centroid keeps its offset from its station as that rotation turns it. At an end both tiles of a seam
    move by the track's correction at it, so the seam stays closed; the body of a tile moves rigidly.

    Args:
        fit: the tile's rigid fit (:func:`rigid_fit` of ``old`` onto ``new``).
        station_s: (M,) arc lengths of its stations [m], increasing.
        old: (M, 3) its stations before the correction.
        new: (M, 3) after it.
        centroids: (G, 3) its centroids before the correction.
        blend: the blend length [m]; at most half the tile's.

    Returns:
        One motion per centroid (the fit for all where the tile has fewer than two stations).
    """
    count = len(centroids)
    rotations = np.broadcast_to(fit.rotation, (count, 3, 3)).copy()
    translations = np.broadcast_to(fit.translation, (count, 3)).copy()
    length = float(station_s[-1] - station_s[0]) if len(station_s) else 0.0
    reach = min(blend, 0.5 * length)
    if len(station_s) < 2 or not reach > 0 or not count:
        return TileMotion(rotations, translations)
    nearest = cKDTree(old[:, :2]).query(centroids[:, :2])[1]
    s = station_s[nearest]
    for end, along in ((end_correction(old[:2], new[:2]), s - station_s[0]),
                       (end_correction(old[::-1][:2], new[::-1][:2]), station_s[-1] - s)):
        near = np.flatnonzero(along < reach)
        if not len(near):
            continue
        t = (along[near] / reach)[:, None]
        station = old[nearest[near]]
        image = (1.0 - t) * end.apply(station) + t * fit.apply(station)
        turn = Rotation.from_matrix(end.rotation.T @ fit.rotation).as_rotvec()
        rotation = end.rotation @ Rotation.from_rotvec(t * turn).as_matrix()
        rotations[near] = rotation
        translations[near] = image - np.einsum('gij,gj->gi', rotation, station)
    return TileMotion(rotations, translations)


def stations_moved(old: np.ndarray, new: np.ndarray) -> bool:
    """Whether a correction moved a tile's stations from ``old`` to ``new`` by more than a micrometre: a journal's
    tiles come back through nanosecond station stamps (20 nm at 20 m/s), and moving each for that republished all."""
    return float(np.abs(new - old).max(initial=0.0)) > 1e-6


def lane_points(stations: np.ndarray, half_lane: float) -> np.ndarray:
    """(3M, 2) x-y points of the lane along a tile's stations: each station and ``half_lane`` either side of it."""
    xy = np.asarray(stations, dtype=np.float64)[:, :2]
    if len(xy) < 2:
        return xy
    tangent = np.gradient(xy, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return np.concatenate([xy, xy + half_lane * normal, xy - half_lane * normal])


def unmapped(points: np.ndarray, holds: Callable[[np.ndarray], np.ndarray], cell: float) -> np.ndarray:
    """(N,) bool: the x-y ``points`` with no mapped cell in the 3 x 3 cells around theirs.

    A tile's centroids lie on a path-aligned grid of ``cell`` spacing, so a world cell on its lane may hold none
    where the grid is turned; within one cell of any point of a mapped lane there always is one. What is left is a
    hole of more than a cell: the ground a correction uncovered between two passes that moved apart.
    """
    centre = (np.floor(np.asarray(points, dtype=np.float64)[:, :2] / cell) + 0.5) * cell
    found = np.zeros(len(centre), dtype=bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            found |= holds(cell_keys(centre + cell * np.array([di, dj]), cell))
    return ~found


#: a lane point with no map point within this many metres (x-y) is a hole: the points of a tile lie within half a
#: metre or so of centroids at most a cell apart, and on 73 km of the 100 km soak driven once no lane point was
#: farther than this from the map
LANE_HOLE = 1.0


def bare_points(points: np.ndarray, map_xy: np.ndarray, reach: float = LANE_HOLE) -> np.ndarray:
    """(N,) bool: the x-y ``points`` with no point of ``map_xy`` ((P, 2+), the map's points near them) within
    ``reach`` metres: a hole smaller than a cell's neighbourhood (:func:`unmapped`) but where the ground shows."""
    points = np.asarray(points, dtype=np.float64)[:, :2]
    if not len(points):
        return np.zeros(0, dtype=bool)
    if not len(map_xy):
        return np.ones(len(points), dtype=bool)
    distance, _ = cKDTree(np.asarray(map_xy, dtype=np.float64)[:, :2]).query(points, distance_upper_bound=reach)
    return ~np.isfinite(distance)


def bare_lanes(stations: list[np.ndarray], half_lane: float, holds: Callable[[np.ndarray], np.ndarray],
               cell: float, points_near: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """(T,) bool: which tiles' lanes (of their ``stations``, :func:`lane_points`) have a hole: no mapped cell around
    a lane point (:func:`unmapped`), or, with ``points_near`` (the map's points near given x-y points), no map point
    near one whose own cell is unmapped (:func:`bare_points`: a strip between two passes a correction moved apart
    can be narrower than a cell's neighbourhood). The lanes of all the tiles a correction rebuilt are looked up at
    once; a tile's first and last stations are left out of the point test (a drive's or a segment's band ends there)."""
    lanes = [lane_points(s, half_lane) for s in stations]
    if not lanes:
        return np.zeros(0, dtype=bool)
    bare = unmapped(np.concatenate(lanes), holds, cell)
    per_tile = np.array([b.any() for b in np.split(bare, np.cumsum([len(p) for p in lanes])[:-1])], dtype=bool)
    if points_near is not None:
        # the lane points of each tile's inner stations (lane_points lays them out as stations, left, right)
        inner = [p.reshape(3, -1, 2)[:, 1:-1].reshape(-1, 2) if len(s) > 2 else np.zeros((0, 2))
                 for p, s in zip(lanes, stations)]
        owner = np.repeat(np.arange(len(stations)), [len(p) for p in inner])
        inner_xy = np.concatenate(inner)
        ask = ~holds(cell_keys(inner_xy, cell))
        if ask.any():
            shown = bare_points(inner_xy[ask], points_near(inner_xy[ask]))
            per_tile[owner[ask][shown]] = True
    return per_tile
