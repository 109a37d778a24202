"""Corrections of the driven track (loop closures) and how a tile made before one follows it.

A SLAM system that closes a loop re-sends its path with the past moved. :class:`gdm_ros.online.track.PathTrack`
tells moved poses from duplicates (:func:`moved_poses`). A tile made before the correction was imagined around
its stations on the old track; after the correction the same stations (same arc length) lie elsewhere. The tile
follows by the rigid motion that best maps its old stations onto the new ones (:func:`rigid_fit`: Kabsch, no
scale, least squares over the stations). Where the correction bends the tile's stretch of track, no rigid motion
fits: when the worst station stays farther than a bound from where the motion puts it, the tile is imagined again
on the corrected track instead (:class:`gdm_ros.online.map_store.MapStore` decides, with this module's fit).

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

from gdm_ros.voxels import cell_keys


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


def bare_lanes(stations: list[np.ndarray], half_lane: float, holds: Callable[[np.ndarray], np.ndarray],
               cell: float) -> np.ndarray:
    """(T,) bool: which tiles' lanes (of their ``stations``, :func:`lane_points`) have a hole (:func:`unmapped`);
    the lanes of all the tiles a correction rebuilt are looked up at once."""
    lanes = [lane_points(s, half_lane) for s in stations]
    if not lanes:
        return np.zeros(0, dtype=bool)
    bare = unmapped(np.concatenate(lanes), holds, cell)
    return np.array([b.any() for b in np.split(bare, np.cumsum([len(p) for p in lanes])[:-1])], dtype=bool)
