"""Corrections of the driven track (loop closures) and how a tile made before one follows it.

A SLAM system that closes a loop re-sends its path with the past moved. :class:`gdm_ros.online.track.PathTrack`
tells moved poses from duplicates (:func:`moved_poses`). A tile made before the correction was imagined around
its stations on the old track; after the correction the same stations (same arc length) lie elsewhere. The tile
follows by the rigid motion that best maps its old stations onto the new ones (:func:`rigid_fit`: Kabsch, no
scale, least squares over the stations). Where the correction bends the tile's stretch of track, no rigid motion
fits: when the worst station stays farther than a bound from where the motion puts it, the tile is imagined again
on the corrected track instead (:class:`gdm_ros.online.map_store.MapStore` decides, with this module's fit).

Pure numpy: no ROS here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
