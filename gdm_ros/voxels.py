"""Voxel keys: integer voxel coordinates ``floor(x / voxel)`` packed into one int64, in the two ways the package needs.

* :func:`point_voxel_keys`: one key **per point**, anchored at the world origin, so keys of different tiles of a
  growing map agree and can be merged (the node's published view, the sparse-return downsampling). 21 bits per
  axis hold +-1,048,576 voxels around the origin; a point beyond that lands in the border voxel of its axis.
* :func:`occupied_voxel_keys`: the **set** of voxels a cloud occupies (sorted, unique), relative to an integer
  ``base`` so that any extent fits: packed int64 when the span fits 21 bits per axis, else structured (i, j, k)
  rows. Two clouds keyed with the same ``base`` intersect with :func:`numpy.intersect1d` (the IoU metric).

The mapped cells of a map are 2D: :func:`cell_keys` packs the x-y cell of side ``cell`` of each point into one
int64 (stage 1 gives every centroid the cell it falls in), and :class:`CellSet` is the set of such cells that a
growing map has mapped, one bit per cell (the tiles of a path, the node's map store).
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
    # in the points' own precision, no float64 cast: a cast moves points that lie on a voxel border, so the keys
    # (and the IoUs computed from them) would depend on the dtype a caller happened to pass
    return np.floor(np.asarray(points) / voxel).astype(np.int64)


def _pack(idx: np.ndarray) -> np.ndarray:
    return (idx[:, 0] << (2 * BITS)) | (idx[:, 1] << BITS) | idx[:, 2]


def point_voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) int64 key of each point's voxel, anchored at the world origin (see the module docstring).

    Raises:
        PointCloudError: ``voxel`` is not positive.
    """
    return _pack(np.clip(voxel_indices(points, voxel) + _HALF, 0, _MASK))


def first_per_voxel(points: np.ndarray, voxel: float, origin: np.ndarray | None = None) -> np.ndarray:
    """Sorted indices of the first point in every occupied voxel; ``voxel <= 0`` keeps every point.

    Args:
        points: (N, 3) points.
        voxel: edge of a voxel.
        origin: None: the voxels are anchored at the world origin (the keys of :func:`point_voxel_keys`), so the
            tiles of a growing map agree on them; else ``floor((points - origin) / voxel)`` (the ground-truth
            blocks anchor their voxels at each block's lowest point, and were built that way).
    """
    n = len(points)
    if voxel <= 0 or n < 2:
        return np.arange(n)
    if origin is None:
        keys = point_voxel_keys(points, voxel)
    else:
        idx = voxel_indices(np.asarray(points) - origin, voxel)
        fits = bool((idx.min(axis=0) >= 0).all() and (idx.max(axis=0) <= _MASK).all())
        keys = _pack(idx) if fits else voxel_rows(idx)
    _, first = np.unique(keys, return_index=True)
    return np.sort(first)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """The first point of every occupied voxel (anchored at the world origin), in input order; ``voxel <= 0``
    keeps every point."""
    if voxel <= 0 or len(points) < 2:
        return points
    return points[first_per_voxel(points, voxel)]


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


# A cell key holds the x and y cell indices shifted by 2**31 in its high and low 32 bits.
_KEY_OFFSET = np.int64(1 << 31)
_LOW32 = np.uint64(0xFFFFFFFF)


def cells_to_keys(cells: np.ndarray) -> np.ndarray:
    """(N,) int64 keys of the integer x-y cell coordinates ``cells`` (N, 2); :func:`keys_to_cells` inverts it."""
    ij = (np.asarray(cells, dtype=np.int64)[:, :2] + _KEY_OFFSET).astype(np.uint64) & _LOW32
    return ((ij[:, 0] << np.uint64(32)) | ij[:, 1]).view(np.int64)


def cell_keys(xy: np.ndarray, cell: float = 1.0) -> np.ndarray:
    """int64 keys of the world x-y cells of side ``cell`` that hold the points ``xy`` (N, >=2).

    The key packs ``floor(x / cell)`` in the high and ``floor(y / cell)`` in the low 32 bits, so it is exact for
    coordinates within about +-2e9 cells of the origin; :func:`keys_to_cells` inverts it.
    """
    xy = np.asarray(xy, dtype=np.float64)
    return cells_to_keys(np.floor(xy[:, :2] / cell).astype(np.int64))


def keys_to_cells(keys: np.ndarray) -> np.ndarray:
    """(N, 2) int64 integer cell coordinates of :func:`cell_keys` keys."""
    u = np.ascontiguousarray(keys, dtype=np.int64).view(np.uint64)
    hi = (u >> np.uint64(32)).astype(np.int64)
    lo = (u & _LOW32).astype(np.int64)
    return np.stack([hi - _KEY_OFFSET, lo - _KEY_OFFSET], axis=1)


