"""Voxel keys: integer voxel coordinates ``floor(x / voxel)`` packed into one int64, in the two ways the package needs.

* :func:`point_voxel_keys`: one key **per point**, anchored at the world origin, so keys of different tiles of a
  growing map agree and can be merged (the node's published view, the sparse-return downsampling). 21 bits per
  axis hold +-1,048,576 voxels around the origin; a point beyond that lands in the border voxel of its axis.
* :func:`occupied_voxel_keys`: the **set** of voxels a cloud occupies (sorted, unique), relative to an integer
  ``base`` so that any extent fits: packed int64 when the span fits 21 bits per axis, else structured (i, j, k)
  rows. Two clouds keyed with the same ``base`` intersect with :func:`numpy.intersect1d` (the IoU metric).
"""
from __future__ import annotations

import numpy as np

from gdm_ros.errors import PointCloudError

#: bits per axis when three voxel indices are packed into one int64
BITS = 21
_HALF = 1 << (BITS - 1)
_MASK = (1 << BITS) - 1
_ROW = np.dtype([('i', np.int64), ('j', np.int64), ('k', np.int64)])


def voxel_indices(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N, 3) int64 voxel coordinates ``floor(points / voxel)``.

    Raises:
        PointCloudError: ``voxel`` is not positive.
    """
    if not voxel > 0:
        raise PointCloudError(f'voxel size must be positive, got {voxel}')
    return np.floor(np.asarray(points) / voxel).astype(np.int64)  # in the points' own precision, as before


def _pack(idx: np.ndarray) -> np.ndarray:
    return (idx[:, 0] << (2 * BITS)) | (idx[:, 1] << BITS) | idx[:, 2]


def point_voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) int64 key of each point's voxel, anchored at the world origin (see the module docstring).

    Raises:
        PointCloudError: ``voxel`` is not positive.
    """
    return _pack(np.clip(voxel_indices(points, voxel) + _HALF, 0, _MASK))


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """The first point of every occupied voxel, in input order; ``voxel <= 0`` keeps every point."""
    if voxel <= 0 or len(points) < 2:
        return points
    _, first = np.unique(point_voxel_keys(points, voxel), return_index=True)
    return points[np.sort(first)]


def voxel_rows(idx: np.ndarray) -> np.ndarray:
    """(N,) structured (i, j, k) int64 rows of voxel coordinates: comparable whatever their range."""
    return np.ascontiguousarray(idx, dtype=np.int64).view(_ROW).reshape(-1)


def occupied_keys(idx: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """Sorted unique keys of the voxel coordinates ``idx`` (N, 3), relative to ``base`` (default their minimum)."""
    idx = idx - (idx.min(axis=0) if base is None else np.asarray(base, dtype=np.int64))
    if (idx.min(axis=0) >= 0).all() and (idx.max(axis=0) <= _MASK).all():
        return np.unique(_pack(idx))
    return np.unique(voxel_rows(idx))


def occupied_voxel_keys(points: np.ndarray, voxel: float, base: np.ndarray | None = None) -> np.ndarray:
    """Sorted unique keys of the voxels ``floor(x / voxel)`` that ``points`` occupy (see the module docstring).

    ``base`` is an integer (3,) offset of the voxel coordinates (default: their own minimum); it moves the keys,
    never the voxel boundaries.

    Raises:
        PointCloudError: ``voxel`` is not positive, or the cloud is empty or not (N, 3).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise PointCloudError(f'points must be a non-empty (N, 3) array, got shape {pts.shape}')
    return occupied_keys(voxel_indices(pts, voxel), base)
