"""The boxes and array helpers of :mod:`gdm_ros.online.map_store`: which tiles a tile, a road or a voxel can meet.

Pure numpy.
"""
from __future__ import annotations

import numpy as np

from gdm_ros.voxels import keys_to_cells
from gdm_ros.online.tile_records import TileRecord
from gdm_ros.voxels import BITS

NO_BOX = np.array([[np.iinfo(np.int64).max] * 3, [-1] * 3], dtype=np.int64)
NO_CELLS = np.array([[np.iinfo(np.int64).max] * 2, [np.iinfo(np.int64).min] * 2], dtype=np.int64)


def index_dtype(count: int) -> type[np.unsignedinteger]:
    """The smallest unsigned type (of uint16 and uint32) that indexes ``count`` items."""
    return np.uint16 if count <= 1 << 16 else np.uint32


def centroid_extent(record: TileRecord | None) -> tuple[np.ndarray, np.ndarray] | tuple[float, float]:
    """The x-y box of a tile's centroids (lowest, highest), empty for none."""
    xy = record.centroids[:, :2] if record is not None and len(record.centroids) else np.zeros((0, 2))
    return (xy.min(axis=0), xy.max(axis=0)) if len(xy) else (np.inf, -np.inf)


def cell_box(keys: np.ndarray) -> np.ndarray:
    """(2, 2) lowest and highest integer cell coordinates of cell keys (a restored tile has them too)."""
    cells = keys_to_cells(keys)
    return np.stack([cells.min(axis=0), cells.max(axis=0)]) if len(cells) else NO_CELLS


def voxel_box(voxel_keys: np.ndarray) -> np.ndarray:
    """(2, 3) lowest and highest voxel indices of packed voxel keys."""
    if not len(voxel_keys):
        return NO_BOX  # overlaps nothing
    mask = (1 << BITS) - 1
    idx = np.stack([voxel_keys >> (2 * BITS), (voxel_keys >> BITS) & mask, voxel_keys & mask], axis=1)
    return np.stack([idx.min(axis=0), idx.max(axis=0)])


def frozen(array: np.ndarray) -> np.ndarray:
    """``array``, made read-only."""
    array.flags.writeable = False
    return array
