"""A growing set of int64 cell keys, kept sorted, for the map's "already mapped" cells (pure numpy).

A long drive covers millions of 1 m cells (100 km: ~4 M, 32 MB), every tile adds a few thousand, and a correction
adds every tile again: :class:`CellKeys` keeps them as a large sorted array plus a small one that new keys join, so
adding a tile moves the small array, not all of them.
"""
from __future__ import annotations

import numpy as np


def sorted_insert(sorted_keys: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge ``keys`` into a sorted unique array in O(n log m + m) (one memmove, no re-sort of the whole set).

    Returns:
        ``(merged, new)``: the merged sorted array and a mask of the ``keys`` that were not in it yet.
    """
    keys = np.asarray(keys, dtype=np.int64)
    present = member(sorted_keys, keys)
    fresh = np.unique(keys[~present])
    merged = np.insert(sorted_keys, np.searchsorted(sorted_keys, fresh), fresh)
    return merged, ~present


def member(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """(K,) bool: which of ``keys`` the sorted array holds."""
    at = np.searchsorted(sorted_keys, keys)
    present = np.zeros(len(keys), dtype=bool)
    inside = at < len(sorted_keys)
    present[inside] = sorted_keys[at[inside]] == keys[inside]
    return present


class CellKeys:
    """Sorted unique int64 keys as a large sorted array and a small one that new keys join, folded into the large
    one when :attr:`array` is read or the small one reaches 1/16 of it: a correction, which adds every tile again
    without reading the keys, moves 1/16 of them a tile instead of all of them (100 km: ~4 M cells, 32 MB)."""

    def __init__(self) -> None:
        self._big = np.empty(0, dtype=np.int64)
        self._small = np.empty(0, dtype=np.int64)

    def holds(self, keys: np.ndarray) -> np.ndarray:
        """(K,) bool: which of ``keys`` are in the set."""
        return member(self._big, keys) | member(self._small, keys)

    def add(self, keys: np.ndarray) -> None:
        self._small, _ = sorted_insert(self._small, keys)
        if 16 * len(self._small) > len(self._big):
            self._fold()

    def remove(self, keys: np.ndarray) -> None:
        """Take ``keys`` out of the set (a revisit freed their cells): O(set), rare."""
        self._fold()
        self._big = self._big[~member(np.sort(np.asarray(keys, dtype=np.int64)), self._big)]

    @property
    def array(self) -> np.ndarray:
        """All the keys, sorted (a new array after each change: a job may hold the last one)."""
        self._fold()
        return self._big

    def _fold(self) -> None:
        if len(self._small):
            self._big, _ = sorted_insert(self._big, self._small)
            self._small = np.empty(0, dtype=np.int64)