def in_sorted(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """(K,) bool: which of ``keys`` the sorted array ``sorted_keys`` holds, in O(K log N) (no hashing, no copy)."""
    at = np.searchsorted(sorted_keys, keys)
    present = np.zeros(len(keys), dtype=bool)
    inside = at < len(sorted_keys)
    present[inside] = sorted_keys[at[inside]] == keys[inside]
    return present


class CellSet:
    """A set of mapped world cells (:func:`cell_keys` keys), one bit per cell.

    Cells are grouped in blocks of 64 x 64; each block that ever held a cell has a 512-byte bitmap (a row of one
    array that doubles when full) and a dict entry. A 41-cell-wide corridor fills a third to two thirds of the
    blocks it crosses, so a road costs well under a byte per mapped cell (0.64 B on a straight 10 km one, growth
    slack included) instead of the 8 bytes of an int64 key. Every operation reads only the blocks of the cells it
    is given (or of the box it is asked about), so adding, testing and removing a tile's cells cost the same on a
    100 km map as on an empty one; only :meth:`sorted_keys` reads them all. Membership is exact.
    """

    _SHIFT = 6                          # 64 cells per block side
    _SIDE = 1 << _SHIFT
    _ROW = _SIDE * _SIDE // 8           # bytes per block bitmap

    def __init__(self) -> None:
        self._rows: dict[int, int] = {}  # block (a cell key of the block coordinates) -> its row of _bits
        self._bits = np.zeros((16, self._ROW), dtype=np.uint8)

    def __len__(self) -> int:
        """Number of cells in the set."""
        used = self._bits[:len(self._rows)]
        return int(np.unpackbits(used, axis=1).sum()) if len(used) else 0

    @property
    def nbytes(self) -> int:
        """Bytes held by the bitmaps (the dict of block rows adds about 100 bytes per block)."""
        return int(self._bits.nbytes)

    def add(self, keys: np.ndarray) -> None:
        """Put the cells of ``keys`` (any order, repeats allowed) in the set."""
        cells = keys_to_cells(np.asarray(keys, dtype=np.int64).reshape(-1))
        if len(cells) == 0:
            return
        blocks, inverse = np.unique(cells_to_keys(cells >> self._SHIFT), return_inverse=True)
        rows = np.array([self._row(int(b)) for b in blocks], dtype=np.int64)[inverse.reshape(-1)]
        byte, mask = self._bit(cells)
        np.bitwise_or.at(self._bits.reshape(-1), rows * self._ROW + byte, mask)

    def holds(self, keys: np.ndarray) -> np.ndarray:
        """(K,) bool: which of ``keys`` are in the set."""
        cells = keys_to_cells(np.asarray(keys, dtype=np.int64).reshape(-1))
        found = np.zeros(len(cells), dtype=bool)
        rows = self._rows_of(cells)
        inside = rows >= 0
        byte, mask = self._bit(cells[inside])
        found[inside] = (self._bits.reshape(-1)[rows[inside] * self._ROW + byte] & mask) != 0
        return found

    def remove(self, keys: np.ndarray) -> None:
        """Take the cells of ``keys`` out of the set (those not in it are ignored)."""
        cells = keys_to_cells(np.asarray(keys, dtype=np.int64).reshape(-1))
        rows = self._rows_of(cells)
        inside = rows >= 0
        byte, mask = self._bit(cells[inside])
        np.bitwise_and.at(self._bits.reshape(-1), rows[inside] * self._ROW + byte, ~mask)

    def near(self, lo_xy: np.ndarray, hi_xy: np.ndarray, cell: float) -> np.ndarray:
        """int64 keys of every cell in the set within the blocks that overlap the x-y box ``[lo_xy, hi_xy]``.

        Args:
            lo_xy: (2,) lower corner of the box [m].
            hi_xy: (2,) upper corner [m].
            cell: side of a cell [m] (the cell size the keys were made with).
        """
        size = cell * self._SIDE
        b0 = np.floor(np.asarray(lo_xy) / size).astype(np.int64)
        b1 = np.floor(np.asarray(hi_xy) / size).astype(np.int64)
        if not (b1 >= b0).all():
            return np.zeros(0, dtype=np.int64)
        # blocks in x-major order, so that the keys come out in the same order for the same set
        box = np.stack(np.meshgrid(np.arange(b0[0], b1[0] + 1), np.arange(b0[1], b1[1] + 1), indexing='ij'),
                       axis=-1).reshape(-1, 2)
        rows = [self._rows.get(code, -1) for code in cells_to_keys(box).tolist()]
        held = [i for i, r in enumerate(rows) if r >= 0]
        if not held:
            return np.zeros(0, dtype=np.int64)
        return self._keys_of(box[held], [rows[i] for i in held])

    def sorted_keys(self) -> np.ndarray:
        """All the keys, sorted and unique (a new array: O(set), reads every block)."""
        if not self._rows:
            return np.zeros(0, dtype=np.int64)
        blocks = keys_to_cells(np.fromiter(self._rows.keys(), dtype=np.int64, count=len(self._rows)))
        return np.sort(self._keys_of(blocks, list(self._rows.values())))

    def _keys_of(self, blocks: np.ndarray, rows: list[int]) -> np.ndarray:
        """The keys of the cells set in the bitmap ``rows`` of the blocks ``blocks`` (B, 2), block by block."""
        bits = np.unpackbits(self._bits[rows], axis=1, bitorder='little')
        which, bit = np.nonzero(bits)
        cells = (blocks << self._SHIFT)[which] + np.stack([bit >> self._SHIFT, bit & (self._SIDE - 1)], axis=1)
        return cells_to_keys(cells)

    def _bit(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Byte within its block's row and bit mask of each cell."""
        local = cells & (self._SIDE - 1)
        bit = local[:, 0] * self._SIDE + local[:, 1]
        return bit >> 3, np.left_shift(1, bit & 7).astype(np.uint8)

    def _rows_of(self, cells: np.ndarray) -> np.ndarray:
        """(N,) int64 row of each cell's block, -1 where the block holds nothing."""
        if not len(cells) or not self._rows:
            return np.full(len(cells), -1, dtype=np.int64)
        blocks, inverse = np.unique(cells_to_keys(cells >> self._SHIFT), return_inverse=True)
        rows = np.array([self._rows.get(int(b), -1) for b in blocks], dtype=np.int64)
        return rows[inverse.reshape(-1)]

    def _row(self, code: int) -> int:
        row = self._rows.get(code)
        if row is None:
            row = len(self._rows)
            if row == len(self._bits):
                self._bits = np.concatenate([self._bits, np.zeros_like(self._bits)])
            self._rows[code] = row
        return row
